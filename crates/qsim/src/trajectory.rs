//! Quantum trajectories: the Monte Carlo wave-function unravelling (Dalibard, Castin and
//! Molmer, PRL 68, 580, 1992) of the same T1/T2 Lindblad model as [`crate::LindbladPropagator`].
//!
//! The master equation `d rho/dt = -i[H, rho] + sum_j (L_j rho L_j^dag - {L_j^dag L_j,
//! rho}/2)` with amplitude damping `L = sqrt(gamma_1) sigma^-_q` and pure dephasing `L =
//! sqrt(gamma_phi / 2) Z_q` on every qubit `q` (`gamma_phi = 1/T2 - 1/(2 T1)`) is the mean
//! over pure-state trajectories, each of which
//!
//! - evolves under the effective non-Hermitian Hamiltonian `H_eff = s H - (i/2) D`, `D =
//!   sum_j L_j^dag L_j = sum_q gamma_1,q |1><1|_q + sum_q gamma_phi,q / 2` (diagonal), for a
//!   step of duration `a` with `s = sign(a)`, for the time `|a|` (the environment's
//!   convention for negative durations, as for density matrices);
//! - jumps when the squared norm of its unnormalised state has decayed to a uniform
//!   random `r` (the waiting-time method: `-ln ||psi~(t)||^2` is compared with an
//!   exponential budget `-ln r` carried across steps), applying `L_j` with probability
//!   proportional to `||L_j psi~||^2`, then renormalising and drawing a new budget.
//!
//! Between jumps the evolution is exact: `exp(-i t H_eff) = V exp(-i t Lambda) V^-1` from
//! one non-Hermitian eigendecomposition per control and sign, and the jump time is found by
//! safeguarded Newton iteration to a relative `1e-13`. Where the eigenvectors are ill-conditioned
//! (near an exceptional point), a Taylor series with steps of norm at most 1/2 and
//! [`crate::lindblad`]'s 18 terms replaces it (error below `1e-15` per substep).
//!
//! A trajectory's expectations are samples whose mean over trajectories is the density
//! matrix's; a finite-shot measurement of one trajectory is an exact shot of the open
//! system. Cost per trajectory and step is `O(4^N)` (a dense matrix-vector product), against
//! the density matrix's `O(16^N)` Liouvillian, so problems of 6 to 12 qubits can be studied
//! with decoherence.

use rand::Rng;

use crate::C64;
use crate::decoherence::Decoherence;
use crate::hamiltonian::Hamiltonian;
use crate::lindblad::TAYLOR_TERMS;
use crate::liouvillian::{complex_eigen, mat_norm1_c};
use crate::state::StateVector;
use crate::{QsimError, Result};
use faer::Mat;

/// The largest qubit count for trajectories: the effective Hamiltonian is a dense
/// `2^N x 2^N` matrix (256 MiB at 12 qubits) decomposed once per control and sign.
pub const MAX_TRAJECTORY_QUBITS: usize = 12;

/// The decay (relative to `1 + budget`) or bracket width (relative to the step) at which
/// a jump time is taken as found.
const JUMP_TOLERANCE: f64 = 1e-13;

/// At most this many evaluations per jump time (Newton converges in a few; bisection alone
/// would reach `2^-60` of the step).
const MAX_JUMP_ITERATIONS: usize = 60;

/// `exp(-i t M) x` for one non-Hermitian `M`.
#[derive(Clone, Debug)]
enum Evolution {
    /// `M = V diag(lambda) V^-1`.
    Eigen {
        lambda: Vec<C64>,
        /// `V`, column-major.
        v: Vec<C64>,
        /// `V^-1`, column-major.
        v_inv: Vec<C64>,
    },
    /// Taylor series of `M` (column-major) with substeps of `||t M||_1 <= 1/2`.
    Taylor { m: Vec<C64>, norm1: f64 },
}

/// `out = A x` for a column-major square `A`.
fn matvec(a: &[C64], x: &[C64], out: &mut [C64]) {
    out.fill(C64::new(0.0, 0.0));
    let n = x.len();
    for (col, &xj) in a.chunks_exact(n).zip(x) {
        if xj != C64::new(0.0, 0.0) {
            for (o, &v) in out.iter_mut().zip(col) {
                *o += v * xj;
            }
        }
    }
}

impl Evolution {
    /// From the column-major matrix `m` (`n x n`).
    fn new(m: Vec<C64>, n: usize) -> Self {
        Self::eigen(&m, n).unwrap_or_else(|| {
            let norm1 = mat_norm1_c(faer::MatRef::from_column_major_slice(&m, n, n));
            Self::Taylor { m, norm1 }
        })
    }

