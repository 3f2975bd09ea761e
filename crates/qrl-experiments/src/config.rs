//! Experiment configuration: TOML files, shipped presets and `--set key=value` overrides.
//!
//! A configuration is read as TOML, overridden key by key, and only then deserialised
//! into [`ExperimentConfig`] with `deny_unknown_fields` everywhere, so a misspelt key in
//! a file or an override is an error that names the key instead of being silently ignored.

use serde::{Deserialize, Serialize};

use crate::error::{ExperimentError, Result};

/// Which environment family a run uses (the experiments of the paper).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EnvPreset {
    /// 1-qubit state transfer (paper Section IV.A, eq. 8-9).
    SingleQubit,
    /// 2-qubit spin chain (paper Section IV.B, eq. 15-22).
    TwoQubit,
    /// Weighted all-to-all QAOA (paper Section IV.C, eq. 6-1 to 6-5); 6 qubits by default.
    Qaoa,
    /// N-qubit Ising spin chain state transfer (eq. 12-14) for any N.
    SpinChain,
    /// A problem written in the section itself (beyond the paper): `controls`, `steps`,
    /// `initial`, and `target` or `cost` (see [`EnvSection`]).
    Custom,
}

/// A coherence time in a configuration: one value for every qubit, or one per qubit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum TimesField {
    /// The same time for every qubit.
    All(f64),
    /// One time per qubit, qubit 1 first.
    PerQubit(Vec<f64>),
}

impl TimesField {
    /// The time of each of `n` qubits, or an error naming `key` for a list of another
    /// length.
    pub fn per_qubit(&self, key: &str, n: usize) -> Result<Vec<f64>> {
        match self {
            Self::All(t) => Ok(vec![*t; n]),
            Self::PerQubit(v) if v.len() == n => Ok(v.clone()),
            Self::PerQubit(v) => Err(ExperimentError::invalid(
                key,
                format!("{} values for {n} qubits", v.len()),
            )),
        }
    }
}

/// An initial or target state in a configuration: a label (`"010"`, `"+-0"`: see
/// `qsim::StateVector::from_label`) or amplitudes `[[re, im], ...]` (normalised when
/// loaded).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StateField {
    /// One character per qubit, qubit 1 first, from `0 1 + - r l`.
    Label(String),
    /// `2^N` complex amplitudes as `[re, im]` pairs, in basis order (qubit 1 the most
    /// significant bit).
    Amplitudes(Vec<[f64; 2]>),
}

