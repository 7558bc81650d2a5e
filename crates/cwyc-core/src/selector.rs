//! Task selector Π (component \[3\] of Fig. 2; paper Suppl. A.3): a non-stationary multi-armed
//! bandit that picks the final task of each rollout.
//!
//! - Reward, Eq. S4: `r^Π(i) = |ρ_i| + β^Π max_t surprise_i(t)`.
//! - Update, Eq. S5: `Q^Π(i) ← Q^Π(i) + α^Π (r^Π(i) − Q^Π(i))`.
//! - Policy: `p^Π(i) = Q^Π(i) / Σ_j Q^Π(j)`, mixed with an exploration floor (below).
//!
//! Paper vs original (reference §2.4, §6), and what we do:
//! - Which arms are updated: S4 gives "the reward per rollout" for every task `i` without
//!   saying whether only the attempted arm learns. Default (`decouple_rewards = true`, ours):
//!   `Q^Π(i) = Q_lp(i) + β^Π Q_s(i)`, two S5 averages: `Q_lp` of `|ρ_i|` updated only for the
//!   attempted arm (so it estimates the progress *per attempt*), `Q_s` of
//!   `max_t surprise_i(t)` updated for every arm after each rollout (so a surprise outside the
//!   final task — bumping into the tool during locomotion — reaches Π and stale surprise
//!   decays). Measured (tests below, with a fourth task that succeeds with p = 0.5, the
//!   arena's unreliable object): with the coupled update of every arm (`ρ = 0` for the
//!   unattempted ones, as the original did per cycle; `decouple_rewards = false`,
//!   `update_all_arms = true`) `Q` estimates `p_select · E|ρ|`, which feeds back into
//!   `p ∝ Q` winner-take-all on whichever arm is ahead; with Suppl. G's finite-difference LP
//!   the 50 % task then took p = 0.96 over the last 1000 of 3000 rollouts in all 3 seeds.
//!   `decouple_rewards = false, update_all_arms = false` updates only the attempted arm with
//!   both terms: a surprise outside the final task never reaches Π and the unsolvable task
//!   kept p = 0.18 in one of three seeds (3-task test).
//! - Zeroing: `Q_lp` and `β^Π Q_s` at or below `zero_below` are set to 0. Since `p ∝ Q` is
//!   scale-free, an exponentially decaying leftover (say 1e-12) would otherwise still beat
//!   arms at exactly 0 by any factor. Ours 1e-6 (original 1e-3 on its normalised scale;
//!   paper none).
//! - LP scale: paper `|ρ_i|` (default); the original normalised `|ρ|` across tasks to sum 1
//!   ([`LpScale::Normalized`]).
//! - Policy: the paper's `p ∝ Q` starves every task whose `Q` decays to 0 and is undefined
//!   while all `Q` are 0, so some floor is needed. The original added 0.1 to every `Q` and
//!   drew uniformly with probability 0.05. With the paper's reward scale (`|ρ|` moves in steps
//!   of `1/Z = 0.02`) an additive 0.1 would swamp the signal and make Π almost uniform, so
//!   the default floor is the scale-free one: `p = (1 − ε) Q/ΣQ + ε/K` with ε = 0.05 (uniform
//!   while `ΣQ = 0`), and `additive_floor` = 0. The original's values are `additive_floor =
//!   0.1`, `epsilon = 0.05`.
//! - Recency-weighted surprise of the original (`0.1 · 0.99^age`) is not offered.
//!
//! Alternatives are an enum (`kind = "bandit" | "uniform"`), not a trait: the uniform selector
//! has no state, a single `TaskSelector` type keeps checkpoints one serde value, and the
//! `match` is the only place the choice is made.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::rng::Rng;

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
    /// Scale of the LP term. Paper `absolute`; original `normalized`.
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
    /// Added to every `Q` before normalising. Paper: 0; original 0.1.
    pub additive_floor: f64,
    /// `Q` values (with `decouple_rewards`: `Q_lp` and `β^Π Q_s` separately) at or below this
    /// are set to 0 after an update. Paper: none (0); original 1e-3; ours 1e-6 (module docs).
    pub zero_below: f64,
}

