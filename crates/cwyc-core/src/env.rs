//! The environment seam: what the CWYC agent needs from a world (paper Sec. 3.1, Suppl. A.1).
//!
//! The agent of [`crate::agent`] trains on any [`Environment`]: a reward-free world that turns
//! an action vector into an observation vector with a name for every coordinate, and that
//! draws one goal per task at reset. The world also says which tasks exist ([`EnvSpec::tasks`]:
//! goal spaces over its coordinates with their precision δ), how long a rollout may be (`T_T`)
//! and where goals may lie. Reward and success are not the world's business: they live in
//! [`crate::task`], computed from observations.
//!
//! The tool-use arena (crate `cwyc-env`) is one implementation; core's tests hold a second, a
//! point-mass world with one pushable object, that trains through the same loop.

use crate::error::{Error, Result};
use crate::task::TaskSpec;

/// The fixed facts of an environment: its observation layout, tasks, action width, time
/// limit and coordinate ranges. Checked once, when an agent is built for it
/// ([`EnvSpec::validate`]).
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    /// A name for every observation coordinate, in order (e.g. `agent.x`).
    pub coordinates: Vec<String>,
    /// Per coordinate, the range `[lo, hi]` its values (and so the goals over it) lie in;
    /// `±∞` for an unbounded one. Subgoals are clamped into the bounded ranges, shrunk by the
    /// agent's `goal_margin`.
    pub bounds: Vec<[f32; 2]>,
    /// The tasks (Suppl. A.1): goal spaces over the coordinates, in index order. The
    /// environment draws one goal per task at reset ([`Environment::goal`]).
    pub tasks: Vec<TaskSpec>,
    /// Width of the action vector.
    pub action_dim: usize,
    /// The maximal rollout length `T_T` (the environment itself never ends an episode).
    pub episode_len: usize,
    /// Simulated seconds per step (log times advance by it).
    pub step_seconds: f32,
}

impl EnvSpec {
    /// Width of the observation vector.
    pub fn obs_dim(&self) -> usize {
        self.coordinates.len()
    }

    /// Checks that the facts fit together.
    ///
    /// # Errors
    /// [`Error::Config`] (field `env.*`) for no coordinates or tasks, bounds of the wrong
    /// length or with `lo > hi` or a NaN, a task that does not fit the observation (see
    /// [`TaskSpec::validate`]), two tasks of one name, an action width or time limit of 0, or
    /// a step duration that is not a positive number.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| Error::Config {
            field: format!("env.{field}"),
            reason,
        };
        let n = self.obs_dim();
        if n == 0 {
            return Err(bad(
                "coordinates",
                "an observation needs coordinates".into(),
            ));
        }
        if self.bounds.len() != n {
            return Err(bad(
                "bounds",
                format!("{} ranges for {n} coordinates", self.bounds.len()),
            ));
        }
        if let Some((i, [lo, hi])) = self
            .bounds
            .iter()
            .enumerate()
            .find(|(_, [lo, hi])| lo.is_nan() || hi.is_nan() || lo > hi)
        {
            return Err(bad(
                "bounds",
                format!(
                    "coordinate `{}`: [{lo}, {hi}] is no range",
                    self.coordinates[i]
                ),
            ));
        }
        if self.tasks.is_empty() {
            return Err(bad(
                "tasks",
                "an environment needs at least one task".into(),
            ));
        }
        for (i, t) in self.tasks.iter().enumerate() {
            t.validate(n)?;
            if t.goal_space.dim() == 0 {
                return Err(bad(
                    "tasks",
                    format!("task `{}` has no goal coordinates", t.name),
                ));
            }
            if self.tasks[..i].iter().any(|u| u.name == t.name) {
                return Err(bad("tasks", format!("two tasks are called `{}`", t.name)));
            }
        }
        if self.action_dim == 0 {
            return Err(bad("action_dim", "must be at least 1".into()));
        }
        if self.episode_len == 0 {
            return Err(bad("episode_len", "must be at least 1".into()));
        }
        if !(self.step_seconds.is_finite() && self.step_seconds > 0.0) {
            return Err(bad(
                "step_seconds",
                format!("must be a positive number, got {}", self.step_seconds),
            ));
        }
        Ok(())
    }

    /// Nanoseconds of simulated time per step ([`step_ns`]).
    pub fn step_ns(&self) -> u64 {
        step_ns(self.step_seconds)
    }
}

/// Nanoseconds of simulated time per step of `seconds`: rounded to whole microseconds first,
/// so that `0.05` (not exact in `f32`) gives 50 000 000 ns, not 50 000 001.
pub fn step_ns(seconds: f32) -> u64 {
    (f64::from(seconds) * 1e6).round() as u64 * 1000
}

/// A world the CWYC agent can learn to control.
///
/// Contract: an episode depends only on the seed given to [`reset`](Self::reset) and the
/// actions since; [`step`](Self::step) checks the action before changing anything (a rejected
/// action leaves the world as it was); observations have [`EnvSpec::obs_dim`] values. Errors
/// of the world reach the agent's caller as [`Error::Environment`].
pub trait Environment: Send {
    /// A recorded picture of the world at one step, for replay logs (the arena's is a Foxglove
    /// scene); `()` for a world that draws nothing.
    type Frame: Send;

    /// The fixed facts: layout, tasks, action width, `T_T`, ranges.
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode from `seed`: a fresh start state and one goal per task. Returns the
    /// first observation.
    ///
    /// # Errors
    /// Whatever the world reports, as [`Error::Environment`].
    fn reset(&mut self, seed: u64) -> Result<&[f32]>;

    /// Applies `action` for one step and returns the next observation.
    ///
    /// # Errors
    /// A malformed action (wrong width, non-finite) or a failure of the world, as
    /// [`Error::Environment`]; nothing has changed then.
    fn step(&mut self, action: &[f32]) -> Result<&[f32]>;

    /// The goal of `task` drawn at the last reset (its goal space's width).
    fn goal(&self, task: usize) -> &[f32];

    /// Ground truth for diagnostics, never shown to the agent: whether `task` can be solved in
    /// this episode at all (the arena's unresponsive 50 % object cannot). `true` by default.
    fn task_solvable(&self, task: usize) -> bool {
        let _ = task;
        true
    }

    /// The world now as a frame stamped `log_time_ns`, for rollouts that record frames.
    fn frame(&self, log_time_ns: u64) -> Self::Frame;
}

impl Error {
    /// An [`Error::Environment`] from a world's own error.
    pub fn environment(source: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Environment(Box::new(source))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn log_time_per_step_is_the_step_in_whole_microseconds() {
        assert_eq!(super::step_ns(0.05), 50_000_000);
        assert_eq!(super::step_ns(0.01), 10_000_000);
        assert_eq!(super::step_ns(1.0 / 3.0), 333_333_000);
    }
}
