//! The learning-progress bandit Π of Suppl. A.3 (component \[3\] of Fig. 2): a non-stationary
//! multi-armed bandit that picks the final task of each rollout.
//!
//! - Reward, Eq. S4: `r^Π(i) = |ρ_i| + β^Π max_t surprise_i(t)`.
//! - Update, Eq. S5: `Q^Π(i) ← Q^Π(i) + α^Π (r^Π(i) − Q^Π(i))`.
//! - Policy: `p^Π(i) = Q^Π(i) / Σ_j Q^Π(j)`, mixed with an exploration floor (below).
//!
//! Paper vs original (`docs/original.md` §9), and what we do:
//! - Which arms are updated: S4 gives "the reward per rollout" for every task `i` without
//!   saying whether only the attempted arm learns. Default (`decouple_rewards = true`, ours):
//!   `Q^Π(i) = Q_lp(i) + β^Π Q_s(i)`, two S5 averages: `Q_lp` of `|ρ_i|` updated only for the
//!   attempted arm (so it estimates the progress *per attempt*), `Q_s` of
//!   `max_t surprise_i(t)` updated for every arm after each rollout (so a surprise outside the
//!   final task — bumping into the tool during locomotion — reaches Π and stale surprise
//!   decays). With the coupled update of every arm (`ρ = 0` for the unattempted ones, as the
//!   original did per cycle; `decouple_rewards = false`, `update_all_arms = true`) `Q`
//!   estimates `p_select · E|ρ|`, which feeds back into `p ∝ Q`: winner-take-all on whichever
//!   arm is ahead. `decouple_rewards = false, update_all_arms = false` updates only the
//!   attempted arms with both terms, so a surprise outside the final task never reaches Π.
//! - Attempted arms: the final task and, when the history counts them
//!   ([`crate::history::ProgressFrom::AllAttempts`], default), the tasks attempted as subtasks
//!   of the chain ([`SelectorObservation::subtasks`]): their `ρ` changed too. Measured on the
//!   outcomes of a real `crafted` run (`tests/selector.rs`, `docs/components.md`): with
//!   subtask attempts p(locomotion) exceeds 0.5 from 4.2·10⁵ env steps, from final-task
//!   attempts only from 7.2·10⁵.
//! - Zeroing: `Q_lp` and `β^Π Q_s` at or below `zero_below` are set to 0, so that an
//!   exponentially decaying leftover does not count as progress. Original and ours 1e-3 (on
//!   the normalised scale); paper none.
//! - LP scale: the paper's `|ρ_i|` ([`LpScale::Absolute`]) or, as the original and our
//!   default, `|ρ_i|` normalised across tasks to sum 1 ([`LpScale::Normalized`]), so that the
//!   floor below means the same whatever the size of the progress.
//! - Policy: the paper's `p ∝ Q` starves every task whose `Q` decays to 0 and is undefined
//!   while all `Q` are 0, so some floor is needed. Default (the original's): `p ∝ Q + 0.1`
//!   (`additive_floor`), mixed with a uniform draw of probability ε = 0.05:
//!   `p = (1 − ε) (Q + f)/Σ(Q + f) + ε/K`. We first used the scale-free `p = (1 − ε) Q/ΣQ +
//!   ε/K` on the paper's absolute scale (`lp_scale = "absolute"`, `additive_floor = 0`,
//!   `zero_below = 1e-6`): on the outcomes of our `cwyc` run (`tests/selector.rs`,
//!   `docs/components.md`) a task whose success oscillates (the tool between 0.4 and 0.8)
//!   kept |ρ| > 0 and 0.68 of Π's attention, and the heavy object, which had not improved yet,
//!   got the floor ε/K = 0.01 and never started (0.03 in the replay). With the original's
//!   floor it gets 0.14 while locomotion still peaks at 0.53 while it is learned (paper's
//!   allocation plot: ≈ 0.5 near 10⁶ steps). The price is that a task that cannot be learned
//!   (the random object) keeps ≈ 0.12 of the rollouts.
//! - Recency-weighted surprise of the original (`0.1 · 0.99^age`) is not offered.
//!

use serde::{Deserialize, Serialize};

use super::{SelectorObservation, TaskSelector, bad_state, no_tasks};
use crate::error::{Error, Result};

