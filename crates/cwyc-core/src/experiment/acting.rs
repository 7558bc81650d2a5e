//! Acting with a trained agent: load a run's checkpoint ([`load`]) and step your own
//! environment with the whole hierarchy's actions ([`Actor`]), or ask one task's learner for
//! an action ([`Actor::policy`]); what SB3's `SAC.load(…).predict(obs)` and RL Zoo's
//! `enjoy.py` do, for the CWYC agent.
//!
//! An [`Actor`] runs an episode exactly as a rollout of the agent does (`crate::rollout`, the
//! way `cwyc eval` runs its episodes): at [`Actor::reset`] the planner B draws the chain for
//! the final task; at the first [`Actor::act`] the first chain task gets its goal (G's
//! proposal for a subtask, the final task's goal for the final task); every later `act` first
//! reads its observation as the outcome of the previous action: the active task's success
//! ("reached, then held", [`crate::task`]) hands over to the next chain task, whose goal G
//! proposes from that state, and otherwise a subtask's goal is re-proposed every
//! [`resample_goal_every`](crate::AgentConfig::resample_goal_every) steps; then the active
//! task's policy acts (its mode when `deterministic`, as evaluation does). Randomness (B's
//! ε-greedy draw, G's exploration noise, sampled actions) comes from the episode's stream, in
//! the rollout's order, so stepping an environment with an actor reset with an evaluation
//! episode's streams ([`eval::episode_streams`]) reproduces that episode of `cwyc eval`
//! bit for bit (`crates/cwyc-cli/tests/acting.rs`).
//!
//! The episode is [`Episode::done`] when the final task is solved (where a rollout ends) or
//! after `T_T` steps (where a rollout is cut off). An actor keeps answering `act` after that,
//! as a policy does: after the final task's success with the final task's policy towards its
//! goal; after `T_T` steps the chain goes on as before.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! # use cwyc_core::experiment::{acting, eval, World};
//! # use cwyc_core::Environment;
//! # fn run<W: World>(run_dir: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
//! let loaded = acting::load::<W>(run_dir, None)?; // the newest usable checkpoint
//! let mut env = loaded.config.env.make()?;
//! let mut actor = acting::Actor::from_loaded(loaded);
//! let task = actor.task_index("heavy")?;
//! let (env_seed, stream) = actor.episode_streams(task, 0); // `cwyc eval`'s first episode
//! let mut obs = env.reset(env_seed)?.to_vec();
//! actor.reset(task, env.goal(task), stream)?;
//! loop {
//!     let action = actor.act(&obs, true)?;
//!     if actor.episode().is_some_and(|e| e.done()) {
//!         break;
//!     }
//!     obs = env.step(&action)?.to_vec();
//! }
//! # Ok(()) }
//! # Ok(()) }
//! ```

use std::path::{Path, PathBuf};

use crate::experiment::eval::{self, Loaded};
use crate::experiment::failure::{Error, Result};
use crate::experiment::run_checkpoint;
use crate::experiment::settings::ExperimentConfig;
use crate::experiment::world::World;
use crate::rng::tag;
use crate::{ActRequest, Agent, Controller, Learned, Rng, SuccessTracker, TaskLearner, TaskSpec};

/// The checkpoint directory `given` names in run directory `run_dir`, as `cwyc eval
/// --checkpoint` reads it: a cycle number (`40`: `checkpoints/cycle-00000040`), a name in
/// `run_dir/checkpoints` (`cycle-00000040`) or a checkpoint directory's path.
///
/// # Errors
/// [`Error::RunDir`] if none of these is a directory.
pub fn checkpoint_dir(run_dir: &Path, given: &str) -> Result<PathBuf> {
    let checkpoints = run_dir.join("checkpoints");
    let candidates = match given.parse::<u64>() {
        Ok(n) => vec![checkpoints.join(format!("cycle-{n:08}"))],
        Err(_) => vec![PathBuf::from(given), checkpoints.join(given)],
    };
    candidates
        .into_iter()
        .find(|p| p.is_dir())
        .ok_or_else(|| Error::RunDir {
            path: run_dir.to_path_buf(),
            reason: format!(
                "no checkpoint `{given}` (give a cycle number, a name in {} or a checkpoint \
                 directory)",
                checkpoints.display()
            ),
        })
}

