//! Tasks and goal spaces (paper Suppl. A.1, component \[1\] of Fig. 2).
//!
//! A task is reaching a goal `g_i` in a subset `m_i` of the observation's coordinates (its goal
//! space). The low-level reward is `r_i = -‖s_{m_i} - g_i‖` and success is
//! `succ_i = 1 ⟺ ‖s_{m_i} - g_i‖ ≤ δ_i` (Eq. S2).
//!
//! # No trivial successes ([`SuccessTracker`])
//! S2 read literally counts a task as solved on the first step its goal is within δ, even when
//! it was within δ before the task became active: an untrained G proposes subgoals near the
//! agent, so "locomotion" would succeed at t = 0 of its segment, inflate B's start column and
//! fill the replay with one-step episodes. Our rule, the default:
//! 1. **Reached, not found.** Steps within δ count only after the goal has been out of reach
//!    (‖s_m − g‖ > δ) at some point of the task's segment, the state the segment starts from
//!    included ([`SuccessTracker::begin`]). A goal that was already satisfied when its task
//!    became active must be left and reached again.
//! 2. **Held.** Success needs [`TaskSpec::hold_steps`] consecutive counted steps (default 5,
//!    as the original's `steps_at_target_before_success`), so the earliest success is the 5th
//!    step of a segment.
//!
//! The original used the 5 held steps and an absolute `t ≥ 5` (counted from the rollout's
//! start, not the segment's), and let a stale streak from an earlier use of the task carry
//! over. `hold_steps = 1` with rule 1 is the closest to the paper's S2.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A goal space: named coordinates of the observation vector (`m_i` in the paper).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalSpace {
    /// Coordinate names, e.g. `["tool.x", "tool.y"]`.
    pub names: Vec<String>,
    /// Their indices in the observation vector.
    pub indices: Vec<usize>,
}

impl GoalSpace {
    /// Resolves coordinate names against the observation layout.
    ///
    /// # Errors
    /// [`Error::UnknownName`] if a name is not in `layout`; [`Error::Config`] if `names` is empty.
    pub fn resolve(names: &[&str], layout: &[String]) -> Result<Self> {
        if names.is_empty() {
            return Err(Error::Config {
                field: "goal_space".into(),
                reason: "a goal space needs at least one coordinate".into(),
            });
        }
        let indices = names
            .iter()
            .map(|n| {
                layout
                    .iter()
                    .position(|c| c == n)
                    .ok_or_else(|| Error::UnknownName {
                        kind: "coordinate",
                        name: (*n).to_string(),
                        known: layout.join(", "),
                    })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            names: names.iter().map(|s| s.to_string()).collect(),
            indices,
        })
    }

    /// Dimension of the goal space.
    pub fn dim(&self) -> usize {
        self.indices.len()
    }

    /// Writes the achieved goal `s_m` of observation `obs` into `out`.
    ///
    /// # Panics
    /// If `out.len() != self.dim()` or an index is outside `obs`.
    pub fn achieved_into(&self, obs: &[f32], out: &mut [f32]) {
        assert_eq!(
            out.len(),
            self.dim(),
            "achieved goal buffer has the wrong length"
        );
        for (o, &i) in out.iter_mut().zip(&self.indices) {
            *o = obs[i];
        }
    }

    /// The achieved goal `s_m` of observation `obs`.
    pub fn achieved(&self, obs: &[f32]) -> Vec<f32> {
        self.indices.iter().map(|&i| obs[i]).collect()
    }

    /// `‖s_m - g‖`, the Euclidean distance of the observation's goal coordinates to `goal`.
    ///
    /// # Panics
    /// If `goal.len() != self.dim()`.
    pub fn distance(&self, obs: &[f32], goal: &[f32]) -> f32 {
        assert_eq!(goal.len(), self.dim(), "goal has the wrong length");
        self.indices
            .iter()
            .zip(goal)
            .map(|(&i, g)| (obs[i] - g) * (obs[i] - g))
            .sum::<f32>()
            .sqrt()
    }
}

/// One goal-reaching task (Suppl. A.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    /// Task name, e.g. `"heavy"`.
    pub name: String,
    /// The coordinates the goal lives in.
    pub goal_space: GoalSpace,
    /// Precision δ_i of Eq. S2 (paper and original: 1.0).
    pub delta: f32,
    /// Consecutive steps within δ needed for success, counted after the goal was out of reach
    /// (module docs). 1 is the paper's S2; the original and our default use 5.
    pub hold_steps: u32,
}

impl TaskSpec {
    /// The dense low-level reward `r_i = -‖s_{m_i} - g_i‖` (Suppl. A.1).
    pub fn reward(&self, obs: &[f32], goal: &[f32]) -> f32 {
        -self.goal_space.distance(obs, goal)
    }

    /// Whether `obs` is within δ of `goal` (the condition of Eq. S2 for one step).
    pub fn within(&self, obs: &[f32], goal: &[f32]) -> bool {
        self.goal_space.distance(obs, goal) <= self.delta
    }

