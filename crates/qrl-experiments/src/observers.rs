//! Observers: the JSONL log, the per-epoch CSV, the progress bar and the console printer.
//!
//! They are the only place where a training run writes anything, so the loop in
//! (`rl-core`'s `Trainer`) stays free of IO.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

#[cfg(feature = "progress")]
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use rl_core::{BoxError, EpochRecord, Observer, TrajectoryRecord};

use crate::error::{ExperimentError, Result};

/// One line of `log.jsonl`.
#[derive(Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum LogLine<'a> {
    Trajectory(&'a TrajectoryRecord),
    Epoch(&'a EpochRecord),
}

/// Appends trajectory and epoch records to a JSONL file.
///
/// The file is flushed at every epoch and whenever [`JsonlLogger::flush`] is called (before
/// a checkpoint), and its length is recorded in the checkpoint so that a resumed run can
/// cut off lines written after the last checkpoint and never duplicate a record.
pub struct JsonlLogger {
    path: PathBuf,
    out: BufWriter<File>,
    trajectories: bool,
}

impl JsonlLogger {
    /// Opens `path` for appending, first truncating it to `keep_bytes` when given (a
    /// missing file starts anew).
    ///
    /// # Errors
    /// [`ExperimentError::Malformed`] naming the file when it is shorter than
    /// `keep_bytes` (lines were lost); its IO errors.
    pub fn open(path: &Path, keep_bytes: Option<u64>, trajectories: bool) -> Result<Self> {
        // A log moved away starts anew; one that is there must hold what was kept.
        let keep_bytes = keep_bytes.filter(|_| path.exists());
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| ExperimentError::io("opening", path, e))?;
        if let Some(len) = keep_bytes {
            // A log shorter than its checkpoint recorded lost lines the resumed run
            // cannot restore: refuse rather than continue with a gap.
            let have = file
                .metadata()
                .map_err(|e| ExperimentError::io("reading metadata of", path, e))?
                .len();
            if have < len {
                return Err(ExperimentError::Malformed {
                    path: path.to_owned(),
                    message: format!(
                        "{have} bytes, the checkpoint was written after {len}: the log was truncated, so its lines since the start are not all there; restore it, or move it away to continue with a log of the resumed part only"
                    ),
                });
            }
            file.set_len(len)
                .map_err(|e| ExperimentError::io("truncating", path, e))?;
        }
        Ok(Self {
            path: path.to_owned(),
            out: BufWriter::new(file),
            trajectories,
        })
    }

    /// Flushes buffered lines and returns the file's length in bytes.
    pub fn flush(&mut self) -> Result<u64> {
        self.out
            .flush()
            .map_err(|e| ExperimentError::io("writing", &self.path, e))?;
        let len = self
            .out
            .get_ref()
            .metadata()
            .map_err(|e| ExperimentError::io("reading metadata of", &self.path, e))?
            .len();
        Ok(len)
    }

    fn write(&mut self, line: &LogLine<'_>) -> Result<()> {
        serde_json::to_writer(&mut self.out, line)?;
        self.out
            .write_all(b"\n")
            .map_err(|e| ExperimentError::io("writing", &self.path, e))
    }
}

impl Observer for JsonlLogger {
    fn on_trajectory(&mut self, record: &TrajectoryRecord) -> std::result::Result<(), BoxError> {
        if self.trajectories {
            self.write(&LogLine::Trajectory(record))?;
        }
        Ok(())
    }
    fn on_epoch(&mut self, record: &EpochRecord) -> std::result::Result<(), BoxError> {
        self.write(&LogLine::Epoch(record))?;
        Ok(self.flush().map(|_| ())?)
    }
}

/// Keeps `epochs.csv` up to date: the whole table is rewritten atomically at each epoch,
/// so the file is always complete and parseable.
pub struct CsvSummary {
    path: PathBuf,
    rows: Vec<EpochRecord>,
}

impl CsvSummary {
    /// A summary at `path` that starts from already completed epochs (on resume), written
    /// at once: a run killed between an epoch boundary and its next checkpoint left rows the
    /// checkpoint does not know, and they must not survive a resume that ends before the
    /// next epoch.
    pub fn open(path: &Path, previous: &[EpochRecord]) -> Result<Self> {
        let summary = Self {
            path: path.to_owned(),
            rows: previous.to_vec(),
        };
        crate::fsio::write_atomic(&summary.path, Self::render(&summary.rows).as_bytes())?;
        Ok(summary)
    }

    /// The CSV text of the given epochs (the `csv` crate; undefined statistics, such as
    /// the loss of an epoch without updates, are empty cells).
    pub fn render(rows: &[EpochRecord]) -> String {
        #[derive(Serialize)]
        struct Row {
            epoch: usize,
            trajectories: usize,
            mean_metric: String,
            std_metric: String,
            mean_return: String,
            running_mean_metric: String,
            updates: u64,
            env_steps: u64,
            mean_critic_loss: String,
            shots: u64,
            wall_s: String,
        }
        let fixed = |x: f64, digits: usize| {
            if x.is_nan() {
                String::new()
            } else {
                format!("{x:.digits$}")
            }
        };
        let mut w = csv::Writer::from_writer(Vec::new());
        let mut header_only = true;
        for r in rows {
            header_only = false;
            let row = Row {
                epoch: r.epoch,
                trajectories: r.trajectories,
                mean_metric: fixed(r.mean_metric, 6),
                std_metric: fixed(r.std_metric, 6),
                mean_return: fixed(r.mean_return, 6),
                running_mean_metric: fixed(r.running_mean_metric, 6),
                updates: r.updates,
                env_steps: r.env_steps,
                mean_critic_loss: if r.mean_critic_loss.is_nan() {
                    String::new()
                } else {
                    format!("{:.6e}", r.mean_critic_loss)
                },
                shots: r.shots,
                wall_s: fixed(r.wall_s, 2),
            };
            // Writing into a Vec cannot fail.
            let _ = w.serialize(row);
        }
        if header_only {
            let _ = w.write_record([
                "epoch",
                "trajectories",
                "mean_metric",
                "std_metric",
                "mean_return",
                "running_mean_metric",
                "updates",
                "env_steps",
                "mean_critic_loss",
                "shots",
                "wall_s",
            ]);
        }
        String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
    }
}

