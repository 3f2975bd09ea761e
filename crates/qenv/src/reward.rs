//! Reward models: functions of observations only.
//!
//! A reward sees the measurement before and after the action ([`Measurement`]: exactly the
//! numbers shown to the agent, with flags saying which are real) and the target's exact
//! coordinates `o*`; never the true state. Implement [`RewardModel`] to add your own and
//! install it with [`crate::EnvConfig::with_reward`].

use std::fmt;

use crate::observation::Measurement;

/// Everything a reward may look at.
#[derive(Clone, Copy, Debug)]
pub struct RewardInput<'a> {
    /// Measurement of `o_t` (before the action). At the last step of an environment with
    /// [`crate::FinalMeasurement::FullBeforeAndAfter`], a fresh measurement of every
    /// coordinate.
    pub before: &'a Measurement,
    /// Measurement of `o_{t+1}` (after the action).
    pub after: &'a Measurement,
    /// Exact target coordinates `o*` (empty when the task has no target state).
    pub target: &'a [f64],
    /// Steps taken, this one included (`1..=horizon`).
    pub t: usize,
    /// Episode length `2p`.
    pub horizon: usize,
}

/// A reward computed from observations.
pub trait RewardModel: fmt::Debug + Send + Sync {
    /// The reward `r_t` of one transition.
    fn reward(&self, input: &RewardInput<'_>) -> f64;
}

/// State transfer (Section III): `r_t = sigma (|o_t - o*| - |o_{t+1} - o*|)`, the Euclidean
/// distance over the coordinates that are real in both measurements.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateTransferReward {
    /// Scale `sigma > 0` (10 for one qubit, 3.5 for two).
    pub sigma: f64,
}

impl StateTransferReward {
    fn distance(meas: &Measurement, both_real: impl Fn(usize) -> bool, target: &[f64]) -> f64 {
        meas.values
            .iter()
            .zip(target)
            .enumerate()
            .filter(|&(i, _)| both_real(i))
            .map(|(_, (o, t))| (o - t) * (o - t))
            .sum::<f64>()
            .sqrt()
    }
}

impl RewardModel for StateTransferReward {
    fn reward(&self, input: &RewardInput<'_>) -> f64 {
        let both = |i: usize| {
            input.before.real.get(i).copied().unwrap_or(false)
                && input.after.real.get(i).copied().unwrap_or(false)
        };
        self.sigma
            * (Self::distance(input.before, both, input.target)
                - Self::distance(input.after, both, input.target))
    }
}

/// Observed energy (QAOA, Section IV.C): `r_t = sigma (E_obs(t) - E_obs(t+1))` with
/// `E_obs = sum_i w_i o_i` over the real coordinates of each measurement. With the mask of
/// eq. 6-5 that is 9 of the 15 `w_jk <z_j z_k>` at intermediate steps; at the last step
/// both `E_obs(t)` and `E_obs(t+1)` use all 15 ([`crate::FinalMeasurement::FullBeforeAndAfter`],
/// the paper) or only `E_obs(t+1)` does ([`crate::FinalMeasurement::FullAfter`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ObservedEnergyReward {
    /// Scale `sigma > 0` (10 in the paper).
    pub sigma: f64,
    /// One weight per observable (`w_jk` in the order of eq. 6-4).
    pub weights: Vec<f64>,
}

impl ObservedEnergyReward {
    /// `E_obs` of one measurement.
    pub fn observed_energy(&self, meas: &Measurement) -> f64 {
        meas.values
            .iter()
            .zip(&meas.real)
            .zip(&self.weights)
            .filter(|((_, real), _)| **real)
            .map(|((v, _), w)| v * w)
            .sum()
    }
}

impl RewardModel for ObservedEnergyReward {
    fn reward(&self, input: &RewardInput<'_>) -> f64 {
        self.sigma * (self.observed_energy(input.before) - self.observed_energy(input.after))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meas(values: &[f64], real: &[bool]) -> Measurement {
        Measurement {
            values: values.to_vec(),
            real: real.to_vec(),
        }
    }

    #[test]
    fn state_transfer_sign_and_scale() {
        // Hand computation: before at distance 1 from o* = (0, 0), after at distance 0.5.
        let r = StateTransferReward { sigma: 10.0 };
        let before = meas(&[1.0, 0.0], &[true, true]);
        let after = meas(&[0.0, 0.5], &[true, true]);
        let input = RewardInput {
            before: &before,
            after: &after,
            target: &[0.0, 0.0],
            t: 1,
            horizon: 20,
        };
        assert!((r.reward(&input) - 5.0).abs() < 1e-12);
        // Reversed transition: moving away is penalised by the same amount.
        let input = RewardInput {
            before: &after,
            after: &before,
            ..input
        };
        assert!((r.reward(&input) + 5.0).abs() < 1e-12);
    }

    #[test]
    fn state_transfer_ignores_masked_coordinates() {
        let r = StateTransferReward { sigma: 1.0 };
        // Coordinate 1 is noise in both: only coordinate 0 counts (|2| - |1| = 1).
        let before = meas(&[2.0, 0.9], &[true, false]);
        let after = meas(&[1.0, -0.7], &[true, false]);
        let input = RewardInput {
            before: &before,
            after: &after,
            target: &[0.0, 0.0],
            t: 1,
            horizon: 2,
        };
        assert!((r.reward(&input) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn observed_energy_uses_real_terms_only() {
        let r = ObservedEnergyReward {
            sigma: 10.0,
            weights: vec![0.5, 2.0, 1.0],
        };
        let before = meas(&[1.0, 1.0, 1.0], &[true, false, true]);
        let after = meas(&[-1.0, 1.0, 0.0], &[true, false, true]);
        // E(before) = 0.5 + 1 = 1.5, E(after) = -0.5 + 0 = -0.5 -> 10 * 2 = 20.
        assert!((r.observed_energy(&before) - 1.5).abs() < 1e-12);
        let input = RewardInput {
            before: &before,
            after: &after,
            target: &[],
            t: 1,
            horizon: 10,
        };
        assert!((r.reward(&input) - 20.0).abs() < 1e-12);
    }
}
