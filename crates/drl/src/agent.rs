//! Deep Q-learning behind `rl-core`'s seams: [`DqnAgent`] plays a continuous action box
//! through a fixed set of action levels, so the one training loop and the batched
//! evaluation of `rl-core` run it like any other agent.

use rl_core::{ActMode, Transition, UpdateStats};

use crate::dqn::{Dqn, DqnConfig};
use crate::env::argmax;
use crate::error::{DrlError, Result, check_finite, invalid};
use crate::mlp::Mlp;

/// A [`Dqn`] over a discretised one-dimensional action: action index `i` plays
/// `levels[i]`. It implements `rl_core::Agent` (memoryless: it sees only the current
/// observation), with [`ActMode::Explore`] as epsilon-greedy and a recorded action mapped
/// back to the nearest level.
#[derive(Debug)]
pub struct DqnAgent {
    dqn: Dqn,
    levels: Vec<f32>,
}

/// The greedy policy of a [`DqnAgent`]: `levels[argmax_a Q(o, a)]`.
#[derive(Debug)]
pub struct DqnPolicy {
    q: Mlp,
    levels: Vec<f32>,
}

fn nearest(levels: &[f32], a: f32) -> usize {
    let mut best = 0;
    for (i, &l) in levels.iter().enumerate() {
        if (l - a).abs() < (levels[best] - a).abs() {
            best = i;
        }
    }
    best
}

fn greedy(q: &Mlp, levels: &[f32], obs: &[&[f32]]) -> Result<Vec<Vec<f32>>> {
    obs.iter()
        .map(|o| {
            check_finite("observation", o)?;
            let values = q.eval_one(o)?;
            let i = argmax(&values).ok_or(DrlError::NonFinite {
                what: "Q-values",
                index: 0,
            })?;
            Ok(vec![levels[i]])
        })
        .collect()
}

impl DqnAgent {
    /// A fresh agent for observations of `obs_dim` entries and the given action levels (at
    /// least one, all finite), seeded as [`Dqn::new`].
    ///
    /// # Errors
    /// [`DrlError::InvalidParameter`] for an empty or non-finite level set; [`Dqn::new`]'s.
    pub fn new(config: DqnConfig, obs_dim: usize, levels: Vec<f32>, seed: u64) -> Result<Self> {
        if levels.is_empty() || levels.iter().any(|l| !l.is_finite()) {
            return Err(invalid(
                "levels",
                format!("{levels:?}"),
                "at least one, all finite",
            ));
        }
        Ok(Self {
            dqn: Dqn::new(config, obs_dim, levels.len(), seed)?,
            levels,
        })
    }

    /// `n >= 2` levels evenly spaced over `[low, high]` (both ends included).
    pub fn linspace(low: f32, high: f32, n: usize) -> Vec<f32> {
        let step = (high - low) / (n.max(2) - 1) as f32;
        (0..n.max(2)).map(|i| low + step * i as f32).collect()
    }

    /// The underlying DQN.
    pub fn dqn(&self) -> &Dqn {
        &self.dqn
    }

    /// The action levels.
    pub fn levels(&self) -> &[f32] {
        &self.levels
    }
}

impl rl_core::Policy for DqnAgent {
    type Memory = ();
    type Error = DrlError;
    fn obs_dim(&self) -> usize {
        self.dqn.obs_dim()
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn new_memory(&self) {}
    fn remember(&self, _: &mut (), _: &[f32], _: &[f32]) -> Result<()> {
        Ok(())
    }
    fn act_batch(&mut self, obs: &[&[f32]], _: &[&()]) -> Result<Vec<Vec<f32>>> {
        greedy(self.dqn.q_network(), &self.levels, obs)
    }
}

impl rl_core::Agent for DqnAgent {
    type Exported = DqnPolicy;
    fn act(&mut self, obs: &[f32], _: &(), mode: ActMode) -> Result<Vec<f32>> {
        let i = match mode {
            ActMode::Random => self.dqn.random_action(),
            ActMode::Explore => self.dqn.explore_action(obs)?,
            ActMode::Greedy => self.dqn.greedy_action(obs)?,
        };
        Ok(vec![self.levels[i]])
    }
    fn record(&mut self, t: &Transition<'_>) -> Result<()> {
        let action = t.action.first().copied().unwrap_or(f32::NAN);
        check_finite("action", &[action])?;
        self.dqn.store(&crate::Transition {
            obs: t.obs,
            action: nearest(&self.levels, action),
            reward: f64::from(t.reward),
            next_obs: t.next_obs,
            terminal: t.terminated,
        })
    }
    fn update(&mut self) -> Result<UpdateStats> {
        let loss = self.dqn.update()?;
        Ok(UpdateStats {
            loss,
            index: self.dqn.updates() - 1,
            ..UpdateStats::default()
        })
    }
    fn updates_done(&self) -> u64 {
        self.dqn.updates()
    }
    fn export_policy(&self) -> Result<DqnPolicy> {
        let online = self.dqn.q_network();
        // Fresh weights drawn from a throwaway generator, then overwritten by the copy.
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        let hidden = &self.dqn.config().params().hidden;
        let q = Mlp::new(online.in_dim(), hidden, online.out_dim(), &mut rng)?;
        q.copy_from(online)?;
        Ok(DqnPolicy {
            q,
            levels: self.levels.clone(),
        })
    }
}

impl rl_core::Policy for DqnPolicy {
    type Memory = ();
    type Error = DrlError;
    fn obs_dim(&self) -> usize {
        self.q.in_dim()
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn new_memory(&self) {}
    fn remember(&self, _: &mut (), _: &[f32], _: &[f32]) -> Result<()> {
        Ok(())
    }
    fn act_batch(&mut self, obs: &[&[f32]], _: &[&()]) -> Result<Vec<Vec<f32>>> {
        greedy(&self.q, &self.levels, obs)
    }
}

#[cfg(test)]
mod tests {
    use rl_core::{Env, EnvSpec, RlError, Step, Trainer, TrainerParams};