impl Default for BanditConfig {
    fn default() -> Self {
        Self {
            alpha: 0.1,
            surprise_weight: 0.01,
            lp_scale: LpScale::Absolute,
            decouple_rewards: true,
            update_all_arms: true,
            epsilon: 0.05,
            additive_floor: 0.0,
            zero_below: 1e-6,
        }
    }
}

impl BanditConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let check = |field: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(Error::Config {
                    field: format!("selector.{field}"),
                    reason: format!("must be in [{lo}, {hi}], got {v}"),
                })
            }
        };
        check("alpha", self.alpha, f64::MIN_POSITIVE, 1.0)?;
        check("surprise_weight", self.surprise_weight, 0.0, f64::MAX)?;
        check("epsilon", self.epsilon, 0.0, 1.0)?;
        check("additive_floor", self.additive_floor, 0.0, f64::MAX)?;
        check("zero_below", self.zero_below, 0.0, f64::MAX)
    }
}

/// The uniform selector has no settings; the empty struct rejects stray keys.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UniformConfig {}

/// Which selector to use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SelectorConfig {
    /// The learned bandit of Suppl. A.3 (CWYC).
    Bandit(BanditConfig),
    /// Every task with probability `1/K` (the SAC baseline and the selector ablation).
    Uniform(UniformConfig),
}

impl Default for SelectorConfig {
    fn default() -> Self {
        Self::Bandit(BanditConfig::default())
    }
}

impl SelectorConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        match self {
            Self::Bandit(c) => c.validate(),
            Self::Uniform(_) => Ok(()),
        }
    }
}

/// What the selector learns from one rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct SelectorObservation<'a> {
    /// The final task of the rollout.
    pub task: usize,
    /// The tasks attempted as subtasks in the rollout (the chain's segments that were
    /// entered). Their `Q_lp` learns from their new `ρ` like the final task's; pass `&[]` when
    /// their attempts do not count for `ρ` ([`crate::history::ProgressFrom::FinalTask`]).
    pub subtasks: &'a [usize],
    /// Learning progress `ρ` of every task after this rollout ([`crate::history::History`]).
    pub progress: &'a [f64],
    /// `max_t surprise_i(t)` of this rollout for every task.
    pub surprised: &'a [bool],
}

/// The task selector. Its serialised form is its checkpoint state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TaskSelector {
    /// The bandit of Suppl. A.3.
    Bandit {
        /// Its settings.
        config: BanditConfig,
        /// Action values: `Q_lp` with `decouple_rewards`, otherwise `Q^Π`.
        q: Vec<f64>,
        /// Surprise averages `Q_s` (with `decouple_rewards`; zeros otherwise).
        q_surprise: Vec<f64>,
    },
    /// Uniform selection.
    Uniform {
        /// Number of tasks.
        n_tasks: usize,
    },
}

impl TaskSelector {
    /// A selector for `n_tasks` tasks; the bandit starts at `Q = 0` (uniform selection).
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or `n_tasks == 0`.
    pub fn new(config: &SelectorConfig, n_tasks: usize) -> Result<Self> {
        config.validate()?;
        if n_tasks == 0 {
            return Err(Error::Config {
                field: "selector".into(),
                reason: "needs at least one task".into(),
            });
        }
        Ok(match config {
            SelectorConfig::Bandit(c) => Self::Bandit {
                config: c.clone(),
                q: vec![0.0; n_tasks],
                q_surprise: vec![0.0; n_tasks],
            },
            SelectorConfig::Uniform(_) => Self::Uniform { n_tasks },
        })
    }

