//! Surprise (component \[8\] of Fig. 2; paper Suppl. G, Eqs. S13–S14): when the forward
//! model's prediction error of a goal space jumps, something happened there that the agent's
//! own motion does not explain (a pickup, a push, a contact).
//!
//! The seam is the trait [`SurpriseRule`]; [`SurpriseConfig`]'s `kind` picks the
//! implementation in one place, [`build`]:
//! - [`DerivativeSurprise`] (kind `derivative`, the paper's; `robust_derivative`, ours): per
//!   rollout, fit `μ_i, σ_i` of `ė_i(t) = e_i(t) − e_i(t−1)` and flag `surprise_i(t) = 1` if
//!   `|ė_i(t)| > μ_i + 5 σ_i`. A contact makes `e` jump up and back down, so both `ė` steps
//!   (`t` and `t + 1`) fire; smooth motion has a smooth error and fires none.
//!   **Short rollouts can hardly fire:** `μ, σ` come from the same `n = T − 1` derivatives as
//!   the spike, so a contact's pair `±X` alone gives `σ ≈ X √(2/n)`, and `X > 5σ` needs
//!   `n > 50` steps (a single spike needs `n > ~27`). A rollout that ends at its first contact
//!   after 30 steps never reports it. The robust variant uses the median and the MAD instead,
//!   which one spike does not move.
//! - [`RunningErrorSurprise`] (kind `running_error`, the original's, `docs/original.md` §8):
//!   per dimension, `|ŝ_{t+1,d} − s_{t+1,d}| ≥ μ_d + 5 σ_d` with all-time running statistics
//!   of the absolute error over the training batches, no surprise during a burn-in, task flag
//!   = any of its dimensions.
//! - [`NoSurprise`] (kind `off`): the `no-surprise` ablation.
//!
//! A rule judges a rollout with the model before the model trains on it
//! ([`ForwardModel::surprise`] is `&self`), so each rollout is judged by a model that has not
//! yet seen it. A program can put its own rule into a model with
//! [`ForwardModel::set_surprise_rule`].

use serde::{Deserialize, Serialize};

use super::{ForwardModel, STD_FLOOR, check_finite};
use crate::error::{Error, Result};
use crate::rollout_record::{Rollout, Surprise};

