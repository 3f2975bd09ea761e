//! [`ProcessDevice`]: a device in a child process, spoken to in JSON lines.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use qenv::{Backend, BackendInfo, EnvConfig, Privileged, Readout};
use qsim::{Hamiltonian, PauliString, SpectrumBounds, StateVector};
use serde::de::DeserializeOwned;

use crate::error::{DeviceError, Result};
use crate::protocol::{
    Envelope, HelloReply, MeasureReply, Operator, PROTOCOL_VERSION, Perturbation, PrivilegedReply,
    Problem, Request, StartReply, encode_state,
};

/// How much of the device's standard error is kept for error messages.
const STDERR_TAIL: usize = 4096;

/// The longest reply line read (16 MiB, far beyond any reply of the protocol): a longer
/// one is an error, not a buffer the size of what the device writes.
pub const MAX_LINE_BYTES: usize = 16 << 20;

/// How long a device has to answer `bye`, and then to exit, before it is killed.
const BYE_WAIT: Duration = Duration::from_millis(250);

/// How often a device being closed is checked for having exited.
const EXIT_POLL: Duration = Duration::from_millis(20);

/// How to start and talk to a device.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceOptions {
    /// The command line, split like a POSIX shell would (`python3 device.py --t1 100`).
    pub command: String,
    /// How long one reply may take; the handshake gets the same (a device that imports a
    /// large framework should be given enough).
    pub timeout: Duration,
    /// Hand the device the in-process simulator's perturbation of every episode (the
    /// configuration's, [`EnvConfig::episode_perturbation`]) instead of letting it draw its
    /// own: the same episodes on both, for conformance tests of simulator devices.
    pub share_perturbation: bool,
}

impl DeviceOptions {
    /// Options for `command` with a 120 s timeout and the device's own perturbations.
    pub fn new(command: impl Into<String>) -> Self {
        Self {
            command: command.into(),
            timeout: Duration::from_secs(120),
            share_perturbation: false,
        }
    }
}

/// The child process and its pipes.
struct Pipes {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<std::io::Result<String>>,
    stderr: Arc<Mutex<Vec<u8>>>,
}

/// A device in a child process, behind qenv's [`Backend`] trait.
///
/// Every request waits for its reply at most [`DeviceOptions::timeout`]; a device that is
/// late, exits, answers with something that is not the protocol or reports an error gives
/// a [`DeviceError`] that names it (and, once it has exited, the end of its standard
/// error). After an error the device is not spoken to again: every later call gives the
/// same error, so a training loop stops at once and can be resumed from its checkpoint.
/// Dropping it says `bye` and ends the process.
pub struct ProcessDevice {
    options: DeviceOptions,
    info: BackendInfo,
    io: Option<Pipes>,
    /// The first error, repeated to every later call.
    failed: Option<DeviceError>,
    /// The configuration, for shared perturbations.
    config: Option<EnvConfig>,
}

impl std::fmt::Debug for ProcessDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProcessDevice")
            .field("command", &self.options.command)
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

/// The problem of a configuration, as the handshake states it.
pub fn problem_of(config: &EnvConfig) -> qsim::Result<Problem> {
    let p = config.params();
    Ok(Problem {
        n_qubits: config.n_qubits(),
        controls: config
            .controls()
            .iter()
            .map(Operator::of)
            .collect::<qsim::Result<_>>()?,
        delta: p.delta,
        delta_low: p.delta_low,
        delta_power: p.delta_power,
        cost: config.cost().map(Operator::of).transpose()?,
        observables: config
            .observation()
            .strings()
            .iter()
            .map(|s| s.to_string())
            .collect(),
    })
}

