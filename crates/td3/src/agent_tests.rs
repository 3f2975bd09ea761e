//! Tests of the agent: update maths, acting, checkpoints and policy files.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::batching::{BatchTensors, Hist, MemoryInput};
use crate::buffer::{Batch, EpisodeBatch};
use crate::checkpoint::{CHECKPOINT_KEY, POLICY_KEY};
use crate::config::EncoderKind;
use crate::nets::GradMode;
use crate::policy::Policy;
use crate::update::{clipped_double_q_backup, n_step_targets, smooth_action};

fn small_params(l: usize) -> Td3Params {
    Td3Params {
        history_len: l,
        hidden: 8,
        mem_pre_layers: vec![8],
        mem_after_layers: vec![6],
        cur_layers: vec![8, 8],
        comb_layers: vec![8],
        batch_size: 16,
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        seed: 5,
        ..Td3Params::default()
    }
}

fn agent(p: &Td3Params) -> Agent {
    let b = ActionBounds::new(vec![-1.0, 0.0], vec![1.0, 3.0]).unwrap();
    Agent::new(p.check().unwrap(), 3, b).unwrap()
}

fn buffer(n: usize, reward_scale: f32) -> ReplayBuffer {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut buf = ReplayBuffer::new(3, 2, 1000).unwrap();
    let mut o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
    for i in 0..n {
        let next: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
        buf.push(&Transition {
            obs: &o,
            action: &[rng.random_range(-1.0..1.0), rng.random_range(0.0..3.0)],
            reward: reward_scale * rng.random_range(-1.0f32..1.0),
            next_obs: &next,
            terminated: i % 7 == 6,
            truncated: i % 11 == 10,
        })
        .unwrap();
        o = next;
    }
    buf
}

fn weights_equal(a: &BTreeMap<String, Tensor>, b: &BTreeMap<String, Tensor>) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|((ka, ta), (kb, tb))| {
            ka == kb
                && ta.flatten_all().unwrap().to_vec1::<f32>().unwrap()
                    == tb.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        })
}

#[test]
fn variable_names_follow_pytorch_conventions() {
    let a = agent(&small_params(4));
    let w = a.named_weights(false).unwrap();
    for name in [
        "actor.mem_pre.0.weight",
        "actor.lstm.weight_ih_l0",
        "actor.lstm.weight_hh_l0",
        "actor.lstm.bias_ih_l0",
        "actor.lstm.bias_hh_l0",
        "actor.mem_after.0.weight",
        "actor.cur.1.bias",
        "actor.comb.0.weight",
        "actor.out.weight",
        "critic1.cur.0.weight",
        "critic2.out.bias",
    ] {
        assert!(w.contains_key(name), "{name} missing");
    }
    assert_eq!(w["actor.lstm.weight_hh_l0"].dims(), &[32, 8]);
    // The size estimate used to refuse huge networks is exact.
    let count = |prefix: &str| -> u128 {
        w.iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, t)| t.elem_count() as u128)
            .sum()
    };
    let p = small_params(4);
    assert_eq!(count("actor."), param_count(&p, 3, 2, Role::Actor));
    assert_eq!(count("critic1."), param_count(&p, 3, 2, Role::Critic));
    let mp = Td3Params {
        encoder: EncoderKind::Mlp,
        ..small_params(4)
    };
    let mw = agent(&mp).named_weights(false).unwrap();
    let mcount: u128 = mw
        .iter()
        .filter(|(k, _)| k.starts_with("critic2."))
        .map(|(_, t)| t.elem_count() as u128)
        .sum();
    assert_eq!(mcount, param_count(&mp, 3, 2, Role::Critic));
    let huge = Td3Params {
        hidden: 1 << 16,
        ..small_params(4)
    };
    assert!(matches!(
        Agent::new(
            huge.check().unwrap(),
            3,
            ActionBounds::uniform(1, -1.0, 1.0).unwrap()
        ),
        Err(Td3Error::InvalidParameter {
            field: "hidden",
            ..
        })
    ));
    assert_eq!(w["critic1.cur.0.weight"].dims(), &[8, 5]);
    let mlp = agent(&Td3Params {
        encoder: EncoderKind::Mlp,
        ..small_params(4)
    });
    assert_eq!(
        mlp.named_weights(false).unwrap()["actor.mlp_enc.weight"].dims(),
        &[8, 32]
    );
    let plain = agent(&small_params(0));
    assert!(
        !plain
            .named_weights(false)
            .unwrap()
            .keys()
            .any(|k| k.contains("mem"))
    );
}

/// Statistics of the rescaled actions `u = (a - mid) / half` of the deterministic policy
/// on fixed observations with an empty history.
struct ActionStats {
    /// Mean of `u^2` over all action components.
    mean_u2: f32,
    /// Largest `|u|`.
    max_abs_u: f32,
}

fn action_stats(a: &mut Agent) -> ActionStats {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let h = a.new_history();
    let (mid, half) = ([0.0f32, 1.5], [1.0f32, 1.5]);
    let (mut sum, mut max) = (0.0f32, 0.0f32);
    for _ in 0..20 {
        let o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let act = a.act(&o, &h, false).unwrap();
        for k in 0..2 {
            let u = (act[k] - mid[k]) / half[k];
            sum += u * u;
            max = max.max(u.abs());
        }
    }
    ActionStats {
        mean_u2: sum / 40.0,
        max_abs_u: max,
    }
}

