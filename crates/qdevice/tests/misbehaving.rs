//! Devices that misbehave give typed errors that name them, never a panic or a hang: a
//! scripted shell device (`tests/devices/scripted.sh`) answers each request with the next
//! reply it is given.

use std::time::Duration;

use qdevice::{DeviceError, DeviceOptions, ProcessDevice};
use qenv::{BackendErrorKind, ControlEnv, Env, EnvConfig, QenvError, presets};

const HELLO_1Q: &str = r#"{"ok":true,"protocol":1,"name":"scripted","n_qubits":1,"n_controls":2,"exact":true,"shots":true,"privileged":false}"#;
const OK: &str = r#"{"ok":true}"#;

fn config() -> EnvConfig {
    presets::single_qubit(0.1).check().unwrap()
}

fn scripted(replies: &[&str], timeout_ms: u64) -> DeviceOptions {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/devices/scripted.sh");
    let mut words = vec!["sh", script];
    words.extend_from_slice(replies);
    let mut options = DeviceOptions::new(shlex::try_join(words).unwrap());
    options.timeout = Duration::from_millis(timeout_ms);
    options
}

fn spawn(replies: &[&str]) -> Result<ProcessDevice, DeviceError> {
    ProcessDevice::spawn(scripted(replies, 2000), &config())
}

#[test]
fn a_command_that_does_not_exist_is_a_spawn_error() {
    let e = ProcessDevice::spawn(DeviceOptions::new("no-such-device-binary --x"), &config())
        .unwrap_err();
    assert!(matches!(&e, DeviceError::Spawn { command, .. } if command.contains("no-such")));
    let e = ProcessDevice::spawn(DeviceOptions::new("  "), &config()).unwrap_err();
    assert!(matches!(e, DeviceError::Spawn { .. }));
}

#[test]
fn a_device_that_exits_reports_its_status_and_stderr() {
    let e = spawn(&["stderr:ImportError: no module named qiskit", "exit:3"]).unwrap_err();
    match &e {
        DeviceError::Exited { status, stderr, .. } => {
            assert!(status.contains('3'), "{status}");
            assert!(stderr.contains("no module named qiskit"), "{stderr}");
        }
        other => panic!("expected Exited, got {other:?}"),
    }
}

#[test]
fn a_reply_that_is_not_json_is_a_protocol_error() {
    let e = spawn(&["hello back"]).unwrap_err();
    assert!(
        matches!(&e, DeviceError::Malformed { reply, .. } if reply == "hello back"),
        "{e:?}"
    );
    // Valid JSON without the handshake's fields.
    let e = spawn(&[OK]).unwrap_err();
    assert!(matches!(e, DeviceError::Malformed { .. }), "{e:?}");
}

