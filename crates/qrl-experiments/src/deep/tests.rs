//! Tests of the deep-RL baselines.

use drl::DiscreteEnv;

use super::*;
use crate::config::ExperimentConfig;
use crate::error::ExperimentError;
use crate::{envs, presets};

#[test]
fn pauli_labels_cover_the_bloch_vector() {
    assert_eq!(pauli_labels(1).unwrap(), vec!["X", "Y", "Z"]);
    let two = pauli_labels(2).unwrap();
    assert_eq!(two.len(), 15);
    assert_eq!(two[0], "IX");
    assert_eq!(two[3], "XI");
    assert_eq!(two[14], "ZZ");
    assert_eq!(pauli_labels(3).unwrap().len(), 63);
    for n in [0, MAX_FULL_STATE_QUBITS + 1, 32, usize::MAX] {
        let e = pauli_labels(n).unwrap_err();
        assert!(e.to_string().contains("env.n_qubits"), "{n}: {e}");
    }
}

#[test]
fn duration_grid_is_the_documented_set() {
    let g = duration_grid(21, -5.0, 5.0).unwrap();
    assert_eq!(g.len(), 21);
    assert_eq!((g[0], g[10], g[20]), (-5.0, 0.0, 5.0));
    for w in g.windows(2) {
        assert!((w[1] - w[0] - 0.5).abs() < 1e-12);
    }
    assert!(duration_grid(1, -5.0, 5.0).is_err());
    assert!(duration_grid(3, 5.0, -5.0).is_err());
    assert!(duration_grid(3, f64::NAN, 5.0).is_err());
}

fn env_for(preset: &str) -> FullStateEnv {
    let cfg = presets::load(preset, &[]).unwrap();
    let params = full_state_params(&cfg.env).unwrap();
    let grid = duration_grid(21, -5.0, 5.0).unwrap();
    FullStateEnv::new(params.check().unwrap(), grid).unwrap()
}

#[test]
fn observation_is_the_bloch_vector_and_a_clock() {
    let mut env = env_for("single_qubit_d0");
    assert_eq!((env.obs_dim(), env.n_actions()), (5, 21));
    // |0>: <X> = <Y> = 0, <Z> = 1; no step done, the next applies H0.
    let o = env.reset(0).unwrap();
    assert_eq!(o, vec![0.0, 0.0, 1.0, 0.0, 1.0]);
    let s = env.step(12).unwrap();
    assert_eq!(&s.observation[3..], &[0.05, -1.0]);
    let bloch: f32 = s.observation[..3].iter().map(|x| x * x).sum();
    assert!((bloch - 1.0).abs() < 1e-5, "pure state: |b| = 1");
    assert!(env.step(21).is_err());
    let mut two = env_for("two_qubit_d0");
    assert_eq!(two.obs_dim(), 17);
    assert_eq!(two.reset(0).unwrap().len(), 17);
}

#[test]
fn the_duration_grid_can_reach_the_targets() {
    // Sequences found by a beam search (width 400, ranked by fidelity after each step)
    // over the 21 durations; the remaining steps apply duration 0. They show that the
    // discrete action set can reach F > 0.9999 on both tasks.
    let cases: [(&str, &[f64], f64); 2] = [
        (
            "single_qubit_d0",
            &[-4.5, 4.0, -3.5, -2.0, 4.5, 1.5, -4.5, 0.0, -3.0, 0.0, 1.5],
            0.99999,
        ),
        ("two_qubit_d0", &[-3.0, 1.0, 3.0, 4.5, 0.0, 1.5], 0.99995),
    ];
    for (preset, seq, at_least) in cases {
        let mut env = env_for(preset);
        env.reset(0).unwrap();
        let index = |d: f64| env.durations().iter().position(|&x| x == d).unwrap();
        let actions: Vec<usize> = (0..20)
            .map(|t| index(seq.get(t).copied().unwrap_or(0.0)))
            .collect();
        for a in actions {
            env.step(a).unwrap();
        }
        let f = env.fidelity().unwrap();
        assert!(f > at_least, "{preset}: {f}");
        // The episode's final fidelity was recorded once, at its end.
        assert_eq!(env.take_episode_fidelities(), vec![f]);
        assert!(env.take_episode_fidelities().is_empty());
    }
}

