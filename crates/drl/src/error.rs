//! The crate's single error type.

/// Everything that can go wrong in this crate. Library code returns these instead of
/// panicking.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DrlError {
    /// A tensor operation failed inside candle.
    #[error("tensor backend: {0}")]
    Candle(#[from] candle_core::Error),
    /// A hyperparameter is out of its valid range; `field` names it as in the params struct.
    #[error("invalid parameter `{field}` = {value}: expected {expected}")]
    InvalidParameter {
        /// Name of the offending field.
        field: &'static str,
        /// The rejected value, formatted.
        value: String,
        /// What a valid value looks like.
        expected: &'static str,
    },
    /// A slice has the wrong length (an observation, or a size the environment reported).
    #[error("dimension mismatch for {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which input (for example `"observation"`).
        what: &'static str,
        /// The expected length.
        expected: usize,
        /// The length received.
        got: usize,
    },
    /// An input contains NaN or an infinity.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which input (for example `"reward"`).
        what: &'static str,
        /// Position of the first non-finite element.
        index: usize,
    },
    /// An action index is not below the number of actions.
    #[error("action {action} out of range: there are {n_actions} actions")]
    InvalidAction {
        /// The rejected index.
        action: usize,
        /// Number of actions.
        n_actions: usize,
    },
    /// A loss became NaN or infinite; training cannot continue meaningfully.
    #[error("{which} loss became non-finite at update {update}")]
    NonFiniteLoss {
        /// `"q"` (DQN) or `"policy"` (REINFORCE).
        which: &'static str,
        /// Zero-based index of the update that produced it.
        update: u64,
    },
    /// The environment reported an error; its message and source chain are kept.
    #[error(transparent)]
    Env(Box<dyn std::error::Error + Send + Sync + 'static>),
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, DrlError>;

impl DrlError {
    /// Wraps an environment's error.
    pub fn env(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Env(Box::new(e))
    }
}

/// Builds a [`DrlError::InvalidParameter`].
pub(crate) fn invalid(
    field: &'static str,
    value: impl std::fmt::Display,
    expected: &'static str,
) -> DrlError {
    DrlError::InvalidParameter {
        field,
        value: value.to_string(),
        expected,
    }
}

/// Returns an error naming `what` if `values` contains NaN or an infinity.
pub(crate) fn check_finite(what: &'static str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(DrlError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Returns an error naming `what` if `got != expected`.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(DrlError::DimensionMismatch {
            what,
            expected,
            got,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_errors_keep_their_message() {
        let io = std::io::Error::other("no such qubit");
        let e = DrlError::env(io);
        assert_eq!(e.to_string(), "no such qubit");
        assert!(matches!(e, DrlError::Env(_)));
    }

    #[test]
    fn checks_name_the_input() {
        let e = check_finite("observation", &[0.0, f32::NAN]).unwrap_err();
        assert!(matches!(
            e,
            DrlError::NonFinite {
                what: "observation",
                index: 1
            }
        ));
        assert!(check_len("observation", 3, 3).is_ok());
        let e = check_len("observation", 3, 2).unwrap_err();
        assert!(e.to_string().contains("expected 3, got 2"), "{e}");
    }
}