/// Loads a checkpoint of the run in `run_dir` for acting: the newest usable one without
/// `checkpoint` (as `cwyc eval` and resume choose it, [`eval::load_latest`]; what was skipped
/// is in [`Loaded::warnings`]), else the one `checkpoint` names ([`checkpoint_dir`]).
///
/// # Errors
/// [`Error::RunDir`] for a missing run directory, config or checkpoint; [`Error::Checkpoint`]
/// for a damaged one or one of another run.
pub fn load<W: World>(run_dir: &Path, checkpoint: Option<&str>) -> Result<Loaded<W>> {
    load_with(run_dir, checkpoint, Ok)
}

/// [`load`] with the run's config passed through `install` first, as
/// [`eval::load_latest_with`] (a Python world gets its environment factory there; acting
/// itself makes no environment).
///
/// # Errors
/// As [`load`]; `install`'s error; [`Error::RunDir`] if the installed config is another
/// run's.
pub fn load_with<W: World>(
    run_dir: &Path,
    checkpoint: Option<&str>,
    install: impl FnOnce(ExperimentConfig<W>) -> Result<ExperimentConfig<W>>,
) -> Result<Loaded<W>> {
    let Some(given) = checkpoint else {
        return eval::load_latest_with(run_dir, install);
    };
    let config = eval::installed_config(run_dir, install)?;
    let dir = checkpoint_dir(run_dir, given)?;
    let (agent, progress) = run_checkpoint::load(&dir, &config)?;
    Ok(Loaded {
        config,
        agent,
        progress,
        checkpoint: dir,
        warnings: Vec::new(),
    })
}

/// One episode of an [`Actor`]: the final task, the chain B drew for it, where the chain
/// stands and what it has solved.
#[derive(Clone, Debug)]
pub struct Episode {
    task: usize,
    final_goal: Vec<f32>,
    chain: Vec<usize>,
    pos: usize,
    /// The active task's goal (`None` before the first action).
    goal: Option<Vec<f32>>,
    tracker: SuccessTracker,
    steps: usize,
    max_steps: usize,
    solved_at: Vec<Option<usize>>,
    rng: Rng,
}

impl Episode {
    /// The final task (an index into the agent's tasks).
    pub fn task(&self) -> usize {
        self.task
    }

    /// The final task's goal, as given to [`Actor::reset`].
    pub fn final_goal(&self) -> &[f32] {
        &self.final_goal
    }

    /// The chain B drew: task indices, the final task last.
    pub fn chain(&self) -> &[usize] {
        &self.chain
    }

    /// The position of the active task in [`Episode::chain`].
    pub fn position(&self) -> usize {
        self.pos
    }

    /// The active task: the one whose policy acts (the final task once it is solved).
    pub fn subtask(&self) -> usize {
        self.chain[self.pos]
    }

    /// The active task's goal: G's proposal for a subtask, the final goal for the final task
    /// (`None` before the first [`Actor::act`], which proposes it from the first observation).
    pub fn goal(&self) -> Option<&[f32]> {
        self.goal.as_deref()
    }

