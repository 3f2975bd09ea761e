//! The sweep files committed under `sweeps/` (the paper's figures) parse, expand into
//! valid configurations, and shard without overlap.

use qrl_experiments::sweep::{Shard, SweepSpec};

#[test]
fn shipped_sweep_files_expand_into_valid_jobs() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps");
    let mut files = 0;
    // Run directories are named after the job, so two files must not share a job name:
    // the second would resume the first's runs.
    let mut all_names: Vec<String> = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        files += 1;
        let text = std::fs::read_to_string(&path).unwrap();
        let spec = SweepSpec::from_toml_str(&path.display().to_string(), &text).unwrap();
        let jobs = spec
            .jobs()
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(!jobs.is_empty());
        all_names.extend(jobs.iter().map(|j| j.name.clone()));
        let mut names: Vec<&str> = jobs.iter().map(|j| j.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(
            names.len(),
            jobs.len(),
            "{}: job names collide",
            path.display()
        );
        let shards = [Shard::new(0, 2).unwrap(), Shard::new(1, 2).unwrap()];
        let covered: usize = shards
            .iter()
            .map(|s| jobs.iter().filter(|j| s.contains(j.index)).count())
            .sum();
        assert_eq!(covered, jobs.len());
    }
    let total = all_names.len();
    all_names.sort_unstable();
    all_names.dedup();
    assert_eq!(
        all_names.len(),
        total,
        "job names collide across sweep files"
    );
    assert!(
        files >= 4,
        "expected the paper's sweep files, found {files}"
    );
}
