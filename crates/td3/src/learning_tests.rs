//! Learning tests with fixed seeds and CI-sized budgets: a small continuous-control task, and
//! a memory task that only an agent with a history can solve.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{ActionBounds, Agent, Batching, EncoderKind, ReplayBuffer, Td3Params, Transition};

/// A tiny episodic environment.
trait ToyEnv {
    fn obs_dim(&self) -> usize;
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Vec<f32>;
    /// `(next_obs, reward, terminated, truncated)`.
    fn step(&mut self, a: f32) -> (Vec<f32>, f32, bool, bool);
}

/// Reach the origin on a line: `x' = clip(x + 0.5 a)`, reward `-|x'|`, 8 steps.
struct Reach {
    x: f32,
    t: usize,
}

impl ToyEnv for Reach {
    fn obs_dim(&self) -> usize {
        1
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        self.x = rng.random_range(-1.0..1.0);
        self.t = 0;
        vec![self.x]
    }
    fn step(&mut self, a: f32) -> (Vec<f32>, f32, bool, bool) {
        self.x = (self.x + 0.5 * a).clamp(-2.0, 2.0);
        self.t += 1;
        (vec![self.x], -self.x.abs(), false, self.t == 8)
    }
}

/// A cue `c = +-1` is shown at step 0 only (obs `[c, 1]`, later `[0, 0]`); every step pays
/// `-(a - c)^2` over 4 steps. Without memory the best return is `-3` (a = 0 after step 0).
struct Cue {
    c: f32,
    t: usize,
}

impl ToyEnv for Cue {
    fn obs_dim(&self) -> usize {
        2
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        self.c = if rng.random::<bool>() { 1.0 } else { -1.0 };
        self.t = 0;
        vec![self.c, 1.0]
    }
    fn step(&mut self, a: f32) -> (Vec<f32>, f32, bool, bool) {
        let r = -(a - self.c) * (a - self.c);
        self.t += 1;
        (vec![0.0, 0.0], r, self.t == 4, false)
    }
}

fn train(env: &mut dyn ToyEnv, p: &Td3Params, steps: usize) -> Agent {
    let bounds = ActionBounds::uniform(1, -1.0, 1.0).unwrap();
    let mut agent = Agent::new(p.check().unwrap(), env.obs_dim(), bounds).unwrap();
    let mut buf = ReplayBuffer::new(env.obs_dim(), 1, p.buffer_capacity).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed + 1000);
    let mut hist = agent.new_history();
    let mut obs = env.reset(&mut rng);
    for step in 0..steps {
        let a = if step < p.start_steps {
            agent.random_action()
        } else {
            agent.act(&obs, &hist, true).unwrap()
        };
        let (next, r, term, trunc) = env.step(a[0]);
        buf.push(&Transition {
            obs: &obs,
            action: &a,
            reward: r,
            next_obs: &next,
            terminated: term,
            truncated: trunc,
        })
        .unwrap();
        hist.push(&obs, &a).unwrap();
        obs = next;
        if term || trunc {
            obs = env.reset(&mut rng);
            hist.clear();
        }
        if step >= p.update_after && step % p.update_every == 0 {
            for _ in 0..p.update_every {
                agent.update(&buf).unwrap();
            }
        }
    }
    agent
}

fn evaluate(env: &mut dyn ToyEnv, agent: &mut Agent, episodes: usize) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(4242);
    let mut total = 0.0;
    for _ in 0..episodes {
        let mut hist = agent.new_history();
        let mut obs = env.reset(&mut rng);
        loop {
            let a = agent.act(&obs, &hist, false).unwrap();
            let (next, r, term, trunc) = env.step(a[0]);
            total += r;
            hist.push(&obs, &a).unwrap();
            obs = next;
            if term || trunc {
                break;
            }
        }
    }
    total / episodes as f32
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
        start_steps: 300,
        update_after: 300,
        update_every: 1,
        seed,
        ..Td3Params::default()
    }
}

#[test]
fn plain_td3_solves_reach() {
    let mut env = Reach { x: 0.0, t: 0 };
    let p = Td3Params {
        gamma: 0.8,
        ..small(0, 1)
    };
    let mut agent = train(&mut env, &p, 2500);
    let ret = evaluate(&mut env, &mut agent, 20);
    eprintln!("return {ret}");
    // Doing nothing scores about -4 (8 * E|x0|); the optimum is about -0.3.
    assert!(ret > -1.0, "return {ret}");
}

#[test]
fn lstm_memory_solves_the_cue_task_and_l0_cannot() {
    let mut env = Cue { c: 0.0, t: 0 };
    let mut agent = train(&mut env, &small(4, 2), 2500);
    let with_memory = evaluate(&mut env, &mut agent, 20);
    let mut plain = train(&mut env, &small(0, 2), 2500);
    let without = evaluate(&mut env, &mut plain, 20);
    eprintln!("with memory {with_memory}, without {without}");
    assert!(with_memory > -0.6, "with memory {with_memory}");
    assert!(without < -2.5, "without memory {without}");
}

#[test]
fn mlp_encoder_solves_the_cue_task() {
    let mut env = Cue { c: 0.0, t: 0 };
    let p = Td3Params {
        encoder: EncoderKind::Mlp,
        ..small(4, 3)
    };
    let mut agent = train(&mut env, &p, 2500);
    let ret = evaluate(&mut env, &mut agent, 20);
    eprintln!("return {ret}");
    assert!(ret > -0.6, "return {ret}");
}

/// Episode batching (one LSTM pass per sampled episode, every step trained on) learns the
/// cue task as the window path does: the cue episodes have 4 steps, history 4, and a batch of
/// 32 transitions is 8 whole episodes. 1500 environment steps (1200 updates) suffice.
#[test]
fn episode_batching_solves_the_cue_task() {
    let mut env = Cue { c: 0.0, t: 0 };
    let p = Td3Params {
        batching: Batching::Episodes,
        ..small(4, 2)
    };
    p.check().unwrap().check_episode_len(4).unwrap();
    let mut agent = train(&mut env, &p, 1500);
    let ret = evaluate(&mut env, &mut agent, 20);
    eprintln!("return {ret}");
    assert!(ret > -0.6, "return {ret}");
}
