//! # robust_qrl._native
//!
//! The native half of the `robust_qrl` Python package. It builds environments exactly the
//! way the `qrl` command line does (a shipped preset or a TOML file, `key=value`
//! overrides, the optional `[device]`), steps them in Rust, and reads td3 policy files; the
//! pure-Python package wraps these as Gymnasium environments and PyTorch modules.
//!
//! Everything crosses the boundary as plain Python values: observations as little-endian
//! `f32` bytes (so NumPy sees the very bits the Rust environment produced), rewards and
//! metrics as floats, configuration errors as `ValueError` with the Rust message.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes, PyDict};
use qrl_experiments::{ExperimentConfig, ExperimentError, envs, fsio, presets};

/// The Python exception for a Rust error: `OSError` for files, `RuntimeError` for a call
/// out of order (a step before `reset` or after the end) or a device that failed,
/// `ValueError` for everything the caller gave (configuration, actions, policy files).
fn py_err(e: ExperimentError) -> PyErr {
    let message = e.to_string();
    match e {
        ExperimentError::Io { .. } => PyOSError::new_err(message),
        ExperimentError::Env(q) => qenv_err_kind(&q)(message),
        _ => PyValueError::new_err(message),
    }
}

fn qenv_err(e: qenv::QenvError) -> PyErr {
    let message = e.to_string();
    qenv_err_kind(&e)(message)
}

fn qenv_err_kind(e: &qenv::QenvError) -> fn(String) -> PyErr {
    use qenv::QenvError as Q;
    match e {
        Q::EpisodeEnded { .. } | Q::NotReset | Q::Backend { .. } => PyRuntimeError::new_err,
        _ => PyValueError::new_err,
    }
}

fn td3_err(e: td3::Td3Error) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A configuration from a shipped preset (`is_file = false`) or a TOML file, with
/// `key=value` overrides applied as `qrl --set` applies them.
fn load_config(source: &str, is_file: bool, overrides: &[String]) -> PyResult<ExperimentConfig> {
    let config = if is_file {
        let path = Path::new(source);
        let text = fsio::read_to_string(path).map_err(py_err)?;
        ExperimentConfig::from_toml_str(&path.display().to_string(), &text, overrides)
    } else {
        presets::load(source, overrides)
    };
    config.map_err(py_err)
}

/// [`load_config`], or with `inline` a configuration given as TOML text (what
/// `qrl show-config` prints; how a pickled environment comes back).
fn load_source(
    source: &str,
    is_file: bool,
    inline: bool,
    overrides: &[String],
) -> PyResult<ExperimentConfig> {
    if inline {
        ExperimentConfig::from_toml_str("<pickled configuration>", source, overrides)
            .map_err(py_err)
    } else {
        load_config(source, is_file, overrides)
    }
}

/// A poisoned lock only means a Rust panic unwound through an earlier call (PyO3 turned it
/// into a Python exception); the environment itself is still consistent, because every
/// failing call leaves it unchanged.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn obs_bytes<'py>(py: Python<'py>, rows: &[&[f32]]) -> Bound<'py, PyBytes> {
    let bytes: Vec<u8> = rows
        .iter()
        .flat_map(|r| r.iter())
        .flat_map(|x| x.to_le_bytes())
        .collect();
    PyBytes::new(py, &bytes)
}

/// The side information of a step or reset as a dict: counters always, privileged
/// metrics only where the task has them (so every value is a number). The keys and values
/// are a vector step's ([`info_row`]), one environment's.
fn info_dict<'py>(
    py: Python<'py>,
    t: usize,
    shots: (u64, u64),
    circuits: (u64, u64),
    strength: Option<f64>,
    p: &qenv::Privileged,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (ints, floats) = info_row(t, shots, circuits, strength, p);
    for (key, value) in INFO_INT_KEYS.iter().zip(ints) {
        d.set_item(key, value)?;
    }
    for (key, value) in INFO_FLOAT_KEYS.iter().zip(floats) {
        if let Some(v) = value {
            d.set_item(key, v)?;
        }
    }
    Ok(d)
}

