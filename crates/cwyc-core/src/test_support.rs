//! Shared fixtures of the unit tests: the tool-use arena's observation layout and goal spaces,
//! written out here so `cwyc-core`'s tests do not depend on `cwyc-env`.

use crate::rollout_record::{Rollout, RolloutParts, Surprise};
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

/// The parts of a rollout of `chain` with these solve steps on `observations` (`T + 1` rows
/// of `obs_dim`): each step belongs to the task of its chain segment (a failed task's segment
/// runs to the end), actions of width 2 are 0, there are `n_tasks` tasks with 2-d goals (0 at
/// every step), rewards are −1, and every task is solvable.
pub fn chain_parts(
    chain: &[usize],
    solved_at: Vec<Option<usize>>,
    obs_dim: usize,
    observations: Vec<f32>,
    max_steps: usize,
    n_tasks: usize,
) -> RolloutParts {
    let steps = (observations.len() / obs_dim).saturating_sub(1);
    let mut active = vec![chain[0]; steps];
    let mut start = 0;
    for (m, s) in solved_at.iter().enumerate() {
        let end = s.map_or(steps, |s| s + 1).min(steps);
        for a in &mut active[start.min(end)..end] {
            *a = chain[m];
        }
        match s {
            Some(s) => start = s + 1,
            None => break,
        }
    }
    RolloutParts {
        obs_dim,
        action_dim: 2,
        goal_dims: vec![2; n_tasks],
        observations,
        actions: vec![0.0; 2 * steps],
        active,
        chain: chain.to_vec(),
        solved_at,
        max_steps,
        goals: vec![0.0; 2 * steps],
        rewards: vec![-1.0; steps],
        env_seed: 0,
        solvable: vec![true; n_tasks],
    }
}

/// `parts` built, with a surprise flag at each `(step, task)`.
pub fn with_surprise(parts: RolloutParts, flags: &[(usize, usize)]) -> Rollout {
    let mut r = Rollout::new(parts).expect("a consistent fixture");
    let mut s = Surprise::none(r.len(), r.n_tasks());
    for &(t, task) in flags {
        s.set(t, task, true);
    }
    r.set_surprise(s).expect("the mask fits");
    r
}

/// A rollout of `steps` transitions in the tool-use layout where only locomotion (task 0) was
/// attempted and not solved, from row-major observations (`steps + 1` rows) and actions.
pub fn locomotion_rollout(observations: Vec<f32>, actions: Vec<f32>, steps: usize) -> Rollout {
    let parts = RolloutParts::unsolved(
        0,
        &[0.0; 2],
        vec![2; 5],
        observations,
        actions,
        vec![-1.0; steps],
    );
    Rollout::new(parts).expect("a consistent fixture")
}
