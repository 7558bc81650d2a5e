//! Acting: the rollout of a task chain (paper Algorithm 1, lines 4–16) and parallel rollouts,
//! on any [`Environment`] with any low-level [`Controller`].
//!
//! # A rollout
//! 1. The environment is reset with the rollout's episode seed; it draws one goal per task.
//! 2. The final task τ comes from the selector Π (or is given, in evaluation), the chain κ
//!    from the planner B.
//! 3. The active chain task `κ_m` gets a goal: the environment's goal for τ if `κ_m = τ`,
//!    otherwise `G_{κ_m→κ_{m+1}}`'s argmax (Eq. S10) at the current state, clamped into the
//!    environment's ranges ([`AgentConfig::goal_margin`](crate::AgentConfig::goal_margin)).
//! 4. Each step the active task's controller acts on `(s, g)` (its SAC learner, or another
//!    [`Controller`], e.g. a scripted one for diagnosis); reward `−‖s'_m − g‖` (Eq. S2's reward,
//!    Suppl. A.1) and success are those of the active task on the next state. Success is S2
//!    with the "reached, then held" rule of [`crate::task`]: steps within δ count only after
//!    the goal was out of reach in the task's segment (the state it became active in
//!    included), and `hold_steps` of them in a row are needed, so no task is solved in the
//!    first steps of its segment or because its goal already held when it became active. On
//!    success the next chain task becomes active (its goal proposed from the switching state);
//!    the rollout ends at the final task's success or after `T_T` steps. A subgoal is
//!    re-proposed every
//!    [`resample_goal_every`](crate::AgentConfig::resample_goal_every) steps.
//! 5. Every step is stored for the active task's learner as `(s, g, a, r, s', terminal,
//!    truncated)`: terminal at the task's success (its episode ends there), truncated at the
//!    time limit. The goal stored is the one the action was taken for, also for `s'`
//!    (**deviation from the original**, which stored the re-proposed goal as `g'` while `r` used
//!    the old one, `docs/original.md` §15 item 6: that mixes two goals in one Bellman target).

use crate::agent::Agent;
use crate::env::Environment;
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::{Rollout, RolloutParts};
use crate::task::SuccessTracker;
use crate::task_learner::TaskLearner;

/// What to run in one rollout.
#[derive(Clone, Debug, Default)]
pub struct RolloutSpec {
    /// Force the final task (evaluation, reachability); `None` = draw it from Π.
    pub final_task: Option<usize>,
    /// Replace the environment's goal of the final task (reachability).
    pub final_goal: Option<Vec<f32>>,
    /// Act with the policies' modes `tanh(μ)` instead of sampling (evaluation).
    pub deterministic: bool,
    /// Record frames ([`Environment::frame`]) on this schedule (`None`: none).
    pub frames: Option<FrameSchedule>,
}

/// When a rollout records frames: at steps `0, every, 2·every, …`, step `t` stamped
/// `start_ns + t ·` [`EnvSpec::step_ns`](crate::env::EnvSpec::step_ns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameSchedule {
    /// A frame every this many steps (0 is read as 1).
    pub every: usize,
    /// The log time of step 0, in nanoseconds.
    pub start_ns: u64,
}

/// One recorded frame of a rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame<F> {
    /// Its log time in nanoseconds.
    pub time_ns: u64,
    /// The environment's picture ([`Environment::frame`]).
    pub frame: F,
}

/// One rollout to run: the episode seed the environment is reset with, the rollout's random
/// stream and what to run.
#[derive(Clone, Debug)]
pub struct RolloutJob {
    /// The episode seed ([`Environment::reset`]).
    pub env_seed: u64,
    /// The stream Π, B, G and the controller draw from.
    pub rng: Rng,
    /// What to run.
    pub spec: RolloutSpec,
}

/// A rollout and the frames recorded of it ([`RolloutSpec::frames`]; none by default).
#[derive(Clone, Debug)]
pub struct Recorded<F = ()> {
    /// The rollout (its surprise mask is filled by [`Agent::learn`]).
    pub rollout: Rollout,
    /// Recorded frames (if requested), in step order.
    pub frames: Vec<Frame<F>>,
}

/// What a controller is asked at one step of a rollout.
pub struct ActRequest<'a, E: ?Sized> {
    /// The active chain task `κ_m` (index into the environment's tasks).
    pub task: usize,
    /// The observation `s_t`.
    pub obs: &'a [f32],
    /// The active task's (sub)goal.
    pub goal: &'a [f32],
    /// Take the mode of a stochastic policy instead of sampling.
    pub deterministic: bool,
    /// The environment, for controllers that read ground truth (a scripted one). Learned
    /// policies see only `obs` and `goal`.
    pub env: &'a E,
}

