//! Trotterized quantum annealing initialisation of QAOA (Sack & Serbyn 2021).

use crate::ensemble::Ensemble;
use crate::grape::{GrapeConfig, GrapeParams, OptimResult, grape_ensemble, invalid};
use crate::problem::{ControlProblem, Objective};
use crate::{QcontrolError, Result};

/// The TQA schedule of `p` layers at time step `dt`, in control order
/// `[gamma_1, beta_1, ..., gamma_p, beta_p]` (`H0` first):
/// `gamma_i = ((i - 1/2)/p) dt`, `beta_i = (1 - (i - 1/2)/p) dt`. Both are positive for
/// the paper's `H1 = -sum x_j`, whose ground state `|+>^N` is the annealing start.
pub fn tqa_schedule(p: usize, dt: f64) -> Result<Vec<f64>> {
    if p == 0 {
        return Err(QcontrolError::NoSteps);
    }
    if p > crate::MAX_STEPS / 2 {
        return Err(invalid("p", p as f64, "at most MAX_STEPS / 2 (2^20)"));
    }
    if !dt.is_finite() {
        return Err(invalid("dt", dt, "finite"));
    }
    let mut c = Vec::with_capacity(2 * p);
    for i in 1..=p {
        let s = (i as f64 - 0.5) / p as f64;
        c.push(s * dt);
        c.push((1.0 - s) * dt);
    }
    Ok(c)
}

/// Unchecked TQA parameters.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct TqaParams {
    /// The `dt` values scanned (non-empty, each finite and `> 0`); default
    /// `0.05, 0.10, ..., 1.50`.
    pub dt_grid: Vec<f64>,
    /// The optimiser of the final all-parameter GRAPE/L-BFGS stage (default: GRAPE's
    /// defaults with `max_iters = 3000`).
    pub grape: GrapeParams,
}

impl Default for TqaParams {
    fn default() -> Self {
        Self {
            dt_grid: (1..=30).map(|i| 0.05 * i as f64).collect(),
            // Deep circuits (p >= 11) need more than GRAPE's default 300 iterations.
            grape: GrapeParams {
                max_iters: 3000,
                ..GrapeParams::default()
            },
        }
    }
}

/// Validated [`TqaParams`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
// Deserialising goes through the params and `check()`, so a config is always valid.
#[cfg_attr(feature = "serde", serde(try_from = "TqaParams", into = "TqaParams"))]
pub struct TqaConfig {
    dt_grid: Vec<f64>,
    grape: GrapeConfig,
}

impl TqaParams {
    /// Validates the grid and the GRAPE parameters.
    pub fn check(self) -> Result<TqaConfig> {
        if self.dt_grid.is_empty() {
            return Err(QcontrolError::Empty { what: "dt_grid" });
        }
        if let Some(&dt) = self.dt_grid.iter().find(|d| !(d.is_finite() && **d > 0.0)) {
            return Err(invalid("dt_grid", dt, "every dt finite, > 0"));
        }
        Ok(TqaConfig {
            dt_grid: self.dt_grid,
            grape: self.grape.check()?,
        })
    }
}

impl Default for TqaConfig {
    fn default() -> Self {
        Self {
            dt_grid: TqaParams::default().dt_grid,
            grape: GrapeConfig {
                params: TqaParams::default().grape,
            },
        }
    }
}

impl TryFrom<TqaParams> for TqaConfig {
    type Error = QcontrolError;
    fn try_from(p: TqaParams) -> Result<Self> {
        p.check()
    }
}

impl From<TqaConfig> for TqaParams {
    fn from(c: TqaConfig) -> Self {
        TqaParams {
            dt_grid: c.dt_grid,
            grape: c.grape.params,
        }
    }
}

impl TqaConfig {
    /// The scanned `dt` values.
    pub fn dt_grid(&self) -> &[f64] {
        &self.dt_grid
    }
    /// The final optimiser's configuration.
    pub fn grape(&self) -> &GrapeConfig {
        &self.grape
    }
}

/// One point of the `dt` scan.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ScanPoint {
    /// The time step.
    pub dt: f64,
    /// Figure of merit of the TQA schedule (approximation ratio for QAOA).
    pub value: f64,
}

/// A TQA-initialised, fully optimised QAOA run (one row of Table 3).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct TqaResult {
    /// Depth `p` (`steps / 2`).
    pub p: usize,
    /// The scan, in grid order.
    pub scan: Vec<ScanPoint>,
    /// The best `dt` of the scan (first one on ties).
    pub dt: f64,
    /// Figure of merit of the TQA schedule at `dt` (before optimisation).
    pub initial_value: f64,
    /// The L-BFGS stage from that schedule (`value` is the final ratio `R`).
    pub optimized: OptimResult,
    /// `<H0>` at the optimum (`Tr(H0 rho_T)` with decoherence; energy objectives only,
    /// `None` for fidelity).
    pub energy: Option<f64>,
    /// The optimised coefficients `gamma_1, beta_1, ...` (= `optimized.controls`).
    pub coefficients: Vec<f64>,
    /// `sum_i |gamma_i| + |beta_i|` (Table 3's "total duration").
    pub total_duration: f64,
}