    fn eigen(m: &[C64], n: usize) -> Option<Self> {
        let (lambda, u, u_inv, _) = complex_eigen(faer::MatRef::from_column_major_slice(m, n, n))?;
        let col_major =
            |a: &Mat<C64>| -> Vec<C64> { (0..n).flat_map(|j| a.col(j).iter().copied()).collect() };
        Some(Self::Eigen {
            lambda,
            v: col_major(&u),
            v_inv: col_major(&u_inv),
        })
    }

    /// What [`Evolution::evolve`] starts from for the state `x`: its coordinates `V^-1 x`
    /// in the eigenbasis, or `x` itself for the Taylor series.
    fn prepare(&self, x: &[C64], prepared: &mut [C64]) {
        match self {
            Self::Eigen { v_inv, .. } => matvec(v_inv, x, prepared),
            Self::Taylor { .. } => prepared.copy_from_slice(x),
        }
    }

    /// `out = exp(-i t M) x` for `t >= 0` from `prepared` ([`Evolution::prepare`] of `x`);
    /// `work` has the length of `x`.
    fn evolve(&self, t: f64, prepared: &[C64], out: &mut [C64], work: &mut [C64]) {
        match self {
            Self::Eigen { lambda, v, .. } => {
                for ((w, &c), &l) in work.iter_mut().zip(prepared).zip(lambda) {
                    *w = c * (C64::new(0.0, -t) * l).exp();
                }
                matvec(v, work, out);
            }
            Self::Taylor { .. } => self.apply(t, prepared, out, work),
        }
    }

    /// `out = exp(-i t M) x` for `t >= 0`; `work` has the length of `x`.
    fn apply(&self, t: f64, x: &[C64], out: &mut [C64], work: &mut [C64]) {
        match self {
            Self::Eigen { .. } => {
                let mut prepared = vec![C64::new(0.0, 0.0); x.len()];
                self.prepare(x, &mut prepared);
                self.evolve(t, &prepared, out, work);
            }
            Self::Taylor { m, norm1 } => {
                let substeps = ((t * norm1 / 0.5).ceil() as usize).max(1);
                let h = t / substeps as f64;
                out.copy_from_slice(x);
                let mut term = vec![C64::new(0.0, 0.0); x.len()];
                for _ in 0..substeps {
                    // out <- sum_k (-i h M)^k / k! out
                    term.copy_from_slice(out);
                    for k in 1..=TAYLOR_TERMS {
                        matvec(m, &term, work);
                        let f = C64::new(0.0, -h / k as f64);
                        for (tv, w) in term.iter_mut().zip(work.iter()) {
                            *tv = w * f;
                        }
                        for (o, tv) in out.iter_mut().zip(&term) {
                            *o += tv;
                        }
                    }
                }
            }
        }
    }
}

/// One Lindblad operator of the model.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Jump {
    /// `sqrt(rate) sigma^-` on a qubit (0-based, qubit 1 first).
    Lower { qubit: usize, rate: f64 },
    /// `sqrt(rate / 2) Z` on a qubit.
    Dephase { qubit: usize, rate: f64 },
}

/// The state of one quantum trajectory: its normalised state, the exponential budget of
/// norm decay left before its next jump, and the jumps so far.
#[derive(Clone, Debug)]
pub struct Trajectory {
    state: StateVector,
    budget: f64,
    jumps: u64,
    /// Three vectors of the state's length for a step's work (kept, so that a step
    /// allocates nothing).
    scratch: Vec<C64>,
}

/// An exponential `-ln(1 - u)`, `u ~ U[0, 1)`: finite and `>= 0`.
fn exponential<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    -(1.0 - rng.random::<f64>()).ln()
}

impl Trajectory {
    /// A trajectory starting in `state`, with its first budget drawn from `rng`.
    pub fn new<R: Rng + ?Sized>(state: StateVector, rng: &mut R) -> Self {
        let scratch = vec![C64::new(0.0, 0.0); 3 * state.dim()];
        Self {
            state,
            budget: exponential(rng),
            jumps: 0,
            scratch,
        }
    }

    /// The trajectory's (normalised) state.
    pub fn state(&self) -> &StateVector {
        &self.state
    }

    /// Quantum jumps so far.
    pub fn jumps(&self) -> u64 {
        self.jumps
    }

    /// Restarts in `state` with a fresh budget from `rng` (no new allocation).
    pub fn reset<R: Rng + ?Sized>(&mut self, state: &StateVector, rng: &mut R) -> Result<()> {
        self.state.copy_from(state)?;
        self.budget = exponential(rng);
        self.jumps = 0;
        Ok(())
    }
}

