//! The arena as a world of the experiment driver ([`cwyc_core::experiment::World`]): its
//! description is [`ArenaConfig`] (the `env` table of a run's `config.toml`), its presets
//! [`crate::ARENA_PRESETS`], its frames Foxglove scenes on `/arena`, its ground-truth controller
//! [`Scripted`].
//!
//! A run on the arena is [`ArenaExperiment`]: `cwyc train`, `cwyc eval` and `cwyc.train(env=
//! "tool-use")` all drive it through core's one driver.

use cwyc_core::Controller;
use cwyc_core::experiment::{self, ExperimentConfig, World};

use crate::scene::SceneUpdate;
use crate::scripted::Scripted;
use crate::{Arena, ArenaConfig, ObjectKind};

/// A training run on the arena: the experiment config with the arena as its world.
pub type ArenaExperiment = ExperimentConfig<ArenaConfig>;

/// A rollout on the arena, with its recorded Foxglove scenes.
pub type Recorded = cwyc_core::Recorded<SceneUpdate>;

/// The best overall competence an arena allows: locomotion and every movable object 1, an
/// unreliable object its responsiveness probability, static and random objects 0, averaged
/// over the tasks (Sec. 3.2: 0.7 in the tool-use arena).
pub fn max_competence(env: &ArenaConfig) -> f64 {
    let per: f64 = env
        .objects
        .iter()
        .map(|o| match o.kind {
            ObjectKind::Tool | ObjectKind::Heavy => 1.0,
            ObjectKind::Unreliable => o.responsive_probability(),
            _ => 0.0,
        })
        .sum();
    (1.0 + per) / (1.0 + env.objects.len() as f64)
}

impl World for ArenaConfig {
    type Env = Arena;
    type Frame = SceneUpdate;

    const KIND: &'static str = "arena";
    const FRAME_TOPIC: Option<(&'static str, &'static str)> =
        Some(("/arena", "foxglove.SceneUpdate"));

    fn default_preset() -> &'static str {
        "tool-use"
    }

    fn preset(name: &str) -> Option<Self> {
        ArenaConfig::preset(name).ok()
    }

    fn preset_names() -> Vec<String> {
        crate::ARENA_PRESETS
            .iter()
            .map(|p| p.0.to_string())
            .collect()
    }

    fn validate(&self) -> experiment::Result<()> {
        ArenaConfig::validate(self).map_err(|e| experiment::Error::config("env", e.to_string()))?;
        // Sizes that allocate: bounded so that a typo is an error, not an aborted process.
        // (`physics.substeps` is bounded by `ArenaConfig::validate`, `MAX_SUBSTEPS`.)
        let max = experiment::settings::limits::EPISODE_LEN;
        if self.episode_len > max {
            return Err(experiment::Error::config(
                "env.episode_len",
                format!("must be at most {max}, got {}", self.episode_len),
            ));
        }
        Ok(())
    }

    fn make(&self) -> experiment::Result<Arena> {
        Ok(Arena::new(self.clone())?)
    }

    fn max_competence(&self) -> Option<f64> {
        Some(max_competence(self))
    }

    fn half_size(&self) -> Option<f32> {
        Some(self.half_size)
    }

    fn scripted(&self) -> Option<Box<dyn Controller<Arena>>> {
        Some(Box::new(Scripted))
    }
}

/// The arena's own error behind an experiment error, if that is what it is.
pub fn arena_error(e: &experiment::Error) -> Option<&crate::ArenaError> {
    e.world_source()?.downcast_ref::<crate::ArenaError>()
}

/// The arena's errors in the experiment driver and the analyses travel as the world's own
/// error ([`cwyc_core::Error::Environment`]), shown as themselves.
impl From<crate::ArenaError> for experiment::Error {
    fn from(e: crate::ArenaError) -> Self {
        cwyc_core::Error::environment(e).into()
    }
}

#[cfg(test)]
mod tests;