/// A low-level controller for every task: `a_t = π_{κ_m}(s_t, g)` (paper Fig. 2, component
/// \[7\]). The rollout asks it for each action and does not care whether the action comes from
/// a task's SAC learner (training, evaluation) or from a scripted controller (diagnosis: with
/// scripted low-level control, whatever fails in a chain is the chain machinery's fault — Π,
/// B, G, the switching rule — not the policies').
pub trait Controller<E: ?Sized>: Sync {
    /// The action for one step; randomness only from `rng`.
    ///
    /// # Errors
    /// Whatever the controller reports (a non-finite action names its learner).
    fn act(&self, request: &ActRequest<'_, E>, rng: &mut Rng) -> Result<Vec<f32>>;
}

/// The tasks' goal-conditioned SAC learners (one per task, in task order).
pub struct Learned<'a>(pub &'a [TaskLearner]);

impl<E: ?Sized> Controller<E> for Learned<'_> {
    fn act(&self, r: &ActRequest<'_, E>, rng: &mut Rng) -> Result<Vec<f32>> {
        let learner = self.0.get(r.task).ok_or_else(|| Error::Config {
            field: "task".into(),
            reason: format!("no learner for task {}", r.task),
        })?;
        learner.policy.act(r.obs, r.goal, r.deterministic, rng)
    }
}

/// A finished job of [`Agent::collect_with`]: its index and outcome.
type Finished<F> = (usize, Result<Recorded<F>>);

impl Agent {
    /// The goal of chain position `pos`: the environment's (or the spec's) for the final task,
    /// G's clamped proposal for a subtask.
    fn goal_for<E: Environment>(
        &self,
        env: &E,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        spec: &RolloutSpec,
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        if pos + 1 == chain.len() {
            let tau = chain[pos];
            return match &spec.final_goal {
                Some(g) => Ok(g.clone()),
                None => {
                    let g = env.goal(tau);
                    let dim = self.tasks[tau].goal_space.dim();
                    if g.len() != dim {
                        return Err(Error::Dimension {
                            what: format!(
                                "the environment's goal of task `{}`",
                                self.tasks[tau].name
                            ),
                            expected: dim,
                            got: g.len(),
                        });
                    }
                    Ok(g.to_vec())
                }
            };
        }
        self.goals
            .propose_within(chain, pos, obs, &self.bounds, rng)
    }

    /// Runs one rollout on `env` (see the module docs), acting with the agent's learners.
    ///
    /// # Errors
    /// [`Error::Config`] for a forced task out of range or a final goal of the wrong size; a
    /// learner's error if a policy produces a non-finite action; [`Error::Environment`].
    pub fn rollout<E: Environment>(
        &self,
        env: &mut E,
        env_seed: u64,
        spec: &RolloutSpec,
        rng: &mut Rng,
    ) -> Result<Recorded<E::Frame>> {
        self.rollout_with(&Learned(&self.learners), env, env_seed, spec, rng)
    }

