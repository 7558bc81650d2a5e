//! The value of a goal-proposal network over the arena (paper Fig. 5): `G_{current→next}(s)`
//! with the current task's goal-space coordinates of a start state `s` moved over a grid, and
//! the goal `G` proposes from `s` (Eq. S10).

use crate::Arena;
use cwyc_core::Rng;
use cwyc_core::rng::{derive_seed, tag};
use serde::Serialize;

use crate::ArenaConfig;
use cwyc_core::experiment::eval::Loaded;
use cwyc_core::experiment::{Error, Result};

/// `G`'s value map for one network and one start state.
#[derive(Clone, Debug, Serialize)]
pub struct GoalValueMap {
    /// Current task (whose coordinates vary over the grid).
    pub current: String,
    /// Next task.
    pub next: String,
    /// Env steps of the checkpoint.
    pub env_steps: u64,
    /// Stored positives of the network.
    pub positives: usize,
    /// The start state `s` (observation).
    pub state: Vec<f32>,
    /// Observation coordinate names.
    pub coordinates: Vec<String>,
    /// Grid x coordinates (columns).
    pub xs: Vec<f32>,
    /// Grid y coordinates (rows, bottom to top).
    pub ys: Vec<f32>,
    /// `value[row][col] = G(s with the current task's coordinates at (xs[col], ys[row]))`.
    pub value: Vec<Vec<f32>>,
    /// The goal `G` proposes from `s` (the current task's coordinates).
    pub proposed: Vec<f32>,
}

/// Largest grid side of [`goal_value_map`] (10⁶ network evaluations).
pub const MAX_GRID: usize = 1000;

/// Computes the map of network `current → next` (task names) on a `grid × grid` grid over the
/// arena, from the start state of episode seed `derive(seed, [goal_map, start])`.
///
/// # Errors
/// [`Error::Config`] for unknown tasks, `current == next`, a fixed (non-learned) goal proposal,
/// a current task whose goal space is not 2-d, or `grid == 0`.
pub fn goal_value_map(
    loaded: &Loaded<ArenaConfig>,
    current: &str,
    next: &str,
    grid: usize,
    start: u64,
) -> Result<GoalValueMap> {
    let names = loaded.agent.task_names();
    let find = |n: &str| {
        names.iter().position(|t| t == n).ok_or_else(|| {
            Error::config(
                "task",
                format!("unknown task `{n}` (tasks: {})", names.join(", ")),
            )
        })
    };
    let (c, n) = (find(current)?, find(next)?);
    if c == n {
        return Err(Error::config("goal map", "needs two different tasks"));
    }
    if !(1..=MAX_GRID).contains(&grid) {
        return Err(Error::config(
            "grid",
            format!("must be in 1..={MAX_GRID}, got {grid}"),
        ));
    }
    let space = &loaded.agent.tasks()[c].goal_space;
    if space.dim() != 2 {
        return Err(Error::config(
            "goal map",
            format!("task `{current}` has a {}-d goal space", space.dim()),
        ));
    }
    let cfg = &loaded.config;
    let mut arena = Arena::new(cfg.env.clone())?;
    let seed = derive_seed(cfg.seed, &[tag("goal_map"), start]);
    let state = arena.reset(seed)?.to_vec();
    let e = cfg.env.half_size;
    let xs: Vec<f32> = (0..grid)
        .map(|i| -e + (i as f32 + 0.5) * (2.0 * e / grid as f32))
        .collect();
    let goals = &loaded.agent.goals;
    let mut value = vec![vec![0.0f32; grid]; grid];
    let mut s = state.clone();
    for (r, &y) in xs.iter().enumerate() {
        for (col, &x) in xs.iter().enumerate() {
            s[space.indices[0]] = x;
            s[space.indices[1]] = y;
            value[r][col] = goals.value(c, n, &s)?.ok_or_else(|| {
                Error::config(
                    "goal map",
                    "the run's goal proposal is not learned (kind crafted or random)",
                )
            })?;
        }
    }
    let mut rng = Rng::derive(seed, &[tag("goal_map/propose")]);
    let proposed = goals.propose(&[c, n], 0, &state, &mut rng)?;
    Ok(GoalValueMap {
        current: current.into(),
        next: next.into(),
        env_steps: loaded.progress.env_steps,
        positives: goals.positives(c, n),
        coordinates: arena.coordinate_names().to_vec(),
        state,
        ys: xs.clone(),
        xs,
        value,
        proposed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cwyc_core::experiment::ConfigLayers;
    use cwyc_core::experiment::{Resume, TrainOptions, train};

    #[test]
    fn value_map_of_a_trained_network_and_its_errors() {
        let dir = tempfile::tempdir().unwrap();
        let c = ConfigLayers {
            sets: [
                "env.episode_len=60",
                "agent.rollouts=2",
                "agent.sac.hidden=[16, 16]",
                "agent.sac.train_iterations=2",
                "steps=120",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect(),
            ..ConfigLayers::default()
        }
        .resolve::<ArenaConfig>()
        .unwrap();
        let opts = TrainOptions {
            run_dir: dir.path().into(),
            resume: Resume::Never,
            threads: 1,
            max_cycles: None,
        };
        train(Some(&c), &opts, &mut || false).unwrap();
        let loaded = cwyc_core::experiment::eval::load_latest::<ArenaConfig>(dir.path()).unwrap();
        let m = goal_value_map(&loaded, "locomotion", "tool", 4, 0).unwrap();
        assert_eq!(m.value.len(), 4);
        assert!(
            m.value
                .iter()
                .flatten()
                .all(|v| v.is_finite() && *v > 0.0 && *v <= 1.0)
        );
        assert_eq!(m.proposed.len(), 2);
        assert_eq!(m.state.len(), m.coordinates.len());
        let e = goal_value_map(&loaded, "locomotion", "hammer", 4, 0).unwrap_err();
        assert!(e.to_string().contains("hammer"), "{e}");
        let e = goal_value_map(&loaded, "tool", "tool", 4, 0).unwrap_err();
        assert!(e.to_string().contains("two different"), "{e}");
    }
}
