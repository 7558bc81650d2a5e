//! Task planner B (components \[4\] and \[5\] of Fig. 2; paper Suppl. A.4): which task to do
//! before which, as a probabilistic task graph, and the chain κ of subtasks for a final task.
//!
//! The seam is the trait [`TaskPlanner`]; its implementations live in their own files:
//! - [`LearnedPlanner`] (`learned.rs`): Eqs. S6–S7, B learned from the times to solve each
//!   task after each predecessor and from surprise (CWYC);
//! - [`CraftedPlanner`] (`crafted.rs`): a fixed task graph (the upper baseline, Suppl. F,
//!   Fig. S2);
//! - [`DirectPlanner`] (`direct.rs`): every task attempted from the start `S` (the SAC
//!   baseline);
//! - [`RandomPlanner`] (`random.rs`): uniform predecessors until `S` (the planner ablation).
//!
//! [`PlannerConfig`]'s `kind` picks the implementation in one place, [`build`]. A program can
//! put its own implementation where the agent keeps its planner; the loop only calls the
//! trait. A checkpoint holds what [`TaskPlanner::state`] returns (learned statistics only,
//! never the settings); resuming builds the planner from the config and restores the state
//! into it.

mod crafted;
mod direct;
mod learned;
mod random;

use serde::{Deserialize, Serialize};

pub use crafted::{CraftedPlanner, CraftedPlannerConfig};
pub use direct::{DirectPlanner, DirectPlannerConfig};
pub use learned::{
    AfterFailure, Exploration, LearnedPlanner, LearnedPlannerConfig, Repeats, SurpriseCredit,
    TieBreak, TimeMeasure,
};
pub use random::{RandomPlanner, RandomPlannerConfig};

use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::Rollout;

/// The name of the start `S` in crafted edges.
pub const START: &str = "start";

/// Which planner to use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlannerConfig {
    /// The learned planner of Suppl. A.4 (CWYC).
    Learned(LearnedPlannerConfig),
    /// A fixed task graph (upper baseline).
    Crafted(CraftedPlannerConfig),
    /// Every task directly from the start (SAC baseline).
    Direct(DirectPlannerConfig),
    /// Uniformly random predecessors (ablation).
    Random(RandomPlannerConfig),
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self::Learned(LearnedPlannerConfig::default())
    }
}

impl PlannerConfig {
    /// Checks the values (task names are checked by [`build`]).
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        match self {
            Self::Learned(c) => c.validate(),
            Self::Random(c) => c.validate(),
            Self::Crafted(_) | Self::Direct(_) => Ok(()),
        }
    }
}

/// The planner `config` names, for the tasks named `task_names` (index order) and rollouts of
/// at most `max_steps` steps (`T_T`), in its initial state. The one place where the `kind` is
/// matched.
///
/// # Errors
/// [`Error::Config`] for invalid settings, no tasks, `max_steps == 0`, an unknown task name in
/// a crafted edge, a task with two crafted predecessors or a cycle.
pub fn build(
    config: &PlannerConfig,
    task_names: &[&str],
    max_steps: usize,
) -> Result<Box<dyn TaskPlanner>> {
    let k = task_names.len();
    if k == 0 || max_steps == 0 {
        return Err(Error::Config {
            field: "planner".into(),
            reason: "needs at least one task and T_T ≥ 1".into(),
        });
    }
    Ok(match config {
        PlannerConfig::Learned(c) => Box::new(LearnedPlanner::new(c, k, max_steps)?),
        PlannerConfig::Crafted(c) => Box::new(CraftedPlanner::new(c, task_names)?),
        PlannerConfig::Direct(_) => Box::new(DirectPlanner::new(k)?),
        PlannerConfig::Random(c) => Box::new(RandomPlanner::new(c, k)?),
    })
}

/// A task planner: the chain of subtasks to run before a final task, learned (or not) from
/// the rollouts.
pub trait TaskPlanner: std::fmt::Debug + Send + Sync {
    /// The implementation's name, recorded in checkpoints so that a state is restored only
    /// into the implementation that wrote it (the built-in ones give their config `kind`; by
    /// default the type's path).
    fn name(&self) -> &str {
        std::any::type_name::<Self>()
    }

    /// Number of tasks.
    fn n_tasks(&self) -> usize;

    /// The task chain κ for `final_task`, first task first, ending with `final_task`.
    ///
    /// # Panics
    /// If `final_task` is out of range (the caller's task index comes from the same task
    /// list).
    fn plan(&self, final_task: usize, rng: &mut Rng) -> Vec<usize>;

    /// The predecessor distribution `B(task, ·)` of Eq. S6 over `[S, task 0, …, task K−1]`
    /// (the entry for `task` itself is 0). For the fixed planners, the distribution their
    /// rule follows from an empty chain.
    fn b_row(&self, task: usize) -> Vec<f64>;

