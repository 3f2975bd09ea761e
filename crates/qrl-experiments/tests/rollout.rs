//! Custom problems from files, and `qrl rollout` checked against an independent NumPy/SciPy
//! computation: `tests/reference/custom_rollout.py` (dense matrices, `scipy.linalg.expm`,
//! at d = 0) printed the reference values below.

use std::process::Command;

use qrl_experiments::{ExperimentConfig, presets, rollout};

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

const GHZ_ACTIONS: [f64; 9] = [0.3, 0.5, 0.1, 0.2, -0.4, 0.1, 0.3, 0.2, -1.7];
/// From custom_rollout.py ("ghz3"): the fidelity after `GHZ_ACTIONS` at d = 0, 9 steps.
const GHZ_FIDELITY: f64 = 0.23624170985000767;

/// From custom_rollout.py ("ghz3"): the observations after each of `GHZ_ACTIONS`.
fn ghz_observations() -> [[f64; 5]; 9] {
    [
        [1.0, 1.0, 0.0, 0.0, 1.0],
        [
            0.29192658172642894,
            0.2919265817264288,
            0.0,
            0.8414709848078965,
            0.5403023058681398,
        ],
        [
            0.2919265817264288,
            0.2904681647731727,
            0.0,
            0.8414709848078965,
            0.537603044848121,
        ],
        [
            0.29192658172642894,
            0.2904681647731727,
            0.0,
            0.7750461016917477,
            0.537603044848121,
        ],
        [
            0.8200940695036446,
            0.8427010852397943,
            0.0,
            0.15432700039407732,
            0.930535690087657,
        ],
        [
            0.8200940695036447,
            0.8516035530771884,
            0.0007531005807819777,
            0.15432700039407737,
            0.9458987289970026,
        ],
        [
            0.8200940695036449,
            0.8516035530771886,
            0.0007531005807819829,
            -0.021659973483661814,
            0.9458987289970028,
        ],
        [
            0.8392329898019099,
            0.8252109187174649,
            0.0007531005807819915,
            0.34840015833093463,
            0.879665214524502,
        ],
        [
            0.83923298980191,
            0.05678449059926677,
            -0.0239848454063952,
            0.34840015833093463,
            -0.08343760887457097,
        ],
    ]
}

#[test]
fn the_ghz_problem_rolls_out_as_numpy_computes_it() {
    let set = ["env.delta=0".to_owned(), "env.steps=9".to_owned()];
    let config = presets::load("ghz3", &set).unwrap();
    let r = rollout::rollout(&config, &GHZ_ACTIONS, 7, false).unwrap();
    let observations = ghz_observations();
    let rewards = [
        0.0,
        -1.1151940119400954,
        0.0008504868342611438,
        0.10944307481622406,
        1.0711474651933925,
        -0.03075785657932184,
        0.029186581042348503,
        -0.0025190334695943672,
        -0.17519401639460241,
    ];
    assert_eq!(r.initial_observation, vec![1.0, 1.0, 0.0, 0.0, 1.0]);
    assert_eq!(r.observations.len(), 9);
    for (t, (got, want)) in r.observations.iter().zip(observations).enumerate() {
        for (g, w) in got.iter().zip(want) {
            // Observations are f32: within its rounding.
            close(
                f64::from(*g),
                w,
                1e-7,
                &format!("observation after step {}", t + 1),
            );
        }
    }
    for (t, (g, w)) in r.rewards.iter().zip(rewards).enumerate() {
        close(*g, w, 1e-12, &format!("reward {}", t + 1));
    }
    close(
        r.final_metrics.fidelity.unwrap(),
        GHZ_FIDELITY,
        1e-12,
        "fidelity",
    );
    assert_eq!(r.final_metrics.energy, None);
    assert_eq!(r.shots, 0);
}

