//! Conformance of the Qiskit Aer reference device (`devices/qiskit_aer/device.py`) with the
//! in-process simulator, episode by episode on the same perturbations (the device is handed
//! qsim's, `DeviceOptions::share_perturbation`):
//!
//! - noise off, exact expectations: the same measurements, rewards and fidelities or
//!   energies to 1e-9 on the one-qubit, two-qubit and QAOA6 presets;
//! - T1/T2 on: the device's exact Lindblad channel per step agrees with qsim's open-system
//!   model to 1e-6 (measurements, fidelity, purity);
//! - shots and readout error: the estimates are unbiased within their standard error.
//!
//! Needs `python3` with the packages of `devices/qiskit_aer/requirements.txt`; without them
//! the tests pass with a note on stderr, unless `QRL_REQUIRE_QISKIT=1` (as `.ci/run` sets
//! it) makes a missing device a failure.

use std::time::Duration;

use qdevice::{DeviceOptions, ProcessDevice};
use qenv::{Backend, ControlEnv, Env, EnvConfig, EnvParams, QsimBackend, presets};
use qsim::{CoherenceTimes, PauliString, StateVector};

/// The device's command with `flags`, or `None` (test skipped) when Aer is not installed.
fn aer(flags: &str) -> Option<DeviceOptions> {
    let available = std::process::Command::new("python3")
        .args(["-c", "import qiskit, qiskit_aer, scipy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !available {
        assert!(
            std::env::var_os("QRL_REQUIRE_QISKIT").is_none(),
            "QRL_REQUIRE_QISKIT is set but python3 cannot import qiskit, qiskit_aer and scipy: \
             pip install -r devices/qiskit_aer/requirements.txt"
        );
        eprintln!("qiskit-aer not installed: conformance test skipped");
        return None;
    }
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../devices/qiskit_aer/device.py"
    );
    let mut options = DeviceOptions::new(format!("python3 {script} {flags}"));
    options.timeout = Duration::from_secs(120);
    options.share_perturbation = true;
    Some(options)
}

/// A fixed, varied action sequence inside the bounds (no randomness to seed).
fn action(t: usize, episode: u64) -> f64 {
    let x = ((t as f64 + 1.0) * 1.7 + episode as f64 * 0.61).sin();
    3.0 * x
}

/// Runs `episodes` episodes on the simulator and on the device and compares everything the
/// agent and the evaluation see.
fn compare(config: EnvConfig, options: DeviceOptions, episodes: u64, tol: f64) {
    let mut sim = ControlEnv::new(config.clone()).unwrap();
    let device = ProcessDevice::spawn(options, &config).unwrap();
    let mut dev = ControlEnv::with_backend(config, device).unwrap();
    let close = |what: &str, a: f64, b: f64| {
        assert!((a - b).abs() <= tol, "{what}: simulator {a} vs device {b}");
    };
    let close_opt = |what: &str, a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => close(what, a, b),
        (None, None) => {}
        _ => panic!("{what}: simulator {a:?} vs device {b:?}"),
    };
    for episode in 1..=episodes {
        let seed = 1000 + episode;
        sim.reset(seed).unwrap();
        dev.reset(seed).unwrap();
        let mut t = 0;
        loop {
            let (ms, md) = (sim.last_measurement(), dev.last_measurement());
            assert_eq!(ms.real, md.real);
            for (i, (a, b)) in ms.values.iter().zip(&md.values).enumerate() {
                if ms.real[i] {
                    close(&format!("episode {episode} t {t} value {i}"), *a, *b);
                }
            }
            let (ps, pd) = (sim.privileged(), dev.privileged());
            close_opt("fidelity", ps.fidelity, pd.fidelity);
            close_opt("energy", ps.energy, pd.energy);
            close_opt("purity", ps.purity, pd.purity);
            if sim.is_done() {
                break;
            }
            let a = action(t, episode);
            let (s, d) = (sim.step(&[a]).unwrap(), dev.step(&[a]).unwrap());
            close(
                &format!("episode {episode} t {t} reward"),
                s.reward,
                d.reward,
            );
            assert_eq!(s.terminated, d.terminated);
            t += 1;
        }
    }
}