    use super::*;
    use crate::DqnParams;

    /// Two steps; the first observation says which level pays (`o = +-1`: play +1 or -1).
    struct Sign {
        spec: EnvSpec,
        o: f32,
        t: usize,
    }

    impl Env for Sign {
        type Info = ();
        type Error = RlError;
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn reset(&mut self, seed: u64) -> std::result::Result<Vec<f32>, RlError> {
            self.o = if seed.is_multiple_of(2) { 1.0 } else { -1.0 };
            self.t = 0;
            Ok(vec![self.o])
        }
        fn step(&mut self, a: &[f64]) -> std::result::Result<Step, RlError> {
            self.t += 1;
            Ok(Step {
                observation: vec![self.o],
                reward: if (a[0] as f32 - self.o).abs() < 0.5 {
                    1.0
                } else {
                    0.0
                },
                terminated: self.t == 2,
                truncated: false,
                info: (),
            })
        }
    }

    fn sign() -> Sign {
        Sign {
            spec: EnvSpec {
                obs_dim: 1,
                act_dim: 1,
                action_low: vec![-1.0],
                action_high: vec![1.0],
                horizon: 2,
            },
            o: 0.0,
            t: 0,
        }
    }

    #[test]
    fn the_one_loop_trains_it_and_the_evaluation_scores_it() {
        let config = DqnParams {
            hidden: vec![16],
            lr: 1e-2,
            batch_size: 16,
            eps_decay_steps: 200,
            ..DqnParams::default()
        }
        .check()
        .unwrap();
        let agent = DqnAgent::new(config, 1, DqnAgent::linspace(-1.0, 1.0, 3), 4).unwrap();
        let schedule = TrainerParams {
            trajectories: 300,
            epoch_trajectories: 100,
            start_steps: 50,
            update_after: 50,
            update_every: 1,
            ..TrainerParams::default()
        };
        let mut trainer = Trainer::new(sign(), agent, schedule.check().unwrap(), 1).unwrap();
        trainer.run(usize::MAX, &mut []).unwrap();
        let mut policy = rl_core::Agent::export_policy(trainer.agent()).unwrap();
        let out = rl_core::run_episodes(&mut policy, || Ok(sign()), 20, 3, 20).unwrap();
        // Random levels would earn 2/3 per episode; the right one every step earns 2.
        assert!(out.iter().all(|o| o.return_ == 2.0), "{out:?}");
    }

    #[test]
    fn levels_and_recorded_actions_are_checked() {
        let config = DqnParams::default().check().unwrap();
        assert!(DqnAgent::new(config.clone(), 1, vec![], 0).is_err());
        assert!(DqnAgent::new(config.clone(), 1, vec![0.0, f32::NAN], 0).is_err());
        assert_eq!(DqnAgent::linspace(0.0, 1.0, 3), vec![0.0, 0.5, 1.0]);
        assert_eq!(nearest(&[0.0, 0.5, 1.0], 0.7), 1);
        let mut a = DqnAgent::new(config, 1, vec![0.0, 1.0], 0).unwrap();
        let t = Transition {
            obs: &[0.0],
            action: &[f32::NAN],
            reward: 0.0,
            next_obs: &[0.0],
            terminated: true,
            truncated: false,
        };
        assert!(rl_core::Agent::record(&mut a, &t).is_err());
    }
}
