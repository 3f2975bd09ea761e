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
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".to_owned());
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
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

/// Reads a whole file, naming the path in the error.
pub fn read(path: &Path) -> Result<Vec<u8>> {
    fs::read(path).map_err(|e| ExperimentError::io("reading", path, e))
}

/// Reads a whole UTF-8 file, naming the path in the error.
pub fn read_to_string(path: &Path) -> Result<String> {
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
