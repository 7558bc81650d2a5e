//! What a task's learner stores of a rollout: the reward it learns from and, optionally,
//! hindsight goal relabelling (HER, Andrychowicz et al. 2017, "Hindsight Experience Replay").
//!
//! **Reward.** The paper's low-level reward is dense, `r = −‖s'_m − g‖` (Suppl. A.1,
//! [`Reward::Distance`], the default). [`Reward::Sparse`] is HER's and the Fetch tasks':
//! `0` when `s'` is within the task's δ of the goal, else `−1` (gymnasium-robotics'
//! `compute_reward`, `−(d > δ)`).
//!
//! **Relabelling.** With [`RelabelConfig::Future`], every transition `(s_t, g, a_t, r, s_{t+1})`
//! of a task's segment (the contiguous steps in which that task is active in one rollout, so
//! its learner's goal is meaningful there) is stored once as collected and `k` more times with
//! the goal replaced by what the task's coordinates became at a later step of the same segment:
//! `g' = s_{t'}[m]` with `t'` drawn uniformly from `t + 1 ..= e + 1` (`e` the segment's last
//! step), the reward recomputed for `g'`. This is HER's `future` strategy with `k` relabelled
//! goals per transition (the original's `her_cwyc` experiments: `k = 4`; SB3's
//! `HerReplayBuffer` with `n_sampled_goal = k`). Deviation, documented: the relabelled copies
//! are stored in the replay buffer when the rollout is ingested (as SB3's offline variant and
//! the original do), not drawn anew at every sampled batch (baselines' online variant, where
//! the relabelled fraction of a batch is `k / (k + 1)`); stored, the fraction is the same and the
//! buffer is checkpointed with its copies, so resume stays exact. A relabelled transition is
//! never terminal (the task's success needs its hold steps and an armed goal, which a
//! hindsight goal does not have; bootstrapping through `V(s')` is always right for it), and is
//! truncated where the original is.
//!
//! The index `t'` is drawn from the task learner's own stream, so the copies are the same on
//! any thread count, and with relabelling off nothing is drawn (runs without it are
//! unchanged bit for bit).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::task::TaskSpec;

/// The reward a task's learner learns from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Reward {
    /// `−‖s'_m − g‖` (Suppl. A.1).
    #[default]
    Distance,
    /// `0` within δ of the goal, else `−1` (HER, gymnasium-robotics).
    Sparse,
}

impl Reward {
    /// The reward of reaching `next_obs` for `goal` in `task`.
    pub fn of(self, task: &TaskSpec, next_obs: &[f32], goal: &[f32]) -> f32 {
        match self {
            Self::Distance => task.reward(next_obs, goal),
            Self::Sparse => {
                if task.within(next_obs, goal) {
                    0.0
                } else {
                    -1.0
                }
            }
        }
    }
}

/// Hindsight goal relabelling of the goal-conditioned replay (module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RelabelConfig {
    /// Store transitions as collected (the paper).
    Off {},
    /// HER's `future` strategy: `k` more copies of every transition with goals achieved later
    /// in its segment.
    Future {
        /// Relabelled copies per transition (HER's and the original's 4).
        k: usize,
    },
}

impl Default for RelabelConfig {
    fn default() -> Self {
        Self::Off {}
    }
}

/// Most relabelled copies per transition.
pub const MAX_K: usize = 64;

impl RelabelConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`Error::Config`] (field `agent.relabel.k`) for `k` of 0 or above [`MAX_K`].
    pub fn validate(&self) -> Result<()> {
        if let Self::Future { k } = self
            && !(1..=MAX_K).contains(k)
        {
            return Err(Error::Config {
                field: "agent.relabel.k".into(),
                reason: format!("must be in 1..={MAX_K}, got {k}"),
            });
        }
        Ok(())
    }

    /// Relabelled copies per transition (0 when off).
    pub fn copies(&self) -> usize {
        match self {
            Self::Off {} => 0,
            Self::Future { k } => *k,
        }
    }
}

/// The last step of the segment each step belongs to: `ends[t]` is the largest `e ≥ t` with
/// `active[t..=e]` all equal to `active[t]`.
pub fn segment_ends(active: &[usize]) -> Vec<usize> {
    let mut ends = vec![0; active.len()];
    for t in (0..active.len()).rev() {
        ends[t] = if t + 1 < active.len() && active[t + 1] == active[t] {
            ends[t + 1]
        } else {
            t
        };
    }
    ends
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::GoalSpace;

    #[test]
    fn segments_end_where_the_active_task_changes() {
        assert_eq!(segment_ends(&[0, 0, 1, 1, 1, 0]), [1, 1, 4, 4, 4, 5]);
        assert_eq!(segment_ends(&[2]), [0]);
        assert!(segment_ends(&[]).is_empty());
    }

    #[test]
    fn sparse_reward_is_zero_within_delta_only() {
        let names = vec!["x".to_string(), "y".to_string()];
        let task = TaskSpec {
            name: "reach".into(),
            goal_space: GoalSpace::resolve(&["x", "y"], &names).unwrap(),
            delta: 0.1,
            hold_steps: 1,
        };
        assert_eq!(Reward::Sparse.of(&task, &[0.05, 0.0], &[0.0, 0.0]), 0.0);
        assert_eq!(Reward::Sparse.of(&task, &[0.2, 0.0], &[0.0, 0.0]), -1.0);
        assert_eq!(Reward::Distance.of(&task, &[0.3, 0.4], &[0.0, 0.0]), -0.5);
    }

    #[test]
    fn k_is_bounded() {
        assert!(RelabelConfig::Future { k: 0 }.validate().is_err());
        assert!(RelabelConfig::Future { k: 65 }.validate().is_err());
        RelabelConfig::Future { k: 4 }.validate().unwrap();
        assert_eq!(RelabelConfig::default().copies(), 0);
    }
}
