//! The crate's error type.

use qenv::{BackendErrorKind, QenvError};

/// What went wrong with a device. Every variant names the device (its handshake name, or
/// its command before the handshake).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceError {
    /// The command could not be started.
    #[error("device `{command}` could not be started: {message}")]
    Spawn {
        /// The command line.
        command: String,
        /// Why.
        message: String,
    },
    /// Reading from or writing to the device failed.
    #[error("device `{device}`: i/o error: {message}")]
    Io {
        /// The device.
        device: String,
        /// The operating system's message.
        message: String,
    },
    /// The device did not answer in time; it has been stopped.
    #[error("device `{device}` did not answer `{op}` within {seconds} s; it was stopped")]
    Timeout {
        /// The device.
        device: String,
        /// The request it did not answer.
        op: &'static str,
        /// The timeout.
        seconds: f64,
    },
    /// The device exited (or closed its output).
    #[error("device `{device}` exited ({status}){}", stderr_tail(stderr))]
    Exited {
        /// The device.
        device: String,
        /// Its exit status.
        status: String,
        /// The last lines it wrote to standard error.
        stderr: String,
    },
    /// A reply that is not the protocol.
    #[error("device `{device}` broke the protocol: {reason}; it replied `{reply}`")]
    Malformed {
        /// The device.
        device: String,
        /// The reply (shortened).
        reply: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The device reported an error of its own.
    #[error("device `{device}` refused `{op}`: {message}")]
    Device {
        /// The device.
        device: String,
        /// The request it refused.
        op: &'static str,
        /// Its message.
        message: String,
    },
    /// The device does not fit the problem.
    #[error("device `{device}` does not fit the problem: {message}")]
    Mismatch {
        /// The device.
        device: String,
        /// What does not match.
        message: String,
    },
    /// The environment layer refused something.
    #[error(transparent)]
    Env(#[from] QenvError),
}

/// The end of a device's standard error for a message, or a note that it wrote none.
fn stderr_tail(stderr: &str) -> String {
    if stderr.trim().is_empty() {
        " without writing to its standard error".to_owned()
    } else {
        format!("; the end of its standard error:\n{stderr}")
    }
}

impl DeviceError {
    /// The device the error is about.
    pub fn device(&self) -> Option<&str> {
        match self {
            Self::Spawn { command, .. } => Some(command),
            Self::Io { device, .. }
            | Self::Timeout { device, .. }
            | Self::Exited { device, .. }
            | Self::Malformed { device, .. }
            | Self::Device { device, .. }
            | Self::Mismatch { device, .. } => Some(device),
            Self::Env(_) => None,
        }
    }

    /// The kind of backend failure it is for qenv.
    pub fn kind(&self) -> BackendErrorKind {
        match self {
            Self::Spawn { .. } | Self::Io { .. } => BackendErrorKind::Io,
            Self::Timeout { .. } => BackendErrorKind::Timeout,
            Self::Exited { .. } => BackendErrorKind::Exited,
            Self::Malformed { .. } => BackendErrorKind::Protocol,
            Self::Device { .. } => BackendErrorKind::Device,
            Self::Mismatch { .. } | Self::Env(_) => BackendErrorKind::Mismatch,
        }
    }
}

/// Through qenv's [`qenv::Backend`] trait a device's error becomes
/// [`QenvError::Backend`], with its kind and the whole message.
impl From<DeviceError> for QenvError {
    fn from(e: DeviceError) -> Self {
        match e {
            DeviceError::Env(inner) => inner,
            other => {
                let backend = other.device().unwrap_or("device").to_owned();
                let full = other.to_string();
                // The backend is named by the variant already; keep the rest of the text.
                let message = full
                    .strip_prefix(&format!("device `{backend}` "))
                    .unwrap_or(&full)
                    .to_owned();
                QenvError::Backend {
                    backend,
                    kind: other.kind(),
                    message,
                }
            }
        }
    }
}

/// Results of this crate.
pub type Result<T, E = DeviceError> = std::result::Result<T, E>;
