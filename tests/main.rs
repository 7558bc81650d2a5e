//! Integration tests of the cwyc workspace, compiled into one test binary.

/// The crate dependency rules of ARCHITECTURE.md.
mod architecture;
/// The arena's physics invariants, solvability, determinism and error paths.
mod arena;
/// The task hierarchy in the real arena: chains hand over, no trivial successes.
mod chains;
/// Components of one's own (every trait) train, checkpoint and resume through the driver.
mod custom_components;
/// Goal proposal G learning from real pickups and attachments.
mod goal_proposal;
/// Run-directory hardening: the lock, rejected commands, checkpoint fallback, `--set` inputs.
mod hardening;
mod sac_learning;
/// The task selector driven by the outcomes of real rollouts.
mod selector;
/// Surprise on a small forward model trained in the real arena.
mod surprise;
/// The training loop end to end: presets, determinism, resume, checkpoint errors.
mod training;