/// How learning progress enters the bandit reward.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LpScale {
    /// `|ρ_i|` as in Eq. S4 (paper).
    Absolute,
    /// `|ρ_i| / Σ_j |ρ_j|` (original code; all zero when no task changed).
    Normalized,
}

/// Settings of the bandit selector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BanditConfig {
    /// Learning rate α^Π of Eq. S5. Paper 0.1 (Suppl. D); original 0.1.
    pub alpha: f64,
    /// Surprise weight β^Π of Eq. S4. Paper 0.01 (Suppl. D); original 0.1 (recency-weighted).
    pub surprise_weight: f64,
    /// Scale of the LP term. Paper `absolute`; original and ours `normalized`.
    pub lp_scale: LpScale,
    /// Keep the two terms of S4 as separate averages: `|ρ|` for the attempted arm only, the
    /// surprise for every arm after each rollout (ours, default `true`; module docs). When
    /// `false`, one average per arm of the whole S4 reward, updated as `update_all_arms`
    /// says. Paper: ambiguous.
    pub decouple_rewards: bool,
    /// Only with `decouple_rewards = false`: update every arm after each rollout (unattempted
    /// ones with `ρ = 0` plus their surprise, as the original did once per cycle) instead of
    /// only the attempted one. Paper: ambiguous.
    pub update_all_arms: bool,
    /// Probability of a uniformly random task. Paper: none (p ∝ Q); ours and original: 0.05.
    pub epsilon: f64,
    /// Added to every `Q` before normalising. Paper: 0; original and ours 0.1.
    pub additive_floor: f64,
    /// `Q` values (with `decouple_rewards`: `Q_lp` and `β^Π Q_s` separately) at or below this
    /// are set to 0 after an update. Paper: none (0); original and ours 1e-3.
    pub zero_below: f64,
}

impl Default for BanditConfig {
    fn default() -> Self {
        Self {
            alpha: 0.1,
            surprise_weight: 0.01,
            lp_scale: LpScale::Normalized,
            decouple_rewards: true,
            update_all_arms: true,
            epsilon: 0.05,
            additive_floor: 0.1,
            zero_below: 1e-3,
        }
    }
}

impl BanditConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        // `range` as people write it: `(0, 1]`, `[0, 1]`, `[0, ∞)` (not 0.000…0222 for
        // `f64::MIN_POSITIVE` or 309 digits for `f64::MAX`).
        let check = |field: &str, v: f64, ok: fn(f64) -> bool, range: &str| {
            if v.is_finite() && ok(v) {
                Ok(())
            } else {
                Err(Error::Config {
                    field: format!("selector.{field}"),
                    reason: format!("must be a number in {range}, got {v}"),
                })
            }
        };
        check("alpha", self.alpha, |v| v > 0.0 && v <= 1.0, "(0, 1]")?;
        let non_negative = |v: f64| v >= 0.0;
        check(
            "surprise_weight",
            self.surprise_weight,
            non_negative,
            "[0, ∞)",
        )?;
        check(
            "epsilon",
            self.epsilon,
            |v| (0.0..=1.0).contains(&v),
            "[0, 1]",
        )?;
        check(
            "additive_floor",
            self.additive_floor,
            non_negative,
            "[0, ∞)",
        )?;
        check("zero_below", self.zero_below, non_negative, "[0, ∞)")
    }
}

/// The learned values of the bandit: its checkpoint state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct BanditState {
    q: Vec<f64>,
    q_surprise: Vec<f64>,
}

/// The learning-progress bandit (Eqs. S4–S5 with the floors of the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct LearningProgressBandit {
    config: BanditConfig,
    /// Action values: `Q_lp` with `decouple_rewards`, otherwise `Q^Π`.
    q: Vec<f64>,
    /// Surprise averages `Q_s` (with `decouple_rewards`; zeros otherwise).
    q_surprise: Vec<f64>,
}

impl LearningProgressBandit {
    /// A bandit over `n_tasks` tasks at `Q = 0` (uniform selection).
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or `n_tasks == 0`.
    pub fn new(config: &BanditConfig, n_tasks: usize) -> Result<Self> {
        config.validate()?;
        if n_tasks == 0 {
            return Err(no_tasks());
        }
        Ok(Self {
            config: config.clone(),
            q: vec![0.0; n_tasks],
            q_surprise: vec![0.0; n_tasks],
        })
    }