/// What Python needs to build the spaces and describe the environment.
fn spec_dict<'py>(
    py: Python<'py>,
    config: &ExperimentConfig,
    env: &qenv::EnvConfig,
) -> PyResult<Bound<'py, PyDict>> {
    let spec = env.spec();
    let d = PyDict::new(py);
    d.set_item("name", &config.name)?;
    d.set_item("obs_dim", spec.obs_dim)?;
    d.set_item("act_dim", spec.act_dim)?;
    d.set_item("action_low", spec.action_low.clone())?;
    d.set_item("action_high", spec.action_high.clone())?;
    d.set_item("horizon", spec.horizon)?;
    d.set_item("n_qubits", env.n_qubits())?;
    d.set_item("observables", env.observation().labels().to_vec())?;
    d.set_item("metric", envs::metric_name(&config.env))?;
    d.set_item("device", config.device.command.clone())?;
    d.set_item("config_toml", config.to_toml_string().map_err(py_err)?)?;
    // A drifting mismatch carries state from episode to episode (the walk so far).
    d.set_item("drifts", config.env.mismatch.detuning_drift > 0.0)?;
    Ok(d)
}

/// One environment of a configuration, on the simulator or on the configuration's device.
#[pyclass(module = "robust_qrl._native", name = "Env", frozen)]
struct NativeEnv {
    env: Mutex<envs::AppEnv>,
    spec: Py<PyDict>,
}

#[pymethods]
impl NativeEnv {
    /// Builds the environment of `source` (a preset name, or a TOML file when `is_file`)
    /// with `overrides` (`"env.delta=0.1"`, ...), starting its device if it names one.
    #[new]
    #[pyo3(signature = (source, is_file, overrides, inline=false))]
    fn new(
        py: Python<'_>,
        source: &str,
        is_file: bool,
        overrides: Vec<String>,
        inline: bool,
    ) -> PyResult<Self> {
        let config = load_source(source, is_file, inline, &overrides)?;
        let env_cfg = envs::env_config(&config.env).map_err(py_err)?;
        let spec = spec_dict(py, &config, &env_cfg)?.unbind();
        let env = py
            .detach(|| envs::make_env(&env_cfg, &config.device))
            .map_err(py_err)?;
        Ok(Self {
            env: Mutex::new(env),
            spec,
        })
    }

    /// The sizes, bounds, horizon, observables, metric name and resolved configuration.
    fn spec(&self, py: Python<'_>) -> Py<PyDict> {
        self.spec.clone_ref(py)
    }

    /// Starts an episode with episode seed `seed` (perturbation, random states,
    /// observation noise); returns the first observation's bytes and the info dict.
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<(Bound<'py, PyBytes>, Bound<'py, PyDict>)> {
        let mut guard = lock(&self.env);
        // The guard stays on this thread; the environment itself goes to the detached call.
        let env: &mut envs::AppEnv = &mut guard;
        let obs = py
            .detach(|| qenv::Env::reset(&mut *env, seed))
            .map_err(qenv_err)?;
        let shots = (env.shots_episode(), env.shots_episode());
        let circuits = (env.circuits_episode(), env.circuits_episode());
        let info = info_dict(
            py,
            0,
            shots,
            circuits,
            env.episode_strength(),
            &env.privileged(),
        )?;
        Ok((obs_bytes(py, &[&obs]), info))
    }

    /// Applies `action`; returns `(observation bytes, reward, terminated, truncated,
    /// info)`. A failing step leaves the environment as it was.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: Vec<f64>,
    ) -> PyResult<(Bound<'py, PyBytes>, f64, bool, bool, Bound<'py, PyDict>)> {
        let mut guard = lock(&self.env);
        let env: &mut envs::AppEnv = &mut guard;
        let step = py
            .detach(|| qenv::Env::step(&mut *env, &action))
            .map_err(qenv_err)?;
        let i = &step.info;
        let info = info_dict(
            py,
            i.t,
            (i.shots_episode, i.shots_this_step),
            (i.circuits_episode, i.circuits_this_step),
            env.episode_strength(),
            &i.privileged,
        )?;
        Ok((
            obs_bytes(py, &[&step.observation]),
            step.reward,
            step.terminated,
            step.truncated,
            info,
        ))
    }
}

/// `K` environments of one configuration stepped together in Rust (qenv's `BatchEnv`),
/// on a thread pool of its own when a thread count is given. Results depend on the seeds
/// only, never on the number of threads.
#[pyclass(module = "robust_qrl._native", name = "VecEnv", frozen)]
struct NativeVecEnv {
    batch: Mutex<qenv::BatchEnv>,
    pool: Option<rayon::ThreadPool>,
    spec: Py<PyDict>,
}

