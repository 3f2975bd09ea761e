//! The causal linear law and its [`rl_core::Policy`] implementation.

use rl_core::EnvSpec;
use serde::{Deserialize, Serialize};

use crate::{LinearPgError, Result};

/// A causal linear feedback law on the observation history,
///
/// ```text
/// a_t = clip(W_t phi_t, low, high),   phi_t = (1, o_{t-w+1} - mu_{t-w+1}, ..., o_t - mu_t),
/// ```
///
/// with `o_0` the observation after `reset`, `o_t` the one before action `t`, `w =
/// min(t + 1, memory)` the most recent observations (all of them when `memory` is
/// `None`), one matrix `W_t` (`act_dim` rows, `1 + obs_dim w` columns, row-major) per
/// step, and a centre `mu_s` per observation index (0 until training centres the
/// observations; [`LinearPolicy::centres`]). All-zero weights play the
/// action 0 at every step (or its clip into the bounds): on an environment that adds its
/// actions to a reference sequence, that sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
// Deserialising goes through the same checks as building, so a law read from a file is
// always consistent.
#[serde(try_from = "LinearPolicyFields")]
pub struct LinearPolicy {
    obs_dim: usize,
    act_dim: usize,
    memory: Option<usize>,
    low: Vec<f64>,
    high: Vec<f64>,
    weights: Vec<Vec<f64>>,
    centres: Vec<f64>,
}

impl LinearPolicy {
    /// The all-zero law for an environment of this `spec`, one matrix per step of its
    /// horizon, reading the last `memory` observations (`None`: all).
    ///
    /// Fails with [`LinearPgError::InvalidConfig`] for a spec with no observation, no
    /// action, no horizon or bounds of the wrong length, non-finite or crossed.
    pub fn zeros(spec: &EnvSpec, memory: Option<usize>) -> Result<Self> {
        if spec.obs_dim == 0 {
            return Err(LinearPgError::invalid("obs_dim", "must be > 0"));
        }
        if spec.act_dim == 0 {
            return Err(LinearPgError::invalid("act_dim", "must be > 0"));
        }
        if spec.horizon == 0 {
            return Err(LinearPgError::invalid("horizon", "must be > 0"));
        }
        for (field, b) in [
            ("action_low", &spec.action_low),
            ("action_high", &spec.action_high),
        ] {
            if b.len() != spec.act_dim {
                return Err(LinearPgError::invalid(
                    field,
                    format!("{} bounds for {} action components", b.len(), spec.act_dim),
                ));
            }
        }
        if let Some(i) = (0..spec.act_dim).find(|&i| {
            let (l, h) = (spec.action_low[i], spec.action_high[i]);
            !(l.is_finite() && h.is_finite() && l <= h)
        }) {
            return Err(LinearPgError::invalid(
                "action_low",
                format!(
                    "component {i}: [{}, {}] is not a finite interval",
                    spec.action_low[i], spec.action_high[i]
                ),
            ));
        }
        let mut law = Self {
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            memory,
            low: spec.action_low.clone(),
            high: spec.action_high.clone(),
            weights: Vec::with_capacity(spec.horizon),
            centres: vec![0.0; spec.horizon * spec.obs_dim],
        };
        law.weights = (0..spec.horizon)
            .map(|t| vec![0.0; law.act_dim * law.n_features(t)])
            .collect();
        Ok(law)
    }

    /// Observation length `obs_dim`.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action length `act_dim`.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Number of steps `T` the law has a matrix for.
    pub fn horizon(&self) -> usize {
        self.weights.len()
    }

    /// How many recent observations the law reads (`None`: all).
    pub fn memory(&self) -> Option<usize> {
        self.memory
    }

    /// Length of `phi_t`, `1 + obs_dim min(t + 1, memory)`.
    pub fn n_features(&self, t: usize) -> usize {
        let window = self.memory.map_or(t + 1, |m| m.min(t + 1));
        1 + self.obs_dim * window
    }