    /// Steps taken: the observations after the first that [`Actor::act`] has read (the
    /// environment's steps so far, when every action was stepped).
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Per chain position, the step (0-based, the action's index) after which its task was
    /// solved and handed over, as [`crate::Rollout::solved_at`].
    pub fn solved_at(&self) -> &[Option<usize>] {
        &self.solved_at
    }

    /// Whether the final task has been solved.
    pub fn solved(&self) -> bool {
        self.solved_at.last().copied().flatten().is_some()
    }

    /// Whether the episode is over as a rollout's would be: the final task solved, or `T_T`
    /// steps taken (the observation [`Actor::act`] read last is the episode's last state).
    pub fn done(&self) -> bool {
        self.solved() || self.steps >= self.max_steps
    }

    /// Whether `T_T` steps were taken without solving the final task.
    pub fn truncated(&self) -> bool {
        !self.solved() && self.steps >= self.max_steps
    }
}

/// A trained agent that acts in an environment you step: the hierarchy (B's chain, G's
/// subgoals, hand-overs, the task policies) one action at a time (see the
/// [module docs](self)).
pub struct Actor {
    agent: Agent,
    seed: u64,
    checkpoint: Option<PathBuf>,
    env_steps: u64,
    episode: Option<Episode>,
    /// Episodes started from [`Actor::next_stream`], for their streams.
    streams_drawn: u64,
}

impl Actor {
    /// An actor of `agent` (a loaded or a fresh one); `seed` is the seed of its evaluation
    /// streams ([`Actor::episode_streams`]) and default episode streams ([`Actor::next_stream`]),
    /// normally the run's.
    pub fn new(agent: Agent, seed: u64) -> Self {
        Self {
            agent,
            seed,
            checkpoint: None,
            env_steps: 0,
            episode: None,
            streams_drawn: 0,
        }
    }

    /// The actor of a loaded checkpoint ([`load`]), with the run's seed.
    pub fn from_loaded<W: World>(loaded: Loaded<W>) -> Self {
        Self {
            checkpoint: Some(loaded.checkpoint),
            env_steps: loaded.progress.env_steps,
            ..Self::new(loaded.agent, loaded.config.seed)
        }
    }

    /// The agent.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// The seed of the evaluation and default episode streams.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Replaces the seed of the evaluation and default episode streams (as `cwyc eval --seed`).
    pub fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }

    /// The checkpoint directory the agent was loaded from (`None` for [`Actor::new`]).
    pub fn checkpoint(&self) -> Option<&Path> {
        self.checkpoint.as_deref()
    }

    /// The env steps the agent was trained for (0 for [`Actor::new`]).
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// The agent's tasks, in index order.
    pub fn tasks(&self) -> &[TaskSpec] {
        self.agent.tasks()
    }

    /// The index of the task named `name`.
    ///
    /// # Errors
    /// [`Error::Config`] (key `task`) naming the tasks there are.
    pub fn task_index(&self, name: &str) -> Result<usize> {
        let tasks = self.agent.tasks();
        tasks.iter().position(|t| t.name == name).ok_or_else(|| {
            let known: Vec<&str> = tasks.iter().map(|t| t.name.as_str()).collect();
            Error::config(
                "task",
                format!("unknown task `{name}` (known: {})", known.join(", ")),
            )
        })
    }

    /// The episode seed and stream of evaluation episode `episode` of `task` under the
    /// actor's seed ([`eval::episode_streams`]): reset the environment with the seed and the
    /// actor with the stream to replay that episode of `cwyc eval`.
    pub fn episode_streams(&self, task: usize, episode: u64) -> (u64, Rng) {
        eval::episode_streams(self.seed, task, episode)
    }

    /// A fresh stream for an episode: the `n`-th call of an actor gives
    /// `Rng::derive(seed, [tag("act"), n])`, so a program that starts its episodes the same
    /// way gets the same ones.
    pub fn next_stream(&mut self) -> Rng {
        let n = self.streams_drawn;
        self.streams_drawn += 1;
        Rng::derive(self.seed, &[tag("act"), n])
    }