/// The environment section (`[env]`) of a configuration.
///
/// Fields left out take the preset's values (the paper's, where it gives them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvSection {
    /// The environment family.
    pub preset: EnvPreset,
    /// Perturbation strength `d` of `H(d) = H + d H~` (paper Section IV.A); with
    /// `delta_low`, the upper end of a spread.
    pub delta: f64,
    /// A spread of strengths (beyond the paper): each trajectory draws its `d` uniformly
    /// from `[delta_low, delta]` (see `qenv::EnvParams::delta_low`). Absent: every
    /// trajectory has `d = delta`. `qrl eval --delta D` tests at the one strength `D`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_low: Option<f64>,
    /// The law of a spread (beyond the paper): `d = delta_low + (delta - delta_low)
    /// u^(1/k)`, `u ~ U[0, 1)`, `k` this power, so the density rises as `(d -
    /// delta_low)^(k - 1)` towards `delta` (see `qenv::EnvParams::delta_power`). Absent or 1:
    /// uniform. Needs `delta_low`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_power: Option<f64>,
    /// Number of qubits (`qaoa`, `spin_chain` and `custom` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_qubits: Option<usize>,
    /// Control depth `p`: the trajectory has `2p` steps (the paper's presets; `custom`
    /// problems give `steps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p: Option<usize>,
    /// Relaxation time `T1` of amplitude damping while the controls act (beyond the paper),
    /// in the units of the durations: one value for every qubit or a list per qubit.
    /// Absent, with `t2` absent too: the paper's closed system. With `t2` alone: pure
    /// dephasing only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t1: Option<TimesField>,
    /// Coherence time `T2` (`T2 <= 2 T1`); absent with `t1` given: `T2 = 2 T1`, no pure
    /// dephasing. Dephasing at `gamma_phi = 1/T2 - 1/(2 T1)` (qsim's model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t2: Option<TimesField>,
    /// How an open system (`t1`/`t2`) is simulated: `"density"` (exact density matrices, at
    /// most 6 qubits), `"trajectories"` (the mean over `quantum_trajectories` Monte Carlo
    /// wave-function trajectories, at most 12 qubits) or `"auto"` (absent: density matrices
    /// up to 4 qubits, trajectories beyond); see `qenv::OpenMethod`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub open_method: Option<qenv::OpenMethod>,
    /// Quantum trajectories per episode on trajectories (absent: 100): every expectation
    /// and privileged metric is their mean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantum_trajectories: Option<usize>,
    /// (`custom`) Steps per trajectory `T`: step `t` applies control `(t - 1) mod K`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// (`custom`) The control Hamiltonians `H_0, ..., H_{K-1}`, each a Pauli sum such as
    /// `"-1 Z1 Z2 - 1 Z2 Z3"` (`qsim::PauliSum::parse`). Each gets its own perturbation
    /// `d H~_k`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controls: Option<Vec<String>>,
    /// (`custom`) The initial state; absent: `|0...0>`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial: Option<StateField>,
    /// (`custom`) The target state of a state-transfer task (the fidelity is the metric).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<StateField>,
    /// (`custom`) Instead of a target, an energy task's cost `H_C` as a Pauli sum: the reward
    /// is the drop of the observed energy (the observables' cost coefficients as weights),
    /// the metric the approximation ratio `1 - (E - E_min)/(E_max - E_min)`. Beside a
    /// target, the cost gives the reward and the target the metric (the fidelity).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cost: Option<String>,
    /// Seed of the QAOA instance weights `w_jk ~ U(0,1)`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instance_seed: Option<u64>,
    /// Observables: a two-qubit set by name, `O`, `O1`, `O2`, `O3` or `O4` (eq. 18-22), or,
    /// for every state-transfer preset, an explicit list of Pauli strings separated by
    /// commas (`"X, Y, Z"`, `"X1, Z1, Z1 Z2"`) that replaces the preset's (the reward and the
    /// target's coordinates follow it; beyond the paper). Absent: the preset's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observables: Option<String>,
    /// Reward scale `sigma`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma: Option<f64>,
    /// Finite-shot observations: shots per expectation (absent = exact expectations).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shots: Option<u64>,
    /// Symmetric readout-error probability for finite-shot observations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub readout_error: Option<f64>,
    /// Symmetric action bound `A`: durations are confined to `[-A, A]` (the paper: 5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_bound: Option<f64>,
    /// Lower end of asymmetric action bounds `[action_low, action_high]` (beyond the paper;
    /// give both, and not with `action_bound`). The actor's `tanh` output is mapped affinely
    /// onto the bounds, so its zero output plays their middle (0.5 per step for `[0, 1]`,
    /// the QAOA quick preset's non-negative durations of at most one unit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_low: Option<f64>,
    /// Upper end of asymmetric action bounds (see `action_low`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_high: Option<f64>,
    /// How the last step is measured (`masked`, `full_before_and_after`: the paper's QAOA
    /// rule, or `full_after`: only `o_{2p+1}` in full, so the observed-energy rewards
    /// telescope to the final energy; see [`qenv::FinalMeasurement`]). Absent: the preset's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_measurement: Option<qenv::FinalMeasurement>,
    /// Residual control on a reference schedule (beyond the paper): step `t` applies
    /// `action_offset[t-1] + a_t` (one entry per step; see `qenv::EnvParams::action_offset`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_offset: Option<Vec<f64>>,
    /// Residual control on the TQA ramp of time step `dt` (qcontrol's `tqa_schedule`:
    /// `gamma_i = ((i - 1/2)/p) dt`, `beta_i = (1 - (i - 1/2)/p) dt`), a model-free warm
    /// start for QAOA; exclusive with `action_offset`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tqa_offset_dt: Option<f64>,
    /// Durations per unit of action (see `qenv::EnvParams::action_scale`; absent: 1, the
    /// paper's): step `t` applies `offset[t-1] + action_scale a_t`. Bounds, exploration and
    /// smoothing noise and the action penalty are in action units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_scale: Option<f64>,
    /// Make every observed coordinate a real measurement (no `U(-1,1)` noise masking): an
    /// ablation of the QAOA task's 60 % real observations (eq. 6-5).
    #[serde(default)]
    pub unmasked: bool,
    /// Draw initial and target states per trajectory (eq. 10-11, Fig. 7b).
    #[serde(default)]
    pub random_states: bool,
    /// Append the observed coordinates of the target to the observation.
    #[serde(default)]
    pub goal_conditioned: bool,
    /// Model mismatch of the in-process simulator (beyond the paper): a table `[env.mismatch]`
    /// of `detuning`, `detuning_spread`, `detuning_drift`, `amplitude`, `amplitude_spread`,
    /// `zz`, `zz_spread` (see `qenv::MismatchParams`; `--set env.mismatch.detuning=[0.05]`).
    /// Control `k` then runs as `a_k H_k + d H~_k + sum_q delta_q Z_q + zz sum_q Z_q
    /// Z_{q+1}`; spreads draw each episode's values (domain randomisation). Absent: the
    /// stated model is the truth. Not with a device, which has its own physics.
    #[serde(default, skip_serializing_if = "qenv::MismatchParams::is_none")]
    pub mismatch: qenv::MismatchParams,
}

