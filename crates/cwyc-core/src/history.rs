//! History buffers (component \[8\] of Fig. 2; paper Suppl. A.2 and G): per-task success rate
//! and learning progress.
//!
//! - Success rate, Eq. S12: `sr_i = (1/Z) Σ_{z=0}^{Z} succ_i(−z)` over the last `Z` rollouts in
//!   which `i` was the **final** task (the attempts of task `i`).
//! - Learning progress `ρ_i = d sr_i / dt` (Suppl. G), estimated by [`ProgressConfig`].
//!
//! Choices:
//! - `Z` defaults to the paper's 50; the original code used 10 ([`HistoryConfig::window`]).
//! - Denominator of S12 ([`Denominator`]): the formula divides by `Z`, so attempts not yet made
//!   count as failures while the window fills (`window`, default, literal S12): the success
//!   rate then climbs in steps of `1/Z` and the first lucky success does not register as a
//!   jump of `1.0`. The original code (and A.2's "sample running mean") averages over the
//!   attempts made so far (`attempts`).
//! - Learning progress ([`ProgressConfig`]). Suppl. G: "the finite difference of `sr_i`
//!   between subsequent attempts of task `i`" (`finite_difference`, kept as an option). That
//!   quantity measures outcome *variance*, not progress: with the window full, `|ρ| = 1/Z`
//!   whenever the outcome entering the window differs from the one leaving it, so a task
//!   stuck at success probability 0.5 earns `E|ρ| = 1/(2Z) = 0.01` per attempt while a task
//!   learning from 0 to 1 in 400 attempts earns only ≈ 0.0067 (replayed on a real run's
//!   outcomes, `tests/selector.rs`: the random object, solved by chance in 2 % of its
//!   attempts, then took p = 0.20 while the tool and the heavy object were being learned,
//!   against 0.04 with the default). The default,
//!   `windowed_difference`, is the windowed form of the LP literature (Colas et al.,
//!   CURIOUS; Forestier et al., IMGEP): the mean outcome over the last `h` attempts minus the
//!   mean over the `h` before, shrunk towards 0 by `significance` standard errors of that
//!   difference (ours): `ρ = sign(d)·max(0, |d| − c·se)`, `se = √(2 p̄(1 − p̄)/m)`, `m` the
//!   half size (`h`, or half the attempts while fewer than `2h` exist), `p̄` the mean over both
//!   halves. Without the shrinkage `|d|` is still dominated by noise (`E|d| ≈ 0.8·se` for a
//!   stationary task). `h = 100, c = 2` were chosen on a synthetic 4-task bandit (a learnable
//!   task, a coin, an unsolvable and a mastered one; `docs/components.md`): without shrinkage
//!   the learnable task never reached 0.8 within 3000 rollouts in 1–4 of 8 seeds; with `c = 2`,
//!   `h = 100` left the coin 0.11 while the learnable task improved.
//! - Attempts ([`ProgressFrom`]): by default `ρ` is measured on every segment in which the
//!   task was active, as the final task or as a subtask of a chain ([`History::record_subtask`];
//!   ours, the paper says only "the attempts of task i", the original counted final tasks).
//!   A task learned as a subtask (locomotion, the first link of nearly every chain) otherwise
//!   shows Π no progress until its rare final attempts catch up.
//! - `ρ` is updated per attempt (paper). The original computed `|Δ sr|` once per training
//!   cycle for every task (0 for tasks not attempted); [`History::end_cycle`] offers that
//!   quantity as well.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Denominator of the success rate (Eq. S12).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Denominator {
    /// Always `Z`, as S12 is written (paper; default).
    Window,
    /// The number of attempts in the window, `min(attempts, Z)` (original code; A.2's "sample
    /// running mean").
    Attempts,
}

/// The finite difference of Suppl. G has no settings; the empty struct rejects stray keys.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FiniteDifferenceConfig {}