    /// Starts an episode with final task `task` and the environment's goal for it,
    /// `final_goal` (its [`Environment::goal`](crate::Environment::goal)): B draws the chain
    /// from `stream` now; the first [`Actor::act`] proposes the first goal. Ends the episode
    /// that was running.
    ///
    /// # Errors
    /// [`Error::Config`] for a task out of range or a goal of the wrong width or not finite;
    /// the planner's error.
    pub fn reset(&mut self, task: usize, final_goal: &[f32], mut stream: Rng) -> Result<()> {
        self.episode = None;
        let spec = self.task_spec(task)?;
        let dim = spec.goal_space.dim();
        if final_goal.len() != dim {
            return Err(Error::config(
                "goal",
                format!(
                    "task `{}` has a {dim}-d goal ({}), got {} values",
                    spec.name,
                    spec.goal_space.names.join(", "),
                    final_goal.len()
                ),
            ));
        }
        if let Some(i) = final_goal.iter().position(|x| !x.is_finite()) {
            return Err(Error::config(
                "goal",
                format!("goal[{i}] is {}, not a finite number", final_goal[i]),
            ));
        }
        let chain = self.agent.planner.plan(task, &mut stream);
        if chain.last() != Some(&task) || chain.iter().any(|&c| c >= self.agent.tasks().len()) {
            return Err(Error::config(
                "planner",
                format!("the planner drew the chain {chain:?} for task {task}"),
            ));
        }
        self.episode = Some(Episode {
            task,
            final_goal: final_goal.to_vec(),
            solved_at: vec![None; chain.len()],
            chain,
            pos: 0,
            goal: None,
            tracker: SuccessTracker::default(),
            steps: 0,
            max_steps: self.agent.max_steps,
            rng: stream,
        });
        Ok(())
    }

    /// Ends the running episode (if any); the next episode starts with [`Actor::reset`].
    pub fn end_episode(&mut self) {
        self.episode = None;
    }

    /// The running episode (`None` before [`Actor::reset`] and after [`Actor::end_episode`]).
    pub fn episode(&self) -> Option<&Episode> {
        self.episode.as_ref()
    }

    /// The action for observation `obs`: the first call of an episode takes `obs` as the state
    /// it starts in, every later one as the state after the previous action (success,
    /// hand-over and goal re-proposal happen there first; see the [module docs](self)).
    /// `deterministic`: the policy's mode instead of a sample (evaluation's default).
    ///
    /// # Errors
    /// [`Error::Config`] (key `task`) without an episode, (key `obs`) for an observation of
    /// the wrong width or not finite; G's or the policy's error (a non-finite action names its
    /// learner).
    pub fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Vec<f32>> {
        let learned = Learned(&self.agent.learners);
        step(
            &self.agent,
            &mut self.episode,
            &learned,
            &(),
            obs,
            deterministic,
        )
    }

    /// [`Actor::act`] with another low-level [`Controller`] in place of the task policies
    /// (the world's scripted one, `cwyc eval --policy scripted`): B, G and the hand-overs as
    /// always, the actions from `controller`, which may read the environment `env` (the one
    /// `obs` comes from).
    ///
    /// # Errors
    /// As [`Actor::act`]; the controller's errors.
    pub fn act_with<E: ?Sized>(
        &mut self,
        controller: &dyn Controller<E>,
        env: &E,
        obs: &[f32],
        deterministic: bool,
    ) -> Result<Vec<f32>> {
        step(
            &self.agent,
            &mut self.episode,
            controller,
            env,
            obs,
            deterministic,
        )
    }

    /// Task `task`'s learner alone, to ask for actions towards goals of your own.
    ///
    /// # Errors
    /// [`Error::Config`] (key `task`) for a task out of range.
    pub fn policy(&self, task: usize) -> Result<TaskPolicy<'_>> {
        let spec = self.task_spec(task)?;
        Ok(TaskPolicy {
            index: task,
            spec,
            learner: &self.agent.learners[task],
            obs_dim: self.agent.obs_dim,
        })
    }

    fn task_spec(&self, task: usize) -> Result<&TaskSpec> {
        let tasks = self.agent.tasks();
        tasks.get(task).ok_or_else(|| {
            Error::config(
                "task",
                format!("task {task} out of range (0..{})", tasks.len()),
            )
        })
    }
}

