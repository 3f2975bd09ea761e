//! T1/T2 decoherence: unchecked coherence times and their checked, per-qubit rates.

use crate::state::checked_dim;
use crate::{QsimError, Result};

/// The coherence times of one qubit as given by a user (unchecked; [`Decoherence`] checks
/// them). `None` means infinite.
///
/// | `t1` | `t2` | relaxation rate `gamma_1` | pure-dephasing rate `gamma_phi` |
/// | --- | --- | --- | --- |
/// | `Some(T1)` | `Some(T2)` | `1/T1` | `1/T2 - 1/(2 T1)` (needs `T2 <= 2 T1`) |
/// | `Some(T1)` | `None` | `1/T1` | `0` (`T2 = 2 T1`) |
/// | `None` | `Some(T2)` | `0` | `1/T2` |
/// | `None` | `None` | `0` | `0` (closed) |
///
/// In every case coherences of the qubit decay at `1/T2 = gamma_1 / 2 + gamma_phi`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CoherenceTimes {
    /// Energy relaxation time `T1` (to `|0>`); `None`: no relaxation.
    pub t1: Option<f64>,
    /// Coherence time `T2`; `None`: `2 T1` (no pure dephasing), or no decay when `t1` is
    /// `None` too.
    pub t2: Option<f64>,
}

impl CoherenceTimes {
    /// No decoherence (both times infinite).
    pub const CLOSED: Self = Self { t1: None, t2: None };

    /// Both times given.
    pub fn new(t1: f64, t2: f64) -> Self {
        Self {
            t1: Some(t1),
            t2: Some(t2),
        }
    }

    /// Checks the times of 0-based `qubit` and returns `(gamma_1, gamma_phi)`.
    fn rates(self, qubit: usize) -> Result<(f64, f64)> {
        let check = |name: &'static str, value: f64| {
            // A subnormal T has an infinite rate; reject it with the non-positive ones.
            if value.is_finite() && value > 0.0 && (1.0 / value).is_finite() {
                Ok(value)
            } else {
                Err(QsimError::InvalidCoherenceTime { qubit, name, value })
            }
        };
        let t1 = self.t1.map(|v| check("T1", v)).transpose()?;
        let t2 = self.t2.map(|v| check("T2", v)).transpose()?;
        Ok(match (t1, t2) {
            (None, None) => (0.0, 0.0),
            (Some(t1), None) => (1.0 / t1, 0.0),
            (None, Some(t2)) => (0.0, 1.0 / t2),
            (Some(t1), Some(t2)) => {
                // 2 * t1 may overflow to infinity, which accepts every finite T2, as it
                // should.
                if t2 > 2.0 * t1 {
                    return Err(QsimError::T2ExceedsTwiceT1 { qubit, t1, t2 });
                }
                // At T2 = 2 T1 both terms are the same float; max() removes a rounding
                // residue of the opposite sign otherwise.
                (1.0 / t1, (1.0 / t2 - 0.5 / t1).max(0.0))
            }
        })
    }
}

/// The rates of one qubit's two Lindblad operators.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct QubitRates {
    /// `gamma_1 = 1/T1`: amplitude damping `L = sqrt(gamma_1) |0><1|`.
    pub gamma_1: f64,
    /// `gamma_phi = 1/T2 - 1/(2 T1)`: pure dephasing `L = sqrt(gamma_phi / 2) Z`.
    pub gamma_phi: f64,
}

/// Checked T1/T2 decoherence of `N` qubits, one [`CoherenceTimes`] per qubit.
///
/// Per qubit `j`: amplitude damping `L = sqrt(1/T1) |0><1|_j` (relaxation to `|0>`, the
/// +1 eigenstate of `Z`) and pure dephasing `L = sqrt(gamma_phi / 2) Z_j` with
/// `gamma_phi = 1/T2 - 1/(2 T1)`, so the qubit's populations relax at `1/T1` and its
/// coherences decay at `1/T2`. See [`LindbladPropagator`](crate::LindbladPropagator) for
/// the master equation.
///
/// ```
/// use qsim::{CoherenceTimes, Decoherence, QsimError};
///
/// # fn main() -> qsim::Result<()> {
/// let d = Decoherence::per_qubit(2, &[
///     CoherenceTimes::new(100.0, 50.0),
///     CoherenceTimes { t1: None, t2: Some(30.0) },
/// ])?;
/// assert_eq!(d.rates(0)?.gamma_1, 0.01);
/// assert_eq!(d.rates(1)?.gamma_phi, 1.0 / 30.0);
/// assert!(matches!(
///     Decoherence::uniform(1, CoherenceTimes::new(10.0, 25.0)),
///     Err(QsimError::T2ExceedsTwiceT1 { qubit: 0, .. })
/// ));
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Decoherence {
    times: Vec<CoherenceTimes>,
    rates: Vec<QubitRates>,
}

impl Decoherence {
    /// No decoherence on `n_qubits` qubits.
    pub fn closed(n_qubits: usize) -> Result<Self> {
        Self::uniform(n_qubits, CoherenceTimes::CLOSED)
    }

    /// The same times on every qubit.
    pub fn uniform(n_qubits: usize, times: CoherenceTimes) -> Result<Self> {
        checked_dim(n_qubits)?;
        Self::per_qubit(n_qubits, &vec![times; n_qubits])
    }

