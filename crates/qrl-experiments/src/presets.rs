//! The presets shipped with the crate: one TOML file per experiment family and a list of
//! named variants (every experiment of the paper) in `presets/paper.toml`.

use serde::Deserialize;

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};

/// The base preset files, embedded at compile time so the binary needs no data directory.
/// Each with a one-line description for `qrl presets`.
const BASES: &[(&str, &str, &str)] = &[
    (
        "single_qubit",
        include_str!("../presets/single_qubit.toml"),
        "1 qubit, the paper's protocol (Section IV.A; 20 000 trajectories, d = 0)",
    ),
    (
        "two_qubit",
        include_str!("../presets/two_qubit.toml"),
        "2 qubits, the paper's protocol (Section IV.B; 20 000 trajectories, d = 0)",
    ),
    (
        "qaoa6",
        include_str!("../presets/qaoa6.toml"),
        "6-qubit QAOA, the paper's protocol (Section IV.C; 20 000 trajectories, d = 0.01)",
    ),
    (
        "qaoa6_quick",
        include_str!("../presets/qaoa6_quick.toml"),
        "6-qubit QAOA in minutes at full width (the quality records of Table 3)",
    ),
    (
        "single_qubit_quick",
        include_str!("../presets/single_qubit_quick.toml"),
        "1 qubit in about ten minutes on 2 cores (the quality records of Table 1)",
    ),
    (
        "two_qubit_quick",
        include_str!("../presets/two_qubit_quick.toml"),
        "2 qubits in minutes: the default of `cargo run --example two_qubit`",
    ),
    (
        "ghz3",
        include_str!("../presets/ghz3.toml"),
        "|000> -> GHZ on 3 qubits, three controls, from a file (beyond the paper; `cargo run --example ghz3`)",
    ),
];

const VARIANTS: &str = include_str!("../presets/paper.toml");

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct VariantFile {
    preset: Vec<Variant>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Variant {
    name: String,
    about: String,
    base: String,
    set: Vec<String>,
}

/// A named preset: its base file and the overrides that make it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PresetInfo {
    /// The preset's name (`qrl train --preset NAME`).
    pub name: String,
    /// What it is, in one line.
    pub about: String,
    /// The base file it starts from.
    pub base: String,
    /// The `key=value` overrides applied to the base.
    pub overrides: Vec<String>,
}

fn variants() -> Vec<Variant> {
    // The embedded file is part of the crate and checked by a unit test, so a parse
    // failure here is a build defect, not user input.
    toml::from_str::<VariantFile>(VARIANTS)
        .expect("presets/paper.toml is valid (checked by tests)")
        .preset
}

/// Every preset: the base files and the named variants.
pub fn list() -> Vec<PresetInfo> {
    let mut out: Vec<PresetInfo> = BASES
        .iter()
        .map(|(name, _, about)| PresetInfo {
            name: (*name).to_owned(),
            about: (*about).to_owned(),
            base: (*name).to_owned(),
            overrides: Vec::new(),
        })
        .collect();
    out.extend(variants().into_iter().map(|v| PresetInfo {
        overrides: {
            let mut o = v.set.clone();
            o.push(format!("name={}", v.name));
            o
        },
        name: v.name,
        about: v.about,
        base: v.base,
    }));
    out
}

/// The TOML text of a base preset file.
pub fn base_text(name: &str) -> Option<&'static str> {
    BASES
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|(_, t, _)| *t)
}