/// The steps of one Hamiltonian with T1/T2 decoherence on quantum trajectories: for each
/// sign of the duration, the exact evolution under `H_eff` between jumps, and the jump
/// operators.
///
/// ```
/// use qsim::{CoherenceTimes, Decoherence, Hamiltonian, PauliSum, StateVector, Trajectory,
///            TrajectoryPropagator};
/// use rand::SeedableRng;
/// // T1 decay of |1> under H = Z/2: P(1) after t is exp(-t / T1) on average.
/// let h = Hamiltonian::pauli_sum(PauliSum::parse("0.5 Z", 1)?);
/// let dec = Decoherence::uniform(1, CoherenceTimes { t1: Some(2.0), t2: None })?;
/// let prop = TrajectoryPropagator::new(&h, &dec)?;
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
/// let n = 2000;
/// let mut excited = 0.0;
/// for _ in 0..n {
///     let mut traj = Trajectory::new(StateVector::from_label("1")?, &mut rng);
///     prop.apply(1.0, &mut traj, &mut rng)?;
///     excited += traj.state().probabilities()[1] / n as f64;
/// }
/// assert!((excited - (-0.5f64).exp()).abs() < 0.05);
/// # Ok::<(), qsim::QsimError>(())
/// ```
#[derive(Clone, Debug)]
pub struct TrajectoryPropagator {
    n_qubits: usize,
    forward: Evolution,
    /// Built at the first negative duration (many problems have none).
    backward: std::sync::OnceLock<Evolution>,
    /// `H` (column-major) and the diagonal `D`, for the backward evolution.
    h: Vec<C64>,
    d: Vec<f64>,
    jumps: Vec<Jump>,
}

/// `s H - (i/2) D` for a column-major `H` and a diagonal `D`.
fn effective(h: &[C64], d: &[f64], sign: f64) -> Evolution {
    let dim = d.len();
    let mut m: Vec<C64> = h.iter().map(|z| z * sign).collect();
    for (i, di) in d.iter().enumerate() {
        m[i * dim + i] += C64::new(0.0, -0.5 * di);
    }
    Evolution::new(m, dim)
}

impl TrajectoryPropagator {
    /// The propagator of `h` under `decoherence` (at most [`MAX_TRAJECTORY_QUBITS`]
    /// qubits).
    ///
    /// # Errors
    /// [`QsimError::TooManyQubits`]; [`QsimError::DimensionMismatch`] when the decoherence
    /// is for another qubit count; the dense matrix's errors.
    pub fn new(h: &Hamiltonian, decoherence: &Decoherence) -> Result<Self> {
        let n = h.n_qubits();
        if n > MAX_TRAJECTORY_QUBITS {
            return Err(QsimError::TooManyQubits {
                requested: n,
                max: MAX_TRAJECTORY_QUBITS,
            });
        }
        if decoherence.n_qubits() != n {
            return Err(QsimError::DimensionMismatch {
                expected: n,
                found: decoherence.n_qubits(),
            });
        }
        let dim = 1usize << n;
        let mut jumps = Vec::new();
        let mut d = vec![0.0; dim];
        for (q, r) in decoherence.all_rates().iter().enumerate() {
            let bit = 1usize << (n - 1 - q);
            if r.gamma_1 > 0.0 {
                jumps.push(Jump::Lower {
                    qubit: q,
                    rate: r.gamma_1,
                });
                for (i, di) in d.iter_mut().enumerate() {
                    if i & bit != 0 {
                        *di += r.gamma_1;
                    }
                }
            }
            if r.gamma_phi > 0.0 {
                jumps.push(Jump::Dephase {
                    qubit: q,
                    rate: r.gamma_phi,
                });
                d.iter_mut().for_each(|di| *di += r.gamma_phi / 2.0);
            }
        }
        let hm = h.to_dense()?.as_matrix().col_major();
        Ok(Self {
            n_qubits: n,
            forward: effective(&hm, &d, 1.0),
            backward: std::sync::OnceLock::new(),
            h: hm,
            d,
            jumps,
        })
    }

    /// Number of qubits.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// Whether the evolution between jumps of each sign uses the eigendecomposition
    /// (`true`) or the Taylor fallback.
    pub fn is_exact(&self) -> (bool, bool) {
        let exact = |e: &Evolution| matches!(e, Evolution::Eigen { .. });
        (exact(&self.forward), exact(self.backward()))
    }

    fn backward(&self) -> &Evolution {
        self.backward
            .get_or_init(|| effective(&self.h, &self.d, -1.0))
    }