impl EnvSection {
    /// The perturbation strength for tables and labels: `0.1`, `0-0.2` for a uniform
    /// spread, `0-0.2 (power 2)` for a skewed one.
    pub fn strength_label(&self) -> String {
        strength_label(self.delta, self.delta_low, self.delta_power)
    }
}

/// `delta`, or `low-delta` for a spread of strengths, followed by ` (power k)` when the
/// spread's law is not uniform (tables and plot labels).
pub fn strength_label(delta: f64, delta_low: Option<f64>, delta_power: Option<f64>) -> String {
    match (delta_low, delta_power) {
        (Some(low), Some(k)) if k != 1.0 => format!("{low}-{delta} (power {k})"),
        (Some(low), _) => format!("{low}-{delta}"),
        (None, _) => delta.to_string(),
    }
}

/// The training section (`[train]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSection {
    /// Number of training trajectories (the paper: 20 000; absent: 4 000).
    #[serde(default = "default_train_trajectories")]
    pub trajectories: usize,
    /// Trajectories per epoch for the per-epoch averages (the paper: 200, or 400 for QAOA).
    #[serde(default = "default_epoch_trajectories")]
    pub epoch_trajectories: usize,
    /// Save a resumable checkpoint every this many trajectories (0: only at the end).
    #[serde(default)]
    pub checkpoint_every: usize,
    /// Write one JSONL record per trajectory (epochs are always logged).
    #[serde(default = "default_true")]
    pub log_trajectories: bool,
    /// Environment steps with uniformly random actions before the policy acts (LSTM-TD3:
    /// 10 000).
    #[serde(default = "default_start_steps")]
    pub start_steps: usize,
    /// Environment steps before the first update (LSTM-TD3: 1 000).
    #[serde(default = "default_update_after")]
    pub update_after: usize,
    /// Updates come in blocks every `update_every` environment steps (LSTM-TD3: 50).
    #[serde(default = "default_update_every")]
    pub update_every: usize,
    /// Agent updates per environment step (LSTM-TD3 and the paper: 1).
    #[serde(default = "default_one")]
    pub updates_per_step: f64,
    /// Learning-rate schedule over the run (beyond the paper, which keeps both rates
    /// constant): `constant`, `linear` or `cosine` from the configured `agent.actor_lr` /
    /// `agent.critic_lr` down to `lr_final_fraction` of them at the last trajectory.
    #[serde(default)]
    pub lr_schedule: LrSchedule,
    /// The fraction of the configured learning rates a `linear` or `cosine` schedule ends
    /// at (in `(0, 1]`; unused by `constant`).
    #[serde(default = "default_lr_final_fraction")]
    pub lr_final_fraction: f64,
    /// Policy selection by validation (beyond the paper, which keeps the last policy):
    /// every this many trajectories, and at the end, the current policy runs without
    /// exploration noise on `select_trajectories` validation perturbations, and the run
    /// exports the policy that scores best by `select_by` (`selection.json` records every
    /// round; the last policy is kept as `policy_last.safetensors`). 0: off, the last
    /// policy is the run's.
    #[serde(default)]
    pub select_every: usize,
    /// What the selection maximises: `return` (the mean return, from the agent's
    /// observations alone) or `metric` (the mean privileged metric, fidelity or
    /// approximation ratio, as a final-state tomography or fidelity estimate on the
    /// validation runs would measure it in a lab; never a training signal).
    #[serde(default)]
    pub select_by: SelectBy,
    /// Validation trajectories per selection round (with `select_every > 0`).
    #[serde(default = "default_select_trajectories")]
    pub select_trajectories: usize,
    /// Seed of the validation perturbations: kept apart from training, and required to
    /// differ from `eval.seed`, so the evaluation never scores the trajectories the
    /// selection saw.
    #[serde(default = "default_select_seed")]
    pub select_seed: u64,
}

/// The training of a configuration that has no `[train]` (a problem file with `name`, `seed`
/// and `[env]` alone): every field's own default, as when a `[train]` table leaves it out
/// (4 000 trajectories in epochs of 200, a checkpoint at the end).
impl Default for TrainSection {
    fn default() -> Self {
        Self {
            trajectories: default_train_trajectories(),
            epoch_trajectories: default_epoch_trajectories(),
            checkpoint_every: 0,
            log_trajectories: default_true(),
            start_steps: default_start_steps(),
            update_after: default_update_after(),
            update_every: default_update_every(),
            updates_per_step: default_one(),
            lr_schedule: LrSchedule::default(),
            lr_final_fraction: default_lr_final_fraction(),
            select_every: 0,
            select_by: SelectBy::default(),
            select_trajectories: default_select_trajectories(),
            select_seed: default_select_seed(),
        }
    }
}

