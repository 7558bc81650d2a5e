//! The CWYC agent: every component of Fig. 2 and one SAC learner per task, and its training
//! cycle (paper Algorithm 1, Suppl. A.8) on any [`Environment`].
//!
//! One cycle ([`Agent::cycle`]) is [`Agent::collect`] (N rollouts on threads; acting reads the
//! learners, never writes them, `crate::rollout`) followed by [`Agent::learn`] (every component
//! ingests the rollouts in worker order, then trains, `crate::learning_phase`). Each rollout's
//! randomness comes from a stream derived from `(seed, cycle, worker)`, and each learner owns
//! its stream, so a cycle's outcome does not depend on the number of threads or their
//! scheduling.
//!
//! ```
//! # fn main() -> cwyc_core::Result<()> {
//! use cwyc_core::{Agent, AgentConfig};
//! # let spec = cwyc_core::env::EnvSpec {
//! #     coordinates: vec!["x".into()], bounds: vec![[-1.0, 1.0]],
//! #     tasks: vec![cwyc_core::TaskSpec { name: "reach".into(),
//! #         goal_space: cwyc_core::GoalSpace::resolve(&["x"], &["x".to_string()])?,
//! #         delta: 0.1, hold_steps: 1 }],
//! #     action_dim: 1, episode_len: 10, step_seconds: 0.1 };
//! // `spec` describes your environment (`Environment::spec`).
//! let agent = Agent::new(&AgentConfig::default(), &spec, 7)?;
//! assert_eq!(agent.task_names(), ["reach"]);
//! # Ok(()) }
//! ```

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::env::{EnvSpec, Environment};
use crate::error::{Error, Result};
use crate::forward_model::{ForwardModel, ForwardModelConfig, ForwardModelState};
use crate::goal_proposal::{GoalBounds, GoalProposal, GoalProposalConfig};
use crate::history::{History, HistoryConfig};
use crate::learning_phase::LearnReport;
use crate::low_level::{self, LearnerConfig};
use crate::planner::{self, PlannerConfig, TaskPlanner};
use crate::relabel::{RelabelConfig, Reward};
use crate::replay::ReplayBuffer;
use crate::rng::{Rng, RngState, derive_seed, tag};
use crate::rollout::{FrameSchedule, Recorded, RolloutJob, RolloutSpec};
use crate::sac::SacConfig;
use crate::selector::{self, SelectorConfig, TaskSelector};
use crate::task::TaskSpec;
use crate::task_learner::TaskLearner;

/// The agent of Fig. 2 and Algorithm 1: its components' settings and the loop's own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// Rollouts per cycle (Suppl. D: 5; the original: one per worker, 5 workers).
    pub rollouts: usize,
    /// Re-propose the active subtask's goal from the current state every this many steps
    /// (the original's `resample_goal_every` 5; 0 = only when the subtask starts, as the paper's
    /// Algorithm 1 reads). Learned relations such as "go to where the tool is" need the refresh
    /// when the target moves.
    pub resample_goal_every: usize,
    /// Margin kept between a proposed subgoal and the edges of the ranges of the goal
    /// coordinates ([`EnvSpec::bounds`]), in units of the precision δ of the coordinate's task
    /// (the smallest δ where several tasks share it): subgoals are clamped to
    /// `[lo + margin·δ, hi − margin·δ]` (Eq. S10 is unconstrained, `docs/original.md` §15 item
    /// 12). The default 0.6 is the original's 0.6 m on the arena, where δ = 1 (an object's
    /// half size: its centre cannot get closer to a wall); in δ so that it scales with a
    /// world (`docs/components.md`, "Scales"). A bounded goal coordinate must be wider than
    /// `2 · margin·δ`.
    pub goal_margin: f32,
    /// Which goal-conditioned learner each task gets (`kind = "sac"`, the paper's;
    /// [`crate::low_level`]).
    pub learner: LearnerConfig,
    /// One goal-conditioned SAC learner per task (Suppl. A.7, D): its settings.
    pub sac: SacConfig,
    /// The reward the task learners learn from (Suppl. A.1's distance, or HER's sparse one;
    /// [`crate::relabel`]).
    pub reward: Reward,
    /// Hindsight goal relabelling of the learners' replay (off, or HER's `future` with `k`
    /// copies; [`crate::relabel`]).
    pub relabel: RelabelConfig,
    /// Success histories and learning progress (Suppl. A.2, G).
    pub history: HistoryConfig,
    /// Forward model and surprise (Suppl. A.2, S3, S13–S14).
    pub forward_model: ForwardModelConfig,
    /// Task selector Π (Suppl. A.3).
    pub selector: SelectorConfig,
    /// Task planner B (Suppl. A.4).
    pub planner: PlannerConfig,
    /// Goal proposal networks G (Suppl. A.5–A.6, E).
    pub goal_proposal: GoalProposalConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            rollouts: 5,
            resample_goal_every: 5,
            goal_margin: 0.6,
            learner: LearnerConfig::default(),
            sac: SacConfig::default(),
            reward: Reward::default(),
            relabel: RelabelConfig::default(),
            history: HistoryConfig::default(),
            forward_model: ForwardModelConfig::default(),
            selector: SelectorConfig::default(),
            planner: PlannerConfig::default(),
            goal_proposal: GoalProposalConfig::default(),
        }
    }
}