/// Settings of the windowed-difference estimator of learning progress (ours, see module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindowedDifferenceConfig {
    /// Half window `h`: mean over the last `h` attempts minus the mean over the `h` before.
    /// Ours: 100 (measured in `selector.rs`, see the module docs).
    pub half_window: usize,
    /// Shrinkage `c` in standard errors; 0 is the plain windowed difference of the LP
    /// literature. Ours: 2.
    pub significance: f64,
}

impl Default for WindowedDifferenceConfig {
    fn default() -> Self {
        Self {
            half_window: 100,
            significance: 2.0,
        }
    }
}

/// How learning progress `ρ_i = d sr_i / dt` (Suppl. G) is estimated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ProgressConfig {
    /// Suppl. G literally: `sr_i(after) − sr_i(before)` of each attempt. Measures outcome
    /// variance once the window is full (module docs).
    FiniteDifference(FiniteDifferenceConfig),
    /// Windowed difference with noise shrinkage (ours; default).
    WindowedDifference(WindowedDifferenceConfig),
}

impl Default for ProgressConfig {
    fn default() -> Self {
        Self::WindowedDifference(WindowedDifferenceConfig::default())
    }
}

/// Which attempts of a task its learning progress `ρ` is measured on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProgressFrom {
    /// Only rollouts in which the task was the final task (the original; the paper's S12
    /// window read literally).
    FinalTask,
    /// Every segment in which the task was active: as the final task and as a subtask of a
    /// chain (ours, default; module docs).
    AllAttempts,
}

/// Settings of the history buffers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistoryConfig {
    /// Success window `Z` of Eq. S12. Paper: 50 (Suppl. G); original code: 10.
    pub window: usize,
    /// Denominator of S12. Paper: `window`; original: `attempts`.
    pub denominator: Denominator,
    /// Estimator of `ρ`. Paper: `finite_difference`; ours (default): `windowed_difference`.
    pub progress: ProgressConfig,
    /// Attempts `ρ` is measured on. Paper: silent ("the attempts of task i"); original:
    /// `final_task`; ours (default): `all_attempts`. Success rate and competence always count
    /// final-task attempts only.
    pub progress_from: ProgressFrom,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        Self {
            window: 50,
            denominator: Denominator::Window,
            progress: ProgressConfig::default(),
            progress_from: ProgressFrom::AllAttempts,
        }
    }
}

impl HistoryConfig {
    /// The paper's settings: `Z`, S12 dividing by `Z`, the finite difference of Suppl. G.
    pub fn paper(window: usize) -> Self {
        Self {
            window,
            denominator: Denominator::Window,
            progress: ProgressConfig::FiniteDifference(FiniteDifferenceConfig {}),
            progress_from: ProgressFrom::FinalTask,
        }
    }

    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] if `window == 0`, `half_window == 0` or `significance` is negative or
    /// not finite.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Config {
                field: format!("history.{field}"),
                reason: reason.into(),
            })
        };
        if self.window == 0 {
            return bad("window", "must be at least 1");
        }
        if let ProgressConfig::WindowedDifference(w) = &self.progress {
            if w.half_window == 0 {
                return bad("progress.half_window", "must be at least 1");
            }
            if !(w.significance.is_finite() && w.significance >= 0.0) {
                return bad("progress.significance", "must be finite and >= 0");
            }
        }
        Ok(())
    }

    /// Outcomes kept per task: `max(Z, 2h)`.
    fn kept(&self) -> usize {
        match &self.progress {
            ProgressConfig::FiniteDifference(_) => self.window,
            ProgressConfig::WindowedDifference(w) => {
                self.window.max(w.half_window.saturating_mul(2))
            }
        }
    }
}