/// What policy selection maximises ([`TrainSection::select_by`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectBy {
    /// The mean return: rewards are functions of the observations.
    #[default]
    Return,
    /// The mean privileged metric (fidelity or approximation ratio).
    Metric,
}

impl SelectBy {
    /// The name used in files (`"return"`, `"metric"`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Return => "return",
            Self::Metric => "metric",
        }
    }
}

fn default_select_trajectories() -> usize {
    200
}

fn default_select_seed() -> u64 {
    0x5E1E_C7ED
}

pub use rl_core::{LrSchedule, MAX_UPDATES_PER_STEP};

impl TrainSection {
    /// The training loop's settings (`rl-core`'s), unchecked.
    pub fn trainer_params(&self) -> rl_core::TrainerParams {
        rl_core::TrainerParams {
            trajectories: self.trajectories,
            epoch_trajectories: self.epoch_trajectories,
            start_steps: self.start_steps,
            update_after: self.update_after,
            update_every: self.update_every,
            updates_per_step: self.updates_per_step,
            lr_schedule: self.lr_schedule,
            lr_final_fraction: self.lr_final_fraction,
        }
    }

    /// The checked loop settings: the ranges serde cannot check, with the error naming the
    /// key (`train.trajectories`, ...).
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] naming the key.
    pub fn trainer_config(&self) -> Result<rl_core::TrainerConfig> {
        self.trainer_params().check().map_err(|e| match e {
            rl_core::RlError::InvalidConfig { field, reason } => {
                ExperimentError::invalid(format!("train.{field}"), reason)
            }
            other => other.into(),
        })
    }

    /// Checks ranges that serde cannot (see [`TrainSection::trainer_config`]).
    ///
    /// # Errors
    /// As [`TrainSection::trainer_config`]; [`ExperimentError::InvalidValue`] naming
    /// `train.select_trajectories` when selection is on with no validation trajectories.
    pub fn validate(&self) -> Result<()> {
        if self.select_every > 0 && self.select_trajectories == 0 {
            return Err(ExperimentError::invalid(
                "train.select_trajectories",
                "must be > 0 when train.select_every is set",
            ));
        }
        if self.select_every > 0 {
            check_episode_count("train.select_trajectories", self.select_trajectories)?;
        }
        self.trainer_config().map(|_| ())
    }
}

fn default_lr_final_fraction() -> f64 {
    0.1
}

/// The evaluation section (`[eval]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSection {
    /// Number of evaluation trajectories, each with a fresh perturbation (absent: 1 000).
    #[serde(default = "default_eval_trajectories")]
    pub trajectories: usize,
    /// Seed of the evaluation perturbations (kept apart from training seeds; absent:
    /// 424 242, every preset's).
    #[serde(default = "default_eval_seed")]
    pub seed: u64,
    /// Environments stepped together (rayon) during evaluation.
    #[serde(default = "default_eval_batch")]
    pub batch: usize,
}

/// The evaluation of a configuration that has no `[eval]`: 1 000 trajectories from seed
/// 424 242 (every preset's), batches of the default size.
impl Default for EvalSection {
    fn default() -> Self {
        Self {
            trajectories: default_eval_trajectories(),
            seed: default_eval_seed(),
            batch: default_eval_batch(),
        }
    }
}

fn default_true() -> bool {
    true
}

fn default_train_trajectories() -> usize {
    4000
}

fn default_epoch_trajectories() -> usize {
    200
}

fn default_eval_trajectories() -> usize {
    1000
}

fn default_eval_seed() -> u64 {
    424_242
}

fn default_one() -> f64 {
    1.0
}

fn default_start_steps() -> usize {
    10_000
}

fn default_update_after() -> usize {
    1_000
}

fn default_update_every() -> usize {
    50
}

/// The keys that moved from `[agent]` to `[train]`: the training loop's settings, which the
/// agent never reads.
const MOVED_TO_TRAIN: [&str; 3] = ["start_steps", "update_after", "update_every"];

/// An error naming a moved key, so a configuration written for an older layout says how to
/// convert itself.
fn check_moved_keys(origin: &str, table: &toml::Table) -> Result<()> {
    if let Some(toml::Value::Table(agent)) = table.get("agent")
        && let Some(key) = MOVED_TO_TRAIN.iter().find(|k| agent.contains_key(**k))
    {
        return Err(ExperimentError::Config {
            origin: origin.to_owned(),
            message: format!(
                "`agent.{key}` is now `train.{key}` (a setting of the training loop, not of the agent): move it to the [train] section"
            ),
        });
    }
    Ok(())
}

fn default_eval_batch() -> usize {
    500
}

