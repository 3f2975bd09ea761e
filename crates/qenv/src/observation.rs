//! Observation models: which Pauli expectations the agent sees and how they are estimated.
//!
//! An observation is the vector `o_t = (<P_1>, ..., <P_m>)` of a chosen set of Pauli
//! strings (coordinates of the generalised Bloch vector, eq. 6), possibly followed by the
//! same coordinates of the target (goal conditioning). Three ingredients, freely combined:
//!
//! * **Exact** ([`Estimator::Exact`], the paper's default): `<psi|P|psi>` computed exactly.
//! * **Noise-masked** ([`Mask`]): the full set is returned, but only a chosen subset is
//!   real; each other entry is fresh `U(-1, 1)` noise at every step (the QAOA experiment:
//!   9 real of 15). Masked entries are not measured and cost no shots.
//! * **Finite-shot** ([`Estimator::Shots`]): each real `<P>` is estimated from `S`
//!   projective measurements with outcomes `+-1`, `+1` with probability `(1 + <P>)/2`,
//!   so the estimate is unbiased with variance `(1 - <P>^2)/S`. An optional symmetric
//!   readout error flips each measured qubit with probability `eps`; the parity outcome of
//!   a weight-`w` string then has mean `(1 - 2 eps)^w <P>` (biased, as on hardware).

use qsim::{PauliString, StateVector};
use rand::Rng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Binomial, Distribution};

use crate::backend::{Backend, Readout};
use crate::{QenvError, Result};

/// Which observed coordinates are real measurements; the others are `U(-1, 1)` noise.
#[derive(Clone, Debug, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Mask {
    /// Every coordinate is real.
    #[default]
    None,
    /// Only these (0-based) positions of the observation set are real.
    RealIndices {
        /// Positions into the observable list.
        indices: Vec<usize>,
    },
    /// `round(fraction * m)` coordinates, chosen once from `seed`, are noise.
    MaskedFraction {
        /// Fraction of masked coordinates, in `[0, 1]`.
        fraction: f64,
        /// Seed of the (fixed) choice of masked coordinates.
        seed: u64,
    },
}

/// The largest number of shots per expectation a finite-shot estimator accepts: `10^12`,
/// beyond any experiment (days of device time per expectation at a megahertz shot rate),
/// and small enough that the shot counters of long runs stay far from overflow (they
/// saturate regardless).
pub const MAX_SHOTS: u64 = 1_000_000_000_000;

/// How real coordinates are estimated.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Estimator {
    /// Exact expectations (infinitely many shots).
    #[default]
    Exact,
    /// Each expectation estimated from `shots` projective measurements.
    Shots {
        /// Shots per observable per measurement (>= 1).
        shots: u64,
        /// Symmetric per-qubit readout flip probability, in `[0, 0.5]`.
        readout_error: f64,
    },
}

/// How the last step (`t = 2p`) is measured when a [`Mask`] hides some coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum FinalMeasurement {
    /// Like every other step: the mask applies. The default.
    #[default]
    Masked,
    /// The paper's QAOA rule (Section IV.C): every coordinate is measured before and after
    /// the last action, so the last reward compares full energies, `E_full(t) -
    /// E_full(t+1)`. Summed over the trajectory the rewards are then
    /// `sigma (E_obs(o_1) - E_full(o_{2p+1}) + E_hidden(o_{2p}))`: the return also pays for a
    /// high energy of the hidden terms one step before the end.
    FullBeforeAndAfter,
    /// Every coordinate is measured after the last action only; the last reward compares
    /// `o_{2p}` as observed with the full `o_{2p+1}`. The rewards telescope to
    /// `sigma (E_obs(o_1) - E_full(o_{2p+1}))`, so (at `gamma = 1`) maximising the return is
    /// minimising the final energy. Beyond the paper; cheaper too (no extra measurement of
    /// `o_{2p}`).
    FullAfter,
}