#[test]
fn action_penalty_pulls_the_policy_to_the_centre_of_the_box() {
    // Rewards are independent of the action, so the critic gives no consistent direction:
    // with the penalty the actor's actions shrink towards the centre, without it they do not.
    let run = |c: f64| {
        let p = Td3Params {
            action_penalty: c,
            actor_lr: 1e-2,
            ..small_params(2)
        };
        let mut a = agent(&p);
        let start = action_stats(&mut a).mean_u2;
        let buf = buffer(60, 1.0);
        for _ in 0..60 {
            a.update_from(&buf).unwrap();
        }
        (start, action_stats(&mut a).mean_u2)
    };
    let (start, plain) = run(0.0);
    let (start_p, penalised) = run(10.0);
    assert_eq!(start, start_p, "same seed, same initial policy");
    assert!(
        penalised < 0.1 * start.max(plain),
        "start {start}, plain {plain}, penalised {penalised}"
    );
    assert!(matches!(
        Td3Params {
            action_penalty: -1.0,
            ..Td3Params::default()
        }
        .check(),
        Err(Td3Error::InvalidParameter {
            field: "action_penalty",
            ..
        })
    ));
}

#[test]
fn a_penalty_dead_zone_pushes_back_only_the_actions_beyond_it() {
    // As above, the critic gives no consistent direction. With a dead zone of 0.1 the
    // penalty pushes the actions beyond it back but, unlike the plain penalty, does not
    // pull the policy on to the centre.
    let run = |deadzone: f64| {
        let p = Td3Params {
            action_penalty: 10.0,
            action_penalty_deadzone: deadzone,
            actor_lr: 1e-2,
            ..small_params(2)
        };
        let mut a = agent(&p);
        let start = action_stats(&mut a);
        let buf = buffer(60, 1.0);
        for _ in 0..60 {
            a.update_from(&buf).unwrap();
        }
        (start, action_stats(&mut a))
    };
    let (start, plain) = run(0.0);
    let (_, dead) = run(0.1);
    let (start_u2, start_max) = (start.mean_u2, start.max_abs_u);
    let (plain_u2, dead_u2, dead_max) = (plain.mean_u2, dead.mean_u2, dead.max_abs_u);
    // Measured: start max |u| 0.184, after 0.126 with the dead zone; mean u^2 0.0056
    // with it, 0.0002 without.
    assert!(
        start_max > 0.15,
        "the initial policy reaches past the dead zone: {start_max}"
    );
    assert!(
        dead_max < 0.8 * start_max,
        "actions pushed back towards the dead zone: {start_max} -> {dead_max}"
    );
    assert!(
        dead_u2 > 10.0 * plain_u2,
        "start {start_u2}, plain {plain_u2}, dead zone {dead_u2}"
    );
    for bad in [-0.1, 1.0, f64::NAN] {
        assert!(matches!(
            Td3Params {
                action_penalty_deadzone: bad,
                ..Td3Params::default()
            }
            .check(),
            Err(Td3Error::InvalidParameter {
                field: "action_penalty_deadzone",
                ..
            })
        ));
    }
}

#[test]
fn a_small_actor_output_init_starts_the_policy_at_the_centre() {
    let p = small_params(3);
    let small = Td3Params {
        actor_out_init: 3e-3,
        ..p.clone()
    };
    let (mut a, mut b) = (agent(&p), agent(&small));
    // Only the actor's output layer differs: the draws are the same in number.
    let (wa, wb) = (
        a.named_weights(false).unwrap(),
        b.named_weights(false).unwrap(),
    );
    for (k, t) in &wa {
        let same = weights_equal(
            &BTreeMap::from([(k.clone(), t.clone())]),
            &BTreeMap::from([(k.clone(), wb[k].clone())]),
        );
        assert_eq!(same, !k.starts_with("actor.out."), "{k}");
    }
    let out = &wb["actor.out.weight"];
    assert!(max_diff(out, &out.zeros_like().unwrap()) <= 3e-3);
    // Bounds [-1, 1] x [0, 3]: centre (0, 1.5), half-widths (1, 1.5).
    let h = a.new_history();
    let mut spread = [0.0f32; 2];
    for k in 0..20 {
        let o = [0.1 * k as f32 - 1.0, 0.5, -0.3];
        let (da, db) = (a.act(&o, &h, false).unwrap(), b.act(&o, &h, false).unwrap());
        assert!(
            (db[0] - 0.0).abs() < 0.02 && (db[1] - 1.5).abs() < 0.03,
            "{db:?}"
        );
        spread[0] = spread[0].max(da[0].abs());
        spread[1] = spread[1].max((da[1] - 1.5).abs());
    }
    // The default initialisation is not that close to the centre (so the test can fail).
    assert!(spread[0] > 0.02 || spread[1] > 0.03, "{spread:?}");
    assert!(
        Td3Params {
            actor_out_init: -1.0,
            ..p
        }
        .check()
        .is_err()
    );
}