/// The serialisable state of everything but the SAC learners (those are saved by
/// [`TaskLearner::save`]).
#[derive(Serialize, Deserialize)]
pub struct AgentState {
    /// Success histories and learning progress.
    pub history: History,
    /// Task selector Π: its learned values ([`TaskSelector::state`]).
    pub selector: serde_json::Value,
    /// Task planner B: its learned statistics ([`TaskPlanner::state`]).
    pub planner: serde_json::Value,
    /// Goal proposal G: its learned values ([`crate::GoalProposer::state`]; for the learned kind
    /// the networks with their buffers).
    #[serde(with = "serde_bytes")]
    pub goals: Vec<u8>,
    /// Forward model.
    pub forward_model: ForwardModelState,
    /// The learning stream (G's negative replacement, forward-model batches, G seeds).
    pub rng: RngState,
    /// Which implementation wrote each component's state ([`Agent::implementations`]); a state
    /// is restored only into the same ones. `None` in checkpoints written before it was
    /// recorded (the built-in components then).
    #[serde(default)]
    pub implementations: Option<Implementations>,
}

/// The implementations of an agent's components by name ([`crate::TaskSelector::name`],
/// [`crate::TaskPlanner::name`], [`crate::GoalProposer::name`], [`crate::SurpriseRule::name`],
/// [`crate::GoalLearner::kind`]): the config's `kind`s for the built-in ones, your own
/// names for components you installed.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Implementations {
    /// Task selector Π.
    pub selector: String,
    /// Task planner B.
    pub planner: String,
    /// Goal proposal G.
    pub goal_proposal: String,
    /// The forward model's surprise rule.
    pub surprise: String,
    /// Each task's learner's kind, in task order.
    pub learners: Vec<String>,
}

/// G's subgoals against the ideal ones ([`Agent::subgoal_gap`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SubgoalGap {
    /// Mean distance between the proposed and the ideal subgoal.
    pub mean_distance: f64,
    /// Fraction of the probes whose subgoal lies within the current task's δ of the ideal.
    pub within_delta: f64,
}

/// What one [`Agent::cycle`] did.
#[derive(Debug)]
pub struct Cycle<F = ()> {
    /// The rollouts, in worker order, with their surprise masks filled.
    pub rollouts: Vec<Recorded<F>>,
    /// Wall-clock seconds of the rollouts.
    pub rollout_s: f64,
    /// What the learning phase did.
    pub learn: LearnReport,
}

impl<F> Cycle<F> {
    /// Env steps of the cycle (the sum of the rollouts' lengths).
    pub fn steps(&self) -> u64 {
        self.rollouts.iter().map(|r| r.rollout.len() as u64).sum()
    }
}

/// The agent: every component of Fig. 2 and one SAC learner per task.
pub struct Agent {
    pub(crate) config: AgentConfig,
    seed: u64,
    pub(crate) tasks: Vec<TaskSpec>,
    pub(crate) obs_dim: usize,
    pub(crate) action_dim: usize,
    pub(crate) max_steps: usize,
    pub(crate) bounds: GoalBounds,
    /// One learner per task, in task order.
    pub learners: Vec<TaskLearner>,
    /// Success histories and learning progress (S12).
    pub history: History,
    /// Forward model and surprise.
    pub forward_model: ForwardModel,
    /// Task selector Π, the one the config's `selector.kind` names ([`selector::build`]);
    /// replace it with your own implementation of [`TaskSelector`] before training or
    /// restoring.
    pub selector: Box<dyn TaskSelector>,
    /// Task planner B, the one the config's `planner.kind` names ([`planner::build`]);
    /// replace it with your own implementation of [`TaskPlanner`] before training or
    /// restoring.
    pub planner: Box<dyn TaskPlanner>,
    /// Goal proposal networks G.
    pub goals: GoalProposal,
    pub(crate) rng: Rng,
}

