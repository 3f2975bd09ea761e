//! A paired scoreboard (`qrl compare`): every method on the same test perturbations.
//!
//! Each method's policy runs on the same `N` test episodes: episode `i` is reset with
//! `rl_core::episode_seed(test_seed, i)`, so every method meets the same perturbation
//! (and, with shots on, the same shot-noise stream) in episode `i`. For each method the
//! table gives the mean of the headline metric with its standard error
//! `s / sqrt(N)` (`s` with `N - 1` in the denominator), the median, the 5th percentile
//! (linear interpolation between order statistics, NumPy's default) and the worst episode,
//! and the **paired** difference to the reference: `D_i = m_i - r_i`, its mean and
//! standard error `s_D / sqrt(N)`. A difference is called a `win` or a `loss` only when
//! its 95 % interval `mean ± 1.96 SE` excludes zero, else `level`.
//!
//! The reference is the row named by [`CompareOptions::reference`], else the best
//! model-based open loop among the rows (GRAPE, robust GRAPE, TQA, robust TQA: highest
//! mean on these draws,
//! which favours the reference), or doing nothing when there is none. Every row carries its method's [`Budget`] and what it read
//! ([`crate::method::Access`]).
//!
//! The test seed is refused when a run used it for anything (its run seed, its policy
//! selection, its evaluation): no choice saw the test draws.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::fsio::{self, RunPaths};
use crate::method::{Budget, LoadedPolicy, MethodSection};

/// The test seed `qrl compare` uses unless told otherwise (apart from `eval.seed`'s
/// default, 424242, which every run's `eval.json` was scored on).
pub const DEFAULT_TEST_SEED: u64 = 20_211_130;

/// A method to score.
#[derive(Clone, Debug, PartialEq)]
pub enum Entry {
    /// All durations 0.
    DoNothing,
    /// Uniform random actions in the bounds.
    Random,
    /// A method trained here, in one shot, on the problem (its label, its settings).
    Method {
        /// The row's name.
        label: String,
        /// The method (not TD3, which trains through `qrl train`).
        method: MethodSection,
    },
    /// A trained run directory (any method).
    Run(PathBuf),
}

/// What to compare and how.
#[derive(Clone, Debug, PartialEq)]
pub struct CompareOptions {
    /// The methods, in the order of the table.
    pub entries: Vec<Entry>,
    /// Seed of the test episodes.
    pub test_seed: u64,
    /// Test episodes per method.
    pub trajectories: usize,
    /// The label of the row every other is paired against; `None`: the best model-based
    /// open loop (see the module docs).
    pub reference: Option<String>,
}

/// The paired difference of a row to the reference.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    /// Mean of `m_i - r_i`.
    pub mean: f64,
    /// Its standard error.
    pub se: f64,
    /// `win`, `loss` or `level` (95 % interval).
    pub verdict: String,
}

/// One method's row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The row's name.
    pub label: String,
    /// The method's kind (`td3`, `robust-grape`, `do-nothing`, ...).
    pub method: String,
    /// Mean of the metric.
    pub mean: f64,
    /// Standard error of the mean.
    pub se: f64,
    /// Median.
    pub median: f64,
    /// 5th percentile.
    pub p5: f64,
    /// Worst episode.
    pub worst: f64,
    /// The paired difference to the reference (`None` on the reference's own row).
    pub paired: Option<Paired>,
    /// What it spent to produce its policy (`None` for doing nothing and random).
    pub budget: Option<Budget>,
    /// For a run directory trained on a problem other than the one compared on: the first
    /// difference of the two `[env]` sections.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub other_problem: Option<String>,
    /// The run directory, for rows that come from one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_dir: Option<PathBuf>,
}