    /// The matrices `W_t`, row-major, `act_dim n_features(t)` entries for step `t`.
    pub fn weights(&self) -> &[Vec<f64>] {
        &self.weights
    }

    /// Number of weights, `sum_t act_dim n_features(t)`.
    pub fn n_parameters(&self) -> usize {
        self.weights.iter().map(Vec::len).sum()
    }

    /// The centres `mu_s` of the observations, `obs_dim` numbers per observation index
    /// `s = 0..T-1`, flattened.
    pub fn centres(&self) -> &[f64] {
        &self.centres
    }

    /// Writes `phi_t` for the history `o_0, ..., o_t` (flattened, oldest first) into `out`.
    pub(crate) fn features_into(&self, t: usize, history: &[f32], out: &mut Vec<f64>) {
        let n = self.n_features(t);
        let first = history.len() - (n - 1);
        out.clear();
        out.push(1.0);
        out.extend(
            history[first..]
                .iter()
                .zip(&self.centres[first..])
                .map(|(&o, mu)| f64::from(o) - mu),
        );
    }

    /// Moves the centres to `centres` (length as [`LinearPolicy::centres`]') without
    /// changing any action: the offsets absorb `W_t (mu' - mu)`.
    pub(crate) fn recentre(&mut self, centres: &[f64]) {
        let od = self.obs_dim;
        for t in 0..self.weights.len() {
            let n = self.n_features(t);
            let first = (t + 1) * od - (n - 1);
            let moved = &centres[first..first + n - 1];
            let old = &self.centres[first..first + n - 1];
            for row in self.weights[t].chunks_exact_mut(n) {
                row[0] += row[1..]
                    .iter()
                    .zip(moved.iter().zip(old))
                    .map(|(w, (new, old))| w * (new - old))
                    .sum::<f64>();
            }
        }
        self.centres.copy_from_slice(centres);
    }

    /// The unclipped action `W_t phi_t` into `out`.
    pub(crate) fn mean_into(&self, t: usize, features: &[f64], out: &mut [f64]) {
        let w = &self.weights[t];
        let n = features.len();
        for (j, a) in out.iter_mut().enumerate() {
            *a = w[j * n..(j + 1) * n]
                .iter()
                .zip(features)
                .map(|(w, f)| w * f)
                .sum();
        }
    }

    /// Clips `a` into the bounds.
    pub(crate) fn clip(&self, a: &mut [f64]) {
        for ((x, &l), &h) in a.iter_mut().zip(&self.low).zip(&self.high) {
            *x = x.clamp(l, h);
        }
    }

    /// The action at step `t` (from 0) after the observations `history = o_0, ..., o_t`
    /// (flattened, oldest first, `obs_dim (t + 1)` numbers).
    ///
    /// Fails with [`LinearPgError::Mismatch`] for `t >= T` or a history of another
    /// length, and [`LinearPgError::NonFinite`] for a non-finite observation.
    pub fn action(&self, t: usize, history: &[f32]) -> Result<Vec<f64>> {
        if t >= self.horizon() {
            return Err(LinearPgError::Mismatch {
                what: "steps taken (the law's horizon)",
                expected: self.horizon(),
                found: t + 1,
            });
        }
        if history.len() != self.obs_dim * (t + 1) {
            return Err(LinearPgError::Mismatch {
                what: "the observation history",
                expected: self.obs_dim * (t + 1),
                found: history.len(),
            });
        }
        if let Some((index, &value)) = history.iter().enumerate().find(|(_, o)| !o.is_finite()) {
            return Err(LinearPgError::NonFinite {
                what: "observation history",
                index,
                value: f64::from(value),
            });
        }
        let mut phi = Vec::new();
        self.features_into(t, history, &mut phi);
        let mut a = vec![0.0; self.act_dim];
        self.mean_into(t, &phi, &mut a);
        self.clip(&mut a);
        Ok(a)
    }

