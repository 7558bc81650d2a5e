//! The random goal proposal (the `random-goals` ablation, paper Sec. 3): every subgoal
//! coordinate uniform in a fixed box, whatever the state. Learns nothing.

use serde::{Deserialize, Serialize};

use super::{GoalProposer, NetworkLoss};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::Rollout;
use crate::task::GoalSpace;

/// Settings of the random goal proposal (ablation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomGoalConfig {
    /// Lower bound of every goal coordinate. Ours: −10 (the arena interior); the original drew
    /// from an annulus of radius 5–10 in its 30 × 30 arena.
    pub low: f32,
    /// Upper bound of every goal coordinate. Ours: 10.
    pub high: f32,
}

impl Default for RandomGoalConfig {
    fn default() -> Self {
        Self {
            low: -10.0,
            high: 10.0,
        }
    }
}

impl RandomGoalConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming `goal_proposal.low` unless `low < high`, both finite.
    pub fn validate(&self) -> Result<()> {
        if self.low.is_finite() && self.high.is_finite() && self.low < self.high {
            Ok(())
        } else {
            Err(Error::Config {
                field: "goal_proposal.low".into(),
                reason: "needs finite low < high".into(),
            })
        }
    }
}

/// Uniform random subgoals in `[low, high)` per coordinate.
#[derive(Clone, Debug)]
pub struct RandomGoals {
    config: RandomGoalConfig,
    obs_dim: usize,
    goal_spaces: Vec<GoalSpace>,
}

impl RandomGoals {
    /// The proposal for observations of `obs_dim` and the tasks' goal spaces.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or a goal space outside the observation.
    pub fn new(
        config: &RandomGoalConfig,
        obs_dim: usize,
        goal_spaces: Vec<GoalSpace>,
    ) -> Result<Self> {
        config.validate()?;
        super::check_spaces(obs_dim, &goal_spaces)?;
        Ok(Self {
            config: config.clone(),
            obs_dim,
            goal_spaces,
        })
    }
}

impl GoalProposer for RandomGoals {
    fn name(&self) -> &str {
        "random"
    }

    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn goal_spaces(&self) -> &[GoalSpace] {
        &self.goal_spaces
    }

    fn propose(&self, chain: &[usize], pos: usize, obs: &[f32], rng: &mut Rng) -> Result<Vec<f32>> {
        super::check_request(self.obs_dim, self.goal_spaces.len(), chain, pos, obs)?;
        Ok((0..self.goal_spaces[chain[pos]].dim())
            .map(|_| rng.uniform_range(self.config.low, self.config.high))
            .collect())
    }

    /// `None`: the goals are noise only.
    fn propose_noiseless(&self, _: &[usize], _: usize, _: &[f32]) -> Result<Option<Vec<f32>>> {
        Ok(None)
    }

    fn observe(&mut self, _: &Rollout, _: &mut Rng) -> Result<()> {
        Ok(())
    }

    fn update(&mut self, _: u64) -> Result<Vec<NetworkLoss>> {
        Ok(Vec::new())
    }

    fn state(&self) -> Result<Vec<u8>> {
        Ok(Vec::new())
    }

    fn restore(&mut self, state: &[u8]) -> Result<()> {
        super::restore_nothing("random", state)
    }
}