    /// Runs one rollout on `env` with the agent's Π, B and G and any low-level
    /// [`Controller`].
    ///
    /// # Errors
    /// As [`Agent::rollout`], and the controller's errors.
    pub fn rollout_with<E: Environment>(
        &self,
        controller: &dyn Controller<E>,
        env: &mut E,
        env_seed: u64,
        spec: &RolloutSpec,
        rng: &mut Rng,
    ) -> Result<Recorded<E::Frame>> {
        let k = self.tasks.len();
        let n = self.obs_dim;
        let t_max = self.max_steps;
        if env.spec().obs_dim() != n || env.spec().tasks.len() != k {
            return Err(Error::Config {
                field: "env".into(),
                reason: format!(
                    "an environment of {} coordinates and {} tasks for an agent built for {n} \
                     and {k}",
                    env.spec().obs_dim(),
                    env.spec().tasks.len()
                ),
            });
        }
        if let Some(t) = spec.final_task
            && t >= k
        {
            return Err(Error::Config {
                field: "final_task".into(),
                reason: format!("task {t} out of range (0..{k})"),
            });
        }
        let tau = match spec.final_task {
            Some(t) => t,
            None => self.selector.select(rng),
        };
        if let Some(g) = &spec.final_goal
            && g.len() != self.tasks[tau].goal_space.dim()
        {
            return Err(Error::Config {
                field: "final_goal".into(),
                reason: format!(
                    "{} values for task `{}` with a {}-d goal",
                    g.len(),
                    self.tasks[tau].name,
                    self.tasks[tau].goal_space.dim()
                ),
            });
        }
        let chain = self.planner.plan(tau, rng);
        let mut observations = Vec::with_capacity((t_max + 1) * n);
        // What the environment returns must have the width the agent was built for.
        let width = |what: &str, obs: &[f32]| {
            if obs.len() == n {
                Ok(())
            } else {
                Err(Error::Dimension {
                    what: format!("observation from the environment's {what}"),
                    expected: n,
                    got: obs.len(),
                })
            }
        };
        let first = env.reset(env_seed)?;
        width("reset", first)?;
        observations.extend_from_slice(first);
        let solvable = (0..k).map(|i| env.task_solvable(i)).collect();
        let mut actions = Vec::with_capacity(t_max * self.action_dim);
        let mut active = Vec::with_capacity(t_max);
        let mut goals = Vec::with_capacity(t_max * self.tasks[tau].goal_space.dim());
        let mut rewards = Vec::with_capacity(t_max);
        let mut solved_at = vec![None; chain.len()];
        let mut frames = Vec::new();
        let frame_ns = env.spec().step_ns();
        let record = |env: &E, t: usize, frames: &mut Vec<Frame<E::Frame>>| {
            if let Some(s) = spec.frames
                && t.is_multiple_of(s.every.max(1))
            {
                let time_ns = s.start_ns + t as u64 * frame_ns;
                frames.push(Frame {
                    time_ns,
                    frame: env.frame(time_ns),
                });
            }
        };
        record(env, 0, &mut frames);
        let mut pos = 0;
        let mut goal = self.goal_for(env, &chain, pos, &observations[..n], spec, rng)?;
        let mut tracker = SuccessTracker::begin(&self.tasks[chain[0]], &observations[..n], &goal);
        for t in 0..t_max {
            let c = chain[pos];
            let obs = &observations[t * n..(t + 1) * n];
            let a = controller.act(
                &ActRequest {
                    task: c,
                    obs,
                    goal: &goal,
                    deterministic: spec.deterministic,
                    env,
                },
                rng,
            )?;
            let next = env.step(&a)?;
            width("step", next)?;
            observations.extend_from_slice(next);
            let next = &observations[(t + 1) * n..(t + 2) * n];
            let task = &self.tasks[c];
            let reward = task.reward(next, &goal);
            let success = tracker.update(task, next, &goal);
            actions.extend_from_slice(&a);
            active.push(c);
            goals.extend_from_slice(&goal);
            rewards.push(reward);
            record(env, t + 1, &mut frames);
            if success {
                solved_at[pos] = Some(t);
                if pos + 1 == chain.len() {
                    break;
                }
                pos += 1;
                goal = self.goal_for(env, &chain, pos, next, spec, rng)?;
                tracker = SuccessTracker::begin(&self.tasks[chain[pos]], next, &goal);
            } else if self.config.resample_goal_every > 0
                && (t + 1) % self.config.resample_goal_every == 0
                && pos + 1 < chain.len()
            {
                goal = self.goal_for(env, &chain, pos, next, spec, rng)?;
            }
        }
        let rollout = Rollout::new(RolloutParts {
            obs_dim: n,
            action_dim: self.action_dim,
            goal_dims: self.tasks.iter().map(|t| t.goal_space.dim()).collect(),
            observations,
            actions,
            active,
            chain,
            solved_at,
            max_steps: t_max,
            goals,
            rewards,
            env_seed,
            solvable,
        })?;
        Ok(Recorded { rollout, frames })
    }

    /// Runs one rollout per job on up to `threads` threads, acting with the learners, and
    /// returns the episodes in job order; see [`Agent::collect_with`].
    ///
    /// # Errors
    /// As [`Agent::collect_with`].
    pub fn collect<E: Environment>(
        &self,
        envs: &mut [E],
        jobs: Vec<RolloutJob>,
        threads: usize,
    ) -> Result<Vec<Recorded<E::Frame>>> {
        self.collect_with(&Learned(&self.learners), envs, jobs, threads)
    }

    /// Runs job `j` on `envs[j]` with `controller`, on up to `threads` threads, and returns
    /// the episodes in job order. Job `j` runs on thread `j mod threads`; since every job has
    /// its own environment and stream, the result does not depend on `threads`.
    ///
    /// # Errors
    /// [`Error::Config`] for fewer environments than jobs; the first failing job's error (in
    /// job order).
    pub fn collect_with<E: Environment>(
        &self,
        controller: &dyn Controller<E>,
        envs: &mut [E],
        jobs: Vec<RolloutJob>,
        threads: usize,
    ) -> Result<Vec<Recorded<E::Frame>>> {
        if envs.len() < jobs.len() {
            return Err(Error::Config {
                field: "envs".into(),
                reason: format!("{} environments for {} rollouts", envs.len(), jobs.len()),
            });
        }
        let threads = threads.clamp(1, jobs.len().max(1));
        let mut slots: Vec<Option<Result<Recorded<E::Frame>>>> =
            (0..jobs.len()).map(|_| None).collect();
        let mut work: Vec<Vec<(usize, &mut E, RolloutJob)>> =
            (0..threads).map(|_| Vec::new()).collect();
        for (j, (env, job)) in envs.iter_mut().zip(jobs).enumerate() {
            work[j % threads].push((j, env, job));
        }
        let run = |env: &mut E, mut job: RolloutJob| {
            self.rollout_with(controller, env, job.env_seed, &job.spec, &mut job.rng)
        };
        if threads == 1 {
            for (j, env, job) in work.pop().unwrap_or_default() {
                slots[j] = Some(run(env, job));
            }
        } else {
            let run = &run;
            let results: Vec<Vec<Finished<E::Frame>>> = std::thread::scope(|s| {
                let handles: Vec<_> = work
                    .into_iter()
                    .map(|batch| {
                        s.spawn(move || {
                            batch
                                .into_iter()
                                .map(|(j, env, job)| (j, run(env, job)))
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
}
