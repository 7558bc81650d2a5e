//! What one rollout hands to the CWYC components (history, forward model, selector, planner,
//! goal proposal) and to the learners: the data of Algorithm 1, line 18 ("store episode in
//! history buffer").
//!
//! The training loop fills a [`RolloutParts`] while acting, checks it once into a [`Rollout`]
//! and, after the forward model has scored it (surprise is computed *before* the model trains
//! on the rollout), attaches a [`Surprise`] mask. Every component reads the same `Rollout` in
//! its `observe`, and the learners' replay buffers are filled from it.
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

/// [`Error::Dimension`] naming `what` unless `expected == got`.
fn same(what: impl FnOnce() -> String, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Dimension {
            what: what(),
            expected,
            got,
        })
    }
}

/// Everything one rollout produced, before [`Rollout::new`] checks it. The fields are those of
/// [`Rollout`] (see its accessors).
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutParts {
    /// Observation width `n`.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// The goal width of every task, in task order; its length is the task count `K`.
    pub goal_dims: Vec<usize>,
    /// `o_0 … o_T`, row-major `(T + 1) × obs_dim`.
    pub observations: Vec<f32>,
    /// `a_0 … a_{T-1}`, row-major `T × action_dim`.
    pub actions: Vec<f32>,
    /// The active task at each step, length `T`.
    pub active: Vec<usize>,
    /// The task chain κ; the last entry is the final task.
    pub chain: Vec<usize>,
    /// For each chain position, the step in which that task succeeded (module docs).
    pub solved_at: Vec<Option<usize>>,
    /// The maximal rollout length `T_T` (1600 in the paper); a failed task "took" `T_T`.
    pub max_steps: usize,
    /// The goal in force at each step, concatenated (step `t` has the active task's width).
    pub goals: Vec<f32>,
    /// The active task's reward at each step (Suppl. A.1: `−‖s'_m − g‖`), length `T`.
    pub rewards: Vec<f32>,
    /// The episode seed the environment was reset with.
    pub env_seed: u64,
    /// Per task, whether it could be solved in this episode at all (ground truth for
    /// diagnostics, never shown to the agent), length `K`.
    pub solvable: Vec<bool>,
}

impl RolloutParts {
    /// The parts of an episode in which `task` alone was active, with the goal `goal`, for all
    /// `T = rewards.len()` steps, and never solved, so `T` is its time limit `T_T` (a diagnostic
    /// episode played to the end). The widths follow from the lengths; every task is solvable
    /// and the episode seed is 0 unless the caller sets them.
    pub fn unsolved(
        task: usize,
        goal: &[f32],
        goal_dims: Vec<usize>,
        observations: Vec<f32>,
        actions: Vec<f32>,
        rewards: Vec<f32>,
    ) -> Self {
        let t = rewards.len();
        Self {
            obs_dim: observations.len() / (t + 1),
            action_dim: actions.len().checked_div(t).unwrap_or(0),
            solvable: vec![true; goal_dims.len()],
            goal_dims,
            observations,
            actions,
            active: vec![task; t],
            chain: vec![task],
            solved_at: vec![None],
            max_steps: t,
            goals: goal.repeat(t),
            rewards,
            env_seed: 0,
        }
    }
}

/// One rollout of a task chain (Algorithm 1, lines 4–16): what every CWYC component reads in
/// its `observe` and what the learners' replay buffers are filled from. Built only by
/// [`Rollout::new`], which checks it, so a `Rollout` is consistent by construction and the
/// components check only that it fits them ([`Rollout::check_tasks`],
/// [`Rollout::check_obs_dim`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    parts: RolloutParts,
    /// Where step `t`'s goal starts in `goals`.
    goal_at: Vec<usize>,
    surprise: Surprise,
}