    /// Its settings.
    pub fn config(&self) -> &BanditConfig {
        &self.config
    }
}

impl TaskSelector for LearningProgressBandit {
    fn name(&self) -> &str {
        "bandit"
    }

    fn n_tasks(&self) -> usize {
        self.q.len()
    }

    /// `p = (1 − ε) (Q + f)/Σ(Q + f) + ε/K` (S4–S5 policy with the floors of the module docs).
    fn probabilities(&self) -> Vec<f64> {
        let config = &self.config;
        let k = self.n_tasks();
        let w: Vec<f64> = self
            .values()
            .iter()
            .map(|q| q + config.additive_floor)
            .collect();
        let total: f64 = w.iter().sum();
        if total <= 0.0 {
            return vec![1.0 / k as f64; k];
        }
        w.iter()
            .map(|w| (1.0 - config.epsilon) * w / total + config.epsilon / k as f64)
            .collect()
    }

    /// `Q^Π = Q_lp + β^Π Q_s` with `decouple_rewards`, otherwise the one average.
    fn values(&self) -> Vec<f64> {
        (0..self.q.len())
            .map(|i| self.q[i] + self.config.surprise_weight * self.q_surprise[i])
            .collect()
    }

    /// Eqs. S4–S5 for the attempted arms (and the surprise of every arm), module docs.
    fn observe(&mut self, obs: &SelectorObservation<'_>) -> Result<()> {
        obs.check(self.n_tasks())?;
        let Self {
            config,
            q,
            q_surprise,
        } = self;
        let lp_total: f64 = obs.progress.iter().map(|p| p.abs()).sum();
        let attempted = |i: usize| i == obs.task || obs.subtasks.contains(&i);
        let lp = |i: usize| -> f64 {
            let a = if config.update_all_arms && !config.decouple_rewards && !attempted(i) {
                0.0
            } else {
                obs.progress[i].abs()
            };
            match config.lp_scale {
                LpScale::Absolute => a,
                LpScale::Normalized if lp_total > 0.0 => a / lp_total,
                LpScale::Normalized => 0.0,
            }
        };
        if config.decouple_rewards {
            for (t, qt) in q.iter_mut().enumerate().filter(|(t, _)| attempted(*t)) {
                *qt += config.alpha * (lp(t) - *qt);
                if *qt <= config.zero_below {
                    *qt = 0.0;
                }
            }
            for (qs, &s) in q_surprise.iter_mut().zip(obs.surprised) {
                let s = if s { 1.0 } else { 0.0 };
                *qs += config.alpha * (s - *qs);
                if config.surprise_weight * *qs <= config.zero_below {
                    *qs = 0.0;
                }
            }
            return Ok(());
        }
        for (i, qi) in q.iter_mut().enumerate() {
            if !config.update_all_arms && !attempted(i) {
                continue;
            }
            let s = if obs.surprised[i] { 1.0 } else { 0.0 };
            let r = lp(i) + config.surprise_weight * s;
            *qi += config.alpha * (r - *qi);
            if *qi <= config.zero_below {
                *qi = 0.0;
            }
        }
        Ok(())
    }

    fn state(&self) -> Result<serde_json::Value> {
        serde_json::to_value(BanditState {
            q: self.q.clone(),
            q_surprise: self.q_surprise.clone(),
        })
        .map_err(|e| bad_state(format!("cannot write the values: {e}")))
    }

