//! History buffers (component \[8\] of Fig. 2; paper Suppl. A.2 and G): per-task success rate
//! and learning progress.
//!
//! - Success rate, Eq. S12: `sr_i = (1/Z) Σ_{z=0}^{Z} succ_i(−z)` over the last `Z` rollouts in
//!   which `i` was the **final** task (the attempts of task `i`).
//! - Learning progress `ρ_i = d sr_i / dt`, "the finite difference of `sr_i` between subsequent
//!   attempts of task `i`" (Suppl. G): after each attempt, `ρ_i = sr_i(new) − sr_i(old)`.
//!
//! Choices:
//! - `Z` defaults to the paper's 50; the original code used 10 ([`HistoryConfig::window`]).
//! - S12 divides by `Z`, so attempts not yet made count as failures while the window fills.
//!   We follow the formula literally (paper): the success rate then climbs in steps of `1/Z`
//!   and the first lucky success does not register as a jump of `1.0` in `ρ`, which is what a
//!   mean over the available attempts would give.
//! - `ρ` is updated per attempt (paper). The original computed `|Δ sr|` once per training
//!   cycle for every task (0 for tasks not attempted); [`History::end_cycle`] offers that
//!   quantity as well.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Settings of the history buffers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistoryConfig {
    /// Success window `Z` of Eq. S12. Paper: 50 (Suppl. G); original code: 10.
    pub window: usize,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        Self { window: 50 }
    }
}

impl HistoryConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] if `window == 0`.
    pub fn validate(&self) -> Result<()> {
        if self.window == 0 {
            return Err(Error::Config {
                field: "history.window".into(),
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Success windows, success rates and learning progress of all tasks. Its serialised form is
/// its checkpoint state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct History {
    window: usize,
    outcomes: Vec<VecDeque<bool>>,
    progress: Vec<f64>,
    attempts: Vec<u64>,
    at_last_cycle: Vec<f64>,
}

impl History {
    /// Empty histories for `n_tasks` tasks.
    ///
    /// # Errors
    /// [`Error::Config`] from [`HistoryConfig::validate`].
    pub fn new(config: &HistoryConfig, n_tasks: usize) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            window: config.window,
            outcomes: vec![VecDeque::with_capacity(config.window); n_tasks],
            progress: vec![0.0; n_tasks],
            attempts: vec![0; n_tasks],
            at_last_cycle: vec![0.0; n_tasks],
        })
    }

    /// Number of tasks.
    pub fn n_tasks(&self) -> usize {
        self.outcomes.len()
    }

    /// Records one attempt of `task` (it was the final task of a rollout) and returns the new
    /// learning progress `ρ_task`.
    ///
    /// # Panics
    /// If `task` is out of range.
    pub fn record(&mut self, task: usize, success: bool) -> f64 {
        let before = self.success_rate(task);
        let w = &mut self.outcomes[task];
        if w.len() == self.window {
            w.pop_front();
        }
        w.push_back(success);
        self.attempts[task] += 1;
        self.progress[task] = self.success_rate(task) - before;
        self.progress[task]
    }

    /// `sr_task` of Eq. S12 (sum of the last `Z` outcomes divided by `Z`).
    pub fn success_rate(&self, task: usize) -> f64 {
        let s = self.outcomes[task].iter().filter(|&&x| x).count();
        s as f64 / self.window as f64
    }

    /// All success rates.
    pub fn success_rates(&self) -> Vec<f64> {
        (0..self.n_tasks()).map(|i| self.success_rate(i)).collect()
    }

    /// `ρ_task` after its latest attempt (0 before any attempt).
    pub fn progress(&self, task: usize) -> f64 {
        self.progress[task]
    }

    /// All learning progresses `ρ`.
    pub fn progresses(&self) -> &[f64] {
        &self.progress
    }

    /// Number of attempts of `task` so far.
    pub fn attempts(&self, task: usize) -> u64 {
        self.attempts[task]
    }

    /// The original code's per-cycle progress: `|sr_i(now) − sr_i(last call)|` for every task
    /// (0 for a task whose window did not change). Call once per training cycle.
    pub fn end_cycle(&mut self) -> Vec<f64> {
        let now = self.success_rates();
        let out = now
            .iter()
            .zip(&self.at_last_cycle)
            .map(|(a, b)| (a - b).abs())
            .collect();
        self.at_last_cycle = now;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn success_rate_is_s12_and_progress_its_finite_difference() {
        let mut h = History::new(&HistoryConfig { window: 4 }, 2).unwrap();
        assert_eq!(h.record(0, true), 0.25);
        assert_eq!(h.record(0, true), 0.25);
        assert_eq!(h.record(0, false), 0.0);
        assert_eq!(h.record(0, true), 0.25);
        assert_eq!(h.success_rate(0), 0.75);
        // The window is full: the oldest success drops out while a failure comes in.
        assert_eq!(h.record(0, false), -0.25);
        assert_eq!(h.success_rate(0), 0.5);
        assert_eq!(h.progress(1), 0.0);
        assert_eq!(h.attempts(0), 5);
        assert_eq!(h.end_cycle(), vec![0.5, 0.0]);
        assert_eq!(h.end_cycle(), vec![0.0, 0.0]);
        assert!(History::new(&HistoryConfig { window: 0 }, 2).is_err());
    }

    #[test]
    fn state_round_trips() {
        let mut a = History::new(&HistoryConfig::default(), 3).unwrap();
        for i in 0..70 {
            a.record(i % 3, i % 4 == 0);
        }
        let mut b: History = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
        assert_eq!(a, b);
        for i in 0..20 {
            assert_eq!(a.record(i % 3, i % 3 == 1), b.record(i % 3, i % 3 == 1));
        }
        assert_eq!(a, b);
    }
}
