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
use pyo3::types::{PyBytes, PyDict, PyList};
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
/// metrics only where the task has them (so every value is a number).
fn info_dict<'py>(
    py: Python<'py>,
    t: usize,
    shots: (u64, u64),
    circuits: (u64, u64),
    strength: Option<f64>,
    p: &qenv::Privileged,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("t", t)?;
    d.set_item("shots", shots.0)?;
    d.set_item("shots_this_step", shots.1)?;
    d.set_item("circuits", circuits.0)?;
    d.set_item("circuits_this_step", circuits.1)?;
    for (key, value) in [
        ("fidelity", p.fidelity),
        ("energy", p.energy),
        ("approximation_ratio", p.approximation_ratio),
        ("purity", p.purity),
        ("metric", p.headline()),
        ("strength", strength),
        // Standard errors of means over quantum trajectories (env.open_method).
        ("fidelity_se", p.standard_errors.and_then(|e| e.fidelity)),
        ("energy_se", p.standard_errors.and_then(|e| e.energy)),
        (
            "approximation_ratio_se",
            p.standard_errors.and_then(|e| e.approximation_ratio),
        ),
    ] {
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
    fn new(py: Python<'_>, source: &str, is_file: bool, overrides: Vec<String>) -> PyResult<Self> {
        let config = load_config(source, is_file, &overrides)?;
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

    /// The info dicts of environments `ks` (`steps[j]` the step of environment `ks[j]`, or
    /// none after a reset).
    fn infos<'py>(
        &self,
        py: Python<'py>,
        batch: &qenv::BatchEnv,
        ks: &[usize],
        steps: Option<&[&qenv::Step]>,
    ) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for (j, &k) in ks.iter().enumerate() {
            let env = &batch.envs()[k];
            let info = match steps.map(|s| &s[j].info) {
                Some(i) => info_dict(
                    py,
                    i.t,
                    (i.shots_episode, i.shots_this_step),
                    (i.circuits_episode, i.circuits_this_step),
                    env.episode_strength(),
                    &i.privileged,
                )?,
                None => info_dict(
                    py,
                    0,
                    (env.shots_episode(), env.shots_episode()),
                    (env.circuits_episode(), env.circuits_episode()),
                    env.episode_strength(),
                    &env.privileged(),
                )?,
            };
            list.append(info)?;
        }
        Ok(list)
    }
}

#[pymethods]
impl NativeVecEnv {
    /// `num_envs` environments of `source` with `overrides`, stepped on `num_threads`
    /// threads (`None`: rayon's global pool, sized by `RAYON_NUM_THREADS`).
    #[new]
    #[pyo3(signature = (source, is_file, overrides, num_envs, num_threads=None))]
    fn new(
        py: Python<'_>,
        source: &str,
        is_file: bool,
        overrides: Vec<String>,
        num_envs: usize,
        num_threads: Option<usize>,
    ) -> PyResult<Self> {
        let config = load_config(source, is_file, &overrides)?;
        if let Some(command) = &config.device.command {
            return Err(PyValueError::new_err(format!(
                "make_vec steps the in-process simulator; the configuration names the device `{command}`: use make() for a device"
            )));
        }
        let env_cfg = envs::env_config(&config.env).map_err(py_err)?;
        let spec = spec_dict(py, &config, &env_cfg)?.unbind();
        let pool = match num_threads {
            None => None,
            Some(0) => return Err(PyValueError::new_err("num_threads must be >= 1")),
            Some(n) => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| PyRuntimeError::new_err(e.to_string()))?,
            ),
        };
        let batch = qenv::BatchEnv::new(&env_cfg, num_envs).map_err(qenv_err)?;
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

    /// Resets environment `i` with `seeds[i]` where it is not `None` (the others keep
    /// their state); returns the reset environments' observations' bytes (one row each,
    /// in index order) and their info dicts.
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seeds: Vec<Option<u64>>,
    ) -> PyResult<(Bound<'py, PyBytes>, Bound<'py, PyList>)> {
        let mut guard = lock(&self.batch);
        let batch: &mut qenv::BatchEnv = &mut guard;
        let obs = self
            .run(py, || batch.reset_some(&seeds))
            .map_err(qenv_err)?;
        let ks: Vec<usize> = (0..obs.len()).filter(|&k| obs[k].is_some()).collect();
        let rows: Vec<&[f32]> = obs.iter().flatten().map(Vec::as_slice).collect();
        let infos = self.infos(py, batch, &ks, None)?;
        Ok((obs_bytes(py, &rows), infos))
    }

    /// Steps environment `i` with the `i`-th `act_dim` entries of `actions` where
    /// `active[i]` (the others keep their state; their entries are ignored); returns
    /// `(observation bytes, rewards, terminated, truncated, infos)` of the stepped
    /// environments, in index order. Every active action is checked before any
    /// environment moves.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: Vec<f64>,
        active: Vec<bool>,
    ) -> PyResult<(
        Bound<'py, PyBytes>,
        Vec<f64>,
        Vec<bool>,
        Vec<bool>,
        Bound<'py, PyList>,
    )> {
        let mut guard = lock(&self.batch);
        let batch: &mut qenv::BatchEnv = &mut guard;
        let act_dim = batch.spec().act_dim.max(1);
        if actions.len() != batch.len() * act_dim || active.len() != batch.len() {
            return Err(PyValueError::new_err(format!(
                "{} action values and {} activity flags for {} environments of {act_dim} each",
                actions.len(),
                active.len(),
                batch.len()
            )));
        }
        let all = active.iter().all(|&a| a);
        let steps: Vec<Option<qenv::Step>> = self
            .run(py, || {
                if all && act_dim == 1 {
                    batch
                        .step_durations(&actions)
                        .map(|s| s.into_iter().map(Some).collect())
                } else {
                    let rows: Vec<Option<Vec<f64>>> = actions
                        .chunks(act_dim)
                        .zip(&active)
                        .map(|(a, &on)| on.then(|| a.to_vec()))
                        .collect();
                    batch.step_some(&rows)
                }
            })
            .map_err(qenv_err)?;
        let ks: Vec<usize> = (0..steps.len()).filter(|&k| steps[k].is_some()).collect();
        let taken: Vec<&qenv::Step> = steps.iter().flatten().collect();
        let rows: Vec<&[f32]> = taken.iter().map(|s| s.observation.as_slice()).collect();
        let infos = self.infos(py, batch, &ks, Some(&taken))?;
        Ok((
            obs_bytes(py, &rows),
            taken.iter().map(|s| s.reward).collect(),
            taken.iter().map(|s| s.terminated).collect(),
            taken.iter().map(|s| s.truncated).collect(),
            infos,
        ))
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

/// The module: `Env`, `VecEnv`, `policy_actions`, `presets_list`, `show_config`,
/// `feedback_grape`, `linear_pg`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeEnv>()?;
    m.add_class::<NativeVecEnv>()?;
    m.add_function(wrap_pyfunction!(policy_actions, m)?)?;
    m.add_function(wrap_pyfunction!(presets_list, m)?)?;
    m.add_function(wrap_pyfunction!(show_config, m)?)?;
    m.add_function(wrap_pyfunction!(feedback_grape, m)?)?;
    m.add_function(wrap_pyfunction!(train_linear_pg, m)?)?;
    Ok(())
}
