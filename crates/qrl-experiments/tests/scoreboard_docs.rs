//! The scoreboard tables of README.md and docs/results.md are their records: every block
//! marked `<!-- scoreboard: PATH -->` is checked against the `qrl compare` record at
//! `docs/data/PATH`.

use qrl_experiments::compare::CompareReport;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

/// Each marked block of `doc`: the record's path and the block's lines.
fn blocks(doc: &str) -> Vec<(String, Vec<String>)> {
    let text = std::fs::read_to_string(format!("{ROOT}/{doc}")).unwrap();
    let mut out = Vec::new();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        if let Some(path) = line
            .strip_prefix("<!-- scoreboard: ")
            .and_then(|l| l.strip_suffix(" -->"))
        {
            let body: Vec<String> = lines
                .by_ref()
                .take_while(|l| *l != "<!-- /scoreboard -->")
                .map(str::to_owned)
                .collect();
            out.push((path.to_owned(), body));
        }
    }
    out
}

fn record(path: &str) -> CompareReport {
    let bytes = std::fs::read(format!("{ROOT}/docs/data/{path}")).unwrap();
    serde_json::from_slice(&bytes).unwrap()
}

fn cells(row: &str) -> Vec<String> {
    row.trim_matches('|')
        .split('|')
        .map(|c| c.trim().to_owned())
        .collect()
}

#[test]
fn results_md_holds_each_record_s_table_as_qrl_compare_prints_it() {
    let found = blocks("docs/results.md");
    assert!(!found.is_empty(), "no scoreboard block in docs/results.md");
    for (path, body) in found {
        let table = record(&path).markdown();
        assert_eq!(body.join("\n").trim(), table.trim(), "{path}");
    }
}

#[test]
fn readme_s_scoreboard_rows_are_rows_of_their_record() {
    let found = blocks("README.md");
    assert!(!found.is_empty(), "no scoreboard block in README.md");
    for (path, body) in found {
        // The record's rows as (mean ± SE, paired Δ ± SE, verdict).
        let table = record(&path).markdown();
        let rows: Vec<[String; 3]> = table
            .lines()
            .filter(|l| l.starts_with("| ") && !l.starts_with("| method"))
            .map(cells)
            .filter(|c| c.len() > 7)
            .map(|c| [c[2].clone(), c[6].clone(), c[7].clone()])
            .collect();
        let shown: Vec<Vec<String>> = body
            .iter()
            .skip(2)
            .filter(|l| l.starts_with('|'))
            .map(|l| cells(l))
            .collect();
        assert!(!shown.is_empty());
        for c in shown {
            let numbers = [c[1].clone(), c[2].clone(), c[3].clone()];
            assert!(
                rows.contains(&numbers),
                "{path}: README row {c:?} is no row of the record"
            );
        }
    }
}
