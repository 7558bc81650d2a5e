//! Task selector Π (component \[3\] of Fig. 2; paper Suppl. A.3): picks the final task of each
//! rollout.
//!
//! The seam is the trait [`TaskSelector`]; its implementations live in their own files:
//! - [`LearningProgressBandit`] (`bandit.rs`): the non-stationary bandit of Suppl. A.3,
//!   Eqs. S4–S5 (CWYC);
//! - [`UniformSelector`] (`uniform.rs`): every task with probability `1/K` (the SAC baseline
//!   and the selector ablation).
//!
//! [`SelectorConfig`]'s `kind` picks the implementation in one place, [`build`]. A program that
//! wants its own selector implements the trait and puts a `Box<dyn TaskSelector>` where the
//! agent keeps its selector; the loop only calls the trait's methods. A checkpoint holds what
//! [`TaskSelector::state`] returns (learned values only, never the settings): resuming builds
//! the selector from the config again and hands it the state ([`TaskSelector::restore`]).

mod bandit;
mod uniform;

use serde::{Deserialize, Serialize};

pub use bandit::{BanditConfig, LearningProgressBandit, LpScale};
pub use uniform::{UniformConfig, UniformSelector};

use crate::error::{Error, Result};
use crate::rng::Rng;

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

/// The selector `config` names, for `n_tasks` tasks, in its initial state (the bandit at
/// `Q = 0`, which selects uniformly). The one place where the `kind` is matched.
///
/// # Errors
/// [`Error::Config`] for invalid settings or `n_tasks == 0`.
pub fn build(config: &SelectorConfig, n_tasks: usize) -> Result<Box<dyn TaskSelector>> {
    Ok(match config {
        SelectorConfig::Bandit(c) => Box::new(LearningProgressBandit::new(c, n_tasks)?),
        SelectorConfig::Uniform(_) => Box::new(UniformSelector::new(n_tasks)?),
    })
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

impl SelectorObservation<'_> {
    /// Checks the observation against `n_tasks` tasks: one progress and one surprise flag per
    /// task, task indices in range, progress finite. Every implementation calls it first.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a wrong length or an index out of range, [`Error::NonFinite`]
    /// (naming `selector`) for a non-finite progress.
    pub fn check(&self, n_tasks: usize) -> Result<()> {
        for (what, got) in [
            ("selector: progress", self.progress.len()),
            ("selector: surprised", self.surprised.len()),
        ] {
            if got != n_tasks {
                return Err(Error::Dimension {
                    what: what.into(),
                    expected: n_tasks,
                    got,
                });
            }
        }
        if let Some(&bad) = std::iter::once(&self.task)
            .chain(self.subtasks)
            .find(|&&t| t >= n_tasks)
        {
            return Err(Error::Dimension {
                what: "selector: task index bound".into(),
                expected: n_tasks,
                got: bad,
            });
        }
        if self.progress.iter().any(|p| !p.is_finite()) {
            return Err(Error::NonFinite {
                what: "selector: learning progress".into(),
            });
        }
        Ok(())
    }
}

/// A task selector Π: a distribution over the final task of the next rollout that learns
/// from the outcome of each rollout.
pub trait TaskSelector: std::fmt::Debug + Send + Sync {
    /// The implementation's name, recorded in checkpoints so that a state is restored only
    /// into the implementation that wrote it (the built-in ones give their config `kind`; by
    /// default the type's path).
    fn name(&self) -> &str {
        std::any::type_name::<Self>()
    }

    /// Number of tasks.
    fn n_tasks(&self) -> usize;

    /// Selection probabilities `p^Π` (one per task, summing to 1).
    fn probabilities(&self) -> Vec<f64>;

    /// The values behind the probabilities (`Q^Π` for the bandit), logged beside them; zeros
    /// for a selector that learns none.
    fn values(&self) -> Vec<f64> {
        vec![0.0; self.n_tasks()]
    }

    /// Draws the final task of the next rollout from [`TaskSelector::probabilities`].
    fn select(&self, rng: &mut Rng) -> usize {
        rng.categorical(&self.probabilities())
    }