    /// Applies a step of duration `a` (evolution under `sign(a) H` for `|a|`, dissipation
    /// forward in time) to `trajectory`, drawing its jumps from `rng`.
    ///
    /// # Errors
    /// [`QsimError::DimensionMismatch`] for a trajectory of another size;
    /// [`QsimError::NonFinite`] for a non-finite duration.
    pub fn apply<R: Rng + ?Sized>(
        &self,
        a: f64,
        trajectory: &mut Trajectory,
        rng: &mut R,
    ) -> Result<()> {
        if !a.is_finite() {
            return Err(QsimError::NonFinite { what: "duration" });
        }
        let dim = 1usize << self.n_qubits;
        if trajectory.state.dim() != dim {
            return Err(QsimError::DimensionMismatch {
                expected: dim,
                found: trajectory.state.dim(),
            });
        }
        let evolution = if a >= 0.0 {
            &self.forward
        } else {
            self.backward()
        };
        trajectory.scratch.resize(3 * dim, C64::new(0.0, 0.0));
        let (prepared, rest) = trajectory.scratch.split_at_mut(dim);
        let (out, work) = rest.split_at_mut(dim);
        out.copy_from_slice(trajectory.state.amplitudes());
        let mut remaining = a.abs();
        let decay = |y: &[C64]| -y.iter().map(|z| z.norm_sqr()).sum::<f64>().ln();
        // d/dt of the decay: <psi|D|psi> / <psi|psi>.
        let rate = |y: &[C64]| {
            let (num, den) = y.iter().zip(&self.d).fold((0.0, 0.0), |(n, d), (z, di)| {
                (n + di * z.norm_sqr(), d + z.norm_sqr())
            });
            num / den
        };
        loop {
            evolution.prepare(out, prepared);
            evolution.evolve(remaining, prepared, out, work);
            let total = decay(out);
            if !total.is_finite() {
                return Err(QsimError::NonFinite { what: "trajectory" });
            }
            if total < trajectory.budget {
                trajectory.budget -= total;
                break;
            }
            // A jump within the remaining time: the decay -ln ||psi~(t)||^2 is
            // non-decreasing in t (its derivative is <psi|D|psi>/<psi|psi> >= 0). Newton's
            // method on it, kept inside a bracket that bisection shrinks when a Newton step
            // would leave it.
            let budget = trajectory.budget;
            let (mut lo, mut hi) = (0.0, remaining);
            let mut t = remaining * (budget / total).clamp(0.0, 1.0);
            for _ in 0..MAX_JUMP_ITERATIONS {
                evolution.evolve(t, prepared, out, work);
                let f = decay(out) - budget;
                if f < 0.0 {
                    lo = t;
                } else {
                    hi = t;
                }
                if f.abs() <= JUMP_TOLERANCE * (1.0 + budget)
                    || hi - lo <= JUMP_TOLERANCE * remaining
                {
                    break;
                }
                let slope = rate(out);
                let newton = t - f / slope;
                t = if slope > 0.0 && newton > lo && newton < hi {
                    newton
                } else {
                    0.5 * (lo + hi)
                };
            }
            self.jump(out, rng);
            trajectory.jumps += 1;
            trajectory.budget = exponential(rng);
            remaining -= t;
            normalise(out);
            if remaining <= 0.0 {
                break;
            }
        }
        normalise(out);
        trajectory.state.amplitudes_mut().copy_from_slice(out);
        Ok(())
    }

    /// Applies one jump to the unnormalised `y`, chosen with probability proportional to
    /// `||L_j y||^2`.
    fn jump<R: Rng + ?Sized>(&self, y: &mut [C64], rng: &mut R) {
        let n = self.n_qubits;
        let weight = |j: &Jump| match *j {
            Jump::Lower { qubit, rate } => {
                let bit = 1usize << (n - 1 - qubit);
                rate * y
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| i & bit != 0)
                    .map(|(_, z)| z.norm_sqr())
                    .sum::<f64>()
            }
            Jump::Dephase { rate, .. } => 0.5 * rate * y.iter().map(|z| z.norm_sqr()).sum::<f64>(),
        };
        let weights: Vec<f64> = self.jumps.iter().map(weight).collect();
        let total: f64 = weights.iter().sum();
        if self.jumps.is_empty() || total.is_nan() || total <= 0.0 {
            return;
        }
        let mut u = rng.random::<f64>() * total;
        let mut chosen = self.jumps.len() - 1;
        for (k, w) in weights.iter().enumerate() {
            if u < *w {
                chosen = k;
                break;
            }
            u -= w;
        }
        match self.jumps[chosen] {
            Jump::Lower { qubit, .. } => {
                let bit = 1usize << (n - 1 - qubit);
                for i in 0..y.len() {
                    if i & bit != 0 {
                        y[i & !bit] = y[i];
                        y[i] = C64::new(0.0, 0.0);
                    }
                }
            }
            Jump::Dephase { qubit, .. } => {
                let bit = 1usize << (n - 1 - qubit);
                for (i, z) in y.iter_mut().enumerate() {
                    if i & bit != 0 {
                        *z = -*z;
                    }
                }
            }
        }
    }
}

fn normalise(y: &mut [C64]) {
    let norm = y.iter().map(|z| z.norm_sqr()).sum::<f64>().sqrt();
    if norm > 0.0 {
        let inv = 1.0 / norm;
        y.iter_mut().for_each(|z| *z *= inv);
    }
}

#[cfg(test)]
mod tests;
