//! Diagnostics of a trained agent against the known model: how well do its critics know
//! the value of its own policy, and the slope the actor climbs?
//!
//! TD3's actor ascends `dQ1(h_t, o_t, a)/da` at its own action. [`critic_check`] replays
//! one episode of the deterministic policy in the simulator (privileged: the model is
//! known here, not to the agent) and compares, step by step,
//!
//! - the critics' `Q1`, `Q2` with the discounted return-to-go
//!   `G_t = sum_{k >= t} gamma^{k-t} r_k` the policy actually obtains;
//! - the critics' action gradients (central differences through
//!   [`td3::Agent::q_values`]) with the true `dG_t/da_t`, by central differences of
//!   replayed episodes: *closed loop* (later actions chosen by the policy, reacting to the
//!   changed history: what `Q` estimates) and *open loop* (later actions held fixed).
//!
//! Where the critics' slope differs from the true one, the actor follows the critics,
//! not the task. (An action within `fd_step` of a bound is clipped by the environment on
//! one side, so its true slopes there are one-sided.)

use std::path::Path;

use qenv::{ControlEnv, Env};
use serde::{Deserialize, Serialize};

use crate::config::{EnvSection, ExperimentConfig};
use crate::error::{ExperimentError, Result};
use crate::fsio::{self, RunPaths};
use crate::{envs, run};

/// One step of a [`CriticCheck`] (action component `component` of step `t`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CriticStep {
    /// The step index, from 0.
    pub t: usize,
    /// The action component perturbed for the gradients.
    pub component: usize,
    /// The policy's action component.
    pub action: f64,
    /// The first critic's value (the one the actor ascends).
    pub q1: f64,
    /// The second critic's value.
    pub q2: f64,
    /// The discounted return-to-go the policy obtains from this step.
    pub return_to_go: f64,
    /// `dQ1/da` at the policy's action.
    pub dq1: f64,
    /// `dQ2/da` at the policy's action.
    pub dq2: f64,
    /// The true `dG_t/da_t`, later actions chosen by the policy (closed loop).
    pub true_closed_loop: f64,
    /// The true `dG_t/da_t`, later actions held at the episode's (open loop).
    pub true_open_loop: f64,
}

/// The result of [`critic_check`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CriticCheck {
    /// Perturbation strength of the replayed episode.
    pub delta: f64,
    /// Seed of the replayed episode (perturbation and observation noise).
    pub episode_seed: u64,
    /// Finite-difference step in action units.
    pub fd_step: f64,
    /// The discount of the critics' targets.
    pub gamma: f64,
    /// The episode's headline metric (fidelity or approximation ratio).
    pub metric: f64,
    /// One row per step and action component.
    pub steps: Vec<CriticStep>,
}

impl CriticCheck {
    /// A Markdown table of the steps.
    pub fn to_markdown(&self) -> String {
        let mut s = format!(
            "episode seed {}, d = {}, metric {:.5}, gamma {}, finite-difference step {}\n\n\
             | t | a_t | Q1 | Q2 | G_t | dQ1/da | dQ2/da | dG/da (closed loop) | dG/da (open loop) |\n\
             |---|---|---|---|---|---|---|---|---|\n",
            self.episode_seed, self.delta, self.metric, self.gamma, self.fd_step
        );
        for r in &self.steps {
            s.push_str(&format!(
                "| {}{} | {:.4} | {:.3} | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
                r.t,
                if r.component > 0 {
                    format!(".{}", r.component)
                } else {
                    String::new()
                },
                r.action,
                r.q1,
                r.q2,
                r.return_to_go,
                r.dq1,
                r.dq2,
                r.true_closed_loop,
                r.true_open_loop
            ));
        }
        s
    }
}

/// One replayed step: what the agent saw and did, and the reward it got.
struct Replayed {
    obs: Vec<f32>,
    history: td3::History,
    action: Vec<f32>,
    reward: f64,
}

/// How an episode is replayed: step `t0`'s component `k` shifted by `dev`; later steps
/// either chosen by the policy or, with `fixed`, taken from it.
struct Replay<'a> {
    t0: usize,
    k: usize,
    dev: f32,
    fixed: Option<&'a [Vec<f32>]>,
}