    /// Checks a deserialised state: settings, `n_tasks ≥ 1`, both value vectors of equal
    /// length, values finite and non-negative.
    ///
    /// # Errors
    /// [`Error::Config`] for bad settings, [`Error::State`] naming `selector` otherwise.
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: &str| {
            Err(Error::State {
                component: "selector".into(),
                reason: reason.into(),
            })
        };
        match self {
            Self::Uniform { n_tasks } if *n_tasks == 0 => bad("no tasks"),
            Self::Uniform { .. } => Ok(()),
            Self::Bandit {
                config,
                q,
                q_surprise,
            } => {
                config.validate()?;
                if q.is_empty() || q.len() != q_surprise.len() {
                    return bad("value vectors empty or of different lengths");
                }
                if q.iter()
                    .chain(q_surprise)
                    .any(|v| !(v.is_finite() && *v >= 0.0))
                {
                    return bad("values must be finite and non-negative");
                }
                Ok(())
            }
        }
    }

    /// Number of tasks.
    pub fn n_tasks(&self) -> usize {
        match self {
            Self::Bandit { q, .. } => q.len(),
            Self::Uniform { n_tasks } => *n_tasks,
        }
    }

    /// Selection probabilities `p^Π` (sum to 1).
    pub fn probabilities(&self) -> Vec<f64> {
        let k = self.n_tasks();
        match self {
            Self::Uniform { .. } => vec![1.0 / k as f64; k],
            Self::Bandit { config, .. } => {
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
        }
    }

    /// Action values `Q^Π` (`Q_lp + β^Π Q_s` with `decouple_rewards`; all zero for the
    /// uniform selector).
    pub fn values(&self) -> Vec<f64> {
        match self {
            Self::Bandit {
                config,
                q,
                q_surprise,
            } => (0..q.len())
                .map(|i| q[i] + config.surprise_weight * q_surprise.get(i).copied().unwrap_or(0.0))
                .collect(),
            Self::Uniform { n_tasks } => vec![0.0; *n_tasks],
        }
    }

    /// Draws the final task of the next rollout.
    pub fn select(&self, rng: &mut Rng) -> usize {
        rng.categorical(&self.probabilities())
    }

    /// Learns from one rollout (Eqs. S4–S5). No-op for the uniform selector.
    ///
    /// # Errors
    /// [`Error::Dimension`] if the vectors do not have one entry per task or the task is out
    /// of range; [`Error::NonFinite`] (naming `selector`) for a non-finite progress;
    /// [`Error::State`] from [`TaskSelector::validate`].
    pub fn observe(&mut self, obs: &SelectorObservation<'_>) -> Result<()> {
        self.validate()?;
        let k = self.n_tasks();
        for (what, got) in [
            ("selector: progress", obs.progress.len()),
            ("selector: surprised", obs.surprised.len()),
        ] {
            if got != k {
                return Err(Error::Dimension {
                    what: what.into(),
                    expected: k,
                    got,
                });
            }
        }
        if let Some(&bad) = std::iter::once(&obs.task)
            .chain(obs.subtasks)
            .find(|&&t| t >= k)
        {
            return Err(Error::Dimension {
                what: "selector: task index bound".into(),
                expected: k,
                got: bad,
            });
        }
        if obs.progress.iter().any(|p| !p.is_finite()) {
            return Err(Error::NonFinite {
                what: "selector: learning progress".into(),
            });
        }
        let Self::Bandit {
            config,
            q,
            q_surprise,
        } = self
        else {
            return Ok(());
        };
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::history::{History, HistoryConfig};

    /// Three tasks: 0 learnable (its success probability grows with its attempts), 1
    /// unsolvable (success by chance, 5 %), 2 already mastered (always succeeds). Returns the
    /// per-rollout probability vectors and the learnable task's success probability.
    fn run(cfg: &BanditConfig, rollouts: usize, seed: u64) -> (Vec<Vec<f64>>, Vec<f64>) {
        run_with(cfg, &HistoryConfig::default(), false, rollouts, seed)
    }

    /// [`run`], with `coin` a fourth task that succeeds with probability 0.5 whatever is done
    /// (the arena's unreliable object: its success rate is stalled).
    fn run_with(
        cfg: &BanditConfig,
        hist_cfg: &HistoryConfig,
        coin: bool,
        rollouts: usize,
        seed: u64,
    ) -> (Vec<Vec<f64>>, Vec<f64>) {
        let k = if coin { 4 } else { 3 };
        let mut sel = TaskSelector::new(&SelectorConfig::Bandit(cfg.clone()), k).unwrap();
        let mut hist = History::new(hist_cfg, k).unwrap();
        let mut rng = Rng::seed_from_u64(seed);
        let mut env_rng = Rng::seed_from_u64(seed + 1000);
        let (mut probs, mut skill) = (Vec::new(), Vec::new());
        for _ in 0..rollouts {
            let task = sel.select(&mut rng);
            // Task 0 improves by practice: success probability attempts/400, capped at 1.
            let p0 = (hist.attempts(0) as f64 / 400.0).min(1.0);
            let p = [p0, 0.05, 1.0, 0.5][task];
            let success = env_rng.bernoulli(p);
            hist.record(task, success);
            // Early on, the learnable task (contacts) and the random object (it moves by
            // itself before the forward model has learned that) show surprising events.
            let surprised = [
                task == 0 && hist.attempts(0) < 50,
                probs.len() < 60,
                false,
                false,
            ];
            sel.observe(&SelectorObservation {
                task,
                subtasks: &[],
                progress: hist.progresses(),
                surprised: &surprised[..k],
            })
            .unwrap();
            probs.push(sel.probabilities());
            skill.push(p0);
        }
        (probs, skill)
    }

    fn mean_prob(probs: &[Vec<f64>], range: std::ops::Range<usize>, task: usize) -> f64 {
        let n = range.len() as f64;
        probs[range].iter().map(|p| p[task]).sum::<f64>() / n
    }

    /// Run with Suppl. G's finite-difference LP (whose filling window gives the mastered task
    /// early attention, asserted below); the default LP is asserted in
    /// [`stalled_coin_task_loses_attention`].
    #[test]
    fn attention_goes_to_the_learnable_task_while_it_improves() {
        for seed in 0..3 {
            let paper = HistoryConfig::paper(50);
            let (probs, skill) = run_with(&BanditConfig::default(), &paper, false, 700, seed);
            // The phase in which task 0 is improving: success probability in [0.2, 0.8].
            let start = skill.iter().position(|&p| p >= 0.2).unwrap();
            let end = skill.iter().position(|&p| p >= 0.8).unwrap();
            let learn = mean_prob(&probs, start..end, 0);
            let random = mean_prob(&probs, start..end, 1);
            let mastered = mean_prob(&probs, start..end, 2);
            eprintln!(
                "seed {seed}: improving phase {start}..{end}: p(learnable) {learn:.3}, \
                 p(random) {random:.3}, p(mastered) {mastered:.3}"
            );
            assert!(learn > 0.6, "learnable task got {learn:.3}");
            assert!(learn > 3.0 * random && learn > 3.0 * mastered);
            // The mastered task's window is full after its first ~50 attempts: from then on
            // its progress is 0 and its probability decays towards the floor ε/K (its `Q` only
            // decays when it is attempted, so slowly).
            // The unsolvable task got attention from its early surprises, then lost it.
            let early_random = mean_prob(&probs, 0..60, 1);
            eprintln!("seed {seed}: p(random) in the first 60 rollouts {early_random:.3}");
            assert!(random < 0.5 * early_random);
            let early_mastered = mean_prob(&probs, 0..30, 2);
            eprintln!("seed {seed}: p(mastered) in the first 30 rollouts {early_mastered:.3}");
            assert!(mastered < 0.1, "mastered task kept {mastered:.3}");
            assert!(mastered < 0.5 * early_mastered);
        }
    }

    /// Updating only the attempted arm (the other reading of S4–S5): surprises outside the
    /// final task never reach Π, and a stale `Q` decays only when its task is drawn. Measured
    /// for `docs/components.md`; it still concentrates on the learnable task.
    #[test]
    fn attempted_arm_only_variant() {
        let cfg = BanditConfig {
            decouple_rewards: false,
            update_all_arms: false,
            ..BanditConfig::default()
        };
        for seed in 0..3 {
            let (probs, skill) = run(&cfg, 700, seed);
            let start = skill.iter().position(|&p| p >= 0.2).unwrap();
            let end = skill.iter().position(|&p| p >= 0.8).unwrap();
            let [learn, random, mastered] = [0, 1, 2].map(|k| mean_prob(&probs, start..end, k));
            let early_random = mean_prob(&probs, 0..60, 1);
            eprintln!(
                "attempted-only seed {seed}: improving phase {start}..{end}: p(learnable) \
                 {learn:.3}, p(random) {random:.3} (first 60: {early_random:.3}), p(mastered) \
                 {mastered:.3}"
            );
            assert!(learn > 0.6 && learn > 3.0 * random && learn > 3.0 * mastered);
        }
    }

    /// Probabilities of the 4-task run: (improving phase range, its mean p per task, mean p
    /// per task over the last 1000 rollouts). `None` if task 0 never reached 0.8.
    type Phases = (std::ops::Range<usize>, [f64; 4], [f64; 4]);
    fn phases(cfg: &BanditConfig, hist: &HistoryConfig, seed: u64) -> Option<Phases> {
        let (probs, skill) = run_with(cfg, hist, true, 3000, seed);
        let start = skill.iter().position(|&p| p >= 0.2)?;
        let end = skill.iter().position(|&p| p >= 0.8)?;
        let during = [0, 1, 2, 3].map(|k| mean_prob(&probs, start..end, k));
        let last = [0, 1, 2, 3].map(|k| mean_prob(&probs, 2000..3000, k));
        Some((start..end, during, last))
    }

    /// The review's case: a fourth task stuck at success probability 0.5. Its success rate is
    /// stalled, so it must lose attention to the learnable task while that one improves, and
    /// must not take over once nothing progresses any more.
    #[test]
    fn stalled_coin_task_loses_attention() {
        for seed in 0..8 {
            let (range, during, last) =
                phases(&BanditConfig::default(), &HistoryConfig::default(), seed)
                    .expect("the learnable task must reach 0.8 within 3000 rollouts");
            let [learn, random, mastered, coin] = during;
            eprintln!(
                "coin seed {seed}: improving phase {range:?}: p = {during:.3?}; last 1000: \
                 p = {last:.3?}"
            );
            assert!(learn > 0.6, "learnable task got {learn:.3}");
            assert!(learn > 3.0 * random && learn > 3.0 * mastered && learn > 3.0 * coin);
            assert!(
                coin < 0.15,
                "the 50 % task kept {coin:.3} while the other improved"
            );
            assert!(
                last[3] < 0.6,
                "the 50 % task took {:.3} at the end",
                last[3]
            );
        }
    }

    /// Why the default is not Suppl. G's finite difference with the coupled update: the 50 %
    /// task earns `E|ρ| = 1/(2Z)` per attempt from outcome noise alone and Π locks onto it.
    #[test]
    fn finite_difference_lp_locks_onto_the_coin_task() {
        let coupled = BanditConfig {
            decouple_rewards: false,
            zero_below: 0.0,
            ..BanditConfig::default()
        };
        let paper = HistoryConfig::paper(50);
        for (name, cfg) in [
            ("coupled", &coupled),
            ("decoupled", &BanditConfig::default()),
        ] {
            let mut coins = Vec::new();
            for seed in 0..3 {
                let (probs, _) = run_with(cfg, &paper, true, 3000, seed);
                coins.push(mean_prob(&probs, 2000..3000, 3));
            }
            eprintln!("finite difference, {name}: p(coin) over the last 1000 = {coins:.3?}");
            assert!(coins.iter().all(|&c| c > 0.5), "{name}: {coins:?}");
        }
    }

    #[test]
    fn uniform_selector_is_uniform_and_ignores_outcomes() {
        let cfg: SelectorConfig = serde_json::from_str(r#"{"kind":"uniform"}"#).unwrap();
        let mut sel = TaskSelector::new(&cfg, 4).unwrap();
        sel.observe(&SelectorObservation {
            task: 1,
            subtasks: &[],
            progress: &[0.0, 1.0, 0.0, 0.0],
            surprised: &[true; 4],
        })
        .unwrap();
        assert_eq!(sel.probabilities(), vec![0.25; 4]);
        assert!(serde_json::from_str::<SelectorConfig>(r#"{"kind":"uniform","x":1}"#).is_err());
        assert!(
            serde_json::from_str::<SelectorConfig>(r#"{"kind":"bandit","alpah":0.1}"#).is_err()
        );
        let b: SelectorConfig =
            serde_json::from_str(r#"{"kind":"bandit","additive_floor":0.1}"#).unwrap();
        assert_eq!(
            b,
            SelectorConfig::Bandit(BanditConfig {
                additive_floor: 0.1,
                ..BanditConfig::default()
            })
        );
    }

    #[test]
    fn original_variant_normalizes_lp_and_updates_all_arms() {
        let cfg = SelectorConfig::Bandit(BanditConfig {
            lp_scale: LpScale::Normalized,
            update_all_arms: true,
            additive_floor: 0.1,
            zero_below: 1e-3,
            surprise_weight: 0.1,
            ..BanditConfig::default()
        });
        let mut sel = TaskSelector::new(&cfg, 3).unwrap();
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
        let mut a = TaskSelector::new(&SelectorConfig::default(), 3).unwrap();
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
        let mut b: TaskSelector =
            serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
        assert_eq!(a, b);
        let mut rb = Rng::from_state(&rng.state());
        for _ in 0..50 {
            assert_eq!(a.select(&mut rng), b.select(&mut rb));
        }
        let obs = SelectorObservation {
            task: 0,
            subtasks: &[],
            progress: &[f64::NAN, 0.0, 0.0],
            surprised: &[false; 3],
        };
        let err = a.observe(&obs).unwrap_err().to_string();
        assert!(err.contains("selector"), "{err}");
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
    fn corrupt_state_is_an_error() {
        let good = TaskSelector::new(&SelectorConfig::default(), 3).unwrap();
        good.validate().unwrap();
        let json = serde_json::to_value(&good).unwrap();
        let mut short = json.clone();
        short["q_surprise"] = serde_json::json!([0.0]);
        let mut negative = json.clone();
        negative["q"][0] = (-1.0).into();
        let mut alpha = json;
        alpha["config"]["alpha"] = 2.0.into();
        for bad in [short, negative, alpha] {
            let mut sel: TaskSelector = serde_json::from_value(bad).unwrap();
            assert!(sel.validate().is_err());
            let obs = SelectorObservation {
                task: 0,
                subtasks: &[],
                progress: &[0.0; 3],
                surprised: &[false; 3],
            };
            assert!(sel.observe(&obs).is_err());
        }
        let u: TaskSelector = serde_json::from_str(r#"{"kind":"uniform","n_tasks":0}"#).unwrap();
        assert!(u.validate().is_err());
    }

    /// The measurement behind the defaults (`docs/components.md`): half window `h`,
    /// shrinkage `c`, decoupled or coupled updates, 4-task run, 8 seeds. The default must have
    /// the lowest worst-seed p(coin) while the learnable task improves; a seed in which the
    /// learnable task never reaches 0.8 within 3000 rollouts counts as p(coin) = 1.
    #[test]
    fn lp_estimator_and_update_alternatives() {
        use crate::history::{ProgressConfig, WindowedDifferenceConfig};
        let coupled = BanditConfig {
            decouple_rewards: false,
            ..BanditConfig::default()
        };
        let mut worst = Vec::new();
        for (h, c) in [(25usize, 0.0), (50, 0.0), (100, 0.0), (50, 2.0), (100, 2.0)] {
            let hist = HistoryConfig {
                progress: ProgressConfig::WindowedDifference(WindowedDifferenceConfig {
                    half_window: h,
                    significance: c,
                }),
                ..HistoryConfig::default()
            };
            for (name, cfg) in [
                ("decoupled", BanditConfig::default()),
                ("coupled", coupled.clone()),
            ] {
                let mut cells = Vec::new();
                let mut max_coin = 0.0f64;
                for seed in 0..8 {
                    match phases(&cfg, &hist, seed) {
                        Some((_, d, l)) => {
                            cells.push(format!("{:.2}/{:.2}|{:.2}", d[0], d[3], l[3]));
                            max_coin = max_coin.max(d[3]);
                        }
                        None => {
                            cells.push("never".into());
                            max_coin = 1.0;
                        }
                    }
                }
                eprintln!(
                    "h {h}, c {c}, {name}: p(learnable)/p(coin) improving | p(coin) last 1000: {}",
                    cells.join("  ")
                );
                worst.push(((h, c, name), max_coin));
            }
        }
        let default = worst
            .iter()
            .find(|(k, _)| *k == (100, 2.0, "decoupled"))
            .map(|w| w.1)
            .unwrap();
        for (k, w) in &worst {
            if *k != (100, 2.0, "decoupled") {
                assert!(
                    default < *w,
                    "{k:?}: worst p(coin) {w:.3} vs default {default:.3}"
                );
            }
        }
    }
}
