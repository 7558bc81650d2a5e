//! The training side of `cwyc`: the agent on the arena (rollouts and learning, paper
//! Algorithm 1), experiment configs and presets, the training driver with checkpoints, resume
//! and MCAP logs, and the analyses (`eval`, `reachability`, `graph`).
//!
//! The `cwyc` binary (`src/main.rs`) and the Python wheel (`crates/cwyc-py`) are thin front ends
//! over this library.

pub mod agent;
pub mod checkpoint;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod goal_map;
pub mod graph;
pub mod logging;
pub mod policy;
pub mod reachability;
pub mod run_lock;
pub mod surprise_check;
pub mod train;

pub use agent::{Agent, Episode};
pub use cwyc_core::Controller;
pub use cwyc_core::{RolloutJob, RolloutSpec};
pub use error::{Error, Result};
pub use experiment::{ConfigLayers, ExperimentConfig, PRESETS};
pub use policy::PolicyKind;
pub use train::{CycleStatus, Report, Resume, Summary, TrainOptions, train, train_with};
