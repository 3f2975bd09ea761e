//! The environment interface: episodic, `f32` observations, a finite set of actions.

use crate::error::{DrlError, Result, check_finite, check_len};

/// What one call of [`DiscreteEnv::step`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct DiscreteStep {
    /// The next observation `s_{t+1}` (length [`DiscreteEnv::obs_dim`]).
    pub observation: Vec<f32>,
    /// The reward `r_t`.
    pub reward: f64,
    /// The episode reached a terminal state: no bootstrapping from `s_{t+1}`.
    pub done: bool,
}

/// An episodic environment with `f32` observations and actions `0..n_actions`.
///
/// Protocol: `reset(seed)` starts an episode and returns `s_0`; `step(a)` may then be
/// called until a step reports `done`. The agents of this crate also cut an episode after
/// their `max_episode_steps` (a time-limit truncation: DQN still bootstraps there).
/// Everything random in an episode should come from `seed`, so the same seed and actions
/// replay the same episode.
pub trait DiscreteEnv {
    /// The environment's own error type; the agents wrap it in [`DrlError::Env`].
    type Error: std::error::Error + Send + Sync + 'static;
    /// Length of every observation.
    fn obs_dim(&self) -> usize;
    /// Number of actions (`>= 1`); actions are `0..n_actions`.
    fn n_actions(&self) -> usize;
    /// Starts an episode and returns its first observation.
    fn reset(&mut self, seed: u64) -> std::result::Result<Vec<f32>, Self::Error>;
    /// Applies action `action` (`< n_actions`).
    fn step(&mut self, action: usize) -> std::result::Result<DiscreteStep, Self::Error>;
}

/// One recorded episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// `s_0, ..., s_T` (one more than the actions).
    pub observations: Vec<Vec<f32>>,
    /// `a_0, ..., a_{T-1}`.
    pub actions: Vec<usize>,
    /// `r_0, ..., r_{T-1}`.
    pub rewards: Vec<f64>,
    /// True when the last step reported `done`; false when cut at the step limit.
    pub done: bool,
}

impl Episode {
    /// Undiscounted return `sum_t r_t`.
    pub fn total_reward(&self) -> f64 {
        self.rewards.iter().sum()
    }
}

/// Checks that an environment's sizes are usable and match the agent's.
pub(crate) fn check_env<E: DiscreteEnv>(env: &E, obs_dim: usize, n_actions: usize) -> Result<()> {
    check_len("environment obs_dim", obs_dim, env.obs_dim())?;
    check_len("environment n_actions", n_actions, env.n_actions())
}

/// `reset`, with the observation checked (length and finiteness).
pub(crate) fn checked_reset<E: DiscreteEnv>(env: &mut E, seed: u64) -> Result<Vec<f32>> {
    let obs = env.reset(seed).map_err(DrlError::env)?;
    check_len("observation", env.obs_dim(), obs.len())?;
    check_finite("observation", &obs)?;
    Ok(obs)
}

/// `step`, with the action range, observation and reward checked.
pub(crate) fn checked_step<E: DiscreteEnv>(env: &mut E, action: usize) -> Result<DiscreteStep> {
    let n_actions = env.n_actions();
    if action >= n_actions {
        return Err(DrlError::InvalidAction { action, n_actions });
    }
    let step = env.step(action).map_err(DrlError::env)?;
    check_len("observation", env.obs_dim(), step.observation.len())?;
    check_finite("observation", &step.observation)?;
    if !step.reward.is_finite() {
        return Err(DrlError::NonFinite {
            what: "reward",
            index: 0,
        });
    }
    Ok(step)
}

/// Runs one episode from `reset(seed)` choosing actions with `policy`, for at most
/// `max_steps` steps (`>= 1`). Observations, actions and rewards are checked as the agents
/// check them.
pub fn rollout<E, P>(env: &mut E, seed: u64, max_steps: usize, mut policy: P) -> Result<Episode>
where
    E: DiscreteEnv,
    P: FnMut(&[f32]) -> Result<usize>,
{
    if max_steps == 0 {
        return Err(crate::error::invalid("max_steps", 0, ">= 1"));
    }
    let mut obs = checked_reset(env, seed)?;
    let mut ep = Episode {
        observations: Vec::new(),
        actions: Vec::new(),
        rewards: Vec::new(),
        done: false,
    };
    for _ in 0..max_steps {
        let a = policy(&obs)?;
        let step = checked_step(env, a)?;
        ep.observations
            .push(std::mem::replace(&mut obs, step.observation));
        ep.actions.push(a);
        ep.rewards.push(step.reward);
        if step.done {
            ep.done = true;
            break;
        }
    }
    ep.observations.push(obs);
    Ok(ep)
}

/// Index of the largest value (the first of equal ones); `None` for an empty slice or NaN.
pub(crate) fn argmax(values: &[f32]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, &v) in values.iter().enumerate() {
        if v.is_nan() {
            return None;
        }
        match best {
            Some((_, b)) if v <= b => {}
            _ => best = Some((i, v)),
        }
    }
    best.map(|(i, _)| i)
}

#[cfg(test)]
pub(crate) mod toy {
    //! Tiny environments with known optimal policies, for the agents' tests.

    use super::*;