impl NativeVecEnv {
    fn run<R: Send>(&self, py: Python<'_>, f: impl FnOnce() -> R + Send) -> R {
        py.detach(|| match &self.pool {
            Some(pool) => pool.install(f),
            None => f(),
        })
    }
}

/// The integer keys of a vector step's info, in the order of its integer block.
const INFO_INT_KEYS: [&str; 5] = [
    "t",
    "shots",
    "shots_this_step",
    "circuits",
    "circuits_this_step",
];

/// The floating-point keys of a vector step's info, in the order of its float block; a
/// key is present for an environment where its task has that metric.
const INFO_FLOAT_KEYS: [&str; 9] = [
    "fidelity",
    "energy",
    "approximation_ratio",
    "purity",
    "metric",
    "strength",
    "fidelity_se",
    "energy_se",
    "approximation_ratio_se",
];

/// The info of one environment after a step or a reset, as the rows of the blocks.
fn info_row(
    t: usize,
    shots: (u64, u64),
    circuits: (u64, u64),
    strength: Option<f64>,
    p: &qenv::Privileged,
) -> ([i64; 5], [Option<f64>; 9]) {
    let se = p.standard_errors;
    // Counters are far below 2^63 (rl_core's episode and shot bounds).
    let ints = [
        t as i64,
        shots.0 as i64,
        shots.1 as i64,
        circuits.0 as i64,
        circuits.1 as i64,
    ];
    let floats = [
        p.fidelity,
        p.energy,
        p.approximation_ratio,
        p.purity,
        p.headline(),
        strength,
        se.and_then(|e| e.fidelity),
        se.and_then(|e| e.energy),
        se.and_then(|e| e.approximation_ratio),
    ];
    (ints, floats)
}

/// What one `advance` returns: one writable buffer (NumPy views it without a copy) laid
/// out as, per environment, the reward (`f64`), the integer info block `[key][env]`
/// (`i64`), the float block `[key][env]` (`f64`, 0 where absent), then the observations of
/// the environments it touched (reset or stepped, in index order, `f32`), then
/// `terminated`, `truncated` and the float block's presence mask (`u8`); all
/// little-endian. An untouched environment's entries are zero; a reset one carries its info
/// with reward and flags zero.
type Advanced<'py> = Bound<'py, PyByteArray>;

