//! File helpers: atomic writes and run directories.
//!
//! Every file this crate writes goes through [`write_atomic`]: the bytes land in a
//! temporary file beside the target, are flushed to disk, and only then renamed over the
//! target. A crash, a full disk or a kill therefore never leaves a half-written
//! checkpoint or config: the old file stays intact until the new one is complete.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{ExperimentError, Result};

/// Writes `bytes` to `path` atomically (temporary file + fsync + rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = dir {
        fs::create_dir_all(dir).map_err(|e| ExperimentError::io("creating directory", dir, e))?;
    }
    let tmp = temporary_for(path);
    let result = (|| {
        let mut f = fs::File::create(&tmp).map_err(|e| ExperimentError::io("creating", &tmp, e))?;
        f.write_all(bytes)
            .map_err(|e| ExperimentError::io("writing", &tmp, e))?;
        f.sync_all()
            .map_err(|e| ExperimentError::io("syncing", &tmp, e))?;
        fs::rename(&tmp, path).map_err(|e| ExperimentError::io("renaming into", path, e))
    })();
    if result.is_err() {
        // Best effort: a leftover temporary file is harmless, but tidy up when we can.
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// The temporary name [`write_atomic`] and [`replace_atomically`] use for `path`: hidden,
/// tagged with the process id, and keeping the extension (plot backends pick their format
/// by it).
fn temporary_for(path: &Path) -> PathBuf {
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".to_owned());
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    path.with_file_name(format!(".{file_name}{TMP_TAG}{}{ext}", std::process::id()))
}

/// The marker of temporary files in their names.
const TMP_TAG: &str = ".tmp-";

/// Lets `write` create the file at a temporary path beside `path`, then renames it over
/// `path` (after an fsync): the file appears complete or not at all. For writers that
/// insist on a path of their own (plot backends).
///
/// # Errors
/// `write`'s error, or the IO error of syncing or renaming (the temporary file is removed).
pub fn replace_atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = dir {
        fs::create_dir_all(dir).map_err(|e| ExperimentError::io("creating directory", dir, e))?;
    }
    let tmp = temporary_for(path);
    let result = write(&tmp).and_then(|()| {
        fs::File::open(&tmp)
            .and_then(|f| f.sync_all())
            .map_err(|e| ExperimentError::io("syncing", &tmp, e))?;
        fs::rename(&tmp, path).map_err(|e| ExperimentError::io("renaming into", path, e))
    });
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Removes the temporary files of writes that a kill interrupted (`.<name>.tmp-<pid>...`)
/// from `dir`. Call it only while holding the directory's [`RunLock`]: then no other
/// process is writing there.
///
/// # Errors
/// The IO error of reading the directory or removing a file.
pub fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    let entries =
        fs::read_dir(dir).map_err(|e| ExperimentError::io("reading directory", dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| ExperimentError::io("reading directory", dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.contains(TMP_TAG) {
            let path = entry.path();
            fs::remove_file(&path).map_err(|e| ExperimentError::io("removing", &path, e))?;
        }
    }
    Ok(())
}

/// Exclusive ownership of a run directory for the life of a process: an advisory lock on
/// its `.lock` file (which holds the owner's process id). The operating system releases the
/// lock when the process ends, however it ends (a kill included), so a lock left by a dead
/// process is never in the way; the file itself may stay.
#[derive(Debug)]
pub struct RunLock {
    _file: fs::File,
}

impl RunLock {
    /// The lock file's name inside a run directory.
    pub const FILE: &'static str = ".lock";

    /// Takes the lock of `dir` (which must exist), or fails at once if another process
    /// holds it.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] naming the directory and the holder's process id
    /// when it is in use; IO errors.
    pub fn acquire(dir: &Path) -> Result<Self> {
        let path = dir.join(Self::FILE);
        let mut file = fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| ExperimentError::io("opening", &path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let holder = fs::read_to_string(&path).unwrap_or_default();
                return Err(ExperimentError::invalid(
                    // Named as what it is: the caller may have given it as --run-dir,
                    // --out or a sweep's job directory.
                    "run directory",
                    format!(
                        "`{}` is in use by another qrl process (pid {}); wait for it to finish or choose another directory",
                        dir.display(),
                        holder.trim()
                    ),
                ));
            }
            Err(fs::TryLockError::Error(e)) => {
                return Err(ExperimentError::io("locking", &path, e));
            }
        }
        file.set_len(0)
            .and_then(|()| file.write_all(std::process::id().to_string().as_bytes()))
            .and_then(|()| file.flush())
            .map_err(|e| ExperimentError::io("writing", &path, e))?;
        Ok(Self { _file: file })
    }
}

/// Refuses what is not a regular file (a FIFO would block the reader forever, a device
/// or a directory is no run file), naming the path; a missing file is left to the read.
fn check_regular(path: &Path) -> Result<()> {
    match fs::metadata(path) {
        Ok(m) if !m.is_file() => Err(ExperimentError::io(
            "reading",
            path,
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "not a regular file (a pipe, a device or a directory)",
            ),
        )),
        _ => Ok(()),
    }
}

