//! Model mismatch (beyond the paper): the ways the true physics departs from the model a
//! problem states, for sim-to-real studies and for training with domain randomisation.
//!
//! With [`MismatchParams`] the in-process simulator runs control `k` of an episode as
//!
//! ```text
//! a_k H_k + d H~_k + sum_q (delta_q + w_q) Z_q + zz sum_q Z_q Z_{q+1}
//! ```
//!
//! where `H_k` is the stated control, `d H~_k` the paper's hidden perturbation (drawn as
//! without mismatch, so a seed keeps its perturbation), `a_k` an amplitude miscalibration
//! (`1` is none), `delta_q` a static detuning of qubit `q`, `w_q` a slow drift (a Gaussian
//! random walk across the episodes of one environment) and `zz` a residual coupling between
//! neighbouring qubits. Each term may be spread per episode (`+ U(-s, s)`, from the episode
//! seed's own stream), which is domain randomisation over that mismatch. The reference
//! device (`devices/qiskit_aer/device.py --detuning --amplitude --zz --drift`) runs the same
//! model, so a policy can meet the same mismatch on the device and in process.
//!
//! Everything here is privileged physics: the agent sees it only through its observations,
//! and the model-based references that are "designed on the nominal model" never see it.

use qsim::{Hamiltonian, PauliString, PauliSum};
use rand::Rng;

use crate::{QenvError, Result};

/// The largest magnitude of any mismatch setting: far beyond any physical miscalibration
/// (the controls of the paper are of order one), small enough that the phases of a step
/// keep their precision.
pub const MAX_MISMATCH: f64 = 1e3;

/// Unchecked model mismatch; every field is off by default (see the [module](self) docs).
/// A serialised table names only the fields it sets; unknown keys are refused.
#[derive(Clone, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct MismatchParams {
    /// Static detuning `delta_q`: `sum_q delta_q Z_q` is added to every control. Empty (the
    /// default): none; one value: every qubit; `N` values: per qubit, qubit 1 first. A
    /// serialised number is a list of one.
    #[cfg_attr(feature = "serde", serde(deserialize_with = "one_or_many"))]
    pub detuning: Vec<f64>,
    /// Domain randomisation of the detuning: each episode adds `U(-s, s)` to every qubit's
    /// `delta_q`, independently. `0` (the default): the detuning is the same every episode.
    pub detuning_spread: f64,
    /// A slow drift of the detuning: at each episode one environment starts, every qubit's
    /// drift `w_q` takes a Gaussian step of this standard deviation (a random walk from 0).
    /// The steps come from the episode seeds, so the same seeds in the same order give the
    /// same walk. `0` (the default): no drift.
    pub detuning_drift: f64,
    /// Amplitude miscalibration `a_k`: control `k` runs as `a_k H_k`. Empty (the default):
    /// `1`, none; one value: every control; `K` values: per control. A serialised number is
    /// a list of one.
    #[cfg_attr(feature = "serde", serde(deserialize_with = "one_or_many"))]
    pub amplitude: Vec<f64>,
    /// Domain randomisation of the amplitudes: each episode adds `U(-s, s)` to every `a_k`,
    /// independently. `0` (the default): fixed.
    pub amplitude_spread: f64,
    /// Residual coupling `zz`: `zz sum_q Z_q Z_{q+1}` (neighbours along the chain of qubits)
    /// is added to every control. Needs two qubits or more when not zero.
    pub zz: f64,
    /// Domain randomisation of the coupling: each episode adds `U(-s, s)` to `zz`. `0` (the
    /// default): fixed.
    pub zz_spread: f64,
}

/// A number or a list of numbers, as a list.
#[cfg(feature = "serde")]
fn one_or_many<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Vec<f64>, D::Error> {
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum OneOrMany {
        One(f64),
        Many(Vec<f64>),
    }
    Ok(match serde::Deserialize::deserialize(d)? {
        OneOrMany::One(x) => vec![x],
        OneOrMany::Many(v) => v,
    })
}

/// Checked mismatch: one detuning per qubit, one amplitude per control.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Mismatch {
    detuning: Vec<f64>,
    detuning_spread: f64,
    detuning_drift: f64,
    amplitude: Vec<f64>,
    amplitude_spread: f64,
    zz: f64,
    zz_spread: f64,
}