    /// Learns from one rollout. The fixed planners only check it.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a rollout of another task count
    /// ([`Rollout::check_tasks`]); an implementation's own errors.
    fn observe(&mut self, rollout: &Rollout) -> Result<()>;

    /// The learned statistics, for a checkpoint (not the settings).
    ///
    /// # Errors
    /// [`Error::State`] if they cannot be written.
    fn state(&self) -> Result<serde_json::Value>;

    /// Replaces the learned statistics by a checkpoint's, after checking that they fit.
    ///
    /// # Errors
    /// [`Error::State`] naming `planner`; the planner is unchanged then.
    fn restore(&mut self, state: &serde_json::Value) -> Result<()>;

    /// A boxed copy (the agent is cloned for evaluation).
    fn box_clone(&self) -> Box<dyn TaskPlanner>;
}

impl Clone for Box<dyn TaskPlanner> {
    fn clone(&self) -> Self {
        self.box_clone()
    }
}

/// The error of a state that does not fit.
pub(crate) fn bad_state(reason: impl Into<String>) -> Error {
    Error::State {
        component: "planner".into(),
        reason: reason.into(),
    }
}

/// The error of `n_tasks == 0`.
pub(crate) fn no_tasks() -> Error {
    Error::Config {
        field: "planner".into(),
        reason: "needs at least one task".into(),
    }
}

/// The state of a planner that learns nothing.
pub(crate) fn empty_state() -> serde_json::Value {
    serde_json::Value::Object(serde_json::Map::new())
}

/// Accepts only [`empty_state`].
pub(crate) fn restore_empty(kind: &str, state: &serde_json::Value) -> Result<()> {
    match state.as_object() {
        Some(m) if m.is_empty() => Ok(()),
        _ => Err(bad_state(format!(
            "the {kind} planner learns nothing, got {state}"
        ))),
    }
}

/// The column of `pred` in a row of B (`S` is column 0).
pub(crate) fn col(pred: Option<usize>) -> usize {
    pred.map_or(0, |j| j + 1)
}

/// The allowed predecessors of `chain[0]`: `S` (as `None`) and every task that keeps the chain
/// within `max_len` and does not repeat what `repeats` forbids.
pub(crate) fn candidates(
    n_tasks: usize,
    chain: &[usize],
    max_len: usize,
    repeats: Repeats,
) -> Vec<Option<usize>> {
    let mut out = vec![None];
    if chain.len() >= max_len {
        return out;
    }
    let cur = chain[0];
    for p in (0..n_tasks).filter(|&p| p != cur) {
        let allowed = match repeats {
            Repeats::ForbidTasks => !chain.contains(&p),
            Repeats::ForbidTransitions => !chain.windows(2).any(|w| w[0] == p && w[1] == cur),
        };
        if allowed {
            out.push(Some(p));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const NAMES: [&str; 5] = ["locomotion", "tool", "heavy", "unreliable", "random"];

    #[test]
    fn config_kind_picks_the_implementation() {
        let mut rng = Rng::seed_from_u64(1);
        let direct: PlannerConfig = serde_json::from_str(r#"{"kind":"direct"}"#).unwrap();
        assert_eq!(build(&direct, &NAMES, 1600).unwrap().plan(2, &mut rng), [2]);
        let crafted = build(&PlannerConfig::Crafted(Default::default()), &NAMES, 1600).unwrap();
        assert_eq!(crafted.plan(2, &mut rng), [0, 1, 2]);
        let learned = build(&PlannerConfig::default(), &NAMES, 1600).unwrap();
        // No data yet: B is uniform over S and the four other tasks.
        assert_eq!(learned.b_row(1), [0.2, 0.2, 0.0, 0.2, 0.2, 0.2]);
        assert!(serde_json::from_str::<PlannerConfig>(r#"{"kind":"learned","eps":0.1}"#).is_err());
        assert!(serde_json::from_str::<PlannerConfig>(r#"{"kind":"direct","x":0}"#).is_err());
        for cfg in [PlannerConfig::default(), direct] {
            assert!(build(&cfg, &[], 1600).is_err());
            assert!(build(&cfg, &NAMES, 0).is_err());
        }
        let bad = PlannerConfig::Random(RandomPlannerConfig { max_chain_len: 0 });
        let err = build(&bad, &NAMES, 1600).unwrap_err().to_string();
        assert!(err.contains("max_chain_len"), "{err}");
    }

    #[test]
    fn a_fixed_planner_refuses_a_learned_state() {
        let learned = build(&PlannerConfig::default(), &NAMES, 1600).unwrap();
        for cfg in [
            PlannerConfig::Crafted(Default::default()),
            PlannerConfig::Direct(DirectPlannerConfig {}),
            PlannerConfig::Random(Default::default()),
        ] {
            let mut p = build(&cfg, &NAMES, 1600).unwrap();
            p.restore(&p.state().unwrap()).unwrap();
            let err = p
                .restore(&learned.state().unwrap())
                .unwrap_err()
                .to_string();
            assert!(err.contains("planner"), "{err}");
        }
    }
}