/// The device section (`[device]`): an out-of-process backend that stands behind the
/// environment instead of the in-process simulator (`docs/device-protocol.md`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceSection {
    /// The command that starts the device, e.g.
    /// `"python3 devices/qiskit_aer/device.py --t1 100 --t2 50"`; absent: no device.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
    /// Seconds one reply may take before the device is given up.
    #[serde(default = "default_device_timeout")]
    pub timeout_s: f64,
    /// Device processes an evaluation runs side by side (each plays one trajectory at a
    /// time); training uses one.
    #[serde(default = "default_device_processes")]
    pub processes: usize,
}

fn default_device_timeout() -> f64 {
    120.0
}

fn default_device_processes() -> usize {
    1
}

impl Default for DeviceSection {
    fn default() -> Self {
        Self {
            command: None,
            timeout_s: default_device_timeout(),
            processes: default_device_processes(),
        }
    }
}

impl DeviceSection {
    /// True when no device is set and the other fields are their defaults (the section
    /// is left out of written configurations).
    pub fn is_simulator(&self) -> bool {
        self == &Self::default()
    }

    /// Checks the fields.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] naming `device.command`, `device.timeout_s` or
    /// `device.processes`.
    pub fn validate(&self) -> Result<()> {
        let unusable = |c: &String| shlex::split(c).is_none_or(|w| w.is_empty());
        if self.command.as_ref().is_some_and(unusable) {
            return Err(ExperimentError::invalid(
                "device.command",
                "is empty or its quoting is unbalanced",
            ));
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0 && self.timeout_s <= 1e6) {
            return Err(ExperimentError::invalid(
                "device.timeout_s",
                format!("must be in (0, 1e6] seconds, got {}", self.timeout_s),
            ));
        }
        if self.processes == 0 || self.processes > 256 {
            return Err(ExperimentError::invalid(
                "device.processes",
                format!("must be in 1..=256, got {}", self.processes),
            ));
        }
        Ok(())
    }
}

/// A whole experiment: environment, agent, training and evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// A short name, used for the run directory.
    pub name: String,
    /// The run seed: environment seeds and the agent's seed derive from it.
    pub seed: u64,
    /// The environment.
    pub env: EnvSection,
    /// The method that trains the controller ([`crate::method`]); absent: TD3, whose
    /// settings are `[agent]` and `[train]`.
    #[serde(default, skip_serializing_if = "crate::method::MethodSection::is_td3")]
    pub method: crate::method::MethodSection,
    /// TD3's hyperparameters (validated by [`td3::Td3Params::check`]); absent: td3's
    /// defaults. Another `[method]` refuses the table.
    #[serde(default)]
    pub agent: td3::Td3Params,
    /// TD3's training length and logging; absent: [`TrainSection::default`]. Another
    /// `[method]` refuses the table.
    #[serde(default)]
    pub train: TrainSection,
    /// Evaluation after training; absent: [`EvalSection::default`].
    #[serde(default)]
    pub eval: EvalSection,
    /// The device behind the environment (`[device]`); absent: the in-process simulator.
    #[serde(default, skip_serializing_if = "DeviceSection::is_simulator")]
    pub device: DeviceSection,
}

impl ExperimentConfig {
    /// Parses a TOML document, applies `key=value` overrides, and validates the result.
    ///
    /// `origin` names the source in error messages (a path or a preset name).
    pub fn from_toml_str(origin: &str, text: &str, overrides: &[String]) -> Result<Self> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| ExperimentError::Config {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        // TD3's own tables as the file gives them (a base preset's are its TD3 tuning,
        // dropped for another method).
        let own = ["agent", "train"]
            .into_iter()
            .find(|k| table.contains_key(*k));
        if let Some(base) = table.remove("base") {
            let toml::Value::String(name) = base else {
                return Err(ExperimentError::Config {
                    origin: origin.to_owned(),
                    message: "`base` must be a preset name (a string)".to_owned(),
                });
            };
            let mut merged = crate::presets::table(&name)?;
            // A file that names its own environment (`[env] preset = ...`) describes another
            // problem: its [env] replaces the base's whole; the other sections merge.
            if let Some(toml::Value::Table(env)) = table.get("env")
                && env.contains_key("preset")
            {
                merged.remove("env");
            }
            merge_tables(&mut merged, table);
            table = merged;
        }
        Self::from_table(origin, table, own, overrides)
    }

    /// A shipped preset's table (its text and its own overrides applied) with `overrides`:
    /// the preset's `[agent]` and `[train]` are its TD3 tuning, dropped when the
    /// overrides choose another method.
    pub(crate) fn from_preset_table(
        origin: &str,
        table: toml::Table,
        overrides: &[String],
    ) -> Result<Self> {
        Self::from_table(origin, table, None, overrides)
    }