    /// Learns from one rollout.
    ///
    /// # Errors
    /// As [`SelectorObservation::check`]; an implementation's own errors.
    fn observe(&mut self, obs: &SelectorObservation<'_>) -> Result<()>;

    /// The learned values, for a checkpoint (not the settings: those come from the config).
    ///
    /// # Errors
    /// [`Error::State`] if the values cannot be written (a non-finite value).
    fn state(&self) -> Result<serde_json::Value>;

    /// Replaces the learned values by a checkpoint's, after checking that they fit this
    /// selector (task count, finite values).
    ///
    /// # Errors
    /// [`Error::State`] naming `selector`; the selector is unchanged then.
    fn restore(&mut self, state: &serde_json::Value) -> Result<()>;

    /// A boxed copy (the agent is cloned for evaluation).
    fn box_clone(&self) -> Box<dyn TaskSelector>;
}

impl Clone for Box<dyn TaskSelector> {
    fn clone(&self) -> Self {
        self.box_clone()
    }
}

/// The error of a state that does not fit.
pub(crate) fn bad_state(reason: impl Into<String>) -> Error {
    Error::State {
        component: "selector".into(),
        reason: reason.into(),
    }
}

/// The error of `n_tasks == 0`.
pub(crate) fn no_tasks() -> Error {
    Error::Config {
        field: "selector".into(),
        reason: "needs at least one task".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_kind_picks_the_implementation_and_rejects_stray_keys() {
        let cfg: SelectorConfig = serde_json::from_str(r#"{"kind":"uniform"}"#).unwrap();
        assert_eq!(build(&cfg, 4).unwrap().probabilities(), vec![0.25; 4]);
        assert!(serde_json::from_str::<SelectorConfig>(r#"{"kind":"uniform","x":1}"#).is_err());
        assert!(
            serde_json::from_str::<SelectorConfig>(r#"{"kind":"bandit","alpah":0.1}"#).is_err()
        );
        let b: SelectorConfig =
            serde_json::from_str(r#"{"kind":"bandit","additive_floor":0.2}"#).unwrap();
        assert_eq!(
            b,
            SelectorConfig::Bandit(BanditConfig {
                additive_floor: 0.2,
                ..BanditConfig::default()
            })
        );
        for cfg in [SelectorConfig::default(), cfg] {
            let err = build(&cfg, 0).unwrap_err().to_string();
            assert!(err.contains("at least one task"), "{err}");
        }
        let bad = SelectorConfig::Bandit(BanditConfig {
            alpha: 2.0,
            ..BanditConfig::default()
        });
        let err = build(&bad, 3).unwrap_err().to_string();
        assert!(err.contains("selector.alpha"), "{err}");
        // The range is printed as people write it (not f64::MIN_POSITIVE's 300-odd digits).
        for alpha in [f64::NAN, 0.0, -1.0, f64::INFINITY] {
            let bad = SelectorConfig::Bandit(BanditConfig {
                alpha,
                ..BanditConfig::default()
            });
            let err = build(&bad, 3).unwrap_err().to_string();
            assert!(
                err.contains("selector.alpha") && err.contains("(0, 1]") && err.len() < 120,
                "{err}"
            );
        }
    }

    #[test]
    fn observations_that_do_not_fit_are_errors() {
        for cfg in [
            SelectorConfig::default(),
            SelectorConfig::Uniform(UniformConfig {}),
        ] {
            let mut sel = build(&cfg, 3).unwrap();
            let before = sel.state().unwrap();
            for (obs, want) in [
                (
                    SelectorObservation {
                        task: 3,
                        subtasks: &[],
                        progress: &[0.0; 3],
                        surprised: &[false; 3],
                    },
                    "task index",
                ),
                (
                    SelectorObservation {
                        task: 0,
                        subtasks: &[],
                        progress: &[0.0; 2],
                        surprised: &[false; 3],
                    },
                    "progress",
                ),
                (
                    SelectorObservation {
                        task: 0,
                        subtasks: &[],
                        progress: &[f64::NAN, 0.0, 0.0],
                        surprised: &[false; 3],
                    },
                    "learning progress",
                ),
            ] {
                let err = sel.observe(&obs).unwrap_err().to_string();
                assert!(err.contains(want), "{err}");
            }
            assert_eq!(sel.state().unwrap(), before);
        }
    }
}