#[test]
fn zhang_single_qubit_protocol_pays_thresholds_and_stops_above_0_99() {
    // The 1-qubit beam-search sequence above passes F = 0.5, 0.9 and 0.99 on its way to
    // F > 0.99999; each step pays the sum of the thresholds its fidelity exceeds, the
    // first above 0.99 pays 5110 and ends the episode.
    let mut env =
        env_for("single_qubit_d0").with_reward_protocol(RewardProtocol::Zhang2019SingleQubit);
    env.reset(0).unwrap();
    let index = |env: &FullStateEnv, d: f64| env.durations().iter().position(|&x| x == d);
    let seq = [-4.5, 4.0, -3.5, -2.0, 4.5, 1.5, -4.5, 0.0, -3.0, 0.0, 1.5];
    let (mut stopped, mut paid_middle) = (None, false);
    for (t, d) in seq.into_iter().enumerate() {
        let s = env.step(index(&env, d).unwrap()).unwrap();
        let f = env.fidelity().unwrap();
        let expected = match f {
            f if f > 0.99 => 5110.0,
            f if f > 0.9 => 110.0,
            f if f > 0.5 => 10.0,
            _ => 0.0,
        };
        paid_middle |= expected == 10.0 || expected == 110.0;
        assert_eq!(s.reward, expected, "t = {t}: F = {f}");
        assert_eq!(s.done, f > 0.99, "t = {t}: F = {f}");
        if s.done {
            stopped = Some(f);
            break;
        }
    }
    let f = stopped.expect("the sequence passes F = 0.99");
    assert!(paid_middle, "some step paid a lower threshold only");
    assert_eq!(env.take_episode_fidelities(), vec![f]);
    // Doing nothing keeps F = 1/3, below every threshold: no reward, all 20 steps.
    env.reset(0).unwrap();
    for t in 0..20 {
        let s = env.step(index(&env, 0.0).unwrap()).unwrap();
        assert_eq!((s.reward, s.done), (0.0, t == 19));
    }
    assert!((env.fidelity().unwrap() - 1.0 / 3.0).abs() < 1e-12);
}

#[test]
fn zhang_protocol_pays_fidelity_and_stops_at_the_threshold() {
    // The beam-search sequence of the test above reaches F > 0.99995 in six steps on two
    // qubits; under Zhang et al.'s rule the episode ends at the first step with
    // F >= 0.999, paying 0.95^t 2500 there and 0.95^t 10 F before.
    let mut env = env_for("two_qubit_d0").with_reward_protocol(RewardProtocol::Zhang2019);
    env.reset(0).unwrap();
    let index = |env: &FullStateEnv, d: f64| env.durations().iter().position(|&x| x == d);
    let mut stopped_at = None;
    for (t, d) in [-3.0, 1.0, 3.0, 4.5, 0.0, 1.5].into_iter().enumerate() {
        let s = env.step(index(&env, d).unwrap()).unwrap();
        let f = env.fidelity().unwrap();
        let discount = 0.95f64.powi(t as i32);
        if f >= ZHANG_THRESHOLD {
            assert!((s.reward - discount * 2500.0).abs() < 1e-9);
            assert!(s.done);
            stopped_at = Some(t);
            break;
        }
        assert!((s.reward - discount * 10.0 * f).abs() < 1e-9, "t = {t}");
        assert!(!s.done, "t = {t}: F = {f}");
    }
    assert!(stopped_at.is_some(), "the sequence passes the threshold");
    let recorded = env.take_episode_fidelities();
    assert_eq!(recorded.len(), 1);
    assert!(recorded[0] >= ZHANG_THRESHOLD);
    // Doing nothing never reaches it: 20 steps of 10 F = 10 * 0.98507, discounted.
    env.reset(0).unwrap();
    let mut total = 0.0;
    for t in 0..20 {
        let s = env.step(index(&env, 0.0).unwrap()).unwrap();
        total += s.reward;
        assert_eq!(s.done, t == 19);
    }
    let expected: f64 = (0..20).map(|t| 0.95f64.powi(t) * 10.0 * 0.985_071).sum();
    assert!((total - expected).abs() < 1e-4, "{total} vs {expected}");
}