#[test]
fn a_device_error_message_is_passed_on() {
    let e = spawn(&[r#"{"ok":false,"error":"calibration expired"}"#]).unwrap_err();
    assert_eq!(
        e,
        DeviceError::Device {
            device: e.device().unwrap().to_owned(),
            op: "hello",
            message: "calibration expired".to_owned(),
        }
    );
    assert!(e.to_string().contains("calibration expired"));
}

#[test]
fn a_device_that_hangs_times_out_and_is_not_asked_again() {
    let e = ProcessDevice::spawn(scripted(&["hang"], 300), &config()).unwrap_err();
    assert!(
        matches!(e, DeviceError::Timeout { op: "hello", .. }),
        "{e:?}"
    );
    // After the handshake, a hang on `start`: the device is stopped, and every later
    // request, of any kind, gets that first error back. Had it been sent to the stopped
    // device, the reply would be an i/o or exit error, not the timeout of `start`.
    let mut device = ProcessDevice::spawn(scripted(&[HELLO_1Q, "hang"], 300), &config()).unwrap();
    let initial = qsim::StateVector::zero(1).unwrap();
    let first = qenv::Backend::start_episode(&mut device, 1, &initial).unwrap_err();
    assert!(
        first.to_string().contains("did not answer `start`"),
        "{first}"
    );
    let again = qenv::Backend::start_episode(&mut device, 2, &initial).unwrap_err();
    let apply = qenv::Backend::apply(&mut device, 0, 0.5).unwrap_err();
    assert_eq!(again, first);
    assert_eq!(apply, first);
}

#[test]
fn a_wrong_protocol_version_or_size_is_a_mismatch() {
    let v2 = HELLO_1Q.replace(r#""protocol":1"#, r#""protocol":2"#);
    let e = spawn(&[&v2]).unwrap_err();
    assert!(
        matches!(&e, DeviceError::Mismatch { message, .. } if message.contains("protocol 2")),
        "{e:?}"
    );
    // Two qubits for a one-qubit problem: the environment refuses the device.
    let two = HELLO_1Q.replace(r#""n_qubits":1"#, r#""n_qubits":2"#);
    let device = spawn(&[&two]).unwrap();
    let e = ControlEnv::with_backend(config(), device).unwrap_err();
    match e {
        QenvError::Backend {
            backend,
            kind,
            message,
        } => {
            assert_eq!(backend, "scripted");
            assert_eq!(kind, BackendErrorKind::Mismatch);
            assert!(message.contains("2 qubits"), "{message}");
        }
        other => panic!("expected a backend mismatch, got {other:?}"),
    }
}

#[test]
fn a_device_that_cannot_measure_an_observable_is_refused() {
    let limited = HELLO_1Q.replace(
        r#""privileged":false"#,
        r#""privileged":false,"observables":["Z"]"#,
    );
    let device = spawn(&[&limited]).unwrap();
    let e = ControlEnv::with_backend(config(), device).unwrap_err();
    assert!(
        matches!(&e, QenvError::Backend { kind: BackendErrorKind::Mismatch, message, .. } if message.contains("cannot measure the observable X")),
        "{e:?}"
    );
}

#[test]
fn a_device_that_exits_mid_episode_fails_the_step_and_every_later_call() {
    let start = r#"{"ok":true,"strength":0.1}"#;
    let measure = r#"{"ok":true,"values":[0.0,1.0],"exact":true}"#;
    let device = spawn(&[HELLO_1Q, start, measure, OK, "exit:0"]).unwrap();
    let mut env = ControlEnv::with_backend(config(), device).unwrap();
    let obs = env.reset(1).unwrap();
    assert_eq!(obs, vec![0.0, 1.0]);
    let e = env.step(&[0.5]).unwrap_err();
    assert!(
        matches!(
            &e,
            QenvError::Backend {
                kind: BackendErrorKind::Exited,
                ..
            }
        ),
        "{e:?}"
    );
    // The failed device is not spoken to again: the same error, at once.
    assert_eq!(env.reset(2).unwrap_err(), e);
}

#[test]
fn wrong_value_counts_and_impossible_values_are_protocol_errors() {
    let start = r#"{"ok":true}"#;
    for measure in [
        r#"{"ok":true,"values":[0.0],"exact":true}"#,
        r#"{"ok":true,"values":[0.0,2.5],"exact":true}"#,
    ] {
        let device = spawn(&[HELLO_1Q, start, measure]).unwrap();
        let mut env = ControlEnv::with_backend(config(), device).unwrap();
        let e = env.reset(1).unwrap_err();
        assert!(
            matches!(
                &e,
                QenvError::Backend {
                    kind: BackendErrorKind::Protocol,
                    ..
                }
            ),
            "{e:?}"
        );
    }
}

#[test]
fn a_shot_estimating_device_cannot_serve_exact_observations() {
    let shots_only = HELLO_1Q.replace(r#""exact":true"#, r#""exact":false"#);
    let device = spawn(&[&shots_only]).unwrap();
    let e = ControlEnv::with_backend(config(), device).unwrap_err();
    assert!(
        matches!(&e, QenvError::Backend { kind: BackendErrorKind::Mismatch, message, .. } if message.contains("shots")),
        "{e:?}"
    );
}

#[test]
fn device_shots_and_circuits_are_counted() {
    let mut params = presets::single_qubit(0.1);
    params.observation.estimator = qenv::Estimator::Shots {
        shots: 100,
        readout_error: 0.0,
    };
    let config = params.check().unwrap();
    let shots_only = HELLO_1Q.replace(r#""exact":true"#, r#""exact":false"#);
    let start = r#"{"ok":true}"#;
    let measure = r#"{"ok":true,"values":[0.1,-0.2],"shots":200,"circuits":2}"#;
    let device = ProcessDevice::spawn(
        scripted(&[&shots_only, start, measure, OK, measure], 2000),
        &config,
    )
    .unwrap();
    let mut env = ControlEnv::with_backend(config, device).unwrap();
    let obs = env.reset(1).unwrap();
    assert_eq!(obs, vec![0.1f32, -0.2]);
    let step = env.step(&[0.5]).unwrap();
    assert_eq!(step.info.shots_this_step, 200);
    assert_eq!(step.info.circuits_this_step, 2);
    assert_eq!(env.shots_total(), 400);
    assert_eq!(env.circuits_total(), 4);
    assert_eq!(env.shots_episode(), 400);
}

/// `env.reset(1)` on a device giving these replies after the handshake fails with a
/// protocol error whose message contains `needle`.
fn reset_fails_naming(hello: &str, replies: &[&str], needle: &str) {
    let mut all = vec![hello];
    all.extend_from_slice(replies);
    let device = spawn(&all).unwrap();
    let mut env = ControlEnv::with_backend(config(), device).unwrap();
    let e = env.reset(1).unwrap_err();
    assert!(
        matches!(&e, QenvError::Backend { kind: BackendErrorKind::Protocol, message, .. } if message.contains(needle)),
        "{needle}: {e:?}"
    );
}

#[test]
fn estimates_given_for_an_exact_request_are_refused() {
    // The one-qubit preset observes exactly; a reply of estimates would enter the
    // observations as if exact.
    let measure = r#"{"ok":true,"values":[0.0,0.5],"exact":false,"shots":100,"circuits":2}"#;
    reset_fails_naming(HELLO_1Q, &[OK, measure], "exact: false");
}

#[test]
fn privileged_metrics_that_are_no_probabilities_are_refused() {
    let hello = HELLO_1Q.replace(r#""privileged":false"#, r#""privileged":true"#);
    let measure = r#"{"ok":true,"values":[0.0,0.5],"exact":true}"#;
    for (reply, needle) in [
        (
            r#"{"ok":true,"fidelity":7.0,"energy":null,"purity":1.0}"#,
            "fidelity 7",
        ),
        (
            r#"{"ok":true,"fidelity":0.9,"energy":null,"purity":2.0}"#,
            "purity 2",
        ),
        // One qubit: a purity below 1/2 is no state's.
        (
            r#"{"ok":true,"fidelity":0.9,"energy":null,"purity":0.3}"#,
            "purity 0.3",
        ),
    ] {
        reset_fails_naming(&hello, &[OK, measure, reply], needle);
    }
    // In range, the same replies pass.
    let good = r#"{"ok":true,"fidelity":0.9,"energy":null,"purity":0.75}"#;
    let device = spawn(&[&hello, OK, measure, good]).unwrap();
    let mut env = ControlEnv::with_backend(config(), device).unwrap();
    env.reset(1).unwrap();
    assert_eq!(env.privileged().fidelity, Some(0.9));
}

#[test]
fn a_reply_line_beyond_the_cap_is_an_error_not_a_buffer() {
    // A device that writes one endless line: the reader stops at the cap and names it.
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/devices/endless.sh");
    let options = DeviceOptions::new(format!("sh {script}"));
    let e = ProcessDevice::spawn(options, &config()).unwrap_err();
    let text = e.to_string();
    assert!(text.contains("longer than"), "{text}");
    assert!(
        text.len() < 2000,
        "the error does not echo the line: {} bytes",
        text.len()
    );
}

#[test]
fn a_device_that_ignores_bye_is_killed_within_a_second() {
    // After the handshake the next request is `bye` (the environment is dropped before any
    // episode), which this device reads and never answers.
    let device = spawn(&[HELLO_1Q, "hang"]).unwrap();
    let env = ControlEnv::with_backend(config(), device).unwrap();
    let t = std::time::Instant::now();
    drop(env);
    assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
}
