//! The low-level controllers of Algorithm 1 behind one interface (paper Fig. 2, component
//! \[7\]): the rollout of a task chain asks a [`Controller`] for each action and does not care
//! whether the action comes from a task's SAC learner (training, evaluation) or from the
//! arena's scripted controller (diagnosis: with scripted low-level control, whatever fails in a
//! chain is the chain machinery's fault — Π, B, G, the switching rule — not the policies').

use cwyc_core::{Rng, TaskLearner};
use cwyc_env::Arena;
use cwyc_env::scripted::scripted_action_to;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// What a controller is asked at one step of a rollout.
pub struct ActRequest<'a> {
    /// The active chain task `κ_m` (index into the arena's tasks).
    pub task: usize,
    /// The observation `s_t`.
    pub obs: &'a [f32],
    /// The active task's (sub)goal.
    pub goal: &'a [f32],
    /// Take the mode of a stochastic policy instead of sampling.
    pub deterministic: bool,
    /// The arena, for controllers that read ground truth (the scripted one). Learned policies
    /// see only `obs` and `goal`.
    pub arena: &'a Arena,
}

/// A low-level controller for every task: `a_t = π_{κ_m}(s_t, g)`.
pub trait Controller: Sync {
    /// The action for one step; randomness only from `rng`.
    ///
    /// # Errors
    /// Whatever the controller reports (a non-finite action names its learner).
    fn act(&self, request: &ActRequest<'_>, rng: &mut Rng) -> Result<Vec<f32>>;
}

/// The tasks' goal-conditioned SAC learners (one per task, in task order).
pub struct Learned<'a>(pub &'a [TaskLearner]);

impl Controller for Learned<'_> {
    fn act(&self, r: &ActRequest<'_>, rng: &mut Rng) -> Result<Vec<f32>> {
        let learner = self
            .0
            .get(r.task)
            .ok_or_else(|| Error::config("task", format!("no learner for task {}", r.task)))?;
        Ok(learner.sac.act(r.obs, r.goal, r.deterministic, rng)?)
    }
}

/// The arena's scripted controller ([`cwyc_env::scripted`]) driven to the chain's (sub)goal:
/// it fetches what the task's object needs, touches the object and carries it so that the
/// task's goal coordinates land on `goal`. It reads ground truth from the arena.
pub struct Scripted;

impl Controller for Scripted {
    fn act(&self, r: &ActRequest<'_>, _rng: &mut Rng) -> Result<Vec<f32>> {
        if r.goal.len() != 2 {
            return Err(Error::config(
                "policy",
                format!(
                    "the scripted controller needs 2-d position goals, task {} has {}",
                    r.task,
                    r.goal.len()
                ),
            ));
        }
        Ok(scripted_action_to(r.arena, r.task, [r.goal[0], r.goal[1]]).to_vec())
    }
}

/// Which controller a rollout acts with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// The agent's SAC learners.
    #[default]
    Learned,
    /// The arena's scripted controller.
    Scripted,
}

impl PolicyKind {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Learned => "learned",
            Self::Scripted => "scripted",
        }
    }
}

impl std::str::FromStr for PolicyKind {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "learned" => Ok(Self::Learned),
            "scripted" => Ok(Self::Scripted),
            other => Err(Error::config(
                "policy",
                format!("unknown policy `{other}` (known: learned, scripted)"),
            )),
        }
    }
}
