//! `qrl report`: merges run directories into one table (Markdown and CSV) and overlays
//! their training curves (the paper's Fig. 6, 8 and 11: one curve per run).

use std::path::{Path, PathBuf};

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::fsio::{self, RunPaths};
use crate::plot::{self, Labels, Point, Series};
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
            r.config.env.strength_label(),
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

/// The rows as CSV. `delta_low` is the lower end of a training spread of strengths
/// (`env.delta_low`; empty for one strength, when `delta` is the strength itself), and
/// `delta_power` the power of its law (`env.delta_power`; empty when uniform).
pub fn csv(rows: &[ReportRow]) -> String {
    /// One row of the table; empty cells for what a run does not have.
    #[derive(serde::Serialize)]
    struct Row {
        run: String,
        preset: String,
        delta: String,
        delta_low: String,
        delta_power: String,
        seed: u64,
        trajectories: usize,
        finished: bool,
        last_epoch_metric: String,
        agent_mean: String,
        agent_std: String,
        agent_n: Option<usize>,
        do_nothing_mean: String,
        random_mean: String,
        wall_s: String,
    }
    let f = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.6}"));
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        let o = r.outcome.as_ref();
        let e = o.and_then(|o| o.eval.as_ref());
        // Writing into a Vec cannot fail.
        let _ = w.serialize(Row {
            run: r.config.name.clone(),
            preset: format!("{:?}", r.config.env.preset),
            // Rust's shortest form (`0`, `2`, `0.05`), as in the tables.
            delta: r.config.env.delta.to_string(),
            delta_low: r
                .config
                .env
                .delta_low
                .map_or(String::new(), |l| l.to_string()),
            delta_power: r
                .config
                .env
                .delta_power
                .map_or(String::new(), |k| k.to_string()),
            seed: r.config.seed,
            trajectories: o.map_or(0, |o| o.trajectories),
            finished: o.is_some_and(|o| o.finished),
            last_epoch_metric: f(o.and_then(|o| o.last_epoch_metric)),
            agent_mean: f(e.map(|e| e.agent.mean)),
            agent_std: f(e.map(|e| e.agent.std)),
            agent_n: e.map(|e| e.agent.n),
            do_nothing_mean: f(e.map(|e| e.do_nothing.mean)),
            random_mean: f(e.map(|e| e.random.mean)),
            wall_s: f(o.map(|o| o.wall_s)),
        });
    }
    if rows.is_empty() {
        let _ = w.write_record([
            "run",
            "preset",
            "delta",
            "delta_low",
            "delta_power",
            "seed",
            "trajectories",
            "finished",
            "last_epoch_metric",
            "agent_mean",
            "agent_std",
            "agent_n",
            "do_nothing_mean",
            "random_mean",
            "wall_s",
        ]);
    }
    String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
}

/// One run's training curve, read from its `epochs.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    /// Legend label: `d = <delta>, seed <seed>`, prefixed by the run name when two runs
    /// would otherwise share a label.
    pub label: String,
    /// Trajectories completed at the end of each epoch.
    pub trajectories: Vec<f64>,
    /// Observation samples (shots) spent by the end of each epoch, in process or on a
    /// device; empty when the file has no `shots` column.
    pub shots: Vec<f64>,
    /// Mean headline metric of each epoch (Fig. 6b, 8b, 11b).
    pub epoch_mean: Vec<f64>,
    /// Running mean of the metric over all trajectories so far (Fig. 6a).
    pub running_mean: Vec<f64>,
}

/// Reads the training curve of every TD3 row (a TD3 row without an `epochs.csv` yet is an
/// error; the one-shot methods train without epochs and have none).
pub fn curves(rows: &[ReportRow]) -> Result<Vec<Curve>> {
    let rows: Vec<&ReportRow> = rows.iter().filter(|r| r.config.method.is_td3()).collect();
    let short = |r: &&ReportRow| {
        format!(
            "d = {}, seed {}",
            r.config.env.strength_label(),
            r.config.seed
        )
    };
    let labels: Vec<String> = rows.iter().map(short).collect();
    let unique = labels
        .iter()
        .enumerate()
        .all(|(i, l)| !labels[..i].contains(l));
    rows.iter()
        .zip(labels)
        .map(|(r, label)| {
            let path = RunPaths::new(&r.run_dir).epochs_csv();
            let text = fsio::read_to_string(&path)?;
            let label = if unique {
                label
            } else {
                format!("{}: {label}", r.config.name)
            };
            parse_epochs(&path, &text, label)
        })
        .collect()
}

fn parse_epochs(path: &Path, text: &str, label: String) -> Result<Curve> {
    let bad = |message: String| ExperimentError::Malformed {
        path: path.to_owned(),
        message,
    };
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header = reader.headers().map_err(|e| bad(e.to_string()))?.clone();
    if header.is_empty() {
        return Err(bad("empty file".to_owned()));
    }
    let column = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| bad(format!("no `{name}` column")))
    };
    let cols = [
        column("trajectories")?,
        column("mean_metric")?,
        column("running_mean_metric")?,
    ];
    // Optional: a curve against shots needs it, one against trajectories does not.
    let shots_col = header.iter().position(|h| h == "shots");
    let mut curve = Curve {
        label,
        trajectories: Vec::new(),
        shots: Vec::new(),
        epoch_mean: Vec::new(),
        running_mean: Vec::new(),
    };
    for (i, record) in reader.records().enumerate() {
        let record = record.map_err(|e| bad(format!("line {}: {e}", i + 2)))?;
        let mut v = [0.0; 3];
        for (k, &c) in cols.iter().enumerate() {
            v[k] = record
                .get(c)
                .and_then(|f| f.parse::<f64>().ok())
                .ok_or_else(|| bad(format!("line {}: no number in column {}", i + 2, c + 1)))?;
        }
        curve.trajectories.push(v[0]);
        curve.epoch_mean.push(v[1]);
        curve.running_mean.push(v[2]);
        if let Some(c) = shots_col {
            let shots = record
                .get(c)
                .and_then(|f| f.parse::<f64>().ok())
                .ok_or_else(|| bad(format!("line {}: no number in column {}", i + 2, c + 1)))?;
            curve.shots.push(shots);
        }
    }
    Ok(curve)
}