/// The named preset and the text of its base file.
fn find(name: &str) -> Result<(PresetInfo, &'static str)> {
    let presets = list();
    let Some(info) = presets.iter().find(|p| p.name == name).cloned() else {
        return Err(ExperimentError::UnknownPreset {
            name: name.to_owned(),
            available: presets
                .iter()
                .map(|p| p.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        });
    };
    let text = base_text(&info.base).ok_or_else(|| ExperimentError::UnknownPreset {
        name: info.base.clone(),
        available: BASES
            .iter()
            .map(|(n, _, _)| *n)
            .collect::<Vec<_>>()
            .join(", "),
    })?;
    Ok((info, text))
}

/// A preset as a TOML table: its base file with its own overrides applied (what a
/// configuration file's `base = "NAME"` starts from).
///
/// # Errors
/// [`ExperimentError::UnknownPreset`]; an override's error.
pub fn table(name: &str) -> Result<toml::Table> {
    let (info, text) = find(name)?;
    let mut table: toml::Table = toml::from_str(text).map_err(|e| ExperimentError::Config {
        origin: format!("preset `{name}`"),
        message: e.to_string(),
    })?;
    for ov in &info.overrides {
        crate::config::apply_override(&mut table, ov)?;
    }
    Ok(table)
}

/// Resolves a preset by name and applies further `key=value` overrides.
pub fn load(name: &str, overrides: &[String]) -> Result<ExperimentConfig> {
    ExperimentConfig::from_preset_table(&format!("preset `{name}`"), table(name)?, overrides)
}

/// [`load`] with overrides written as string literals, for tests across the crate.
#[cfg(test)]
pub(crate) fn load_with(name: &str, overrides: &[&str]) -> Result<ExperimentConfig> {
    let owned: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    load(name, &owned)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_says_what_it_is() {
        for p in list() {
            assert!(p.about.len() > 10, "{}: {:?}", p.name, p.about);
        }
    }

    #[test]
    fn every_preset_loads_and_validates() {
        let all = list();
        assert!(all.len() >= 20, "{}", all.len());
        for p in all {
            let cfg = load(&p.name, &[]).unwrap_or_else(|e| panic!("{}: {e}", p.name));
            assert_eq!(cfg.name, p.name);
        }
    }

    #[test]
    fn the_spread_preset_draws_d_from_zero_to_its_delta() {
        let cfg = load("two_qubit_spread", &[]).unwrap();
        assert_eq!((cfg.env.delta, cfg.env.delta_low), (0.2, Some(0.0)));
        assert_eq!(cfg.env.strength_label(), "0-0.2");
        assert_eq!(cfg.train.trajectories, 3000);
        // Everything else is two_qubit_quick's.
        let quick = load("two_qubit_quick", &[]).unwrap();
        assert_eq!(cfg.agent, quick.agent);
    }

    #[test]
    fn the_one_qubit_spread_preset_weights_the_top_of_its_range() {
        let cfg = load("single_qubit_spread", &[]).unwrap();
        let env = (cfg.env.delta, cfg.env.delta_low, cfg.env.delta_power);
        assert_eq!(env, (1.0, Some(0.0), Some(2.0)));
        assert_eq!(cfg.env.strength_label(), "0-1 (power 2)");
        assert_eq!(cfg.train.trajectories, 8000);
        let quick = load("single_qubit_quick", &[]).unwrap();
        assert_eq!(cfg.agent, quick.agent);
        // The law reaches the environment.
        let params = crate::envs::env_params(&cfg.env).unwrap();
        assert_eq!((params.delta_low, params.delta_power), (Some(0.0), 2.0));
    }

    #[test]
    fn unknown_preset_lists_the_available_ones() {
        let err = load("nope", &[]).unwrap_err().to_string();
        assert!(err.contains("nope") && err.contains("qaoa6"), "{err}");
    }

    #[test]
    fn agent_batching_is_an_override_with_checked_values() {
        let cfg = load("single_qubit_quick", &[]).unwrap();
        assert_eq!(cfg.agent.batching, td3::Batching::Episodes);
        let set = |v: &str| vec![format!("agent.batching={v}")];
        let cfg = load("single_qubit_quick", &set("windows")).unwrap();
        assert_eq!(cfg.agent.batching, td3::Batching::Windows);
        let cfg = load("single_qubit_quick", &set("episodes")).unwrap();
        assert_eq!(cfg.agent.batching, td3::Batching::Episodes);
        // The run directory's config.toml spells it back the same way.
        let text = cfg.to_toml_string().unwrap();
        assert!(text.contains("batching = \"episodes\""), "{text}");
        let err = load("single_qubit_quick", &set("sometimes"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("sometimes") && err.contains("episodes"),
            "{err}"
        );
        // Episodes longer than the history are refused when the configuration is loaded,
        // naming both keys.
        let spec = crate::envs::env_config(&cfg.env).unwrap().spec().clone();
        assert!(crate::run::build_agent(&cfg, &spec).is_ok());
        let mut short = set("episodes");
        short.push(format!("agent.history_len={}", spec.horizon - 1));
        let err = load("single_qubit_quick", &short).unwrap_err().to_string();
        assert!(
            err.contains("env.p") && err.contains("history_len"),
            "{err}"
        );
    }

    #[test]
    fn quick_presets_keep_the_actor_off_its_bound_by_default() {
        // Both quick presets penalise mean(u^2) with episode batching (docs/results.md,
        // Table 2: without it two_qubit_quick's seed 2 saturates at d = 0); the override
        // restores the paper's unpenalised actor loss.
        for name in ["single_qubit_quick", "two_qubit_quick"] {
            let cfg = load(name, &[]).unwrap();
            assert_eq!(cfg.agent.action_penalty, 1.0, "{name}");
            assert_eq!(cfg.agent.batching, td3::Batching::Episodes, "{name}");
            let off = load_with(name, &["agent.action_penalty=0"]).unwrap();
            assert_eq!(off.agent.action_penalty, 0.0, "{name}");
        }
        // The paper's own protocol stays unpenalised.
        assert_eq!(load("two_qubit", &[]).unwrap().agent.action_penalty, 0.0);
    }

    #[test]
    fn misspelt_override_names_the_key() {
        let err = load_with("qaoa6", &["env.deltaa=0.1"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("deltaa"), "{err}");
    }
}