/// TQA: scan `dt` over the grid with the schedule of [`tqa_schedule`], keep the best, then
/// optimise all `2p` durations with GRAPE/L-BFGS on the nominal problem. The problem must
/// have exactly two control Hamiltonians, the cost `H0` and the mixer `H1`
/// ([`QcontrolError::ControlHamiltonianCount`] otherwise: the schedule interpolates
/// between two Hamiltonians), and an even step count `2p`; every schedule of the grid
/// must lie inside the bounds.
pub fn tqa(problem: &ControlProblem, config: &TqaConfig) -> Result<TqaResult> {
    if problem.n_controls() != 2 {
        return Err(QcontrolError::ControlHamiltonianCount {
            method: "tqa",
            expected: 2,
            found: problem.n_controls(),
        });
    }
    let steps = problem.steps();
    if !steps.is_multiple_of(2) {
        return Err(QcontrolError::OddSteps { steps });
    }
    let p = steps / 2;
    let mut ens = Ensemble::nominal(problem)?;
    let mut scan = Vec::with_capacity(config.dt_grid.len());
    let mut best: Option<(ScanPoint, Vec<f64>)> = None;
    for &dt in &config.dt_grid {
        let c = tqa_schedule(p, dt)?;
        problem.check_initial_controls(&c)?;
        let value = ens.value(&c)?;
        let pt = ScanPoint { dt, value };
        scan.push(pt);
        if best.as_ref().is_none_or(|(b, _)| value > b.value) {
            best = Some((pt, c));
        }
    }
    // check() rejects an empty grid, so the scan has a best point.
    let (best_pt, start) = best.ok_or(QcontrolError::Empty { what: "dt_grid" })?;
    let optimized = grape_ensemble(&mut ens, &start, &config.grape)?;
    let energy = match problem.objective() {
        Objective::Energy { h } if problem.is_open() => Some(crate::problem::mixed_expectation(
            h,
            &problem.final_density(&optimized.controls)?,
        )?),
        Objective::Energy { h } => Some(h.expectation(&problem.final_state(&optimized.controls)?)?),
        Objective::Fidelity { .. } => None,
    };
    Ok(TqaResult {
        p,
        dt: best_pt.dt,
        initial_value: best_pt.value,
        scan,
        energy,
        coefficients: optimized.controls.clone(),
        total_duration: optimized.controls.iter().map(|t| t.abs()).sum(),
        optimized,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fixed 4-qubit instance for the NumPy cross-check below.
    const W4: [f64; 6] = [0.37, 0.95, 0.73, 0.6, 0.16, 0.16];

    #[test]
    fn schedule_follows_sack_serbyn() {
        let c = tqa_schedule(2, 1.0).unwrap();
        assert_eq!(c, vec![0.25, 0.75, 0.75, 0.25]);
        assert!(matches!(tqa_schedule(0, 1.0), Err(QcontrolError::NoSteps)));
        assert!(tqa_schedule(2, f64::NAN).is_err());
        assert!(matches!(
            TqaParams {
                dt_grid: vec![],
                ..Default::default()
            }
            .check(),
            Err(QcontrolError::Empty { .. })
        ));
        assert!(matches!(
            TqaParams {
                dt_grid: vec![0.5, -1.0],
                ..Default::default()
            }
            .check(),
            Err(QcontrolError::InvalidParameter {
                name: "dt_grid",
                ..
            })
        ));
    }

    #[test]
    fn positive_beta_is_the_annealing_direction() {
        // With H1 = -sum x, exp(-i beta H1) at beta > 0 anneals from |+>^N towards the
        // ground state of H0; flipping the sign of beta anneals towards the top of the
        // spectrum instead.
        let prob = ControlProblem::qaoa(4, &W4, 3).unwrap();
        let plus = prob.evaluate(&[0.0; 6]).unwrap();
        let c = tqa_schedule(3, 0.5).unwrap();
        let flipped: Vec<f64> = c
            .iter()
            .enumerate()
            .map(|(i, t)| if i % 2 == 1 { -t } else { *t })
            .collect();
        let r = prob.evaluate(&c).unwrap();
        let rf = prob.evaluate(&flipped).unwrap();
        assert!(
            r > plus + 0.05 && rf < plus - 0.05,
            "R = {r}, flipped {rf}, |+> {plus}"
        );
    }

    #[test]
    fn tqa_matches_an_independent_numpy_computation() {
        // Independent NumPy/SciPy computation (run 2026-12-13), same instance, p = 3:
        //
        // import numpy as np, itertools
        // from scipy.linalg import expm
        // from scipy.optimize import minimize
        // n=4; w=[0.37,0.95,0.73,0.6,0.16,0.16]; pairs=list(itertools.combinations(range(n),2))
        // Z=np.diag([1.,-1.]); X=np.array([[0,1],[1,0]],complex); I=np.eye(2)
        // def op(m,q): return np.kron(np.kron(np.eye(2**q),m),np.eye(2**(n-q-1)))
        // H0=sum(wi*op(Z,a)@op(Z,b) for wi,(a,b) in zip(w,pairs)); H1=-sum(op(X,q) for q in range(n))
        // e=np.linalg.eigvalsh(H0); emin,emax=e[0],e[-1]; plus=np.ones(2**n)/2**(n/2)
        // def R(c):
        //   s=plus.astype(complex)
        //   for k,t in enumerate(c): s=expm(-1j*t*(H0 if k%2==0 else H1))@s
        //   return 1-((s.conj()@H0@s).real-emin)/(emax-emin)
        // def sched(p,dt): return [x for i in range(1,p+1) for x in ((i-.5)/p*dt,(1-(i-.5)/p)*dt)]
        // grid=[0.05*i for i in range(1,31)]; vals=[R(sched(3,d)) for d in grid]; b=int(np.argmax(vals))
        // res=minimize(lambda c:-R(c), sched(3,grid[b]), method='BFGS', options={'gtol':1e-10})
        // print(R(sched(3,0.5)), grid[b], vals[b], -res.fun)
        // -> 0.8129868290063385 1.0 0.859581829590905 0.9676878418356412
        let prob = ControlProblem::qaoa(4, &W4, 3).unwrap();
        let r05 = prob.evaluate(&tqa_schedule(3, 0.5).unwrap()).unwrap();
        assert!((r05 - NUMPY_R_AT_05).abs() < 1e-10, "{r05}");
        let res = tqa(&prob, &TqaConfig::default()).unwrap();
        assert!((res.dt - NUMPY_BEST_DT).abs() < 1e-12, "dt = {}", res.dt);
        assert!((res.initial_value - NUMPY_BEST_SCAN).abs() < 1e-10);
        // Both optimisers start from the same point; they reach the same local optimum.
        assert!(
            (res.optimized.value - NUMPY_OPTIMIZED).abs() < 1e-6,
            "{}",
            res.optimized.value
        );
        assert!(res.optimized.value >= res.initial_value);
        let e = res.energy.unwrap();
        let b = prob.spectrum().unwrap();
        assert!((qsim::approximation_ratio(e, b) - res.optimized.value).abs() < 1e-12);
        assert_eq!(res.scan.len(), 30);
    }

    const NUMPY_R_AT_05: f64 = 0.8129868290063385;
    const NUMPY_BEST_DT: f64 = 1.0;
    const NUMPY_BEST_SCAN: f64 = 0.859581829590905;
    const NUMPY_OPTIMIZED: f64 = 0.9676878418356412;

    #[test]
    fn odd_steps_are_rejected() {
        let prob = crate::problem::ControlProblemParams {
            controls: vec![
                qsim::models::weighted_zz(3, &[0.2, 0.5, 0.9]).unwrap(),
                qsim::models::transverse_field(3).unwrap(),
            ],
            initial: qsim::StateVector::plus(3).unwrap(),
            objective: Objective::Energy {
                h: qsim::models::weighted_zz(3, &[0.2, 0.5, 0.9]).unwrap(),
            },
            steps: 3,
            bounds: Default::default(),
            decoherence: None,
        }
        .check()
        .unwrap();
        assert!(matches!(
            tqa(&prob, &TqaConfig::default()),
            Err(QcontrolError::OddSteps { steps: 3 })
        ));
    }

    #[test]
    fn tqa_needs_exactly_two_controls() {
        let three = crate::problem::fixtures::ghz3();
        assert_eq!(
            tqa(&three, &TqaConfig::default()).unwrap_err(),
            QcontrolError::ControlHamiltonianCount {
                method: "tqa",
                expected: 2,
                found: 3
            }
        );
        let h = qsim::models::weighted_zz(3, &[0.2, 0.5, 0.9]).unwrap();
        let one = crate::problem::ControlProblemParams {
            controls: vec![h.clone()],
            initial: qsim::StateVector::plus(3).unwrap(),
            objective: Objective::Energy { h },
            steps: 4,
            bounds: Default::default(),
            decoherence: None,
        }
        .check()
        .unwrap();
        assert!(matches!(
            tqa(&one, &TqaConfig::default()),
            Err(QcontrolError::ControlHamiltonianCount { found: 1, .. })
        ));
    }
}
