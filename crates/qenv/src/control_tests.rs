//! Tests of the control environment (included from control.rs).

use qsim::{C64, PropagatorKind};
use rayon::ThreadPoolBuilder;

use crate::presets::{self, TwoQubitObservables};
use crate::*;

/// `exp(-i a H)` for `H = c0 I + hx X + hy Y + hz Z`, applied to `psi` (analytic:
/// `e^{-i a c0} (cos(a r) I - i sin(a r) n.sigma)`, `r = |h|`), independent of qsim.
fn rotate(psi: [C64; 2], a: f64, c0: f64, hx: f64, hy: f64, hz: f64) -> [C64; 2] {
    let r = (hx * hx + hy * hy + hz * hz).sqrt();
    let (cs, sn) = ((a * r).cos(), (a * r).sin());
    let i = C64::new(0.0, 1.0);
    let (nx, ny, nz) = (hx / r, hy / r, hz / r);
    let u00 = cs - i * sn * nz;
    let u11 = cs + i * sn * nz;
    let u01 = -i * sn * C64::new(nx, -ny);
    let u10 = -i * sn * C64::new(nx, ny);
    let phase = (-i * a * c0).exp();
    [
        phase * (u00 * psi[0] + u01 * psi[1]),
        phase * (u10 * psi[0] + u11 * psi[1]),
    ]
}

fn bloch_xz(psi: [C64; 2]) -> [f64; 2] {
    let x = 2.0 * (psi[0].conj() * psi[1]).re;
    let z = psi[0].norm_sqr() - psi[1].norm_sqr();
    [x, z]
}

fn fidelity2(a: [C64; 2], b: &[C64]) -> f64 {
    (a[0].conj() * b[0] + a[1].conj() * b[1]).norm_sqr()
}

fn env(params: &EnvParams) -> ControlEnv {
    ControlEnv::new(params.check().unwrap()).unwrap()
}

const ACTIONS: [f64; 20] = [
    0.3, -1.2, 2.5, 4.9, -3.3, 0.0, 1.1, -0.7, 3.9, -4.4, 0.25, 2.2, -2.9, 1.7, -0.1, 4.0, -5.0,
    0.6, 3.3, -1.9,
];

#[test]
fn one_qubit_d0_reproduces_analytic_rotations_observations_and_rewards() {
    let mut e = env(&presets::single_qubit(0.0));
    let obs = e.reset(1).unwrap();
    assert_eq!(obs, vec![0.0, 1.0]); // |0>: <sx> = 0, <sz> = 1
    let target = [
        C64::new(1.0 / 3f64.sqrt(), 0.0),
        C64::new((2.0f64 / 3.0).sqrt(), 0.0),
    ];
    let o_star = bloch_xz(target);
    let dist = |o: [f64; 2]| ((o[0] - o_star[0]).powi(2) + (o[1] - o_star[1]).powi(2)).sqrt();
    let mut psi = [C64::new(1.0, 0.0), C64::new(0.0, 0.0)];
    for (k, &a) in ACTIONS.iter().enumerate() {
        let before = bloch_xz(psi);
        // eq. 9: H0 = -1/2 sz + 2 sx at odd t (k even), H1 = -1/2 sz - 2 sx.
        let hx = if k % 2 == 0 { 2.0 } else { -2.0 };
        psi = rotate(psi, a, 0.0, hx, 0.0, -0.5);
        let step = e.step(&[a]).unwrap();
        let amps = e.state().unwrap().amplitudes();
        assert!((amps[0] - psi[0]).norm() < 1e-10 && (amps[1] - psi[1]).norm() < 1e-10);
        let o = bloch_xz(psi);
        assert!((step.observation[0] as f64 - o[0]).abs() < 1e-6);
        assert!((step.observation[1] as f64 - o[1]).abs() < 1e-6);
        let expected = 10.0 * (dist(before) - dist(o));
        assert!(
            (step.reward - expected).abs() < 1e-9,
            "{} vs {expected}",
            step.reward
        );
        assert_eq!(step.info.t, k + 1);
        assert_eq!(step.terminated, k == 19);
        assert!(!step.truncated);
        let f = step.info.privileged.fidelity.unwrap();
        assert!((f - fidelity2(psi, &target)).abs() < 1e-10);
        assert_eq!(step.info.privileged.energy, None);
    }
    assert!(e.is_done());
}

#[test]
fn target_observation_equals_o_star_and_zero_action_gives_zero_reward() {
    let mut params = presets::single_qubit(0.0);
    params.initial = params.target.clone().unwrap();
    params.observation.goal_conditioned = true;
    let mut e = env(&params);
    assert_eq!(e.spec().obs_dim, 4);
    let obs = e.reset(3).unwrap();
    assert_eq!(&obs[..2], &obs[2..]);
    // Analytic: (|0> + sqrt2|1>)/sqrt3 has <sx> = 2 sqrt2/3, <sz> = 1/3 - 2/3.
    let o_star = e.target_observation();
    assert!((o_star[0] - 2.0 * 2f64.sqrt() / 3.0).abs() < 1e-12);
    assert!((o_star[1] + 1.0 / 3.0).abs() < 1e-12);
    assert!((e.privileged().fidelity.unwrap() - 1.0).abs() < 1e-12);
    let step = e.step(&[0.0]).unwrap();
    assert_eq!(step.reward, 0.0);
    // A move away from the target is penalised: distance grows from 0.
    let step = e.step(&[1.0]).unwrap();
    assert!(step.reward < -0.1, "{}", step.reward);
}

#[test]
fn reward_sign_follows_distance_and_scale_is_sigma() {
    // From |0>, o = (0, 1), |o - o*| = sqrt(8/9 + 16/9) = 2 sqrt(6)/3 (analytic). A short
    // H0 pulse rotates towards +x, i.e. towards the target: positive reward.
    for (sigma, a) in [(10.0, 0.1), (2.0, 0.1), (10.0, -0.3)] {
        let mut params = presets::single_qubit(0.0);
        params.reward = RewardParams::StateTransfer { sigma };
        let mut e = env(&params);
        e.reset(0).unwrap();
        let step = e.step(&[a]).unwrap();
        let o = e.last_measurement().values.clone();
        let o_star = e.target_observation();
        let d1 = ((o[0] - o_star[0]).powi(2) + (o[1] - o_star[1]).powi(2)).sqrt();
        let d0 = 2.0 * 6f64.sqrt() / 3.0;
        assert!((step.reward - sigma * (d0 - d1)).abs() < 1e-9);
        assert_eq!(step.reward > 0.0, d1 < d0);
        if a > 0.0 {
            assert!(step.reward > 0.0);
        }
    }
}

