//! Conformance of the Qiskit Aer reference device (`devices/qiskit_aer/device.py`) with the
//! in-process simulator, episode by episode on the same perturbations (the device is handed
//! qsim's, `DeviceOptions::share_perturbation`):
//!
//! - noise off, exact expectations: the same measurements, rewards and fidelities or
//!   energies to 1e-9 on the one-qubit, two-qubit and QAOA6 presets;
//! - model mismatch (detuning, amplitude, residual ZZ): the device's flags and qenv's
//!   `MismatchParams` give the same episodes to 1e-9;
//! - T1/T2 on: the device's exact Lindblad channel per step agrees with qsim's open-system
//!   model to 1e-6 (measurements, fidelity, purity);
//! - shots and readout error: the estimates are unbiased within their standard error;
//! - the device's own hidden perturbations (not handed over) follow qsim's law: the means
//!   of every entry and of the products of its parts, and of a spread's strength, agree
//!   within their standard errors.
//!
//! Every test needs `python3` with the packages of `devices/qiskit_aer/requirements.txt`,
//! so they are ignored by a plain `cargo test`; `.ci/run` installs the packages and runs
//! them with `cargo test -- --ignored`, where a missing package fails the test.

use std::time::Duration;

use qdevice::{DeviceOptions, ProcessDevice};
use qenv::{Backend, ControlEnv, Env, EnvConfig, EnvParams, QsimBackend, presets};
use qsim::{CoherenceTimes, PauliString, StateVector};

const SCRIPT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../devices/qiskit_aer/device.py"
);

/// Fails with the install command when python3 cannot import the device's packages.
fn require_aer() {
    let available = std::process::Command::new("python3")
        .args(["-c", "import qiskit, qiskit_aer, scipy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(
        available,
        "python3 cannot import qiskit, qiskit_aer and scipy: \
         pip install -r devices/qiskit_aer/requirements.txt"
    );
}

/// The device's command with `flags`, handed qsim's perturbations.
fn aer(flags: &str) -> DeviceOptions {
    require_aer();
    let mut options = DeviceOptions::new(format!("python3 {SCRIPT} {flags}"));
    options.timeout = Duration::from_secs(120);
    options.share_perturbation = true;
    options
}

/// A fixed, varied action sequence inside the bounds (no randomness to seed).
fn action(t: usize, episode: u64) -> f64 {
    let x = ((t as f64 + 1.0) * 1.7 + episode as f64 * 0.61).sin();
    3.0 * x
}

/// Runs `episodes` episodes on the simulator and on the device and compares everything the
/// agent and the evaluation see.
fn compare(config: EnvConfig, options: DeviceOptions, episodes: u64, tol: f64) {
    compare_with(config.clone(), config, options, episodes, tol);
}

/// As [`compare`], with the simulator on `sim_config` and the device stated `dev_config`
/// (the same problem, the simulator's physics possibly with a mismatch).
fn compare_with(
    sim_config: EnvConfig,
    dev_config: EnvConfig,
    options: DeviceOptions,
    episodes: u64,
    tol: f64,
) {
    let mut sim = ControlEnv::new(sim_config).unwrap();
    let device = ProcessDevice::spawn(options, &dev_config).unwrap();
    let mut dev = ControlEnv::with_backend(dev_config, device).unwrap();
    let close = |what: &str, a: f64, b: f64| {
        assert!((a - b).abs() <= tol, "{what}: simulator {a} vs device {b}");
    };
    let close_opt = |what: &str, a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => close(what, a, b),
        (None, None) => {}
        _ => panic!("{what}: simulator {a:?} vs device {b:?}"),
    };
    for episode in 1..=episodes {
        let seed = 1000 + episode;
        sim.reset(seed).unwrap();
        dev.reset(seed).unwrap();
        let mut t = 0;
        loop {
            let (ms, md) = (sim.last_measurement(), dev.last_measurement());
            assert_eq!(ms.real, md.real);
            for (i, (a, b)) in ms.values.iter().zip(&md.values).enumerate() {
                if ms.real[i] {
                    close(&format!("episode {episode} t {t} value {i}"), *a, *b);
                }
            }
            let (ps, pd) = (sim.privileged(), dev.privileged());
            close_opt("fidelity", ps.fidelity, pd.fidelity);
            close_opt("energy", ps.energy, pd.energy);
            close_opt("purity", ps.purity, pd.purity);
            if sim.is_done() {
                break;
            }
            let a = action(t, episode);
            let (s, d) = (sim.step(&[a]).unwrap(), dev.step(&[a]).unwrap());
            close(
                &format!("episode {episode} t {t} reward"),
                s.reward,
                d.reward,
            );
            assert_eq!(s.terminated, d.terminated);
            t += 1;
        }
    }
}