/// How surprise is computed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SurpriseConfig {
    /// Eqs. S13–S14 (paper): the error's derivative against a per-rollout Gaussian.
    Derivative {
        /// Width of the confidence interval in σ. Paper: 5.
        sigmas: f64,
        /// Smallest `|ė_i(t)|` that can count as a surprise, in units of `δ_i²` (the squared
        /// success radius of the goal space's task, [`ForwardModel::goal_scales`]); ours, not
        /// the paper's (which is 0). With a well-trained model the per-rollout `ė` of a
        /// smoothly moving coordinate is heavy-tailed (a difference of squared small errors),
        /// so `|ė| > μ + 5σ` alone fired 1–2 times per 400 smooth steps in our test at error
        /// jumps of ~0.003 m² (arena, δ = 1 m); a contact moves an object by far more than
        /// 0.1 δ (`ė ≥ 0.01 δ²`). Default 0.01: 0.01 m² in the arena as before, 0.000225 in a
        /// world of δ = 0.15 (`docs/components.md`, "Scales").
        min_jump: f64,
        /// No surprise before this many [`ForwardModel::update`] calls (training cycles);
        /// ours, after the original's burn-in (49 rollouts per worker, about 10 cycles), not
        /// the paper's (0, the default, also for stored configs without the key). Why it may
        /// matter: in `cwyc` seed 0 (`3bad55b`) the untrained model of cycles 1–3 flagged the
        /// locked heavy object 5 times, the random object 13 and locomotion 18, nothing after;
        /// the 3 `tool → heavy` positives those flags made stay in G's positive buffer, and a
        /// fresh G trained on the run's first 16 `tool → heavy` positives for 50 updates ends
        /// 2.19 from the heavy object with them and 0.04 without them
        /// (`docs/results.md`).
        #[serde(default)]
        burn_in_updates: u64,
        /// How a rollout too short for the Gaussian is judged. `μ, σ` come from the same
        /// `n` derivatives as a contact's pair `±X`, so `σ ≥ X √(2/n)` and `X > sigmas · σ`
        /// needs `n > 2 · sigmas²` (50 at the paper's 5): below that the rule cannot flag a
        /// contact at all. `robust` (ours, the default) judges those rollouts with the median
        /// and MAD of [`SurpriseConfig::RobustDerivative`] (also for stored configs without
        /// the key); `gaussian` keeps S13–S14 as written. No arena rollout of any of our
        /// runs was that short (the shortest of 24 runs' ≈ 1.2·10⁵ had 65 steps), so the arena
        /// is unchanged; in the point-mass world (25-step episodes) recall went from 0 to
        /// ≥ 0.9 (`docs/components.md`, "Scales").
        #[serde(default)]
        short_rollouts: ShortRollouts,
    },
    /// Eqs. S13–S14 with robust statistics (ours): `|ė_i(t) − med| > max(sigmas · 1.4826 ·
    /// MAD, min_jump)` with the median and median absolute deviation of this rollout's `ė_i`,
    /// so a spike does not widen its own interval and short rollouts can fire (module docs).
    /// `min_jump` matters more here: on a resting object most `ė` are 0 and the MAD is 0.
    RobustDerivative {
        /// Width in (MAD-estimated) σ. Ours: 5, as the paper's Gaussian rule.
        sigmas: f64,
        /// As in [`SurpriseConfig::Derivative`]. Default 0.01.
        min_jump: f64,
        /// As in [`SurpriseConfig::Derivative`]. Default 0.
        #[serde(default)]
        burn_in_updates: u64,
    },
    /// The original: absolute error against all-time running statistics per dimension.
    RunningError {
        /// Width in σ. Original: 5 (`surprise_std_scaling`).
        sigmas: f64,
        /// No surprise before this many [`ForwardModel::update`] calls (training cycles).
        /// Original: 49 (50 rollouts per worker, one per cycle).
        burn_in_updates: u64,
    },
    /// No surprise at all (the `no-surprise` ablation, the original's `woSurprises`). A struct variant so that stray keys
    /// are rejected (a unit variant would accept them).
    Off {},
}

impl Default for SurpriseConfig {
    fn default() -> Self {
        Self::Derivative {
            sigmas: 5.0,
            min_jump: 0.01,
            burn_in_updates: 0,
            short_rollouts: ShortRollouts::default(),
        }
    }
}

/// How the derivative rule judges a rollout with at most `2 · sigmas²` derivatives
/// ([`SurpriseConfig::Derivative`]'s `short_rollouts`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShortRollouts {
    /// The median and MAD ([`robust_derivative_surprise`]); ours, default.
    #[default]
    Robust,
    /// The Gaussian of S13–S14 as written (which cannot flag a contact's pair there).
    Gaussian,
}

impl SurpriseConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming `forward_model.surprise.sigmas` unless it is positive.
    pub fn validate(&self) -> Result<()> {
        match self {
            Self::Derivative { sigmas, .. }
            | Self::RobustDerivative { sigmas, .. }
            | Self::RunningError { sigmas, .. }
                if !(sigmas.is_finite() && *sigmas > 0.0) =>
            {
                Err(Error::Config {
                    field: "forward_model.surprise.sigmas".into(),
                    reason: "must be positive".into(),
                })
            }
            _ => Ok(()),
        }
    }
}

/// The rule `config` names. The one place where the `kind` is matched.
///
/// # Errors
/// [`Error::Config`] for invalid settings.
pub fn build(config: &SurpriseConfig) -> Result<Box<dyn SurpriseRule>> {
    config.validate()?;
    Ok(match *config {
        SurpriseConfig::Derivative {
            sigmas,
            min_jump,
            burn_in_updates,
            short_rollouts,
        } => Box::new(DerivativeSurprise {
            sigmas,
            min_jump,
            burn_in_updates,
            robust: false,
            short_rollouts,
        }),
        SurpriseConfig::RobustDerivative {
            sigmas,
            min_jump,
            burn_in_updates,
        } => Box::new(DerivativeSurprise {
            sigmas,
            min_jump,
            burn_in_updates,
            robust: true,
            short_rollouts: ShortRollouts::Robust,
        }),
        SurpriseConfig::RunningError {
            sigmas,
            burn_in_updates,
        } => Box::new(RunningErrorSurprise {
            sigmas,
            burn_in_updates,
        }),
        SurpriseConfig::Off {} => Box::new(NoSurprise),
    })
}