#[test]
fn perturbed_one_qubit_matches_analytic_rotation_with_given_perturbation() {
    // H~ = [[0.3, 0.2 + 0.7i], [0.2 - 0.7i, 0.9]] = 0.6 I + 0.2 X - 0.7 Y - 0.3 Z.
    let pert = MatrixSpec {
        re: vec![0.3, 0.2, 0.2, 0.9],
        im: vec![0.0, 0.7, -0.7, 0.0],
    };
    let d = 0.5;
    let mut params = presets::single_qubit(d);
    params.perturbation = PerturbationMode::Fixed {
        matrices: vec![pert.clone(), pert],
    };
    let mut e = env(&params);
    assert_eq!(e.propagator_kinds()[0], PropagatorKind::Eigen);
    e.reset(11).unwrap();
    let mut psi = [C64::new(1.0, 0.0), C64::new(0.0, 0.0)];
    for (k, &a) in ACTIONS.iter().enumerate() {
        let hx = if k % 2 == 0 { 2.0 } else { -2.0 };
        psi = rotate(psi, a, d * 0.6, hx + d * 0.2, d * -0.7, -0.5 + d * -0.3);
        e.step(&[a]).unwrap();
        let f = fidelity2(psi, e.state().unwrap().amplitudes());
        assert!((f - 1.0).abs() < 1e-10, "step {k}: {f}");
    }
}

#[test]
fn two_qubit_target_and_observation_sets() {
    // NumPy reference (run here):
    //   H = -0.5 kron(Z,Z) - kron(X,I) - kron(I,X); w, v = eigh(H); g = v[:, 0]
    //   |<++|g>|^2 = 0.9850712500726662; o* on O = [0.9701425001453321, 0,
    //   0.9701425001453321, 0, 1.0, 0.24253562503633333].
    let mut e = env(&presets::two_qubit(0.0, TwoQubitObservables::O));
    let obs = e.reset(0).unwrap();
    assert_eq!(obs.len(), 6);
    let expected = [
        0.9701425001453321,
        0.0,
        0.9701425001453321,
        0.0,
        1.0,
        0.24253562503633333,
    ];
    for (o, x) in e.target_observation().iter().zip(expected) {
        assert!((o - x).abs() < 1e-9, "{o} vs {x}");
    }
    let f = e.privileged().fidelity.unwrap();
    assert!((f - 0.9850712500726662).abs() < 1e-9);
    // |++>: <x1> = <x2> = <x1x2> = 1, the rest 0.
    assert_eq!(obs, vec![1.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
    assert_eq!(e.spec().horizon, 20);
    for (set, dim) in [
        (TwoQubitObservables::O1, 4),
        (TwoQubitObservables::O2, 5),
        (TwoQubitObservables::O3, 6),
        (TwoQubitObservables::O4, 8),
    ] {
        let cfg = presets::two_qubit(0.01, set).check().unwrap();
        assert_eq!(cfg.spec().obs_dim, dim);
    }
    // At d = 0 both two-qubit Hamiltonians avoid dense diagonalisation.
    let kinds = e.propagator_kinds();
    assert_eq!(kinds[0], PropagatorKind::Diagonal);
    assert_eq!(kinds[1], PropagatorKind::LocalRotations);
}

/// Dense diagonal of `sum w_jk z_j z_k`, written independently of qsim
/// (qubit 1 = most significant bit).
fn zz_diag(n: usize, w: &[f64]) -> Vec<f64> {
    (0..1usize << n)
        .map(|idx| {
            let s = |j: usize| 1.0 - 2.0 * ((idx >> (n - 1 - j)) & 1) as f64;
            let mut e = 0.0;
            let mut k = 0;
            for a in 0..n {
                for b in a + 1..n {
                    e += w[k] * s(a) * s(b);
                    k += 1;
                }
            }
            e
        })
        .collect()
}

fn zz_expectations(n: usize, amps: &[C64]) -> Vec<f64> {
    let mut out = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            out.push(
                amps.iter()
                    .enumerate()
                    .map(|(idx, z)| {
                        let s = |j: usize| 1.0 - 2.0 * ((idx >> (n - 1 - j)) & 1) as f64;
                        z.norm_sqr() * s(a) * s(b)
                    })
                    .sum(),
            );
        }
    }
    out
}

#[test]
fn qaoa_energy_from_the_zz_observations_equals_dense_h0() {
    for n in [6, 10] {
        let mut params = presets::qaoa(n, 5, 0.0, 42);
        params.observation.mask = Mask::None;
        let cfg = params.check().unwrap();
        let w = cfg.problem_weights().unwrap().to_vec();
        assert_eq!(w.len(), n * (n - 1) / 2);
        let diag = zz_diag(n, &w);
        let emin = diag.iter().cloned().fold(f64::INFINITY, f64::min);
        let emax = diag.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let bounds = cfg.energy_bounds().unwrap();
        assert!((bounds.min - emin).abs() < 1e-9 && (bounds.max - emax).abs() < 1e-9);
        let mut e = ControlEnv::new(cfg).unwrap();
        assert_eq!(e.spec().obs_dim, n * (n - 1) / 2);
        e.reset(5).unwrap();
        for &a in &ACTIONS[..10] {
            let step = e.step(&[a]).unwrap();
            let dense: f64 = e
                .state()
                .unwrap()
                .amplitudes()
                .iter()
                .zip(&diag)
                .map(|(z, d)| z.norm_sqr() * d)
                .sum();
            let from_obs: f64 = e
                .last_measurement()
                .values
                .iter()
                .zip(&w)
                .map(|(o, w)| o * w)
                .sum();
            assert!((from_obs - dense).abs() < 1e-9, "{from_obs} vs {dense}");
            let p = step.info.privileged;
            assert!((p.energy.unwrap() - dense).abs() < 1e-9);
            let r = 1.0 - (dense - emin) / (emax - emin);
            assert!((p.approximation_ratio.unwrap() - r).abs() < 1e-9);
            assert_eq!(p.fidelity, None);
        }
    }
}

