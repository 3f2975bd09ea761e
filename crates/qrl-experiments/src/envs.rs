//! Building `qenv` environments from the `[env]` section of a configuration.

use crate::config::{DeviceSection, EnvPreset, EnvSection};
use crate::error::{ExperimentError, Result};

/// The environment every command runs: qenv's control environment with the in-process
/// simulator or a device behind it, chosen at run time.
pub type AppEnv = qenv::ControlEnv<Box<dyn qenv::Backend>>;

/// The environment of a checked configuration, on the device of `device` when it names
/// one (started now, with the problem stated in its handshake), else on the in-process
/// simulator.
///
/// # Errors
/// The device's error ([`qenv::QenvError::Backend`]: it cannot be started, does not fit
/// the problem, ...); the configuration's.
pub fn make_env(config: &qenv::EnvConfig, device: &DeviceSection) -> Result<AppEnv> {
    let backend: Box<dyn qenv::Backend> = match &device.command {
        None => Box::new(qenv::QsimBackend::new(config)?),
        Some(_) if config.has_mismatch() => {
            return Err(ExperimentError::invalid(
                "env.mismatch",
                "is the in-process simulator's physics; a device has its own (the reference \
                 device takes --detuning, --amplitude, --zz and --drift)",
            ));
        }
        Some(command) => {
            let mut options = qdevice::DeviceOptions::new(command.clone());
            options.timeout = std::time::Duration::from_secs_f64(device.timeout_s);
            let device =
                qdevice::ProcessDevice::spawn(options, config).map_err(qenv::QenvError::from)?;
            Box::new(device)
        }
    };
    Ok(qenv::ControlEnv::with_backend(config.clone(), backend)?)
}

/// The two-qubit observation set named by `name` (`O`, `O1`..`O4`, eq. 18-22).
pub fn two_qubit_set(name: &str) -> Result<qenv::presets::TwoQubitObservables> {
    use qenv::presets::TwoQubitObservables as T;
    Ok(match name {
        "O" => T::O,
        "O1" => T::O1,
        "O2" => T::O2,
        "O3" => T::O3,
        "O4" => T::O4,
        other => {
            return Err(ExperimentError::invalid(
                "env.observables",
                format!("`{other}` is not one of O, O1, O2, O3, O4"),
            ));
        }
    })
}

/// An explicit observable list, `"X, Z"` or `"X1, Z1, X1 X2"`: Pauli strings separated by
/// commas (qenv checks each string when the environment is built).
pub(crate) fn observable_list(spec: &str) -> Result<Vec<String>> {
    let labels: Vec<String> = spec.split(',').map(|l| l.trim().to_owned()).collect();
    if labels.iter().any(String::is_empty) {
        return Err(ExperimentError::invalid(
            "env.observables",
            format!("`{spec}`: expected Pauli strings separated by commas, e.g. \"X, Y, Z\""),
        ));
    }
    Ok(labels)
}