impl FinalMeasurement {
    /// Whether `o_{2p+1}` shows every coordinate for real.
    pub fn full_after(self) -> bool {
        self != Self::Masked
    }
    /// Whether the hidden coordinates of `o_{2p}` are measured again before the last action.
    pub fn full_before(self) -> bool {
        self == Self::FullBeforeAndAfter
    }
}

/// Unchecked description of the observation model.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ObservationParams {
    /// Pauli strings observed, as dense (`"XZ"`) or sparse 1-based (`"X1 Z2"`) labels.
    pub observables: Vec<String>,
    /// Which coordinates are real.
    pub mask: Mask,
    /// How real coordinates are estimated.
    pub estimator: Estimator,
    /// How the last step is measured (see [`FinalMeasurement`]): unlike the others, or, for
    /// the QAOA rule, every coordinate for real. Extra measurements cost shots and are
    /// counted.
    pub final_measurement: FinalMeasurement,
    /// Append the target's exact coordinates `o*` to every observation (off by default).
    pub goal_conditioned: bool,
}

impl ObservationParams {
    /// Exact expectations of `observables`, no mask, no goal.
    pub fn exact<S: AsRef<str>>(observables: &[S]) -> Self {
        Self {
            observables: observables.iter().map(|s| s.as_ref().to_owned()).collect(),
            mask: Mask::None,
            estimator: Estimator::Exact,
            final_measurement: FinalMeasurement::Masked,
            goal_conditioned: false,
        }
    }
}

/// What one measurement cost: shots, and circuits (state preparations, each followed by
/// the replay of the episode's steps and a measurement).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct MeasureCost {
    pub(crate) shots: u64,
    pub(crate) circuits: u64,
}

impl MeasureCost {
    /// Both counts added, saturating.
    pub(crate) fn plus(self, other: Self) -> Self {
        Self {
            shots: self.shots.saturating_add(other.shots),
            circuits: self.circuits.saturating_add(other.circuits),
        }
    }
}

/// What was measured on one state: exactly the numbers the agent is shown (before the
/// cast to `f32`), and which of them are real measurements.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Measurement {
    /// One entry per observable; masked entries hold the `U(-1, 1)` noise shown.
    pub values: Vec<f64>,
    /// `real[i]` is true when `values[i]` is a measurement (exact or finite-shot).
    pub real: Vec<bool>,
}

/// Checked observation model.
#[derive(Clone, Debug)]
pub struct ObservationModel {
    labels: Vec<String>,
    strings: Vec<PauliString>,
    real: Vec<bool>,
    /// `(1 - 2 eps)^weight` per string: the readout damping of its parity outcome.
    readout_factor: Vec<f64>,
    estimator: Estimator,
    final_measurement: FinalMeasurement,
    goal_conditioned: bool,
}