#[test]
fn a_cost_beside_the_target_gives_the_reward_and_the_target_the_metric() {
    // The GHZ stabiliser witness as the reward: E = -(<Z1 Z2> + <Z2 Z3> + <X1 X2 X3>).
    let set = [
        "env.delta=0".to_owned(),
        "env.steps=9".to_owned(),
        "env.cost=\"-1 Z1 Z2 - 1 Z2 Z3 - 1 X1 X2 X3\"".to_owned(),
    ];
    let config = presets::load("ghz3", &set).unwrap();
    let r = rollout::rollout(&config, &GHZ_ACTIONS, 7, false).unwrap();
    // The reference: NumPy's observations (the test above) through the formula
    // r_t = sigma (E_obs(t) - E_obs(t + 1)), sigma = 3.5 (the preset's), E_obs(1) = -2 on
    // |000>.
    let energy = |o: &[f64; 5]| -(o[0] + o[1] + o[2]);
    let observations = ghz_observations();
    let mut before = -2.0;
    for (t, (g, o)) in r.rewards.iter().zip(&observations).enumerate() {
        close(
            *g,
            3.5 * (before - energy(o)),
            1e-12,
            &format!("reward {}", t + 1),
        );
        before = energy(o);
    }
    close(
        r.final_metrics.fidelity.unwrap(),
        GHZ_FIDELITY,
        1e-12,
        "fidelity",
    );
    close(r.final_metrics.energy.unwrap(), before, 1e-12, "energy");
    assert_eq!(
        qrl_experiments::envs::metric_name(&config.env),
        "fidelity",
        "the target's fidelity stays the headline metric"
    );
}

#[test]
fn an_energy_task_from_a_file_rolls_out_as_numpy_computes_it() {
    let text = r#"
base = "ghz3"
name = "energy2"
[env]
preset = "custom"
n_qubits = 2
steps = 4
controls = ["X1 + X2", "Z1 Z2 + 0.3 Z1"]
initial = "+-"
cost = "Z1 Z2 - 0.5 X1"
sigma = 2.0
delta = 0.0
action_low = -5.0
action_high = 5.0
[agent]
history_len = 4
batch_size = 16
"#;
    // Its own [env] replaces the base's; the agent, training and evaluation settings come
    // from the base (with the file's changes).
    let config = ExperimentConfig::from_toml_str("energy2", text, &[]).unwrap();
    assert_eq!(config.agent.history_len, 4);
    assert_eq!(config.train.trajectories, 3000);
    assert_eq!(config.env.target, None);
    let r = rollout::rollout(&config, &[0.4, -0.7, 1.1, 0.25], 0, false).unwrap();
    // From custom_rollout.py ("energy").
    let observations = [
        [5.551115123125783e-17, 0.9999999999999996],
        [5.551115123125783e-17, 0.15519511839869177],
        [-0.040750684138477655, 0.15519511839869177],
        [-0.04075068413847767, 0.5654595842305936],
    ];
    let rewards = [
        -1.1102230246251565e-16,
        -0.8448048816013078,
        0.08150136827695542,
        0.41026446583190185,
    ];
    for (got, want) in r.observations.iter().zip(observations) {
        for (g, w) in got.iter().zip(want) {
            close(f64::from(*g), w, 1e-7, "observation");
        }
    }
    for (g, w) in r.rewards.iter().zip(rewards) {
        close(*g, w, 1e-12, "reward");
    }
    close(
        r.final_metrics.energy.unwrap(),
        -0.3234804762537744,
        1e-12,
        "energy",
    );
    close(
        r.final_metrics.approximation_ratio.unwrap(),
        0.6446648668594892,
        1e-12,
        "approximation ratio",
    );
    assert_eq!(r.final_metrics.fidelity, None);
}

fn qrl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(args)
        .output()
        .unwrap()
}

fn fails_naming(args: &[&str], needle: &str) {
    let o = qrl(args);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} succeeded");
    assert!(
        e.contains(needle),
        "{args:?}: stderr does not name `{needle}`: {e}"
    );
    assert!(!e.contains("panicked"), "{e}");
}

