//! The low-level seam (paper Fig. 2, component \[7\]): a task's goal-conditioned learner, the
//! policy that acts for the task and learns from its replay.
//!
//! The paper's low level is SAC (Suppl. A.7, D; [`crate::sac::Sac`]). The published robotic
//! experiment uses DDPG with HER instead (the original's `her.json`), so the learner is a
//! trait, [`GoalLearner`], and the config's `[agent.learner] kind` chooses the implementation
//! in one place ([`build`]). Whatever the kind, a task's learner gets its transitions from
//! [`crate::TaskLearner`]'s replay (with the reward and hindsight relabelling of
//! [`crate::relabel`]), acts through [`crate::Learned`], and is checkpointed into the task's
//! `learner-<i>.bin` with its kind recorded, so a checkpoint of one kind is refused by a config
//! of another.

use std::any::Any;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::replay::{Batch, ReplayBuffer};
use crate::rng::Rng;
use crate::sac::{Sac, SacConfig, SacLosses};

/// Which goal-conditioned learner each task gets (its settings live in the learner's own
/// table: `agent.sac` for SAC).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LearnerConfig {
    /// Soft actor-critic (Haarnoja et al. 2018; Suppl. A.7, D), settings in `agent.sac`.
    #[default]
    Sac,
}

impl LearnerConfig {
    /// The kind's name (`sac`), as [`GoalLearner::kind`] reports it.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Sac => "sac",
        }
    }
}

/// The diagnostics of one gradient step (SAC's; another kind fills what it has and leaves the
/// rest 0).
pub type LearnerLosses = SacLosses;

/// A task's goal-conditioned low-level learner.
///
/// Contract: [`act`](Self::act) reads the learner only (rollouts act in parallel); all its
/// randomness comes from the `rng` it is given; [`update`](Self::update) checks for non-finite
/// values before it writes a parameter and names the learner in its errors.
pub trait GoalLearner: Send + Sync + std::fmt::Debug {
    /// The kind (`sac`), recorded in checkpoints and compared with the config's.
    fn kind(&self) -> &'static str;

    /// The learner's name (`sac[<task>]`), recorded in checkpoints and in errors.
    fn name(&self) -> &str;

    /// `(obs_dim, goal_dim, act_dim)`.
    fn dims(&self) -> (usize, usize, usize);

    /// Transitions per gradient step.
    fn batch_size(&self) -> usize;

    /// Gradient steps taken.
    fn updates(&self) -> u64;

    /// The action for `obs` and `goal` in `[-1, 1]^act_dim`: the policy's mode if
    /// `deterministic`, else a sample.
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs or actions.
    fn act(
        &self,
        obs: &[f32],
        goal: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> Result<Vec<f32>>;

    /// One gradient step on `batch`.
    ///
    /// # Errors
    /// A non-finite loss, gradient or weight (nothing written then).
    fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<LearnerLosses>;

    /// Saves the learner with its replay buffer and stream to `path` (atomically).
    ///
    /// # Errors
    /// I/O errors.
    fn save(&self, path: &Path, replay: &ReplayBuffer, rng: &Rng) -> Result<()>;

    /// Replaces the learned values by those of a file this kind of learner wrote with
    /// [`save`](Self::save) for a learner of the same name and widths, and returns the replay
    /// buffer and stream saved with them.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] for a file of another kind, name or width, or a corrupt one; the
    /// learner is unchanged then.
    fn restore(&mut self, path: &Path) -> Result<(ReplayBuffer, Rng)>;

    /// The learner as [`Any`], for a caller that needs its concrete type (tests, benchmarks).
    fn as_any(&self) -> &dyn Any;
}

impl GoalLearner for Sac {
    fn kind(&self) -> &'static str {
        "sac"
    }

    fn name(&self) -> &str {
        Sac::name(self)
    }

    fn dims(&self) -> (usize, usize, usize) {
        Sac::dims(self)
    }

    fn batch_size(&self) -> usize {
        self.config().batch_size
    }

    fn updates(&self) -> u64 {
        Sac::updates(self)
    }

    fn act(
        &self,
        obs: &[f32],
        goal: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        Sac::act(self, obs, goal, deterministic, rng)
    }

    fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<LearnerLosses> {
        Sac::update(self, batch, rng)
    }

    fn save(&self, path: &Path, replay: &ReplayBuffer, rng: &Rng) -> Result<()> {
        crate::sac::checkpoint::save(path, self, Some(replay), Some(rng))
    }

    fn restore(&mut self, path: &Path) -> Result<(ReplayBuffer, Rng)> {
        let bad = |reason: String| Error::Checkpoint {
            path: path.display().to_string(),
            reason,
        };
        let l = crate::sac::checkpoint::load(path)?;
        let (Some(replay), Some(rng)) = (l.replay, l.rng) else {
            return Err(bad(
                "a learner-only checkpoint has no replay buffer or RNG".into()
            ));
        };
        if l.sac.name() != Sac::name(self) || l.sac.dims() != Sac::dims(self) {
            return Err(bad(format!(
                "holds learner `{}` {:?}, not `{}` {:?}",
                l.sac.name(),
                l.sac.dims(),
                Sac::name(self),
                Sac::dims(self)
            )));
        }
        *self = l.sac;
        Ok((replay, rng))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// A fresh learner of the kind `config` names, for a task with goals of `goal_dim`
/// coordinates, initialised from `rng`; `name` is `sac[<task>]`-style.
///
/// # Errors
/// The learner's config errors.
pub fn build(
    config: &LearnerConfig,
    sac: &SacConfig,
    (obs_dim, goal_dim, act_dim): (usize, usize, usize),
    rng: &mut Rng,
    task: &str,
) -> Result<Box<dyn GoalLearner>> {
    match config {
        LearnerConfig::Sac => Ok(Box::new(Sac::new(
            obs_dim,
            goal_dim,
            act_dim,
            sac,
            rng,
            format!("sac[{task}]"),
        )?)),
    }
}

/// The name [`build`] gives a task's learner of kind `config`.
pub fn learner_name(config: &LearnerConfig, task: &str) -> String {
    format!("{}[{task}]", config.kind())
}

/// A task learner's file (`learner-<i>.bin`) written by [`GoalLearner::save`]: the learner
/// with its replay buffer and stream. The file's own header says its kind (SAC's
/// `cwyc_core::sac::checkpoint` container today).
///
/// # Errors
/// [`Error::Checkpoint`] for a file of no known kind, a learner-only file, or a corrupt one.
pub fn load(path: &Path) -> Result<(Box<dyn GoalLearner>, ReplayBuffer, Rng)> {
    let l = crate::sac::checkpoint::load(path)?;
    let (Some(replay), Some(rng)) = (l.replay, l.rng) else {
        return Err(Error::Checkpoint {
            path: path.display().to_string(),
            reason: "a learner-only checkpoint has no replay buffer or RNG".into(),
        });
    };
    Ok((Box::new(l.sac), replay, rng))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kind_chooses_the_learner_and_an_unknown_one_is_refused() {
        let c: LearnerConfig = serde_json::from_str(r#"{"kind": "sac"}"#).unwrap();
        assert_eq!(c, LearnerConfig::Sac);
        let err = serde_json::from_str::<LearnerConfig>(r#"{"kind": "ddpg"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("ddpg") && err.contains("sac"), "{err}");
        let sac = SacConfig {
            hidden: vec![8],
            ..SacConfig::default()
        };
        let l = build(&c, &sac, (3, 2, 2), &mut Rng::seed_from_u64(1), "reach").unwrap();
        assert_eq!(
            (l.kind(), l.name(), l.dims()),
            ("sac", "sac[reach]", (3, 2, 2))
        );
        assert_eq!(learner_name(&c, "reach"), l.name());
        assert!(l.as_any().downcast_ref::<Sac>().is_some());
        // Acting goes through the trait exactly as through SAC itself.
        let direct = l.as_any().downcast_ref::<Sac>().unwrap();
        let (mut r1, mut r2) = (Rng::seed_from_u64(4), Rng::seed_from_u64(4));
        assert_eq!(
            l.act(&[0.1, 0.2, 0.3], &[0.0, 1.0], false, &mut r1)
                .unwrap(),
            direct
                .act(&[0.1, 0.2, 0.3], &[0.0, 1.0], false, &mut r2)
                .unwrap()
        );
    }
}