impl ObservationParams {
    /// Validate against the number of qubits.
    pub fn check(&self, n_qubits: usize) -> Result<ObservationModel> {
        if self.observables.is_empty() {
            return Err(QenvError::EmptyObservables);
        }
        let strings = self
            .observables
            .iter()
            .map(|label| {
                PauliString::parse(label, n_qubits).map_err(|source| QenvError::InvalidObservable {
                    label: label.clone(),
                    source,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        if let Some((label, _)) = self
            .observables
            .iter()
            .zip(&strings)
            .find(|(_, s)| s.weight() == 0)
        {
            return Err(QenvError::IdentityObservable {
                label: label.clone(),
            });
        }
        for (i, s) in strings.iter().enumerate() {
            if let Some(j) = strings[..i].iter().position(|t| t == s) {
                return Err(QenvError::DuplicateObservable {
                    first: self.observables[j].clone(),
                    second: self.observables[i].clone(),
                });
            }
        }
        let m = strings.len();
        let real = match &self.mask {
            Mask::None => vec![true; m],
            Mask::RealIndices { indices } => {
                let mut real = vec![false; m];
                for &i in indices {
                    if i >= m {
                        return Err(QenvError::MaskIndexOutOfRange { index: i, len: m });
                    }
                    real[i] = true;
                }
                real
            }
            Mask::MaskedFraction { fraction, seed } => {
                if !(0.0..=1.0).contains(fraction) {
                    return Err(QenvError::InvalidMaskedFraction {
                        fraction: *fraction,
                    });
                }
                // The product is in [0, m], so the cast cannot overflow.
                let n_masked = (fraction * m as f64).round() as usize;
                let mut rng = ChaCha8Rng::seed_from_u64(*seed);
                let mut real = vec![true; m];
                for i in sample(&mut rng, m, n_masked.min(m)) {
                    real[i] = false;
                }
                real
            }
        };
        let eps = match self.estimator {
            Estimator::Exact => 0.0,
            Estimator::Shots {
                shots,
                readout_error,
            } => {
                if shots == 0 || shots > MAX_SHOTS {
                    return Err(QenvError::InvalidShots {
                        shots,
                        max: MAX_SHOTS,
                    });
                }
                if !(0.0..=0.5).contains(&readout_error) {
                    return Err(QenvError::InvalidReadoutError {
                        value: readout_error,
                    });
                }
                readout_error
            }
        };
        let readout_factor = strings
            .iter()
            .map(|s| (1.0 - 2.0 * eps).powi(s.weight() as i32))
            .collect();
        Ok(ObservationModel {
            labels: self.observables.clone(),
            strings,
            real,
            readout_factor,
            estimator: self.estimator,
            final_measurement: self.final_measurement,
            goal_conditioned: self.goal_conditioned,
        })
    }
}

impl ObservationModel {
    /// Number of observables `m`.
    pub fn len(&self) -> usize {
        self.strings.len()
    }

    /// Always false: a checked model has at least one observable.
    pub fn is_empty(&self) -> bool {
        self.strings.is_empty()
    }

    /// The labels as given.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// The parsed Pauli strings.
    pub fn strings(&self) -> &[PauliString] {
        &self.strings
    }

    /// Which coordinates are real (true) or noise (false).
    pub fn real_mask(&self) -> &[bool] {
        &self.real
    }

    /// Number of real coordinates.
    pub fn n_real(&self) -> usize {
        self.real.iter().filter(|&&r| r).count()
    }

    /// The estimator.
    pub fn estimator(&self) -> Estimator {
        self.estimator
    }

    /// How the last step is measured.
    pub fn final_measurement(&self) -> FinalMeasurement {
        self.final_measurement
    }

    /// Whether `o*` is appended to observations.
    pub fn goal_conditioned(&self) -> bool {
        self.goal_conditioned
    }

    /// Observation length: `m`, or `2m` when goal-conditioned.
    pub fn obs_dim(&self) -> usize {
        if self.goal_conditioned {
            2 * self.len()
        } else {
            self.len()
        }
    }

    /// Exact expectations of all observables (for `o*` and the exact estimator).
    pub fn exact(&self, state: &StateVector, out: &mut [f64]) -> Result<()> {
        qsim::expectations(&self.strings, state, out)?;
        Ok(())
    }

    /// Exact expectations of all observables on a density matrix.
    pub fn exact_mixed(&self, rho: &qsim::DensityMatrix, out: &mut [f64]) -> Result<()> {
        rho.expectations(&self.strings, out)?;
        Ok(())
    }

    /// Measures through `backend`: real coordinates (all of them when `full`) are estimated,
    /// the others filled with `U(-1, 1)` noise. Returns what it cost.
    ///
    /// Only the real coordinates are requested from the backend, with this model's shots. A
    /// simulator answers with exact expectations, which this model turns into finite-shot
    /// estimates (with readout error) itself; a device answers with estimates from its own
    /// shots, which are used as they are.
    pub(crate) fn measure(
        &self,
        backend: &mut dyn Backend,
        full: bool,
        rng: &mut ChaCha8Rng,
        out: &mut Measurement,
    ) -> Result<MeasureCost> {
        let m = self.len();
        out.values.resize(m, 0.0);
        out.real.clear();
        out.real.extend(self.real.iter().map(|&r| r || full));
        let shots = match self.estimator {
            Estimator::Exact => None,
            Estimator::Shots { shots, .. } => Some(shots),
        };
        let n_real = out.real.iter().filter(|&&r| r).count();
        // The strings to request: all of them, or (only then built) the real ones.
        let which: Option<Vec<PauliString>> = (n_real < m).then(|| {
            (0..m)
                .filter(|&i| out.real[i])
                .map(|i| self.strings[i].clone())
                .collect()
        });
        let requested = which.as_deref().unwrap_or(&self.strings);
        // A mixture of trajectories with shots: each shot from one trajectory (exact
        // sampling), so the per-trajectory expectations replace the mean's request; every
        // real value below is then a shot estimate.
        let rows = match shots {
            Some(_) => backend.trajectory_expectations(requested)?,
            None => None,
        };
        let readout = if rows.is_some() {
            Readout::Exact
        } else if n_real == m {
            backend.measure(&self.strings, shots, &mut out.values)?
        } else {
            let mut values = vec![0.0; n_real];
            let readout = backend.measure(requested, shots, &mut values)?;
            for (i, v) in (0..m).filter(|&i| out.real[i]).zip(values) {
                out.values[i] = v;
            }
            readout
        };
        let mut cost = match readout {
            Readout::Estimated { shots, circuits } => MeasureCost { shots, circuits },
            Readout::Exact => MeasureCost::default(),
        };
        let sample_here = readout == Readout::Exact;
        let mut real_index = 0;
        for i in 0..m {
            if !out.real[i] {
                out.values[i] = rng.random_range(-1.0..1.0);
                continue;
            }
            let column = real_index;
            real_index += 1;
            if let (true, Estimator::Shots { shots, .. }) = (sample_here, self.estimator) {
                let k = match &rows {
                    // Shot s from trajectory s mod M: trajectory j gets n_j of them.
                    Some(rows) => {
                        let mt = rows.len() as u64;
                        let mut k = 0;
                        for (j, row) in rows.iter().enumerate() {
                            let n_j = shots / mt + u64::from((j as u64) < shots % mt);
                            if n_j > 0 {
                                k += plus_count(n_j, self.readout_factor[i] * row[column], rng)?;
                            }
                        }
                        k
                    }
                    None => plus_count(shots, self.readout_factor[i] * out.values[i], rng)?,
                };
                out.values[i] = (2.0 * k as f64 - shots as f64) / shots as f64;
                cost.shots = cost.shots.saturating_add(shots);
                // Each estimate is its own preparation and measurement.
                cost.circuits += 1;
            }
        }
        Ok(cost)
    }

    /// The observation vector shown to the agent: the measurement, then `o*` if
    /// goal-conditioned, cast to `f32`.
    pub(crate) fn observation(&self, meas: &Measurement, target: &[f64]) -> Vec<f32> {
        let mut obs = Vec::with_capacity(self.obs_dim());
        obs.extend(meas.values.iter().map(|&v| v as f32));
        if self.goal_conditioned {
            obs.extend(target.iter().map(|&v| v as f32));
        }
        obs
    }
}
/// The number of `+1` outcomes among `shots` measurements of an observable whose outcome
/// mean (readout error included) is `mean`.
fn plus_count(shots: u64, mean: f64, rng: &mut ChaCha8Rng) -> Result<u64> {
    // Rounding can push (1 + <P>)/2 a hair outside [0, 1]; Binomial rejects that.
    let p_plus = (0.5 * (1.0 + mean)).clamp(0.0, 1.0);
    // Only a NaN expectation (impossible for a normalised state) is rejected here.
    Ok(Binomial::new(shots, p_plus)
        .map_err(|_| QenvError::NonFiniteParameter {
            what: "expectation value",
        })?
        .sample(rng))
}