    /// The configuration of a parsed table: `overrides` applied, the `[method]` table
    /// checked (`own_td3_table`: an `[agent]` or `[train]` the user wrote), deserialised
    /// and validated.
    fn from_table(
        origin: &str,
        mut table: toml::Table,
        own_td3_table: Option<&str>,
        overrides: &[String],
    ) -> Result<Self> {
        for ov in overrides {
            apply_override(&mut table, ov)?;
        }
        let own_td3_table = own_td3_table.or_else(|| {
            overrides.iter().find_map(|o| {
                ["agent", "train"]
                    .into_iter()
                    .find(|k| o.trim_start().starts_with(&format!("{k}.")))
            })
        });
        check_moved_keys(origin, &table)?;
        check_method_table(origin, &mut table, own_td3_table)?;
        let mut config: ExperimentConfig =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| ExperimentError::Config {
                    origin: if overrides.is_empty() {
                        origin.to_owned()
                    } else {
                        format!("{origin} (with --set overrides)")
                    },
                    message: e.to_string(),
                })?;
        if let crate::method::MethodSection::LinearPg(p) = &mut config.method {
            p.seed = config.seed;
        }
        config.validate()?;
        Ok(config)
    }

    /// Tests at the one strength `delta`: sets `env.delta`, drops a training spread
    /// (`env.delta_low`, `env.delta_power`) and validates the result (`qrl eval --delta`,
    /// the critic check).
    ///
    /// An invalid strength gets an error naming `env.delta` and leaves the configuration
    /// as it was.
    pub fn set_test_strength(&mut self, delta: f64) -> Result<()> {
        let kept = (self.env.delta, self.env.delta_low, self.env.delta_power);
        self.env.delta = delta;
        self.env.delta_low = None;
        self.env.delta_power = None;
        let checked = self.validate();
        if checked.is_err() {
            (self.env.delta, self.env.delta_low, self.env.delta_power) = kept;
        }
        checked
    }

    /// Serialises the configuration as TOML (the `config.toml` of a run directory); a
    /// method other than TD3 is written without TD3's `[agent]` and `[train]`.
    pub fn to_toml_string(&self) -> Result<String> {
        let err = |e: &dyn std::fmt::Display| ExperimentError::Config {
            origin: "serialising the configuration".to_owned(),
            message: e.to_string(),
        };
        if self.method.is_td3() {
            return toml::to_string_pretty(self).map_err(|e| err(&e));
        }
        let mut table = toml::Table::try_from(self).map_err(|e| err(&e))?;
        table.remove("agent");
        table.remove("train");
        // linear-pg's own seed is the run's (set when parsed): not a key of the file.
        if let Some(toml::Value::Table(m)) = table.get_mut("method") {
            m.remove("seed");
        }
        toml::to_string_pretty(&table).map_err(|e| err(&e))
    }

    /// Checks ranges that serde cannot (the agent's own checks run in [`td3::Td3Params::check`]).
    pub fn validate(&self) -> Result<()> {
        self.device.validate()?;
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return Err(ExperimentError::invalid(
                "name",
                "must be non-empty and use only letters, digits, '-', '_' and '.'",
            ));
        }
        if !(self.env.delta.is_finite() && (0.0..=qenv::MAX_DELTA).contains(&self.env.delta)) {
            return Err(ExperimentError::invalid(
                "env.delta",
                format!(
                    "must be finite and in [0, {}], got {}",
                    qenv::MAX_DELTA,
                    self.env.delta
                ),
            ));
        }
        self.method.validate(self.seed)?;
        if !self.method.is_td3() {
            check_episode_count("eval.trajectories", self.eval.trajectories)?;
            if self.eval.batch == 0 {
                return Err(ExperimentError::invalid("eval.batch", "must be > 0"));
            }
            // The environment is built here so that a run refuses before any file is
            // written; the method checks what it needs of it when it trains.
            crate::envs::env_config(&self.env)?;
            return Ok(());
        }
        self.train.validate()?;
        if self.train.select_every > 0 && self.train.select_seed == self.eval.seed {
            return Err(ExperimentError::invalid(
                "train.select_seed",
                format!(
                    "{} is eval.seed: the selection would choose the policy on the evaluation's own perturbations",
                    self.eval.seed
                ),
            ));
        }
        check_episode_count("eval.trajectories", self.eval.trajectories)?;
        if self.eval.batch == 0 {
            return Err(ExperimentError::invalid("eval.batch", "must be > 0"));
        }
        let agent = self.agent.check()?;
        // The environment, and the agent for it: everything a run would refuse later is
        // refused here, before any file is written.
        let env = crate::envs::env_config(&self.env)?;
        let spec = env.spec();
        if let Err(td3::Td3Error::EpisodeTooLong { len, history_len }) =
            agent.check_episode_len(spec.horizon)
        {
            // A custom problem's horizon is its `steps`; the paper presets' is `2p`.
            let (field, what) = if self.env.preset == EnvPreset::Custom {
                ("env.steps", "env.steps")
            } else {
                ("env.p", "2p")
            };
            return Err(ExperimentError::invalid(
                field,
                format!(
                    "trajectories of {len} steps ({what}) do not fit agent.history_len = {history_len}, which agent.batching = \"episodes\" needs: lower {field}, raise agent.history_len, or use agent.batching = \"windows\""
                ),
            ));
        }
        td3::Agent::check_dims(&agent, spec.obs_dim, spec.act_dim)?;
        Ok(())
    }
}