/// Derived stream labels (stable: changing one changes every run's numbers).
fn stream(seed: u64, label: &str, index: u64) -> Rng {
    Rng::derive(seed, &[tag(label), index])
}

/// Subgoal bounds: every bounded coordinate of a goal space within `[lo + margin·δ,
/// hi − margin·δ]` (δ the smallest precision of the tasks whose goal space has the
/// coordinate); unbounded ones and those no goal lives in free.
fn goal_bounds(env: &EnvSpec, margin: f32) -> Result<GoalBounds> {
    let mut lo = Vec::with_capacity(env.bounds.len());
    let mut hi = Vec::with_capacity(env.bounds.len());
    for (d, &[l, h]) in env.bounds.iter().enumerate() {
        let delta = env
            .tasks
            .iter()
            .filter(|t| t.goal_space.indices.contains(&d))
            .map(|t| t.delta)
            .reduce(f32::min);
        let Some(delta) = delta else {
            lo.push(f32::NEG_INFINITY);
            hi.push(f32::INFINITY);
            continue;
        };
        let m = margin * delta;
        let (l, h) = (
            if l.is_finite() { l + m } else { l },
            if h.is_finite() { h - m } else { h },
        );
        if l > h {
            return Err(Error::Config {
                field: "agent.goal_margin".into(),
                reason: format!(
                    "{margin} (·δ {delta} = {m}) leaves no room for goals in coordinate `{}` \
                     ([{}, {}])",
                    env.coordinates[d], env.bounds[d][0], env.bounds[d][1]
                ),
            });
        }
        lo.push(l);
        hi.push(h);
    }
    GoalBounds::new(lo, hi)
}

impl Agent {
    /// A fresh agent for the environment `env`, every network initialised from streams
    /// derived from `seed`. The one place the environment's facts are checked.
    ///
    /// # Errors
    /// [`Error::Config`] for an inconsistent [`EnvSpec`] or a margin that leaves no room for
    /// goals, and the components' config errors.
    pub fn new(config: &AgentConfig, env: &EnvSpec, seed: u64) -> Result<Self> {
        env.validate()?;
        let tasks = env.tasks.clone();
        let names: Vec<&str> = tasks.iter().map(|t| t.name.as_str()).collect();
        let a = config;
        let obs_dim = env.obs_dim();
        let action_dim = env.action_dim;
        let spaces: Vec<_> = tasks.iter().map(|t| t.goal_space.clone()).collect();
        let mut learners = Vec::with_capacity(tasks.len());
        for (i, t) in tasks.iter().enumerate() {
            let g = t.goal_space.dim();
            // γ capped by the rollout length, the reward scale in units of the task's δ
            // (`SacConfig::for_task`) where the reward is a distance; the sparse reward
            // (0 / −1) has no unit.
            let unit = match a.reward {
                Reward::Distance => t.delta,
                Reward::Sparse => 1.0,
            };
            let sac = a.sac.for_task(env.episode_len, unit);
            let policy = low_level::build(
                &a.learner,
                &sac,
                (obs_dim, g, action_dim),
                &mut stream(seed, "init/sac", i as u64),
                &t.name,
            )?;
            let replay = ReplayBuffer::new(a.sac.buffer_size, obs_dim, g, action_dim)?;
            learners.push(TaskLearner::new_boxed(
                policy,
                replay,
                stream(seed, "learner", i as u64),
            )?);
        }
        Ok(Self {
            config: a.clone(),
            seed,
            obs_dim,
            action_dim,
            max_steps: env.episode_len,
            bounds: goal_bounds(env, a.goal_margin)?,
            learners,
            history: History::new(&a.history, tasks.len())?,
            forward_model: ForwardModel::new(
                &a.forward_model,
                obs_dim,
                action_dim,
                spaces.clone(),
                &mut stream(seed, "init/forward_model", 0),
            )?
            .with_goal_scales(&tasks.iter().map(|t| t.delta).collect::<Vec<_>>())?,
            selector: selector::build(&a.selector, tasks.len())?,
            planner: planner::build(&a.planner, &names, env.episode_len)?,
            goals: GoalProposal::new(
                &a.goal_proposal,
                obs_dim,
                spaces,
                &mut stream(seed, "init/goal_proposal", 0),
            )?,
            rng: stream(seed, "learn", 0),
            tasks,
        })
    }