#[test]
#[ignore = "needs python3 with devices/qiskit_aer/requirements.txt; .ci/run runs it"]
fn closed_exact_one_qubit_two_qubit_and_qaoa6_match_to_1e9() {
    let options = aer("");
    compare(
        presets::single_qubit(0.1).check().unwrap(),
        options.clone(),
        3,
        1e-9,
    );
    compare(
        presets::two_qubit(0.05, Default::default())
            .check()
            .unwrap(),
        options.clone(),
        2,
        1e-9,
    );
    compare(presets::qaoa6(0.1).check().unwrap(), options, 1, 1e-9);
}

fn with_times(mut params: EnvParams, times: Vec<CoherenceTimes>) -> EnvConfig {
    params.decoherence = times;
    params.check().unwrap()
}

#[test]
#[ignore = "needs python3 with devices/qiskit_aer/requirements.txt; .ci/run runs it"]
fn t1_t2_match_qsim_lindblad_to_1e6() {
    let one = aer("--t1 20 --t2 10");
    compare(
        with_times(
            presets::single_qubit(0.1),
            vec![CoherenceTimes::new(20.0, 10.0)],
        ),
        one,
        2,
        1e-6,
    );
    let two = aer("--t1 100,80 --t2 50,60");
    compare(
        with_times(
            presets::two_qubit(0.05, Default::default()),
            vec![
                CoherenceTimes::new(100.0, 50.0),
                CoherenceTimes::new(80.0, 60.0),
            ],
        ),
        two,
        1,
        1e-6,
    );
}

#[test]
#[ignore = "needs python3 with devices/qiskit_aer/requirements.txt; .ci/run runs it"]
fn shot_estimates_with_readout_error_are_unbiased() {
    let readout: f64 = 0.02;
    let options = aer(&format!("--readout {readout} --t1 100 --t2 50 --seed 5"));
    let mut params = presets::two_qubit(0.05, Default::default());
    params.decoherence = vec![CoherenceTimes::new(100.0, 50.0); 2];
    let config = params.check().unwrap();
    let mut sim = QsimBackend::new(&config).unwrap();
    let mut dev = ProcessDevice::spawn(options, &config).unwrap();
    let initial = StateVector::zero(2).unwrap();
    let seed = 77;
    sim.start_episode(seed, &initial).unwrap();
    dev.start_episode(seed, &initial).unwrap();
    for (t, a) in [0.7, -1.3, 2.1].into_iter().enumerate() {
        sim.apply(t % 2, a).unwrap();
        dev.apply(t % 2, a).unwrap();
    }
    let observables: Vec<PauliString> = ["XI", "ZI", "IZ", "ZZ", "XX", "YY"]
        .iter()
        .map(|l| PauliString::parse(l, 2).unwrap())
        .collect();
    let mut exact = vec![0.0; observables.len()];
    sim.measure(&observables, None, &mut exact).unwrap();
    let (shots, batches) = (2000u64, 25);
    let mut mean = vec![0.0; observables.len()];
    let mut estimate = vec![0.0; observables.len()];
    for _ in 0..batches {
        let readout_spent = dev
            .measure(&observables, Some(shots), &mut estimate)
            .unwrap();
        assert_eq!(
            readout_spent,
            qenv::Readout::Estimated {
                shots: shots * observables.len() as u64,
                circuits: observables.len() as u64
            }
        );
        for (m, e) in mean.iter_mut().zip(&estimate) {
            *m += e / batches as f64;
        }
    }
    let n = (shots * batches) as f64;
    for (i, p) in observables.iter().enumerate() {
        // Readout flips each measured qubit with probability e: the parity's mean is damped
        // by (1 - 2e)^weight.
        let weight = p.to_string().chars().filter(|&c| c != 'I').count() as i32;
        let expected = exact[i] * (1.0 - 2.0 * readout).powi(weight);
        let se = ((1.0 - expected * expected) / n).sqrt();
        assert!(
            (mean[i] - expected).abs() < 4.5 * se + 1e-12,
            "{p}: mean {} vs expected {expected} (standard error {se})",
            mean[i]
        );
    }
}

#[test]
#[ignore = "needs python3 with devices/qiskit_aer/requirements.txt; .ci/run runs it"]
fn mismatch_flags_match_qenv_mismatch_to_1e9() {
    for (params, flags) in [
        (
            presets::two_qubit(0.05, Default::default()),
            "--detuning 0.02,-0.03 --amplitude 0.9,1.1 --zz 0.05",
        ),
        (
            presets::single_qubit(0.1),
            "--detuning 0.05 --amplitude 0.97",
        ),
    ] {
        let dev_config = params.check().unwrap();
        let mut mismatched = params.clone();
        mismatched.mismatch = qenv::MismatchParams {
            detuning: if params.n_qubits == 2 {
                vec![0.02, -0.03]
            } else {
                vec![0.05]
            },
            amplitude: if params.n_qubits == 2 {
                vec![0.9, 1.1]
            } else {
                vec![0.97]
            },
            zz: if params.n_qubits == 2 { 0.05 } else { 0.0 },
            ..Default::default()
        };
        let sim_config = mismatched.check().unwrap();
        compare_with(sim_config.clone(), dev_config.clone(), aer(flags), 2, 1e-9);
        // And the mismatch matters: without it the device's fidelity differs.
        let mut sim = ControlEnv::new(sim_config).unwrap();
        let mut nominal = ControlEnv::new(dev_config).unwrap();
        sim.reset(1001).unwrap();
        nominal.reset(1001).unwrap();
        while !sim.is_done() {
            sim.step(&[1.3]).unwrap();
            nominal.step(&[1.3]).unwrap();
        }
        let (a, b) = (
            sim.privileged().fidelity.unwrap(),
            nominal.privileged().fidelity.unwrap(),
        );
        assert!((a - b).abs() > 1e-4, "{flags}: {a} vs {b}");
    }
}