/// Checks the `[method]` table before it is deserialised: no refused key
/// ([`crate::method::REFUSED_KEYS`]); with a method other than TD3, no `[agent]` or
/// `[train]` of the file's own (`own_td3_table`) and none from a base preset (dropped).
fn check_method_table(
    origin: &str,
    table: &mut toml::Table,
    own_td3_table: Option<&str>,
) -> Result<()> {
    let Some(toml::Value::Table(method)) = table.get("method") else {
        return Ok(());
    };
    crate::method::check_refused_keys(method)?;
    let kind = method.get("kind").and_then(toml::Value::as_str);
    if let Some(k @ ("dqn" | "dql" | "reinforce" | "pg")) = kind {
        return Err(ExperimentError::invalid(
            "method.kind",
            format!(
                "`{k}`: the deep-RL baselines read the full state, not the observations, and \
                 run as `qrl baseline {}`",
                if k == "dqn" || k == "dql" {
                    "dql"
                } else {
                    "pg"
                }
            ),
        ));
    }
    if kind.is_none_or(|k| k == "td3") {
        return Ok(());
    }
    if let Some(t) = own_td3_table {
        return Err(ExperimentError::Config {
            origin: origin.to_owned(),
            message: format!(
                "`[{t}]` holds TD3's settings, which method `{}` does not read: put its settings under [method]",
                kind.unwrap_or_default()
            ),
        });
    }
    table.remove("agent");
    table.remove("train");
    Ok(())
}

/// Merges `over` into `base`: tables key by key, any other value replacing the base's. A
/// configuration file with `base = "PRESET"` is the preset with the file's keys on top
/// (the whole `[env]` replaced when the file's sets `preset`).
fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Refuses an evaluation count of 0 or above [`rl_core::MAX_EPISODES`] before any work,
/// with the memory it would take.
pub(crate) fn check_episode_count(key: &str, n: usize) -> Result<()> {
    if (1..=rl_core::MAX_EPISODES).contains(&n) {
        return Ok(());
    }
    Err(ExperimentError::invalid(
        key,
        format!(
            "{n} trajectories: must be in 1..={} (every trajectory's outcome is kept, about \
             8 (T + 8) bytes for T steps: {:.1e} bytes at 20 steps)",
            rl_core::MAX_EPISODES,
            n as f64 * 224.0
        ),
    ))
}

/// Applies one `dotted.key=value` override to a TOML table.
///
/// The value is parsed as a TOML value (`3`, `1e-4`, `true`, `"O1"`, `[128, 128]`); a bare
/// word that is not valid TOML is taken as a string, so `--set env.observables=O1` works.
pub fn apply_override(table: &mut toml::Table, assignment: &str) -> Result<()> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| ExperimentError::Config {
            origin: "--set".to_owned(),
            message: format!("`{assignment}` is not of the form key=value"),
        })?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(ExperimentError::Config {
            origin: "--set".to_owned(),
            message: format!("`{assignment}` has an empty key"),
        });
    }
    let value = parse_value(raw)?;
    let mut parts: Vec<&str> = key.split('.').collect();
    // The invariant above (no empty part) guarantees at least one element.
    let last = parts.pop().expect("split yields at least one part");
    let mut cursor = table;
    for part in parts {
        let entry = cursor
            .entry(part.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cursor = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(ExperimentError::Config {
                    origin: "--set".to_owned(),
                    message: format!("`{part}` in `{key}` is not a table"),
                });
            }
        };
    }
    cursor.insert(last.to_owned(), value);
    Ok(())
}

fn parse_value(raw: &str) -> Result<toml::Value> {
    let doc = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => Ok(t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_owned()))),
        // An integer TOML cannot hold (beyond i64) would otherwise become a string and be
        // reported as "invalid type: string".
        Err(_) if looks_like_integer(raw) => Err(ExperimentError::Config {
            origin: "--set".to_owned(),
            message: format!(
                "`{raw}` is outside the 64-bit integer range (at most {})",
                i64::MAX
            ),
        }),
        Err(_) => Ok(toml::Value::String(raw.to_owned())),
    }
}

