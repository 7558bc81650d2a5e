//! What one rollout hands to the CWYC components (history, forward model, selector, planner,
//! goal proposal): the data of Algorithm 1, line 18 ("store episode in history buffer").
//!
//! The training loop fills a [`Rollout`] while acting and, after the forward model has scored
//! it (surprise is computed *before* the model trains on the rollout), attaches a
//! [`Surprise`] mask. Every component reads the same `Rollout` in its `observe`.
//!
//! # Conventions
//! - Step `t` is the transition `o_t, a_t → o_{t+1}`; a rollout of `T` steps holds `T + 1`
//!   observations and `T` actions.
//! - `active[t]` is the task whose policy chose `a_t`.
//! - `solved_at[m] = Some(t)` means chain task `κ_m` reached its (sub)goal *in* transition `t`
//!   (so `o_{t+1}` is the state in which it succeeded, the "switching state" of Eq. S9), and
//!   `κ_{m+1}` is active from step `t + 1` on.
//! - `surprise[t][k]` refers to transition `t` (the prediction error of `o_{t+1}`).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Per-step, per-task surprise flags `surprise_k(t) ∈ {0, 1}` (Eq. S14), row-major `T × K`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Surprise {
    n_tasks: usize,
    flags: Vec<bool>,
}

impl Surprise {
    /// An all-false mask for `steps` transitions and `n_tasks` tasks (the no-surprise
    /// ablation, and the value before the forward model has scored a rollout).
    pub fn none(steps: usize, n_tasks: usize) -> Self {
        Self {
            n_tasks,
            flags: vec![false; steps * n_tasks],
        }
    }

    /// A mask from row-major flags (`steps × n_tasks`).
    ///
    /// # Errors
    /// [`Error::Dimension`] if `flags.len()` is not a multiple of `n_tasks`.
    pub fn from_flags(flags: Vec<bool>, n_tasks: usize) -> Result<Self> {
        if n_tasks == 0 || !flags.len().is_multiple_of(n_tasks) {
            return Err(Error::Dimension {
                what: "surprise flags (multiple of the task count)".into(),
                expected: n_tasks,
                got: flags.len(),
            });
        }
        Ok(Self { n_tasks, flags })
    }

    /// Number of transitions covered.
    pub fn steps(&self) -> usize {
        self.flags.len().checked_div(self.n_tasks).unwrap_or(0)
    }

    /// Number of tasks.
    pub fn n_tasks(&self) -> usize {
        self.n_tasks
    }

    /// `surprise_task(t)`.
    ///
    /// # Panics
    /// If `t` or `task` is out of range.
    pub fn get(&self, t: usize, task: usize) -> bool {
        assert!(task < self.n_tasks, "task {task} out of range");
        self.flags[t * self.n_tasks + task]
    }

    /// Sets `surprise_task(t)`.
    ///
    /// # Panics
    /// If `t` or `task` is out of range.
    pub fn set(&mut self, t: usize, task: usize, value: bool) {
        assert!(task < self.n_tasks, "task {task} out of range");
        self.flags[t * self.n_tasks + task] = value;
    }

    /// `max_t surprise_task(t)` over the whole rollout (the term of Eq. S4).
    pub fn any(&self, task: usize) -> bool {
        (0..self.steps()).any(|t| self.get(t, task))
    }

    /// `max_t surprise_k(t)` for every task `k` (the selector's input, Eq. S4).
    pub fn any_per_task(&self) -> Vec<bool> {
        (0..self.n_tasks).map(|k| self.any(k)).collect()
    }

    /// `max_t surprise_task(t)` over the steps `t` in `steps`.
    pub fn any_in(&self, task: usize, steps: std::ops::Range<usize>) -> bool {
        steps.into_iter().any(|t| self.get(t, task))
    }

    /// Number of surprising steps of `task`.
    pub fn count(&self, task: usize) -> usize {
        (0..self.steps()).filter(|&t| self.get(t, task)).count()
    }
}

/// One rollout of a task chain, as the training loop records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    /// Observation width `n`.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// `o_0 … o_T`, row-major `(T + 1) × obs_dim`.
    pub observations: Vec<f32>,
    /// `a_0 … a_{T-1}`, row-major `T × action_dim`.
    pub actions: Vec<f32>,
    /// The active task (index into the task list) at each step, length `T`.
    pub active: Vec<usize>,
    /// The task chain κ (task indices); the last entry is the final task.
    pub chain: Vec<usize>,
    /// For each chain position, the step in which that task succeeded (see the module docs).
    pub solved_at: Vec<Option<usize>>,
    /// Whether the final task succeeded.
    pub final_success: bool,
    /// The maximal rollout length `T_T` (1600 in the paper); a failed task "took" `T_T`.
    pub max_steps: usize,
    /// Surprise per step and task, from [the forward model].
    pub surprise: Surprise,
}

