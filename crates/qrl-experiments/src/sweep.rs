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
//! job array computes the same list and takes the jobs `i` with `i % count == index`. A
//! job is built from its index alone ([`SweepSpec::job`]), so listing or running one shard
//! of a huge grid never builds the others.
//!
//! A job's name, also its run directory's, is the base name followed by `_<key><value>`
//! for each grid key (the last part of a dotted key). Where that cannot tell two jobs apart
//! (a value holding characters a directory name cannot, such as the comma and space of
//! `"X1,Z2"` and `"X1 Z2"`, or an underscore), the name ends in `-h` and the first 8 hex
//! digits of the SHA-256 of the job's assignments, so names are always injective.

use std::collections::BTreeMap;

use serde::Deserialize;
use sha2::{Digest, Sha256};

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

    /// The shard of a Slurm job array, from `SLURM_ARRAY_TASK_ID`, `_COUNT`, `_MIN`, `_MAX`
    /// and `_STEP` (1 when absent): the shard is the position of the task's id in the array
    /// `MIN, MIN + STEP, ..., MAX`, of `COUNT` shards. `None` when `SLURM_ARRAY_TASK_ID` is
    /// unset.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] naming the variable when one is missing, not a
    /// number, or inconsistent with the others (an id outside the array or off its step, a
    /// count that does not match `MIN`-`MAX` by `STEP`, as for arrays with gaps such as
    /// `--array=1,3,7`, which cannot be mapped to shards: use `--array=0-N` or `--shard`).
    pub fn from_slurm_env() -> Result<Option<Self>> {
        Self::from_slurm_vars(|name| std::env::var(name).ok())
    }

    /// [`Shard::from_slurm_env`] with the variables read through `var`.
    ///
    /// # Errors
    /// As [`Shard::from_slurm_env`].
    pub fn from_slurm_vars(var: impl Fn(&str) -> Option<String>) -> Result<Option<Self>> {
        const ID: &str = "SLURM_ARRAY_TASK_ID";
        let Some(id) = var(ID) else {
            return Ok(None);
        };
        let number = |name: &'static str, v: &str| {
            v.trim()
                .parse::<u64>()
                .map_err(|_| ExperimentError::invalid(name, format!("`{v}` is not a number")))
        };
        let required = |name: &'static str| {
            let v = var(name).ok_or_else(|| {
                ExperimentError::invalid(
                    name,
                    format!("is not set, but {ID} is: the job-array variables are inconsistent"),
                )
            })?;
            number(name, &v)
        };
        let id = number(ID, &id)?;
        let count = required("SLURM_ARRAY_TASK_COUNT")?;
        let min = required("SLURM_ARRAY_TASK_MIN")?;
        let max = required("SLURM_ARRAY_TASK_MAX")?;
        let step = match var("SLURM_ARRAY_TASK_STEP") {
            Some(v) => number("SLURM_ARRAY_TASK_STEP", &v)?,
            None => 1,
        };
        let inconsistent =
            |name: &'static str, why: String| Err(ExperimentError::invalid(name, why));
        if step == 0 {
            return inconsistent("SLURM_ARRAY_TASK_STEP", "must be > 0".to_owned());
        }
        if min > max || id < min || id > max {
            return inconsistent(ID, format!("{id} is outside the array {min}-{max}"));
        }
        if (id - min) % step != 0 {
            return inconsistent(ID, format!("{id} is not on the array {min}-{max}:{step}"));
        }
        if count != (max - min) / step + 1 {
            return inconsistent(
                "SLURM_ARRAY_TASK_COUNT",
                format!(
                    "{count} tasks do not make the array {min}-{max}:{step} (arrays with gaps, such as --array=1,3,7, cannot be mapped to shards: use --array=0-N or --shard K/N)"
                ),
            );
        }
        let to_usize = |v: u64| usize::try_from(v).unwrap_or(usize::MAX);
        Self::new(to_usize((id - min) / step), to_usize(count)).map(Some)
    }

    /// The job indices of this shard among `total` jobs, in order, without building them.
    pub fn indices(&self, total: usize) -> impl Iterator<Item = usize> {
        (self.index..total).step_by(self.count)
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

    /// The number of jobs (the product of the grid's value counts).
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] for an empty grid key or a count beyond `usize`.
    pub fn job_count(&self) -> Result<usize> {
        if let Some((key, _)) = self.grid.iter().find(|(_, v)| v.is_empty()) {
            return Err(ExperimentError::invalid(
                format!("grid.{key}"),
                "needs at least one value",
            ));
        }
        if self.grid.contains_key("name") {
            // Each job's name is made from the grid's values: a gridded name would be
            // replaced silently.
            return Err(ExperimentError::invalid(
                "grid.name",
                "job names are made from the grid's values; set `name` in `set` or the base",
            ));
        }
        self.grid
            .values()
            .try_fold(1usize, |acc, v| acc.checked_mul(v.len()))
            .ok_or_else(|| ExperimentError::invalid("grid", "too many jobs"))
    }

    /// Job `index` alone, its configuration resolved and validated.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] for an index beyond [`SweepSpec::job_count`]; the
    /// configuration's error naming the key.
    pub fn job(&self, index: usize) -> Result<SweepJob> {
        let total = self.job_count()?;
        if index >= total {
            return Err(ExperimentError::invalid(
                "job",
                format!("{index} is beyond the sweep's {total} jobs"),
            ));
        }
        let base_name = crate::presets::load(&self.base, &self.set)?.name;
        let mut rem = index;
        let mut assignments = Vec::with_capacity(self.grid.len());
        let mut parts = Vec::with_capacity(self.grid.len());
        let mut lossless = true;
        for (key, values) in self.grid.iter().rev() {
            let v = &values[rem % values.len()];
            rem /= values.len();
            assignments.push(format!("{key}={v}"));
            let short = key.rsplit('.').next().unwrap_or(key);
            let shown = match v {
                toml::Value::String(s) => s.clone(),
                other => other.to_string(),
            };
            let safe: String = shown
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || "-.".contains(c) {
                        c
                    } else {
                        '-'
                    }
                })
                .collect();
            lossless &= safe == shown && !safe.is_empty();
            parts.push(format!("_{short}{safe}"));
        }
        assignments.reverse();
        parts.reverse();
        let mut name = format!("{base_name}{}", parts.concat());
        if !lossless {
            let digest = Sha256::digest(assignments.join("\n").as_bytes());
            let hex: String = digest.iter().take(4).map(|b| format!("{b:02x}")).collect();
            name.push_str(&format!("-h{hex}"));
        }
        let mut overrides = self.set.clone();
        overrides.extend(assignments);
        overrides.push(format!("name=\"{name}\""));
        let config = crate::presets::load(&self.base, &overrides)?;
        Ok(SweepJob {
            index,
            name,
            config,
        })
    }

    /// All jobs, in their fixed order, each configuration resolved and validated (for small
    /// grids; [`SweepSpec::job`] builds one).
    ///
    /// # Errors
    /// As [`SweepSpec::job`].
    pub fn jobs(&self) -> Result<Vec<SweepJob>> {
        (0..self.job_count()?).map(|i| self.job(i)).collect()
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
    fn a_gridded_name_is_refused() {
        let spec =
            SweepSpec::from_toml_str("t", "base = \"qaoa6\"\n[grid]\nname = [\"a\", \"b\"]\n")
                .unwrap();
        let e = spec.job_count().unwrap_err().to_string();
        assert!(e.contains("grid.name"), "{e}");
    }

    #[test]
    fn empty_grid_values_are_an_error_not_a_panic() {
        let mut spec =
            SweepSpec::from_toml_str("t", "base = \"qaoa6\"\n[grid]\nseed = [1]\n").unwrap();
        spec.grid.insert("seed".into(), vec![]);
        assert!(spec.jobs().unwrap_err().to_string().contains("grid.seed"));
    }

    #[test]
    fn names_are_injective_where_values_lose_characters() {
        let spec = SweepSpec::from_toml_str(
            "t",
            "base = \"two_qubit_quick\"\n[grid]\n\"env.observables\" = [\"X1,Z2\", \"X1 Z2\", \"O1\"]\n",
        )
        .unwrap();
        let jobs = spec.jobs().unwrap();
        let names: Vec<&str> = jobs.iter().map(|j| j.name.as_str()).collect();
        assert!(
            names[0].starts_with("two_qubit_quick_observablesX1-Z2-h"),
            "{names:?}"
        );
        assert!(names[1].starts_with("two_qubit_quick_observablesX1-Z2-h"));
        assert_ne!(names[0], names[1]);
        assert_eq!(names[2], "two_qubit_quick_observablesO1");
        assert_eq!(spec.job(1).unwrap().name, names[1]);
        assert!(spec.job(3).is_err());
    }

    #[test]
    fn a_huge_grid_lists_one_shard_without_building_the_rest() {
        let values: Vec<String> = (0..16).map(|i| i.to_string()).collect();
        let row = values.join(", ");
        let text = format!(
            "base = \"single_qubit_quick\"\n[grid]\nseed = [{row}]\n\"eval.seed\" = [{row}]\n\"train.trajectories\" = [{}]\n\"eval.trajectories\" = [{}]\n\"eval.batch\" = [{}]\n",
            (1..=16)
                .map(|i| i.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            (1..=16)
                .map(|i| i.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            (1..=16)
                .map(|i| i.to_string())
                .collect::<Vec<_>>()
                .join(", "),
        );
        let spec = SweepSpec::from_toml_str("t", &text).unwrap();
        let total = spec.job_count().unwrap();
        assert_eq!(total, 1 << 20);
        let shard = Shard::new(5, 1 << 18).unwrap();
        let idx: Vec<usize> = shard.indices(total).collect();
        assert_eq!(idx, vec![5, 5 + (1 << 18), 5 + (2 << 18), 5 + (3 << 18)]);
        for i in idx {
            assert_eq!(spec.job(i).unwrap().index, i);
        }
    }

    fn slurm(vars: &[(&str, &str)]) -> Result<Option<Shard>> {
        let vars: Vec<(String, String)> = vars
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        Shard::from_slurm_vars(|name| vars.iter().find(|(k, _)| k == name).map(|(_, v)| v.clone()))
    }

    #[test]
    fn slurm_arrays_map_task_ids_to_shards_or_say_what_is_inconsistent() {
        let full = |id: &str, count: &str, min: &str, max: &str, step: Option<&str>| {
            let mut v = vec![
                ("SLURM_ARRAY_TASK_ID", id),
                ("SLURM_ARRAY_TASK_COUNT", count),
                ("SLURM_ARRAY_TASK_MIN", min),
                ("SLURM_ARRAY_TASK_MAX", max),
            ];
            if let Some(s) = step {
                v.push(("SLURM_ARRAY_TASK_STEP", s));
            }
            slurm(&v)
        };
        assert_eq!(slurm(&[]).unwrap(), None);
        assert_eq!(
            full("3", "5", "0", "4", None).unwrap(),
            Some(Shard::new(3, 5).unwrap())
        );
        // --array=10-14: ids start at 10.
        assert_eq!(
            full("10", "5", "10", "14", Some("1")).unwrap(),
            Some(Shard::new(0, 5).unwrap())
        );
        // --array=0-4:2 runs ids 0, 2, 4: three shards, id 2 is the second, id 4 the third.
        assert_eq!(
            full("2", "3", "0", "4", Some("2")).unwrap(),
            Some(Shard::new(1, 3).unwrap())
        );
        assert_eq!(
            full("4", "3", "0", "4", Some("2")).unwrap(),
            Some(Shard::new(2, 3).unwrap())
        );
        let err = |r: Result<Option<Shard>>| r.unwrap_err().to_string();
        assert!(err(slurm(&[("SLURM_ARRAY_TASK_ID", "1")])).contains("SLURM_ARRAY_TASK_COUNT"));
        assert!(err(full("1", "5", "2", "6", None)).contains("outside"));
        assert!(err(full("3", "3", "0", "4", Some("2"))).contains("not on the array"));
        // --array=1,3,7: count 3, min 1, max 7, no step that fits.
        assert!(err(full("3", "3", "1", "7", None)).contains("gaps"));
        assert!(err(full("x", "3", "0", "2", None)).contains("not a number"));
        assert!(err(full("1", "2", "0", "1", Some("0"))).contains("STEP"));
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