fn looks_like_integer(raw: &str) -> bool {
    let digits = raw.strip_prefix(['-', '+']).unwrap_or(raw).replace('_', "");
    !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn override_values_are_typed() {
        let mut t = toml::Table::new();
        apply_override(&mut t, "a.b=3").unwrap();
        apply_override(&mut t, "a.c=1e-4").unwrap();
        apply_override(&mut t, "a.d=O1").unwrap();
        apply_override(&mut t, "e=[1, 2]").unwrap();
        assert_eq!(t["a"]["b"].as_integer(), Some(3));
        assert_eq!(t["a"]["c"].as_float(), Some(1e-4));
        assert_eq!(t["a"]["d"].as_str(), Some("O1"));
        assert_eq!(t["e"].as_array().map(Vec::len), Some(2));
    }

    #[test]
    fn lr_schedule_settings_are_checked() {
        let load = |o: &[&str]| crate::presets::load_with("single_qubit_quick", o);
        let ok = load(&["train.lr_schedule=cosine", "train.lr_final_fraction=0.05"]).unwrap();
        assert_eq!(ok.train.lr_schedule, LrSchedule::Cosine);
        assert_eq!(load(&[]).unwrap().train.lr_schedule, LrSchedule::Constant);
        for bad in ["0", "-0.1", "1.5", "nan"] {
            let e = load(&[&format!("train.lr_final_fraction={bad}")]).unwrap_err();
            assert!(e.to_string().contains("lr_final_fraction"), "{bad}: {e}");
        }
        assert!(load(&["train.lr_schedule=exponential"]).is_err());
    }

    #[test]
    fn a_test_strength_replaces_a_spread_and_bad_ones_change_nothing() {
        let spread = ["env.delta=0.2", "env.delta_low=0.05", "env.delta_power=2"];
        let mut config = crate::presets::load_with("two_qubit_quick", &spread).unwrap();
        assert_eq!(config.env.strength_label(), "0.05-0.2 (power 2)");
        let kept = |c: &ExperimentConfig| (c.env.delta, c.env.delta_low, c.env.delta_power);
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            let e = config.set_test_strength(bad).unwrap_err();
            assert!(e.to_string().contains("env.delta"), "{bad}: {e}");
            assert_eq!(kept(&config), (0.2, Some(0.05), Some(2.0)));
        }
        config.set_test_strength(0.1).unwrap();
        assert_eq!(kept(&config), (0.1, None, None));
        assert_eq!(config.env.strength_label(), "0.1");
    }

    proptest::proptest! {
        /// Arbitrary configuration text and overrides parse or are typed errors; they never
        /// panic.
        #[test]
        fn arbitrary_text_and_overrides_never_panic(
            text in "\\PC{0,200}",
            key in "[a-z_.]{0,20}",
            value in "[-+0-9a-zA-Z_.\\[\\], \"=]{0,30}",
        ) {
            let _ = ExperimentConfig::from_toml_str("t", &text, &[]);
            let preset = crate::presets::base_text("single_qubit_quick").unwrap();
            let _ = ExperimentConfig::from_toml_str("t", preset, &[format!("{key}={value}")]);
            let mut t = toml::Table::new();
            let _ = apply_override(&mut t, &format!("{key}={value}"));
        }
    }

    #[test]
    fn large_integers_are_named_not_mistaken_for_strings() {
        let mut t = toml::Table::new();
        let e = apply_override(&mut t, "env.shots=18446744073709551616").unwrap_err();
        assert!(e.to_string().contains("64-bit integer range"), "{e}");
        apply_override(&mut t, "env.observables=X1").unwrap();
        assert_eq!(t["env"]["observables"].as_str(), Some("X1"));
    }

    #[test]
    fn moved_loop_settings_name_their_new_key() {
        for key in ["start_steps", "update_after", "update_every"] {
            let e = crate::presets::load_with("two_qubit_quick", &[&format!("agent.{key}=5")])
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("train.{key}")), "{e}");
        }
    }

    #[test]
    fn a_horizon_beyond_the_history_names_the_field_that_sets_it() {
        let e = crate::presets::load_with("ghz3", &["env.steps=27"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("env.steps") && e.contains("27 steps"), "{e}");
        assert!(!e.contains("env.p"), "{e}");
        let e = crate::presets::load_with("qaoa6_quick", &["env.p=20"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("env.p") && e.contains("(2p)"), "{e}");
    }

    #[test]
    fn malformed_override_is_an_error() {
        let mut t = toml::Table::new();
        assert!(apply_override(&mut t, "novalue").is_err());
        assert!(apply_override(&mut t, "a..b=1").is_err());
        apply_override(&mut t, "x=1").unwrap();
        assert!(apply_override(&mut t, "x.y=1").is_err());
    }
}