#[test]
fn final_measurement_decides_what_the_qaoa_return_telescopes_to() {
    // Summed rewards, by the algebra in the crate docs: the paper's rule gives
    // sigma (E9(o_1) - E15(o_11) + E6(o_10)); FullAfter gives sigma (E9(o_1) - E15(o_11)).
    // E9/E6/E15 computed here from the state vector, independently of the environment.
    let w = presets::qaoa6(0.0)
        .check()
        .unwrap()
        .problem_weights()
        .unwrap()
        .to_vec();
    let real: Vec<bool> = qsim::models::zz_pairs(6)
        .iter()
        .map(|pair| pair.second - pair.first <= 2)
        .collect();
    let energy = |v: &[f64], which: &dyn Fn(bool) -> bool| -> f64 {
        v.iter()
            .zip(&w)
            .zip(&real)
            .filter(|(_, r)| which(**r))
            .map(|((x, w), _)| x * w)
            .sum()
    };
    for fm in [
        FinalMeasurement::FullBeforeAndAfter,
        FinalMeasurement::FullAfter,
    ] {
        let mut params = presets::qaoa6(0.05);
        params.observation.final_measurement = fm;
        params.observation.estimator = Estimator::Shots {
            shots: 3,
            readout_error: 0.0,
        };
        let mut shots = Vec::new();
        let mut exact = params.clone();
        exact.observation.estimator = Estimator::Exact;
        let mut e = env(&exact);
        let mut counted = env(&params);
        for seed in 0..5 {
            e.reset(seed).unwrap();
            counted.reset(seed).unwrap();
            let first = zz_expectations(6, e.state().unwrap().amplitudes());
            let mut total = 0.0;
            let mut penultimate = Vec::new();
            for t in 0..10 {
                if t == 9 {
                    penultimate = zz_expectations(6, e.state().unwrap().amplitudes());
                }
                let a = ACTIONS[(3 * t + seed as usize) % 20];
                total += e.step(&[a]).unwrap().reward;
                shots.push(counted.step(&[a]).unwrap().info.shots_this_step);
            }
            let last = zz_expectations(6, e.state().unwrap().amplitudes());
            let telescoped = energy(&first, &|r| r) - energy(&last, &|_| true);
            let expected = match fm {
                FinalMeasurement::FullAfter => telescoped,
                _ => telescoped + energy(&penultimate, &|r| !r),
            };
            assert!(
                (total - 10.0 * expected).abs() < 1e-9,
                "{fm:?}: {total} vs {}",
                10.0 * expected
            );
        }
        // Shots of the last step: all 15 after, plus all 15 measured afresh before (paper).
        let last_shots = match fm {
            FinalMeasurement::FullAfter => 15 * 3,
            _ => 30 * 3,
        };
        for chunk in shots.chunks(10) {
            assert_eq!(chunk[..9], [9 * 3; 9]);
            assert_eq!(chunk[9], last_shots, "{fm:?}");
        }
    }
}

#[test]
fn qaoa6_masked_observations_and_rewards() {
    let cfg = presets::qaoa6(0.0).check().unwrap();
    // eq. 6-5: the real ones are (12)(23)(34)(45)(56)(13)(24)(35)(46), 9 of 15.
    let real: Vec<bool> = cfg.observation().real_mask().to_vec();
    assert_eq!(real.iter().filter(|&&r| r).count(), 9);
    let pairs = qsim::models::zz_pairs(6);
    for (pair, &r) in pairs.iter().zip(&real) {
        assert_eq!(r, pair.second - pair.first <= 2);
    }
    let w = cfg.problem_weights().unwrap().to_vec();
    let kinds;
    let mut noise = Vec::new();
    {
        let mut e = ControlEnv::new(cfg).unwrap();
        kinds = e.propagator_kinds();
        for seed in 0..200 {
            e.reset(seed).unwrap();
            for t in 0..10 {
                let before = zz_expectations(6, e.state().unwrap().amplitudes());
                let e_before = e.privileged().energy.unwrap();
                let a = ACTIONS[(t + seed as usize) % 20];
                let step = e.step(&[a]).unwrap();
                let after = zz_expectations(6, e.state().unwrap().amplitudes());
                let e9 = |v: &[f64]| -> f64 {
                    v.iter()
                        .zip(&w)
                        .zip(&real)
                        .filter(|(_, r)| **r)
                        .map(|((x, w), _)| x * w)
                        .sum()
                };
                if t < 9 {
                    let expected = 10.0 * (e9(&before) - e9(&after));
                    assert!((step.reward - expected).abs() < 1e-9);
                    for (i, &r) in real.iter().enumerate() {
                        let o = step.observation[i] as f64;
                        if r {
                            assert!((o - after[i]).abs() < 1e-6);
                        } else {
                            noise.push(o);
                        }
                    }
                } else {
                    // Last step: all 15 terms on both sides, i.e. the true <H0>.
                    let e_after = step.info.privileged.energy.unwrap();
                    assert!((step.reward - 10.0 * (e_before - e_after)).abs() < 1e-9);
                    assert!(step.terminated);
                    // ... and the last observation shows all 15 for real.
                    for (o, x) in step.observation.iter().zip(&after) {
                        assert!((*o as f64 - x).abs() < 1e-6);
                    }
                }
            }
        }
    }
    assert_eq!(kinds[0], PropagatorKind::Diagonal);
    assert_eq!(kinds[1], PropagatorKind::LocalRotations);
    // U(-1, 1): mean 0 (sd 1/sqrt(3 n)), E[x^2] = 1/3 (sd sqrt(4/45 / n)); 5-sigma bounds.
    let n = noise.len() as f64;
    assert_eq!(noise.len(), 200 * 9 * 6);
    assert!(noise.iter().all(|x| (-1.0..1.0).contains(x)));
    let mean = noise.iter().sum::<f64>() / n;
    let m2 = noise.iter().map(|x| x * x).sum::<f64>() / n;
    assert!(mean.abs() < 5.0 / (3.0 * n).sqrt(), "mean {mean}");
    assert!(
        (m2 - 1.0 / 3.0).abs() < 5.0 * (4.0 / 45.0 / n).sqrt(),
        "m2 {m2}"
    );
    assert!(noise.iter().any(|&x| x < -0.9) && noise.iter().any(|&x| x > 0.9));
}

#[test]
fn finite_shot_estimates_are_unbiased_with_binomial_variance() {
    // State (|0> + sqrt2|1>)/sqrt3: <sx> = 2 sqrt2/3, <sz> = -1/3 (analytic).
    let shots = 100u64;
    let exact = [2.0 * 2f64.sqrt() / 3.0, -1.0 / 3.0];
    for readout_error in [0.0, 0.1] {
        let mut params = presets::single_qubit(0.0);
        params.initial = params.target.clone().unwrap();
        params.observation.estimator = Estimator::Shots {
            shots,
            readout_error,
        };
        let mut e = env(&params);
        let m = 4000;
        let mut sum = [0.0; 2];
        let mut sum2 = [0.0; 2];
        for seed in 0..m {
            let obs = e.reset(seed).unwrap();
            for i in 0..2 {
                let v = obs[i] as f64;
                sum[i] += v;
                sum2[i] += v * v;
                // Estimates are multiples of 2/S in [-1, 1].
                let k = (v + 1.0) * shots as f64 / 2.0;
                assert!((k - k.round()).abs() < 1e-4 && (-1.0..=1.0).contains(&v));
            }
        }
        assert_eq!(e.shots_total(), 2 * shots * m);
        for i in 0..2 {
            // Weight-1 strings: readout damps the mean by (1 - 2 eps).
            let mu = (1.0 - 2.0 * readout_error) * exact[i];
            let var = (1.0 - mu * mu) / shots as f64;
            let mean = sum[i] / m as f64;
            let sample_var = sum2[i] / m as f64 - mean * mean;
            assert!(
                (mean - mu).abs() < 4.0 * (var / m as f64).sqrt(),
                "mean {mean} vs {mu}"
            );
            // Relative sd of a sample variance is about sqrt(2/m) = 2.2%; allow 12%.
            assert!(
                (sample_var / var - 1.0).abs() < 0.12,
                "var {sample_var} vs {var}"
            );
        }
    }
}