    /// The agent for `config` and `env` with the state of a checkpoint: built as by
    /// [`Agent::new`], then every component restored.
    ///
    /// # Errors
    /// As [`Agent::new`]; a component's error if its state is invalid, and [`Error::State`]
    /// if the state does not fit (task count, learner names).
    pub fn from_state(
        config: &AgentConfig,
        env: &EnvSpec,
        seed: u64,
        state: AgentState,
        learners: Vec<TaskLearner>,
    ) -> Result<Self> {
        let mut agent = Self::new(config, env, seed)?;
        let k = agent.tasks.len();
        let mismatch = |reason: String| Error::State {
            component: "agent".into(),
            reason,
        };
        if learners.len() != k {
            return Err(mismatch(format!(
                "{} learners for {k} tasks",
                learners.len()
            )));
        }
        for (l, t) in learners.iter().zip(&agent.tasks) {
            if l.policy.kind() != config.learner.kind() {
                return Err(mismatch(format!(
                    "a {} learner where the config asks for {} (agent.learner.kind)",
                    l.policy.kind(),
                    config.learner.kind()
                )));
            }
            let want = low_level::learner_name(&config.learner, &t.name);
            if l.policy.name() != want {
                return Err(mismatch(format!(
                    "learner `{}` where `{want}` was expected",
                    l.policy.name()
                )));
            }
        }
        agent.learners = learners;
        agent.restore(state)?;
        Ok(agent)
    }

    /// Restores a checkpoint's state (everything but the learners, which restore from their
    /// own files: [`TaskLearner::restore`]) into the components this agent has installed,
    /// built-in or your own: the state must have been written by the same implementations
    /// ([`Agent::implementations`]). Components are restored one after the other; on an error
    /// the agent is to be discarded.
    ///
    /// # Errors
    /// [`Error::State`] (component `agent`) for a state of other implementations or another
    /// task count; a component's error if its state is invalid.
    pub fn restore(&mut self, state: AgentState) -> Result<()> {
        let k = self.tasks.len();
        let mismatch = |reason: String| Error::State {
            component: "agent".into(),
            reason,
        };
        if let Some(saved) = &state.implementations {
            let have = self.implementations();
            for (what, s, h) in [
                ("selector", &saved.selector, &have.selector),
                ("planner", &saved.planner, &have.planner),
                ("goal proposal", &saved.goal_proposal, &have.goal_proposal),
                ("surprise rule", &saved.surprise, &have.surprise),
            ] {
                if s != h {
                    return Err(mismatch(format!(
                        "the checkpoint's {what} is `{s}`, this agent has `{h}` installed"
                    )));
                }
            }
            if saved.learners != have.learners {
                return Err(mismatch(format!(
                    "the checkpoint's learners are {:?}, this agent has {:?} installed",
                    saved.learners, have.learners
                )));
            }
        }
        state.history.validate()?;
        if state.history.n_tasks() != k {
            return Err(mismatch(format!(
                "a history of {} tasks for {k} tasks",
                state.history.n_tasks()
            )));
        }
        self.history = state.history;
        self.selector.restore(&state.selector)?;
        self.planner.restore(&state.planner)?;
        self.goals.restore(&state.goals)?;
        self.forward_model.restore(state.forward_model)?;
        self.rng = Rng::from_state(&state.rng);
        Ok(())
    }

    /// The names of the installed components' implementations (recorded in [`AgentState`]).
    pub fn implementations(&self) -> Implementations {
        Implementations {
            selector: self.selector.name().into(),
            planner: self.planner.name().into(),
            goal_proposal: self.goals.name().into(),
            surprise: self.forward_model.surprise_rule_name().into(),
            learners: self
                .learners
                .iter()
                .map(|l| l.policy.kind().to_string())
                .collect(),
        }
    }

    /// The checkpoint state of everything but the learners.
    ///
    /// # Errors
    /// A component's error if a network cannot be read.
    pub fn state(&self) -> Result<AgentState> {
        Ok(AgentState {
            history: self.history.clone(),
            selector: self.selector.state()?,
            planner: self.planner.state()?,
            goals: self.goals.state()?,
            forward_model: self.forward_model.state()?,
            rng: self.rng.state(),
            implementations: Some(self.implementations()),
        })
    }

    /// The settings the agent was built with.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    /// The tasks, in index order.
    pub fn tasks(&self) -> &[TaskSpec] {
        &self.tasks
    }

    /// The task names, in index order.
    pub fn task_names(&self) -> Vec<String> {
        self.tasks.iter().map(|t| t.name.clone()).collect()
    }

