//! The CWYC agent ("Control What You Can", Blaes et al.): the learning side of the project.
//!
//! This crate holds everything that is not physics: goal-space tasks and their success and
//! reward (paper Suppl. A.1), the seeded random streams every component draws from, and (in
//! later modules) the intrinsic motivation, task selector, task planner, goal proposal networks
//! and the goal-conditioned SAC learners of Fig. 2.
//!
//! It deliberately knows nothing about rapier, the command line, Python or file paths: the
//! arena (crate `cwyc-env`) produces observations with named coordinates, and tasks here turn
//! them into goals, rewards and success.

mod dense;
pub mod episode;
pub mod error;
pub mod forward_model;
pub mod goal_proposal;
pub mod history;
pub mod learners;
pub mod nn;
pub mod optim;
pub mod planner;
pub mod record;
pub mod replay;
pub mod rng;
pub mod sac;
pub mod selector;
pub mod storage;
pub mod task;
#[cfg(test)]
mod test_support;

pub use episode::{Rollout, Surprise};
pub use error::{Error, Result};
pub use forward_model::{ForwardModel, ForwardModelConfig, SurpriseConfig, SurpriseRule};
pub use goal_proposal::{GoalBounds, GoalProposal, GoalProposalConfig, GoalProposer};
pub use history::{
    Denominator, FiniteDifferenceConfig, History, HistoryConfig, ProgressConfig, ProgressFrom,
    WindowedDifferenceConfig,
};
pub use learners::{ParallelOutcome, SideJob, TaskLearner, train_parallel, train_parallel_with};
pub use optim::{Adam, AdamConfig, AdamState};
pub use planner::{
    CraftedPlanner, DirectPlanner, LearnedPlanner, PlannerConfig, RandomPlanner, TaskPlanner,
};
pub use replay::{Batch, ReplayBuffer, Transition};
pub use rng::{Rng, RngState};
pub use sac::{Entropy, Sac, SacConfig, SacLosses};
pub use selector::{LearningProgressBandit, SelectorConfig, TaskSelector, UniformSelector};
pub use task::{GoalSpace, SuccessTracker, TaskSpec};