/// The mismatch one episode runs at, after its spreads are drawn.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct EpisodeMismatch {
    /// Per qubit, drift included.
    pub detuning: Vec<f64>,
    /// Per control.
    pub amplitude: Vec<f64>,
    pub zz: f64,
}

fn invalid(field: &'static str, reason: String) -> QenvError {
    QenvError::InvalidMismatch { field, reason }
}

fn check_value(field: &'static str, x: f64) -> Result<f64> {
    if x.is_finite() && x.abs() <= MAX_MISMATCH {
        Ok(x)
    } else {
        Err(invalid(
            field,
            format!("{x} must be finite, of magnitude at most {MAX_MISMATCH}"),
        ))
    }
}

fn check_spread(field: &'static str, x: f64) -> Result<f64> {
    if x.is_finite() && (0.0..=MAX_MISMATCH).contains(&x) {
        Ok(x)
    } else {
        Err(invalid(
            field,
            format!("{x} must be finite and in [0, {MAX_MISMATCH}]"),
        ))
    }
}

/// One value per item from an empty (`default`), one-value or per-item list.
fn per_item(
    field: &'static str,
    values: &[f64],
    n: usize,
    what: &str,
    default: f64,
) -> Result<Vec<f64>> {
    let values: Vec<f64> = match values.len() {
        0 => vec![default; n],
        1 => vec![values[0]; n],
        len if len == n => values.to_vec(),
        len => {
            return Err(invalid(
                field,
                format!("{len} values: give one, or one per {what} ({n})"),
            ));
        }
    };
    values.into_iter().map(|x| check_value(field, x)).collect()
}

impl MismatchParams {
    /// Whether every setting is off (the paper's model is the truth).
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Checks the settings for `n_qubits` qubits and `n_controls` controls.
    pub(crate) fn check(&self, n_qubits: usize, n_controls: usize) -> Result<Mismatch> {
        let zz = check_value("zz", self.zz)?;
        let zz_spread = check_spread("zz_spread", self.zz_spread)?;
        if n_qubits < 2 && (zz != 0.0 || zz_spread > 0.0) {
            return Err(invalid(
                if zz != 0.0 { "zz" } else { "zz_spread" },
                "couples neighbouring qubits: the problem has one qubit".to_owned(),
            ));
        }
        Ok(Mismatch {
            detuning: per_item("detuning", &self.detuning, n_qubits, "qubit", 0.0)?,
            detuning_spread: check_spread("detuning_spread", self.detuning_spread)?,
            detuning_drift: check_spread("detuning_drift", self.detuning_drift)?,
            amplitude: per_item("amplitude", &self.amplitude, n_controls, "control", 1.0)?,
            amplitude_spread: check_spread("amplitude_spread", self.amplitude_spread)?,
            zz,
            zz_spread,
        })
    }
}

/// `U(-s, s)` from `rng`; nothing drawn when `s = 0`, so turning one spread on leaves the
/// draws of the others as they were.
fn spread<R: Rng>(rng: &mut R, s: f64) -> f64 {
    if s > 0.0 {
        s * (2.0 * rng.random::<f64>() - 1.0)
    } else {
        0.0
    }
}

