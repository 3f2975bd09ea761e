//! Devices behind [`qenv`]'s control environments.
//!
//! A [`qenv::ControlEnv`] does its physics through a [`qenv::Backend`]: start an episode
//! from an initial state (the backend owns the hidden perturbation), apply control `k` for
//! a duration `a`, i.e. `exp(-i a (H_k + d H~_k))`, and estimate Pauli observables. qenv's
//! own [`qenv::QsimBackend`] simulates in process; this crate puts a **device in a child
//! process** behind the same trait: [`ProcessDevice`] speaks a versioned protocol of JSON
//! lines over the child's standard input and output (protocol version
//! [`protocol::PROTOCOL_VERSION`], `docs/device-protocol.md` in the repository), so a lab
//! wraps its hardware, or a framework's simulator, in a small script in any language.
//!
//! The exchange, one request and one reply per line:
//!
//! | request | reply |
//! | --- | --- |
//! | `{"op":"hello","protocol":1,"problem":{...}}` | `{"ok":true,"protocol":1,"name":..,"n_qubits":..,"n_controls":..,"exact":..,"shots":..,"privileged":..}` |
//! | `{"op":"start","seed":S,"initial":[[re,im],..]}` | `{"ok":true,"strength":d}` |
//! | `{"op":"apply","control":k,"duration":a}` | `{"ok":true}` |
//! | `{"op":"measure","observables":["XZ",..],"shots":n}` | `{"ok":true,"values":[..],"shots":..,"circuits":..}` |
//! | `{"op":"privileged","target":[[re,im],..]}` | `{"ok":true,"fidelity":..,"energy":..,"purity":..}` |
//! | `{"op":"bye"}` | `{"ok":true}` |
//!
//! Any reply may be `{"ok":false,"error":"..."}` instead. Measurement on hardware is
//! destructive: a device answers `measure` after step `t` by preparing the initial state
//! again and replaying steps `1..t` for every circuit, and reports the shots and circuits
//! it spent; the environment adds them to its counters
//! ([`qenv::ControlEnv::shots_total`], [`qenv::ControlEnv::circuits_total`]).
//!
//! Robustness: every reply is awaited at most [`DeviceOptions::timeout`]; a late, malformed
//! or refused reply, or a device that exits, is a [`DeviceError`] naming the device (through
//! the trait, a [`qenv::QenvError::Backend`] with its [`qenv::BackendErrorKind`]); nothing
//! panics, and a failed device is not spoken to again.
//!
//! ```no_run
//! use qdevice::{DeviceOptions, ProcessDevice};
//! use qenv::{ControlEnv, Env, presets};
//!
//! let config = presets::single_qubit(0.1).check()?;
//! let device = ProcessDevice::spawn(
//!     DeviceOptions::new("python3 devices/qiskit_aer/device.py --t1 100 --t2 50"),
//!     &config,
//! )?;
//! let mut env = ControlEnv::with_backend(config, device)?;
//! let first = env.reset(7)?;
//! let step = env.step(&[0.4])?;
//! println!("{first:?} -> {:?}, shots so far {}", step.observation, env.shots_total());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod error;
mod process;
pub mod protocol;

pub use error::{DeviceError, Result};
pub use process::{DeviceOptions, ProcessDevice, problem_of};