    /// Where subgoals may lie (the environment's ranges shrunk by `goal_margin`).
    pub fn goal_bounds(&self) -> &GoalBounds {
        &self.bounds
    }

    /// The episode seed of training rollout `worker` in `cycle` and its stream.
    pub fn rollout_streams(&self, cycle: u64, worker: usize) -> (u64, Rng) {
        (
            Self::episode_seed(self.seed, cycle, worker),
            Rng::derive(self.seed, &[tag("rollout"), cycle, worker as u64]),
        )
    }

    /// The seed an agent of run seed `seed` resets worker `worker`'s environment with in
    /// training cycle `cycle` (0-based; the first of [`Agent::rollout_streams`]), for matching
    /// a logged rollout to the episode a world played.
    pub fn episode_seed(seed: u64, cycle: u64, worker: usize) -> u64 {
        derive_seed(seed, &[tag("episode"), cycle, worker as u64])
    }

    /// The jobs of training cycle `cycle`: one per worker `0..rollouts`, each with the
    /// worker's episode seed and stream ([`Agent::rollout_streams`]), the final task drawn from
    /// Π; worker 0 records frames on the schedule `frames`.
    pub fn training_jobs(&self, cycle: u64, frames: Option<FrameSchedule>) -> Vec<RolloutJob> {
        (0..self.config.rollouts)
            .map(|w| {
                let (env_seed, rng) = self.rollout_streams(cycle, w);
                RolloutJob {
                    env_seed,
                    rng,
                    spec: RolloutSpec {
                        frames: frames.filter(|_| w == 0),
                        ..RolloutSpec::default()
                    },
                }
            })
            .collect()
    }

    /// One training cycle (Algorithm 1, lines 3–24): `rollouts` rollouts from the streams of
    /// `cycle` on `envs` (one environment per rollout, at least `rollouts` of them), acting
    /// with the learners, then [`Agent::learn`]. Rollout 0 records frames on the schedule
    /// `frames` (see [`RolloutSpec::frames`]).
    ///
    /// # Errors
    /// As [`Agent::collect`] and [`Agent::learn`].
    pub fn cycle<E: Environment>(
        &mut self,
        envs: &mut [E],
        cycle: u64,
        frames: Option<FrameSchedule>,
        threads: usize,
    ) -> Result<Cycle<E::Frame>> {
        let start = Instant::now();
        let jobs = self.training_jobs(cycle, frames);
        let mut rollouts = self.collect(envs, jobs, threads)?;
        let rollout_s = start.elapsed().as_secs_f64();
        let learn = self.learn(&mut rollouts, threads)?;
        Ok(Cycle {
            rollouts,
            rollout_s,
            learn,
        })
    }

    /// How far G's noiseless subgoal for `current` (to enable `next`) lies from the ideal
    /// one, the next task's current coordinates (what the crafted G of Suppl. F proposes),
    /// over the observations `probes`: the mean distance and the fraction within the current
    /// task's δ. The poster's plot of G's error against its positives. `None` when the two
    /// goal spaces differ in size (no ideal subgoal in the current task's space), for the
    /// random kind, or without probes.
    ///
    /// # Errors
    /// [`Error::Config`] for a task out of range; a proposal's error (a diverged network, a
    /// wrong observation width).
    pub fn subgoal_gap(
        &self,
        current: usize,
        next: usize,
        probes: &[Vec<f32>],
    ) -> Result<Option<SubgoalGap>> {
        let (Some(tc), Some(tn)) = (self.tasks.get(current), self.tasks.get(next)) else {
            return Err(Error::Config {
                field: "task".into(),
                reason: format!(
                    "pair ({current}, {next}) out of range (0..{})",
                    self.tasks.len()
                ),
            });
        };
        if probes.is_empty() || tc.goal_space.dim() != tn.goal_space.dim() {
            return Ok(None);
        }
        let (mut sum, mut within) = (0.0f64, 0usize);
        for obs in probes {
            let Some(goal) =
                self.goals
                    .propose_noiseless_within(&[current, next], 0, obs, &self.bounds)?
            else {
                return Ok(None);
            };
            let ideal = tn.goal_space.achieved(obs);
            let d = goal
                .iter()
                .zip(&ideal)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f32>()
                .sqrt();
            sum += f64::from(d);
            within += usize::from(d <= tc.delta);
        }
        let n = probes.len() as f64;
        Ok(Some(SubgoalGap {
            mean_distance: sum / n,
            within_delta: within as f64 / n,
        }))
    }
}
