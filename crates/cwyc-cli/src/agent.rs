//! The CWYC agent on the arena: acting in rollouts and learning from them (paper Algorithm 1,
//! Suppl. A.8).
//!
//! One training cycle is [`Agent::collect`] (N rollouts on threads; acting reads the learners,
//! never writes them) followed by [`Agent::learn`] (every component ingests the rollouts in
//! worker order, then trains). Each rollout's randomness comes from a stream derived from
//! `(seed, cycle, worker)`, and each learner owns its stream, so a cycle's outcome does not
//! depend on the number of threads or their scheduling.
//!
//! # A rollout (Algorithm 1, lines 4–16)
//! 1. The arena is reset with the rollout's episode seed; it draws one goal per task.
//! 2. The final task τ comes from the selector Π (or is given, in evaluation), the chain κ
//!    from the planner B.
//! 3. The active chain task `κ_m` gets a goal: the environment's goal for τ if `κ_m = τ`,
//!    otherwise `G_{κ_m→κ_{m+1}}`'s argmax (Eq. S10) at the current state, clamped into the
//!    arena ([`crate::experiment::AgentConfig::goal_margin`]).
//! 4. Each step the active task's controller acts on `(s, g)` (its SAC learner, or the scripted
//!    controller for diagnosis: [`crate::policy`]); reward `−‖s'_m − g‖` (Eq. S2's reward,
//!    Suppl. A.1) and success are those of the active task on the next state. Success is S2
//!    with the "reached, then held" rule of [`cwyc_core::task`]: steps within δ count only
//!    after the goal was out of reach in the task's segment (the state it became active in
//!    included), and `hold_steps` (5) of them in a row are needed, so no task is solved in the
//!    first steps of its segment or because its goal already held when it became active. On
//!    success the next chain task becomes active (its goal proposed from the switching state);
//!    the rollout ends at the final task's success or after `T_T` steps. A subgoal is
//!    re-proposed every
//!    [`resample_goal_every`](crate::experiment::AgentConfig::resample_goal_every) steps.
//! 5. Every step is stored for the active task's learner as `(s, g, a, r, s', terminal,
//!    truncated)`: terminal at the task's success (its episode ends there), truncated at the
//!    time limit. The goal stored is the one the action was taken for, also for `s'`
//!    (**deviation from the original**, which stored the re-proposed goal as `g'` while `r` used
//!    the old one, `docs/original.md` §15 item 6: that mixes two goals in one Bellman target).
//!
//! # Learning (Algorithm 1, lines 17–24)
//! For each rollout in worker order: surprise from the forward model *before* it trains on the
//! rollout (Eq. S13–S14), the history's success and learning progress (S12), the selector (S4–S5),
//! the planner (S6–S7), G's positives and negatives (S9, Suppl. E), the forward model's replay,
//! the learners' replays. Then, together on the threads: SAC on every learner (200 steps each),
//! and beside them the forward model (Suppl. D: 100 steps; our default 1000) and every G
//! network (Suppl. D: 30 steps; our default 100), see `train_components`.

use std::collections::BTreeMap;

use cwyc_core::forward_model::ForwardModelState;
use cwyc_core::planner;
use cwyc_core::rng::{derive_seed, tag};
use cwyc_core::selector::{self, SelectorObservation};
use cwyc_core::{
    ForwardModel, GoalBounds, GoalProposal, History, ReplayBuffer, Rng, RngState, Rollout, Sac,
    SacLosses, SuccessTracker, Surprise, TaskLearner, TaskPlanner, TaskSelector, TaskSpec,
    Transition, train_parallel_with,
};
use cwyc_env::scene::{SceneUpdate, scene_update};
use cwyc_env::{ACTION_DIM, Arena, ArenaConfig};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::experiment::{AgentConfig, ExperimentConfig};
use crate::policy::{ActRequest, Controller, Learned, PolicyKind, Scripted};

/// What to run in one rollout.
#[derive(Clone, Debug, Default)]
pub struct RolloutSpec {
    /// Force the final task (evaluation, reachability); `None` = draw it from Π.
    pub final_task: Option<usize>,
    /// Replace the environment's goal of the final task (reachability).
    pub final_goal: Option<Vec<f32>>,
    /// Act with the policies' modes `tanh(μ)` instead of sampling (evaluation).
    pub deterministic: bool,
    /// Record an arena scene every this many steps, starting at `scene_time_ns` and advancing
    /// by the arena's `dt` per step.
    pub scenes: Option<(usize, u64)>,
    /// The low-level controller: the SAC learners (default) or the scripted one.
    pub policy: PolicyKind,
}

