//! The deep-RL baselines of the paper's Tables 1-2, "Deep Q Learning" and "Policy
//! Gradient" (after Zhang et al., npj Quantum Inf. 5, 85 (2019)): [`drl`]'s DQN and
//! REINFORCE with **full-state** observations and a **discrete set of durations**, on the
//! problem a preset describes.
//!
//! # The environment ([`FullStateEnv`])
//!
//! The preset's control environment (same Hamiltonians, initial and target states, `2p`
//! steps, perturbation `d` drawn afresh per episode) with three changes:
//!
//! * **Observation**: every non-identity Pauli expectation, the whole generalised Bloch
//!   vector of eq. 6 (`<X>, <Y>, <Z>` for 1 qubit; the 15 `<P1 P2>` for 2 qubits, see
//!   [`pauli_labels`]), computed exactly, followed by two clock features: the fraction
//!   `t / 2p` of steps done and `+1` when the next step applies `H0` (odd `t + 1`), `-1`
//!   when it applies `H1`. For a pure state the Bloch vector determines the state up to a
//!   global phase, and the clock makes the problem Markov (the alternation `H0, H1, ...`
//!   and the horizon are part of the state). Length `4^N - 1 + 2`.
//! * **Action**: an index into a fixed, evenly spaced set of durations
//!   ([`duration_grid`]); the default is 21 values `-5, -4.5, ..., 4.5, 5` (step 0.5) over
//!   the paper's bounds `[-5, 5]`. Index `k` applies `a_t = durations[k]`.
//! * **Reward**: the preset's state-transfer reward
//!   `r_t = sigma (|o_t - o*| - |o_{t+1} - o*|)` (qenv's [`qenv::StateTransferReward`],
//!   same `sigma`: 10 for 1 qubit, 3.5 for 2) evaluated on the full Bloch vector `o` (the
//!   clock is not part of it). For pure states `|o - o*|^2 = 2^{N+1} (1 - F)` with
//!   `F = |<psi|psi_f>|^2`, so
//!
//!   ```text
//!   r_t = sigma sqrt(2^{N+1}) (sqrt(1 - F_t) - sqrt(1 - F_{t+1}))
//!   ```
//!
//!   and the undiscounted return telescopes to
//!   `sigma sqrt(2^{N+1}) (sqrt(1 - F_0) - sqrt(1 - F_T))`, a monotone function of the final
//!   fidelity: maximising the return is maximising `F_T`.
//!
//!   Or, with [`RewardProtocol::Zhang2019`], the reward and stopping rule of Zhang et al.'s
//!   multi-qubit scripts, where the paper's DQL and PG rows come from: after step `t`
//!   (0-based), `r_t = 0.95^t * 10 F_{t+1}` while `F_{t+1} < 0.999`, and
//!   `r_t = 0.95^t * 2500` once `F_{t+1} >= 0.999`, which **ends the episode** there; the
//!   fidelity an episode reports is then the one where it stopped.
//!   [`RewardProtocol::Zhang2019SingleQubit`] is their 1-qubit scripts' rule instead:
//!   `r_t = 10 [F_{t+1} > 0.5] + 100 [F_{t+1} > 0.9] + 5000 [F_{t+1} > 0.99]`
//!   (undiscounted; the terms add up), and the episode ends at the first step with
//!   `F_{t+1} > 0.99`.
//!
//! # The protocol ([`run`])
//!
//! Each of `runs` runs trains a fresh agent from its own seed for `episodes` episodes and
//! is scored by the final fidelity `F_T` of its deterministic policy (DQN: greedy in `Q`;
//! REINFORCE: the most likely action). At `d = 0` the environment is deterministic and one
//! episode scores a run; at `d > 0` the score is the mean over `eval_samples` episodes with
//! fresh perturbations, reset with the same seeds as [`crate::eval::evaluate`]
//! (`splitmix64(eval.seed ^ splitmix64(i))`), so the comparison with the other methods uses
//! common random numbers. The report gives the mean, population standard deviation, best
//! and worst over runs (a row of Tables 1-2), beside the do-nothing fidelity (all durations
//! 0) on the same episodes, and Zhang et al.'s score ([`DeepRun::best_recent_fidelity`]:
//! the best final fidelity among the last 10 % of the training episodes, sampled actions
//! included; their scripts take the best of the last 10 of 500). Runs are spread over
//! threads (rayon) but each depends only on its seed.

mod env;
mod protocol;

pub use env::{
    DEFAULT_DURATIONS, FullStateEnv, MAX_DURATIONS, MAX_FULL_STATE_QUBITS, RewardProtocol,
    ZHANG_SINGLE_QUBIT_STEPS, ZHANG_THRESHOLD, duration_grid, full_state_params, pauli_labels,
};
pub use protocol::{
    DeepMethod, DeepOptions, DeepReport, DeepRun, apply_params, default_episodes, dqn_defaults,
    pg_defaults, run,
};

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