    /// One entry per qubit (`times[0]` is qubit 1 of the paper, the most significant bit).
    /// Fails with [`QsimError::CoherenceTimesCount`] unless `times.len() == n_qubits`,
    /// with [`QsimError::InvalidCoherenceTime`] for a time that is not finite and
    /// positive, and with [`QsimError::T2ExceedsTwiceT1`] where `T2 > 2 T1`.
    pub fn per_qubit(n_qubits: usize, times: &[CoherenceTimes]) -> Result<Self> {
        checked_dim(n_qubits)?;
        if times.len() != n_qubits {
            return Err(QsimError::CoherenceTimesCount {
                expected: n_qubits,
                found: times.len(),
            });
        }
        let rates = times
            .iter()
            .enumerate()
            .map(|(q, t)| {
                let (gamma_1, gamma_phi) = t.rates(q)?;
                Ok(QubitRates { gamma_1, gamma_phi })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            times: times.to_vec(),
            rates,
        })
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.times.len()
    }

    /// The coherence times as given, one per qubit.
    pub fn times(&self) -> &[CoherenceTimes] {
        &self.times
    }

    /// The rates of the 0-based `qubit`.
    pub fn rates(&self, qubit: usize) -> Result<QubitRates> {
        self.rates
            .get(qubit)
            .copied()
            .ok_or(QsimError::QubitOutOfRange {
                qubit,
                n_qubits: self.n_qubits(),
            })
    }

    /// All rates, one per qubit.
    pub fn all_rates(&self) -> &[QubitRates] {
        &self.rates
    }

    /// True if no qubit decoheres (every rate is zero).
    pub fn is_closed(&self) -> bool {
        self.rates
            .iter()
            .all(|r| r.gamma_1 == 0.0 && r.gamma_phi == 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_follow_the_table() {
        let d = Decoherence::per_qubit(
            4,
            &[
                CoherenceTimes::new(20.0, 10.0),
                CoherenceTimes {
                    t1: Some(8.0),
                    t2: None,
                },
                CoherenceTimes {
                    t1: None,
                    t2: Some(4.0),
                },
                CoherenceTimes::CLOSED,
            ],
        )
        .unwrap();
        // gamma_phi = 1/T2 - 1/(2 T1) = 0.1 - 0.025.
        assert_eq!(
            d.rates(0).unwrap(),
            QubitRates {
                gamma_1: 0.05,
                gamma_phi: 0.1 - 0.025
            }
        );
        assert_eq!(
            d.rates(1).unwrap(),
            QubitRates {
                gamma_1: 0.125,
                gamma_phi: 0.0
            }
        );
        assert_eq!(
            d.rates(2).unwrap(),
            QubitRates {
                gamma_1: 0.0,
                gamma_phi: 0.25
            }
        );
        assert_eq!(d.rates(3).unwrap(), QubitRates::default());
        assert!(!d.is_closed());
        assert!(Decoherence::closed(3).unwrap().is_closed());
        assert_eq!(d.n_qubits(), 4);
        assert_eq!(d.times()[2].t2, Some(4.0));
        assert_eq!(d.all_rates().len(), 4);
        assert_eq!(
            d.rates(4),
            Err(QsimError::QubitOutOfRange {
                qubit: 4,
                n_qubits: 4
            })
        );
        // T2 = 2 T1 exactly: no pure dephasing, not an error.
        let edge = Decoherence::uniform(1, CoherenceTimes::new(3.0, 6.0)).unwrap();
        assert_eq!(edge.rates(0).unwrap().gamma_phi, 0.0);
        // 2 T1 overflows: every finite T2 is allowed.
        assert!(Decoherence::uniform(1, CoherenceTimes::new(f64::MAX, 1.0)).is_ok());
    }

    #[test]
    fn bad_times_are_typed_errors_naming_qubit_and_value() {
        for bad in [
            0.0,
            -1.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e-320,
        ] {
            let r = Decoherence::per_qubit(
                2,
                &[
                    CoherenceTimes::CLOSED,
                    CoherenceTimes {
                        t1: Some(bad),
                        t2: None,
                    },
                ],
            );
            match r {
                Err(QsimError::InvalidCoherenceTime { qubit, name, value }) => {
                    assert_eq!((qubit, name), (1, "T1"));
                    assert!(value.to_bits() == bad.to_bits(), "{bad}");
                }
                other => panic!("{bad}: {other:?}"),
            }
            assert!(matches!(
                Decoherence::uniform(
                    1,
                    CoherenceTimes {
                        t1: None,
                        t2: Some(bad)
                    }
                ),
                Err(QsimError::InvalidCoherenceTime {
                    qubit: 0,
                    name: "T2",
                    ..
                })
            ));
        }
        let e = Decoherence::per_qubit(
            3,
            &[
                CoherenceTimes::CLOSED,
                CoherenceTimes::CLOSED,
                CoherenceTimes::new(10.0, 20.5),
            ],
        )
        .unwrap_err();
        assert_eq!(
            e,
            QsimError::T2ExceedsTwiceT1 {
                qubit: 2,
                t1: 10.0,
                t2: 20.5
            }
        );
        assert_eq!(
            e.to_string(),
            "T2 = 20.5 exceeds 2 T1 = 20 for qubit 2 (0-based): T2 <= 2 T1 is required"
        );
        assert_eq!(
            Decoherence::per_qubit(3, &[CoherenceTimes::CLOSED; 2]),
            Err(QsimError::CoherenceTimesCount {
                expected: 3,
                found: 2
            })
        );
        assert!(matches!(
            Decoherence::closed(0),
            Err(QsimError::TooManyQubits { .. })
        ));
    }
}