impl Rollout {
    /// A rollout in which one task, `task`, was active at every step and never solved, with no
    /// surprise yet: `observations` holds `T + 1` rows of `obs_dim`, `actions` `T` rows of
    /// `action_dim`, and `T_T = max_steps`.
    pub fn unsolved_single_task(
        obs_dim: usize,
        action_dim: usize,
        observations: Vec<f32>,
        actions: Vec<f32>,
        task: usize,
        n_tasks: usize,
        max_steps: usize,
    ) -> Self {
        let steps = actions.len().checked_div(action_dim).unwrap_or(0);
        Self {
            obs_dim,
            action_dim,
            observations,
            actions,
            active: vec![task; steps],
            chain: vec![task],
            solved_at: vec![None],
            final_success: false,
            max_steps,
            surprise: Surprise::none(steps, n_tasks),
        }
    }

    /// Number of transitions `T`.
    pub fn len(&self) -> usize {
        self.active.len()
    }

    /// Whether the rollout has no transition.
    pub fn is_empty(&self) -> bool {
        self.active.is_empty()
    }

    /// Observation `o_t` (`t ≤ T`).
    ///
    /// # Panics
    /// If `t > T`.
    pub fn obs(&self, t: usize) -> &[f32] {
        &self.observations[t * self.obs_dim..(t + 1) * self.obs_dim]
    }

    /// Action `a_t` (`t < T`).
    ///
    /// # Panics
    /// If `t ≥ T`.
    pub fn action(&self, t: usize) -> &[f32] {
        &self.actions[t * self.action_dim..(t + 1) * self.action_dim]
    }

    /// The final task (last entry of κ).
    ///
    /// # Panics
    /// If the chain is empty ([`Rollout::validate`] rejects that).
    pub fn final_task(&self) -> usize {
        self.chain[self.chain.len() - 1]
    }

    /// The steps during which chain position `m` was active, `start..end` (empty if the
    /// chain never got there).
    pub fn segment(&self, m: usize) -> std::ops::Range<usize> {
        let mut start = 0;
        for k in 0..m {
            match self.solved_at.get(k).copied().flatten() {
                Some(t) => start = t + 1,
                None => return 0..0,
            }
        }
        let end = match self.solved_at.get(m).copied().flatten() {
            Some(t) => t + 1,
            None => self.len(),
        };
        start.min(self.len())..end.min(self.len())
    }

    /// The subtasks attempted in this rollout, in chain order, with whether each succeeded
    /// (handed over): every chain position before the final task whose segment was entered
    /// and had at least one step.
    pub fn subtask_attempts(&self) -> Vec<(usize, bool)> {
        let last = self.chain.len().saturating_sub(1);
        (0..last)
            .filter(|&m| !self.segment(m).is_empty())
            .map(|m| {
                (
                    self.chain[m],
                    self.solved_at.get(m).copied().flatten().is_some(),
                )
            })
            .collect()
    }