    /// Adds `step * dir` to the weights (`dir` flattened step by step, as
    /// [`LinearPolicy::weights`]).
    pub(crate) fn add_scaled(&mut self, dir: &[f64], step: f64) {
        let mut rest = dir;
        for w in &mut self.weights {
            let (d, tail) = rest.split_at(w.len());
            for (x, d) in w.iter_mut().zip(d) {
                *x += step * d;
            }
            rest = tail;
        }
    }
}

/// The fields of a serialised [`LinearPolicy`], before their checks.
#[derive(Deserialize)]
struct LinearPolicyFields {
    obs_dim: usize,
    act_dim: usize,
    memory: Option<usize>,
    low: Vec<f64>,
    high: Vec<f64>,
    weights: Vec<Vec<f64>>,
    centres: Vec<f64>,
}

impl TryFrom<LinearPolicyFields> for LinearPolicy {
    type Error = LinearPgError;

    fn try_from(f: LinearPolicyFields) -> Result<Self> {
        let spec = EnvSpec {
            obs_dim: f.obs_dim,
            act_dim: f.act_dim,
            action_low: f.low,
            action_high: f.high,
            horizon: f.weights.len(),
        };
        let mut law = Self::zeros(&spec, f.memory)?;
        for (t, w) in f.weights.iter().enumerate() {
            if w.len() != law.weights[t].len() {
                return Err(LinearPgError::Mismatch {
                    what: "a step's weights",
                    expected: law.weights[t].len(),
                    found: w.len(),
                });
            }
        }
        if f.centres.len() != law.centres.len() {
            return Err(LinearPgError::Mismatch {
                what: "the centres",
                expected: law.centres.len(),
                found: f.centres.len(),
            });
        }
        let values = f.weights.iter().flatten().chain(&f.centres);
        if let Some((index, &value)) = values.enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(LinearPgError::NonFinite {
                what: "weights and centres",
                index,
                value,
            });
        }
        law.weights = f.weights;
        law.centres = f.centres;
        Ok(law)
    }
}

