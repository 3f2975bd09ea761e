//! Sweeps: a grid of overrides over a base preset, split into shards for job arrays.
//!
//! ```toml
//! base = "single_qubit"                  # a preset name
//! set = ["train.trajectories=2000"]      # overrides common to every job
//! [grid]                                 # the cartesian product of these
//! "env.delta" = [0.0, 0.1, 0.5, 1.0]
//! seed = [1, 2, 3]
//! ```
//!
//! Jobs are numbered in a fixed order (keys sorted, last key fastest), so every shard of a
//! job array computes the same list and takes the jobs `i` with `i % count == index`.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};

/// A sweep file.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// The preset every job starts from.
    pub base: String,
    /// Overrides applied to every job.
    #[serde(default)]
    pub set: Vec<String>,
    /// Key -> list of values; the jobs are their cartesian product.
    pub grid: BTreeMap<String, Vec<toml::Value>>,
}

/// One job of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepJob {
    /// Position in the full job list.
    pub index: usize,
    /// The job's name (the base name plus its grid values), also its run directory name.
    pub name: String,
    /// The resolved configuration.
    pub config: ExperimentConfig,
}

/// Which share of the jobs this process runs: jobs `i` with `i % count == index`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    index: usize,
    count: usize,
}

impl Shard {
    /// The whole sweep.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count` (zero-based `index < count`).
    pub fn new(index: usize, count: usize) -> Result<Self> {
        if count == 0 || index >= count {
            return Err(ExperimentError::invalid(
                "--shard",
                format!("{index}/{count} is not K/N with 0 <= K < N"),
            ));
        }
        Ok(Self { index, count })
    }

    /// Zero-based shard index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Number of shards.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Parses `K/N` (zero-based `K < N`).
    pub fn parse(s: &str) -> Result<Self> {
        let bad =
            || ExperimentError::invalid("--shard", format!("`{s}` is not K/N with 0 <= K < N"));
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = k.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        Self::new(index, count).map_err(|_| bad())
    }

    /// The shard of a Slurm job array (`SLURM_ARRAY_TASK_ID`, `SLURM_ARRAY_TASK_COUNT`),
    /// when those variables are set.
    pub fn from_slurm_env() -> Result<Option<Self>> {
        let (Ok(id), Ok(count)) = (
            std::env::var("SLURM_ARRAY_TASK_ID"),
            std::env::var("SLURM_ARRAY_TASK_COUNT"),
        ) else {
            return Ok(None);
        };
        // Slurm arrays may start at any id; with `--array=0-(N-1)` the id is the index.
        let min = std::env::var("SLURM_ARRAY_TASK_MIN").unwrap_or_else(|_| "0".to_owned());
        let parse = |name: &str, v: &str| {
            v.trim()
                .parse::<usize>()
                .map_err(|_| ExperimentError::invalid(name, format!("`{v}` is not a number")))
        };
        let id = parse("SLURM_ARRAY_TASK_ID", &id)?;
        let min = parse("SLURM_ARRAY_TASK_MIN", &min)?;
        let count = parse("SLURM_ARRAY_TASK_COUNT", &count)?;
        Self::parse(&format!("{}/{count}", id.saturating_sub(min))).map(Some)
    }

    /// Whether job `i` belongs to this shard.
    pub fn contains(&self, i: usize) -> bool {
        // `count >= 1` is guaranteed by the only constructors (`new`, `parse`, `ALL`).
        i % self.count == self.index
    }
}

