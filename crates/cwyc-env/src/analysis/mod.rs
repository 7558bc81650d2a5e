//! Analyses of a run that need the arena itself: how well the heavy object can be brought
//! anywhere ([`reachability`]), G's subgoals over the arena ([`goal_map`]), and whether the
//! forward model flags the physics' pickups ([`surprise_check`]). The analyses that need only
//! the agent and its world (evaluation, the task graph) are core's
//! (`cwyc_core::experiment::eval`, `task_graph`).

pub mod goal_map;
pub mod reachability;
pub mod surprise_check;
