//! `qrl report`: merges run directories into one table (Markdown and CSV).

use std::path::{Path, PathBuf};

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::fsio::{self, RunPaths};
use crate::run::TrainOutcome;

/// One row of a report: a run's configuration and results.
#[derive(Clone, Debug, PartialEq)]
pub struct ReportRow {
    /// The run directory.
    pub run_dir: PathBuf,
    /// The run's configuration.
    pub config: ExperimentConfig,
    /// Its summary (absent when the run has not written one yet).
    pub outcome: Option<TrainOutcome>,
}

/// Reads the rows of the given run directories (or of every run directory directly below
/// a given directory that is not itself a run).
pub fn collect(dirs: &[PathBuf]) -> Result<Vec<ReportRow>> {
    let mut rows = Vec::new();
    for dir in dirs {
        let paths = RunPaths::new(dir);
        if paths.config().exists() {
            rows.push(read_row(dir)?);
            continue;
        }
        let entries = std::fs::read_dir(dir).map_err(|e| ExperimentError::io("listing", dir, e))?;
        let mut children: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| RunPaths::new(p).config().exists())
            .collect();
        children.sort();
        if children.is_empty() {
            return Err(ExperimentError::Malformed {
                path: dir.clone(),
                message: "neither a run directory nor a directory of runs".to_owned(),
            });
        }
        for c in children {
            rows.push(read_row(&c)?);
        }
    }
    Ok(rows)
}

fn read_row(dir: &Path) -> Result<ReportRow> {
    let paths = RunPaths::new(dir);
    let text = fsio::read_to_string(&paths.config())?;
    let config =
        ExperimentConfig::from_toml_str(&paths.config().display().to_string(), &text, &[])?;
    let outcome = if paths.summary_json().exists() {
        let bytes = fsio::read(&paths.summary_json())?;
        Some(
            serde_json::from_slice(&bytes).map_err(|e| ExperimentError::Malformed {
                path: paths.summary_json(),
                message: e.to_string(),
            })?,
        )
    } else {
        None
    };
    Ok(ReportRow {
        run_dir: dir.to_owned(),
        config,
        outcome,
    })
}

fn pm(mean: f64, std: f64) -> String {
    format!("{mean:.4} ± {std:.4}")
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[ReportRow]) -> String {
    let mut s = String::from(
        "| run | preset | d | seed | trajectories | last epoch | agent (mean ± std, n) | do nothing | random | wall s |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let o = r.outcome.as_ref();
        let eval = o.and_then(|o| o.eval.as_ref());
        s.push_str(&format!(
            "| {} | {:?} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.config.name,
            r.config.env.preset,
            r.config.env.delta,
            r.config.seed,
            o.map_or("-".to_owned(), |o| format!(
                "{}{}",
                o.trajectories,
                if o.finished { "" } else { " (unfinished)" }
            )),
            o.and_then(|o| o.last_epoch_metric)
                .map_or("-".to_owned(), |m| format!("{m:.4}")),
            eval.map_or("-".to_owned(), |e| format!(
                "{} ({})",
                pm(e.agent.mean, e.agent.std),
                e.agent.n
            )),
            eval.map_or("-".to_owned(), |e| pm(e.do_nothing.mean, e.do_nothing.std)),
            eval.map_or("-".to_owned(), |e| pm(e.random.mean, e.random.std)),
            o.map_or("-".to_owned(), |o| format!("{:.0}", o.wall_s)),
        ));
    }
    s
}

/// The rows as CSV.
pub fn csv(rows: &[ReportRow]) -> String {
    let mut s = String::from(
        "run,preset,delta,seed,trajectories,finished,last_epoch_metric,agent_mean,agent_std,agent_n,do_nothing_mean,random_mean,wall_s\n",
    );
    for r in rows {
        let o = r.outcome.as_ref();
        let e = o.and_then(|o| o.eval.as_ref());
        let f = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.6}"));
        s.push_str(&format!(
            "{},{:?},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.config.name,
            r.config.env.preset,
            r.config.env.delta,
            r.config.seed,
            o.map_or(0, |o| o.trajectories),
            o.is_some_and(|o| o.finished),
            f(o.and_then(|o| o.last_epoch_metric)),
            f(e.map(|e| e.agent.mean)),
            f(e.map(|e| e.agent.std)),
            e.map_or(String::new(), |e| e.agent.n.to_string()),
            f(e.map(|e| e.do_nothing.mean)),
            f(e.map(|e| e.random.mean)),
            f(o.map(|o| o.wall_s)),
        ));
    }
    s
}
