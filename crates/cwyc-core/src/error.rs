//! Typed errors of `cwyc-core`.

use thiserror::Error;

/// Everything that can go wrong in `cwyc-core`.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid config: {field}: {reason}")]
    Config {
        /// Dotted path of the offending field.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A vector has the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    Dimension {
        /// What the vector is.
        what: String,
        /// The length that was expected.
        expected: usize,
        /// The length that was given.
        got: usize,
    },
    /// A coordinate or task name does not exist.
    #[error("unknown {kind} `{name}` (known: {known})")]
    UnknownName {
        /// "coordinate", "task", ...
        kind: &'static str,
        /// The name that was asked for.
        name: String,
        /// The names that exist, comma separated.
        known: String,
    },
    /// A value that must be finite is NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Where the value was found.
        what: String,
    },
    /// A loss of a learning component is NaN or infinite; its parameters were left unchanged.
    #[error("{component}: non-finite loss {loss}")]
    NonFiniteLoss {
        /// The component, e.g. `"forward_model"` or `"goal_proposal[0->1]"`.
        component: String,
        /// The offending value.
        loss: f32,
    },
    /// A tensor operation of a learning component failed.
    #[error("{component}: tensor operation failed: {source}")]
    Tensor {
        /// The component, e.g. `"forward_model"`.
        component: String,
        /// candle's error (it names the op and the shapes).
        #[source]
        source: candle_core::Error,
    },
    /// The optimiser of a learning component refused a step (non-finite gradient) or a state.
    #[error("{component}: optimiser: {source}")]
    Optim {
        /// The component, e.g. `"forward_model"`.
        component: String,
        /// The optimiser's error.
        #[source]
        source: crate::optim::OptimError,
    },
    /// Sampling from an empty replay buffer.
    #[error("cannot sample from an empty replay buffer")]
    EmptyReplay,
    /// A checkpoint file is unreadable, truncated, corrupt or from another program/version.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a checkpoint failed.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The environment refused an action or a reset, or failed (its own error, e.g. the
    /// arena's).
    #[error(transparent)]
    Environment(Box<dyn std::error::Error + Send + Sync>),
    /// A checkpoint state does not fit the component it is loaded into.
    #[error("{component}: state does not match: {reason}")]
    State {
        /// The component.
        component: String,
        /// What does not match.
        reason: String,
    },
}

/// `Result` with [`enum@Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