    /// Accepts one finite, non-negative `q` and `q_surprise` per task.
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        let s = BanditState::deserialize(state)
            .map_err(|e| bad_state(format!("not a bandit state: {e}")))?;
        let k = self.n_tasks();
        if s.q.len() != k || s.q_surprise.len() != k {
            return Err(bad_state(format!(
                "{} and {} values for {k} tasks",
                s.q.len(),
                s.q_surprise.len()
            )));
        }
        if s.q
            .iter()
            .chain(&s.q_surprise)
            .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return Err(bad_state("values must be finite and non-negative"));
        }
        self.q = s.q;
        self.q_surprise = s.q_surprise;
        Ok(())
    }

    fn box_clone(&self) -> Box<dyn TaskSelector> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn subtask_attempts_update_their_arms() {
        let mut sel = LearningProgressBandit::new(&BanditConfig::default(), 3).unwrap();
        sel.observe(&SelectorObservation {
            task: 2,
            subtasks: &[0],
            progress: &[0.4, 0.2, 0.1],
            surprised: &[false; 3],
        })
        .unwrap();
        // Q_lp += α (|ρ|/Σ|ρ| − Q_lp) for the final task and the subtask (Σ|ρ| = 0.7); task 1
        // was not attempted.
        let q = sel.values();
        assert!(
            (q[0] - 0.04 / 0.7).abs() < 1e-12 && q[1] == 0.0 && (q[2] - 0.01 / 0.7).abs() < 1e-12
        );
        // p ∝ Q + 0.1, mixed with 5 % uniform.
        let p = sel.probabilities();
        let w = [q[0] + 0.1, 0.1, q[2] + 0.1];
        let total: f64 = w.iter().sum();
        for (p, w) in p.iter().zip(w) {
            assert!((p - (0.95 * w / total + 0.05 / 3.0)).abs() < 1e-12);
        }
    }

    #[test]
    fn original_variant_normalizes_lp_and_updates_all_arms() {
        let cfg = BanditConfig {
            lp_scale: LpScale::Normalized,
            update_all_arms: true,
            decouple_rewards: false,
            additive_floor: 0.1,
            zero_below: 1e-3,
            surprise_weight: 0.1,
            ..BanditConfig::default()
        };
        let mut sel = LearningProgressBandit::new(&cfg, 3).unwrap();
        sel.observe(&SelectorObservation {
            task: 0,
            subtasks: &[],
            progress: &[0.1, 0.0, 0.3],
            surprised: &[false, true, false],
        })
        .unwrap();
        // Task 0: 0.1 (normalised by 0.4) → r = 0.25; task 1 only the surprise 0.1; task 2
        // was not attempted, so its LP counts 0.
        let q = sel.values();
        assert!((q[0] - 0.025).abs() < 1e-12 && (q[1] - 0.01).abs() < 1e-12 && q[2] == 0.0);
    }

    #[test]
    fn state_round_trips_and_bad_input_is_an_error() {
        let cfg = BanditConfig::default();
        let mut a = LearningProgressBandit::new(&cfg, 3).unwrap();
        let mut rng = Rng::seed_from_u64(3);
        for i in 0..30 {
            a.observe(&SelectorObservation {
                task: i % 3,
                subtasks: &[],
                progress: &[0.02 * (i % 2) as f64, 0.0, -0.02],
                surprised: &[i % 5 == 0, false, true],
            })
            .unwrap();
        }
        // Through the checkpoint's encoding of the state.
        let text = serde_json::to_string(&a.state().unwrap()).unwrap();
        let mut b = LearningProgressBandit::new(&cfg, 3).unwrap();
        b.restore(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(a, b);
        let mut rb = Rng::from_state(&rng.state());
        for _ in 0..50 {
            assert_eq!(a.select(&mut rng), b.select(&mut rb));
        }
        b.observe(&SelectorObservation {
            task: 0,
            subtasks: &[],
            progress: &[0.1, 0.0, 0.0],
            surprised: &[false; 3],
        })
        .unwrap();
        assert_ne!(a, b);
    }

    #[test]
    fn corrupt_state_is_an_error_and_changes_nothing() {
        let cfg = BanditConfig::default();
        let good = LearningProgressBandit::new(&cfg, 3).unwrap();
        let json = good.state().unwrap();
        let mut short = json.clone();
        short["q_surprise"] = serde_json::json!([0.0]);
        let mut negative = json.clone();
        negative["q"][0] = (-1.0).into();
        let mut stray = json.clone();
        stray["config"] = serde_json::json!({"alpha": 0.1});
        let mut not_a_number = json;
        not_a_number["q"][1] = serde_json::Value::Null;
        for bad in [short, negative, stray, not_a_number] {
            let mut sel = good.clone();
            let err = sel.restore(&bad).unwrap_err().to_string();
            assert!(err.contains("selector"), "{err}");
            assert_eq!(sel, good);
        }
        let four = LearningProgressBandit::new(&cfg, 4).unwrap();
        let mut three = good.clone();
        assert!(three.restore(&four.state().unwrap()).is_err());
    }
}