#[test]
fn every_finished_episode_records_its_final_fidelity() {
    // Doing nothing (duration 0 = index 10) keeps |0>: F = 1/3 against eq. 8's target;
    // an unfinished episode records nothing.
    let mut env = env_for("single_qubit_d0");
    for _ in 0..2 {
        env.reset(1).unwrap();
        for _ in 0..20 {
            env.step(10).unwrap();
        }
    }
    env.reset(2).unwrap();
    env.step(3).unwrap();
    let f = env.take_episode_fidelities();
    assert_eq!(f.len(), 2);
    assert!(f.iter().all(|x| (x - 1.0 / 3.0).abs() < 1e-9), "{f:?}");
}

#[test]
fn reward_telescopes_to_the_final_fidelity() {
    // r_t = sigma sqrt(2^{N+1}) (sqrt(1 - F_t) - sqrt(1 - F_{t+1})) for pure states.
    for (preset, sigma, n) in [("single_qubit_d0", 10.0, 1), ("two_qubit_d0", 3.5, 2)] {
        let mut env = env_for(preset);
        env.reset(3).unwrap();
        let c = sigma * 2f64.powi(n + 1).sqrt();
        let mut f_before = env.fidelity().unwrap();
        for k in [3usize, 17, 8, 12, 0, 20] {
            let s = env.step(k).unwrap();
            let f_after = env.fidelity().unwrap();
            let expected = c * ((1.0 - f_before).sqrt() - (1.0 - f_after).sqrt());
            assert!(
                (s.reward - expected).abs() < 1e-9,
                "{preset}: {} vs {expected}",
                s.reward
            );
            f_before = f_after;
        }
    }
}

/// A small budget: one 1-qubit run of each method in about a second (dev profile).
fn tiny(method: DeepMethod, cfg: &ExperimentConfig, runs: usize) -> DeepOptions {
    let episodes = match method {
        DeepMethod::Dql => 150,
        DeepMethod::Pg => 3_000,
    };
    let mut o = DeepOptions::new(method, &cfg.env, Some(episodes));
    o.runs = runs;
    o
}

#[test]
fn both_methods_beat_doing_nothing_on_one_qubit_deterministically() {
    let cfg = presets::load("single_qubit_d0", &[]).unwrap();
    for method in [DeepMethod::Dql, DeepMethod::Pg] {
        let opts = tiny(method, &cfg, 2);
        let a = run(&cfg, &opts).unwrap();
        // Doing nothing leaves |0>: F = |<0|psi_f>|^2 = 1/3 for psi_f of eq. 8.
        assert!((a.do_nothing - 1.0 / 3.0).abs() < 1e-12, "{}", a.do_nothing);
        assert_eq!((a.runs, a.eval_episodes, a.outcomes.len()), (2, 1, 2));
        assert!(
            a.mean > 0.9,
            "{}: {} runs, mean {}",
            a.method,
            a.runs,
            a.mean
        );
        assert!(a.worst > 1.0 / 3.0, "{}: worst {}", a.method, a.worst);
        let (m, sd) = rl_core::mean_std(&[a.outcomes[0].value, a.outcomes[1].value]);
        assert_eq!((a.mean, a.std), (m, sd));
        assert_ne!(a.outcomes[0].seed, a.outcomes[1].seed);
        for o in &a.outcomes {
            assert_eq!(o.durations.len(), 20);
            assert!(o.durations.iter().all(|d| a.duration_set.contains(d)));
        }
        // The runs depend on their seeds only, not on the thread count (checked on a
        // shorter budget).
        let mut short = opts.clone();
        short.episodes /= 5;
        let a = run(&cfg, &short).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let b = pool.install(|| run(&cfg, &short)).unwrap();
        assert_eq!(a, b, "{}", a.method);
    }
}