impl rl_core::Policy for LinearPolicy {
    /// The observations before the current one, flattened.
    type Memory = Vec<f32>;
    type Error = LinearPgError;

    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.act_dim
    }

    fn new_memory(&self) -> Self::Memory {
        Vec::new()
    }

    fn remember(&self, memory: &mut Self::Memory, obs: &[f32], _action: &[f32]) -> Result<()> {
        memory.extend_from_slice(obs);
        Ok(())
    }

    fn act_batch(&mut self, obs: &[&[f32]], memories: &[&Self::Memory]) -> Result<Vec<Vec<f32>>> {
        obs.iter()
            .zip(memories)
            .map(|(o, mem)| {
                let mut history = Vec::with_capacity(mem.len() + o.len());
                history.extend_from_slice(mem);
                history.extend_from_slice(o);
                let t = mem.len() / self.obs_dim;
                Ok(self
                    .action(t, &history)?
                    .iter()
                    .map(|&a| a as f32)
                    .collect())
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rl_core::Policy;

    fn spec() -> EnvSpec {
        EnvSpec {
            obs_dim: 2,
            act_dim: 1,
            action_low: vec![-1.0],
            action_high: vec![1.0],
            horizon: 3,
        }
    }

    #[test]
    fn sizes_follow_the_memory_window() {
        let all = LinearPolicy::zeros(&spec(), None).unwrap();
        // 1 + 2 (t + 1) features at t = 0, 1, 2.
        assert_eq!(all.n_parameters(), 3 + 5 + 7);
        let last = LinearPolicy::zeros(&spec(), Some(1)).unwrap();
        assert_eq!(last.n_parameters(), 3 * 3);
        let open = LinearPolicy::zeros(&spec(), Some(0)).unwrap();
        assert_eq!(open.n_parameters(), 3);
    }

    #[test]
    fn acts_linearly_on_the_recent_history_and_clips() {
        let mut law = LinearPolicy::zeros(&spec(), Some(1)).unwrap();
        // W_1 = (0.1, 2, -1): a_1 = 0.1 + 2 o_1[0] - o_1[1].
        let mut dir = vec![0.0; law.n_parameters()];
        dir[3..6].copy_from_slice(&[0.1, 2.0, -1.0]);
        law.add_scaled(&dir, 1.0);
        let a = law.action(1, &[9.0, 9.0, 0.2, 0.3]).unwrap();
        assert!((a[0] - (0.1 + 0.4 - 0.3)).abs() < 1e-7, "{a:?}");
        assert_eq!(law.action(1, &[0.0, 0.0, 1.0, 0.0]).unwrap(), vec![1.0]);
        // The policy seam sees the same: memory o_0, current o_1.
        let acts = law.act_batch(&[&[0.2, 0.3]], &[&vec![9.0, 9.0]]).unwrap();
        assert!((f64::from(acts[0][0]) - 0.2).abs() < 1e-6);
    }

    #[test]
    fn recentring_keeps_every_action() {
        let mut law = LinearPolicy::zeros(&spec(), None).unwrap();
        let dir: Vec<f64> = (0..law.n_parameters())
            .map(|i| 0.1 * i as f64 - 0.4)
            .collect();
        law.add_scaled(&dir, 0.3);
        let history = [0.3_f32, -0.2, 0.5, 0.1, -0.6, 0.9];
        let before: Vec<Vec<f64>> = (0..3)
            .map(|t| law.action(t, &history[..2 * (t + 1)]).unwrap())
            .collect();
        law.recentre(&[0.1, -0.3, 0.2, 0.0, 0.5, -0.1]);
        law.recentre(&[0.2; 6]);
        for t in 0..3 {
            let after = law.action(t, &history[..2 * (t + 1)]).unwrap();
            assert!(
                (after[0] - before[t][0]).abs() < 1e-12,
                "t = {t}: {after:?} {:?}",
                before[t]
            );
        }
        assert_eq!(law.centres(), &[0.2; 6]);
    }

    #[test]
    fn a_law_reads_back_as_written_and_a_bad_one_is_refused() {
        let mut law = LinearPolicy::zeros(&spec(), Some(2)).unwrap();
        let dir: Vec<f64> = (0..law.n_parameters()).map(|i| i as f64 * 0.01).collect();
        law.add_scaled(&dir, 1.0);
        law.recentre(&[0.5; 6]);
        let text = serde_json::to_string(&law).unwrap();
        assert_eq!(serde_json::from_str::<LinearPolicy>(&text).unwrap(), law);
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["weights"][1] = serde_json::json!([1.0]);
        let e = serde_json::from_value::<LinearPolicy>(v)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a step's weights"), "{e}");
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["obs_dim"] = 0.into();
        let e = serde_json::from_value::<LinearPolicy>(v)
            .unwrap_err()
            .to_string();
        assert!(e.contains("obs_dim"), "{e}");
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["centres"] = serde_json::json!([0.0]);
        let e = serde_json::from_value::<LinearPolicy>(v)
            .unwrap_err()
            .to_string();
        assert!(e.contains("centres"), "{e}");
    }

    #[test]
    fn bad_input_is_named() {
        let law = LinearPolicy::zeros(&spec(), None).unwrap();
        assert!(matches!(
            law.action(3, &[0.0; 8]),
            Err(LinearPgError::Mismatch { .. })
        ));
        assert!(matches!(
            law.action(0, &[0.0; 3]),
            Err(LinearPgError::Mismatch { .. })
        ));
        assert!(matches!(
            law.action(0, &[0.0, f32::NAN]),
            Err(LinearPgError::NonFinite { index: 1, .. })
        ));
        let mut s = spec();
        s.action_high = vec![];
        let e = LinearPolicy::zeros(&s, None).unwrap_err();
        assert!(e.to_string().contains("action_high"), "{e}");
        let mut s = spec();
        s.action_low = vec![2.0];
        assert!(
            LinearPolicy::zeros(&s, None)
                .unwrap_err()
                .to_string()
                .contains("action_low")
        );
    }
}
