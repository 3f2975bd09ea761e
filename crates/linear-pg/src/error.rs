//! The crate's error type.

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum LinearPgError {
    /// A setting outside its range; names the field.
    #[error("invalid `{field}`: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Why it is refused.
        reason: String,
    },
    /// A vector of the wrong length.
    #[error("size mismatch: {what} is {found}, expected {expected}")]
    Mismatch {
        /// What has the wrong length.
        what: &'static str,
        /// The length it should have.
        expected: usize,
        /// The length it has.
        found: usize,
    },
    /// A non-finite number where a finite one is needed.
    #[error("{what} [{index}] is {value}, not finite")]
    NonFinite {
        /// What holds it.
        what: &'static str,
        /// Its index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The environment failed.
    #[error("environment: {0}")]
    Env(#[source] rl_core::BoxError),
    /// The layer below (evaluation, seeds).
    #[error(transparent)]
    Rl(#[from] rl_core::RlError),
}

impl LinearPgError {
    pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> Self {
        Self::InvalidConfig {
            field,
            reason: reason.into(),
        }
    }

    pub(crate) fn env(e: impl Into<rl_core::BoxError>) -> Self {
        Self::Env(e.into())
    }
}

/// The crate's result type.
pub type Result<T, E = LinearPgError> = std::result::Result<T, E>;