#[test]
fn closed_exact_one_qubit_two_qubit_and_qaoa6_match_to_1e9() {
    let Some(options) = aer("") else { return };
    compare(
        presets::single_qubit(0.1).check().unwrap(),
        options.clone(),
        3,
        1e-9,
    );
    compare(
        presets::two_qubit(0.05, Default::default())
            .check()
            .unwrap(),
        options.clone(),
        2,
        1e-9,
    );
    compare(presets::qaoa6(0.1).check().unwrap(), options, 1, 1e-9);
}

fn with_times(mut params: EnvParams, times: Vec<CoherenceTimes>) -> EnvConfig {
    params.decoherence = times;
    params.check().unwrap()
}

#[test]
fn t1_t2_match_qsim_lindblad_to_1e6() {
    let Some(one) = aer("--t1 20 --t2 10") else {
        return;
    };
    compare(
        with_times(
            presets::single_qubit(0.1),
            vec![CoherenceTimes::new(20.0, 10.0)],
        ),
        one,
        2,
        1e-6,
    );
    let Some(two) = aer("--t1 100,80 --t2 50,60") else {
        return;
    };
    compare(
        with_times(
            presets::two_qubit(0.05, Default::default()),
            vec![
                CoherenceTimes::new(100.0, 50.0),
                CoherenceTimes::new(80.0, 60.0),
            ],
        ),
        two,
        1,
        1e-6,
    );
}

#[test]
fn shot_estimates_with_readout_error_are_unbiased() {
    let readout: f64 = 0.02;
    let Some(options) = aer(&format!("--readout {readout} --t1 100 --t2 50 --seed 5")) else {
        return;
    };
    let mut params = presets::two_qubit(0.05, Default::default());
    params.decoherence = vec![CoherenceTimes::new(100.0, 50.0); 2];
    let config = params.check().unwrap();
    let mut sim = QsimBackend::new(&config).unwrap();
    let mut dev = ProcessDevice::spawn(options, &config).unwrap();
    let initial = StateVector::zero(2).unwrap();
    let seed = 77;
    sim.start_episode(seed, &initial).unwrap();
    dev.start_episode(seed, &initial).unwrap();
    for (t, a) in [0.7, -1.3, 2.1].into_iter().enumerate() {
        sim.apply(t % 2, a).unwrap();
        dev.apply(t % 2, a).unwrap();
    }
    let observables: Vec<PauliString> = ["XI", "ZI", "IZ", "ZZ", "XX", "YY"]
        .iter()
        .map(|l| PauliString::parse(l, 2).unwrap())
        .collect();
    let mut exact = vec![0.0; observables.len()];
    sim.measure(&observables, None, &mut exact).unwrap();
    let (shots, batches) = (2000u64, 25);
    let mut mean = vec![0.0; observables.len()];
    let mut estimate = vec![0.0; observables.len()];
    for _ in 0..batches {
        let readout_spent = dev
            .measure(&observables, Some(shots), &mut estimate)
            .unwrap();
        assert_eq!(
            readout_spent,
            qenv::Readout::Estimated {
                shots: shots * observables.len() as u64,
                circuits: observables.len() as u64
            }
        );
        for (m, e) in mean.iter_mut().zip(&estimate) {
            *m += e / batches as f64;
        }
    }
    let n = (shots * batches) as f64;
    for (i, p) in observables.iter().enumerate() {
        // Readout flips each measured qubit with probability e: the parity's mean is damped
        // by (1 - 2e)^weight.
        let weight = p.to_string().chars().filter(|&c| c != 'I').count() as i32;
        let expected = exact[i] * (1.0 - 2.0 * readout).powi(weight);
        let se = ((1.0 - expected * expected) / n).sqrt();
        assert!(
            (mean[i] - expected).abs() < 4.5 * se + 1e-12,
            "{p}: mean {} vs expected {expected} (standard error {se})",
            mean[i]
        );
    }
}