#[test]
fn shots_are_counted_per_step_episode_and_total() {
    // 4-qubit QAOA: 6 pairs, real when k - j <= 2: 5 real, (1,4) masked.
    let s = 7;
    let mut params = presets::qaoa(4, 2, 0.0, 1);
    params.observation.estimator = Estimator::Shots {
        shots: s,
        readout_error: 0.0,
    };
    let mut e = env(&params);
    e.reset(0).unwrap();
    assert_eq!(e.shots_episode(), 5 * s);
    let mut per_step = Vec::new();
    for _ in 0..4 {
        let step = e.step(&[0.4]).unwrap();
        per_step.push(step.info.shots_this_step);
        assert_eq!(step.info.shots_episode, e.shots_episode());
    }
    // The last step measures all 6 before and after the action.
    assert_eq!(per_step, vec![5 * s, 5 * s, 5 * s, 12 * s]);
    assert_eq!(e.shots_episode(), 32 * s);
    e.reset(1).unwrap();
    assert_eq!(e.shots_episode(), 5 * s);
    assert_eq!(e.shots_total(), 37 * s);
    // Exact observations cost nothing.
    let mut e = env(&presets::qaoa6(0.0));
    e.reset(0).unwrap();
    assert_eq!(e.step(&[1.0]).unwrap().info.shots_this_step, 0);
    assert_eq!(e.shots_total(), 0);
}

fn run_episode(e: &mut ControlEnv, seed: u64) -> (Vec<Vec<f32>>, Vec<f64>, Vec<C64>) {
    let mut obs = vec![e.reset(seed).unwrap()];
    let mut rewards = Vec::new();
    for t in 0..e.spec().horizon {
        let step = e.step(&[ACTIONS[t % 20]]).unwrap();
        obs.push(step.observation);
        rewards.push(step.reward);
    }
    (obs, rewards, e.state().unwrap().amplitudes().to_vec())
}

#[test]
fn same_seed_same_episode_different_seed_different_perturbation() {
    let mut params = presets::two_qubit(0.1, TwoQubitObservables::O);
    params.observation.mask = Mask::MaskedFraction {
        fraction: 0.5,
        seed: 3,
    };
    params.observation.estimator = Estimator::Shots {
        shots: 50,
        readout_error: 0.02,
    };
    let cfg = params.check().unwrap();
    let mut a = ControlEnv::new(cfg.clone()).unwrap();
    let mut b = ControlEnv::new(cfg).unwrap();
    let ra = run_episode(&mut a, 17);
    assert_eq!(ra, run_episode(&mut b, 17));
    // Replaying on the same environment reproduces it too.
    assert_eq!(ra, run_episode(&mut a, 17));
    let rc = run_episode(&mut b, 18);
    assert_ne!(ra.2, rc.2);
}

#[test]
fn fixed_perturbation_is_shared_by_all_trajectories_fresh_is_not() {
    let mut params = presets::single_qubit(0.5);
    params.perturbation = PerturbationMode::FixedSeed { seed: 9 };
    let mut e = env(&params);
    let first = run_episode(&mut e, 1).2;
    assert_eq!(first, run_episode(&mut e, 2).2);
    // The nominal (d = 0) dynamics differ: the perturbation is really applied.
    let nominal = run_episode(&mut env(&presets::single_qubit(0.0)), 1).2;
    assert!((first[0] - nominal[0]).norm() > 1e-3);
    let mut fresh = env(&presets::single_qubit(0.5));
    assert_ne!(run_episode(&mut fresh, 1).2, run_episode(&mut fresh, 2).2);
}

#[test]
fn a_strength_spread_draws_each_trajectorys_d_and_keeps_its_pair() {
    let mut params = presets::two_qubit(0.2, TwoQubitObservables::O);
    params.delta_low = Some(0.05);
    let mut spread = env(&params);
    let mut strengths = Vec::new();
    for seed in 0..200 {
        spread.reset(seed).unwrap();
        strengths.push(spread.strength());
    }
    assert!(strengths.iter().all(|d| (0.05..0.2).contains(d)));
    let (lo, hi) = strengths
        .iter()
        .fold((1.0f64, 0.0f64), |(l, h), &d| (l.min(d), h.max(d)));
    // 200 uniform draws: the extreme ones lie within 0.01 of the ends with probability
    // above 1 - 2 (1 - 0.01/0.15)^200 > 0.999998.
    assert!(lo < 0.06 && hi > 0.19, "{lo} {hi}");
    // The trajectory is the fixed-d one at the drawn strength: same seed, same pair.
    for seed in [3, 11] {
        let spread_run = run_episode(&mut spread, seed);
        let d = spread.strength();
        let fixed_run = run_episode(
            &mut env(&presets::two_qubit(d, TwoQubitObservables::O)),
            seed,
        );
        assert_eq!(spread_run, fixed_run);
        let other = run_episode(
            &mut env(&presets::two_qubit(0.2, TwoQubitObservables::O)),
            seed,
        );
        assert_ne!(spread_run.2, other.2);
    }
    // Power 2: density 2 (d - low) / (high - low)^2, so P(d > midpoint) = 1 - 1/4 = 3/4;
    // over 400 draws the share has std 0.022, and [0.65, 0.85] is 4.6 std either side.
    params.delta_power = 2.0;
    let mut skewed = env(&params);
    let mut upper = 0;
    for seed in 0..400 {
        skewed.reset(seed).unwrap();
        let d = skewed.strength();
        assert!((0.05..0.2).contains(&d), "{d}");
        upper += usize::from(d > 0.125);
    }
    assert!(
        (260..=340).contains(&upper),
        "{upper} of 400 above the midpoint"
    );
    // Same seed, same u: the skewed strength is the uniform one mapped by u -> u^(1/2).
    skewed.reset(7).unwrap();
    spread.reset(7).unwrap();
    let u = (spread.strength() - 0.05) / 0.15;
    assert!((skewed.strength() - (0.05 + 0.15 * u.sqrt())).abs() < 1e-12);
    params.delta_power = 1.0;
    // A degenerate spread is the fixed strength.
    params.delta_low = Some(0.2);
    assert_eq!(
        run_episode(&mut env(&params), 5),
        run_episode(
            &mut env(&presets::two_qubit(0.2, TwoQubitObservables::O)),
            5
        )
    );
}