/// Success windows, success rates and learning progress of all tasks. Its serialised form is
/// its checkpoint state; check a deserialised one with [`History::validate`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct History {
    config: HistoryConfig,
    /// Outcomes of the final-task attempts (success rate, competence, and `ρ` with
    /// [`ProgressFrom::FinalTask`]).
    outcomes: Vec<VecDeque<bool>>,
    /// Outcomes of every attempt, final and subtask (`ρ` with [`ProgressFrom::AllAttempts`]).
    practice: Vec<VecDeque<bool>>,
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
            config: config.clone(),
            outcomes: vec![VecDeque::with_capacity(config.kept()); n_tasks],
            practice: vec![VecDeque::new(); n_tasks],
            progress: vec![0.0; n_tasks],
            attempts: vec![0; n_tasks],
            at_last_cycle: vec![0.0; n_tasks],
        })
    }

    /// Checks a deserialised state (settings, one entry per task everywhere, window sizes,
    /// finite values).
    ///
    /// # Errors
    /// [`Error::Config`] for bad settings, [`Error::State`] naming `history` otherwise.
    pub fn validate(&self) -> Result<()> {
        self.config.validate()?;
        let k = self.outcomes.len();
        let bad = |reason: String| {
            Err(Error::State {
                component: "history".into(),
                reason,
            })
        };
        if self.progress.len() != k
            || self.practice.len() != k
            || self.attempts.len() != k
            || self.at_last_cycle.len() != k
        {
            return bad(format!("per-task vectors do not all have {k} entries"));
        }
        if let Some(w) = self
            .outcomes
            .iter()
            .chain(&self.practice)
            .find(|w| w.len() > self.config.kept())
        {
            return bad(format!(
                "an outcome window holds {} > {} entries",
                w.len(),
                self.config.kept()
            ));
        }
        if self
            .progress
            .iter()
            .chain(&self.at_last_cycle)
            .any(|x| !x.is_finite())
        {
            return bad("non-finite progress or success rate".into());
        }
        Ok(())
    }

    /// Number of tasks.
    pub fn n_tasks(&self) -> usize {
        self.outcomes.len()
    }

    /// Records one attempt of `task` as the final task of a rollout and returns the new
    /// learning progress `ρ_task`.
    ///
    /// # Panics
    /// If `task` is out of range.
    pub fn record(&mut self, task: usize, success: bool) -> f64 {
        let before = self.success_rate(task);
        let kept = self.config.kept();
        push(&mut self.outcomes[task], kept, success);
        self.attempts[task] += 1;
        if self.config.progress_from == ProgressFrom::AllAttempts {
            push(&mut self.practice[task], kept, success);
        }
        self.progress[task] = match &self.config.progress {
            ProgressConfig::FiniteDifference(_) => self.success_rate(task) - before,
            ProgressConfig::WindowedDifference(c) => windowed_difference(self.window(task), c),
        };
        self.progress[task]
    }

    /// Records one attempt of `task` as a subtask of a chain (its segment either handed over
    /// or ran out of time) and returns the new `ρ_task`. Only [`ProgressFrom::AllAttempts`]
    /// counts it (with [`ProgressFrom::FinalTask`] nothing changes); success rate and
    /// competence never do. With [`ProgressConfig::FiniteDifference`] `ρ` is the change of the
    /// practice window's mean.
    ///
    /// # Panics
    /// If `task` is out of range.
    pub fn record_subtask(&mut self, task: usize, success: bool) -> f64 {
        if self.config.progress_from == ProgressFrom::FinalTask {
            return self.progress[task];
        }
        let (kept, z) = (self.config.kept(), self.config.window);
        let w = &mut self.practice[task];
        let mean = |w: &VecDeque<bool>| {
            let n = w.len().min(z).max(1);
            w.iter().rev().take(n).filter(|&&x| x).count() as f64 / n as f64
        };
        let before = mean(w);
        push(w, kept, success);
        self.progress[task] = match &self.config.progress {
            ProgressConfig::FiniteDifference(_) => mean(w) - before,
            ProgressConfig::WindowedDifference(c) => windowed_difference(w, c),
        };
        self.progress[task]
    }

    /// Whether subtask attempts count for `ρ` ([`ProgressFrom::AllAttempts`]).
    pub fn counts_subtasks(&self) -> bool {
        self.config.progress_from == ProgressFrom::AllAttempts
    }

    /// The outcome window `ρ` is measured on.
    fn window(&self, task: usize) -> &VecDeque<bool> {
        match self.config.progress_from {
            ProgressFrom::FinalTask => &self.outcomes[task],
            ProgressFrom::AllAttempts => &self.practice[task],
        }
    }

    /// `sr_task` of Eq. S12: the successes among the last `Z` attempts divided by `Z`
    /// ([`Denominator::Window`]) or by the number of those attempts ([`Denominator::Attempts`];
    /// 0 before any attempt).
    pub fn success_rate(&self, task: usize) -> f64 {
        let w = &self.outcomes[task];
        let n = w.len().min(self.config.window);
        let s = w.iter().rev().take(n).filter(|&&x| x).count();
        let d = match self.config.denominator {
            Denominator::Window => self.config.window,
            Denominator::Attempts => n.max(1),
        };
        s as f64 / d as f64
    }

    /// All success rates.
    pub fn success_rates(&self) -> Vec<f64> {
        (0..self.n_tasks()).map(|i| self.success_rate(i)).collect()
    }

    /// Competence of `task`: its successes over the attempts actually made among its last `Z`
    /// (0 before any attempt), whatever [`Denominator`] the selector's success rate uses. This
    /// is the number the paper's Fig. 3 plots (the original plotted the mean over the last
    /// attempts as final task); S12 literally (dividing by `Z`) would show a task with `n < Z`
    /// attempts at `n·p/Z`.
    pub fn competence(&self, task: usize) -> f64 {
        let w = &self.outcomes[task];
        let n = w.len().min(self.config.window);
        if n == 0 {
            return 0.0;
        }
        w.iter().rev().take(n).filter(|&&x| x).count() as f64 / n as f64
    }

    /// Every task's [`competence`](Self::competence).
    pub fn competences(&self) -> Vec<f64> {
        (0..self.n_tasks()).map(|i| self.competence(i)).collect()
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

/// Appends `x`, dropping the oldest outcomes beyond `kept`.
fn push(w: &mut VecDeque<bool>, kept: usize, x: bool) {
    while w.len() >= kept {
        w.pop_front();
    }
    w.push_back(x);
}

/// `ρ = sign(d)·max(0, |d| − c·se)` over the last `2m` outcomes (module docs).
fn windowed_difference(w: &VecDeque<bool>, c: &WindowedDifferenceConfig) -> f64 {
    let m = (w.len() / 2).min(c.half_window);
    if m == 0 {
        return 0.0;
    }
    let count = |skip: usize| w.iter().rev().skip(skip).take(m).filter(|&&x| x).count() as f64;
    let (last, prev) = (count(0) / m as f64, count(m) / m as f64);
    let d = last - prev;
    let p = 0.5 * (last + prev);
    let se = (2.0 * p * (1.0 - p) / m as f64).sqrt();
    d.signum() * (d.abs() - c.significance * se).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn competence_is_the_rate_over_the_attempts_made() {
        let mut h = History::new(&HistoryConfig::default(), 2).unwrap();
        assert_eq!(h.competence(0), 0.0);
        for s in [true, true, false, true] {
            h.record(0, s);
        }
        // 3 of 4 attempts: 0.75, where S12 over Z = 50 says 3/50.
        assert_eq!(h.competence(0), 0.75);
        assert_eq!(h.success_rate(0), 3.0 / 50.0);
        assert_eq!(h.competences(), vec![0.75, 0.0]);
        // Once the window is full it is the rate over the last Z attempts.
        for _ in 0..50 {
            h.record(0, false);
        }
        assert_eq!(h.competence(0), 0.0);
        h.record(0, true);
        assert_eq!(h.competence(0), 1.0 / 50.0);
    }

    #[test]
    fn success_rate_is_s12_and_progress_its_finite_difference() {
        let mut h = History::new(&HistoryConfig::paper(4), 2).unwrap();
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
        assert!(History::new(&HistoryConfig::paper(0), 2).is_err());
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

    #[test]
    fn attempts_denominator_averages_over_the_attempts_made() {
        let cfg = HistoryConfig {
            denominator: Denominator::Attempts,
            ..HistoryConfig::paper(4)
        };
        let mut h = History::new(&cfg, 1).unwrap();
        assert_eq!(h.success_rate(0), 0.0);
        assert_eq!(h.record(0, true), 1.0);
        assert_eq!(h.record(0, false), -0.5);
        for _ in 0..4 {
            h.record(0, true);
        }
        assert_eq!(h.success_rate(0), 1.0);
    }

    #[test]
    fn windowed_difference_is_exact_and_shrinks_noise() {
        let plain = HistoryConfig {
            progress: ProgressConfig::WindowedDifference(WindowedDifferenceConfig {
                half_window: 2,
                significance: 0.0,
            }),
            ..HistoryConfig::paper(3)
        };
        let mut h = History::new(&plain, 1).unwrap();
        // One outcome: no halves yet.
        assert_eq!(h.record(0, false), 0.0);
        // [F, T]: last half {T} minus {F}.
        assert_eq!(h.record(0, true), 1.0);
        // [F, T, T]: m = 1 again: {T} − {T}.
        assert_eq!(h.record(0, true), 0.0);
        // [F, T, T, T]: {T, T} − {F, T}.
        assert_eq!(h.record(0, true), 0.5);
        // The buffer keeps max(Z, 2h) = 4: [T, T, T, F]: {T, F} − {T, T}.
        assert_eq!(h.record(0, false), -0.5);
        // S12 still uses the last Z = 3 outcomes.
        assert!((h.success_rate(0) - 2.0 / 3.0).abs() < 1e-12);

        // Shrinkage: p̄ = 0.5, m = 2, se = 0.5; d = 1 → 1 − 2·0.5 = 0.
        let shrunk = HistoryConfig {
            progress: ProgressConfig::WindowedDifference(WindowedDifferenceConfig {
                half_window: 2,
                significance: 2.0,
            }),
            ..HistoryConfig::paper(3)
        };
        let mut h = History::new(&shrunk, 1).unwrap();
        for s in [false, false, true] {
            h.record(0, s);
        }
        assert_eq!(h.record(0, true), 0.0);

        // A stationary coin keeps |ρ| near 0; a task improving by 1/400 per attempt does not.
        let mut h = History::new(&HistoryConfig::default(), 2).unwrap();
        let mut rng = crate::rng::Rng::seed_from_u64(5);
        let (mut coin, mut learn) = (0.0, 0.0);
        for t in 0..400 {
            let c = h.record(0, rng.bernoulli(0.5)).abs();
            let l = h.record(1, rng.bernoulli(t as f64 / 400.0)).abs();
            if t >= 200 {
                coin += c / 200.0;
                learn += l / 200.0;
            }
        }
        eprintln!("windowed difference: mean |ρ| coin {coin:.4}, learning {learn:.4}");
        assert!(
            learn > 0.05 && coin < 0.2 * learn,
            "coin {coin}, learning {learn}"
        );
    }

    #[test]
    fn corrupt_state_is_an_error() {
        let mut a = History::new(&HistoryConfig::default(), 2).unwrap();
        a.record(1, true);
        a.validate().unwrap();
        let json = serde_json::to_value(&a).unwrap();
        let mut short = json.clone();
        short["progress"] = serde_json::json!([0.0]);
        let mut long = json.clone();
        long["outcomes"][0] = serde_json::Value::Array(vec![true.into(); 201]);
        let mut cfg = json;
        cfg["config"]["window"] = 0.into();
        for bad in [short, long, cfg] {
            let h: History = serde_json::from_value(bad).unwrap();
            assert!(h.validate().is_err());
        }
    }
}
