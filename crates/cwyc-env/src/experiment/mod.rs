//! Experiments on the arena: the agent built for an [`ExperimentConfig`] (presets, config
//! layering), the training driver with its run directory, checkpoints, resume and MCAP logs
//! ([`train()`]), and the analyses of a run (`eval`, `reachability`, `graph`, `goal_map`,
//! `surprise_check`).
//!
//! The agent and its cycle (paper Algorithm 1) are core's (`cwyc_core::Agent`); this module is
//! where the arena meets them. It prints nothing and names no command-line flag: progress and
//! warnings reach the caller through [`train_with`]'s callback, and the front ends (the `cwyc`
//! program, the Python wheel) decide how to show them.

pub mod agent;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod eval;
pub mod goal_map;
pub mod graph;
pub mod logging;
pub mod policy;
pub mod reachability;
pub mod run_lock;
pub mod surprise_check;
pub mod train;

pub use agent::{Agent, Recorded};
pub use config::{ConfigLayers, ExperimentConfig, PRESETS};
pub use error::{Error, Result};
pub use policy::PolicyKind;
pub use train::{CycleStatus, Event, Resume, Summary, TrainOptions, train, train_with};