/// Reads a whole regular file, naming the path in the error.
pub fn read(path: &Path) -> Result<Vec<u8>> {
    check_regular(path)?;
    fs::read(path).map_err(|e| ExperimentError::io("reading", path, e))
}

/// Reads a whole regular UTF-8 file, naming the path in the error.
pub fn read_to_string(path: &Path) -> Result<String> {
    check_regular(path)?;
    fs::read_to_string(path).map_err(|e| ExperimentError::io("reading", path, e))
}

/// Creates a directory and its parents, naming the path in the error.
pub fn create_dir_all(path: &Path) -> Result<()> {
    fs::create_dir_all(path).map_err(|e| ExperimentError::io("creating directory", path, e))
}

/// Files of a run directory, in one place so writers and readers agree.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunPaths {
    /// The run directory itself.
    pub root: PathBuf,
}

impl RunPaths {
    /// Paths inside `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }
    /// The resolved configuration (`config.toml`).
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    /// The JSONL log of trajectories and epochs (`log.jsonl`).
    pub fn log(&self) -> PathBuf {
        self.root.join("log.jsonl")
    }
    /// The per-epoch CSV summary (`epochs.csv`).
    pub fn epochs_csv(&self) -> PathBuf {
        self.root.join("epochs.csv")
    }
    /// The resumable checkpoint: agent, replay buffer and runner counters in one file.
    pub fn checkpoint(&self) -> PathBuf {
        self.root.join("checkpoint.safetensors")
    }
    /// The exported policy (actor only) for evaluation.
    pub fn policy(&self) -> PathBuf {
        self.root.join("policy.safetensors")
    }
    /// The last policy of a run that selects its policy by validation
    /// (`policy_last.safetensors`; `policy.safetensors` is then the selected one).
    pub fn policy_last(&self) -> PathBuf {
        self.root.join("policy_last.safetensors")
    }
    /// The selection's rounds (`selection.json`).
    pub fn selection_json(&self) -> PathBuf {
        self.root.join("selection.json")
    }
    /// A one-shot method's policy (`policy.json`: a sequence or a feedback law).
    pub fn policy_json(&self) -> PathBuf {
        self.root.join("policy.json")
    }
    /// A one-shot method's training record (`train.json`).
    pub fn train_json(&self) -> PathBuf {
        self.root.join("train.json")
    }
    /// The evaluation report (`eval.json`).
    pub fn eval_json(&self) -> PathBuf {
        self.root.join("eval.json")
    }
    /// The training summary (`summary.json`).
    pub fn summary_json(&self) -> PathBuf {
        self.root.join("summary.json")
    }
    /// The stem of a plot in the run directory, e.g. `training` for `training.png`/`.svg`.
    pub fn plot_stem(&self, stem: &str) -> PathBuf {
        self.root.join(stem)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_content_and_leaves_no_temp_file() {
        let dir = std::env::temp_dir().join(format!("qrl-fsio-{}", std::process::id()));
        let path = dir.join("a").join("f.txt");
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(read(&path).unwrap(), b"second");
        let leftovers: Vec<_> = fs::read_dir(path.parent().unwrap())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
            .collect();
        assert!(leftovers.is_empty());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn write_into_a_file_path_reports_the_path() {
        let dir = std::env::temp_dir().join(format!("qrl-fsio-bad-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let blocker = dir.join("blocker");
        fs::write(&blocker, b"x").unwrap();
        let err = write_atomic(&blocker.join("child.txt"), b"y").unwrap_err();
        assert!(err.to_string().contains("blocker"), "{err}");
        assert_eq!(read(&blocker).unwrap(), b"x");
        fs::remove_dir_all(&dir).unwrap();
    }
}