/// The unchecked environment parameters a section describes: the preset's values with the
/// section's overrides applied.
pub fn env_params(section: &EnvSection) -> Result<qenv::EnvParams> {
    check_keys_apply(section)?;
    let d = section.delta;
    let spec = section.observables.as_deref();
    // A two-qubit spec that names a set picks it; any other spec is an explicit list below.
    let named_set = match (section.preset, spec) {
        (EnvPreset::TwoQubit, Some(spec)) => two_qubit_set(spec).ok(),
        _ => None,
    };
    let mut params = match section.preset {
        EnvPreset::SingleQubit => qenv::presets::single_qubit(d),
        EnvPreset::TwoQubit => qenv::presets::two_qubit(
            d,
            named_set.unwrap_or(qenv::presets::TwoQubitObservables::O),
        ),
        EnvPreset::Qaoa => qenv::presets::qaoa(
            section.n_qubits.unwrap_or(6),
            section.p.unwrap_or(5),
            d,
            section
                .instance_seed
                .unwrap_or(qenv::presets::QAOA6_INSTANCE_SEED),
        ),
        EnvPreset::SpinChain => {
            qenv::presets::spin_chain(section.n_qubits.unwrap_or(2), section.p.unwrap_or(10), d)
        }
        EnvPreset::Custom => crate::custom::params(section)?,
    };
    if let Some(spec) = spec.filter(|_| section.preset != EnvPreset::Custom) {
        if section.preset == EnvPreset::Qaoa {
            // The energy reward's weights follow the ZZ observables one to one.
            return Err(ExperimentError::invalid(
                "env.observables",
                "the QAOA observables are fixed by its energy reward",
            ));
        }
        if named_set.is_none() {
            // The state-transfer reward and the target's coordinates follow the list.
            params.observation.observables = observable_list(spec)?;
            params.observation.mask = qenv::Mask::None;
        }
    }
    params.delta_low = section.delta_low;
    params.delta_power = section.delta_power.unwrap_or(1.0);
    if let Some(p) = section.p {
        if p == 0 {
            return Err(ExperimentError::invalid(
                "env.p",
                "0: the depth must be >= 1 (a problem of 2p steps)",
            ));
        }
        // `custom` refuses `p`; the paper's presets have 2p steps.
        params.steps = p
            .checked_mul(2)
            .ok_or_else(|| ExperimentError::invalid("env.p", format!("{p} is too large")))?;
    }
    if let Some(sigma) = section.sigma {
        match &mut params.reward {
            qenv::RewardParams::StateTransfer { sigma: s } => *s = sigma,
            qenv::RewardParams::ObservedEnergy { sigma: s, .. } => *s = sigma,
        }
    }
    if let Some(shots) = section.shots {
        if shots == 0 || shots > qenv::MAX_SHOTS {
            return Err(ExperimentError::invalid(
                "env.shots",
                format!(
                    "{shots} shots per expectation: must be in 1..={}",
                    qenv::MAX_SHOTS
                ),
            ));
        }
        params.observation.estimator = qenv::Estimator::Shots {
            shots,
            readout_error: section.readout_error.unwrap_or(0.0),
        };
    } else if section.readout_error.is_some() {
        return Err(ExperimentError::invalid(
            "env.readout_error",
            "needs env.shots (finite-shot observations)",
        ));
    }
    if section.random_states {
        if section.initial.is_some() || section.target.is_some() {
            return Err(ExperimentError::invalid(
                "env.random_states",
                "draws the initial and target states per trajectory: remove env.initial and \
                 env.target, or random_states",
            ));
        }
        if params.target.is_none() {
            return Err(ExperimentError::invalid(
                "env.random_states",
                "the QAOA task has no target state",
            ));
        }
        params.initial = qenv::StateSpec::RandomReal;
        params.target = Some(qenv::StateSpec::RandomReal);
    }
    if let Some(a) = section.action_bound {
        if !(a.is_finite() && a > 0.0) {
            return Err(ExperimentError::invalid(
                "env.action_bound",
                format!("must be finite and > 0, got {a}"),
            ));
        }
        params.action_low = -a;
        params.action_high = a;
    }
    match (section.action_low, section.action_high) {
        (None, None) => {}
        (Some(low), Some(high)) => {
            if section.action_bound.is_some() {
                return Err(ExperimentError::invalid(
                    "env.action_low",
                    "give either env.action_bound or env.action_low and env.action_high, not both",
                ));
            }
            if !(low.is_finite() && high.is_finite() && low < high) {
                return Err(ExperimentError::invalid(
                    "env.action_low",
                    format!(
                        "needs finite bounds with action_low < action_high, got [{low}, {high}]"
                    ),
                ));
            }
            params.action_low = low;
            params.action_high = high;
        }
        (Some(_), None) | (None, Some(_)) => {
            return Err(ExperimentError::invalid(
                "env.action_low",
                "give env.action_low and env.action_high together",
            ));
        }
    }
    if let Some(fm) = section.final_measurement {
        params.observation.final_measurement = fm;
    }
    if section.unmasked {
        params.observation.mask = qenv::Mask::None;
    }
    params.observation.goal_conditioned = section.goal_conditioned;
    match (&section.action_offset, section.tqa_offset_dt) {
        (Some(_), Some(_)) => {
            return Err(ExperimentError::invalid(
                "env.tqa_offset_dt",
                "give either env.action_offset or env.tqa_offset_dt, not both",
            ));
        }
        (Some(offset), None) => params.action_offset = offset.clone(),
        (None, Some(dt)) => {
            if !(dt.is_finite() && dt > 0.0 && dt <= qenv::MAX_DURATION) {
                return Err(ExperimentError::invalid(
                    "env.tqa_offset_dt",
                    format!(
                        "{dt}: must be finite, > 0 and at most {}",
                        qenv::MAX_DURATION
                    ),
                ));
            }
            if params.controls.len() != 2 || params.steps % 2 != 0 {
                return Err(ExperimentError::invalid(
                    "env.tqa_offset_dt",
                    "the TQA ramp needs two alternating controls and an even number of steps",
                ));
            }
            params.action_offset = qcontrol::tqa_schedule(params.steps / 2, dt)?;
        }
        (None, None) => {}
    }
    if let Some(scale) = section.action_scale {
        params.action_scale = scale;
    }
    params.decoherence = decoherence(section, params.n_qubits)?;
    params.mismatch = section.mismatch.clone();
    if let Some(method) = section.open_method {
        params.open_method = method;
    }
    if let Some(m) = section.quantum_trajectories {
        params.quantum_trajectories = m;
    }
    Ok(params)
}