/// A standard normal draw (Box-Muller; one draw per call keeps the stream simple).
fn standard_normal<R: Rng>(rng: &mut R) -> f64 {
    // 1 - u lies in (0, 1]: the logarithm is finite.
    let u = 1.0 - rng.random::<f64>();
    let v = rng.random::<f64>();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

impl Mismatch {
    /// Whether the physics is the stated model's.
    pub fn is_none(&self) -> bool {
        self.detuning.iter().all(|&x| x == 0.0)
            && self.amplitude.iter().all(|&a| a == 1.0)
            && self.zz == 0.0
            && !self.is_random()
    }

    /// Whether an episode's mismatch depends on its seed or on the episodes before it.
    pub fn is_random(&self) -> bool {
        self.detuning_spread > 0.0
            || self.detuning_drift > 0.0
            || self.amplitude_spread > 0.0
            || self.zz_spread > 0.0
    }

    /// The mismatch without spreads or drift (that of every episode when nothing is random).
    pub fn nominal(&self) -> EpisodeMismatch {
        EpisodeMismatch {
            detuning: self.detuning.clone(),
            amplitude: self.amplitude.clone(),
            zz: self.zz,
        }
    }

    /// The mismatch of an episode: the spreads drawn from `rng` (the episode seed's mismatch
    /// stream), then the drift's steps, added to `drift` (one per qubit).
    pub fn draw<R: Rng>(&self, rng: &mut R, drift: &mut [f64]) -> EpisodeMismatch {
        let mut out = self.nominal();
        for d in &mut out.detuning {
            *d += spread(rng, self.detuning_spread);
        }
        for a in &mut out.amplitude {
            *a += spread(rng, self.amplitude_spread);
        }
        out.zz += spread(rng, self.zz_spread);
        if self.detuning_drift > 0.0 {
            for w in drift.iter_mut() {
                *w += self.detuning_drift * standard_normal(rng);
            }
        }
        for (d, w) in out.detuning.iter_mut().zip(drift.iter()) {
            *d += w;
        }
        out
    }
}

impl EpisodeMismatch {
    /// `sum_q delta_q Z_q + zz sum_q Z_q Z_{q+1}`, or `None` when it is zero.
    fn error_hamiltonian(&self, n: usize) -> Result<Option<Hamiltonian>> {
        let mut sum = PauliSum::new(n)?;
        for (q, &d) in self.detuning.iter().enumerate() {
            if d != 0.0 {
                sum.push(d, PauliString::single(n, q, qsim::Pauli::Z)?)?;
            }
        }
        if self.zz != 0.0 {
            for q in 0..n - 1 {
                sum.push(self.zz, PauliString::zz(n, q, q + 1)?)?;
            }
        }
        Ok((!sum.terms().is_empty()).then(|| Hamiltonian::pauli_sum(sum)))
    }

    /// The true Hamiltonians: `a_k H_k + perturbation_k + error` for each control, where
    /// `perturbed_k(h)` adds the episode's `d H~_k` to `h`.
    pub fn apply(
        &self,
        controls: &[Hamiltonian],
        mut perturbed: impl FnMut(usize, &Hamiltonian) -> Result<Hamiltonian>,
    ) -> Result<Vec<Hamiltonian>> {
        let n = controls[0].n_qubits();
        let error = self.error_hamiltonian(n)?;
        controls
            .iter()
            .zip(&self.amplitude)
            .enumerate()
            .map(|(k, (h, &a))| {
                let scaled = if a == 1.0 { h.clone() } else { h.scaled(a)? };
                let h = perturbed(k, &scaled)?;
                Ok(match &error {
                    Some(e) => h.checked_add(e)?,
                    None => h,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn params() -> MismatchParams {
        MismatchParams {
            detuning: vec![0.05],
            amplitude: vec![0.97, 1.03],
            zz: 0.02,
            ..Default::default()
        }
    }

    /// One qubit, both controls `X`, no perturbation.
    fn rabi(mismatch: MismatchParams) -> crate::ControlEnv {
        let x = crate::HamiltonianSpec::PauliSum {
            terms: vec![crate::PauliTermSpec {
                coeff: 1.0,
                label: "X".to_owned(),
            }],
        };
        let mut p = crate::presets::single_qubit(0.0);
        p.controls = vec![x.clone(), x];
        p.observation = crate::ObservationParams::exact(&["Z"]);
        p.mismatch = mismatch;
        crate::ControlEnv::new(p.check().unwrap()).unwrap()
    }

    #[test]
    fn detuned_miscalibrated_rabi_oscillation_follows_rabis_formula() {
        use crate::Env;
        // Under a X + delta Z from |0> for a time t (Rabi's formula):
        // <Z> = 1 - 2 (a / W)^2 sin^2(W t), W = sqrt(a^2 + delta^2).
        let (a, delta, t) = (0.8, 0.3, 0.7);
        let mut env = rabi(MismatchParams {
            detuning: vec![delta],
            amplitude: vec![a],
            ..Default::default()
        });
        let w: f64 = (a * a + delta * delta).sqrt();
        let z = |t: f64| 1.0 - 2.0 * (a / w).powi(2) * (w * t).sin().powi(2);
        env.reset(1).unwrap();
        // Both controls carry the mismatch: two steps of t are one of 2t.
        for (k, time) in [(1, t), (2, 2.0 * t)] {
            env.step(&[t]).unwrap();
            let got = env.last_measurement().values[0];
            assert!(
                (got - z(time)).abs() < 1e-12,
                "step {k}: {got} vs {}",
                z(time)
            );
        }
        // Without the mismatch: <Z> = cos(2t).
        let mut nominal = rabi(MismatchParams::default());
        nominal.reset(1).unwrap();
        nominal.step(&[t]).unwrap();
        let got = nominal.last_measurement().values[0];
        assert!((got - (2.0 * t).cos()).abs() < 1e-12);
    }

    #[test]
    fn a_spread_is_drawn_from_the_episode_seed() {
        use crate::Env;
        let spread = || MismatchParams {
            detuning_spread: 0.3,
            ..Default::default()
        };
        let z_after = |env: &mut crate::ControlEnv, seed: u64| {
            env.reset(seed).unwrap();
            env.step(&[1.1]).unwrap();
            env.last_measurement().values[0]
        };
        let (mut a, mut b) = (rabi(spread()), rabi(spread()));
        let first = z_after(&mut a, 5);
        assert_eq!(z_after(&mut b, 6), z_after(&mut a, 6));
        assert_eq!(z_after(&mut a, 5), first);
        assert_ne!(z_after(&mut a, 6), first);
    }

    #[test]
    fn lists_broadcast_and_lengths_are_named() {
        let m = params().check(3, 2).unwrap();
        assert_eq!(m.detuning, vec![0.05; 3]);
        assert_eq!(m.amplitude, vec![0.97, 1.03]);
        assert!(!m.is_none() && !m.is_random());
        assert!(MismatchParams::default().check(1, 2).unwrap().is_none());
        let err = params().check(3, 3).unwrap_err();
        assert!(err.to_string().contains("mismatch.amplitude"), "{err}");
        assert!(err.to_string().contains("one per control (3)"), "{err}");
    }

    #[test]
    fn bad_values_name_their_field() {
        let cases: [(MismatchParams, &str); 5] = [
            (
                MismatchParams {
                    detuning: vec![f64::NAN],
                    ..Default::default()
                },
                "mismatch.detuning",
            ),
            (
                MismatchParams {
                    amplitude: vec![1e300],
                    ..Default::default()
                },
                "mismatch.amplitude",
            ),
            (
                MismatchParams {
                    detuning_drift: -0.1,
                    ..Default::default()
                },
                "mismatch.detuning_drift",
            ),
            (
                MismatchParams {
                    zz: 0.1,
                    ..Default::default()
                },
                "mismatch.zz",
            ),
            (
                MismatchParams {
                    zz_spread: 0.1,
                    ..Default::default()
                },
                "mismatch.zz_spread",
            ),
        ];
        for (p, field) in cases {
            let err = p.check(1, 2).unwrap_err().to_string();
            assert!(err.starts_with(field), "{err}");
        }
    }

    #[test]
    fn spreads_stay_in_range_and_drift_walks() {
        let m = MismatchParams {
            detuning: vec![0.1],
            detuning_spread: 0.05,
            amplitude_spread: 0.02,
            zz_spread: 0.01,
            ..Default::default()
        }
        .check(2, 2)
        .unwrap();
        assert!(m.is_random());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut drift = vec![0.0; 2];
        for _ in 0..200 {
            let e = m.draw(&mut rng, &mut drift);
            assert!(e.detuning.iter().all(|d| (0.05..=0.15).contains(d)));
            assert!(e.amplitude.iter().all(|a| (0.98..=1.02).contains(a)));
            assert!(e.zz.abs() <= 0.01);
        }
        assert_eq!(drift, vec![0.0; 2]);
        // A walk of 400 Gaussian steps of 0.01 has variance 400 * 1e-4 = 0.04 per qubit; the
        // mean square over 8 qubits is 0.04 chi2_8 / 8, which lies in [0.004, 0.12] except
        // with probability below 0.3 % at either end.
        let walk = MismatchParams {
            detuning_drift: 0.01,
            ..Default::default()
        }
        .check(8, 2)
        .unwrap();
        let mut drift = vec![0.0; 8];
        let mut last = walk.nominal();
        for _ in 0..400 {
            last = walk.draw(&mut rng, &mut drift);
        }
        assert_eq!(last.detuning, drift);
        let ms = drift.iter().map(|w| w * w).sum::<f64>() / 8.0;
        assert!((0.004..0.12).contains(&ms), "mean square {ms}");
    }
}
