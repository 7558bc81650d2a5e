//! The random planner: uniformly random predecessors, no task twice, until the start is drawn
//! or the chain is `max_chain_len` long (the planner ablation).

use serde::{Deserialize, Serialize};

use super::{Repeats, TaskPlanner, candidates, empty_state, no_tasks, restore_empty};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::Rollout;

/// Settings of the random planner (ablation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomPlannerConfig {
    /// Longest chain, final task included.
    pub max_chain_len: usize,
}

impl Default for RandomPlannerConfig {
    fn default() -> Self {
        Self { max_chain_len: 10 }
    }
}

impl RandomPlannerConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.max_chain_len == 0 {
            return Err(Error::Config {
                field: "planner.max_chain_len".into(),
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Uniform predecessors.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RandomPlanner {
    n_tasks: usize,
    max_chain_len: usize,
}

impl RandomPlanner {
    /// A random planner over `n_tasks` tasks.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or `n_tasks == 0`.
    pub fn new(config: &RandomPlannerConfig, n_tasks: usize) -> Result<Self> {
        config.validate()?;
        if n_tasks == 0 {
            return Err(no_tasks());
        }
        Ok(Self {
            n_tasks,
            max_chain_len: config.max_chain_len,
        })
    }
}

impl TaskPlanner for RandomPlanner {
    fn name(&self) -> &str {
        "random"
    }

    fn n_tasks(&self) -> usize {
        self.n_tasks
    }

    fn plan(&self, final_task: usize, rng: &mut Rng) -> Vec<usize> {
        assert!(final_task < self.n_tasks, "task {final_task} out of range");
        let mut chain = vec![final_task];
        loop {
            let c = candidates(
                self.n_tasks,
                &chain,
                self.max_chain_len,
                Repeats::ForbidTasks,
            );
            match c[rng.below(c.len())] {
                None => return chain,
                Some(p) => chain.insert(0, p),
            }
        }
    }

    /// Uniform over the start and the other tasks, as the first draw from an empty chain.
    fn b_row(&self, task: usize) -> Vec<f64> {
        let k = self.n_tasks;
        (0..=k)
            .map(|c| if c == task + 1 { 0.0 } else { 1.0 / k as f64 })
            .collect()
    }

    fn observe(&mut self, rollout: &Rollout) -> Result<()> {
        rollout.check_tasks("planner", self.n_tasks)
    }

    fn state(&self) -> Result<serde_json::Value> {
        Ok(empty_state())
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        restore_empty("random", state)
    }

    fn box_clone(&self) -> Box<dyn TaskPlanner> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_are_random_without_repeats() {
        let random = RandomPlanner::new(&Default::default(), 5).unwrap();
        let mut rng = Rng::seed_from_u64(1);
        let mut lens = [0usize; 6];
        for _ in 0..2000 {
            let c = random.plan(2, &mut rng);
            assert_eq!(*c.last().unwrap(), 2);
            let mut u = c.clone();
            u.sort_unstable();
            u.dedup();
            assert_eq!(u.len(), c.len(), "repeated task in {c:?}");
            lens[c.len()] += 1;
        }
        assert!(lens[1] > 0 && lens[2] > 0 && lens[3] > 0, "{lens:?}");
        let short = RandomPlanner::new(&RandomPlannerConfig { max_chain_len: 1 }, 5).unwrap();
        assert_eq!(short.plan(3, &mut rng), vec![3]);
    }
}
