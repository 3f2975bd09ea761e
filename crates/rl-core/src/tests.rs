//! Tests of the loop and the evaluation on a toy task and a toy learner.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::*;

/// A 1-D walk: the state starts in `[-1, 1]` (from the seed), each action moves it, the
/// reward is `-|x|` after the move; five steps; the metric is `1 - |x|` at the end.
struct Walk {
    spec: EnvSpec,
    x: f64,
    t: usize,
    samples: u64,
    applied: [f64; 1],
}

impl Walk {
    fn new() -> Self {
        Self {
            spec: EnvSpec {
                obs_dim: 1,
                act_dim: 1,
                action_low: vec![-1.0],
                action_high: vec![1.0],
                horizon: 5,
            },
            x: 0.0,
            t: 0,
            samples: 0,
            applied: [0.0],
        }
    }
}

impl Env for Walk {
    type Info = usize;
    type Error = RlError;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        self.x = ChaCha8Rng::seed_from_u64(seed).random_range(-1.0..1.0);
        self.t = 0;
        self.samples += 1;
        Ok(vec![self.x as f32])
    }
    fn step(&mut self, a: &[f64]) -> Result<Step<usize>> {
        if self.t >= 5 {
            return Err(RlError::invalid("step", "episode over"));
        }
        self.applied = [0.5 * a[0].clamp(-1.0, 1.0)];
        self.x += self.applied[0];
        self.t += 1;
        self.samples += 2;
        Ok(Step {
            observation: vec![self.x as f32],
            reward: -self.x.abs(),
            terminated: self.t == 5,
            truncated: false,
            info: self.t,
        })
    }
    fn metric(&self) -> Option<f64> {
        Some(1.0 - self.x.abs())
    }
    fn samples_used(&self) -> u64 {
        self.samples
    }
    fn applied_action(&self) -> Option<&[f64]> {
        Some(&self.applied)
    }
}

/// `a = -w o + noise`; an update regresses `w` towards the gain of a replayed action that
/// brought `x` closer to 0: crude, but it learns, uses its RNG and persists.
#[derive(Clone, Debug, PartialEq)]
struct Linear {
    w: f32,
    rng: ChaCha8Rng,
    seen: Vec<(f32, f32, f32)>,
    updates: u64,
    factor: f64,
}

impl Linear {
    fn new(seed: u64) -> Self {
        Self {
            w: 0.0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            seen: Vec::new(),
            updates: 0,
            factor: 1.0,
        }
    }
}