#[pymethods]
impl NativeVecEnv {
    /// `num_envs` environments of `source` with `overrides`, stepped on `num_threads`
    /// threads (`None`: rayon's global pool, sized by `RAYON_NUM_THREADS`).
    #[new]
    #[pyo3(signature = (source, is_file, overrides, num_envs, num_threads=None, inline=false))]
    fn new(
        py: Python<'_>,
        source: &str,
        is_file: bool,
        overrides: Vec<String>,
        num_envs: usize,
        num_threads: Option<usize>,
        inline: bool,
    ) -> PyResult<Self> {
        let config = load_source(source, is_file, inline, &overrides)?;
        if let Some(command) = &config.device.command {
            return Err(PyValueError::new_err(format!(
                "make_vec steps the in-process simulator; the configuration names the device `{command}`: use make() for a device"
            )));
        }
        let env_cfg = envs::env_config(&config.env).map_err(py_err)?;
        let spec = spec_dict(py, &config, &env_cfg)?.unbind();
        let pool = match num_threads {
            // One thread: the calling one, without a pool to hand the work to and back.
            None | Some(1) => None,
            Some(0) => return Err(PyValueError::new_err("threads must be >= 1")),
            Some(n) => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| PyRuntimeError::new_err(e.to_string()))?,
            ),
        };
        let batch = qenv::BatchEnv::new(&env_cfg, num_envs)
            .map_err(qenv_err)?
            .with_parallel(num_threads != Some(1));
        Ok(Self {
            batch: Mutex::new(batch),
            pool,
            spec,
        })
    }

    /// As for one environment.
    fn spec(&self, py: Python<'_>) -> Py<PyDict> {
        self.spec.clone_ref(py)
    }

    /// The names of the integer and float info blocks' rows.
    #[staticmethod]
    fn info_keys() -> (Vec<&'static str>, Vec<&'static str>) {
        (INFO_INT_KEYS.to_vec(), INFO_FLOAT_KEYS.to_vec())
    }

    /// One vector step in one call: environment `i` restarts with episode seed `seeds[i]`
    /// where `resetting[i]`, else steps with duration `actions[i]` where `stepping[i]`,
    /// else keeps its state (flags one byte each, actions little-endian `f64` and seeds
    /// little-endian `u64`, one per environment: NumPy's `tobytes`). Every action is checked
    /// and every seed given before any environment moves. Returns the buffer described by
    /// [`Advanced`], built here so that Python assembles no per-environment dicts.
    fn advance<'py>(
        &self,
        py: Python<'py>,
        actions: &[u8],
        stepping: &[u8],
        resetting: &[u8],
        seeds: &[u8],
    ) -> PyResult<Advanced<'py>> {
        let mut guard = lock(&self.batch);
        let batch: &mut qenv::BatchEnv = &mut guard;
        let n = batch.len();
        if actions.len() != 8 * n
            || stepping.len() != n
            || resetting.len() != n
            || seeds.len() != 8 * n
        {
            return Err(PyValueError::new_err(format!(
                "{} action bytes, {} stepping flags, {} reset flags and {} seed bytes for {n} environments (8 bytes, one flag, one flag and 8 bytes each)",
                actions.len(),
                stepping.len(),
                resetting.len(),
                seeds.len(),
            )));
        }
        let stepping: Vec<bool> = stepping.iter().map(|&b| b != 0).collect();
        let reset_seeds: Vec<Option<u64>> = resetting
            .iter()
            .zip(seeds.chunks_exact(8))
            .map(|(&on, b)| (on != 0).then(|| u64::from_le_bytes(b.try_into().expect("8 bytes"))))
            .collect();
        if let Some(i) = (0..n).find(|&i| stepping[i] && reset_seeds[i].is_some()) {
            return Err(PyValueError::new_err(format!(
                "environment {i} both steps and resets"
            )));
        }
        let durations: Vec<f64> = actions
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().expect("chunks of 8")))
            .collect();
        let all = stepping.iter().all(|&s| s);
        let rows: Vec<Option<Vec<f64>>> = if all {
            Vec::new()
        } else {
            durations
                .iter()
                .zip(&stepping)
                .map(|(&a, &on)| on.then(|| vec![a]))
                .collect()
        };
        let any_reset = reset_seeds.iter().any(Option::is_some);
        let (resets, steps) = self
            .run(py, || -> qenv::Result<_> {
                // Checked first: a bad action leaves every environment, reset ones
                // included, as it was.
                let steps: Vec<Option<qenv::Step>> = if all {
                    batch
                        .step_durations(&durations)?
                        .into_iter()
                        .map(Some)
                        .collect()
                } else if stepping.iter().any(|&s| s) {
                    batch.step_some(&rows)?
                } else {
                    (0..n).map(|_| None).collect()
                };
                let resets = if any_reset {
                    batch.reset_some(&reset_seeds)?
                } else {
                    (0..n).map(|_| None).collect()
                };
                Ok((resets, steps))
            })
            .map_err(qenv_err)?;
        let (ni, nf) = (INFO_INT_KEYS.len(), INFO_FLOAT_KEYS.len());
        let touched = (0..n)
            .filter(|&i| steps[i].is_some() || resets[i].is_some())
            .count();
        let obs_dim = batch.spec().obs_dim;
        // Offsets of the segments; the 8-byte ones first, so each is aligned.
        let (at_ints, at_floats) = (8 * n, 8 * n + 8 * ni * n);
        let at_obs = at_floats + 8 * nf * n;
        let at_term = at_obs + 4 * obs_dim * touched;
        let (at_trunc, at_present) = (at_term + n, at_term + 2 * n);
        let mut out = vec![0u8; at_present + nf * n];
        let mut obs_at = at_obs;
        for i in 0..n {
            let env = &batch.envs()[i];
            let (observation, row) = if let Some(s) = &steps[i] {
                out[8 * i..8 * i + 8].copy_from_slice(&s.reward.to_le_bytes());
                out[at_term + i] = u8::from(s.terminated);
                out[at_trunc + i] = u8::from(s.truncated);
                let f = &s.info;
                let row = info_row(
                    f.t,
                    (f.shots_episode, f.shots_this_step),
                    (f.circuits_episode, f.circuits_this_step),
                    env.episode_strength(),
                    &f.privileged,
                );
                (&s.observation, row)
            } else if let Some(o) = &resets[i] {
                let row = info_row(
                    0,
                    (env.shots_episode(), env.shots_episode()),
                    (env.circuits_episode(), env.circuits_episode()),
                    env.episode_strength(),
                    &env.privileged(),
                );
                (o, row)
            } else {
                continue;
            };
            for x in observation {
                out[obs_at..obs_at + 4].copy_from_slice(&x.to_le_bytes());
                obs_at += 4;
            }
            for (k, v) in row.0.iter().enumerate() {
                let at = at_ints + 8 * (k * n + i);
                out[at..at + 8].copy_from_slice(&v.to_le_bytes());
            }
            for (k, v) in row.1.iter().enumerate() {
                let at = at_floats + 8 * (k * n + i);
                out[at..at + 8].copy_from_slice(&v.unwrap_or(0.0).to_le_bytes());
                out[at_present + k * n + i] = u8::from(v.is_some());
            }
        }
        Ok(PyByteArray::new(py, &out))
    }
}