#[test]
fn random_states_per_trajectory_for_the_generalisation_test() {
    let mut e = env(&presets::single_qubit_random_states(0.1));
    let mut seen = Vec::new();
    for seed in 0..20 {
        e.reset(seed).unwrap();
        let psi = e.state().unwrap().amplitudes().to_vec();
        let target = e.target().unwrap().amplitudes().to_vec();
        for z in psi.iter().chain(&target) {
            // eq. 10-11: alpha ~ U(0,1), beta = sqrt(1 - alpha^2): real, non-negative.
            assert!(z.im.abs() < 1e-15 && z.re >= 0.0);
        }
        let o_star = e.target_observation();
        let [x, z] = bloch_xz([target[0], target[1]]);
        assert!((o_star[0] - x).abs() < 1e-12 && (o_star[1] - z).abs() < 1e-12);
        seen.push(psi[0].re);
    }
    seen.sort_by(f64::total_cmp);
    seen.dedup();
    assert_eq!(seen.len(), 20);
}

#[test]
fn spin_chain_at_ten_qubits() {
    let mut e = env(&presets::spin_chain(10, 3, 0.0));
    assert_eq!(e.spec().obs_dim, 2 * 10 + 2 * 9);
    e.reset(0).unwrap();
    for &a in &ACTIONS[..6] {
        let step = e.step(&[a]).unwrap();
        let f = step.info.privileged.fidelity.unwrap();
        assert!((0.0..=1.0 + 1e-12).contains(&f));
        assert!((e.state().unwrap().norm() - 1.0).abs() < 1e-10);
    }
}

#[test]
fn bad_actions_are_typed_errors_and_leave_the_env_usable() {
    let mut e = env(&presets::single_qubit(0.0));
    assert_eq!(e.step(&[0.1]).unwrap_err(), QenvError::NotReset);
    e.reset(0).unwrap();
    let before = e.state().cloned();
    assert!(matches!(
        e.step(&[f64::NAN]),
        Err(QenvError::NonFiniteAction { index: 0, .. })
    ));
    assert!(matches!(
        e.step(&[f64::INFINITY]),
        Err(QenvError::NonFiniteAction { .. })
    ));
    assert_eq!(
        e.step(&[]).unwrap_err(),
        QenvError::ActionLength {
            expected: 1,
            found: 0
        }
    );
    assert!(matches!(
        e.step(&[1.0, 2.0]),
        Err(QenvError::ActionLength { .. })
    ));
    assert_eq!(e.state(), before.as_ref());
    assert_eq!(e.t(), 0);
    for _ in 0..20 {
        e.step(&[0.2]).unwrap();
    }
    assert_eq!(
        e.step(&[0.2]).unwrap_err(),
        QenvError::EpisodeEnded { t: 20 }
    );
    e.reset(1).unwrap();
    assert_eq!(e.step(&[0.2]).unwrap().info.t, 1);

    // Out of bounds: Error policy rejects, Clip applies the bound.
    let mut params = presets::single_qubit(0.0);
    params.bounds_policy = BoundsPolicy::Error;
    let mut strict = env(&params);
    strict.reset(0).unwrap();
    assert!(matches!(
        strict.step(&[5.5]),
        Err(QenvError::ActionOutOfBounds { .. })
    ));
    let at_bound = strict.step(&[5.0]).unwrap().observation;
    let mut clip = env(&presets::single_qubit(0.0));
    clip.reset(0).unwrap();
    assert_eq!(clip.step(&[7.5]).unwrap().observation, at_bound);
}

fn check_err(params: &EnvParams) -> QenvError {
    params.check().unwrap_err()
}