    /// Checks all lengths and the consistency of chain, active tasks and solve steps.
    ///
    /// # Errors
    /// [`Error::Dimension`] or [`Error::Config`] naming the inconsistent field, and
    /// [`Error::NonFinite`] for a non-finite observation or action.
    pub fn validate(&self, n_tasks: usize) -> Result<()> {
        let t = self.len();
        let dim = |what: &str, expected: usize, got: usize| -> Result<()> {
            if expected == got {
                Ok(())
            } else {
                Err(Error::Dimension {
                    what: format!("rollout.{what}"),
                    expected,
                    got,
                })
            }
        };
        let bad = |field: &str, reason: String| Error::Config {
            field: format!("rollout.{field}"),
            reason,
        };
        dim(
            "observations",
            (t + 1) * self.obs_dim,
            self.observations.len(),
        )?;
        dim("actions", t * self.action_dim, self.actions.len())?;
        dim("solved_at", self.chain.len(), self.solved_at.len())?;
        dim("surprise.steps", t, self.surprise.steps())?;
        dim("surprise.n_tasks", n_tasks, self.surprise.n_tasks())?;
        if self.chain.is_empty() {
            return Err(bad("chain", "must hold at least the final task".into()));
        }
        if let Some(&k) = self
            .chain
            .iter()
            .chain(&self.active)
            .find(|&&k| k >= n_tasks)
        {
            return Err(bad("chain", format!("task {k} of {n_tasks}")));
        }
        if t > self.max_steps {
            return Err(bad(
                "max_steps",
                format!("{t} steps exceed T_T = {}", self.max_steps),
            ));
        }
        if self
            .observations
            .iter()
            .chain(&self.actions)
            .any(|x| !x.is_finite())
        {
            return Err(Error::NonFinite {
                what: "rollout observations or actions".into(),
            });
        }
        let mut last: Option<usize> = None;
        let mut failed = false;
        for (m, s) in self.solved_at.iter().enumerate() {
            match (*s, failed) {
                (Some(_), true) => {
                    return Err(bad(
                        "solved_at",
                        format!("chain position {m} solved after an unsolved one"),
                    ));
                }
                (Some(step), false) => {
                    if step >= t || last.is_some_and(|l| step <= l) {
                        return Err(bad("solved_at", format!("step {step} out of order")));
                    }
                    last = Some(step);
                }
                (None, _) => failed = true,
            }
        }
        if self.final_success != self.solved_at.last().is_some_and(|s| s.is_some()) {
            return Err(bad(
                "final_success",
                "must equal whether the last chain task was solved".into(),
            ));
        }
        for m in 0..self.chain.len() {
            if let Some(step) = self.segment(m).find(|&s| self.active[s] != self.chain[m]) {
                return Err(bad(
                    "active",
                    format!("step {step} should belong to chain task {}", self.chain[m]),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A rollout of `t` steps of a 2-d observation walking along x; chain and solve steps given.
    pub(crate) fn walk(t: usize, chain: Vec<usize>, solved_at: Vec<Option<usize>>) -> Rollout {
        let mut r = Rollout {
            obs_dim: 2,
            action_dim: 1,
            observations: (0..=t).flat_map(|i| [i as f32, 0.0]).collect(),
            actions: vec![1.0; t],
            active: vec![0; t],
            final_success: solved_at.last().is_some_and(|s| s.is_some()),
            chain,
            solved_at,
            max_steps: 100,
            surprise: Surprise::none(t, 3),
        };
        for m in 0..r.chain.len() {
            for s in r.segment(m) {
                r.active[s] = r.chain[m];
            }
        }
        r
    }

    #[test]
    fn segments_follow_solve_steps() {
        let r = walk(10, vec![0, 1, 2], vec![Some(2), Some(5), None]);
        assert_eq!(r.segment(0), 0..3);
        assert_eq!(r.segment(1), 3..6);
        assert_eq!(r.segment(2), 6..10);
        r.validate(3).unwrap();
        let r = walk(10, vec![0, 1], vec![None, None]);
        assert_eq!(r.segment(1), 0..0);
        r.validate(3).unwrap();
    }

    #[test]
    fn inconsistent_rollouts_are_rejected() {
        let mut r = walk(10, vec![0, 1], vec![Some(2), Some(7)]);
        r.validate(3).unwrap();
        r.final_success = false;
        assert!(
            r.validate(3)
                .unwrap_err()
                .to_string()
                .contains("final_success")
        );
        let mut r = walk(10, vec![0, 1], vec![Some(2), Some(7)]);
        r.active[4] = 2;
        assert!(r.validate(3).unwrap_err().to_string().contains("active"));
        let mut r = walk(10, vec![0, 1], vec![Some(2), Some(7)]);
        r.observations[3] = f32::NAN;
        assert!(matches!(r.validate(3), Err(Error::NonFinite { .. })));
        let r = walk(10, vec![0, 1], vec![None, Some(7)]);
        assert!(r.validate(3).is_err());
    }

    #[test]
    fn surprise_mask_queries() {
        let mut s = Surprise::none(5, 2);
        s.set(3, 1, true);
        assert!(s.any(1) && !s.any(0));
        assert_eq!(s.any_per_task(), vec![false, true]);
        assert!(s.any_in(1, 2..4) && !s.any_in(1, 0..3));
        assert_eq!(s.count(1), 1);
        assert!(Surprise::from_flags(vec![true; 5], 2).is_err());
    }
}
