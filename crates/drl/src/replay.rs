//! A fixed-capacity FIFO experience-replay memory with uniform sampling.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{DrlError, Result, check_finite, check_len, invalid};

/// One stored transition, borrowed.
#[derive(Clone, Copy, Debug)]
pub struct Transition<'a> {
    /// `s_t`.
    pub obs: &'a [f32],
    /// `a_t`.
    pub action: usize,
    /// `r_t`.
    pub reward: f64,
    /// `s_{t+1}`.
    pub next_obs: &'a [f32],
    /// `s_{t+1}` is terminal (no bootstrapping). A time-limit cut is *not* terminal.
    pub terminal: bool,
}

/// A sampled mini-batch, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// `[B * obs_dim]`.
    pub obs: Vec<f32>,
    /// `[B]`.
    pub actions: Vec<usize>,
    /// `[B]`.
    pub rewards: Vec<f32>,
    /// `[B * obs_dim]`.
    pub next_obs: Vec<f32>,
    /// `[B]`, 1 for terminal transitions.
    pub terminal: Vec<f32>,
}

/// Ring buffer of transitions; the oldest is overwritten when full.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    obs_dim: usize,
    n_actions: usize,
    capacity: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<usize>,
    rewards: Vec<f32>,
    terminal: Vec<f32>,
    /// Next slot to write.
    head: usize,
    len: usize,
}

impl ReplayBuffer {
    /// An empty buffer; `obs_dim`, `n_actions` and `capacity` must be `>= 1`.
    pub fn new(obs_dim: usize, n_actions: usize, capacity: usize) -> Result<Self> {
        for (field, v) in [
            ("obs_dim", obs_dim),
            ("n_actions", n_actions),
            ("buffer_capacity", capacity),
        ] {
            if v == 0 {
                return Err(invalid(field, v, ">= 1"));
            }
        }
        Ok(Self {
            obs_dim,
            n_actions,
            capacity,
            obs: Vec::new(),
            next_obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            terminal: Vec::new(),
            head: 0,
            len: 0,
        })
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Maximum number of transitions kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Stores a transition (checked: lengths, finiteness, action range).
    pub fn push(&mut self, t: &Transition<'_>) -> Result<()> {
        check_len("observation", self.obs_dim, t.obs.len())?;
        check_len("next observation", self.obs_dim, t.next_obs.len())?;
        check_finite("observation", t.obs)?;
        check_finite("next observation", t.next_obs)?;
        // Stored as f32: a finite f64 beyond f32's range (1e39) would become infinite.
        if !(t.reward as f32).is_finite() {
            return Err(DrlError::NonFinite {
                what: "reward (as f32)",
                index: 0,
            });
        }
        if t.action >= self.n_actions {
            return Err(DrlError::InvalidAction {
                action: t.action,
                n_actions: self.n_actions,
            });
        }
        let d = self.obs_dim;
        let term = if t.terminal { 1.0 } else { 0.0 };
        if self.len < self.capacity {
            self.obs.extend_from_slice(t.obs);
            self.next_obs.extend_from_slice(t.next_obs);
            self.actions.push(t.action);
            self.rewards.push(t.reward as f32);
            self.terminal.push(term);
            self.len += 1;
        } else {
            let i = self.head;
            self.obs[i * d..(i + 1) * d].copy_from_slice(t.obs);
            self.next_obs[i * d..(i + 1) * d].copy_from_slice(t.next_obs);
            self.actions[i] = t.action;
            self.rewards[i] = t.reward as f32;
            self.terminal[i] = term;
        }
        self.head = (self.head + 1) % self.capacity;
        Ok(())
    }

    /// `batch` transitions drawn uniformly with replacement.
    pub fn sample(&self, batch: usize, rng: &mut ChaCha8Rng) -> Result<Batch> {
        if self.len == 0 {
            return Err(DrlError::DimensionMismatch {
                what: "replay buffer (empty)",
                expected: 1,
                got: 0,
            });
        }
        let d = self.obs_dim;
        let mut out = Batch {
            obs: Vec::with_capacity(batch * d),
            actions: Vec::with_capacity(batch),
            rewards: Vec::with_capacity(batch),
            next_obs: Vec::with_capacity(batch * d),
            terminal: Vec::with_capacity(batch),
        };
        for _ in 0..batch {
            let i = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            out.actions.push(self.actions[i]);
            out.rewards.push(self.rewards[i]);
            out.terminal.push(self.terminal[i]);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::rand_core::SeedableRng;

    fn t(x: f32, a: usize) -> ([f32; 2], usize, [f32; 2]) {
        ([x, 0.0], a, [x + 1.0, 0.0])
    }

    #[test]
    fn fifo_overwrites_the_oldest() {
        let mut b = ReplayBuffer::new(2, 3, 2).unwrap();
        for x in 0..3 {
            let (o, a, n) = t(x as f32, x % 3);
            b.push(&Transition {
                obs: &o,
                action: a,
                reward: x as f64,
                next_obs: &n,
                terminal: x == 2,
            })
            .unwrap();
        }
        assert_eq!(b.len(), 2);
        let batch = b.sample(50, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        // Transition 0 was evicted; 1 and 2 remain, each consistent across fields.
        for k in 0..50 {
            let x = batch.obs[2 * k];
            assert!(x == 1.0 || x == 2.0);
            assert_eq!(batch.next_obs[2 * k], x + 1.0);
            assert_eq!(batch.rewards[k], x);
            assert_eq!(batch.terminal[k], if x == 2.0 { 1.0 } else { 0.0 });
        }
    }

    #[test]
    fn bad_transitions_are_typed_errors() {
        assert!(ReplayBuffer::new(2, 3, 0).is_err());
        let mut b = ReplayBuffer::new(2, 3, 4).unwrap();
        assert!(b.sample(1, &mut ChaCha8Rng::seed_from_u64(0)).is_err());
        let ok = [0.0f32; 2];
        let push = |b: &mut ReplayBuffer, obs: &[f32], action, reward| {
            b.push(&Transition {
                obs,
                action,
                reward,
                next_obs: &ok,
                terminal: false,
            })
        };
        assert!(matches!(
            push(&mut b, &[0.0], 0, 0.0),
            Err(DrlError::DimensionMismatch { .. })
        ));
        assert!(matches!(
            push(&mut b, &[f32::NAN, 0.0], 0, 0.0),
            Err(DrlError::NonFinite { .. })
        ));
        assert!(matches!(
            push(&mut b, &ok, 3, 0.0),
            Err(DrlError::InvalidAction { .. })
        ));
        // 1e39 is a finite f64 but overflows the f32 the buffer stores.
        for reward in [f64::INFINITY, f64::NAN, 1e39] {
            assert!(matches!(
                push(&mut b, &ok, 0, reward),
                Err(DrlError::NonFinite {
                    what: "reward (as f32)",
                    ..
                })
            ));
        }
        assert!(b.is_empty());
    }
}