#[test]
fn bad_configurations_are_typed_errors() {
    let base = presets::single_qubit(0.1);
    let mut p = base.clone();
    p.delta = -0.1;
    assert_eq!(check_err(&p), QenvError::InvalidDelta { delta: -0.1 });
    p.delta = f64::NAN;
    assert!(matches!(check_err(&p), QenvError::InvalidDelta { .. }));
    for low in [-0.1, 0.2, f64::NAN] {
        let mut p = base.clone();
        p.delta_low = Some(low);
        assert!(matches!(
            check_err(&p),
            QenvError::InvalidDeltaRange {
                reason: "needs 0 <= low <= delta",
                ..
            }
        ));
    }
    let mut p = base.clone();
    p.delta_low = Some(0.0);
    p.perturbation = PerturbationMode::FixedSeed { seed: 1 };
    assert!(matches!(check_err(&p), QenvError::InvalidDeltaRange { .. }));
    for power in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let mut p = base.clone();
        p.delta_low = Some(0.0);
        p.delta_power = power;
        assert!(matches!(
            check_err(&p),
            QenvError::InvalidDeltaPower {
                reason: "must be finite and > 0",
                ..
            }
        ));
    }
    // A law without a spread would silently do nothing: refused.
    let mut p = base.clone();
    p.delta_power = 2.0;
    let e = check_err(&p);
    assert!(e.to_string().contains("delta_low"), "{e}");

    for fraction in [-0.1, 1.5, f64::NAN] {
        let mut p = presets::qaoa6(0.0);
        p.observation.mask = Mask::MaskedFraction { fraction, seed: 0 };
        assert!(matches!(
            check_err(&p),
            QenvError::InvalidMaskedFraction { .. }
        ));
    }
    let mut p = base.clone();
    p.observation.mask = Mask::RealIndices { indices: vec![2] };
    assert_eq!(
        check_err(&p),
        QenvError::MaskIndexOutOfRange { index: 2, len: 2 }
    );

    let mut p = base.clone();
    p.observation.estimator = Estimator::Shots {
        shots: 0,
        readout_error: 0.0,
    };
    assert_eq!(
        check_err(&p),
        QenvError::InvalidShots {
            shots: 0,
            max: crate::MAX_SHOTS
        }
    );
    p.observation.estimator = Estimator::Shots {
        shots: u64::MAX,
        readout_error: 0.0,
    };
    assert!(matches!(check_err(&p), QenvError::InvalidShots { .. }));
    let mut identity = base.clone();
    identity.observation.observables = vec!["X".into(), "I".into()];
    identity.observation.mask = crate::Mask::None;
    assert_eq!(
        check_err(&identity),
        QenvError::IdentityObservable { label: "I".into() }
    );
    p.observation.estimator = Estimator::Shots {
        shots: 10,
        readout_error: 0.6,
    };
    assert!(matches!(
        check_err(&p),
        QenvError::InvalidReadoutError { .. }
    ));

    let mut p = presets::two_qubit(0.0, TwoQubitObservables::O);
    p.observation.observables.push("Z3".into());
    assert!(matches!(
        check_err(&p),
        QenvError::InvalidObservable {
            source: qsim::QsimError::QubitOutOfRange { .. },
            ..
        }
    ));
    let mut p = base.clone();
    p.observation.observables = vec!["Q".into()];
    assert!(matches!(check_err(&p), QenvError::InvalidObservable { .. }));
    p.observation.observables.clear();
    assert_eq!(check_err(&p), QenvError::EmptyObservables);

    let mut p = base.clone();
    p.target = Some(StateSpec::Amplitudes {
        re: vec![1.0, 0.0, 0.0, 0.0],
        im: vec![],
    });
    assert_eq!(
        check_err(&p),
        QenvError::WrongLength {
            what: "state amplitudes",
            expected: 2,
            found: 4
        }
    );
    p.target = None;
    assert!(matches!(check_err(&p), QenvError::MissingTarget { .. }));

    let mut p = base.clone();
    p.steps = 0;
    assert_eq!(check_err(&p), QenvError::InvalidSteps { steps: 0 });
    p.steps = usize::MAX;
    assert_eq!(check_err(&p), QenvError::InvalidSteps { steps: usize::MAX });
    p.steps = crate::MAX_STEPS + 1;
    assert_eq!(
        check_err(&p),
        QenvError::InvalidSteps {
            steps: crate::MAX_STEPS + 1
        }
    );
    p.steps = crate::MAX_STEPS;
    assert!(!matches!(p.check(), Err(QenvError::InvalidSteps { .. })));
    let mut p = base.clone();
    p.controls.clear();
    assert_eq!(check_err(&p), QenvError::NoControls);
    let mut p = base.clone();
    p.n_qubits = 0;
    assert!(matches!(check_err(&p), QenvError::InvalidQubitCount { .. }));
    let mut p = presets::spin_chain(13, 2, 0.1);
    p.target = Some(StateSpec::Plus);
    assert!(matches!(
        check_err(&p),
        QenvError::InvalidQubitCount {
            max: MAX_DENSE_QUBITS,
            ..
        }
    ));
    // Absurd qubit counts from the presets fail at check, without allocating.
    for params in [
        presets::qaoa(usize::MAX, 5, 0.0, 1),
        presets::spin_chain(1 << 40, 5, 0.0),
    ] {
        assert!(matches!(
            check_err(&params),
            QenvError::InvalidQubitCount { .. }
        ));
    }
    assert!(matches!(
        HamiltonianSpec::TransverseField.build(200),
        Err(QenvError::InvalidQubitCount { .. })
    ));
    let mut p = base.clone();
    p.action_low = 5.0;
    assert!(matches!(check_err(&p), QenvError::InvalidBounds { .. }));
    let mut p = base.clone();
    p.reward = RewardParams::StateTransfer { sigma: 0.0 };
    assert!(matches!(check_err(&p), QenvError::InvalidSigma { .. }));
    // Finite but beyond any physical scale: refused before a return overflows.
    p.reward = RewardParams::StateTransfer { sigma: 1e300 };
    assert!(matches!(check_err(&p), QenvError::InvalidSigma { .. }));
    let huge = HamiltonianSpec::PauliSum {
        terms: vec![PauliTermSpec {
            coeff: 1e300,
            label: "Z".to_owned(),
        }],
    };
    assert!(matches!(
        huge.build(1),
        Err(QenvError::CoefficientTooLarge { .. })
    ));
    let mut p = presets::qaoa6(0.0);
    p.reward = RewardParams::ObservedEnergy {
        sigma: 10.0,
        weights: vec![1.0; 3],
    };
    assert!(matches!(check_err(&p), QenvError::WrongLength { .. }));
    let mut p = presets::qaoa6(0.0);
    p.controls[0] = HamiltonianSpec::WeightedZz { weights: vec![0.5] };
    assert!(matches!(check_err(&p), QenvError::WrongLength { .. }));
    let mut p = base.clone();
    p.perturbation = PerturbationMode::Fixed {
        matrices: vec![
            MatrixSpec {
                re: vec![1.0],
                im: vec![0.0],
            },
            MatrixSpec {
                re: vec![0.0; 4],
                im: vec![0.0; 4],
            },
        ],
    };
    assert!(matches!(check_err(&p), QenvError::WrongLength { .. }));
    // A non-Hermitian "perturbation" is rejected by qsim.
    p.perturbation = PerturbationMode::Fixed {
        matrices: vec![
            MatrixSpec {
                re: vec![0.0, 1.0, 0.0, 0.0],
                im: vec![0.0; 4],
            },
            MatrixSpec {
                re: vec![0.0; 4],
                im: vec![0.0; 4],
            },
        ],
    };
    assert!(matches!(
        check_err(&p),
        QenvError::Qsim(qsim::QsimError::NotHermitian { .. })
    ));
}

#[test]
fn masked_fraction_picks_a_fixed_subset() {
    let mut p = presets::qaoa6(0.0);
    p.observation.mask = Mask::MaskedFraction {
        fraction: 0.4,
        seed: 5,
    };
    let a = p.check().unwrap();
    let b = p.check().unwrap();
    assert_eq!(a.observation().n_real(), 9);
    assert_eq!(a.observation().real_mask(), b.observation().real_mask());
}

/// The batch's observations and rewards on `threads` threads (0: on the calling thread,
/// not parallel).
fn batch_run(cfg: &EnvConfig, seeds: &[u64], threads: usize) -> Vec<(Vec<f32>, f64)> {
    let pool = ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .unwrap();
    pool.install(|| {
        let mut batch = BatchEnv::new(cfg, seeds.len())
            .unwrap()
            .with_parallel(threads > 0);
        let mut out: Vec<(Vec<f32>, f64)> = batch
            .reset(seeds)
            .unwrap()
            .into_iter()
            .map(|o| (o, 0.0))
            .collect();
        for t in 0..cfg.horizon() {
            let actions: Vec<Vec<f64>> = (0..seeds.len())
                .map(|i| vec![ACTIONS[(t + i) % 20]])
                .collect();
            for step in batch.step(&actions).unwrap() {
                out.push((step.observation, step.reward));
            }
        }
        out
    })
}

#[test]
fn batch_is_reproducible_for_any_thread_count_and_matches_single_envs() {
    let mut params = presets::qaoa6(0.05);
    params.observation.estimator = Estimator::Shots {
        shots: 20,
        readout_error: 0.0,
    };
    let cfg = params.check().unwrap();
    let seeds: Vec<u64> = (100..108).collect();
    let one = batch_run(&cfg, &seeds, 1);
    assert_eq!(one, batch_run(&cfg, &seeds, 2));
    assert_eq!(one, batch_run(&cfg, &seeds, 3));
    assert_eq!(
        one,
        batch_run(&cfg, &seeds, 0),
        "stepped on the calling thread"
    );
    // Environment 3 of the batch is the single environment with seed 103.
    let mut e = ControlEnv::new(cfg).unwrap();
    let first = e.reset(103).unwrap();
    assert_eq!(first, one[3].0);
    for t in 0..10 {
        let step = e.step(&[ACTIONS[(t + 3) % 20]]).unwrap();
        assert_eq!((step.observation, step.reward), one[8 + 8 * t + 3]);
    }
}