/// A surprise rule: which steps of a rollout surprised the forward model, per goal space.
pub trait SurpriseRule: std::fmt::Debug + Send + Sync {
    /// The implementation's name, recorded in checkpoints so that a state is restored only
    /// into the implementation that wrote it (the built-in ones give their config `kind`; by
    /// default the type's path).
    fn name(&self) -> &str {
        std::any::type_name::<Self>()
    }

    /// The surprise mask `T × K` of rollout `r` (checked against the model's widths) under
    /// `model`, which has not yet trained on it: its prediction errors
    /// ([`ForwardModel::errors`]), its number of updates, its error statistics.
    ///
    /// # Errors
    /// The model's errors; [`Error::NonFinite`] naming `forward_model` for a non-finite
    /// prediction error.
    fn surprise(&self, model: &ForwardModel, r: &Rollout) -> Result<Surprise>;

    /// Whether the model must keep all-time statistics of its absolute training errors
    /// ([`ForwardModel::error_statistics`]) for this rule; they cost a pass over every
    /// training batch, so only rules that read them ask.
    fn keeps_error_statistics(&self) -> bool {
        false
    }
}

/// Eqs. S13–S14 (paper), or with the median and MAD (ours): the error's derivative against
/// this rollout's own statistics, per goal space ([`SurpriseConfig::Derivative`],
/// [`SurpriseConfig::RobustDerivative`]).
#[derive(Clone, Debug, PartialEq)]
pub struct DerivativeSurprise {
    /// Width of the interval in σ (paper 5).
    pub sigmas: f64,
    /// Smallest `|ė|` that can count, in units of the goal space's scale² (its task's δ²,
    /// [`ForwardModel::goal_scales`]; ours; paper 0).
    pub min_jump: f64,
    /// No surprise before this many model updates (ours; paper 0).
    pub burn_in_updates: u64,
    /// Median and MAD instead of mean and standard deviation.
    pub robust: bool,
    /// With `robust` off: how a rollout of at most `2 · sigmas²` derivatives is judged.
    pub short_rollouts: ShortRollouts,
}

impl SurpriseRule for DerivativeSurprise {
    fn name(&self) -> &str {
        if self.robust {
            "robust_derivative"
        } else {
            "derivative"
        }
    }

    fn surprise(&self, model: &ForwardModel, r: &Rollout) -> Result<Surprise> {
        let (t, k) = (r.len(), model.goal_spaces().len());
        let mut mask = Surprise::none(t, k);
        if model.updates() < self.burn_in_updates {
            return Ok(mask);
        }
        let (e, _) = model.errors(r)?;
        check_finite(&e)?;
        for i in 0..k {
            let series: Vec<f64> = (0..t).map(|s| f64::from(e[s * k + i])).collect();
            // `min_jump` is in units of the goal space's scale² (its task's δ²).
            let scale = model.goal_scales().get(i).copied().unwrap_or(1.0);
            let min_jump = self.min_jump * scale * scale;
            // `t` errors give `t − 1` derivatives; the Gaussian needs more than 2·sigmas².
            let short = (t.saturating_sub(1) as f64) <= 2.0 * self.sigmas * self.sigmas;
            let fired = if self.robust || (short && self.short_rollouts == ShortRollouts::Robust) {
                robust_derivative_surprise(&series, self.sigmas, min_jump)
            } else {
                derivative_surprise(&series, self.sigmas, min_jump)
            };
            for s in fired {
                mask.set(s, i, true);
            }
        }
        Ok(mask)
    }
}

/// The original's rule: the absolute error of each dimension against all-time running
/// statistics of the training errors ([`SurpriseConfig::RunningError`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RunningErrorSurprise {
    /// Width in σ (original 5).
    pub sigmas: f64,
    /// No surprise before this many model updates (original 49).
    pub burn_in_updates: u64,
}

