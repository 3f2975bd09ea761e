//! The crate's single error type.

/// Everything that can go wrong in this crate. Library code returns these instead of panicking.
#[derive(Debug, thiserror::Error)]
pub enum Td3Error {
    /// A tensor operation failed inside candle.
    #[error("tensor backend: {0}")]
    Candle(#[from] candle_core::Error),
    /// A hyperparameter is out of its valid range; `field` names it as in [`crate::Td3Params`].
    #[error("invalid parameter `{field}` = {value}: expected {expected}")]
    InvalidParameter {
        /// Name of the offending field.
        field: &'static str,
        /// The rejected value, formatted.
        value: String,
        /// What a valid value looks like.
        expected: &'static str,
    },
    /// Action bounds are malformed (length mismatch, non-finite, or `low >= high`).
    #[error("invalid action bounds: {reason}")]
    InvalidBounds {
        /// Why the bounds were rejected.
        reason: String,
    },
    /// A slice has the wrong length.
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
    /// A loss became NaN or infinite during an update; training cannot continue meaningfully.
    #[error("{which} loss became non-finite at update {update_index}")]
    NonFiniteLoss {
        /// `"critic"` or `"actor"`.
        which: &'static str,
        /// Zero-based index of the update that produced it.
        update_index: u64,
    },
    /// A transition does not continue the open episode (its observation differs from the
    /// previous transition's next observation); end episodes with `terminated`/`truncated` or
    /// [`crate::ReplayBuffer::end_episode`].
    #[error("broken episode: {reason}")]
    BrokenEpisode {
        /// What did not line up.
        reason: String,
    },
    /// Episode batching ([`crate::Batching::Episodes`]) met an episode longer than the
    /// history: its late steps would need windows that drop early pairs, which one pass over
    /// the whole episode does not compute. Use a `history_len` of at least the episode length,
    /// or [`crate::Batching::Windows`].
    #[error(
        "episode of {len} transitions is longer than history_len = {history_len}: episode batching needs history_len >= episode length"
    )]
    EpisodeTooLong {
        /// Stored transitions of the episode.
        len: usize,
        /// The configured history length `l`.
        history_len: usize,
    },
    /// The replay buffer holds no transitions to sample from.
    #[error("the replay buffer is empty")]
    EmptyBuffer,
    /// A checkpoint, policy export or serialised buffer is truncated or malformed.
    #[error("corrupt data: {reason}")]
    Corrupt {
        /// What was wrong.
        reason: String,
    },
    /// A checkpoint is well formed but does not match what it is loaded into.
    #[error("checkpoint mismatch: {reason}")]
    Mismatch {
        /// What did not match.
        reason: String,
    },
    /// Reading or writing a checkpoint stream failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, Td3Error>;

/// Returns an error naming `what` if `values` contains NaN or an infinity.
pub(crate) fn check_finite(what: &'static str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Td3Error::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Returns an error naming `what` if `got != expected`.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Td3Error::DimensionMismatch {
            what,
            expected,
            got,
        })
    }
}

/// Builds a [`Td3Error::Corrupt`].
pub(crate) fn corrupt(reason: impl Into<String>) -> Td3Error {
    Td3Error::Corrupt {
        reason: reason.into(),
    }
}