    /// Checks the task against an observation dimension.
    ///
    /// # Errors
    /// [`Error::Config`] for δ ≤ 0, non-finite δ, `hold_steps == 0` or an index out of range.
    pub fn validate(&self, obs_dim: usize) -> Result<()> {
        let field = |f: &str| format!("tasks.{}.{f}", self.name);
        if !(self.delta.is_finite() && self.delta > 0.0) {
            return Err(Error::Config {
                field: field("delta"),
                reason: format!("must be a positive number, got {}", self.delta),
            });
        }
        if self.hold_steps == 0 {
            return Err(Error::Config {
                field: field("hold_steps"),
                reason: "must be at least 1".into(),
            });
        }
        if let Some(&i) = self.goal_space.indices.iter().find(|&&i| i >= obs_dim) {
            return Err(Error::Config {
                field: field("goal_space"),
                reason: format!("coordinate index {i} outside an observation of {obs_dim}"),
            });
        }
        Ok(())
    }
}

/// Tracks success of one task over the steps of its segment of a rollout: S2 with the
/// "reached, then held" rule of the [module docs](self).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SuccessTracker {
    streak: u32,
    armed: bool,
}

impl SuccessTracker {
    /// A tracker that has seen nothing yet: it arms at the first step out of reach. Prefer
    /// [`begin`](Self::begin), which also looks at the state the task starts from.
    pub fn new() -> Self {
        Self::default()
    }

    /// A tracker for a task that becomes active in state `obs` with goal `goal`: armed at once
    /// if the goal is out of reach there. Unlike the original, a stale streak never carries
    /// over (the original kept its success counter across uses of a task).
    pub fn begin(task: &TaskSpec, obs: &[f32], goal: &[f32]) -> Self {
        Self {
            streak: 0,
            armed: !task.within(obs, goal),
        }
    }

    /// Whether the goal has been out of reach during this segment, so that steps within δ
    /// count.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Feeds the state after one step; returns `true` once the goal has been within δ for
    /// `hold_steps` consecutive steps after having been out of reach.
    pub fn update(&mut self, task: &TaskSpec, obs: &[f32], goal: &[f32]) -> bool {
        if !task.within(obs, goal) {
            self.armed = true;
            self.streak = 0;
        } else if self.armed {
            self.streak = self.streak.saturating_add(1);
        }
        self.streak >= task.hold_steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> Vec<String> {
        ["agent.x", "agent.y", "tool.x", "tool.y"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    fn task(hold: u32) -> TaskSpec {
        TaskSpec {
            name: "tool".into(),
            goal_space: GoalSpace::resolve(&["tool.x", "tool.y"], &layout()).unwrap(),
            delta: 1.0,
            hold_steps: hold,
        }
    }

    #[test]
    fn reward_and_success_follow_s2() {
        let t = task(1);
        let obs = [0.0, 0.0, 3.0, 4.0];
        assert_eq!(t.reward(&obs, &[0.0, 0.0]), -5.0);
        assert!(t.within(&obs, &[3.0, 5.0]));
        assert!(!t.within(&obs, &[3.0, 5.01]));
        assert_eq!(t.goal_space.achieved(&obs), vec![3.0, 4.0]);
    }

    #[test]
    fn hold_steps_need_consecutive_steps() {
        let t = task(3);
        let near = [0.0, 0.0, 0.0, 0.0];
        let far = [0.0, 0.0, 5.0, 0.0];
        let mut s = SuccessTracker::begin(&t, &far, &[0.0, 0.0]);
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(!s.update(&t, &far, &[0.0, 0.0]));
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(s.update(&t, &near, &[0.0, 0.0]));
    }

    #[test]
    fn a_goal_satisfied_when_the_task_starts_must_be_left_and_reached_again() {
        let t = task(2);
        let near = [0.0, 0.0, 0.2, 0.0];
        let far = [0.0, 0.0, 5.0, 0.0];
        let g = [0.0, 0.0];
        let mut s = SuccessTracker::begin(&t, &near, &g);
        assert!(!s.armed());
        // Staying on the goal never counts, however long.
        for _ in 0..100 {
            assert!(!s.update(&t, &near, &g));
        }
        // Leaving arms it; coming back and holding for 2 steps succeeds.
        assert!(!s.update(&t, &far, &g));
        assert!(s.armed());
        assert!(!s.update(&t, &near, &g));
        assert!(s.update(&t, &near, &g));
        // A fresh tracker (no start state) arms at the first step out of reach too.
        let mut s = SuccessTracker::new();
        assert!(!s.update(&t, &near, &g) && !s.update(&t, &near, &g));
        assert!(!s.update(&t, &far, &g));
        assert!(!s.update(&t, &near, &g) && s.update(&t, &near, &g));
    }

    #[test]
    fn the_earliest_success_is_the_hold_steps_th_step_of_a_segment() {
        let t = task(5);
        let far = [0.0, 0.0, 5.0, 0.0];
        let near = [0.0, 0.0, 0.5, 0.0];
        let g = [0.0, 0.0];
        let mut s = SuccessTracker::begin(&t, &far, &g);
        let first = (1..=20).find(|_| s.update(&t, &near, &g));
        assert_eq!(first, Some(5));
    }

    #[test]
    fn unknown_coordinate_is_named() {
        let err = GoalSpace::resolve(&["hammer.x"], &layout())
            .unwrap_err()
            .to_string();
        assert!(err.contains("hammer.x") && err.contains("agent.x"), "{err}");
        let mut t = task(1);
        t.delta = f32::NAN;
        assert!(t.validate(4).unwrap_err().to_string().contains("delta"));
        t.delta = 1.0;
        t.hold_steps = 0;
        assert!(
            t.validate(4)
                .unwrap_err()
                .to_string()
                .contains("hold_steps")
        );
    }
}