#[test]
fn batch_bad_input_leaves_every_env_unchanged() {
    let cfg = presets::single_qubit(0.1).check().unwrap();
    assert_eq!(BatchEnv::new(&cfg, 0).unwrap_err(), QenvError::EmptyBatch);
    let mut batch = BatchEnv::new(&cfg, 3).unwrap();
    assert_eq!(batch.len(), 3);
    assert!(matches!(
        batch.reset(&[1, 2]),
        Err(QenvError::BatchLength { .. })
    ));
    batch.reset(&[1, 2, 3]).unwrap();
    let states: Vec<_> = batch.envs().iter().map(|e| e.state().cloned()).collect();
    let bad = vec![vec![0.1], vec![f64::NAN], vec![0.3]];
    assert!(matches!(
        batch.step(&bad),
        Err(QenvError::NonFiniteAction { .. })
    ));
    assert!(matches!(
        batch.step(&[vec![0.1]]),
        Err(QenvError::BatchLength { .. })
    ));
    for (e, s) in batch.envs().iter().zip(&states) {
        assert_eq!(e.state(), s.as_ref());
        assert_eq!(e.t(), 0);
    }
    assert!(matches!(
        batch.step_durations(&[0.1, 0.2, f64::INFINITY]),
        Err(QenvError::NonFiniteAction { .. })
    ));
    assert!(batch.envs().iter().all(|e| e.t() == 0));
    let steps = batch.step(&[vec![0.1], vec![0.2], vec![0.3]]).unwrap();
    assert_eq!(steps.len(), 3);
    // The flat form is the same operation: a twin batch stepped with it agrees.
    let mut twin = BatchEnv::new(&cfg, 3).unwrap();
    twin.reset(&[1, 2, 3]).unwrap();
    let flat = twin.step_durations(&[0.1, 0.2, 0.3]).unwrap();
    for (a, b) in steps.iter().zip(&flat) {
        assert_eq!((&a.observation, a.reward), (&b.observation, b.reward));
    }
    assert!(batch.privileged().iter().all(|p| p.fidelity.is_some()));
}

#[test]
fn batch_partial_reset_and_step_leave_the_others_alone() {
    let cfg = presets::single_qubit(0.1).check().unwrap();
    let mut batch = BatchEnv::new(&cfg, 3).unwrap();
    batch.reset(&[1, 2, 3]).unwrap();
    batch.step_durations(&[0.1, 0.2, 0.3]).unwrap();
    // Only environment 1 restarts, with seed 7: it is then the single environment reset
    // with seed 7; environments 0 and 2 keep their state and clock.
    let before: Vec<_> = batch.envs().iter().map(|e| e.state().cloned()).collect();
    let first = batch.reset_some(&[None, Some(7), None]).unwrap();
    let mut single = ControlEnv::new(cfg.clone()).unwrap();
    assert_eq!(first, vec![None, Some(single.reset(7).unwrap()), None]);
    assert_eq!(
        batch.envs().iter().map(ControlEnv::t).collect::<Vec<_>>(),
        [1, 0, 1]
    );
    assert_eq!(batch.envs()[0].state(), before[0].as_ref());
    assert_eq!(batch.envs()[2].state(), before[2].as_ref());
    // Stepping only environment 1 moves it alone, exactly as the single environment.
    let steps = batch.step_some(&[None, Some(vec![0.4]), None]).unwrap();
    let reference = single.step(&[0.4]).unwrap();
    assert!(steps[0].is_none() && steps[2].is_none());
    let s1 = steps[1].as_ref().unwrap();
    assert_eq!(
        (&s1.observation, s1.reward),
        (&reference.observation, reference.reward)
    );
    assert_eq!(
        batch.envs().iter().map(ControlEnv::t).collect::<Vec<_>>(),
        [1, 1, 1]
    );
    // A bad action anywhere moves nothing; wrong lengths are refused.
    assert!(matches!(
        batch.step_some(&[Some(vec![0.1]), None, Some(vec![f64::NAN])]),
        Err(QenvError::NonFiniteAction { .. })
    ));
    assert!(batch.envs().iter().all(|e| e.t() == 1));
    assert!(matches!(
        batch.reset_some(&[None]),
        Err(QenvError::BatchLength { what: "seeds", .. })
    ));
    assert!(matches!(
        batch.step_some(&[None, None]),
        Err(QenvError::BatchLength {
            what: "actions",
            ..
        })
    ));
}

#[test]
fn custom_reward_models_plug_in() {
    #[derive(Debug)]
    struct StepCount;
    impl RewardModel for StepCount {
        fn reward(&self, input: &RewardInput<'_>) -> f64 {
            input.t as f64
        }
    }
    let cfg = presets::single_qubit(0.0)
        .check()
        .unwrap()
        .with_reward(std::sync::Arc::new(StepCount));
    let mut e = ControlEnv::new(cfg).unwrap();
    e.reset(0).unwrap();
    e.step(&[0.1]).unwrap();
    assert_eq!(e.step(&[0.1]).unwrap().reward, 2.0);
}

#[test]
fn privileged_metrics_never_change_observations_or_rewards() {
    // Turning the privileged energy channel on or off, or moving the target while keeping
    // the observation model, must leave observations identical (the target only enters
    // through o* in the reward).
    let on = presets::qaoa6(0.05);
    let mut off = on.clone();
    off.cost = None;
    let a = run_episode(&mut env(&on), 4);
    let b = run_episode(&mut env(&off), 4);
    assert_eq!(a, b);
    let mut other_target = presets::single_qubit(0.2);
    other_target.target = Some(StateSpec::Basis { index: 1 });
    let (obs_a, _, _) = run_episode(&mut env(&presets::single_qubit(0.2)), 8);
    let (obs_b, _, _) = run_episode(&mut env(&other_target), 8);
    assert_eq!(obs_a, obs_b);
}

#[test]
fn seed_streams_are_independent_of_delta() {
    // The same seed draws the same random initial/target states whatever d is, and a
    // fresh perturbation (d > 0) switches to dense propagators at reset.
    let mut a = env(&presets::single_qubit_random_states(0.0));
    let mut b = env(&presets::single_qubit_random_states(1.0));
    a.reset(21).unwrap();
    b.reset(21).unwrap();
    assert_eq!(a.state(), b.state());
    assert_eq!(a.target(), b.target());
    assert_eq!(a.propagator_kinds()[0], PropagatorKind::LocalRotations);
    assert_eq!(b.propagator_kinds()[0], PropagatorKind::Eigen);
}