/// Runs of one method over training seeds: run directories whose names differ only in a
/// trailing `-sN` (`fast-s4`, `fast-s5`, ...), aggregated as rliable does (Agarwal et al.,
/// NeurIPS 2021): the interquartile mean of the runs' means with a percentile bootstrap
/// interval over runs (one task, so the stratified bootstrap resamples the runs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Group {
    /// The shared name (`fast`).
    pub label: String,
    /// The runs' labels, in table order.
    pub runs: Vec<String>,
    /// Each run's mean metric.
    pub run_means: Vec<f64>,
    /// Interquartile mean of `run_means` (`scipy.stats.trim_mean(x, 0.25)`).
    pub iqm: f64,
    /// 95 % percentile-bootstrap interval of the IQM (10 000 resamples of the runs).
    pub iqm_ci: [f64; 2],
    /// Mean over runs of each run's paired difference to the reference.
    pub paired_mean: f64,
    /// Its 95 % percentile-bootstrap interval over runs.
    pub paired_ci: [f64; 2],
    /// `win`, `loss` or `level`: whether `paired_ci` excludes zero.
    pub verdict: String,
}

/// The scoreboard (`qrl compare --json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompareReport {
    /// The problem's name.
    pub problem: String,
    /// The headline metric (`fidelity`, `approximation ratio`).
    pub metric: String,
    /// The strength tested at (`0.1`, `0.05-0.2`).
    pub strength: String,
    /// Seed of the test episodes.
    pub test_seed: u64,
    /// Test episodes per method.
    pub trajectories: usize,
    /// The reference row's label.
    pub reference: String,
    /// Every row, in the order asked for.
    pub rows: Vec<Row>,
    /// Runs of one method over several training seeds, aggregated.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<Group>,
    /// Each row's per-episode metrics, in episode order (not written to the record).
    #[serde(skip)]
    pub metrics: Vec<Vec<f64>>,
}

