//! Learning tests with fixed seeds and CI-sized budgets, through `rl-core`'s training loop
//! and evaluation: a small continuous-control task, and a memory task that only an agent
//! with a history can solve.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rl_core::{Env, EnvSpec, RlError, Step, Trainer, TrainerParams};

use crate::{ActionBounds, Agent, Batching, EncoderKind, Td3Params};

fn spec(obs_dim: usize, horizon: usize) -> EnvSpec {
    EnvSpec {
        obs_dim,
        act_dim: 1,
        action_low: vec![-1.0],
        action_high: vec![1.0],
        horizon,
    }
}

/// Reach the origin on a line: `x' = clip(x + 0.5 a)`, reward `-|x'|`, cut after 8 steps
/// (a time limit: truncated, not terminal).
struct Reach {
    spec: EnvSpec,
    x: f32,
    t: usize,
}

impl Reach {
    fn new() -> Self {
        Self {
            spec: spec(1, 8),
            x: 0.0,
            t: 0,
        }
    }
}

impl Env for Reach {
    type Info = ();
    type Error = RlError;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, RlError> {
        self.x = ChaCha8Rng::seed_from_u64(seed).random_range(-1.0..1.0);
        self.t = 0;
        Ok(vec![self.x])
    }
    fn step(&mut self, a: &[f64]) -> Result<Step, RlError> {
        self.x = (self.x + 0.5 * a[0] as f32).clamp(-2.0, 2.0);
        self.t += 1;
        Ok(Step {
            observation: vec![self.x],
            reward: -f64::from(self.x.abs()),
            terminated: false,
            truncated: self.t == 8,
            info: (),
        })
    }
}

/// A cue `c = +-1` is shown at step 0 only (obs `[c, 1]`, later `[0, 0]`); every step pays
/// `-(a - c)^2` over 4 steps. Without memory the best return is `-3` (a = 0 after step 0).
struct Cue {
    spec: EnvSpec,
    c: f32,
    t: usize,
}

impl Cue {
    fn new() -> Self {
        Self {
            spec: spec(2, 4),
            c: 0.0,
            t: 0,
        }
    }
}

impl Env for Cue {
    type Info = ();
    type Error = RlError;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, RlError> {
        self.c = if ChaCha8Rng::seed_from_u64(seed).random::<bool>() {
            1.0
        } else {
            -1.0
        };
        self.t = 0;
        Ok(vec![self.c, 1.0])
    }
    fn step(&mut self, a: &[f64]) -> Result<Step, RlError> {
        let a = a[0] as f32;
        let r = -(a - self.c) * (a - self.c);
        self.t += 1;
        Ok(Step {
            observation: vec![0.0, 0.0],
            reward: f64::from(r),
            terminated: self.t == 4,
            truncated: false,
            info: (),
        })
    }
}

/// Trains through `rl-core`'s loop for about `steps` environment steps: 300 random steps,
/// then one update per step.
fn train<E: Env>(env: E, p: &Td3Params, steps: usize) -> Agent {
    let bounds = ActionBounds::uniform(1, -1.0, 1.0).unwrap();
    let horizon = env.spec().horizon;
    let agent = Agent::new(p.check().unwrap(), env.spec().obs_dim, bounds).unwrap();
    let config = TrainerParams {
        trajectories: steps / horizon,
        epoch_trajectories: 50,
        ..TrainerParams::default()
    }
    .check()
    .unwrap();
    let mut trainer = Trainer::new(env, agent, config, p.seed + 1000).unwrap();
    trainer.run(usize::MAX, &mut []).unwrap();
    trainer.into_parts().1
}

/// The mean return of the greedy policy over 20 episodes, through `rl-core`'s evaluation.
fn evaluate<E: Env + Send>(make: impl Fn() -> E, agent: &Agent) -> f32 {
    let mut policy = agent.export().unwrap();
    let out = rl_core::run_episodes(&mut policy, || Ok(make()), 20, 4242, 20).unwrap();
    (out.iter().map(|o| o.return_).sum::<f64>() / 20.0) as f32
}

fn small(l: usize, seed: u64) -> Td3Params {
    Td3Params {
        history_len: l,
        hidden: 32,
        mem_pre_layers: vec![32],
        cur_layers: vec![32, 32],
        comb_layers: vec![32],
        gamma: 0.5,
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        batch_size: 32,
        buffer_capacity: 20_000,
        seed,
        ..Td3Params::default()
    }
}

#[test]
fn plain_td3_solves_reach() {
    let p = Td3Params {
        gamma: 0.8,
        ..small(0, 1)
    };
    let agent = train(Reach::new(), &p, 2500);
    let ret = evaluate(Reach::new, &agent);
    eprintln!("return {ret}");
    // Doing nothing scores about -4 (8 * E|x0|); the optimum is about -0.3.
    assert!(ret > -1.0, "return {ret}");
}

#[test]
fn lstm_memory_solves_the_cue_task_and_l0_cannot() {
    let agent = train(Cue::new(), &small(4, 2), 2500);
    let with_memory = evaluate(Cue::new, &agent);
    let plain = train(Cue::new(), &small(0, 2), 2500);
    let without = evaluate(Cue::new, &plain);
    eprintln!("with memory {with_memory}, without {without}");
    assert!(with_memory > -0.6, "with memory {with_memory}");
    assert!(without < -2.5, "without memory {without}");
}

#[test]
fn mlp_encoder_solves_the_cue_task() {
    let p = Td3Params {
        encoder: EncoderKind::Mlp,
        ..small(4, 3)
    };
    let agent = train(Cue::new(), &p, 2500);
    let ret = evaluate(Cue::new, &agent);
    eprintln!("return {ret}");
    assert!(ret > -0.6, "return {ret}");
}

/// Episode batching (one LSTM pass per sampled episode, every step trained on) learns the
/// cue task as the window path does: the cue episodes have 4 steps, history 4, and a batch of
/// 32 transitions is 8 whole episodes. 1500 environment steps (1200 updates) suffice.
#[test]
fn episode_batching_solves_the_cue_task() {
    let p = Td3Params {
        batching: Batching::Episodes,
        ..small(4, 2)
    };
    p.check().unwrap().check_episode_len(4).unwrap();
    let agent = train(Cue::new(), &p, 1500);
    let ret = evaluate(Cue::new, &agent);
    eprintln!("return {ret}");
    assert!(ret > -0.6, "return {ret}");
}