mod properties {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        /// State-transfer rewards telescope: sum_t r_t = sigma (|o_1 - o*| - |o_{2p+1} - o*|);
        /// observations stay in [-1, 1]; the state stays normalised; fidelity in [0, 1].
        #[test]
        fn rewards_telescope_and_everything_stays_bounded(
            seed in 0u64..1000,
            delta in 0.0f64..2.0,
            actions in proptest::collection::vec(-6.0f64..6.0, 20),
            two_qubits in proptest::bool::ANY,
        ) {
            let (params, sigma) = if two_qubits {
                (presets::two_qubit(delta, TwoQubitObservables::O4), 3.5)
            } else {
                (presets::single_qubit(delta), 10.0)
            };
            let mut e = env(&params);
            let first = e.reset(seed).unwrap();
            let o_star = e.target_observation().to_vec();
            let dist = |o: &[f64]| -> f64 {
                o.iter().zip(&o_star).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt()
            };
            let d0 = dist(&e.last_measurement().values.clone());
            let mut total = 0.0;
            for &a in &actions {
                let step = e.step(&[a]).unwrap();
                total += step.reward;
                prop_assert!(step.observation.iter().all(|o| (-1.0..=1.0).contains(o)));
                let f = step.info.privileged.fidelity.unwrap();
                prop_assert!((-1e-12..=1.0 + 1e-12).contains(&f));
                prop_assert!((e.state().unwrap().norm() - 1.0).abs() < 1e-10);
            }
            let d_end = dist(&e.last_measurement().values.clone());
            prop_assert!((total - sigma * (d0 - d_end)).abs() < 1e-8);
            prop_assert_eq!(first.len(), e.spec().obs_dim);
        }
    }
}

#[test]
fn readout_error_damps_by_one_minus_two_eps_per_qubit() {
    // |++>: <x1> = 1 (weight 1), <x1 x2> = 1 (weight 2). With eps = 0.1 the means are
    // 0.8 and 0.8^2 = 0.64; variances (1 - mu^2)/S.
    let shots = 50;
    let mut params = presets::two_qubit(0.0, TwoQubitObservables::O);
    params.observation.estimator = Estimator::Shots {
        shots,
        readout_error: 0.1,
    };
    let mut e = env(&params);
    let m = 2000;
    let (mut s1, mut s2) = (0.0, 0.0);
    for seed in 0..m {
        let obs = e.reset(seed).unwrap();
        s1 += obs[0] as f64; // XI
        s2 += obs[4] as f64; // XX
    }
    for (sum, mu) in [(s1, 0.8), (s2, 0.64)] {
        let sd = ((1.0 - mu * mu) / shots as f64 / m as f64).sqrt();
        assert!(
            (sum / m as f64 - mu).abs() < 4.0 * sd,
            "{} vs {mu}",
            sum / m as f64
        );
    }
}

#[test]
fn goal_conditioned_observations_carry_each_trajectorys_target() {
    let mut params = presets::single_qubit_random_states(0.0);
    params.observation.goal_conditioned = true;
    let mut e = env(&params);
    for seed in 0..5 {
        let obs = e.reset(seed).unwrap();
        let o_star: Vec<f32> = e.target_observation().iter().map(|&x| x as f32).collect();
        assert_eq!(&obs[2..], o_star.as_slice());
        let step = e.step(&[0.7]).unwrap();
        assert_eq!(&step.observation[2..], o_star.as_slice());
    }
    // Usable behind `dyn Env`.
    let dyn_env: &mut dyn Env<Info = crate::StepInfo, Error = crate::QenvError> = &mut e;
    assert_eq!(dyn_env.reset(0).unwrap().len(), dyn_env.spec().obs_dim);
}

#[test]
fn action_offsets_shift_every_duration() {
    // Offset O and actions a step exactly like no offset and actions O + a.
    let offsets: Vec<f64> = (0..20).map(|k| 0.1 * k as f64 - 0.8).collect();
    let mut shifted = presets::single_qubit(0.3);
    shifted.action_offset = offsets.clone();
    let (mut with, mut without) = (env(&shifted), env(&presets::single_qubit(0.3)));
    with.reset(7).unwrap();
    without.reset(7).unwrap();
    for (k, &a) in ACTIONS.iter().enumerate() {
        let a = 0.5 * a; // keeps O + a inside the bounds, so clipping plays no part
        let s1 = with.step(&[a]).unwrap();
        let s2 = without.step(&[offsets[k] + a]).unwrap();
        assert_eq!(s1.observation, s2.observation, "step {k}");
        assert_eq!(s1.reward, s2.reward, "step {k}");
    }
    assert_eq!(
        with.state().unwrap().amplitudes(),
        without.state().unwrap().amplitudes()
    );
    // Zero actions play the reference schedule itself (here against the analytic rotation).
    let mut one = presets::single_qubit(0.0);
    one.steps = 2;
    one.action_offset = vec![0.4, -0.9];
    let mut e = env(&one);
    e.reset(1).unwrap();
    e.step(&[0.0]).unwrap();
    e.step(&[0.0]).unwrap();
    let zero = [C64::new(1.0, 0.0), C64::new(0.0, 0.0)];
    let psi = rotate(
        rotate(zero, 0.4, 0.0, 2.0, 0.0, -0.5),
        -0.9,
        0.0,
        -2.0,
        0.0,
        -0.5,
    );
    let got = e.state().unwrap().amplitudes();
    assert!((fidelity2(psi, got) - 1.0).abs() < 1e-12);
    // A scale s with offset O: action a steps like action s a with offset O.
    let mut scaled = presets::single_qubit(0.3);
    scaled.action_offset = offsets.clone();
    scaled.action_scale = 0.25;
    let mut unscaled = presets::single_qubit(0.3);
    unscaled.action_offset = offsets.clone();
    let (mut a_env, mut b_env) = (env(&scaled), env(&unscaled));
    a_env.reset(3).unwrap();
    b_env.reset(3).unwrap();
    for (k, &a) in ACTIONS.iter().enumerate() {
        let s1 = a_env.step(&[a]).unwrap();
        let s2 = b_env.step(&[0.25 * a]).unwrap();
        assert_eq!(s1.observation, s2.observation, "step {k}");
        assert_eq!(s1.reward, s2.reward, "step {k}");
    }
    assert_eq!(scaled.applied_duration(2, 2.0), offsets[2] + 0.5);
    for bad in [0.0, -1.0, f64::INFINITY, f64::NAN] {
        scaled.action_scale = bad;
        assert!(matches!(
            scaled.check(),
            Err(QenvError::InvalidActionScale { .. })
        ));
    }
    // One finite offset per step, or a typed error.
    for bad in [vec![0.1; 3], vec![f64::NAN, 0.0]] {
        one.action_offset = bad;
        assert!(matches!(
            one.check(),
            Err(QenvError::WrongLength { .. } | QenvError::NonFiniteParameter { .. })
        ));
    }
}