/// Scores every entry of `opts` on `problem` (see the module docs).
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `--test-seed` when a run used it,
/// `--trajectories` out of range, `--method td3`; the runs', methods' and evaluations'
/// errors.
pub fn compare(problem: &ExperimentConfig, opts: &CompareOptions) -> Result<CompareReport> {
    crate::config::check_episode_count("--trajectories", opts.trajectories)?;
    if opts.entries.is_empty() {
        return Err(ExperimentError::invalid("--method", "nothing to compare"));
    }
    let env_cfg = crate::envs::env_config(&problem.env)?;
    let spec = env_cfg.spec().clone();
    let mut test = problem.clone();
    test.eval.seed = opts.test_seed;
    test.eval.trajectories = opts.trajectories;
    let mut scored: Vec<(Row, Vec<f64>)> = Vec::with_capacity(opts.entries.len());
    for entry in &opts.entries {
        let (row, metrics) = match entry {
            Entry::DoNothing => {
                let mut p = rl_core::ZeroPolicy {
                    obs_dim: spec.obs_dim,
                    act_dim: spec.act_dim,
                };
                (
                    bare("do nothing", "do-nothing"),
                    metrics(&mut p, &env_cfg, &test)?,
                )
            }
            Entry::Random => {
                let mut p = rl_core::RandomPolicy::new(
                    spec.obs_dim,
                    spec.action_low.iter().map(|&x| x as f32).collect(),
                    spec.action_high.iter().map(|&x| x as f32).collect(),
                    opts.test_seed ^ 0x5EED,
                );
                (bare("random", "random"), metrics(&mut p, &env_cfg, &test)?)
            }
            Entry::Method { label, method } => {
                if method.is_td3() {
                    return Err(ExperimentError::invalid(
                        "--method",
                        "td3 trains through `qrl train`; compare its run directory with --run",
                    ));
                }
                let mut config = problem.clone();
                config.method = method.clone();
                config.validate()?;
                let start = Instant::now();
                let (record, _, mut budget) = crate::method::train_method(&config, &env_cfg)?;
                budget.wall_s = start.elapsed().as_secs_f64();
                let mut policy = LoadedPolicy::from_record(record, spec.obs_dim)?;
                let mut row = bare(label, method.kind());
                row.budget = Some(budget);
                (row, policy.metrics(&env_cfg, &test)?)
            }
            Entry::Run(dir) => run_row(dir, problem, &env_cfg, &test, opts.test_seed)?,
        };
        scored.push((row, metrics));
    }
    let reference = match &opts.reference {
        None => reference_index(&scored),
        Some(label) => scored
            .iter()
            .position(|(r, _)| &r.label == label)
            .ok_or_else(|| {
                ExperimentError::invalid(
                    "--reference",
                    format!(
                        "no row is labelled `{label}`; the rows: {}",
                        scored
                            .iter()
                            .map(|(r, _)| r.label.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?,
    };
    let rows = scored
        .iter()
        .enumerate()
        .map(|(i, (row, m))| {
            let mut row = row.clone();
            let s = summary(m);
            row.mean = s.0;
            row.se = s.1;
            row.median = s.2;
            row.p5 = s.3;
            row.worst = s.4;
            if i != reference {
                row.paired = Some(paired(m, &scored[reference].1));
            }
            row
        })
        .collect::<Vec<_>>();
    let p = env_cfg.params();
    Ok(CompareReport {
        problem: problem.name.clone(),
        metric: crate::envs::metric_name(&problem.env).to_owned(),
        strength: crate::config::strength_label(
            p.delta,
            p.delta_low,
            Some(p.delta_power).filter(|&k| k != 1.0),
        ),
        test_seed: opts.test_seed,
        trajectories: opts.trajectories,
        reference: rows[reference].label.clone(),
        groups: groups(&rows, opts.test_seed),
        rows,
        metrics: scored.into_iter().map(|(_, m)| m).collect(),
    })
}

/// The name of a run without its trailing `-sN`, when it has one.
fn seed_stem(label: &str) -> Option<&str> {
    let (stem, seed) = label.rsplit_once("-s")?;
    (!stem.is_empty() && !seed.is_empty() && seed.bytes().all(|b| b.is_ascii_digit()))
        .then_some(stem)
}

/// The groups of at least two runs sharing a [`seed_stem`].
fn groups(rows: &[Row], seed: u64) -> Vec<Group> {
    let mut stems: Vec<&str> = Vec::new();
    for r in rows.iter().filter(|r| r.run_dir.is_some()) {
        if let Some(stem) = seed_stem(&r.label)
            && !stems.contains(&stem)
        {
            stems.push(stem);
        }
    }
    stems
        .into_iter()
        .filter_map(|stem| {
            let members: Vec<&Row> = rows
                .iter()
                .filter(|r| r.run_dir.is_some() && seed_stem(&r.label) == Some(stem))
                .collect();
            if members.len() < 2 {
                return None;
            }
            let means: Vec<f64> = members.iter().map(|r| r.mean).collect();
            let diffs: Vec<f64> = members
                .iter()
                .map(|r| r.paired.as_ref().map_or(0.0, |p| p.mean))
                .collect();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xB007);
            let iqm_ci = bootstrap(&means, trim_mean, &mut rng);
            let paired_ci = bootstrap(&diffs, |x| x.iter().sum::<f64>() / x.len() as f64, &mut rng);
            Some(Group {
                label: stem.to_owned(),
                runs: members.iter().map(|r| r.label.clone()).collect(),
                iqm: trim_mean(&means),
                iqm_ci,
                paired_mean: diffs.iter().sum::<f64>() / diffs.len() as f64,
                verdict: verdict(paired_ci[0] > 0.0, paired_ci[1] < 0.0),
                paired_ci,
                run_means: means,
            })
        })
        .collect()
}

/// `scipy.stats.trim_mean(x, 0.25)`: the mean after cutting `floor(n / 4)` values from
/// each end of the sorted sample.
fn trim_mean(x: &[f64]) -> f64 {
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    let cut = s.len() / 4;
    let kept = &s[cut..s.len() - cut];
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// The 95 % percentile interval of `stat` over 10 000 resamples of `x` with replacement.
fn bootstrap(
    x: &[f64],
    stat: impl Fn(&[f64]) -> f64,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> [f64; 2] {
    use rand::Rng;
    let reps = 10_000;
    let mut resample = vec![0.0; x.len()];
    let mut stats: Vec<f64> = (0..reps)
        .map(|_| {
            for v in resample.iter_mut() {
                *v = x[rng.random_range(0..x.len())];
            }
            stat(&resample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    [quantile(&stats, 0.025), quantile(&stats, 0.975)]
}

fn verdict(win: bool, loss: bool) -> String {
    match (win, loss) {
        (true, _) => "win",
        (_, true) => "loss",
        _ => "level",
    }
    .to_owned()
}

impl Entry {
    /// An entry by name: `do-nothing`, `random`, a method kind with its default settings
    /// (`grape`, `robust-grape`, `feedback-grape`, `linear-pg`), or a TOML file holding a
    /// `[method]` table (labelled by the file's stem).
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] naming `--method` for an unknown name; the file's
    /// IO and parse errors.
    pub fn parse(spec: &str) -> Result<Self> {
        match spec {
            "do-nothing" => return Ok(Self::DoNothing),
            "random" => return Ok(Self::Random),
            _ => {}
        }
        let path = Path::new(spec);
        let (label, table) = if path.extension().is_some_and(|e| e == "toml") {
            let text = fsio::read_to_string(path)?;
            let table: toml::Table =
                toml::from_str(&text).map_err(|e| ExperimentError::Config {
                    origin: spec.to_owned(),
                    message: e.to_string(),
                })?;
            let label = path
                .file_stem()
                .map_or_else(|| spec.to_owned(), |s| s.to_string_lossy().into_owned());
            let Some(toml::Value::Table(method)) = table.get("method") else {
                return Err(ExperimentError::invalid(
                    "--method",
                    format!("`{spec}` has no [method] table"),
                ));
            };
            crate::method::check_refused_keys(method)?;
            (label, toml::Value::Table(method.clone()))
        } else {
            let mut t = toml::Table::new();
            t.insert("kind".to_owned(), toml::Value::String(spec.to_owned()));
            (spec.to_owned(), toml::Value::Table(t))
        };
        let method: MethodSection = table.try_into().map_err(|e: toml::de::Error| {
            ExperimentError::invalid(
                "--method",
                format!("`{spec}`: {e} (or do-nothing, random, a TOML file with a [method] table)"),
            )
        })?;
        Ok(Self::Method { label, method })
    }
}

fn bare(label: &str, method: &str) -> Row {
    Row {
        label: label.to_owned(),
        method: method.to_owned(),
        mean: f64::NAN,
        se: f64::NAN,
        median: f64::NAN,
        p5: f64::NAN,
        worst: f64::NAN,
        paired: None,
        budget: None,
        other_problem: None,
        run_dir: None,
    }
}

/// A run directory's row: its policy on the test episodes, its recorded budget.
fn run_row(
    dir: &Path,
    problem: &ExperimentConfig,
    env_cfg: &qenv::EnvConfig,
    test: &ExperimentConfig,
    test_seed: u64,
) -> Result<(Row, Vec<f64>)> {
    let paths = RunPaths::new(dir);
    let text = fsio::read_to_string(&paths.config())?;
    let saved = ExperimentConfig::from_toml_str(&paths.config().display().to_string(), &text, &[])?;
    let used = [
        (saved.seed, "its run seed"),
        (
            saved.eval.seed,
            "its eval.seed (eval.json was scored on it)",
        ),
    ]
    .into_iter()
    .chain(
        (saved.method.is_td3() && saved.train.select_every > 0).then_some((
            saved.train.select_seed,
            "its policy selection's train.select_seed",
        )),
    );
    for (seed, what) in used {
        if seed == test_seed {
            return Err(ExperimentError::invalid(
                "--test-seed",
                format!(
                    "{test_seed} is {what} in `{}`: choose a seed no run has used",
                    dir.display()
                ),
            ));
        }
    }
    let summary: Option<crate::run::TrainOutcome> = paths
        .summary_json()
        .exists()
        .then(|| fsio::read(&paths.summary_json()))
        .transpose()?
        .map(|b| serde_json::from_slice(&b))
        .transpose()?;
    let label = dir.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let mut row = bare(&label, saved.method.kind());
    row.run_dir = Some(dir.to_owned());
    row.budget = summary.and_then(|s| s.budget);
    if saved.env != problem.env {
        row.other_problem = Some(first_env_difference(&saved, problem)?);
    }
    let mut policy = LoadedPolicy::load_saved(dir, &saved, env_cfg.spec().obs_dim)?;
    Ok((row, policy.metrics(env_cfg, test)?))
}

/// The first `env.*` key whose value differs between the two configurations.
fn first_env_difference(a: &ExperimentConfig, b: &ExperimentConfig) -> Result<String> {
    fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<(String, String)>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    flatten(&format!("{prefix}.{k}"), v, out);
                }
            }
            v => out.push((prefix.to_owned(), v.to_string())),
        }
    }
    let keys = |c: &ExperimentConfig| -> Result<Vec<(String, String)>> {
        let value = toml::Value::try_from(&c.env).map_err(|e| ExperimentError::Config {
            origin: "comparing problems".to_owned(),
            message: e.to_string(),
        })?;
        let mut out = Vec::new();
        flatten("env", &value, &mut out);
        Ok(out)
    };
    let (ka, kb) = (keys(a)?, keys(b)?);
    let value = |k: &[(String, String)], key: &str| {
        k.iter()
            .find(|(n, _)| n == key)
            .map_or_else(|| "absent".to_owned(), |(_, v)| v.clone())
    };
    Ok(ka
        .iter()
        .chain(&kb)
        .map(|(n, _)| n.as_str())
        .find(|n| {
            let (x, y) = (value(&ka, n), value(&kb, n));
            // A key one side leaves out at its empty default is no difference.
            let empty = |v: &str| ["absent", "[]", "0", "0.0", "false"].contains(&v);
            x != y && !(empty(&x) && empty(&y))
        })
        .map_or_else(
            || "the [env] sections differ".to_owned(),
            |n| {
                format!(
                    "`{n}` trained at {}, compared at {}",
                    value(&ka, n),
                    value(&kb, n)
                )
            },
        ))
}

/// The per-episode metrics of `policy` on the test episodes.
pub(crate) fn metrics<P: rl_core::Policy>(
    policy: &mut P,
    env_cfg: &qenv::EnvConfig,
    test: &ExperimentConfig,
) -> Result<Vec<f64>> {
    let e = &test.eval;
    let outcomes = crate::eval::evaluate_outcomes(
        policy,
        env_cfg,
        &test.device,
        e.trajectories,
        e.seed,
        e.batch,
    )?;
    Ok(outcomes.into_iter().map(|o| o.metric).collect())
}

/// The best open-loop model-based row, else doing nothing, else the first.
fn reference_index(scored: &[(Row, Vec<f64>)]) -> usize {
    let mean = |m: &[f64]| m.iter().sum::<f64>() / m.len().max(1) as f64;
    scored
        .iter()
        .enumerate()
        .filter(|(_, (r, _))| {
            ["grape", "robust-grape", "tqa", "robust-tqa"].contains(&r.method.as_str())
        })
        .max_by(|a, b| mean(&a.1.1).total_cmp(&mean(&b.1.1)))
        .map(|(i, _)| i)
        .or_else(|| scored.iter().position(|(r, _)| r.method == "do-nothing"))
        .unwrap_or(0)
}

/// Mean, standard error, median, 5th percentile, worst.
fn summary(m: &[f64]) -> (f64, f64, f64, f64, f64) {
    let n = m.len();
    let mean = m.iter().sum::<f64>() / n as f64;
    let se = if n > 1 {
        (m.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64 / n as f64).sqrt()
    } else {
        f64::NAN
    };
    let mut s = m.to_vec();
    s.sort_by(f64::total_cmp);
    (mean, se, quantile(&s, 0.5), quantile(&s, 0.05), s[0])
}

/// The `q` quantile of sorted values, interpolated linearly between order statistics
/// (NumPy's default `linear` method).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = q * (sorted.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

fn paired(m: &[f64], reference: &[f64]) -> Paired {
    let d: Vec<f64> = m.iter().zip(reference).map(|(a, b)| a - b).collect();
    let (mean, se, ..) = summary(&d);
    Paired {
        mean,
        se,
        verdict: verdict(mean - 1.96 * se > 0.0, mean + 1.96 * se < 0.0),
    }
}

impl CompareReport {
    /// Writes the performance profile as `<stem>.png` and `<stem>.svg` (none without the
    /// `plots` feature): per method, the fraction of test episodes whose metric exceeds
    /// `tau`, against the nines of `tau`, `-log10(1 - tau)` (0.99 is 2, 0.999 is 3), so
    /// the methods near 1 are told apart.
    ///
    /// # Errors
    /// [`ExperimentError::Io`] when a file cannot be written.
    pub fn plot_profile(&self, stem: &Path) -> Result<Vec<PathBuf>> {
        use crate::plot::{Labels, Point, Series};
        let nines = |m: f64| -(1.0 - m).max(1e-12).log10();
        let series: Vec<Series> = self
            .rows
            .iter()
            .zip(&self.metrics)
            .filter(|(_, m)| !m.is_empty())
            .map(|(r, m)| {
                let mut s = m.clone();
                s.sort_by(f64::total_cmp);
                let n = s.len();
                // About 400 points per curve: every k-th order statistic.
                let step = (n / 400).max(1);
                let points = (0..n)
                    .step_by(step)
                    .chain(std::iter::once(n - 1))
                    .map(|k| Point {
                        x: nines(s[k]),
                        y: (n - 1 - k) as f64 / n as f64,
                    })
                    .collect();
                Series {
                    label: r.label.clone(),
                    points,
                }
            })
            .collect();
        crate::plot::line_plot(
            stem,
            &Labels {
                title: format!(
                    "{}: {} test episodes at d = {}",
                    self.problem, self.trajectories, self.strength
                ),
                x: format!("nines of {} tau: -log10(1 - tau)", self.metric),
                y: format!("fraction of episodes with {} > tau", self.metric),
            },
            &series,
        )
    }

    /// The table in Markdown, with a line that says what was compared.
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "{}: {} at d = {}, {} test episodes from seed {}, paired against `{}`\n\n",
            self.problem,
            self.metric,
            self.strength,
            self.trajectories,
            self.test_seed,
            self.reference
        );
        out.push_str("| method | kind | mean ± SE | median | 5th pct | worst | paired Δ ± SE | verdict | training episodes | validation episodes | shots | model evaluations | wall s | read |\n");
        out.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
        for r in &self.rows {
            let (delta, verdict) = r.paired.as_ref().map_or_else(
                || ("reference".to_owned(), String::new()),
                |p| {
                    (
                        format!("{} ± {}", signed(p.mean), small(p.se)),
                        p.verdict.clone(),
                    )
                },
            );
            let b = r.budget.as_ref();
            let n = |f: fn(&Budget) -> u64| b.map_or_else(|| "-".to_owned(), |b| f(b).to_string());
            out.push_str(&format!(
                "| {}{} | {} | {:.4} ± {} | {:.4} | {:.4} | {:.4} | {delta} | {verdict} | {} | {} | {} | {} | {} | {} |\n",
                r.label,
                if r.other_problem.is_some() { " †" } else { "" },
                r.method,
                r.mean,
                small(r.se),
                r.median,
                r.p5,
                r.worst,
                n(|b| b.training_episodes),
                n(|b| b.validation_episodes),
                n(|b| b.shots),
                n(|b| b.model_evaluations),
                b.map_or_else(|| "-".to_owned(), |b| format!("{:.1}", b.wall_s)),
                b.map_or_else(|| "-".to_owned(), |b| b.access.describe()),
            ));
        }
        if !self.groups.is_empty() {
            out.push_str("\n| runs over training seeds | runs | IQM of run means [95 % CI] | paired Δ over runs [95 % CI] | verdict |\n|---|---|---|---|---|\n");
            for g in &self.groups {
                out.push_str(&format!(
                    "| {} | {} | {:.4} [{:.4}, {:.4}] | {} [{}, {}] | {} |\n",
                    g.label,
                    g.runs.len(),
                    g.iqm,
                    g.iqm_ci[0],
                    g.iqm_ci[1],
                    signed(g.paired_mean),
                    signed(g.paired_ci[0]),
                    signed(g.paired_ci[1]),
                    g.verdict
                ));
            }
        }
        for r in self.rows.iter().filter(|r| r.other_problem.is_some()) {
            out.push_str(&format!(
                "\n† {} was trained on another problem: {}\n",
                r.label,
                r.other_problem.as_deref().unwrap_or_default()
            ));
        }
        out
    }
}

/// A standard error with two significant digits when four decimals would show 0.0000
/// (rounding noise below 1e-12 shown as 0).
fn small(x: f64) -> String {
    if x.abs() < 1e-12 {
        "0".to_owned()
    } else if x.abs() < 5e-5 {
        format!("{x:.1e}")
    } else {
        format!("{x:.4}")
    }
}

/// A difference with its sign, as [`small`].
fn signed(x: f64) -> String {
    if x != 0.0 && x.abs() < 5e-5 {
        format!("{x:+.1e}")
    } else {
        format!("{x:+.4}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_interquartile_mean_is_scipy_s_trim_mean_at_a_quarter() {
        // scipy.stats.trim_mean([1, 2, 3, 100], 0.25) = 2.5; of 3 values nothing is cut.
        assert_eq!(trim_mean(&[100.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(trim_mean(&[1.0, 2.0, 6.0]), 3.0);
        assert_eq!(seed_stem("fast-s12"), Some("fast"));
        assert_eq!(seed_stem("fast-s"), None);
        assert_eq!(seed_stem("robust-grape"), None);
    }

    #[test]
    fn quantiles_match_numpy_s_linear_method() {
        // numpy.percentile([1, 2, 3, 4, 10], [5, 50]) = [1.2, 3.0]
        let s = [1.0, 2.0, 3.0, 4.0, 10.0];
        assert!((quantile(&s, 0.05) - 1.2).abs() < 1e-12);
        assert_eq!(quantile(&s, 0.5), 3.0);
        // numpy.median([1, 2, 3, 4]) = 2.5
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), 2.5);
    }

    #[test]
    fn a_paired_difference_is_a_win_only_when_its_interval_excludes_zero() {
        let r = [0.5, 0.6, 0.7, 0.8];
        let up: Vec<f64> = r.iter().map(|x| x + 0.01).collect();
        let p = paired(&up, &r);
        assert!((p.mean - 0.01).abs() < 1e-12 && p.se < 1e-12);
        assert_eq!(p.verdict, "win");
        // Differences +-0.1 around 0: level, though each episode differs.
        let mixed = [0.6, 0.5, 0.8, 0.7];
        assert_eq!(paired(&mixed, &r).verdict, "level");
        let down: Vec<f64> = r.iter().map(|x| x - 0.02).collect();
        assert_eq!(paired(&down, &r).verdict, "loss");
    }
}
