//! Tasks and goal spaces (paper Suppl. A.1, component \[1\] of Fig. 2).
//!
//! A task is reaching a goal `g_i` in a subset `m_i` of the observation's coordinates (its goal
//! space). The low-level reward is `r_i = -‖s_{m_i} - g_i‖` and success is
//! `succ_i = 1 ⟺ ‖s_{m_i} - g_i‖ ≤ δ_i` (Eq. S2).
//!
//! The original code additionally required the goal to be held for 5 consecutive steps
//! (reference §1.11, `steps_at_target_before_success`). [`TaskSpec::hold_steps`] offers that
//! option; its default of 1 is the paper's plain S2.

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
    /// Consecutive steps within δ needed for success. 1 is the paper's S2; the original used 5.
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

/// Tracks success of one task over consecutive steps, implementing S2 with the optional
/// hold requirement ([`TaskSpec::hold_steps`]).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SuccessTracker {
    streak: u32,
}

impl SuccessTracker {
    /// A tracker with no streak. Create (or [`reset`](Self::reset)) one whenever a task becomes
    /// active; unlike the original, a stale streak never carries over (reference §1.11 quirk).
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the current streak.
    pub fn reset(&mut self) {
        self.streak = 0;
    }

    /// Feeds one step; returns `true` once the goal has been within δ for `hold_steps` steps.
    pub fn update(&mut self, task: &TaskSpec, obs: &[f32], goal: &[f32]) -> bool {
        if task.within(obs, goal) {
            self.streak = self.streak.saturating_add(1);
        } else {
            self.streak = 0;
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
        let mut s = SuccessTracker::new();
        let near = [0.0, 0.0, 0.0, 0.0];
        let far = [0.0, 0.0, 5.0, 0.0];
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(!s.update(&t, &far, &[0.0, 0.0]));
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(!s.update(&t, &near, &[0.0, 0.0]));
        assert!(s.update(&t, &near, &[0.0, 0.0]));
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