impl Observer for CsvSummary {
    fn on_epoch(&mut self, record: &EpochRecord) -> std::result::Result<(), BoxError> {
        self.rows.push(record.clone());
        Ok(crate::fsio::write_atomic(
            &self.path,
            Self::render(&self.rows).as_bytes(),
        )?)
    }
}

/// How much a command prints while it runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Verbosity {
    /// A progress bar with the running metric and an ETA (on a terminal), plus epoch lines.
    #[default]
    Normal,
    /// Nothing but errors and the final result.
    Quiet,
    /// One JSON object per epoch on stdout, nothing else (for scripts).
    Json,
}

/// Without the `progress` feature there is no bar: the epoch lines alone.
#[cfg(not(feature = "progress"))]
struct ProgressBar;

#[cfg(not(feature = "progress"))]
impl ProgressBar {
    fn finish(&self) {}
    fn set_position(&self, _: u64) {}
    fn set_message(&self, _: String) {}
    fn is_hidden(&self) -> bool {
        true
    }
    fn println(&self, _: String) {}
}

/// The progress bar (indicatif, feature `progress`, on by default) and per-epoch console
/// lines.
pub struct ConsoleProgress {
    bar: Option<ProgressBar>,
    verbosity: Verbosity,
    metric_name: &'static str,
    recent: std::collections::VecDeque<f64>,
}

impl ConsoleProgress {
    /// A progress display for a run of `total` trajectories of which `done` are done.
    pub fn new(total: usize, done: usize, verbosity: Verbosity, metric_name: &'static str) -> Self {
        #[cfg(not(feature = "progress"))]
        let bar: Option<ProgressBar> = {
            let _ = (total, done);
            None
        };
        #[cfg(feature = "progress")]
        let bar = (verbosity == Verbosity::Normal).then(|| {
            let bar = ProgressBar::new(total as u64);
            // The template is a constant checked by the progress-bar tests, so it parses.
            let style = ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} traj  {msg}  ETA {eta}",
            )
            .expect("valid progress template");
            bar.set_style(style);
            bar.set_position(done as u64);
            bar
        });
        Self {
            bar,
            verbosity,
            metric_name,
            recent: std::collections::VecDeque::new(),
        }
    }

    /// Finishes the bar, leaving the last line on screen.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}

/// Set once stdout could not be written to; later output is dropped.
static STDOUT_GONE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Writes `text` to stdout (as `print!`, without a panic). If that fails (the reader of a
/// pipe has gone away, as at the end of `| head`, or a redirected file's disk is full)
/// stdout falls silent for the rest of the process and the caller goes on: training keeps
/// running and every command still writes its files (run directories, `--output`), so
/// only the printed text is lost. Errors other than a closed pipe are reported once on
/// stderr.
pub fn print_stdout(text: &str) {
    use std::sync::atomic::Ordering;
    if STDOUT_GONE.load(Ordering::Relaxed) {
        return;
    }
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
    {
        STDOUT_GONE.store(true, Ordering::Relaxed);
        if e.kind() != std::io::ErrorKind::BrokenPipe {
            eprintln!("warning: writing to stdout failed ({e}); printing nothing more");
        }
    }
}

impl Observer for ConsoleProgress {
    fn on_trajectory(&mut self, record: &TrajectoryRecord) -> std::result::Result<(), BoxError> {
        self.recent.push_back(record.metric);
        if self.recent.len() > 100 {
            self.recent.pop_front();
        }
        if let Some(bar) = &self.bar {
            let avg = self.recent.iter().sum::<f64>() / self.recent.len() as f64;
            bar.set_position(record.index as u64 + 1);
            bar.set_message(format!("{} (last 100) {avg:.4}", self.metric_name));
        }
        Ok(())
    }

    fn on_epoch(&mut self, r: &EpochRecord) -> std::result::Result<(), BoxError> {
        match self.verbosity {
            Verbosity::Quiet => {}
            Verbosity::Json => {
                let mut line = serde_json::to_string(r)?;
                line.push('\n');
                print_stdout(&line);
            }
            Verbosity::Normal => {
                let line = format!(
                    "epoch {:>4}  traj {:>6}  {} {:.4} ± {:.4}  running {:.4}  updates {}  {:.0}s",
                    r.epoch,
                    r.trajectories,
                    self.metric_name,
                    r.mean_metric,
                    r.std_metric,
                    r.running_mean_metric,
                    r.updates,
                    r.wall_s
                );
                // indicatif drops `println` on a hidden bar (output not a terminal).
                match &self.bar {
                    Some(bar) if !bar.is_hidden() => bar.println(line),
                    _ => print_stdout(&format!("{line}\n")),
                }
            }
        }
        Ok(())
    }
}
