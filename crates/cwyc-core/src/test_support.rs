//! Shared fixtures of the unit tests: the tool-use arena's observation layout and goal spaces,
//! written out here so `cwyc-core`'s tests do not depend on `cwyc-env`.

use crate::task::GoalSpace;

/// The tool-use arena's 16 coordinate names (`cwyc env info --preset tool-use`).
pub const LAYOUT: [&str; 16] = [
    "agent.x",
    "agent.y",
    "tool.x",
    "tool.y",
    "heavy.x",
    "heavy.y",
    "unreliable.x",
    "unreliable.y",
    "random.x",
    "random.y",
    "agent.vx",
    "agent.vy",
    "tool.held",
    "heavy.held",
    "unreliable.held",
    "random.held",
];

/// The goal spaces of the five tool-use tasks, in task order.
pub fn goal_spaces() -> Vec<GoalSpace> {
    let layout: Vec<String> = LAYOUT.iter().map(|s| s.to_string()).collect();
    [
        ["agent.x", "agent.y"],
        ["tool.x", "tool.y"],
        ["heavy.x", "heavy.y"],
        ["unreliable.x", "unreliable.y"],
        ["random.x", "random.y"],
    ]
    .iter()
    .map(|n| GoalSpace::resolve(n, &layout).expect("the fixture's names are in its layout"))
    .collect()
}

/// A rollout of `steps` transitions in the tool-use layout where only locomotion (task 0) was
/// attempted and not solved, from row-major observations (`steps + 1` rows) and actions.
pub fn locomotion_rollout(
    observations: Vec<f32>,
    actions: Vec<f32>,
    steps: usize,
) -> crate::episode::Rollout {
    crate::episode::Rollout::unsolved_single_task(
        LAYOUT.len(),
        2,
        observations,
        actions,
        0,
        5,
        steps,
    )
}
