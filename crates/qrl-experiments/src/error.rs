//! The experiments crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong while configuring, running or reporting an experiment.
///
/// Errors from the layers below are wrapped unchanged, so the message still names the
/// real cause; file errors always carry the path they concern.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExperimentError {
    /// Reading, writing or renaming a file or directory failed.
    #[error("{action} `{path}`: {source}")]
    Io {
        /// What was being done ("reading", "writing", "creating directory", ...).
        action: &'static str,
        /// The file or directory concerned.
        path: PathBuf,
        /// The underlying operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// A TOML file or string could not be parsed, or named an unknown key.
    #[error("invalid configuration in {origin}: {message}")]
    Config {
        /// Where the configuration came from (a path, a preset name or `--set`).
        origin: String,
        /// What is wrong, naming the offending key where known.
        message: String,
    },
    /// A configuration value is out of range.
    #[error("invalid value for `{key}`: {reason}")]
    InvalidValue {
        /// Dotted path of the offending key (e.g. `train.trajectories`).
        key: String,
        /// Why it is invalid.
        reason: String,
    },
    /// No preset of that name is shipped.
    #[error("unknown preset `{name}`; available presets: {available}")]
    UnknownPreset {
        /// The name that was asked for.
        name: String,
        /// Comma-separated list of the shipped presets.
        available: String,
    },
    /// `--resume` was given a run directory written with a different configuration.
    #[error("run directory `{path}` was written with a different configuration ({detail})")]
    ResumeMismatch {
        /// The run directory.
        path: PathBuf,
        /// Which part differs.
        detail: String,
    },
    /// A run directory or log file is not in the expected format.
    #[error("malformed run data in `{path}`: {message}")]
    Malformed {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// JSON (de)serialisation failed.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    /// The environment layer reported an error.
    #[error(transparent)]
    Env(#[from] qenv::QenvError),
    /// The agent layer reported an error.
    #[error(transparent)]
    Agent(#[from] td3::Td3Error),
    /// The deep-RL layer (DQN, REINFORCE) reported an error.
    #[error(transparent)]
    Drl(#[from] drl::DrlError),
    /// The simulation layer reported an error.
    #[error(transparent)]
    Sim(#[from] qsim::QsimError),
    /// A model-based baseline reported an error.
    #[error(transparent)]
    Control(#[from] qcontrol::QcontrolError),
    /// The linear-feedback policy gradient failed.
    #[error(transparent)]
    LinearPg(#[from] linear_pg::LinearPgError),
    /// The training loop or the evaluation reported an error of its own (a setting out of
    /// range, a size mismatch, an unreadable tensor file).
    #[error(transparent)]
    Rl(rl_core::RlError),
    /// A plot could not be drawn.
    #[error("plotting `{path}`: {message}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, ExperimentError>;

impl From<rl_core::RlError> for ExperimentError {
    /// Unwraps the errors of the components `rl-core` is generic over, so an environment's,
    /// agent's or observer's error keeps its own variant.
    fn from(e: rl_core::RlError) -> Self {
        use rl_core::RlError as R;
        match e {
            R::Env(b) => match b.downcast::<qenv::QenvError>() {
                Ok(q) => Self::Env(*q),
                Err(b) => Self::Rl(R::Env(b)),
            },
            R::Agent(b) => match b.downcast::<td3::Td3Error>() {
                Ok(t) => Self::Agent(*t),
                Err(b) => match b.downcast::<drl::DrlError>() {
                    Ok(d) => Self::Drl(*d),
                    Err(b) => Self::Rl(R::Agent(b)),
                },
            },
            R::Observer(b) => match b.downcast::<ExperimentError>() {
                Ok(x) => *x,
                Err(b) => Self::Rl(R::Observer(b)),
            },
            other => Self::Rl(other),
        }
    }
}

impl ExperimentError {
    /// Wraps an IO error with the action and path it concerns.
    pub fn io(action: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            action,
            path: path.into(),
            source,
        }
    }

    /// An out-of-range configuration value.
    pub fn invalid(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidValue {
            key: key.into(),
            reason: reason.into(),
        }
    }
}