/// Refuses keys the section's preset does not read, so a setting is never accepted and
/// silently ignored (`env.n_qubits` on the one-qubit task, say).
fn check_keys_apply(section: &EnvSection) -> Result<()> {
    let preset = section.preset;
    let name = serde_json::to_value(preset)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default();
    let not_here = |key: &str, which: &str| {
        Err(ExperimentError::invalid(
            key,
            format!("does not apply to env.preset = \"{name}\" (only to {which})"),
        ))
    };
    if section.n_qubits.is_some()
        && !matches!(
            preset,
            EnvPreset::Qaoa | EnvPreset::SpinChain | EnvPreset::Custom
        )
    {
        return not_here("env.n_qubits", "qaoa, spin_chain and custom");
    }
    if preset != EnvPreset::Custom
        && let Some(key) = crate::custom::custom_keys(section)
    {
        return not_here(key, "custom");
    }
    if section.instance_seed.is_some() && preset != EnvPreset::Qaoa {
        return not_here("env.instance_seed", "qaoa");
    }
    Ok(())
}

/// The per-qubit coherence times of `env.t1` and `env.t2` (empty when neither is set),
/// checked the way qsim checks them, with the error naming the key.
fn decoherence(section: &EnvSection, n: usize) -> Result<Vec<qsim::CoherenceTimes>> {
    if section.t1.is_none() && section.t2.is_none() {
        return Ok(Vec::new());
    }
    let t1 = match &section.t1 {
        Some(t) => Some(t.per_qubit("env.t1", n)?),
        None => None,
    };
    let t2 = match &section.t2 {
        Some(t) => Some(t.per_qubit("env.t2", n)?),
        None => None,
    };
    let times: Vec<qsim::CoherenceTimes> = (0..n)
        .map(|q| qsim::CoherenceTimes {
            t1: t1.as_ref().map(|v| v[q]),
            t2: t2.as_ref().map(|v| v[q]),
        })
        .collect();
    if let Err(e) = qsim::Decoherence::per_qubit(n, &times) {
        let key = match e {
            qsim::QsimError::InvalidCoherenceTime { name: "T1", .. } => "env.t1",
            _ => "env.t2",
        };
        return Err(ExperimentError::invalid(key, e.to_string()));
    }
    Ok(times)
}

/// The checked environment configuration a section describes.
pub fn env_config(section: &EnvSection) -> Result<qenv::EnvConfig> {
    check_params(&env_params(section)?)
}

/// `params.check()`, with an error of `env.mismatch` naming its key as a configuration
/// spells it.
pub fn check_params(params: &qenv::EnvParams) -> Result<qenv::EnvConfig> {
    params.check().map_err(|e| match e {
        // The key as a configuration spells it.
        qenv::QenvError::InvalidMismatch { field, reason } => {
            ExperimentError::invalid(format!("env.mismatch.{field}"), reason)
        }
        e @ qenv::QenvError::InvalidQuantumTrajectories { .. } => {
            ExperimentError::invalid("env.quantum_trajectories", e.to_string())
        }
        e => e.into(),
    })
}

