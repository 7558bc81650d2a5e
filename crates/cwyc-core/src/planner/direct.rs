//! The direct planner: every task attempted straight from the start, no subtasks (the SAC
//! baseline of Sec. 3.2).

use serde::{Deserialize, Serialize};

use super::{TaskPlanner, empty_state, no_tasks, restore_empty};
use crate::error::Result;
use crate::rng::Rng;
use crate::rollout_record::Rollout;

/// The direct planner has no settings; the empty struct rejects stray keys.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DirectPlannerConfig {}

/// Every chain is the final task alone.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DirectPlanner {
    n_tasks: usize,
}

impl DirectPlanner {
    /// A direct planner over `n_tasks` tasks.
    ///
    /// # Errors
    /// [`crate::Error::Config`] for `n_tasks == 0`.
    pub fn new(n_tasks: usize) -> Result<Self> {
        if n_tasks == 0 {
            return Err(no_tasks());
        }
        Ok(Self { n_tasks })
    }
}

impl TaskPlanner for DirectPlanner {
    fn name(&self) -> &str {
        "direct"
    }

    fn n_tasks(&self) -> usize {
        self.n_tasks
    }

    fn plan(&self, final_task: usize, _rng: &mut Rng) -> Vec<usize> {
        assert!(final_task < self.n_tasks, "task {final_task} out of range");
        vec![final_task]
    }

    /// All of the row on the start.
    fn b_row(&self, _task: usize) -> Vec<f64> {
        let mut row = vec![0.0; self.n_tasks + 1];
        row[0] = 1.0;
        row
    }

    fn observe(&mut self, rollout: &Rollout) -> Result<()> {
        rollout.check_tasks("planner", self.n_tasks)
    }

    fn state(&self) -> Result<serde_json::Value> {
        Ok(empty_state())
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        restore_empty("direct", state)
    }

    fn box_clone(&self) -> Box<dyn TaskPlanner> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_chain_is_the_final_task_alone() {
        let p = DirectPlanner::new(5).unwrap();
        let mut rng = Rng::seed_from_u64(1);
        assert_eq!(p.plan(2, &mut rng), vec![2]);
        assert_eq!(p.b_row(2), [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(DirectPlanner::new(0).is_err());
    }
}