/// One step of `episode` of `agent` ([`Actor::act_with`]).
fn step<E: ?Sized>(
    agent: &Agent,
    episode: &mut Option<Episode>,
    controller: &dyn Controller<E>,
    env: &E,
    obs: &[f32],
    deterministic: bool,
) -> Result<Vec<f32>> {
    let n = agent.obs_dim;
    if obs.len() != n {
        return Err(Error::config(
            "obs",
            format!(
                "the agent observes {n} coordinates, got {} values",
                obs.len()
            ),
        ));
    }
    if let Some(i) = obs.iter().position(|x| !x.is_finite()) {
        return Err(Error::config(
            "obs",
            format!("obs[{i}] is {}, not a finite number", obs[i]),
        ));
    }
    let ep = episode.as_mut().ok_or_else(|| {
        Error::config(
            "task",
            "no episode has started: reset the actor with a final task first",
        )
    })?;
    if ep.goal.is_none() {
        let goal = goal_for(agent, ep, obs)?;
        ep.tracker = SuccessTracker::begin(&agent.tasks()[ep.chain[0]], obs, &goal);
        ep.goal = Some(goal);
    } else if ep.solved() {
        ep.steps += 1;
    } else {
        // `obs` is the state after step `t`, the previous action.
        ep.steps += 1;
        let t = ep.steps - 1;
        let task = &agent.tasks()[ep.chain[ep.pos]];
        let goal = ep
            .goal
            .as_deref()
            .expect("invariant: set at the first action");
        if ep.tracker.update(task, obs, goal) {
            ep.solved_at[ep.pos] = Some(t);
            if ep.pos + 1 < ep.chain.len() {
                ep.pos += 1;
                let goal = goal_for(agent, ep, obs)?;
                ep.tracker = SuccessTracker::begin(&agent.tasks()[ep.chain[ep.pos]], obs, &goal);
                ep.goal = Some(goal);
            }
        } else {
            let every = agent.config().resample_goal_every;
            if every > 0 && (t + 1) % every == 0 && ep.pos + 1 < ep.chain.len() {
                ep.goal = Some(goal_for(agent, ep, obs)?);
            }
        }
    }
    let goal = ep.goal.as_deref().expect("invariant: a goal was set above");
    let request = ActRequest {
        task: ep.chain[ep.pos],
        obs,
        goal,
        deterministic,
        env,
    };
    Ok(controller.act(&request, &mut ep.rng)?)
}

/// The goal of the episode's active chain position from state `obs`: the final goal for the
/// final task, G's clamped proposal for a subtask (as the rollout's `goal_for`).
fn goal_for(agent: &Agent, ep: &mut Episode, obs: &[f32]) -> Result<Vec<f32>> {
    if ep.pos + 1 == ep.chain.len() {
        return Ok(ep.final_goal.clone());
    }
    Ok(agent
        .goals
        .propose_within(&ep.chain, ep.pos, obs, agent.goal_bounds(), &mut ep.rng)?)
}

/// One task's learner of an [`Actor`] ([`Actor::policy`]): `π_task(s, g)` for any state and
/// goal.
pub struct TaskPolicy<'a> {
    index: usize,
    spec: &'a TaskSpec,
    learner: &'a TaskLearner,
    obs_dim: usize,
}

impl TaskPolicy<'_> {
    /// The task's index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The task's spec (name, goal space, δ).
    pub fn task(&self) -> &TaskSpec {
        self.spec
    }

    /// The action of the task's policy in state `obs` towards `goal` (in the task's goal
    /// space): its mode when `deterministic`, else a sample drawn from `rng`.
    ///
    /// # Errors
    /// [`Error::Config`] (keys `obs`, `goal`) for the wrong width or a non-finite value; the
    /// learner's error for a non-finite action.
    pub fn predict(
        &self,
        obs: &[f32],
        goal: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        let dim = self.spec.goal_space.dim();
        for (key, v, n, what) in [
            ("obs", obs, self.obs_dim, "observations have".to_string()),
            (
                "goal",
                goal,
                dim,
                format!("task `{}`'s goals have", self.spec.name),
            ),
        ] {
            if v.len() != n {
                return Err(Error::config(
                    key,
                    format!("{what} {n} values, got {}", v.len()),
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::config(
                    key,
                    format!("{key}[{i}] is {}, not a finite number", v[i]),
                ));
            }
        }
        Ok(self.learner.policy.act(obs, goal, deterministic, rng)?)
    }
}