impl Rollout {
    /// Checks `parts` and builds the rollout, with no surprise yet ([`Rollout::set_surprise`]).
    ///
    /// # Errors
    /// [`Error::Dimension`] or [`Error::Config`] naming the inconsistent field (lengths, task
    /// indices, solve steps out of order or after an unsolved task, steps after the final
    /// task's success, active tasks against the chain's segments, more steps than `T_T`), and [`Error::NonFinite`] for a non-finite
    /// observation, action, goal or reward.
    pub fn new(parts: RolloutParts) -> Result<Self> {
        let p = &parts;
        let t = p.active.len();
        let k = p.goal_dims.len();
        let dim = |what: &str, expected, got| same(|| format!("rollout.{what}"), expected, got);
        let bad = |field: &str, reason: String| Error::Config {
            field: format!("rollout.{field}"),
            reason,
        };
        if k == 0 {
            return Err(bad("goal_dims", "must name at least one task".into()));
        }
        dim("observations", (t + 1) * p.obs_dim, p.observations.len())?;
        dim("actions", t * p.action_dim, p.actions.len())?;
        dim("solved_at", p.chain.len(), p.solved_at.len())?;
        dim("rewards", t, p.rewards.len())?;
        dim("solvable", k, p.solvable.len())?;
        if p.chain.is_empty() {
            return Err(bad("chain", "must hold at least the final task".into()));
        }
        if let Some(&task) = p.chain.iter().chain(&p.active).find(|&&c| c >= k) {
            return Err(bad("chain", format!("task {task} of {k}")));
        }
        if t > p.max_steps {
            return Err(bad(
                "max_steps",
                format!("{t} steps exceed T_T = {}", p.max_steps),
            ));
        }
        let mut goal_at = Vec::with_capacity(t);
        let mut off = 0;
        for &c in &p.active {
            goal_at.push(off);
            off += p.goal_dims[c];
        }
        dim(
            "goals (the active task's goal at every step)",
            off,
            p.goals.len(),
        )?;
        if p.observations
            .iter()
            .chain(&p.actions)
            .chain(&p.goals)
            .chain(&p.rewards)
            .any(|x| !x.is_finite())
        {
            return Err(Error::NonFinite {
                what: "rollout observations, actions, goals or rewards".into(),
            });
        }
        let mut last: Option<usize> = None;
        let mut failed = false;
        for (m, s) in p.solved_at.iter().enumerate() {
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
        if let Some(Some(end)) = p.solved_at.last()
            && end + 1 != t
        {
            return Err(bad(
                "solved_at",
                format!("the final task succeeded in step {end}, but the rollout has {t} steps"),
            ));
        }
        let rollout = Self {
            surprise: Surprise::none(t, k),
            goal_at,
            parts,
        };
        for m in 0..rollout.parts.chain.len() {
            let task = rollout.parts.chain[m];
            if let Some(step) = rollout
                .segment(m)
                .find(|&s| rollout.parts.active[s] != task)
            {
                return Err(bad(
                    "active",
                    format!("step {step} should belong to chain task {task}"),
                ));
            }
        }
        Ok(rollout)
    }

    /// Checks that the rollout has the `n_tasks` tasks of the component `who` (constant time:
    /// the rollout itself was checked when it was built).
    ///
    /// # Errors
    /// [`Error::Dimension`] naming `who` for another task count.
    pub fn check_tasks(&self, who: &str, n_tasks: usize) -> Result<()> {
        same(
            || format!("{who}: rollout task count"),
            n_tasks,
            self.n_tasks(),
        )
    }

    /// Checks that the rollout's observations have the `obs_dim` coordinates of the component
    /// `who`.
    ///
    /// # Errors
    /// [`Error::Dimension`] naming `who` for another width.
    pub fn check_obs_dim(&self, who: &str, obs_dim: usize) -> Result<()> {
        same(
            || format!("{who}: rollout observation width"),
            obs_dim,
            self.parts.obs_dim,
        )
    }

    /// Attaches the forward model's surprise mask (Eq. S14).
    ///
    /// # Errors
    /// [`Error::Dimension`] if the mask does not cover `T` steps of `K` tasks.
    pub fn set_surprise(&mut self, surprise: Surprise) -> Result<()> {
        same(
            || "rollout surprise steps".into(),
            self.len(),
            surprise.steps(),
        )?;
        same(
            || "rollout surprise tasks".into(),
            self.n_tasks(),
            surprise.n_tasks(),
        )?;
        self.surprise = surprise;
        Ok(())
    }

    /// The parts it was built from (e.g. to change one and build again).
    pub fn into_parts(self) -> RolloutParts {
        self.parts
    }

    /// The parts it was built from.
    pub fn parts(&self) -> &RolloutParts {
        &self.parts
    }

    /// Number of transitions `T`.
    pub fn len(&self) -> usize {
        self.parts.active.len()
    }

    /// Whether the rollout has no transition.
    pub fn is_empty(&self) -> bool {
        self.parts.active.is_empty()
    }

    /// Observation width `n`.
    pub fn obs_dim(&self) -> usize {
        self.parts.obs_dim
    }

    /// Action width.
    pub fn action_dim(&self) -> usize {
        self.parts.action_dim
    }

    /// Number of tasks `K`.
    pub fn n_tasks(&self) -> usize {
        self.parts.goal_dims.len()
    }

    /// `o_0 … o_T`, row-major.
    pub fn observations(&self) -> &[f32] {
        &self.parts.observations
    }

    /// `a_0 … a_{T-1}`, row-major.
    pub fn actions(&self) -> &[f32] {
        &self.parts.actions
    }

    /// Observation `o_t` (`t ≤ T`).
    ///
    /// # Panics
    /// If `t > T`.
    pub fn obs(&self, t: usize) -> &[f32] {
        let n = self.parts.obs_dim;
        &self.parts.observations[t * n..(t + 1) * n]
    }

    /// Action `a_t` (`t < T`).
    ///
    /// # Panics
    /// If `t ≥ T`.
    pub fn action(&self, t: usize) -> &[f32] {
        let a = self.parts.action_dim;
        &self.parts.actions[t * a..(t + 1) * a]
    }

    /// The active task at each step.
    pub fn active(&self) -> &[usize] {
        &self.parts.active
    }

    /// The task chain κ; the last entry is the final task.
    pub fn chain(&self) -> &[usize] {
        &self.parts.chain
    }

    /// For each chain position, the step in which that task succeeded.
    pub fn solved_at(&self) -> &[Option<usize>] {
        &self.parts.solved_at
    }

    /// Whether the final task succeeded.
    pub fn final_success(&self) -> bool {
        self.parts.solved_at.last().is_some_and(|s| s.is_some())
    }

    /// The final task (last entry of κ, which is never empty).
    pub fn final_task(&self) -> usize {
        self.parts.chain[self.parts.chain.len() - 1]
    }

    /// The maximal rollout length `T_T`.
    pub fn max_steps(&self) -> usize {
        self.parts.max_steps
    }

    /// The goal in force at step `t` (`t < T`), in the active task's goal space.
    ///
    /// # Panics
    /// If `t ≥ T`.
    pub fn goal(&self, t: usize) -> &[f32] {
        let start = self.goal_at[t];
        &self.parts.goals[start..start + self.parts.goal_dims[self.parts.active[t]]]
    }

    /// The active task's reward at step `t`.
    ///
    /// # Panics
    /// If `t ≥ T`.
    pub fn reward(&self, t: usize) -> f32 {
        self.parts.rewards[t]
    }

    /// Whether step `t` ended the active task's episode by success (its transition reached
    /// the goal: a solve step of the chain).
    pub fn terminal(&self, t: usize) -> bool {
        self.parts.solved_at.contains(&Some(t))
    }

    /// Whether step `t` hit the time limit `T_T` without ending by success.
    pub fn truncated(&self, t: usize) -> bool {
        t + 1 == self.parts.max_steps && !self.terminal(t)
    }

    /// The episode seed the environment was reset with.
    pub fn env_seed(&self) -> u64 {
        self.parts.env_seed
    }

    /// Per task, whether it could be solved in this episode at all.
    pub fn solvable(&self) -> &[bool] {
        &self.parts.solvable
    }

    /// Surprise per step and task, from the forward model (all false until
    /// [`Rollout::set_surprise`]).
    pub fn surprise(&self) -> &Surprise {
        &self.surprise
    }

    /// The steps during which chain position `m` was active, `start..end` (empty if the
    /// chain never got there).
    pub fn segment(&self, m: usize) -> std::ops::Range<usize> {
        let solved_at = &self.parts.solved_at;
        let mut start = 0;
        for k in 0..m {
            match solved_at.get(k).copied().flatten() {
                Some(t) => start = t + 1,
                None => return 0..0,
            }
        }
        let end = match solved_at.get(m).copied().flatten() {
            Some(t) => t + 1,
            None => self.len(),
        };
        start.min(self.len())..end.min(self.len())
    }

    /// The subtasks attempted in this rollout, in chain order, with whether each succeeded
    /// (handed over): every chain position before the final task whose segment was entered
    /// and had at least one step.
    pub fn subtask_attempts(&self) -> Vec<(usize, bool)> {
        let chain = &self.parts.chain;
        let last = chain.len().saturating_sub(1);
        (0..last)
            .filter(|&m| !self.segment(m).is_empty())
            .map(|m| {
                (
                    chain[m],
                    self.parts.solved_at.get(m).copied().flatten().is_some(),
                )
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The parts of a rollout of `t` steps of a 2-d observation walking along x, 3 tasks;
    /// chain and solve steps given, the active tasks following the chain.
    fn walk_parts(t: usize, chain: Vec<usize>, solved_at: Vec<Option<usize>>) -> RolloutParts {
        let obs = (0..=t).flat_map(|i| [i as f32, 0.0]).collect();
        crate::test_support::chain_parts(&chain, solved_at, 2, obs, 100, 3)
    }

    /// [`walk_parts`], built.
    fn walk(t: usize, chain: Vec<usize>, solved_at: Vec<Option<usize>>) -> Rollout {
        Rollout::new(walk_parts(t, chain, solved_at)).unwrap()
    }

    #[test]
    fn segments_follow_solve_steps() {
        let r = walk(10, vec![0, 1, 2], vec![Some(2), Some(5), None]);
        assert_eq!(r.segment(0), 0..3);
        assert_eq!(r.segment(1), 3..6);
        assert_eq!(r.segment(2), 6..10);
        assert_eq!(r.active()[..7], [0, 0, 0, 1, 1, 1, 2]);
        assert!(r.terminal(2) && r.terminal(5) && !r.terminal(9) && !r.final_success());
        assert_eq!(r.subtask_attempts(), [(0, true), (1, true)]);
        let r = walk(10, vec![0, 1], vec![None, None]);
        assert_eq!(r.segment(1), 0..0);
        assert_eq!(r.subtask_attempts(), [(0, false)]);
        let r = walk(100, vec![0, 1], vec![Some(2), None]);
        assert!(r.truncated(99) && !r.truncated(98));
    }

    #[test]
    fn inconsistent_rollouts_are_rejected() {
        let err = |p: RolloutParts| Rollout::new(p).unwrap_err().to_string();
        let ok = walk_parts(8, vec![0, 1], vec![Some(2), Some(7)]);
        assert!(Rollout::new(ok.clone()).unwrap().final_success());
        let mut p = ok.clone();
        p.active[4] = 2;
        assert!(err(p).contains("active"));
        let mut p = ok.clone();
        p.observations[3] = f32::NAN;
        assert!(matches!(Rollout::new(p), Err(Error::NonFinite { .. })));
        let mut p = ok.clone();
        p.rewards[0] = f32::INFINITY;
        assert!(matches!(Rollout::new(p), Err(Error::NonFinite { .. })));
        assert!(err(walk_parts(8, vec![0, 1], vec![None, Some(7)])).contains("solved_at"));
        // Nothing happens after the final task's success: the rollout ends there.
        assert!(err(walk_parts(10, vec![0, 1], vec![Some(2), Some(7)])).contains("step 7"));
        let mut p = ok.clone();
        p.goals.pop();
        assert!(err(p).contains("goals"));
        let mut p = ok.clone();
        p.solvable.pop();
        assert!(err(p).contains("solvable"));
        let mut p = ok.clone();
        p.chain[0] = 3;
        assert!(err(p).contains("task 3 of 3"));
        let mut p = ok;
        p.max_steps = 5;
        assert!(err(p).contains("T_T"));
    }

    #[test]
    fn an_unsolved_episode_runs_to_its_time_limit() {
        let obs = (0..=6).flat_map(|i| [i as f32, 0.0]).collect();
        let p = RolloutParts::unsolved(1, &[3.0], vec![1, 1, 2], obs, vec![0.5; 6], vec![-1.0; 6]);
        assert_eq!((p.obs_dim, p.action_dim, p.max_steps), (2, 1, 6));
        let r = Rollout::new(p).unwrap();
        assert_eq!(r.active(), [1; 6]);
        assert!(!r.final_success() && r.truncated(5) && !r.truncated(4));
        assert_eq!(r.goal(2), [3.0]);
        // A goal of the wrong width for the task is refused when built.
        let obs = (0..=6).flat_map(|i| [i as f32, 0.0]).collect();
        let p = RolloutParts::unsolved(2, &[3.0], vec![1, 1, 2], obs, vec![0.5; 6], vec![-1.0; 6]);
        assert!(Rollout::new(p).unwrap_err().to_string().contains("goals"));
    }

    #[test]
    fn a_rollout_checks_what_is_attached_and_whom_it_fits() {
        let mut r = walk(10, vec![0, 1], vec![Some(2), None]);
        assert!(r.set_surprise(Surprise::none(9, 3)).is_err());
        assert!(r.set_surprise(Surprise::none(10, 2)).is_err());
        let mut s = Surprise::none(10, 3);
        s.set(4, 1, true);
        r.set_surprise(s).unwrap();
        assert!(r.surprise().any(1));
        r.check_tasks("planner", 3).unwrap();
        assert!(
            r.check_tasks("planner", 4)
                .unwrap_err()
                .to_string()
                .contains("planner")
        );
        r.check_obs_dim("G", 2).unwrap();
        assert!(r.check_obs_dim("G", 3).is_err());
        assert_eq!(r.goal(3), [0.0, 0.0]);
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