/// The deterministic actions of the td3 policy file `path` (`policy.safetensors`, as
/// written by `qrl train`) for observations `observations[b]` after histories
/// `histories[b]`: each a list of `(observation, action)` pairs, oldest first, each pair
/// flattened to `obs_dim + act_dim` numbers. The reference the Python reimplementation
/// is checked against.
#[pyfunction]
fn policy_actions(
    py: Python<'_>,
    path: PathBuf,
    observations: Vec<Vec<f32>>,
    histories: Vec<Vec<Vec<f32>>>,
) -> PyResult<Vec<Vec<f32>>> {
    let policy = qrl_experiments::run::load_policy(&path).map_err(py_err)?;
    if observations.len() != histories.len() {
        return Err(PyValueError::new_err(format!(
            "{} observations and {} histories",
            observations.len(),
            histories.len()
        )));
    }
    let (od, ad) = (policy.obs_dim(), policy.act_dim());
    let mut memories = Vec::with_capacity(histories.len());
    for (b, pairs) in histories.iter().enumerate() {
        let mut h = policy.new_history();
        for (s, pair) in pairs.iter().enumerate() {
            if pair.len() != od + ad {
                return Err(PyValueError::new_err(format!(
                    "history {b}, pair {s}: {} numbers, expected obs_dim + act_dim = {}",
                    pair.len(),
                    od + ad
                )));
            }
            h.push(&pair[..od], &pair[od..]).map_err(td3_err)?;
        }
        memories.push(h);
    }
    let obs: Vec<&[f32]> = observations.iter().map(Vec::as_slice).collect();
    let mems: Vec<&td3::History> = memories.iter().collect();
    py.detach(|| policy.act_batch(&obs, &mems)).map_err(td3_err)
}

/// Every shipped preset as `(name, one-line description)`, as `qrl presets` lists them.
#[pyfunction]
fn presets_list() -> Vec<(String, String)> {
    presets::list()
        .into_iter()
        .map(|p| (p.name, p.about))
        .collect()
}

/// The resolved configuration of `source` with `overrides` as TOML (`qrl show-config`).
#[pyfunction]
fn show_config(source: &str, is_file: bool, overrides: Vec<String>) -> PyResult<String> {
    load_config(source, is_file, &overrides)?
        .to_toml_string()
        .map_err(py_err)
}