#[test]
fn rollout_prints_one_json_object_and_refuses_bad_actions() {
    let o = qrl(&[
        "rollout",
        "--preset",
        "ghz3",
        "--set",
        "env.steps=9",
        "--actions",
        "0.3,0.5,0.1,0.2,-0.4,0.1,0.3,0.2,-1.7",
        "--seed",
        "5",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["observations"].as_array().unwrap().len(), 9);
    assert_eq!(v["rewards"].as_array().unwrap().len(), 9);
    assert!(v["final"]["fidelity"].as_f64().unwrap() > 0.0);
    assert!(v["final"]["energy"].is_null());
    assert_eq!(v["shots"], 0);
    // Another seed, another perturbation (d = 0.05).
    let o2 = qrl(&[
        "rollout",
        "--preset",
        "ghz3",
        "--set",
        "env.steps=9",
        "--actions",
        "0.3,0.5,0.1,0.2,-0.4,0.1,0.3,0.2,-1.7",
        "--seed",
        "6",
    ]);
    let v2: serde_json::Value = serde_json::from_slice(&o2.stdout).unwrap();
    assert_ne!(v["final"]["fidelity"], v2["final"]["fidelity"]);
    let base = [
        "rollout",
        "--preset",
        "ghz3",
        "--set",
        "env.steps=9",
        "--actions",
    ];
    let with = |a: &'static str| [base[0], base[1], base[2], base[3], base[4], base[5], a];
    fails_naming(&with("0.1,0.2"), "9 steps");
    fails_naming(&with("0.1,0.2,x,0,0,0,0,0,0"), "entry 3");
    fails_naming(&with("0.1,0.2,3,0,0,0,0,0,0"), "outside the bounds");
    let mut clip = base.to_vec();
    clip.extend(["0.1,0.2,3,0,0,0,0,0,0", "--clip"]);
    let clipped = qrl(&clip);
    assert!(
        clipped.status.success(),
        "{}",
        String::from_utf8_lossy(&clipped.stderr)
    );
    // Shots are counted, the first observation included: 5 observables x (1 + 9) x 100.
    let o = qrl(&[
        "rollout",
        "--preset",
        "ghz3",
        "--set",
        "env.steps=9",
        "--set",
        "env.shots=100",
        "--actions",
        "0,0,0,0,0,0,0,0,0",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["shots"], 5000);
}

#[test]
fn bad_custom_problems_name_the_key_and_the_reason() {
    let load = |set: &[&str]| {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        presets::load("ghz3", &set).unwrap_err().to_string()
    };
    for (set, needles) in [
        (
            &["env.initial=\"01\""][..],
            &["env.initial", "2 qubits"][..],
        ),
        (&["env.initial=\"0x0\""], &["env.initial", "0 1 + - r l"]),
        (
            &["env.controls=[\"X1 + Z4\"]"],
            &["env.controls[0]", "qubit"],
        ),
        (&["env.controls=[]"], &["env.controls", "at least one"]),
        (&["env.steps=0"], &["env.steps"]),
        (
            &["env.target=[[1.0, 0.0], [0.0, 0.0]]"],
            &["env.target", "expected 2^3 = 8"],
        ),
        (
            &[
                "env.target=[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]",
            ],
            &["env.target", "normalised"],
        ),
        (&["env.n_qubits=40"], &["env.n_qubits", "1..=26"]),
        (
            &["env.cost=\"X1 - Y2\""],
            &["env.observables", "none of env.cost"],
        ),
        (&["env.p=3"], &["env.p", "env.steps"]),
        (&["env.observables=\"Z1 Z4\""], &["qubit"]),
    ] {
        let e = load(set);
        for n in needles {
            assert!(e.contains(n), "{set:?}: `{n}` not in {e}");
        }
    }
    // Custom keys on a paper preset are refused too.
    let e = presets::load("two_qubit_quick", &["env.steps=4".to_owned()]).unwrap_err();
    assert!(e.to_string().contains("does not apply"), "{e}");
}
