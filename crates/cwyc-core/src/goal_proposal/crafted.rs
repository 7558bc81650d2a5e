//! The crafted goal proposal, the upper baseline of Suppl. F: the subgoal of the current task
//! is the next task's current coordinates `s_{m_next}` (e.g. "go to where the tool is"), what
//! a person who knows the arena would propose. Learns nothing.

use serde::{Deserialize, Serialize};

use super::{GoalProposer, NetworkLoss};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::Rollout;
use crate::task::GoalSpace;

/// The crafted proposal has no settings; the empty struct rejects stray keys.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CraftedGoalConfig {}

/// The next task's current coordinates as the current task's goal.
#[derive(Clone, Debug)]
pub struct CraftedGoals {
    obs_dim: usize,
    goal_spaces: Vec<GoalSpace>,
}

impl CraftedGoals {
    /// The proposal for observations of `obs_dim` and the tasks' goal spaces.
    ///
    /// # Errors
    /// [`Error::Config`] for a goal space outside the observation.
    pub fn new(obs_dim: usize, goal_spaces: Vec<GoalSpace>) -> Result<Self> {
        super::check_spaces(obs_dim, &goal_spaces)?;
        Ok(Self {
            obs_dim,
            goal_spaces,
        })
    }
}

impl GoalProposer for CraftedGoals {
    fn name(&self) -> &str {
        "crafted"
    }

    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn goal_spaces(&self) -> &[GoalSpace] {
        &self.goal_spaces
    }

    /// # Errors
    /// [`Error::Dimension`] when the next task's goal space has another width than the
    /// current one's (no such goal exists).
    fn propose(&self, chain: &[usize], pos: usize, obs: &[f32], _: &mut Rng) -> Result<Vec<f32>> {
        super::check_request(self.obs_dim, self.goal_spaces.len(), chain, pos, obs)?;
        let (gc, gn) = (
            &self.goal_spaces[chain[pos]],
            &self.goal_spaces[chain[pos + 1]],
        );
        if gc.dim() != gn.dim() {
            return Err(Error::Dimension {
                what: "goal_proposal: crafted goal (next task's coordinates)".into(),
                expected: gc.dim(),
                got: gn.dim(),
            });
        }
        Ok(gn.achieved(obs))
    }

    fn propose_noiseless(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
    ) -> Result<Option<Vec<f32>>> {
        self.propose(chain, pos, obs, &mut Rng::seed_from_u64(0))
            .map(Some)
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
        super::restore_nothing("crafted", state)
    }
}