impl ProcessDevice {
    /// Starts the device, states the problem of `config` and checks the reply: protocol
    /// version, qubits and controls.
    ///
    /// # Errors
    /// [`DeviceError::Spawn`] when the command cannot be started; any error of the
    /// handshake; [`DeviceError::Mismatch`] when the device does not fit the problem.
    pub fn spawn(options: DeviceOptions, config: &EnvConfig) -> Result<Self> {
        let words = shlex::split(&options.command)
            .filter(|w| !w.is_empty())
            .ok_or_else(|| DeviceError::Spawn {
                command: options.command.clone(),
                message: "the command is empty or its quoting is unbalanced".to_owned(),
            })?;
        let mut child = Command::new(&words[0])
            .args(&words[1..])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| DeviceError::Spawn {
                command: options.command.clone(),
                message: e.to_string(),
            })?;
        let (stdin, stdout, stderr) =
            match (child.stdin.take(), child.stdout.take(), child.stderr.take()) {
                (Some(i), Some(o), Some(e)) => (i, o, e),
                _ => {
                    let _ = child.kill();
                    return Err(DeviceError::Spawn {
                        command: options.command.clone(),
                        message: "its pipes could not be opened".to_owned(),
                    });
                }
            };
        let (tx, lines) = channel();
        // Reading on threads lets every wait have a timeout, and a device that writes much
        // to standard error never blocks on a full pipe.
        std::thread::spawn(move || {
            let mut reader = BufReader::new(stdout);
            loop {
                match read_line_capped(&mut reader, MAX_LINE_BYTES) {
                    Ok(Some(line)) => {
                        if tx.send(Ok(line)).is_err() {
                            break;
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        break;
                    }
                }
            }
        });
        let tail = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&tail);
        std::thread::spawn(move || keep_tail(stderr, &sink));
        let mut device = Self {
            info: BackendInfo {
                name: options.command.clone(),
                n_qubits: 0,
                n_controls: 0,
                exact: false,
                shots: false,
                privileged: false,
                observables: None,
            },
            options,
            io: Some(Pipes {
                child,
                stdin,
                lines,
                stderr: tail,
            }),
            failed: None,
            config: None,
        };
        let problem = problem_of(config).map_err(|e| DeviceError::Mismatch {
            device: device.info.name.clone(),
            message: format!("the problem cannot be stated: {e}"),
        })?;
        let hello: HelloReply = device.call(&Request::Hello {
            protocol: PROTOCOL_VERSION,
            problem,
        })?;
        let name = if hello.name.trim().is_empty() {
            device.info.name.clone()
        } else {
            hello.name.clone()
        };
        let mismatch = |message: String| DeviceError::Mismatch {
            device: name.clone(),
            message,
        };
        if hello.protocol != PROTOCOL_VERSION {
            return Err(mismatch(format!(
                "it speaks protocol {}, this environment {PROTOCOL_VERSION}",
                hello.protocol
            )));
        }
        if !hello.exact && !hello.shots {
            return Err(mismatch(
                "it offers neither exact expectations nor shots".to_owned(),
            ));
        }
        let observables = match hello.observables {
            None => None,
            Some(labels) => Some(
                labels
                    .iter()
                    .map(|l| PauliString::parse(l, hello.n_qubits))
                    .collect::<qsim::Result<Vec<_>>>()
                    .map_err(|e| DeviceError::Malformed {
                        device: name.clone(),
                        reply: labels.join(", "),
                        reason: format!("an observable label does not parse: {e}"),
                    })?,
            ),
        };
        device.info = BackendInfo {
            name,
            n_qubits: hello.n_qubits,
            n_controls: hello.n_controls,
            exact: hello.exact,
            shots: hello.shots,
            privileged: hello.privileged,
            observables,
        };
        if device.options.share_perturbation {
            device.config = Some(config.clone());
        }
        Ok(device)
    }

    /// The command it was started with.
    pub fn command(&self) -> &str {
        &self.options.command
    }

    /// Sends one request and reads one reply of type `T`.
    fn call<T: DeserializeOwned>(&mut self, request: &Request) -> Result<T> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let result = self.exchange(request);
        if let Err(e) = &result {
            self.failed = Some(e.clone());
        }
        result
    }

    fn exchange<T: DeserializeOwned>(&mut self, request: &Request) -> Result<T> {
        let name = self.info.name.clone();
        let timeout = self.options.timeout;
        let io = self.io.as_mut().ok_or_else(|| DeviceError::Exited {
            device: name.clone(),
            status: "already closed".to_owned(),
            stderr: String::new(),
        })?;
        let mut text = serde_json::to_string(request).map_err(|e| DeviceError::Malformed {
            device: name.clone(),
            reply: String::new(),
            reason: format!("the request cannot be encoded: {e}"),
        })?;
        text.push('\n');
        let wrote = io
            .stdin
            .write_all(text.as_bytes())
            .and_then(|()| io.stdin.flush());
        if wrote.is_err() {
            return Err(exited(io, &name));
        }
        let line = match io.lines.recv_timeout(timeout) {
            Ok(Ok(line)) => line,
            Ok(Err(e)) => {
                return Err(DeviceError::Io {
                    device: name,
                    message: e.to_string(),
                });
            }
            Err(RecvTimeoutError::Timeout) => {
                // A late reply would answer the wrong request: the device is given up.
                let _ = io.child.kill();
                return Err(DeviceError::Timeout {
                    device: name,
                    op: op_name(request),
                    seconds: timeout.as_secs_f64(),
                });
            }
            Err(RecvTimeoutError::Disconnected) => return Err(exited(io, &name)),
        };
        let malformed = |reason: String| DeviceError::Malformed {
            device: name.clone(),
            reply: shorten(&line),
            reason,
        };
        let envelope: Envelope =
            serde_json::from_str(&line).map_err(|e| malformed(format!("not a JSON reply: {e}")))?;
        if !envelope.ok {
            return Err(DeviceError::Device {
                device: name.clone(),
                op: op_name(request),
                message: envelope.error.unwrap_or_else(|| "(no message)".to_owned()),
            });
        }
        serde_json::from_str(&line)
            .map_err(|e| malformed(format!("not a reply to `{}`: {e}", op_name(request))))
    }
}