impl SurpriseRule for RunningErrorSurprise {
    fn name(&self) -> &str {
        "running_error"
    }

    fn surprise(&self, model: &ForwardModel, r: &Rollout) -> Result<Surprise> {
        let (t, k) = (r.len(), model.goal_spaces().len());
        let mut mask = Surprise::none(t, k);
        let stats = model.error_statistics();
        if model.updates() < self.burn_in_updates || stats.count() == 0.0 {
            return Ok(mask);
        }
        let (_, abs) = model.errors(r)?;
        check_finite(&abs)?;
        let n = model.obs_dim();
        for s in 0..t {
            for (i, g) in model.goal_spaces().iter().enumerate() {
                let hit = g.indices.iter().any(|&d| {
                    let thr = stats.mean(d) + self.sigmas * stats.std(d, STD_FLOOR);
                    f64::from(abs[s * n + d]) >= thr
                });
                mask.set(s, i, hit);
            }
        }
        Ok(mask)
    }

    fn keeps_error_statistics(&self) -> bool {
        true
    }
}

/// No surprise at all ([`SurpriseConfig::Off`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoSurprise;

impl SurpriseRule for NoSurprise {
    fn name(&self) -> &str {
        "off"
    }

    fn surprise(&self, model: &ForwardModel, r: &Rollout) -> Result<Surprise> {
        Ok(Surprise::none(r.len(), model.goal_spaces().len()))
    }
}

/// Eqs. S13–S14 on one error series `e(0..T)`: the steps `t ≥ 1` with
/// `|e(t) − e(t−1)| > max(μ + sigmas·σ, min_jump)`, where `μ, σ` are the mean and (population) standard
/// deviation of the derivative over this series. Returns nothing for fewer than 3 steps or a
/// constant derivative (`σ = 0`).
pub fn derivative_surprise(e: &[f64], sigmas: f64, min_jump: f64) -> Vec<usize> {
    if e.len() < 3 {
        return Vec::new();
    }
    let d: Vec<f64> = e.windows(2).map(|w| w[1] - w[0]).collect();
    let n = d.len() as f64;
    let mu = d.iter().sum::<f64>() / n;
    let sigma = (d.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / n).sqrt();
    if sigma <= 0.0 {
        return Vec::new();
    }
    d.iter()
        .enumerate()
        .filter(|(_, x)| x.abs() > (mu + sigmas * sigma).max(min_jump))
        .map(|(i, _)| i + 1)
        .collect()
}