/// Feedback GRAPE on the problem of `source` with `overrides` (`qrl feedback-grape`): the
/// record, as JSON text, of a law trained on `schedule` and run through the environment.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (source, is_file, overrides, schedule, iterations, batch, learning_rate, seed, validation, exact_training, threads))]
fn feedback_grape(
    py: Python<'_>,
    source: &str,
    is_file: bool,
    overrides: Vec<String>,
    schedule: Vec<f64>,
    iterations: usize,
    batch: usize,
    learning_rate: f64,
    seed: u64,
    validation: usize,
    exact_training: bool,
    threads: Option<usize>,
) -> PyResult<String> {
    use qrl_experiments::feedback;
    let config = load_config(source, is_file, &overrides)?;
    let opts = feedback::FeedbackOptions {
        schedule,
        params: qcontrol::FeedbackGrapeParams {
            iterations,
            batch,
            learning_rate,
            seed,
            validation,
            ..qcontrol::FeedbackGrapeParams::default()
        },
        exact_training,
        threads,
    };
    let report = py
        .detach(|| feedback::run(&config, &opts))
        .map_err(py_err)?;
    serde_json::to_string(&report).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The model-free linear feedback agent on the environment of `source` with `overrides`
/// (`qrl linear-pg`): the record, as JSON text, of a law trained from observations and
/// rewards and evaluated beside doing nothing and random actions.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(name = "linear_pg", signature = (source, is_file, overrides, schedule, iterations, pairs, sigma, learning_rate, memory, common_draws, centre, seed, validation, validate_every, threads))]
fn train_linear_pg(
    py: Python<'_>,
    source: &str,
    is_file: bool,
    overrides: Vec<String>,
    schedule: Option<Vec<f64>>,
    iterations: usize,
    pairs: usize,
    sigma: f64,
    learning_rate: f64,
    memory: Option<usize>,
    common_draws: bool,
    centre: bool,
    seed: u64,
    validation: usize,
    validate_every: usize,
    threads: Option<usize>,
) -> PyResult<String> {
    use qrl_experiments::linear_pg as lpg;
    let config = load_config(source, is_file, &overrides)?;
    let opts = lpg::LinearPgOptions {
        schedule,
        params: ::linear_pg::LinearPgParams {
            iterations,
            pairs,
            sigma,
            learning_rate,
            memory,
            common_draws,
            centre,
            seed,
            validation,
            validate_every,
        },
        threads,
    };
    let report = py
        .detach(|| lpg::run(&config, &opts, |_| {}))
        .map_err(py_err)?;
    serde_json::to_string(&report).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// Trains the method of `source` with `overrides` (`[method]`, TD3 by default) into
/// `run_dir`, as `qrl train --run-dir` does, quietly: the summary as JSON text.
#[pyfunction]
#[pyo3(signature = (source, is_file, overrides, run_dir, evaluate, resume))]
fn train(
    py: Python<'_>,
    source: &str,
    is_file: bool,
    overrides: Vec<String>,
    run_dir: std::path::PathBuf,
    evaluate: bool,
    resume: bool,
) -> PyResult<String> {
    let config = load_config(source, is_file, &overrides)?;
    let opts = qrl_experiments::TrainOptions {
        verbosity: qrl_experiments::Verbosity::Quiet,
        evaluate,
        resume,
        ..qrl_experiments::TrainOptions::new(run_dir)
    };
    let outcome = py
        .detach(|| qrl_experiments::run::train(&config, &opts))
        .map_err(py_err)?;
    serde_json::to_string(&outcome).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The paired scoreboard (`qrl compare`) on the problem of `source` with `overrides`:
/// `methods` by name (or TOML files with a `[method]` table), then `runs` (run
/// directories): the report as JSON text.
#[pyfunction]
#[pyo3(signature = (source, is_file, overrides, methods, runs, test_seed, trajectories, reference))]
#[allow(clippy::too_many_arguments)]
fn compare(
    py: Python<'_>,
    source: &str,
    is_file: bool,
    overrides: Vec<String>,
    methods: Vec<String>,
    runs: Vec<std::path::PathBuf>,
    test_seed: u64,
    trajectories: usize,
    reference: Option<String>,
) -> PyResult<String> {
    use qrl_experiments::compare::{self as cmp, CompareOptions, Entry};
    let config = load_config(source, is_file, &overrides)?;
    let mut entries = methods
        .iter()
        .map(|m| Entry::parse(m))
        .collect::<Result<Vec<_>, _>>()
        .map_err(py_err)?;
    entries.extend(runs.into_iter().map(Entry::Run));
    let opts = CompareOptions {
        entries,
        test_seed,
        trajectories,
        reference,
    };
    let report = py.detach(|| cmp::compare(&config, &opts)).map_err(py_err)?;
    serde_json::to_string(&report).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The module: `Env`, `VecEnv`, `policy_actions`, `presets_list`, `show_config`,
/// `feedback_grape`, `linear_pg`, `train`, `compare`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeEnv>()?;
    m.add_class::<NativeVecEnv>()?;
    m.add_function(wrap_pyfunction!(policy_actions, m)?)?;
    m.add_function(wrap_pyfunction!(presets_list, m)?)?;
    m.add_function(wrap_pyfunction!(show_config, m)?)?;
    m.add_function(wrap_pyfunction!(feedback_grape, m)?)?;
    m.add_function(wrap_pyfunction!(train_linear_pg, m)?)?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(compare, m)?)?;
    Ok(())
}