/// One rollout with everything the learners need.
#[derive(Clone, Debug)]
pub struct Episode {
    /// The rollout as the CWYC components read it (its surprise mask is filled by
    /// [`Agent::learn`]).
    pub rollout: Rollout,
    /// The goal in force at each step, concatenated (step `t` has the active task's goal
    /// dimension).
    pub goals: Vec<f32>,
    /// Reward of the active task at each step (Suppl. A.1: `−‖s'_m − g‖`).
    pub rewards: Vec<f32>,
    /// Whether step `t` ended the active task's episode by success.
    pub terminal: Vec<bool>,
    /// Whether step `t` hit the time limit `T_T`.
    pub truncated: Vec<bool>,
    /// The episode seed the arena was reset with.
    pub env_seed: u64,
    /// Recorded arena scenes (if requested) with their log times in nanoseconds.
    pub scenes: Vec<(u64, SceneUpdate)>,
    /// Per object, whether it responded this episode (ground truth, `false` only for an
    /// unresponsive 50 % object; for diagnostics, never shown to the agent).
    pub responsive: Vec<bool>,
}

impl Episode {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.rollout.len()
    }

    /// Whether the rollout has no step (never the case for a finished rollout).
    pub fn is_empty(&self) -> bool {
        self.rollout.is_empty()
    }
}

/// What one call of [`Agent::learn`] did.
#[derive(Clone, Debug, Default)]
pub struct LearnReport {
    /// Mean SAC losses per task (`None`: the task's buffer is still empty).
    pub sac: Vec<Option<SacLosses>>,
    /// Mean forward-model loss (`None` while it has no data).
    pub forward_model: Option<f32>,
    /// The mean loss of every trained goal-proposal network.
    pub goal_proposal: Vec<cwyc_core::goal_proposal::NetworkLoss>,
    /// Learning progress ρ of every task after the cycle.
    pub progress: Vec<f64>,
    /// Seconds of the SAC updates, from the start of the phase until the last learner's last
    /// step. The three phase times overlap: the forward model and G train beside the learners.
    pub sac_s: f64,
    /// Seconds of the forward model's update.
    pub forward_model_s: f64,
    /// Seconds of G's update.
    pub goal_proposal_s: f64,
    /// Wall-clock seconds of the whole learning phase (all three together).
    pub learn_s: f64,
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
    /// Goal proposal G: its learned values ([`cwyc_core::GoalProposer::state`]; for the learned kind
    /// the networks with their buffers).
    #[serde(with = "serde_bytes")]
    pub goals: Vec<u8>,
    /// Forward model.
    pub forward_model: ForwardModelState,
    /// The learning stream (G's negative replacement, forward-model batches, G seeds).
    pub rng: RngState,
}

/// G's subgoals against the ideal ones ([`Agent::subgoal_gap`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SubgoalGap {
    /// Mean distance between the proposed and the ideal subgoal.
    pub mean_distance: f64,
    /// Fraction of the probes whose subgoal lies within the current task's δ of the ideal.
    pub within_delta: f64,
}

/// The observations on which [`Agent::subgoal_gap`] measures G, per network `(current,
/// next)`: states in which `current` starts its segment of a working chain. For a chain's
/// first task these are the arena's start states; for a later one, the hand-over states of
/// the crafted chains (Suppl. F's B and G with the scripted controller), e.g. for `tool →
/// heavy` the tool just picked up, which is where the learned network is used. Networks that
/// no crafted chain uses get the start states. Every state comes from seeds of its own; no
/// training stream is drawn from.
#[derive(Clone, Debug, Default)]
pub struct SubgoalProbes {
    start: Vec<Vec<f32>>,
    handed_over: BTreeMap<(usize, usize), Vec<Vec<f32>>>,
}

