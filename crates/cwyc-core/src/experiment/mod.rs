//! Experiments on any world: configs and presets with config layering ([`settings`]), the
//! training driver with its run directory, lock, checkpoints, exact resume and MCAP log
//! ([`train()`], [`driver`]), and the analyses of a run that need nothing but the agent and its
//! world ([`eval`], [`task_graph`]).
//!
//! The world is a parameter: a [`World`] is the world's description (stored in the run's
//! `config.toml`) and makes its environments. The tool-use arena (`ArenaConfig` of crate `cwyc-env`),
//! the point-mass world of core's tests and a Python Gymnasium environment (the wheel's) all
//! train through the same [`train_with`] with the same guarantees (`docs/reliability.md`).
//!
//! Like the rest of core it prints nothing and names no command-line flag: progress and
//! warnings reach the caller through [`train_with`]'s callback, and the front ends (the `cwyc`
//! program, the Python wheel) decide how to show them.

pub mod acting;
pub mod driver;
pub mod eval;
pub mod failure;
pub mod policy;
pub mod run_checkpoint;
pub mod run_lock;
pub mod run_log;
pub mod settings;
pub mod task_graph;
pub mod world;

pub use driver::{
    CycleStatus, Event, Resume, Summary, TrainOptions, read_run_config, run_world_kind, train,
    train_custom, train_with,
};
pub use failure::{Error, Result};
pub use policy::PolicyKind;
pub use settings::{AGENT_PRESETS, ConfigLayers, ExperimentConfig, RunConfig};
pub use world::{Install, SubgoalProbes, World};