fn replay(
    agent: &td3::Agent,
    env: &mut ControlEnv,
    seed: u64,
    how: &Replay<'_>,
) -> Result<(Vec<Replayed>, f64)> {
    let mut obs = env.reset(seed)?;
    let mut history = agent.new_history();
    let mut steps = Vec::with_capacity(env.spec().horizon);
    for t in 0..env.spec().horizon {
        let mut action = match how.fixed {
            Some(f) if t > how.t0 => f[t].clone(),
            _ => {
                // One input row gives one output row.
                let mut a = agent.act_batch(&[&obs], &[&history])?;
                a.pop().expect("one action")
            }
        };
        if t == how.t0 {
            action[how.k] += how.dev;
        }
        let a64: Vec<f64> = action.iter().map(|&x| x as f64).collect();
        let step = env.step(&a64)?;
        // The history stored with a step is the one the agent saw, before this step.
        let before = history.clone();
        history.push(&obs, &action)?;
        steps.push(Replayed {
            obs: std::mem::replace(&mut obs, step.observation),
            history: before,
            action,
            reward: step.reward,
        });
    }
    let p = env.privileged();
    let metric = p
        .fidelity
        .or(p.approximation_ratio)
        .ok_or_else(|| ExperimentError::invalid("env", "no headline metric"))?;
    Ok((steps, metric))
}

fn return_to_go(steps: &[Replayed], t: usize, gamma: f64) -> f64 {
    steps[t..]
        .iter()
        .rev()
        .fold(0.0, |acc, s| s.reward + gamma * acc)
}

/// Compares the critics of the run in `run_dir` (its last checkpoint) with the true values
/// and slopes on one replayed episode (see the module docs). `delta` overrides the run's
/// perturbation strength (0 replays the nominal model); `fd_step` is the finite-difference
/// step in action units (e.g. 0.01).
pub fn critic_check(
    run_dir: &Path,
    delta: Option<f64>,
    episode_seed: u64,
    fd_step: f64,
) -> Result<CriticCheck> {
    let paths = RunPaths::new(run_dir);
    let text = fsio::read_to_string(&paths.config())?;
    let mut config =
        ExperimentConfig::from_toml_str(&paths.config().display().to_string(), &text, &[])?;
    if let Some(d) = delta {
        config.set_test_strength(d)?;
    }
    let agent = run::load_agent(&paths.checkpoint())?;
    critic_check_agent(&agent, &config.env, episode_seed, fd_step)
}

/// [`critic_check`] for an agent in memory and the environment section it acts in.
pub fn critic_check_agent(
    agent: &td3::Agent,
    env_section: &EnvSection,
    episode_seed: u64,
    fd_step: f64,
) -> Result<CriticCheck> {
    if !(fd_step.is_finite() && fd_step > 0.0) {
        return Err(ExperimentError::invalid(
            "--fd-step",
            format!("{fd_step}: must be finite and > 0"),
        ));
    }
    let mut env = ControlEnv::new(envs::env_config(env_section)?)?;
    let gamma = agent.config().params().gamma;
    let h = fd_step as f32;
    let base = Replay {
        t0: usize::MAX,
        k: 0,
        dev: 0.0,
        fixed: None,
    };
    let (episode, metric) = replay(agent, &mut env, episode_seed, &base)?;
    let actions: Vec<Vec<f32>> = episode.iter().map(|s| s.action.clone()).collect();
    let mut rows = Vec::new();
    for (t, s) in episode.iter().enumerate() {
        for k in 0..s.action.len() {
            let shifted = |d: f32| {
                let mut a = s.action.clone();
                a[k] += d;
                a
            };
            let (ap, am) = (shifted(h), shifted(-h));
            let q = agent.q_values(
                &[&s.obs, &s.obs, &s.obs],
                &[&s.history, &s.history, &s.history],
                &[&s.action, &ap, &am],
            )?;
            let mut g = |dev: f32, fixed: Option<&[Vec<f32>]>| -> Result<f64> {
                let how = Replay {
                    t0: t,
                    k,
                    dev,
                    fixed,
                };
                let (steps, _) = replay(agent, &mut env, episode_seed, &how)?;
                Ok(return_to_go(&steps, t, gamma))
            };
            let closed = (g(h, None)? - g(-h, None)?) / (2.0 * fd_step);
            let open = (g(h, Some(&actions))? - g(-h, Some(&actions))?) / (2.0 * fd_step);
            rows.push(CriticStep {
                t,
                component: k,
                action: s.action[k] as f64,
                q1: q[0].q1,
                q2: q[0].q2,
                return_to_go: return_to_go(&episode, t, gamma),
                dq1: (q[1].q1 - q[2].q1) / (2.0 * fd_step),
                dq2: (q[1].q2 - q[2].q2) / (2.0 * fd_step),
                true_closed_loop: closed,
                true_open_loop: open,
            });
        }
    }
    Ok(CriticCheck {
        delta: env_section.delta,
        episode_seed,
        fd_step,
        gamma,
        metric,
        steps: rows,
    })
}