#[test]
fn two_qubit_do_nothing_and_perturbed_scoring() {
    // Doing nothing on the 2-qubit task keeps |++>; its fidelity with the ground state
    // of -z1 z2 / 2 - x1 - x2 (eq. 15-17) is 1/2 + 2/sqrt(17) = 0.985071 (the ground
    // state lies in span{|++>, |-->}, where H = [[-2, -1/2], [-1/2, 2]]).
    let cfg = presets::load("two_qubit_d0", &[]).unwrap();
    let mut opts = tiny(DeepMethod::Pg, &cfg, 1);
    opts.episodes = 32;
    let r = run(&cfg, &opts).unwrap();
    assert!(
        (r.do_nothing - (0.5 + 2.0 / 17f64.sqrt())).abs() < 1e-9,
        "{}",
        r.do_nothing
    );
    assert_eq!(r.observables.len(), 15);
    // At d > 0 each run is scored on eval_samples fresh perturbations.
    let cfg = presets::load("single_qubit_d0.1", &[]).unwrap();
    let mut opts = tiny(DeepMethod::Dql, &cfg, 1);
    opts.episodes = 20;
    opts.eval_samples = 5;
    let r = run(&cfg, &opts).unwrap();
    assert_eq!((r.eval_episodes, r.eval_delta), (5, 0.1));
    assert!((0.0..=1.0).contains(&r.mean));
}

#[test]
fn hyperparameter_overrides_are_typed() {
    let base = drl::DqnParams::default();
    let p = apply_params(
        &base,
        &["lr=3e-4".into(), "hidden=[8, 8]".into(), "loss=mse".into()],
    )
    .unwrap();
    assert_eq!(p.lr, 3e-4);
    assert_eq!(p.hidden, vec![8, 8]);
    assert_eq!(p.loss, drl::QLoss::Mse);
    assert_eq!(apply_params(&base, &[]).unwrap(), base);
    let e = apply_params(&base, &["learning_rate=1".into()]).unwrap_err();
    assert!(e.to_string().contains("learning_rate"), "{e}");
    let e = apply_params(
        &drl::ReinforceParams::default(),
        &["baseline=median".into()],
    )
    .unwrap_err();
    assert!(e.to_string().contains("median"), "{e}");
}

#[test]
fn bad_inputs_are_typed_errors() {
    let load = |p: &str, set: &[&str]| presets::load_with(p, set).unwrap();
    let invalid_key = |r: crate::error::Result<qenv::EnvParams>| match r {
        Err(ExperimentError::InvalidValue { key, .. }) => key,
        other => panic!("expected an invalid value, got {other:?}"),
    };
    assert_eq!(
        invalid_key(full_state_params(&load("qaoa6", &[]).env)),
        "env.preset"
    );
    assert_eq!(
        invalid_key(full_state_params(
            &load("single_qubit_d0.1_random_states", &[]).env
        )),
        "env.random_states"
    );
    assert_eq!(
        invalid_key(full_state_params(
            &load("single_qubit_d0", &["env.shots=100"]).env
        )),
        "env.shots"
    );
    let params = full_state_params(&load("single_qubit_d0", &[]).env).unwrap();
    let config = params.check().unwrap();
    let e = FullStateEnv::new(config.clone(), vec![0.0, 6.0]).unwrap_err();
    assert!(e.to_string().contains("action bounds"), "{e}");
    assert!(FullStateEnv::new(config.clone(), vec![]).is_err());
    let partial = envs::env_config(&load("single_qubit_d0", &[]).env).unwrap();
    assert!(FullStateEnv::new(partial, vec![0.0]).is_err());
    let cfg = load("single_qubit_d0", &[]);
    let mut opts = DeepOptions::new(DeepMethod::Dql, &cfg.env, None);
    opts.runs = 0;
    assert!(run(&cfg, &opts).is_err());
    opts.runs = 1;
    opts.durations = 1;
    assert!(run(&cfg, &opts).is_err());
    opts.durations = 21;
    opts.reward_scale = 0.0;
    assert!(run(&cfg, &opts).is_err());
    opts.reward_scale = 1.0;
    opts.dqn.lr = -1.0;
    assert!(matches!(
        run(&cfg, &opts),
        Err(ExperimentError::Drl(drl::DrlError::InvalidParameter {
            field: "lr",
            ..
        }))
    ));
}