/// The robust variant of [`derivative_surprise`]: the steps `t ≥ 1` with
/// `|ė(t) − med(ė)| > max(sigmas · 1.4826 · MAD(ė), min_jump)`. Returns nothing for fewer than
/// 3 steps.
pub fn robust_derivative_surprise(e: &[f64], sigmas: f64, min_jump: f64) -> Vec<usize> {
    if e.len() < 3 {
        return Vec::new();
    }
    let d: Vec<f64> = e.windows(2).map(|w| w[1] - w[0]).collect();
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let m = v.len() / 2;
        if v.len() % 2 == 1 {
            v[m]
        } else {
            0.5 * (v[m - 1] + v[m])
        }
    };
    let med = median(&mut d.clone());
    let mad = median(&mut d.iter().map(|x| (x - med).abs()).collect());
    let bound = (sigmas * 1.4826 * mad).max(min_jump);
    d.iter()
        .enumerate()
        .filter(|(_, x)| (*x - med).abs() > bound)
        .map(|(i, _)| i + 1)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::forward_model::ForwardModelConfig;
    use crate::rng::Rng;
    use crate::test_support::{goal_spaces, locomotion_rollout};

    /// A rule of our own: every step surprising in the first goal space.
    #[derive(Debug)]
    struct EveryStep;

    impl SurpriseRule for EveryStep {
        fn surprise(&self, model: &ForwardModel, r: &Rollout) -> Result<Surprise> {
            let mut mask = Surprise::none(r.len(), model.goal_spaces().len());
            for t in 0..r.len() {
                mask.set(t, 0, true);
            }
            Ok(mask)
        }
    }

    #[test]
    fn an_own_rule_plugs_into_the_model() {
        let cfg = ForwardModelConfig {
            surprise: SurpriseConfig::Off {},
            ..ForwardModelConfig::default()
        };
        let mut rng = Rng::seed_from_u64(0);
        let mut fm = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut rng).unwrap();
        let r = locomotion_rollout(vec![0.5; 11 * 16], vec![0.1; 10 * 2], 10);
        assert_eq!(fm.surprise(&r).unwrap().count(0), 0);
        fm.set_surprise_rule(Box::new(EveryStep));
        assert_eq!(fm.surprise(&r).unwrap().count(0), 10);
        // It stays through a restore and a refused config.
        let state = fm.state().unwrap();
        fm.restore(state).unwrap();
        let bad = SurpriseConfig::Derivative {
            sigmas: -1.0,
            min_jump: 0.0,
            burn_in_updates: 0,
            short_rollouts: ShortRollouts::Gaussian,
        };
        assert!(fm.set_surprise_config(bad).is_err());
        assert_eq!(fm.surprise(&r).unwrap().count(0), 10);
        // A rollout of another width never reaches the rule.
        let mut narrow = r.clone().into_parts();
        narrow.obs_dim = 8;
        narrow.observations.truncate(11 * 8);
        let narrow = crate::Rollout::new(narrow).unwrap();
        assert!(matches!(fm.surprise(&narrow), Err(Error::Dimension { .. })));
        // The configured rules, by kind.
        assert!(
            build(&SurpriseConfig::RunningError {
                sigmas: 5.0,
                burn_in_updates: 0
            })
            .unwrap()
            .keeps_error_statistics()
        );
        assert!(
            !build(&SurpriseConfig::default())
                .unwrap()
                .keeps_error_statistics()
        );
    }

    #[test]
    fn derivative_rule_on_series() {
        let mut e: Vec<f64> = (0..100).map(|t| 0.01 * (t as f64 * 0.3).sin()).collect();
        assert!(derivative_surprise(&e, 5.0, 0.0).is_empty());
        e[40] += 1.0;
        assert_eq!(derivative_surprise(&e, 5.0, 0.0), vec![40, 41]);
        assert!(derivative_surprise(&e, 5.0, 2.0).is_empty());
        assert!(derivative_surprise(&[1.0, 2.0, 3.0, 4.0], 5.0, 0.0).is_empty());
    }

    /// The Gaussian rule cannot flag a contact in a 30-step rollout (`σ ≈ X √(2/n)`); the
    /// median/MAD rule can, and stays quiet on the smooth part.
    #[test]
    fn robust_derivative_fires_in_short_rollouts() {
        for n in [20usize, 30, 45, 100] {
            let mut e: Vec<f64> = (0..n).map(|t| 0.01 * (t as f64 * 0.3).sin()).collect();
            let smooth = e.clone();
            e[n / 2] += 1.0;
            let gauss = derivative_surprise(&e, 5.0, 0.01);
            let robust = robust_derivative_surprise(&e, 5.0, 0.01);
            eprintln!("{n} steps: gaussian {gauss:?}, robust {robust:?}");
            assert_eq!(robust, vec![n / 2, n / 2 + 1]);
            assert!(robust_derivative_surprise(&smooth, 5.0, 0.01).is_empty());
            if n <= 45 {
                assert!(gauss.is_empty(), "{n}: {gauss:?}");
            } else {
                assert_eq!(gauss, vec![n / 2, n / 2 + 1]);
            }
        }
        // A resting object: MAD 0, only `min_jump` guards.
        let mut rest = vec![0.5; 30];
        assert!(robust_derivative_surprise(&rest, 5.0, 0.01).is_empty());
        rest[10] = 0.505;
        assert!(robust_derivative_surprise(&rest, 5.0, 0.01).is_empty());
        let cfg: SurpriseConfig =
            serde_json::from_str(r#"{"kind":"robust_derivative","sigmas":5,"min_jump":0.01}"#)
                .unwrap();
        assert!(matches!(cfg, SurpriseConfig::RobustDerivative { .. }));
    }
}