/// The request's `op`, for messages.
fn op_name(request: &Request) -> &'static str {
    match request {
        Request::Hello { .. } => "hello",
        Request::Start { .. } => "start",
        Request::Apply { .. } => "apply",
        Request::Measure { .. } => "measure",
        Request::Privileged { .. } => "privileged",
        Request::Bye => "bye",
    }
}

/// The next line of `reader` without its line ending, `None` at the end of the stream;
/// an error for a line longer than `max` bytes (the rest is not read) or not UTF-8.
fn read_line_capped(reader: &mut impl BufRead, max: usize) -> std::io::Result<Option<String>> {
    let mut buf = Vec::new();
    let cap = u64::try_from(max).unwrap_or(u64::MAX).saturating_add(1);
    let n = reader.by_ref().take(cap).read_until(b'\n', &mut buf)?;
    if n == 0 {
        return Ok(None);
    }
    if buf.last() == Some(&b'\n') {
        buf.pop();
        if buf.last() == Some(&b'\r') {
            buf.pop();
        }
    } else if buf.len() > max {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("a reply line longer than {max} bytes"),
        ));
    }
    String::from_utf8(buf)
        .map(Some)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
}

/// At most 200 characters of a reply, for messages.
fn shorten(line: &str) -> String {
    match line.char_indices().nth(200) {
        Some((i, _)) => format!("{}...", &line[..i]),
        None => line.to_owned(),
    }
}

/// Keeps the last [`STDERR_TAIL`] bytes of a stream.
fn keep_tail(mut stream: impl Read, tail: &Mutex<Vec<u8>>) {
    let mut buf = [0u8; 1024];
    while let Ok(n) = stream.read(&mut buf) {
        if n == 0 {
            break;
        }
        if let Ok(mut t) = tail.lock() {
            t.extend_from_slice(&buf[..n]);
            let excess = t.len().saturating_sub(STDERR_TAIL);
            t.drain(..excess);
        }
    }
}

