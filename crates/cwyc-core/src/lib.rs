//! The CWYC agent ("Control What You Can", Blaes et al.): the learning side of the project.
//!
//! This crate holds everything that is not physics: goal-space tasks and their success and
//! reward (paper Suppl. A.1), the seeded random streams every component draws from, the
//! intrinsic motivation, task selector, task planner, goal proposal networks and the
//! goal-conditioned SAC learners of Fig. 2, and the agent that holds them with its training
//! cycle (Algorithm 1: [`agent`], [`rollout`], [`learning_phase`]), and the experiment driver that runs
//! it on any world with run directories, checkpoints, resume and logs ([`experiment`]).
//!
//! It deliberately knows nothing about rapier, the command line or Python: the agent runs on
//! any [`Environment`] ([`env`](mod@env)), a world that produces observations with named coordinates
//! (the arena of crate `cwyc-env` is one), and tasks here turn them into goals, rewards and
//! success.

pub mod agent;
mod dense;
pub mod env;
pub mod error;
pub mod experiment;
pub mod forward_model;
pub mod goal_proposal;
pub mod history;
pub mod learning_phase;
pub mod low_level;
pub mod nn;
pub mod optim;
pub mod planner;
pub mod record;
pub mod relabel;
pub mod replay;
pub mod rng;
pub mod rollout;
pub mod rollout_record;
pub mod sac;
pub mod selector;
pub mod storage;
pub mod task;
pub mod task_learner;
#[cfg(test)]
mod test_support;

pub use agent::{Agent, AgentConfig, AgentState, Cycle, Implementations, SubgoalGap};
pub use env::{EnvSpec, Environment};
pub use error::{Error, Result};
pub use forward_model::{
    ForwardModel, ForwardModelConfig, ShortRollouts, SurpriseConfig, SurpriseRule,
};
pub use goal_proposal::{GoalBounds, GoalProposal, GoalProposalConfig, GoalProposer};
pub use history::{
    Denominator, FiniteDifferenceConfig, History, HistoryConfig, ProgressConfig, ProgressFrom,
    WindowedDifferenceConfig,
};
pub use learning_phase::LearnReport;
pub use low_level::{GoalLearner, LearnerConfig, LearnerLosses};
pub use optim::{Adam, AdamConfig, AdamState};
pub use planner::{
    CraftedPlanner, DirectPlanner, LearnedPlanner, PlannerConfig, RandomPlanner, TaskPlanner,
};
pub use relabel::{RelabelConfig, Reward};
pub use replay::{Batch, ReplayBuffer, Transition};
pub use rng::{Rng, RngState};
pub use rollout::{
    ActRequest, Controller, Frame, FrameSchedule, Learned, Recorded, RolloutJob, RolloutSpec,
};
pub use rollout_record::{Rollout, RolloutParts, Surprise};
pub use sac::{Entropy, Sac, SacConfig, SacLosses};
pub use selector::{LearningProgressBandit, SelectorConfig, TaskSelector, UniformSelector};
pub use task::{GoalSpace, SuccessTracker, TaskSpec};
pub use task_learner::{
    ParallelOutcome, SideJob, TaskLearner, train_parallel, train_parallel_with,
};