impl SubgoalProbes {
    /// `count` states per network for the arena and seed of `config`. Where the crafted
    /// planner does not apply to the arena's tasks, every network gets the start states.
    ///
    /// # Errors
    /// [`Error::Arena`] if the arena cannot be built or stepped.
    pub fn new(config: &ExperimentConfig, count: usize) -> Result<Self> {
        let mut arena = Arena::new(config.env.clone())?;
        let start = (0..count as u64)
            .map(|i| {
                let seed = derive_seed(config.seed, &[tag("subgoal-probe"), i]);
                Ok(arena.reset(seed)?.to_vec())
            })
            .collect::<Result<Vec<_>>>()?;
        let mut handed_over: BTreeMap<(usize, usize), Vec<Vec<f32>>> = BTreeMap::new();
        let mut crafted = config.clone();
        crafted.agent.planner = cwyc_core::PlannerConfig::Crafted(Default::default());
        crafted.agent.goal_proposal = cwyc_core::GoalProposalConfig::Crafted(Default::default());
        if let Ok(agent) = Agent::new(&crafted) {
            let mut plan_rng = Rng::seed_from_u64(0);
            for last in 0..agent.tasks.len() {
                if agent.planner.plan(last, &mut plan_rng).len() < 3 {
                    continue;
                }
                for i in 0..count as u64 {
                    let seed =
                        derive_seed(config.seed, &[tag("subgoal-probe/chain"), last as u64, i]);
                    let mut rng =
                        Rng::derive(config.seed, &[tag("subgoal-probe/act"), last as u64, i]);
                    let spec = RolloutSpec {
                        final_task: Some(last),
                        policy: PolicyKind::Scripted,
                        ..RolloutSpec::default()
                    };
                    let r = agent.rollout(&mut arena, seed, &spec, &mut rng)?.rollout;
                    for m in 1..r.chain.len().saturating_sub(1) {
                        if let Some(ts) = r.solved_at[m - 1] {
                            let states =
                                handed_over.entry((r.chain[m], r.chain[m + 1])).or_default();
                            if states.len() < count {
                                states.push(r.obs(ts + 1).to_vec());
                            }
                        }
                    }
                }
            }
        }
        Ok(Self { start, handed_over })
    }

    /// The states for network `(current, next)`.
    pub fn for_pair(&self, current: usize, next: usize) -> &[Vec<f32>] {
        self.handed_over
            .get(&(current, next))
            .map_or(&self.start, |v| v.as_slice())
    }
}

/// The agent: every component of Fig. 2 and one SAC learner per task.
pub struct Agent {
    config: AgentConfig,
    seed: u64,
    tasks: Vec<TaskSpec>,
    obs_dim: usize,
    max_steps: usize,
    dt: f32,
    bounds: GoalBounds,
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
    rng: Rng,
}

/// Derived stream labels (stable: changing one changes every run's numbers).
fn stream(seed: u64, label: &str, index: u64) -> Rng {
    Rng::derive(seed, &[tag(label), index])
}

/// Subgoal bounds: position coordinates (`*.x`, `*.y`) within `±(half_size − margin)`,
/// everything else free.
fn goal_bounds(env: &ArenaConfig, names: &[String], margin: f32) -> Result<GoalBounds> {
    let e = env.half_size - margin;
    let (lo, hi): (Vec<f32>, Vec<f32>) = names
        .iter()
        .map(|n| {
            if n.ends_with(".x") || n.ends_with(".y") {
                (-e, e)
            } else {
                (f32::NEG_INFINITY, f32::INFINITY)
            }
        })
        .unzip();
    Ok(GoalBounds::new(lo, hi)?)
}