/// The name of the headline metric of an environment family.
pub fn metric_name(section: &EnvSection) -> &'static str {
    match section.preset {
        EnvPreset::Qaoa => "approximation ratio",
        EnvPreset::Custom if section.cost.is_some() && section.target.is_none() => {
            "approximation ratio"
        }
        _ => "fidelity",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;

    #[test]
    fn a_strength_spread_reaches_the_environment_and_is_checked_there() {
        let load = |set: &[&str]| presets::load_with("two_qubit_quick", set);
        let config = load(&["env.delta=0.2", "env.delta_low=0.1"]).unwrap();
        let mut env = qenv::ControlEnv::new(env_config(&config.env).unwrap()).unwrap();
        let strengths: Vec<f64> = (0..20)
            .map(|seed| {
                qenv::Env::reset(&mut env, seed).unwrap();
                env.strength()
            })
            .collect();
        assert!(strengths.iter().all(|d| (0.1..0.2).contains(d)));
        assert!(strengths.iter().any(|&d| d != strengths[0]));
        // The lower end above the upper one: qenv's typed error, named in the message, when
        // the configuration is loaded.
        let err = load(&["env.delta=0.2", "env.delta_low=0.3"]).unwrap_err();
        assert!(err.to_string().contains("[0.3, 0.2]"), "{err}");
        // The law's power reaches qenv: same seeds, strengths mapped by u -> u^(1/2).
        let skewed = load(&["env.delta=0.2", "env.delta_low=0.1", "env.delta_power=2"]).unwrap();
        let mut env = qenv::ControlEnv::new(env_config(&skewed.env).unwrap()).unwrap();
        for (seed, d) in strengths.iter().enumerate() {
            qenv::Env::reset(&mut env, seed as u64).unwrap();
            let u = (d - 0.1) / 0.1;
            assert!((env.strength() - (0.1 + 0.1 * u.sqrt())).abs() < 1e-12);
        }
        // A power without a spread is refused, naming the key.
        let err = load(&["env.delta=0.2", "env.delta_power=2"]).unwrap_err();
        assert!(err.to_string().contains("delta_power"), "{err}");
        // The model-based baselines work at one strength and say so.
        let opts =
            crate::baselines::BaselineOptions::new(crate::baselines::BaselineMethod::RobustGrape);
        let err = crate::baselines::run(&config, &opts).unwrap_err();
        assert!(err.to_string().contains("env.delta_low"), "{err}");
    }

    #[test]
    fn keys_a_preset_does_not_read_are_refused() {
        for (preset, set, key) in [
            ("single_qubit_quick", "env.n_qubits=3", "env.n_qubits"),
            ("two_qubit_quick", "env.n_qubits=2", "env.n_qubits"),
            (
                "two_qubit_quick",
                "env.instance_seed=3",
                "env.instance_seed",
            ),
        ] {
            let e = presets::load_with(preset, &[set]).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains("does not apply"), "{e}");
        }
        assert!(presets::load_with("qaoa6_quick", &["env.instance_seed=3"]).is_ok());
    }

    #[test]
    fn observables_by_name_or_as_a_list() {
        let params = |preset: &str, set: &[&str]| env_params(&presets::load_with(preset, set)?.env);
        let paper = params("single_qubit_quick", &[]).unwrap();
        assert_eq!(paper.observation.observables, ["X", "Z"]);
        let full = params("single_qubit_quick", &["env.observables=\"X, Y,Z\""]).unwrap();
        assert_eq!(full.observation.observables, ["X", "Y", "Z"]);
        let env = full.check().unwrap();
        assert_eq!(env.observation().len(), 3);
        let o1 = params("two_qubit_quick", &["env.observables=O1"]).unwrap();
        assert_eq!(o1.observation.observables.len(), 4);
        let listed = params("two_qubit_quick", &["env.observables=\"X1 X2, Z1 Z2\""]).unwrap();
        assert_eq!(listed.observation.observables, ["X1 X2", "Z1 Z2"]);
        for (preset, bad) in [
            ("single_qubit_quick", "env.observables=\"X,,Z\""),
            ("qaoa6_quick", "env.observables=\"Z1 Z2\""),
        ] {
            let err = params(preset, &[bad]).unwrap_err();
            assert!(err.to_string().contains("env.observables"), "{err}");
        }
        // A malformed Pauli string, or the identity, is qenv's typed error when the
        // configuration is loaded.
        for bad in ["env.observables=\"X, Q\"", "env.observables=I"] {
            let err = params("single_qubit_quick", &[bad])
                .unwrap_err()
                .to_string();
            assert!(err.contains("observable"), "{bad}: {err}");
        }
    }

    #[test]
    fn a_zero_depth_is_named_as_the_depth() {
        // Loading checks the environment: the error comes from env_params.
        let err = presets::load_with("qaoa6_quick", &["env.p=0"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("env.p") && err.contains(">= 1"), "{err}");
    }

    #[test]
    fn action_offsets_from_a_list_or_the_tqa_ramp() {
        let params = |set: &[&str]| env_params(&presets::load_with("qaoa6_quick", set)?.env);
        assert!(params(&[]).unwrap().action_offset.is_empty());
        // p = 5, dt = 0.5: gamma_i = (i - 1/2)/5 * 0.5, beta_i = 0.5 - gamma_i.
        let ramp = params(&["env.tqa_offset_dt=0.5"]).unwrap().action_offset;
        let expected = [0.05, 0.45, 0.15, 0.35, 0.25, 0.25, 0.35, 0.15, 0.45, 0.05];
        assert_eq!(ramp.len(), 10);
        for (a, b) in ramp.iter().zip(expected) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        let list =
            params(&["env.action_offset=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]"]);
        assert_eq!(list.unwrap().action_offset[9], 0.9);
        let both = params(&["env.tqa_offset_dt=0.5", "env.action_offset=[0.0]"]);
        assert!(both.unwrap_err().to_string().contains("tqa_offset_dt"));
        let scaled = params(&["env.tqa_offset_dt=0.5", "env.action_scale=0.1"]).unwrap();
        assert_eq!(scaled.action_scale, 0.1);
        assert!((scaled.applied_duration(0, 2.0) - (ramp[0] + 0.2)).abs() < 1e-15);
        assert_eq!(params(&[]).unwrap().action_scale, 1.0);
        assert!(
            params(&["env.action_scale=0"]).is_err(),
            "a zero scale is refused when loaded"
        );
        // A list of the wrong length is qenv's typed error when loaded.
        let err = params(&["env.action_offset=[0.1, 0.2]"]).unwrap_err();
        assert!(err.to_string().contains("action offsets"), "{err}");
    }

    #[test]
    fn asymmetric_action_bounds_reach_the_environment_and_bad_ones_are_refused() {
        let params = |set: &[&str]| env_params(&presets::load_with("qaoa6", set)?.env);
        let paper = params(&[]).unwrap();
        assert_eq!((paper.action_low, paper.action_high), (-5.0, 5.0));
        let boxed = params(&["env.action_low=0", "env.action_high=1"]).unwrap();
        assert_eq!((boxed.action_low, boxed.action_high), (0.0, 1.0));
        let config = boxed.check().unwrap();
        assert_eq!(config.spec().action_low, [0.0]);
        assert_eq!(config.spec().action_high, [1.0]);
        for (set, key) in [
            (&["env.action_low=0"][..], "together"),
            (&["env.action_high=1"][..], "together"),
            (&["env.action_low=1", "env.action_high=1"][..], "[1, 1]"),
            (&["env.action_low=2", "env.action_high=1"][..], "[2, 1]"),
            (&["env.action_low=0", "env.action_high=inf"][..], "finite"),
            (
                &[
                    "env.action_low=0",
                    "env.action_high=1",
                    "env.action_bound=2",
                ][..],
                "not both",
            ),
        ] {
            let err = params(set).unwrap_err().to_string();
            assert!(
                err.contains(key) && err.contains("env.action_low"),
                "{set:?}: {err}"
            );
        }
    }

    #[test]
    fn final_measurement_override_reaches_the_environment() {
        let fm_of = |preset: &str, set: &[&str]| {
            let cfg = presets::load_with(preset, set).unwrap();
            env_config(&cfg.env)
                .unwrap()
                .observation()
                .final_measurement()
        };
        let fm = |set: &[&str]| fm_of("qaoa6", set);
        // The paper preset keeps the paper's rule unless told otherwise; the quick preset
        // (the main job) uses the telescoping one.
        assert_eq!(fm(&[]), qenv::FinalMeasurement::FullBeforeAndAfter);
        assert_eq!(fm_of("qaoa6_quick", &[]), qenv::FinalMeasurement::FullAfter);
        assert_eq!(
            fm(&["env.final_measurement=full_after"]),
            qenv::FinalMeasurement::FullAfter
        );
        assert_eq!(
            fm(&["env.final_measurement=masked"]),
            qenv::FinalMeasurement::Masked
        );
        let err = presets::load_with("qaoa6_quick", &["env.final_measurement=sometimes"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("full_after"), "{err}");
    }
}