#[test]
fn targets_start_as_copies_and_follow_polyak() {
    let p = small_params(3);
    let mut a = agent(&p);
    assert!(weights_equal(
        &a.named_weights(false).unwrap(),
        &a.named_weights(true).unwrap()
    ));
    let buf = buffer(50, 1.0);
    // Update 0 includes the actor step and the Polyak step on all targets.
    let before = a.named_weights(true).unwrap();
    let s = a.update_from(&buf).unwrap();
    assert!(s.actor_loss.is_some());
    let online = a.named_weights(false).unwrap();
    let after = a.named_weights(true).unwrap();
    let rho = p.polyak as f32;
    let mut moved = 0;
    for (k, t1) in &after {
        let t0 = before[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let on = online[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (i, x) in t1
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .enumerate()
        {
            let e = rho * t0[i] + (1.0 - rho) * on[i];
            assert!((x - e).abs() <= 1e-6 * (1.0 + e.abs()), "{k}[{i}]");
            moved += usize::from(*x != t0[i]);
        }
    }
    assert!(moved > 0);
    // Update 1 is critic-only: targets do not move.
    let s = a.update_from(&buf).unwrap();
    assert!(s.actor_loss.is_none());
    assert_eq!(s.update_index, 1);
    assert!(weights_equal(&after, &a.named_weights(true).unwrap()));
    assert!(!weights_equal(&online, &a.named_weights(false).unwrap()));
}

#[test]
fn backup_and_smoothing_hand_computed() {
    let t = |v: &[f32]| Tensor::from_slice(v, v.len(), &Device::Cpu).unwrap();
    let y = clipped_double_q_backup(
        &t(&[1.0, 2.0, -1.0]),
        &t(&[0.0, 1.0, 0.0]),
        &t(&[3.0, 5.0, -2.0]),
        &t(&[4.0, 1.0, -3.0]),
        0.5,
    )
    .unwrap();
    assert_eq!(y.to_vec1::<f32>().unwrap(), vec![2.5, 2.0, -2.5]);
    let m = |v: &[f32]| Tensor::from_slice(v, (2, 2), &Device::Cpu).unwrap();
    let low = Tensor::from_slice(&[-1.0f32, 0.0], (1, 2), &Device::Cpu).unwrap();
    let high = Tensor::from_slice(&[1.0f32, 3.0], (1, 2), &Device::Cpu).unwrap();
    let a = smooth_action(
        &m(&[0.9, 1.0, 0.0, 2.9]),
        &m(&[0.3, -2.0, -0.1, 0.05]),
        0.5,
        &low,
        &high,
    )
    .unwrap();
    let got = a.to_vec2::<f32>().unwrap();
    let want = [[1.0, 0.5], [-0.1, 2.95]];
    for r in 0..2 {
        for c in 0..2 {
            assert!((got[r][c] - want[r][c]).abs() < 1e-6, "{got:?}");
        }
    }
}

/// The target the update regresses on equals the formula evaluated sample by sample.
#[test]
fn td_target_matches_per_sample_evaluation() {
    let p = Td3Params {
        gamma: 0.7,
        ..small_params(3)
    };
    let a = agent(&p);
    let buf = buffer(40, 1.0);
    let batch = buf.gather(&[0, 6, 9, 10, 20], 3);
    let t = BatchTensors::new(&batch).unwrap();
    let noise = Tensor::zeros((5, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
    let y = a
        .td_target(&t, &noise, None)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(batch.terminated, vec![0.0, 1.0, 0.0, 0.0, 1.0]);
    for k in 0..5 {
        let one = buf.gather(&[[0, 6, 9, 10, 20][k]], 3);
        let t1 = BatchTensors::new(&one).unwrap();
        let [ta, q1, q2] = &a.targets;
        let d = GradMode::Detached;
        let MemoryInput::Windows {
            next_hist,
            next_pack,
            ..
        } = &t1.mem
        else {
            panic!("a window batch");
        };
        let a2 = ta
            .forward(&t1.next_obs, None, next_hist, next_pack, d)
            .unwrap();
        let v1: f32 = q1
            .forward(&t1.next_obs, Some(&a2), next_hist, next_pack, d)
            .unwrap()
            .to_vec1()
            .unwrap()[0];
        let v2: f32 = q2
            .forward(&t1.next_obs, Some(&a2), next_hist, next_pack, d)
            .unwrap()
            .to_vec1()
            .unwrap()[0];
        let e = one.reward[0] + 0.7 * (1.0 - one.terminated[0]) * v1.min(v2);
        assert!((y[k] - e).abs() < 1e-5, "sample {k}: {} vs {e}", y[k]);
    }
}

/// Terminal transitions with reward `2 a_0`: once fitted, the critics' values and
/// their finite-difference action gradient read back through `q_values` are those of
/// `Q(h, o, a) = 2 a_0`.
#[test]
fn q_values_read_back_what_the_critics_learned() {
    let p = Td3Params {
        critic_lr: 1e-2,
        ..small_params(2)
    };
    let mut a = agent(&p);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut buf = ReplayBuffer::new(3, 2, 1000).unwrap();
    for _ in 0..400 {
        let o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let act = [rng.random_range(-1.0f32..1.0), rng.random_range(0.0..3.0)];
        buf.push(&Transition {
            obs: &o,
            action: &act,
            reward: 2.0 * act[0],
            next_obs: &o,
            terminated: true,
            truncated: false,
        })
        .unwrap();
    }
    for _ in 0..1500 {
        a.update_from(&buf).unwrap();
    }
    let obs: &[f32] = &[0.3, -0.2, 0.5];
    let hist = a.new_history();
    let rows: Vec<[f32; 2]> = vec![[-0.5, 1.0], [0.0, 1.0], [0.5, 1.0], [0.55, 1.0]];
    let acts: Vec<&[f32]> = rows.iter().map(|r| r.as_slice()).collect();
    let q = a.q_values(&[obs; 4], &[&hist; 4], &acts).unwrap();
    for (r, v) in rows.iter().zip(&q) {
        for x in [v.q1, v.q2] {
            assert!((x - 2.0 * r[0] as f64).abs() < 0.15, "Q({r:?}) = {x}");
        }
    }
    let slope = (q[2].q1 - q[0].q1) / 1.0;
    assert!((slope - 2.0).abs() < 0.25, "dQ/da0 = {slope}");
    // One row alone gives what it gives in a batch.
    let one = a.q_values(&[obs], &[&hist], &[acts[3]]).unwrap();
    assert!((one[0].q1 - q[3].q1).abs() < 1e-6);
    // Mismatched lengths are typed errors.
    assert!(a.q_values(&[obs], &[&hist], &[&[0.0f32][..]]).is_err());
    assert!(a.q_values(&[obs; 2], &[&hist; 2], &[acts[0]]).is_err());
}

#[test]
fn training_is_deterministic_and_resumes_exactly() {
    let p = small_params(3);
    let buf = buffer(60, 1.0);
    let mut a = agent(&p);
    let mut b = agent(&p);
    for _ in 0..3 {
        assert_eq!(
            a.update_from(&buf).unwrap().critic_loss,
            b.update_from(&buf).unwrap().critic_loss
        );
    }
    assert!(weights_equal(
        &a.named_weights(false).unwrap(),
        &b.named_weights(false).unwrap()
    ));
    let other = agent(&Td3Params {
        seed: 6,
        ..p.clone()
    });
    assert!(!weights_equal(
        &a.named_weights(false).unwrap(),
        &other.named_weights(false).unwrap()
    ));

    let mut ckpt = Vec::new();
    a.save_checkpoint(&mut ckpt).unwrap();
    let buf_bytes = buf.to_tensors().unwrap();
    let h = a.new_history();
    let run = |ag: &mut Agent, bf: &ReplayBuffer| {
        let mut log = vec![];
        for _ in 0..4 {
            let s = ag.update_from(bf).unwrap();
            log.push((s.critic_loss, s.actor_loss, s.q_mean, s.update_index));
        }
        (
            log,
            ag.act(&[0.1, 0.2, 0.3], &h, true).unwrap(),
            ag.random_action(),
        )
    };
    let cont = run(&mut a, &buf);
    let mut resumed = Agent::load_checkpoint(ckpt.as_slice()).unwrap();
    assert_eq!(resumed.updates_done(), 3);
    let rbuf = ReplayBuffer::from_tensors(&buf_bytes).unwrap();
    let res = run(&mut resumed, &rbuf);
    assert_eq!(cont, res);
    assert!(weights_equal(
        &a.named_weights(false).unwrap(),
        &resumed.named_weights(false).unwrap()
    ));
    assert!(weights_equal(
        &a.named_weights(true).unwrap(),
        &resumed.named_weights(true).unwrap()
    ));
}

#[test]
fn learning_rates_change_the_step_and_survive_checkpoints() {
    let p = small_params(3);
    let buf = buffer(60, 1.0);
    let start = agent(&p).named_weights(false).unwrap();
    // Adam's first step moves every weight with a gradient by about lr (m/sqrt(v) = +-1),
    // so the largest change after one update is the actor's or critics' step size.
    let max_change = |rates: Option<LearningRates>| {
        let mut a = agent(&p);
        if let Some(r) = rates {
            a.set_learning_rates(r).unwrap();
        }
        a.update_from(&buf).unwrap();
        let after = a.named_weights(false).unwrap();
        let mut m = 0.0f32;
        for (k, t) in &after {
            m = m.max(max_diff(t, &start[k]));
        }
        m
    };
    let default = max_change(None);
    let small = max_change(Some(LearningRates {
        actor: 1e-5,
        critic: 1e-5,
    }));
    assert!((default - 1e-3).abs() < 2e-4, "{default}");
    assert!((small - 1e-5).abs() < 2e-6, "{small}");

    let mut a = agent(&p);
    let configured = a.learning_rates();
    assert_eq!(
        configured,
        LearningRates {
            actor: 1e-3,
            critic: 1e-3
        }
    );
    for bad in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        let e = a.set_learning_rates(LearningRates {
            actor: 1e-4,
            critic: bad,
        });
        assert!(matches!(
            e,
            Err(Td3Error::InvalidParameter {
                field: "critic_lr",
                ..
            })
        ));
        assert_eq!(
            a.learning_rates(),
            configured,
            "a rejected call changes nothing"
        );
    }
    let rates = LearningRates {
        actor: 2e-4,
        critic: 5e-4,
    };
    a.set_learning_rates(rates).unwrap();
    let mut ckpt = Vec::new();
    a.save_checkpoint(&mut ckpt).unwrap();
    let resumed = Agent::load_checkpoint(ckpt.as_slice()).unwrap();
    assert_eq!(resumed.learning_rates(), rates);
}

#[test]
fn policy_export_acts_like_the_agent() {
    let mut a = agent(&small_params(3));
    let buf = buffer(30, 1.0);
    a.update_from(&buf).unwrap();
    let mut bytes = Vec::new();
    a.write_policy(&mut bytes).unwrap();
    let pol = Policy::read(bytes.as_slice()).unwrap();
    let mut h1 = pol.new_history();
    let h0 = pol.new_history();
    h1.push(&[0.5, -0.5, 0.1], &[0.2, 1.0]).unwrap();
    let obs: [&[f32]; 2] = [&[0.1, 0.2, 0.3], &[-1.0, 0.0, 1.0]];
    let want = a.act_batch(&obs, &[&h0, &h1]).unwrap();
    assert_eq!(pol.act_batch(&obs, &[&h0, &h1]).unwrap(), want);
    assert_eq!(pol.act(obs[1], &h1).unwrap(), want[1]);
    assert_eq!(a.act(obs[1], &h1, false).unwrap(), want[1]);
    for act in &want {
        assert!((-1.0..=1.0).contains(&act[0]) && (0.0..=3.0).contains(&act[1]));
    }
    // The history changes the action: the memory branch is live.
    assert_ne!(a.act_batch(&[obs[1]], &[&h0]).unwrap()[0], want[1]);
    assert!(matches!(
        Agent::load_checkpoint(bytes.as_slice()),
        Err(Td3Error::Corrupt { .. })
    ));
}

#[test]
fn batches_whose_history_windows_cannot_fit_are_refused_at_construction() {
    let b = ActionBounds::new(vec![-1.0, 0.0], vec![1.0, 3.0]).unwrap();
    let mut p = small_params(1 << 16);
    p.batch_size = 1 << 16;
    let err = Agent::new(p.check().unwrap(), 3, b.clone()).unwrap_err();
    assert!(
        matches!(
            err,
            Td3Error::InvalidParameter {
                field: "batch_size",
                ..
            }
        ),
        "{err:?}"
    );
    // 2^28 / 5 entries per window row: a batch of 1024 windows of 20 is far inside.
    let mut p = small_params(20);
    p.batch_size = 1024;
    assert!(Agent::new(p.check().unwrap(), 3, b).is_ok());
}

#[test]
fn a_policy_file_asking_for_absurd_sizes_is_refused_before_allocating() {
    let a = agent(&small_params(3));
    let mut bytes = Vec::new();
    a.write_policy(&mut bytes).unwrap();
    let t = rl_core::Tensors::from_bytes(&bytes).unwrap();
    let meta: serde_json::Value = t.json(POLICY_KEY).unwrap();
    let params: Td3Params = serde_json::from_value(meta["params"].clone()).unwrap();
    // Each width passes Td3Params::check (<= 65536); together 3.6e9 parameters.
    let mut huge_layers = params.clone();
    huge_layers.cur_layers = vec![60_000, 60_000];
    assert!(huge_layers.check().is_ok());
    let obs_dim = meta["obs_dim"].as_u64().unwrap() as usize;
    for (obs_dim, params) in [
        (0, params.clone()),
        (1 << 40, params.clone()),
        (obs_dim, huge_layers),
    ] {
        let mut bad = t.clone();
        let mut m = meta.clone();
        m["params"] = serde_json::to_value(&params).unwrap();
        m["obs_dim"] = obs_dim.into();
        bad.set_json(POLICY_KEY, &m).unwrap();
        assert!(
            matches!(
                Policy::from_tensors(&bad),
                Err(Td3Error::InvalidParameter { .. })
            ),
            "obs_dim {obs_dim}"
        );
    }
}

#[test]
fn random_and_exploring_actions_stay_in_bounds() {
    let mut a = agent(&Td3Params {
        act_noise: 5.0,
        ..small_params(2)
    });
    let h = a.new_history();
    let mut seen = std::collections::BTreeSet::new();
    for _ in 0..200 {
        for act in [
            a.random_action(),
            a.act(&[0.3, 0.1, -0.2], &h, true).unwrap(),
        ] {
            assert!(
                (-1.0..=1.0).contains(&act[0]) && (0.0..=3.0).contains(&act[1]),
                "{act:?}"
            );
            seen.insert(act[0].to_bits());
        }
    }
    // Noise that large must hit both clip limits and many values in between.
    assert!(seen.contains(&(-1.0f32).to_bits()) && seen.contains(&1.0f32.to_bits()));
    assert!(seen.len() > 100);
}

#[test]
fn bad_inputs_are_typed_errors() {
    let mut a = agent(&small_params(2));
    let h = a.new_history();
    assert!(matches!(
        a.act(&[0.0; 2], &h, false),
        Err(Td3Error::DimensionMismatch { .. })
    ));
    assert!(matches!(
        a.act(&[0.0, f32::NAN, 0.0], &h, false),
        Err(Td3Error::NonFinite { .. })
    ));
    let wrong_h = History::new(3, 1, 2);
    assert!(matches!(
        a.act(&[0.0; 3], &wrong_h, false),
        Err(Td3Error::DimensionMismatch { .. })
    ));
    assert!(matches!(
        a.act_batch(&[&[0.0; 3]], &[]),
        Err(Td3Error::DimensionMismatch { .. })
    ));
    assert!(matches!(
        a.update_from(&ReplayBuffer::new(3, 2, 5).unwrap()),
        Err(Td3Error::EmptyBuffer)
    ));
    assert!(matches!(
        a.update_from(&ReplayBuffer::new(2, 2, 5).unwrap()),
        Err(Td3Error::DimensionMismatch { .. })
    ));
    // Finite but enormous rewards overflow the squared error.
    let huge = buffer(20, 3e38);
    a.update_from(&buffer(20, 1.0)).unwrap();
    match a.update_from(&huge) {
        Err(Td3Error::NonFiniteLoss {
            which: "critic",
            update_index,
        }) => assert_eq!(update_index, 1),
        other => panic!("expected a non-finite loss, got {other:?}"),
    }
    assert!(
        Agent::new(
            small_params(2).check().unwrap(),
            0,
            ActionBounds::uniform(1, -1.0, 1.0).unwrap()
        )
        .is_err()
    );
}

#[test]
fn corrupt_or_mismatched_checkpoints_are_rejected() {
    let a = agent(&small_params(2));
    let mut bytes = Vec::new();
    a.save_checkpoint(&mut bytes).unwrap();
    assert!(Agent::load_checkpoint(bytes.as_slice()).is_ok());
    for cut in [0, 7, 20, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            matches!(
                Agent::load_checkpoint(&bytes[..cut]),
                Err(Td3Error::Corrupt { .. })
            ),
            "cut {cut}"
        );
    }
    // Every flipped byte is caught (the file's digest, or its structure): nothing loads.
    for k in 0..300 {
        let pos = (k * 7919) % bytes.len();
        let mut b = bytes.clone();
        b[pos] ^= 0x5a;
        assert!(
            matches!(
                Agent::load_checkpoint(b.as_slice()),
                Err(Td3Error::Corrupt { .. })
            ),
            "byte {pos}"
        );
    }
    // Metadata of one agent with the weights of a differently sized one.
    let other = agent(&Td3Params {
        hidden: 4,
        ..small_params(2)
    });
    let mut mixed = other.to_tensors().unwrap();
    mixed.set_meta(
        CHECKPOINT_KEY,
        a.to_tensors().unwrap().meta(CHECKPOINT_KEY).unwrap(),
    );
    assert!(matches!(
        Agent::from_tensors(&mixed),
        Err(Td3Error::Mismatch { .. })
    ));
    // Not a safetensors file at all.
    assert!(matches!(
        Agent::load_checkpoint(b"not safetensors".as_slice()),
        Err(Td3Error::Corrupt { .. })
    ));
    // Bad JSON metadata.
    let mut js = a.to_tensors().unwrap();
    js.set_meta(CHECKPOINT_KEY, "{");
    assert!(matches!(
        Agent::from_tensors(&js),
        Err(Td3Error::Corrupt { .. })
    ));
    // A policy file is not a checkpoint.
    let mut pol = Vec::new();
    a.write_policy(&mut pol).unwrap();
    assert!(matches!(
        Agent::load_checkpoint(pol.as_slice()),
        Err(Td3Error::Corrupt { .. })
    ));
}

/// Episodes of lengths 5, 3, 4, 1, 5 (ends alternating between termination and
/// truncation) and an open one of 2, in a buffer of 18: the first episode keeps only its
/// last 3 transitions.
fn episode_buffer() -> ReplayBuffer {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut buf = ReplayBuffer::new(3, 2, 18).unwrap();
    for (e, &len) in [5usize, 3, 4, 1, 5, 2].iter().enumerate() {
        let mut o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
        for t in 0..len {
            let next: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let last = t + 1 == len && e < 5;
            buf.push(&Transition {
                obs: &o,
                action: &[rng.random_range(-1.0..1.0), rng.random_range(0.0..3.0)],
                reward: rng.random_range(-1.0f32..1.0),
                next_obs: &next,
                terminated: last && e % 2 == 0,
                truncated: last && e % 2 == 1,
            })
            .unwrap();
            o = next;
        }
    }
    assert_eq!((buf.len(), buf.num_episodes()), (18, 6));
    buf
}

#[test]
fn n_step_targets_hand_computed() {
    // Two stored episodes: [r 1, 2, 3; terminal at the end] and [r 4, 5; open].
    let (r, d, v) = (
        [1.0, 2.0, 3.0, 4.0, 5.0],
        [0.0, 0.0, 1.0, 0.0, 0.0],
        [10.0, 20.0, 30.0, 40.0, 50.0],
    );
    let y = |n| n_step_targets(&r, &d, &v, &[3, 2], 0.5, n);
    // n = 1 is the one-step backup r + 0.5 (1 - d) v.
    assert_eq!(y(1), vec![6.0, 12.0, 3.0, 24.0, 30.0]);
    // n = 2: 1 + 0.5*2 + 0.25*20 = 7; 2 + 0.5*3 + 0 = 3.5; 3; 4 + 0.5*5 + 0.25*50 = 19;
    // 5 + 0.5*50 = 30 (one step left).
    assert_eq!(y(2), vec![7.0, 3.5, 3.0, 19.0, 30.0]);
    // n >= the episode: Monte-Carlo to the terminal state, bootstrap at the open end.
    assert_eq!(y(10), vec![2.75, 3.5, 3.0, 19.0, 30.0]);
}

#[test]
fn n_step_updates_read_the_later_steps_of_each_episode() {
    let buf = episode_buffer();
    let batch = buf.gather_episodes(&[0, 1, 2, 3, 4, 5]);
    let segments = batch.episode_len.clone();
    assert_eq!(segments, vec![3, 3, 4, 1, 5, 2]);
    let t = BatchTensors::episodes(&batch, 5).unwrap();
    let noise = Tensor::zeros((18, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
    let params = |n_step| Td3Params {
        gamma: 0.8,
        n_step,
        ..episodes_params(5)
    };
    let target = |n_step| {
        agent(&params(n_step))
            .td_target(&t, &noise, Some(&batch))
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    // The one-step targets give the bootstrap values v = (y - r) / gamma.
    let (r, d) = (&batch.transitions.reward, &batch.transitions.terminated);
    let y1 = target(1);
    let v: Vec<f32> = (0..18)
        .map(|k| {
            if d[k] == 0.0 {
                (y1[k] - r[k]) / 0.8
            } else {
                0.0
            }
        })
        .collect();
    let y3 = target(3);
    let expected = n_step_targets(r, d, &v, &segments, 0.8, 3);
    for k in 0..18 {
        assert!(
            (y3[k] - expected[k]).abs() < 1e-5,
            "{k}: {} vs {}",
            y3[k],
            expected[k]
        );
    }
    // The first stored episode ends in termination: its first target is the discounted
    // sum of its three rewards, with no bootstrap.
    let mc = r[0] + 0.8 * r[1] + 0.64 * r[2];
    assert_eq!(d[2], 1.0);
    assert!((y3[0] - mc).abs() < 1e-6, "{} vs {mc}", y3[0]);
    // Window batches have no later steps: n > 1 needs episode batching.
    let windows = Td3Params {
        n_step: 3,
        ..small_params(5)
    };
    assert!(matches!(
        windows.check(),
        Err(Td3Error::InvalidParameter {
            field: "n_step",
            ..
        })
    ));
    assert!(params(0).check().is_err());
}

fn episodes_params(l: usize) -> Td3Params {
    Td3Params {
        batching: Batching::Episodes,
        ..small_params(l)
    }
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap()
}

/// The same transitions as an episode batch and as a window batch (every stored episode,
/// one of them twice, in shuffled order).
fn both_batches(buf: &ReplayBuffer, l: usize) -> (EpisodeBatch, Batch) {
    let eps = [2, 0, 5, 1, 3, 4, 2];
    let eb = buf.gather_episodes(&eps);
    let wb = buf.gather(&buf.episode_transitions(&eps), l);
    assert_eq!(eb.episode_len, vec![4, 3, 2, 3, 1, 5, 4]);
    assert_eq!(eb.transitions.size, wb.size);
    (eb, wb)
}

/// One pass per episode gives, for every step, the encodings of `h_t` and `h_{t+1}` that
/// the per-transition windows give, and the same gradients w.r.t. the memory weights.
#[test]
fn episode_pass_matches_windows_forward_and_gradients() {
    let l = 5;
    let a = agent(&episodes_params(l));
    let buf = episode_buffer();
    let (eb, wb) = both_batches(&buf, l);
    let te = BatchTensors::episodes(&eb, l).unwrap();
    let tw = BatchTensors::new(&wb).unwrap();
    for (x, y) in [
        (&te.obs, &tw.obs),
        (&te.action, &tw.action),
        (&te.reward, &tw.reward),
        (&te.next_obs, &tw.next_obs),
        (&te.terminated, &tw.terminated),
    ] {
        assert_eq!(max_diff(x, y), 0.0);
    }
    // Step 0 of each episode has an empty history, the rest do not.
    assert_eq!(wb.hist_len.iter().filter(|&&n| n == 0).count(), 7);
    assert_eq!(*wb.next_hist_len.iter().max().unwrap(), l);
    let n = wb.size;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (k, net) in a.nets.iter().enumerate() {
        let name = NET_NAMES[k];
        for which in [Hist::Current, Hist::Next] {
            let e = te.memory(net, which, GradMode::Detached).unwrap().unwrap();
            let w = tw.memory(net, which, GradMode::Detached).unwrap().unwrap();
            assert_eq!(e.dims(), &[n, 6]);
            let d = max_diff(&e, &w);
            assert!(d < 1e-5, "{name} {which:?}: encodings differ by {d}");
        }
        // A loss reading both encodings of every step.
        let p = Tensor::from_vec(
            (0..n * 6).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            (n, 6),
            &Device::Cpu,
        )
        .unwrap();
        let q = p.sqr().unwrap().affine(1.0, -0.3).unwrap();
        let loss = |t: &BatchTensors| {
            let c = t
                .memory(net, Hist::Current, GradMode::Track)
                .unwrap()
                .unwrap();
            let x = t.memory(net, Hist::Next, GradMode::Track).unwrap().unwrap();
            ((c * &p).unwrap().sum_all().unwrap() + (x * &q).unwrap().sum_all().unwrap())
                .unwrap()
                .backward()
                .unwrap()
        };
        let (ge, gw) = (loss(&te), loss(&tw));
        let mut checked = 0;
        for (vname, v) in sorted_vars(&a.online, &format!("{name}.")) {
            if !["mem_pre", "lstm", "mem_after"]
                .iter()
                .any(|m| vname.contains(m))
            {
                continue;
            }
            let (x, y) = (ge.get(v.as_tensor()), gw.get(v.as_tensor()));
            let d = max_diff(x.unwrap(), y.unwrap());
            assert!(d < 1e-5, "gradient of {vname} differs by {d}");
            checked += 1;
        }
        // mem_pre (2), the LSTM (4), mem_after (2).
        assert_eq!(checked, 8);
    }
}

/// A whole update (critic, actor, Polyak), then a critic-only one, on the same
/// transitions gives the same weights whichever way the memory is batched.
#[test]
fn episode_update_matches_window_update() {
    let l = 5;
    let buf = episode_buffer();
    let (eb, wb) = both_batches(&buf, l);
    // A fast Polyak step, so that the targets move measurably too.
    let pw = Td3Params {
        polyak: 0.5,
        ..small_params(l)
    };
    let pe = Td3Params {
        batching: Batching::Episodes,
        ..pw.clone()
    };
    let mut by_windows = agent(&pw);
    let mut by_episodes = agent(&pe);
    for _ in 0..2 {
        let sw = by_windows.update_on_windows(&wb).unwrap();
        let se = by_episodes.update_on_episodes(&eb).unwrap();
        assert!((sw.critic_loss - se.critic_loss).abs() < 1e-5 * (1.0 + sw.critic_loss));
        assert!((sw.q_mean - se.q_mean).abs() < 1e-5);
        assert_eq!(sw.actor_loss.is_some(), se.actor_loss.is_some());
        if let (Some(x), Some(y)) = (sw.actor_loss, se.actor_loss) {
            assert!((x - y).abs() < 1e-5);
        }
    }
    let mut worst = 0.0f32;
    for target in [false, true] {
        let ww = by_windows.named_weights(target).unwrap();
        let we = by_episodes.named_weights(target).unwrap();
        assert_eq!(ww.len(), we.len());
        let before = agent(&pw).named_weights(target).unwrap();
        for (k, w) in &ww {
            let d = max_diff(w, &we[k]);
            worst = worst.max(d);
            assert!(d < 1e-5, "{k} (target {target}) differs by {d}");
        }
        // The updates did move the weights (well beyond the tolerance).
        let moved = ww
            .iter()
            .map(|(k, w)| max_diff(w, &before[k]))
            .fold(0.0f32, f32::max);
        assert!(moved > 1e-4, "target {target}: moved {moved}");
    }
    eprintln!("largest weight difference {worst}");
}

#[test]
fn episode_batching_samples_episodes_and_resumes_exactly() {
    let p = Td3Params {
        batch_size: 10,
        ..episodes_params(5)
    };
    let buf = episode_buffer();
    let mut a = agent(&p);
    let mut b = agent(&p);
    for _ in 0..3 {
        let (x, y) = (a.update_from(&buf).unwrap(), b.update_from(&buf).unwrap());
        assert_eq!((x.critic_loss, x.actor_loss), (y.critic_loss, y.actor_loss));
    }
    assert!(weights_equal(
        &a.named_weights(false).unwrap(),
        &b.named_weights(false).unwrap()
    ));
    let mut ckpt = Vec::new();
    a.save_checkpoint(&mut ckpt).unwrap();
    let mut resumed = Agent::load_checkpoint(ckpt.as_slice()).unwrap();
    assert_eq!(resumed.config().batching(), Batching::Episodes);
    for _ in 0..3 {
        let (x, y) = (
            a.update_from(&buf).unwrap(),
            resumed.update_from(&buf).unwrap(),
        );
        assert_eq!((x.critic_loss, x.q_mean), (y.critic_loss, y.q_mean));
    }
    assert!(weights_equal(
        &a.named_weights(true).unwrap(),
        &resumed.named_weights(true).unwrap()
    ));
    // Windows and episodes draw different batches from the same stream.
    let mut w = agent(&Td3Params {
        batch_size: 10,
        ..small_params(5)
    });
    let mut e = agent(&p);
    assert_ne!(
        w.update_from(&buf).unwrap().critic_loss,
        e.update_from(&buf).unwrap().critic_loss
    );
}

#[test]
fn episodes_longer_than_the_history_are_typed_errors() {
    let buf = episode_buffer();
    // The longest stored episode has 5 transitions.
    let mut a = agent(&episodes_params(4));
    let mut seen = false;
    for _ in 0..20 {
        match a.update_from(&buf) {
            Ok(_) => {}
            Err(Td3Error::EpisodeTooLong { len, history_len }) => {
                assert_eq!((len, history_len), (5, 4));
                seen = true;
                break;
            }
            Err(other) => panic!("unexpected {other:?}"),
        }
    }
    assert!(seen);
    let c = episodes_params(4).check().unwrap();
    assert!(matches!(
        c.check_episode_len(5),
        Err(Td3Error::EpisodeTooLong {
            len: 5,
            history_len: 4
        })
    ));
    assert!(c.check_episode_len(4).is_ok());
    assert!(
        small_params(4)
            .check()
            .unwrap()
            .check_episode_len(500)
            .is_ok()
    );
    let (eb, _) = both_batches(&buf, 5);
    let mut bad = eb.clone();
    bad.episode_len[0] += 1;
    assert!(matches!(
        BatchTensors::episodes(&bad, 6),
        Err(Td3Error::DimensionMismatch { .. })
    ));
}