impl SweepSpec {
    /// Parses a sweep file's text.
    pub fn from_toml_str(origin: &str, text: &str) -> Result<Self> {
        let spec: SweepSpec = toml::from_str(text).map_err(|e| ExperimentError::Config {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        if spec.grid.values().any(Vec::is_empty) {
            return Err(ExperimentError::Config {
                origin: origin.to_owned(),
                message: "every grid key needs at least one value".to_owned(),
            });
        }
        Ok(spec)
    }

    /// All jobs, in their fixed order, each configuration resolved and validated.
    pub fn jobs(&self) -> Result<Vec<SweepJob>> {
        if let Some((key, _)) = self.grid.iter().find(|(_, v)| v.is_empty()) {
            return Err(ExperimentError::invalid(
                format!("grid.{key}"),
                "needs at least one value",
            ));
        }
        let keys: Vec<&String> = self.grid.keys().collect();
        let total = self
            .grid
            .values()
            .try_fold(1usize, |acc, v| acc.checked_mul(v.len()))
            .ok_or_else(|| ExperimentError::invalid("grid", "too many jobs"))?;
        let base_name = crate::presets::load(&self.base, &self.set)?.name;
        let mut jobs = Vec::with_capacity(total);
        for index in 0..total {
            let mut rem = index;
            let mut assignments = Vec::with_capacity(keys.len());
            let mut suffix = String::new();
            for key in keys.iter().rev() {
                let values = &self.grid[*key];
                let v = &values[rem % values.len()];
                rem /= values.len();
                assignments.push(format!("{key}={v}"));
                let short = key.rsplit('.').next().unwrap_or(key);
                let shown = match v {
                    toml::Value::String(s) => s.clone(),
                    other => other.to_string(),
                };
                suffix = format!("_{short}{shown}{suffix}");
            }
            assignments.reverse();
            let name: String = format!("{base_name}{suffix}")
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                        c
                    } else {
                        '-'
                    }
                })
                .collect();
            let mut overrides = self.set.clone();
            overrides.extend(assignments);
            overrides.push(format!("name=\"{name}\""));
            let config = crate::presets::load(&self.base, &overrides)?;
            jobs.push(SweepJob {
                index,
                name,
                config,
            });
        }
        Ok(jobs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_expands_in_a_fixed_order_and_shards_partition_it() {
        let spec = SweepSpec::from_toml_str(
            "test",
            "base = \"single_qubit\"\nset = [\"train.trajectories=10\"]\n[grid]\n\"env.delta\" = [0.0, 0.5]\nseed = [1, 2, 3]\n",
        )
        .unwrap();
        let jobs = spec.jobs().unwrap();
        assert_eq!(jobs.len(), 6);
        assert_eq!(jobs[0].config.env.delta, 0.0);
        assert_eq!(jobs[0].config.seed, 1);
        assert_eq!(jobs[1].config.seed, 2);
        assert_eq!(jobs[3].config.env.delta, 0.5);
        assert_eq!(jobs[5].name, "single_qubit_delta0.5_seed3");
        assert!(jobs.iter().all(|j| j.config.train.trajectories == 10));
        let shards: Vec<Shard> = (0..4).map(|k| Shard::new(k, 4).unwrap()).collect();
        for i in 0..jobs.len() {
            assert_eq!(shards.iter().filter(|s| s.contains(i)).count(), 1);
        }
    }

    #[test]
    fn bad_shards_are_rejected() {
        assert!(Shard::parse("3/3").is_err());
        assert!(Shard::parse("1").is_err());
        assert!(Shard::parse("a/2").is_err());
        assert_eq!(Shard::parse("1/3").unwrap(), Shard::new(1, 3).unwrap());
        assert!(Shard::new(0, 0).is_err());
    }

    #[test]
    fn empty_grid_values_are_an_error_not_a_panic() {
        let mut spec =
            SweepSpec::from_toml_str("t", "base = \"qaoa6\"\n[grid]\nseed = [1]\n").unwrap();
        spec.grid.insert("seed".into(), vec![]);
        assert!(spec.jobs().unwrap_err().to_string().contains("grid.seed"));
    }

    #[test]
    fn unknown_grid_key_is_named() {
        let spec =
            SweepSpec::from_toml_str("t", "base = \"qaoa6\"\n[grid]\n\"env.dleta\" = [0.1]\n")
                .unwrap();
        let err = spec.jobs().unwrap_err().to_string();
        assert!(err.contains("dleta"), "{err}");
    }
}
