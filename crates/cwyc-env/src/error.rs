//! Typed errors of the arena.

use thiserror::Error;

/// Everything that can go wrong when configuring or stepping the arena.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum ArenaError {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid arena config: {field}: {reason}")]
    Config {
        /// Dotted path of the offending field, e.g. `objects.heavy.mass`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The TOML text could not be parsed (unknown keys are rejected here).
    #[error("arena config: {0}")]
    Toml(#[from] toml::de::Error),
    /// No preset of that name.
    #[error("unknown arena preset `{name}` (known: {known})")]
    UnknownPreset {
        /// The name asked for.
        name: String,
        /// The presets that exist.
        known: String,
    },
    /// The action has the wrong number of components.
    #[error("action must have {expected} components, got {got}")]
    ActionLength {
        /// Components expected (2: `F_x, F_y`).
        expected: usize,
        /// Components given.
        got: usize,
    },
    /// The action contains NaN or ±∞.
    #[error("action component {index} is not finite ({value})")]
    NonFiniteAction {
        /// Which component.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// Rejection sampling of the start arrangement or the goals did not find a valid layout.
    #[error("could not place {what} after {attempts} attempts; loosen the spawn distances")]
    Spawn {
        /// What could not be placed.
        what: String,
        /// How many samples were tried.
        attempts: usize,
    },
    /// No task of that name.
    #[error("unknown task `{name}` (known: {known})")]
    UnknownTask {
        /// The name asked for.
        name: String,
        /// The tasks that exist.
        known: String,
    },
    /// Writing an image failed.
    #[error("rendering: {0}")]
    Render(String),
}

/// `Result` with [`ArenaError`].
pub type Result<T, E = ArenaError> = std::result::Result<T, E>;