/// The horizontal axis of [`plot_curves`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CurveAxis {
    /// Trajectories completed (Fig. 6, 8, 11).
    #[default]
    Trajectories,
    /// Observation samples spent: what a run costs on a device.
    Shots,
}

/// Writes the overlaid training curves of `rows`: per-epoch means to `<stem>.png/.svg` and
/// running means to `<stem>_running.png/.svg`, against `axis`; returns the paths written.
pub fn plot_curves(
    stem: &Path,
    rows: &[ReportRow],
    metric: &str,
    axis: CurveAxis,
) -> Result<Vec<PathBuf>> {
    let curves = curves(rows)?;
    if axis == CurveAxis::Shots
        && let Some((c, r)) = curves
            .iter()
            .zip(rows)
            .find(|(c, _)| c.shots.len() != c.trajectories.len())
    {
        return Err(ExperimentError::Malformed {
            path: r.run_dir.join("epochs.csv"),
            message: format!("no `shots` column to plot `{}` against shots", c.label),
        });
    }
    let x_label = match axis {
        CurveAxis::Trajectories => "trajectories",
        CurveAxis::Shots => "shots",
    };
    let series = |running: bool| -> Vec<Series> {
        curves
            .iter()
            .map(|c| Series {
                label: c.label.clone(),
                points: match axis {
                    CurveAxis::Trajectories => &c.trajectories,
                    CurveAxis::Shots => &c.shots,
                }
                .iter()
                .zip(if running {
                    &c.running_mean
                } else {
                    &c.epoch_mean
                })
                .map(|(&x, &y)| Point { x, y })
                .collect(),
            })
            .collect()
    };
    let mut written = plot::line_plot(
        stem,
        &Labels {
            title: format!("{metric}: mean over each epoch (training, with exploration noise)"),
            x: x_label.into(),
            y: metric.into(),
        },
        &series(false),
    )?;
    let mut running_stem = stem.as_os_str().to_owned();
    running_stem.push("_running");
    written.extend(plot::line_plot(
        Path::new(&running_stem),
        &Labels {
            title: format!("{metric}: running mean over all trajectories so far"),
            x: x_label.into(),
            y: metric.into(),
        },
        &series(true),
    )?);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_gives_both_ends_of_a_spread() {
        let row = |set: &[&str]| ReportRow {
            run_dir: PathBuf::from("r"),
            config: crate::presets::load_with("two_qubit_quick", set).unwrap(),
            outcome: None,
        };
        let text = csv(&[
            row(&["env.delta=0.2", "env.delta_low=0.05"]),
            row(&["env.delta=0.01"]),
            row(&["env.delta=0.2", "env.delta_low=0", "env.delta_power=2"]),
        ]);
        let lines: Vec<Vec<&str>> = text.lines().map(|l| l.split(',').collect()).collect();
        assert_eq!(lines.len(), 4);
        let col = |name: &str| lines[0].iter().position(|c| *c == name).unwrap();
        let (d, low, k) = (col("delta"), col("delta_low"), col("delta_power"));
        assert!(lines.iter().all(|l| l.len() == lines[0].len()), "{text}");
        assert_eq!(
            (lines[1][d], lines[1][low], lines[1][k]),
            ("0.2", "0.05", "")
        );
        assert_eq!((lines[2][d], lines[2][low], lines[2][k]), ("0.01", "", ""));
        assert_eq!((lines[3][d], lines[3][low], lines[3][k]), ("0.2", "0", "2"));
        // A field with a comma or a quote is quoted, and reads back whole.
        let mut odd = row(&[]);
        odd.config.name = "a,b \"c\"".to_owned();
        let text = csv(&[odd]);
        let mut reader = ::csv::Reader::from_reader(text.as_bytes());
        let rec = reader.records().next().unwrap().unwrap();
        assert_eq!(&rec[0], "a,b \"c\"");
        assert_eq!(rec.len(), lines[0].len());
    }

    #[test]
    fn epochs_csv_is_read_by_column_name() {
        let text = "epoch,trajectories,mean_metric,std_metric,running_mean_metric\n\
                    1,200,0.5,0.1,0.5\n2,400,0.7,0.1,0.6\n";
        let c = parse_epochs(Path::new("e.csv"), text, "x".into()).unwrap();
        assert_eq!(c.trajectories, vec![200.0, 400.0]);
        assert_eq!(c.epoch_mean, vec![0.5, 0.7]);
        assert_eq!(c.running_mean, vec![0.5, 0.6]);
        assert!(c.shots.is_empty());
        let with_shots = "trajectories,mean_metric,running_mean_metric,shots\n\
                          200,0.5,0.5,84000\n400,0.7,0.6,168000\n";
        let c = parse_epochs(Path::new("e.csv"), with_shots, "x".into()).unwrap();
        assert_eq!(c.shots, vec![84_000.0, 168_000.0]);
        let err = parse_epochs(Path::new("e.csv"), "epoch,trajectories\n", "x".into())
            .unwrap_err()
            .to_string();
        assert!(err.contains("mean_metric"), "{err}");
        let err = parse_epochs(
            Path::new("e.csv"),
            "trajectories,mean_metric,running_mean_metric\n200,oops,0.5\n",
            "x".into(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("line 2"), "{err}");
    }
}
