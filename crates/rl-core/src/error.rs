//! The crate's error type.

/// A boxed error from a component the crate is generic over (an environment, an agent, an
/// observer), kept whole so callers can downcast it back to its own type.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    /// The environment failed (its own error inside).
    #[error("{0}")]
    Env(#[source] BoxError),
    /// The agent or policy failed (its own error inside).
    #[error("{0}")]
    Agent(#[source] BoxError),
    /// An observer stopped the run (its own error inside).
    #[error("{0}")]
    Observer(#[source] BoxError),
    /// A setting is out of range; names the field.
    #[error("invalid `{field}`: {reason}")]
    InvalidConfig {
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Sizes disagree between components (an agent built for another environment, say).
    #[error("size mismatch: {what} is {found}, expected {expected}")]
    Mismatch {
        /// What was compared.
        what: &'static str,
        /// The size required.
        expected: usize,
        /// The size found.
        found: usize,
    },
    /// A tensor file could not be read: malformed, truncated, or its digest does not match
    /// its contents (corruption).
    #[error("tensor file: {reason}")]
    Tensors {
        /// What is wrong.
        reason: String,
    },
}

impl RlError {
    /// The error of an environment.
    pub fn env(e: impl Into<BoxError>) -> Self {
        Self::Env(e.into())
    }
    /// The error of an agent or policy.
    pub fn agent(e: impl Into<BoxError>) -> Self {
        Self::Agent(e.into())
    }
    /// The error of an observer.
    pub fn observer(e: impl Into<BoxError>) -> Self {
        Self::Observer(e.into())
    }
    pub(crate) fn tensors(reason: impl Into<String>) -> Self {
        Self::Tensors {
            reason: reason.into(),
        }
    }
    pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> Self {
        Self::InvalidConfig {
            field,
            reason: reason.into(),
        }
    }
}

/// `Result` with [`RlError`].
pub type Result<T, E = RlError> = std::result::Result<T, E>;