    /// Error type of the toy environments.
    #[derive(Debug, thiserror::Error)]
    #[error("toy environment: {0}")]
    pub struct ToyError(pub &'static str);

    /// A corridor of `n` cells, start at 0, one-hot observation plus the time fraction.
    /// Action 1 moves right, action 0 left (walls at the ends). Reaching cell `n - 1`
    /// ends the episode with reward 1; each other step costs 0.01; at most `horizon` steps.
    /// Optimal return: `1 - 0.01 (n - 2)`.
    pub struct Chain {
        pub n: usize,
        pub horizon: usize,
        pub pos: usize,
        pub t: usize,
    }

    impl Chain {
        pub fn new(n: usize, horizon: usize) -> Self {
            Self {
                n,
                horizon,
                pos: 0,
                t: 0,
            }
        }
        fn obs(&self) -> Vec<f32> {
            let mut o = vec![0.0; self.n + 1];
            o[self.pos] = 1.0;
            o[self.n] = self.t as f32 / self.horizon as f32;
            o
        }
    }

    impl DiscreteEnv for Chain {
        type Error = ToyError;
        fn obs_dim(&self) -> usize {
            self.n + 1
        }
        fn n_actions(&self) -> usize {
            2
        }
        fn reset(&mut self, _seed: u64) -> std::result::Result<Vec<f32>, ToyError> {
            self.pos = 0;
            self.t = 0;
            Ok(self.obs())
        }
        fn step(&mut self, action: usize) -> std::result::Result<DiscreteStep, ToyError> {
            if self.t >= self.horizon {
                return Err(ToyError("episode over"));
            }
            self.t += 1;
            if action == 1 {
                self.pos = (self.pos + 1).min(self.n - 1);
            } else {
                self.pos = self.pos.saturating_sub(1);
            }
            let goal = self.pos == self.n - 1;
            Ok(DiscreteStep {
                observation: self.obs(),
                reward: if goal { 1.0 } else { -0.01 },
                done: goal || self.t >= self.horizon,
            })
        }
    }

    /// A contextual bandit: the observation is a one-hot context `c in 0..k` drawn from the
    /// seed; action `a` pays 1 if `a == (c + 1) % k`, else 0; one step per episode.
    pub struct Contextual {
        pub k: usize,
        pub context: usize,
    }

    impl DiscreteEnv for Contextual {
        type Error = ToyError;
        fn obs_dim(&self) -> usize {
            self.k
        }
        fn n_actions(&self) -> usize {
            self.k
        }
        fn reset(&mut self, seed: u64) -> std::result::Result<Vec<f32>, ToyError> {
            self.context = (seed % self.k as u64) as usize;
            let mut o = vec![0.0; self.k];
            o[self.context] = 1.0;
            Ok(o)
        }
        fn step(&mut self, action: usize) -> std::result::Result<DiscreteStep, ToyError> {
            Ok(DiscreteStep {
                observation: vec![0.0; self.k],
                reward: if action == (self.context + 1) % self.k {
                    1.0
                } else {
                    0.0
                },
                done: true,
            })
        }
    }

    /// Reports observations of the wrong length, NaN rewards or errors, on demand.
    pub struct Broken {
        pub mode: u8,
    }

    impl DiscreteEnv for Broken {
        type Error = ToyError;
        fn obs_dim(&self) -> usize {
            2
        }
        fn n_actions(&self) -> usize {
            2
        }
        fn reset(&mut self, _seed: u64) -> std::result::Result<Vec<f32>, ToyError> {
            match self.mode {
                0 => Ok(vec![0.0; 3]),
                1 => Err(ToyError("cannot reset")),
                _ => Ok(vec![0.0; 2]),
            }
        }
        fn step(&mut self, _action: usize) -> std::result::Result<DiscreteStep, ToyError> {
            Ok(DiscreteStep {
                observation: vec![0.0; 2],
                reward: if self.mode == 2 { f64::NAN } else { 0.0 },
                done: false,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::toy::*;
    use super::*;

    #[test]
    fn rollout_records_a_whole_episode() {
        let mut env = Chain::new(4, 10);
        let ep = rollout(&mut env, 0, 100, |_| Ok(1)).unwrap();
        assert_eq!(ep.actions, vec![1, 1, 1]);
        assert_eq!(ep.observations.len(), 4);
        assert!(ep.done);
        assert!((ep.total_reward() - 0.98).abs() < 1e-12);
        // Cut at the step limit: not done.
        let ep = rollout(&mut env, 0, 2, |_| Ok(0)).unwrap();
        assert_eq!(ep.actions.len(), 2);
        assert!(!ep.done);
    }

    #[test]
    fn rollout_rejects_bad_environments_and_actions() {
        let mut env = Chain::new(4, 10);
        assert!(matches!(
            rollout(&mut env, 0, 10, |_| Ok(2)),
            Err(DrlError::InvalidAction {
                action: 2,
                n_actions: 2
            })
        ));
        assert!(matches!(
            rollout(&mut env, 0, 0, |_| Ok(0)),
            Err(DrlError::InvalidParameter { .. })
        ));
        let e = rollout(&mut Broken { mode: 0 }, 0, 5, |_| Ok(0)).unwrap_err();
        assert!(matches!(
            e,
            DrlError::DimensionMismatch {
                what: "observation",
                ..
            }
        ));
        let e = rollout(&mut Broken { mode: 1 }, 0, 5, |_| Ok(0)).unwrap_err();
        assert!(e.to_string().contains("cannot reset"), "{e}");
        let e = rollout(&mut Broken { mode: 2 }, 0, 5, |_| Ok(0)).unwrap_err();
        assert!(matches!(e, DrlError::NonFinite { what: "reward", .. }));
    }

    #[test]
    fn argmax_takes_the_first_maximum() {
        assert_eq!(argmax(&[0.0, 2.0, 2.0, 1.0]), Some(1));
        assert_eq!(argmax(&[]), None);
        assert_eq!(argmax(&[0.0, f32::NAN]), None);
    }
}
