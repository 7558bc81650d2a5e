//! The CWYC tool-use arena (paper Sec. 3.1 and Suppl. C) in rapier2d.
//!
//! A top-down 2D world: walls around a square arena, an agent ball driven by a force, and
//! objects of five kinds (static, tool, heavy, unreliable "50%" and random). Motion has ground
//! friction; possession is a physical joint. The observation is
//! `(x, y, o¹x, o¹y, …, ẋ, ẏ, p¹, …, p^d)` with a name for every coordinate
//! ([`Arena::coordinate_names`]).
//!
//! The env is reward-free: tasks ([`cwyc_core::TaskSpec`], one per goal space, listed by
//! [`Arena::tasks`]) turn observations into rewards and success. The env draws one random goal
//! per task at reset ([`Arena::goal`]), as the paper's environment does.
//!
//! The arena is a world of core's experiment driver ([`world`]: `impl World for ArenaConfig`),
//! which trains the CWYC agent on it with run directories, checkpoints, resume and MCAP logs;
//! [`analysis`] holds the analyses of a run that need the arena itself. The physics modules use
//! neither.
//!
//! ```
//! use cwyc_env::{Arena, ArenaConfig};
//! let mut arena = Arena::new(ArenaConfig::preset("tool-use")?)?;
//! arena.reset(42)?;
//! let obs = arena.step(&[1.0, 0.0])?;
//! assert_eq!(obs.len(), arena.coordinate_names().len());
//! # Ok::<(), cwyc_env::ArenaError>(())
//! ```

pub mod analysis;
pub mod arena;
pub mod config;
pub mod error;
pub mod render;
pub mod scene;
pub mod scripted;
pub mod world;

pub use arena::{ACTION_DIM, Arena, env_spec};
pub use config::{ARENA_PRESETS, ArenaConfig, ObjectConfig, ObjectKind};
pub use error::{ArenaError, Result};
pub use world::{ArenaExperiment, Recorded, arena_error, max_competence};