/// The error of a device whose pipes closed: its exit status and the end of its stderr.
fn exited(io: &mut Pipes, name: &str) -> DeviceError {
    // The process may still be closing its pipes; give it a moment to report a status.
    let mut status = None;
    for _ in 0..50 {
        if let Ok(Some(s)) = io.child.try_wait() {
            status = Some(s);
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // Let the stderr thread drain what the process wrote last.
    std::thread::sleep(Duration::from_millis(50));
    let stderr = io
        .stderr
        .lock()
        .map(|t| String::from_utf8_lossy(&t).trim().to_owned())
        .unwrap_or_default();
    DeviceError::Exited {
        device: name.to_owned(),
        status: match status {
            Some(s) => s.to_string(),
            None => "still running, with its output closed".to_owned(),
        },
        stderr,
    }
}

impl Drop for ProcessDevice {
    fn drop(&mut self) {
        if let Some(mut io) = self.io.take() {
            if self.failed.is_none() {
                let _ = io.stdin.write_all(b"{\"op\":\"bye\"}\n");
                let _ = io.stdin.flush();
                // A well-behaved device answers and exits at once.
                let _ = io.lines.recv_timeout(BYE_WAIT);
            }
            drop(io.stdin);
            for _ in 0..(BYE_WAIT.as_millis() / EXIT_POLL.as_millis()) {
                if let Ok(Some(_)) = io.child.try_wait() {
                    return;
                }
                std::thread::sleep(EXIT_POLL);
            }
            let _ = io.child.kill();
            let _ = io.child.wait();
        }
    }
}

impl Backend for ProcessDevice {
    fn info(&self) -> &BackendInfo {
        &self.info
    }

    fn start_episode(&mut self, seed: u64, initial: &StateVector) -> qenv::Result<Option<f64>> {
        let perturbation = match &self.config {
            Some(config) => config
                .episode_perturbation(seed)?
                .map(|p| Perturbation::of(&p)),
            None => None,
        };
        let reply: StartReply = self.call(&Request::Start {
            seed,
            initial: encode_state(initial),
            perturbation,
        })?;
        Ok(reply.strength)
    }

    fn apply(&mut self, control: usize, duration: f64) -> qenv::Result<()> {
        let _: serde_json::Value = self.call(&Request::Apply { control, duration })?;
        Ok(())
    }

    fn measure(
        &mut self,
        observables: &[PauliString],
        shots: Option<u64>,
        out: &mut [f64],
    ) -> qenv::Result<Readout> {
        let shots = if self.info.shots { shots } else { None };
        let reply: MeasureReply = self.call(&Request::Measure {
            observables: observables.iter().map(|p| p.to_string()).collect(),
            shots,
        })?;
        let bad = |reason: String| DeviceError::Malformed {
            device: self.info.name.clone(),
            reply: format!("values {:?}", reply.values),
            reason,
        };
        if reply.values.len() != observables.len() {
            let e = bad(format!(
                "{} values for {} observables",
                reply.values.len(),
                observables.len()
            ));
            self.failed = Some(e.clone());
            return Err(e.into());
        }
        // Estimates of Pauli expectations lie in [-1, 1]; a little rounding is tolerated.
        if let Some(v) = reply
            .values
            .iter()
            .find(|v| !(v.is_finite() && v.abs() <= 1.0 + 1e-9))
        {
            let e = bad(format!("{v} is not an expectation in [-1, 1]"));
            self.failed = Some(e.clone());
            return Err(e.into());
        }
        if shots.is_none() && !reply.exact {
            // Estimates where exact expectations were asked for would enter the agent's
            // observations as if they were exact.
            let e = bad(
                "exact expectations were asked for (no shots) and the reply says `exact: false`"
                    .to_owned(),
            );
            self.failed = Some(e.clone());
            return Err(e.into());
        }
        out.copy_from_slice(&reply.values);
        // An exact request got an exact reply (checked above).
        Ok(if reply.exact {
            Readout::Exact
        } else {
            Readout::Estimated {
                shots: reply.shots,
                circuits: reply.circuits,
            }
        })
    }

    fn privileged(
        &mut self,
        target: Option<&StateVector>,
        cost: Option<(&Hamiltonian, SpectrumBounds)>,
    ) -> qenv::Result<Privileged> {
        if !self.info.privileged {
            return Ok(Privileged::default());
        }
        let reply: PrivilegedReply = self.call(&Request::Privileged {
            target: target.map(encode_state),
        })?;
        // Fidelities and purities are probabilities (a purity at least 1/d); an energy a
        // finite number. Anything else would be reported as the agent's score.
        let dim = 2f64.powi(i32::try_from(self.info.n_qubits).unwrap_or(i32::MAX));
        let checks = [
            ("fidelity", reply.fidelity, 0.0),
            ("purity", reply.purity, 1.0 / dim),
        ];
        let out_of_range = checks.iter().find_map(|&(name, v, low)| {
            v.filter(|v| !(v.is_finite() && *v >= low - 1e-9 && *v <= 1.0 + 1e-9))
                .map(|v| format!("{name} {v} is not in [{low}, 1]"))
        });
        let bad_energy = reply
            .energy
            .filter(|e| !e.is_finite())
            .map(|e| format!("energy {e} is not finite"));
        if let Some(reason) = out_of_range.or(bad_energy) {
            let e = DeviceError::Malformed {
                device: self.info.name.clone(),
                reply: format!(
                    "fidelity {:?}, energy {:?}, purity {:?}",
                    reply.fidelity, reply.energy, reply.purity
                ),
                reason,
            };
            self.failed = Some(e.clone());
            return Err(e.into());
        }
        let approximation_ratio = match (reply.energy, cost) {
            (Some(e), Some((_, bounds))) => Some(qsim::approximation_ratio(e, bounds)),
            _ => None,
        };
        Ok(Privileged {
            fidelity: reply.fidelity,
            energy: reply.energy,
            approximation_ratio,
            purity: reply.purity,
            standard_errors: None,
        })
    }
}
