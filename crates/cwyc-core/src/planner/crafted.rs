//! The crafted planner: a fixed task graph given as `[predecessor, task]` edges (the upper
//! baseline, Suppl. F, Fig. S2). Each task's chain follows its predecessors back to the start.

use serde::{Deserialize, Serialize};

use super::{START, TaskPlanner, col, empty_state, restore_empty};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::Rollout;

/// The hand-crafted graph of the upper baseline (Suppl. F, Fig. S2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CraftedPlannerConfig {
    /// `[predecessor, task]` pairs by task name, `"start"` for `S`. Tasks without an edge are
    /// attempted from the start. Default: Fig. S2 for the tool-use arena (loco←start,
    /// tool←loco, heavy←tool, 50 %←loco, random←loco).
    pub edges: Vec<[String; 2]>,
}

impl Default for CraftedPlannerConfig {
    fn default() -> Self {
        let e = |a: &str, b: &str| [a.to_string(), b.to_string()];
        Self {
            edges: vec![
                e(START, "locomotion"),
                e("locomotion", "tool"),
                e("tool", "heavy"),
                e("locomotion", "unreliable"),
                e("locomotion", "random"),
            ],
        }
    }
}

/// A fixed graph: each task's predecessor (`None` = start), checked acyclic when built.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CraftedPlanner {
    /// `pred[i]` is the task done before `i`.
    pred: Vec<Option<usize>>,
}

impl CraftedPlanner {
    /// The graph of `config` over the tasks named `names` (index order).
    ///
    /// # Errors
    /// [`Error::UnknownName`] for a task name that is not one of `names`, [`Error::Config`]
    /// (naming `planner.edges`) for an edge into the start, a task with two predecessors or a
    /// cycle.
    pub fn new(config: &CraftedPlannerConfig, names: &[&str]) -> Result<Self> {
        let find = |n: &str| -> Result<Option<usize>> {
            if n == START {
                return Ok(None);
            }
            names
                .iter()
                .position(|x| *x == n)
                .map(Some)
                .ok_or_else(|| Error::UnknownName {
                    kind: "task",
                    name: n.to_string(),
                    known: names.join(", "),
                })
        };
        let mut pred: Vec<Option<usize>> = vec![None; names.len()];
        let mut seen = vec![false; names.len()];
        for [p, t] in &config.edges {
            let bad = |reason: String| Error::Config {
                field: "planner.edges".into(),
                reason,
            };
            let t = find(t)?.ok_or_else(|| bad("the start cannot have a predecessor".into()))?;
            if seen[t] {
                return Err(bad(format!("task `{}` has two predecessors", names[t])));
            }
            seen[t] = true;
            pred[t] = find(p)?;
        }
        for start in 0..names.len() {
            let (mut cur, mut steps) = (start, 0);
            while let Some(p) = pred[cur] {
                cur = p;
                steps += 1;
                if steps > names.len() {
                    return Err(Error::Config {
                        field: "planner.edges".into(),
                        reason: format!("cycle through `{}`", names[start]),
                    });
                }
            }
        }
        Ok(Self { pred })
    }
}

impl TaskPlanner for CraftedPlanner {
    fn name(&self) -> &str {
        "crafted"
    }

    fn n_tasks(&self) -> usize {
        self.pred.len()
    }

    fn plan(&self, final_task: usize, _rng: &mut Rng) -> Vec<usize> {
        assert!(
            final_task < self.n_tasks(),
            "task {final_task} out of range"
        );
        // At most `n_tasks` tasks: the graph is acyclic, and the bound keeps it so for any
        // graph.
        let mut chain = vec![final_task];
        while let Some(p) = self.pred[chain[0]] {
            if chain.len() >= self.pred.len() {
                break;
            }
            chain.insert(0, p);
        }
        chain
    }

    /// All of the row on the task's one predecessor.
    fn b_row(&self, task: usize) -> Vec<f64> {
        let mut row = vec![0.0; self.n_tasks() + 1];
        row[col(self.pred[task])] = 1.0;
        row
    }

    fn observe(&mut self, rollout: &Rollout) -> Result<()> {
        rollout.check_tasks("planner", self.n_tasks())
    }

    fn state(&self) -> Result<serde_json::Value> {
        Ok(empty_state())
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        restore_empty("crafted", state)
    }

    fn box_clone(&self) -> Box<dyn TaskPlanner> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NAMES: [&str; 5] = ["locomotion", "tool", "heavy", "unreliable", "random"];

    #[test]
    fn the_default_graph_is_fig_s2_and_bad_graphs_are_errors() {
        let mut rng = Rng::seed_from_u64(1);
        let crafted = CraftedPlanner::new(&Default::default(), &NAMES).unwrap();
        assert_eq!(crafted.plan(2, &mut rng), vec![0, 1, 2]);
        assert_eq!(crafted.plan(4, &mut rng), vec![0, 4]);
        assert_eq!(crafted.plan(3, &mut rng), vec![0, 3]);
        assert_eq!(crafted.plan(0, &mut rng), vec![0]);
        assert_eq!(crafted.b_row(1)[1], 1.0);
        let bad = CraftedPlannerConfig {
            edges: vec![
                ["tool".into(), "heavy".into()],
                ["heavy".into(), "tool".into()],
            ],
        };
        let err = CraftedPlanner::new(&bad, &NAMES).unwrap_err();
        assert!(err.to_string().contains("cycle"), "{err}");
        let bad = CraftedPlannerConfig {
            edges: vec![["hammer".into(), "heavy".into()]],
        };
        assert!(CraftedPlanner::new(&bad, &NAMES).is_err());
        let twice = CraftedPlannerConfig {
            edges: vec![
                ["locomotion".into(), "heavy".into()],
                ["tool".into(), "heavy".into()],
            ],
        };
        let err = CraftedPlanner::new(&twice, &NAMES).unwrap_err();
        assert!(err.to_string().contains("two predecessors"), "{err}");
        let into_start = CraftedPlannerConfig {
            edges: vec![["tool".into(), START.into()]],
        };
        assert!(CraftedPlanner::new(&into_start, &NAMES).is_err());
    }
}