impl Policy for Linear {
    type Memory = Vec<f32>;
    type Error = RlError;
    fn obs_dim(&self) -> usize {
        1
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn new_memory(&self) -> Vec<f32> {
        Vec::new()
    }
    fn remember(&self, m: &mut Vec<f32>, obs: &[f32], action: &[f32]) -> Result<()> {
        m.extend_from_slice(obs);
        m.extend_from_slice(action);
        Ok(())
    }
    fn act_batch(&mut self, obs: &[&[f32]], _: &[&Vec<f32>]) -> Result<Vec<Vec<f32>>> {
        Ok(obs
            .iter()
            .map(|o| vec![(-self.w * o[0]).clamp(-1.0, 1.0)])
            .collect())
    }
}

impl Agent for Linear {
    type Exported = Linear;
    fn act(&mut self, obs: &[f32], m: &Vec<f32>, mode: ActMode) -> Result<Vec<f32>> {
        match mode {
            ActMode::Random => Ok(vec![self.rng.random_range(-1.0..1.0)]),
            ActMode::Explore => {
                let mut a = self.act_batch(&[obs], &[m])?.remove(0);
                a[0] = (a[0] + 0.1 * self.rng.random_range(-1.0f32..1.0)).clamp(-1.0, 1.0);
                Ok(a)
            }
            ActMode::Greedy => Ok(self.act_batch(&[obs], &[m])?.remove(0)),
        }
    }
    fn record(&mut self, t: &Transition<'_>) -> Result<()> {
        self.seen.push((t.obs[0], t.action[0], t.next_obs[0]));
        Ok(())
    }
    fn update(&mut self) -> Result<UpdateStats> {
        let i = self.rng.random_range(0..self.seen.len());
        let (o, a, next) = self.seen[i];
        // Regression towards the gain of actions that moved x towards 0, weighted by how far.
        let target = if o.abs() > 1e-3 { -a / o } else { self.w };
        let weight = (o.abs() - next.abs()).max(0.0);
        self.w += (self.factor as f32) * 0.5 * weight * (target - self.w);
        self.updates += 1;
        Ok(UpdateStats {
            loss: f64::from((target - self.w).powi(2)),
            index: self.updates - 1,
            ..UpdateStats::default()
        })
    }
    fn updates_done(&self) -> u64 {
        self.updates
    }
    fn scale_learning_rates(&mut self, factor: f64) -> Result<()> {
        self.factor = factor;
        Ok(())
    }
    fn export_policy(&self) -> Result<Linear> {
        Ok(self.clone())
    }
}

impl Persist for Linear {
    fn save(&self) -> Result<Tensors> {
        let mut t = Tensors::new();
        t.insert_f32("w", &[1], vec![self.w])?;
        let seen: Vec<f32> = self.seen.iter().flat_map(|&(a, b, c)| [a, b, c]).collect();
        t.insert_f32("seen", &[self.seen.len(), 3], seen)?;
        t.set_json(
            "rng",
            &(self.rng.get_seed(), self.rng.get_word_pos().to_string()),
        )?;
        t.set_json("counters", &(self.updates, self.factor))?;
        Ok(t)
    }
    fn load(t: &Tensors) -> Result<Self> {
        let (seed, pos): ([u8; 32], String) = t.json("rng")?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_word_pos(pos.parse().map_err(|_| RlError::invalid("rng", "bad"))?);
        let (updates, factor) = t.json("counters")?;
        Ok(Self {
            w: t.f32s("w", Some(&[1]))?[0],
            rng,
            seen: t
                .f32s("seen", None)?
                .chunks_exact(3)
                .map(|c| (c[0], c[1], c[2]))
                .collect(),
            updates,
            factor,
        })
    }
}

fn params() -> TrainerParams {
    TrainerParams {
        trajectories: 40,
        epoch_trajectories: 10,
        start_steps: 20,
        update_after: 10,
        update_every: 5,
        updates_per_step: 0.6,
        ..TrainerParams::default()
    }
}

#[test]
fn the_loop_learns_counts_and_records() {
    let p = TrainerParams {
        start_steps: 100,
        ..params()
    };
    let mut trainer = Trainer::new(Walk::new(), Linear::new(3), p.check().unwrap(), 1).unwrap();
    trainer.run(usize::MAX, &mut []).unwrap();
    let s = trainer.state();
    assert_eq!(s.trajectories_done, 40);
    assert_eq!(s.env_steps, 200);
    assert_eq!(s.epochs.len(), 4);
    // Updates at steps 10, 15, ..., 200: 39 blocks of 5 * 0.6 = 3 updates.
    assert_eq!(trainer.agent().updates_done(), 39 * 3);
    // One reset sample and two per step, per trajectory.
    assert_eq!(s.shots, 40 * 11);
    assert_eq!(s.epochs[3].shots, 40 * 11);
    // The gain grows from 0 towards the values that move x to 0 (2 for |x| <= 0.5, where
    // the halved action -2 x lands exactly there; larger x saturate the action).
    let w = trainer.agent().w;
    assert!(w > 0.8, "w = {w}");
    let first = s.epochs[0].mean_metric;
    let last = s.epochs[3].mean_metric;
    assert!(last > first, "{first} -> {last}");
}

#[test]
fn a_resumed_run_is_bit_identical() {
    let config = || params().check().unwrap();
    let mut whole = Trainer::new(Walk::new(), Linear::new(3), config(), 9).unwrap();
    whole.run(usize::MAX, &mut []).unwrap();
    let mut first = Trainer::new(Walk::new(), Linear::new(3), config(), 9).unwrap();
    first.run(13, &mut []).unwrap();
    let bytes = first.checkpoint().unwrap().to_bytes().unwrap();
    let ck = Tensors::from_bytes(&bytes).unwrap();
    let mut resumed: Trainer<Walk, Linear> =
        Trainer::restore(Walk::new(), &ck, config(), 9).unwrap();
    resumed.run(usize::MAX, &mut []).unwrap();
    assert_eq!(resumed.agent(), whole.agent());
    let (a, b) = (resumed.state(), whole.state());
    assert_eq!(a.epochs.len(), b.epochs.len());
    for (x, y) in a.epochs.iter().zip(&b.epochs) {
        assert_eq!(
            (x.mean_metric.to_bits(), x.mean_return.to_bits(), x.updates),
            (y.mean_metric.to_bits(), y.mean_return.to_bits(), y.updates)
        );
    }
}

#[test]
fn a_nan_statistic_survives_a_checkpoint() {
    // No update in the first epoch: its mean loss is NaN and must load back as NaN.
    let p = TrainerParams {
        update_after: 1000,
        ..params()
    };
    let mut t = Trainer::new(Walk::new(), Linear::new(3), p.check().unwrap(), 1).unwrap();
    t.run(10, &mut []).unwrap();
    assert!(t.state().epochs[0].mean_critic_loss.is_nan());
    let ck = Tensors::from_bytes(&t.checkpoint().unwrap().to_bytes().unwrap()).unwrap();
    let back: Trainer<Walk, Linear> =
        Trainer::restore(Walk::new(), &ck, p.check().unwrap(), 1).unwrap();
    assert!(back.state().epochs[0].mean_critic_loss.is_nan());
    assert_eq!(back.state().trajectories_done, 10);
}

#[test]
fn schedules_reach_the_agent_per_trajectory() {
    let p = TrainerParams {
        lr_schedule: LrSchedule::Linear,
        lr_final_fraction: 0.2,
        trajectories: 20,
        ..params()
    };
    let mut t = Trainer::new(Walk::new(), Linear::new(1), p.check().unwrap(), 1).unwrap();
    t.run(6, &mut []).unwrap();
    // Trajectory index 5 of 20 ran at 1 - 0.8 * 5/20.
    assert!((t.agent().factor - 0.8).abs() < 1e-15);
    t.run(100, &mut []).unwrap();
    assert!((t.agent().factor - (1.0 - 0.8 * 19.0 / 20.0)).abs() < 1e-15);
}

#[test]
fn schedule_factors_hand_computed() {
    let f = 0.1;
    assert_eq!(LrSchedule::Constant.factor(0.7, f), 1.0);
    for (x, linear, cosine) in [
        (0.0, 1.0, 1.0),
        // linear: 1 - 0.9 x; cosine: 0.1 + 0.9 (1 + cos(pi x)) / 2
        (0.5, 0.55, 0.55),
        (
            0.25,
            0.775,
            0.1 + 0.45 * (1.0 + std::f64::consts::FRAC_1_SQRT_2),
        ),
        (1.0, 0.1, 0.1),
        (1.5, 0.1, 0.1),
    ] {
        assert!(
            (LrSchedule::Linear.factor(x, f) - linear).abs() < 1e-12,
            "{x}"
        );
        assert!(
            (LrSchedule::Cosine.factor(x, f) - cosine).abs() < 1e-12,
            "{x}"
        );
    }
}

#[test]
fn bad_settings_name_their_field() {
    for (field, p) in [
        (
            "trajectories",
            TrainerParams {
                trajectories: 0,
                ..params()
            },
        ),
        (
            "epoch_trajectories",
            TrainerParams {
                epoch_trajectories: 0,
                ..params()
            },
        ),
        (
            "update_every",
            TrainerParams {
                update_every: 0,
                ..params()
            },
        ),
        (
            "updates_per_step",
            TrainerParams {
                updates_per_step: 1e15,
                ..params()
            },
        ),
        (
            "updates_per_step",
            TrainerParams {
                updates_per_step: f64::NAN,
                ..params()
            },
        ),
        (
            "lr_final_fraction",
            TrainerParams {
                lr_final_fraction: 0.0,
                ..params()
            },
        ),
    ] {
        match p.check() {
            Err(RlError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn run_to_the_end_saturates_and_sizes_are_checked() {
    let mut t = Trainer::new(Walk::new(), Linear::new(1), params().check().unwrap(), 1).unwrap();
    t.run(1, &mut []).unwrap();
    t.run(usize::MAX, &mut []).unwrap();
    assert!(t.is_finished());
    let mut wide = Walk::new();
    wide.spec.obs_dim = 2;
    let e = Trainer::new(wide, Linear::new(1), params().check().unwrap(), 1).unwrap_err();
    assert!(
        matches!(
            e,
            RlError::Mismatch {
                expected: 2,
                found: 1,
                ..
            }
        ),
        "{e}"
    );
}

struct FailAt(usize, usize);
impl Observer for FailAt {
    fn on_trajectory(&mut self, _: &TrajectoryRecord) -> std::result::Result<(), BoxError> {
        self.1 += 1;
        if self.1 == self.0 {
            return Err("disk full".into());
        }
        Ok(())
    }
}

#[test]
fn an_observer_error_stops_the_run_and_keeps_its_message() {
    let mut t = Trainer::new(Walk::new(), Linear::new(1), params().check().unwrap(), 1).unwrap();
    let mut o = FailAt(3, 0);
    let e = t.run(usize::MAX, &mut [&mut o]).unwrap_err();
    assert!(matches!(e, RlError::Observer(_)));
    assert_eq!(e.to_string(), "disk full");
    // The third trajectory ran, but its bookkeeping did not.
    assert_eq!(t.state().trajectories_done, 2);
}

#[test]
fn evaluation_is_paired_batch_independent_and_counts_samples() {
    let w = Linear {
        w: 2.0,
        ..Linear::new(0)
    };
    let run = |batch| run_episodes(&mut w.clone(), || Ok(Walk::new()), 7, 5, batch).unwrap();
    let a = run(3);
    let b = run(7);
    assert_eq!(a, b);
    // a = -2 o, halved: x goes to 0 on the first step and stays.
    for o in &a {
        assert!((o.metric - 1.0).abs() < 1e-6, "{}", o.metric);
        assert_eq!(o.samples, 11);
        assert_eq!(o.applied_actions.len(), 5);
    }
    // Paired: the do-nothing policy sees the same starting points.
    let zero = run_episodes(
        &mut ZeroPolicy {
            obs_dim: 1,
            act_dim: 1,
        },
        || Ok(Walk::new()),
        7,
        5,
        4,
    )
    .unwrap();
    for (z, o) in zero.iter().zip(&a) {
        assert!((z.return_ - 5.0 * (z.metric - 1.0)).abs() < 1e-12);
        assert!(o.metric >= z.metric - 1e-6);
    }
    let mut r1 = RandomPolicy::new(1, vec![-1.0], vec![1.0], 3);
    let mut r2 = RandomPolicy::new(1, vec![-1.0], vec![1.0], 3);
    assert_eq!(
        run_episodes(&mut r1, || Ok(Walk::new()), 4, 5, 4).unwrap(),
        run_episodes(&mut r2, || Ok(Walk::new()), 4, 5, 4).unwrap()
    );
    assert!(run_episodes(&mut r1, || Ok(Walk::new()), 0, 5, 4).is_err());
}

#[test]
fn the_wall_breakdown_covers_the_phases_and_reads_old_states() {
    let mut trainer =
        Trainer::new(Walk::new(), Linear::new(3), params().check().unwrap(), 1).unwrap();
    trainer.run(usize::MAX, &mut []).unwrap();
    let s = trainer.state();
    let t = s.time;
    for (what, v) in [
        ("act", t.act_s),
        ("env", t.env_s),
        ("record", t.record_s),
        ("update", t.update_s),
        ("observers", t.observers_s),
    ] {
        assert!(v.is_finite() && v >= 0.0, "{what}: {v}");
    }
    // Every update was timed: a positive total, and the phases fit inside the wall.
    assert!(t.update_s > 0.0);
    let phases = t.act_s + t.env_s + t.record_s + t.update_s + t.observers_s;
    assert!(phases <= s.wall_s, "{phases} > {}", s.wall_s);
    // A state written before the breakdown existed loads with zeros.
    let mut json: serde_json::Value = serde_json::to_value(s).unwrap();
    json.as_object_mut().unwrap().remove("time");
    let old: TrainState = serde_json::from_value(json).unwrap();
    assert_eq!(old.time, WallBreakdown::default());
}
