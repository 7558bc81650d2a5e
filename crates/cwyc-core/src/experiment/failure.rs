//! Errors of the experiment driver and the analyses of a run ([`crate::experiment`]): one
//! enum, each variant naming what went wrong and where (config key, file, component). A
//! world's own errors (the arena's, a Python environment's exception) travel inside
//! [`Error::Core`] as [`crate::Error::Environment`]; [`Error::world_source`] finds them.

use std::path::PathBuf;

/// Everything the training, evaluation and analysis commands can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config key is unknown, has the wrong type, or an invalid value.
    #[error("config: {key}: {reason}")]
    Config {
        /// Dotted path of the key (`agent.sac.lr`), or the layer (`override key=value`, a file).
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// No preset of that name.
    #[error("unknown preset `{name}` (known: {known})")]
    UnknownPreset {
        /// The requested name.
        name: String,
        /// The known names.
        known: String,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint is missing, truncated, corrupt, of another version, or does not belong to
    /// this run.
    #[error("checkpoint {}: {reason}", path.display())]
    Checkpoint {
        /// The checkpoint file or directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A run directory is missing something or holds another run.
    #[error("run directory {}: {reason}", path.display())]
    RunDir {
        /// The run directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A new run was asked for in a directory that already holds one.
    #[error("run directory {} already holds a run (config.toml, checkpoints/); \
             resume it or choose another directory", path.display())]
    RunExists {
        /// The run directory.
        path: PathBuf,
    },
    /// A learning component failed (non-finite loss, bad state, dimension mismatch), or the
    /// world did ([`crate::Error::Environment`]).
    #[error(transparent)]
    Core(#[from] crate::Error),
    /// The MCAP log could not be written or read.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    /// Training stopped on request (SIGINT/SIGTERM or Ctrl-C in Python) after writing a
    /// checkpoint.
    #[error("interrupted after cycle {cycle}; checkpoint written, resume the run to continue")]
    Interrupted {
        /// The last completed cycle.
        cycle: u64,
    },
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// The world's own error, if this is one (the arena's `ArenaError`, a Python exception):
    /// front ends downcast it to show it as itself.
    pub fn world_source(&self) -> Option<&(dyn std::error::Error + Send + Sync + 'static)> {
        match self {
            Self::Core(crate::Error::Environment(source)) => Some(source.as_ref()),
            _ => None,
        }
    }

    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }

    /// [`Error::Io`] for an I/O failure that a core file helper (`crate::storage`)
    /// reported; any other core error as [`Error::Core`].
    pub fn from_storage(e: crate::Error) -> Self {
        match e {
            crate::Error::Io { path, source } => Self::Io {
                path: path.into(),
                source,
            },
            other => Self::Core(other),
        }
    }

    /// An [`Error::Config`].
    pub fn config(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Config {
            key: key.into(),
            reason: reason.into(),
        }
    }
}