/// The means over `draws` perturbations of: every entry's real and imaginary part and their
/// product (upper triangle and diagonal, control by control), and the strength. With their
/// standard errors.
fn moments(draws: &[(f64, Vec<Vec<[f64; 2]>>)]) -> (Vec<f64>, Vec<f64>) {
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for (strength, matrices) in draws {
        let mut row = vec![*strength];
        for m in matrices {
            let dim = (m.len() as f64).sqrt() as usize;
            for i in 0..dim {
                for j in i..dim {
                    let [re, im] = m[i * dim + j];
                    row.extend([re, im, re * im]);
                }
            }
        }
        rows.push(row);
    }
    let n = rows.len() as f64;
    let k = rows[0].len();
    let mean: Vec<f64> = (0..k)
        .map(|c| rows.iter().map(|r| r[c]).sum::<f64>() / n)
        .collect();
    let se = (0..k)
        .map(|c| {
            let var = rows.iter().map(|r| (r[c] - mean[c]).powi(2)).sum::<f64>() / (n - 1.0);
            (var / n).sqrt()
        })
        .collect();
    (mean, se)
}

#[test]
#[ignore = "needs python3 with devices/qiskit_aer/requirements.txt; .ci/run runs it"]
fn device_draws_follow_qsims_perturbation_law() {
    require_aer();
    let draws = 3000u64;
    // Two qubits (every upper entry), a skewed spread of strengths (the law of delta_power).
    let mut params = presets::two_qubit(0.1, Default::default());
    params.delta_low = Some(0.02);
    params.delta_power = 2.0;
    let config = params.check().unwrap();
    let sim: Vec<(f64, Vec<Vec<[f64; 2]>>)> = (0..draws)
        .map(|seed| {
            let p = config.episode_perturbation(seed).unwrap().unwrap();
            let matrices = p
                .matrices
                .iter()
                .map(|m| {
                    m.as_matrix()
                        .to_row_major()
                        .iter()
                        .map(|z| [z.re, z.im])
                        .collect()
                })
                .collect();
            (p.strength, matrices)
        })
        .collect();
    let problem = serde_json::to_string(&qdevice::problem_of(&config).unwrap()).unwrap();
    // The device's own draws, from its handshake with this problem.
    let program = format!(
        r#"
import argparse, importlib.util, json, sys
spec = importlib.util.spec_from_file_location("device", {SCRIPT:?})
device = importlib.util.module_from_spec(spec)
spec.loader.exec_module(device)
args = argparse.Namespace(t1=None, t2=None, readout=0.0, seed=11, delta=None, split=False,
                          no_privileged=False, detuning=None, amplitude=None, zz=0.0, drift=0.0)
d = device.Device(args)
d.hello({{"protocol": device.PROTOCOL, "problem": json.loads(sys.stdin.read())}})
out = []
for seed in range({draws}):
    strength, mats = d.draw_perturbation(seed)
    out.append([strength, [[[z.real, z.imag] for z in m.reshape(-1)] for m in mats]])
print(json.dumps(out))
"#
    );
    let mut child = std::process::Command::new("python3")
        .args(["-c", &program])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(problem.as_bytes())
        .unwrap();
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "the device's draws failed");
    let dev: Vec<(f64, Vec<Vec<[f64; 2]>>)> = serde_json::from_slice(&output.stdout).unwrap();
    let ((ms, ss), (md, sd)) = (moments(&sim), moments(&dev));
    assert_eq!(ms.len(), md.len());
    for (c, (((a, sa), b), sb)) in ms.iter().zip(&ss).zip(&md).zip(&sd).enumerate() {
        // 5 standard errors of the difference: 61 moments, each passes by chance except with
        // probability 6e-7.
        let tol = 5.0 * (sa * sa + sb * sb).sqrt();
        assert!(
            (a - b).abs() <= tol.max(1e-12),
            "moment {c}: simulator {a} vs device {b} (tolerance {tol})"
        );
    }
    // The imaginary parts above the diagonal have mean +1/2 (qsim's convention): entry (0, 1)
    // of the first control is moment 1 + 3 * 1 + 1 (strength, then the diagonal (0, 0)).
    assert!((md[5] - 0.5).abs() < 0.05, "mean Im H~[0,1] = {}", md[5]);
}