impl Agent {
    /// A fresh agent for `config`, every network initialised from streams derived from its
    /// seed.
    ///
    /// # Errors
    /// [`Error::Arena`] for an invalid arena, the components' config errors.
    pub fn new(config: &ExperimentConfig) -> Result<Self> {
        let arena = Arena::new(config.env.clone())?;
        let tasks = arena.tasks().to_vec();
        let names: Vec<&str> = tasks.iter().map(|t| t.name.as_str()).collect();
        let a = &config.agent;
        let seed = config.seed;
        let obs_dim = arena.obs_dim();
        let spaces: Vec<_> = tasks.iter().map(|t| t.goal_space.clone()).collect();
        let mut learners = Vec::with_capacity(tasks.len());
        for (i, t) in tasks.iter().enumerate() {
            let g = t.goal_space.dim();
            let sac = Sac::new(
                obs_dim,
                g,
                ACTION_DIM,
                &a.sac,
                &mut stream(seed, "init/sac", i as u64),
                format!("sac[{}]", t.name),
            )?;
            let replay = ReplayBuffer::new(a.sac.buffer_size, obs_dim, g, ACTION_DIM)?;
            learners.push(TaskLearner::new(
                sac,
                replay,
                stream(seed, "learner", i as u64),
            )?);
        }
        Ok(Self {
            config: a.clone(),
            seed,
            obs_dim,
            max_steps: arena.episode_len(),
            dt: config.env.physics.dt,
            bounds: goal_bounds(&config.env, arena.coordinate_names(), a.goal_margin)?,
            learners,
            history: History::new(&a.history, tasks.len())?,
            forward_model: ForwardModel::new(
                &a.forward_model,
                obs_dim,
                ACTION_DIM,
                spaces.clone(),
                &mut stream(seed, "init/forward_model", 0),
            )?,
            selector: selector::build(&a.selector, tasks.len())?,
            planner: planner::build(&a.planner, &names, arena.episode_len())?,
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

    /// The agent for `config` with the state of a checkpoint.
    ///
    /// # Errors
    /// As [`Agent::new`]; [`Error::Core`] if a component state is invalid, and
    /// [`Error::Config`] if the state does not fit the config (task count, learner names).
    pub fn from_state(
        config: &ExperimentConfig,
        state: AgentState,
        learners: Vec<TaskLearner>,
    ) -> Result<Self> {
        let mut agent = Self::new(config)?;
        let k = agent.tasks.len();
        if learners.len() != k {
            return Err(Error::config(
                "checkpoint",
                format!("{} learners for {k} tasks", learners.len()),
            ));
        }
        for (l, t) in learners.iter().zip(&agent.tasks) {
            let want = format!("sac[{}]", t.name);
            if l.sac.name() != want {
                return Err(Error::config(
                    "checkpoint",
                    format!("learner `{}` where `{want}` was expected", l.sac.name()),
                ));
            }
        }
        state.history.validate()?;
        if state.history.n_tasks() != k {
            return Err(Error::config("checkpoint", "history task count"));
        }
        agent.learners = learners;
        agent.history = state.history;
        agent.selector.restore(&state.selector)?;
        agent.planner.restore(&state.planner)?;
        agent.goals.restore(&state.goals)?;
        agent.forward_model.restore(state.forward_model)?;
        agent.rng = Rng::from_state(&state.rng);
        Ok(agent)
    }

    /// The checkpoint state of everything but the learners.
    ///
    /// # Errors
    /// [`Error::Core`] if a network cannot be read.
    pub fn state(&self) -> Result<AgentState> {
        Ok(AgentState {
            history: self.history.clone(),
            selector: self.selector.state()?,
            planner: self.planner.state()?,
            goals: self.goals.state()?,
            forward_model: self.forward_model.state()?,
            rng: self.rng.state(),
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
    /// [`Error::Core`] if a proposal fails (a diverged network, a wrong observation width).
    pub fn subgoal_gap(
        &self,
        current: usize,
        next: usize,
        probes: &[Vec<f32>],
    ) -> Result<Option<SubgoalGap>> {
        let (tc, tn) = (&self.tasks[current], &self.tasks[next]);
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

    /// The tasks, in index order.
    pub fn tasks(&self) -> &[TaskSpec] {
        &self.tasks
    }

    /// The task names, in index order.
    pub fn task_names(&self) -> Vec<String> {
        self.tasks.iter().map(|t| t.name.clone()).collect()
    }

    /// The seed of training rollout `worker` in `cycle` and its stream.
    pub fn rollout_streams(&self, cycle: u64, worker: usize) -> (u64, Rng) {
        (
            derive_seed(self.seed, &[tag("episode"), cycle, worker as u64]),
            Rng::derive(self.seed, &[tag("rollout"), cycle, worker as u64]),
        )
    }

    fn goal_for(
        &self,
        arena: &Arena,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        spec: &RolloutSpec,
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        if pos + 1 == chain.len() {
            let tau = chain[pos];
            return Ok(match &spec.final_goal {
                Some(g) => g.clone(),
                None => arena.goal(tau).to_vec(),
            });
        }
        Ok(self
            .goals
            .propose_within(chain, pos, obs, &self.bounds, rng)?)
    }

    /// Runs one rollout on `arena` (see the module docs) with the controller `spec.policy`
    /// names.
    ///
    /// # Errors
    /// [`Error::Config`] for a forced task out of range or a final goal of the wrong size;
    /// [`Error::Core`] if a policy produces a non-finite action; [`Error::Arena`].
    pub fn rollout(
        &self,
        arena: &mut Arena,
        env_seed: u64,
        spec: &RolloutSpec,
        rng: &mut Rng,
    ) -> Result<Episode> {
        match spec.policy {
            PolicyKind::Learned => {
                self.rollout_with(&Learned(&self.learners), arena, env_seed, spec, rng)
            }
            PolicyKind::Scripted => self.rollout_with(&Scripted, arena, env_seed, spec, rng),
        }
    }

    /// Runs one rollout on `arena` with the agent's Π, B and G and any low-level
    /// [`Controller`] (`spec.policy` is ignored).
    ///
    /// # Errors
    /// As [`Agent::rollout`].
    pub fn rollout_with(
        &self,
        controller: &dyn Controller,
        arena: &mut Arena,
        env_seed: u64,
        spec: &RolloutSpec,
        rng: &mut Rng,
    ) -> Result<Episode> {
        let k = self.tasks.len();
        let n = self.obs_dim;
        let t_max = self.max_steps;
        if let Some(t) = spec.final_task
            && t >= k
        {
            return Err(Error::config(
                "final_task",
                format!("task {t} out of range (0..{k})"),
            ));
        }
        let tau = match spec.final_task {
            Some(t) => t,
            None => self.selector.select(rng),
        };
        if let Some(g) = &spec.final_goal
            && g.len() != self.tasks[tau].goal_space.dim()
        {
            return Err(Error::config(
                "final_goal",
                format!(
                    "{} values for task `{}` with a {}-d goal",
                    g.len(),
                    self.tasks[tau].name,
                    self.tasks[tau].goal_space.dim()
                ),
            ));
        }
        let chain = self.planner.plan(tau, rng);
        let mut observations = Vec::with_capacity((t_max + 1) * n);
        observations.extend_from_slice(arena.reset(env_seed)?);
        let responsive = (0..arena.config().objects.len())
            .map(|i| arena.is_responsive(i))
            .collect();
        let mut actions = Vec::with_capacity(t_max * ACTION_DIM);
        let mut active = Vec::with_capacity(t_max);
        let mut goals = Vec::with_capacity(t_max * 2);
        let mut rewards = Vec::with_capacity(t_max);
        let mut terminal = Vec::with_capacity(t_max);
        let mut truncated = Vec::with_capacity(t_max);
        let mut solved_at = vec![None; chain.len()];
        let mut scenes = Vec::new();
        let frame_ns = crate::logging::step_ns(self.dt);
        let record = |arena: &Arena, t: usize, scenes: &mut Vec<(u64, SceneUpdate)>| {
            if let Some((stride, t0)) = spec.scenes
                && t.is_multiple_of(stride)
            {
                let at = t0 + t as u64 * frame_ns;
                scenes.push((at, scene_update(arena, at)));
            }
        };
        record(arena, 0, &mut scenes);
        let mut pos = 0;
        let mut goal = self.goal_for(arena, &chain, pos, &observations[..n], spec, rng)?;
        let mut tracker = SuccessTracker::begin(&self.tasks[chain[0]], &observations[..n], &goal);
        let mut final_success = false;
        for t in 0..t_max {
            let c = chain[pos];
            let obs = &observations[t * n..(t + 1) * n];
            let a = controller.act(
                &ActRequest {
                    task: c,
                    obs,
                    goal: &goal,
                    deterministic: spec.deterministic,
                    arena,
                },
                rng,
            )?;
            let next = arena.step(&a)?;
            observations.extend_from_slice(next);
            let next = &observations[(t + 1) * n..(t + 2) * n];
            let task = &self.tasks[c];
            let reward = task.reward(next, &goal);
            let success = tracker.update(task, next, &goal);
            actions.extend_from_slice(&a);
            active.push(c);
            goals.extend_from_slice(&goal);
            rewards.push(reward);
            terminal.push(success);
            truncated.push(!success && t + 1 == t_max);
            record(arena, t + 1, &mut scenes);
            if success {
                solved_at[pos] = Some(t);
                if pos + 1 == chain.len() {
                    final_success = true;
                    break;
                }
                pos += 1;
                goal = self.goal_for(arena, &chain, pos, next, spec, rng)?;
                tracker = SuccessTracker::begin(&self.tasks[chain[pos]], next, &goal);
            } else if self.config.resample_goal_every > 0
                && (t + 1) % self.config.resample_goal_every == 0
                && pos + 1 < chain.len()
            {
                goal = self.goal_for(arena, &chain, pos, next, spec, rng)?;
            }
        }
        let steps = active.len();
        let rollout = Rollout {
            obs_dim: n,
            action_dim: ACTION_DIM,
            observations,
            actions,
            active,
            chain,
            solved_at,
            final_success,
            max_steps: t_max,
            surprise: Surprise::none(steps, k),
        };
        Ok(Episode {
            rollout,
            goals,
            rewards,
            terminal,
            truncated,
            env_seed,
            scenes,
            responsive,
        })
    }

    /// Runs one rollout per `(arena, seed, stream, spec)` job on up to `threads` threads and
    /// returns the episodes in job order. Job `j` runs on thread `j mod threads`; since every
    /// job has its own arena and stream, the result does not depend on `threads`.
    ///
    /// # Errors
    /// The first failing job's error (in job order).
    pub fn collect(
        &self,
        arenas: &mut [Arena],
        jobs: Vec<(u64, Rng, RolloutSpec)>,
        threads: usize,
    ) -> Result<Vec<Episode>> {
        assert!(arenas.len() >= jobs.len(), "one arena per job");
        let threads = threads.clamp(1, jobs.len().max(1));
        let mut slots: Vec<Option<Result<Episode>>> = (0..jobs.len()).map(|_| None).collect();
        type Job<'a> = (usize, &'a mut Arena, u64, Rng, RolloutSpec);
        let mut work: Vec<Vec<Job<'_>>> = (0..threads).map(|_| Vec::new()).collect();
        for (j, (arena, (seed, rng, spec))) in arenas.iter_mut().zip(jobs).enumerate() {
            work[j % threads].push((j, arena, seed, rng, spec));
        }
        if threads == 1 {
            for (j, arena, seed, mut rng, spec) in work.pop().unwrap_or_default() {
                slots[j] = Some(self.rollout(arena, seed, &spec, &mut rng));
            }
        } else {
            let results: Vec<Vec<(usize, Result<Episode>)>> = std::thread::scope(|s| {
                let handles: Vec<_> = work
                    .into_iter()
                    .map(|batch| {
                        s.spawn(move || {
                            batch
                                .into_iter()
                                .map(|(j, arena, seed, mut rng, spec)| {
                                    (j, self.rollout(arena, seed, &spec, &mut rng))
                                })
                                .collect::<Vec<_>>()
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                    .collect()
            });
            for (j, r) in results.into_iter().flatten() {
                slots[j] = Some(r);
            }
        }
        slots
            .into_iter()
            .map(|s| s.expect("invariant: every job ran"))
            .collect()
    }

    /// Every component learns from the cycle's episodes (see the module docs). Fills each
    /// episode's surprise mask.
    ///
    /// # Errors
    /// The first component error; a non-finite loss names its component or learner.
    pub fn learn(&mut self, episodes: &mut [Episode], threads: usize) -> Result<LearnReport> {
        self.ingest(episodes)?;
        self.train_components(threads)
    }

    /// The first half of [`Agent::learn`]: every component ingests the episodes (surprise,
    /// history, selector, planner, G's data, the replay buffers); nothing trains.
    ///
    /// # Errors
    /// The first component error.
    pub fn ingest(&mut self, episodes: &mut [Episode]) -> Result<()> {
        for ep in episodes.iter_mut() {
            ep.rollout.surprise = self.forward_model.surprise(&ep.rollout)?;
        }
        for ep in episodes.iter() {
            let r = &ep.rollout;
            // Subtask attempts first (they happened first), then the final task's (S12).
            let mut subtasks = Vec::new();
            if self.history.counts_subtasks() {
                for (task, success) in r.subtask_attempts() {
                    self.history.record_subtask(task, success);
                    subtasks.push(task);
                }
            }
            self.history.record(r.final_task(), r.final_success);
            let surprised = r.surprise.any_per_task();
            self.selector.observe(&SelectorObservation {
                task: r.final_task(),
                subtasks: &subtasks,
                progress: self.history.progresses(),
                surprised: &surprised,
            })?;
            self.planner.observe(r)?;
            if self.goals.ingests_after(self.forward_model.updates()) {
                self.goals.observe(r, &mut self.rng)?;
            }
            self.forward_model.observe(r)?;
            let mut off = 0;
            for t in 0..r.len() {
                let c = r.active[t];
                let g = self.tasks[c].goal_space.dim();
                self.learners[c].replay.push(&Transition {
                    obs: r.obs(t),
                    goal: &ep.goals[off..off + g],
                    action: r.action(t),
                    reward: ep.rewards[t],
                    next_obs: r.obs(t + 1),
                    terminal: ep.terminal[t],
                    truncated: ep.truncated[t],
                })?;
                off += g;
            }
        }
        Ok(())
    }

    /// The SAC learners, the forward model and G train on `threads` threads together: the
    /// forward model's and G's updates run as side jobs beside the learners' chunks
    /// ([`train_parallel_with`]). None of them reads what another writes in this phase, and
    /// each draws from its own stream, so the result does not depend on `threads`. G's seed
    /// material is drawn from the agent's stream before the forward model draws its batches
    /// from it (it was drawn after while the two ran one after the other, so a run of an older
    /// binary differs from here on in the bits, not in its distribution).
    fn train_components(&mut self, threads: usize) -> Result<LearnReport> {
        use std::time::Instant;
        let mut report = LearnReport::default();
        let clock = Instant::now();
        let iterations = self.config.sac.train_iterations;
        let base = self.rng.next_u64();
        let (forward_model, goals, rng) = (&mut self.forward_model, &mut self.goals, &mut self.rng);
        let (mut fm, mut g) = ((None, 0.0), (None, 0.0));
        let outcome = train_parallel_with(
            &mut self.learners,
            iterations,
            threads,
            vec![
                Box::new(|| {
                    let t = Instant::now();
                    g = (Some(goals.update(base)), t.elapsed().as_secs_f64());
                }),
                Box::new(|| {
                    let t = Instant::now();
                    fm = (Some(forward_model.update(rng)), t.elapsed().as_secs_f64());
                }),
            ],
        );
        report.learn_s = clock.elapsed().as_secs_f64();
        for r in outcome.results {
            report.sac.push(r?);
        }
        report.forward_model = fm.0.expect("invariant: every side job ran")?;
        report.goal_proposal = g.0.expect("invariant: every side job ran")?;
        (report.sac_s, report.forward_model_s, report.goal_proposal_s) =
            (outcome.sac_seconds, fm.1, g.1);
        report.progress = self.history.progresses().to_vec();
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::ConfigLayers;

    fn small(preset: &str) -> ExperimentConfig {
        let mut c = ConfigLayers {
            preset: Some(preset.into()),
            ..ConfigLayers::default()
        }
        .resolve()
        .unwrap();
        c.env.episode_len = 60;
        c.agent.sac.hidden = vec![16, 16];
        c.agent.sac.train_iterations = 5;
        c.agent.rollouts = 3;
        c
    }

    #[test]
    fn rollout_follows_the_chain_and_records_consistently() {
        let mut c = small("crafted");
        c.env.episode_len = 200;
        let agent = Agent::new(&c).unwrap();
        let mut arena = Arena::new(c.env.clone()).unwrap();
        let heavy = agent
            .tasks()
            .iter()
            .position(|t| t.name == "heavy")
            .unwrap();
        let spec = RolloutSpec {
            final_task: Some(heavy),
            ..RolloutSpec::default()
        };
        let (seed, mut rng) = agent.rollout_streams(0, 0);
        let ep = agent.rollout(&mut arena, seed, &spec, &mut rng).unwrap();
        // Crafted graph: locomotion → tool → heavy.
        assert_eq!(ep.rollout.chain, vec![0, 1, heavy]);
        ep.rollout.validate(agent.tasks().len()).unwrap();
        let t = ep.len();
        assert_eq!(ep.rewards.len(), t);
        assert_eq!(ep.goals.len(), 2 * t);
        assert_eq!(
            ep.terminal.iter().filter(|&&x| x).count(),
            ep.rollout.solved_at.iter().flatten().count()
        );
        // Rewards are −‖s'_m − g‖ of the active task on the next state.
        for s in 0..t {
            let task = &agent.tasks()[ep.rollout.active[s]];
            let r = task.reward(ep.rollout.obs(s + 1), &ep.goals[2 * s..2 * s + 2]);
            assert_eq!(r, ep.rewards[s]);
        }
        // An untrained agent does not solve the heavy task in 200 steps: truncated at the end.
        assert!(!ep.rollout.final_success);
        assert_eq!(t, 200);
        assert!(ep.truncated[t - 1] && !ep.truncated[..t - 1].iter().any(|&x| x));
        // Same seed and stream: the same episode.
        let (seed, mut rng) = agent.rollout_streams(0, 0);
        let again = agent.rollout(&mut arena, seed, &spec, &mut rng).unwrap();
        assert_eq!(again.rollout, ep.rollout);
    }

    #[test]
    fn collect_is_independent_of_threads() {
        let c = small("cwyc");
        let agent = Agent::new(&c).unwrap();
        let jobs = || {
            (0..3)
                .map(|w| {
                    let (s, r) = agent.rollout_streams(4, w);
                    (s, r, RolloutSpec::default())
                })
                .collect::<Vec<_>>()
        };
        let mut arenas: Vec<Arena> = (0..3).map(|_| Arena::new(c.env.clone()).unwrap()).collect();
        let one = agent.collect(&mut arenas, jobs(), 1).unwrap();
        let two = agent.collect(&mut arenas, jobs(), 2).unwrap();
        for (a, b) in one.iter().zip(&two) {
            assert_eq!(a.rollout, b.rollout);
            assert_eq!(a.rewards, b.rewards);
        }
        // Different workers get different episodes.
        assert_ne!(one[0].rollout.observations, one[1].rollout.observations);
    }

    #[test]
    fn a_reached_goal_ends_the_rollout_and_bad_specs_are_errors() {
        let c = small("sac");
        let agent = Agent::new(&c).unwrap();
        let mut arena = Arena::new(c.env.clone()).unwrap();
        let (seed, mut rng) = agent.rollout_streams(0, 0);
        let start = arena.reset(seed).unwrap()[..2].to_vec();
        // A goal 2 m to the side: the scripted controller reaches it, holds it for
        // `hold_steps`, and the rollout ends on that step as a terminal transition.
        let spec = RolloutSpec {
            final_task: Some(0),
            final_goal: Some(vec![start[0] + 2.0, start[1]]),
            policy: PolicyKind::Scripted,
            ..RolloutSpec::default()
        };
        let mut c2 = c.clone();
        c2.env.episode_len = 400;
        let agent2 = Agent::new(&c2).unwrap();
        let ep = agent2.rollout(&mut arena, seed, &spec, &mut rng).unwrap();
        assert!(ep.rollout.final_success);
        assert!(ep.len() < 400, "{}", ep.len());
        assert!(ep.terminal[ep.len() - 1] && ep.terminal.iter().filter(|&&x| x).count() == 1);
        let bad = RolloutSpec {
            final_task: Some(99),
            ..RolloutSpec::default()
        };
        let e = agent.rollout(&mut arena, seed, &bad, &mut rng).unwrap_err();
        assert!(e.to_string().contains("final_task"), "{e}");
        let bad = RolloutSpec {
            final_task: Some(0),
            final_goal: Some(vec![1.0]),
            ..RolloutSpec::default()
        };
        let e = agent.rollout(&mut arena, seed, &bad, &mut rng).unwrap_err();
        assert!(e.to_string().contains("final_goal"), "{e}");
    }

    #[test]
    fn learn_feeds_every_learner_the_steps_of_its_task() {
        let c = small("crafted");
        let mut agent = Agent::new(&c).unwrap();
        let mut arenas: Vec<Arena> = (0..3).map(|_| Arena::new(c.env.clone()).unwrap()).collect();
        let jobs = (0..3)
            .map(|w| {
                let (s, r) = agent.rollout_streams(0, w);
                (s, r, RolloutSpec::default())
            })
            .collect();
        let mut eps = agent.collect(&mut arenas, jobs, 2).unwrap();
        let mut per_task = vec![0; agent.tasks().len()];
        for e in &eps {
            for &a in &e.rollout.active {
                per_task[a] += 1;
            }
        }
        let report = agent.learn(&mut eps, 2).unwrap();
        for (i, l) in agent.learners.iter().enumerate() {
            assert_eq!(l.replay.len(), per_task[i], "task {i}");
            assert_eq!(report.sac[i].is_some(), per_task[i] > 0);
            if per_task[i] > 0 {
                assert_eq!(l.sac.updates(), 5);
            }
        }
        let attempts: u64 = (0..agent.tasks().len())
            .map(|i| agent.history.attempts(i))
            .sum();
        assert_eq!(attempts, 3);
        assert!(report.forward_model.is_some());
    }

    /// `label_burn_in_updates`: G stores nothing from the cycles before the forward model has
    /// had that many updates, and everything from the first cycle after.
    #[test]
    fn g_waits_for_the_forward_model_only_when_told() {
        let stored = |agent: &Agent| -> usize {
            let k = agent.tasks().len();
            (0..k)
                .flat_map(|c| (0..k).map(move |n| (c, n)))
                .map(|(c, n)| agent.goals.negatives(c, n) + agent.goals.positives(c, n))
                .sum()
        };
        let per_cycle = |wait: u64| -> Vec<usize> {
            let mut c = small("cwyc");
            if let cwyc_core::goal_proposal::GoalProposalConfig::Learned(l) =
                &mut c.agent.goal_proposal
            {
                l.label_burn_in_updates = wait;
            }
            let mut agent = Agent::new(&c).unwrap();
            let mut arenas: Vec<Arena> =
                (0..3).map(|_| Arena::new(c.env.clone()).unwrap()).collect();
            (0..3u64)
                .map(|cycle| {
                    let jobs = (0..3)
                        .map(|w| {
                            let (s, r) = agent.rollout_streams(cycle, w);
                            (s, r, RolloutSpec::default())
                        })
                        .collect();
                    let mut eps = agent.collect(&mut arenas, jobs, 2).unwrap();
                    agent.learn(&mut eps, 2).unwrap();
                    stored(&agent)
                })
                .collect()
        };
        let now = per_cycle(0);
        assert!(now[0] > 0, "{now:?}");
        let later = per_cycle(2);
        assert_eq!(later[..2], [0, 0], "{later:?}");
        assert!(later[2] > 0, "{later:?}");
    }
}
