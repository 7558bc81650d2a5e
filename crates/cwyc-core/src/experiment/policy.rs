//! Which low-level controller a rollout acts with (paper Fig. 2, component \[7\]): the tasks'
//! SAC learners or the world's scripted controller ([`World::scripted`], the arena's
//! `Scripted` in crate `cwyc-env`). The seam itself is [`crate::Controller`].

use serde::{Deserialize, Serialize};

use crate::experiment::failure::{Error, Result};
use crate::experiment::world::World;
use crate::{Agent, Controller, Learned};

/// Which controller a rollout acts with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// The agent's SAC learners.
    #[default]
    Learned,
    /// The world's scripted controller.
    Scripted,
}

impl PolicyKind {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Learned => "learned",
            Self::Scripted => "scripted",
        }
    }

    /// The controller this kind names, for `agent`'s rollouts on `world`.
    ///
    /// # Errors
    /// [`Error::Config`] (key `policy`) for `scripted` on a world without a scripted
    /// controller.
    pub fn controller<'a, W: World>(
        self,
        agent: &'a Agent,
        world: &W,
    ) -> Result<Box<dyn Controller<W::Env> + 'a>> {
        match self {
            Self::Learned => Ok(Box::new(Learned(&agent.learners))),
            Self::Scripted => world.scripted().ok_or_else(|| {
                Error::config(
                    "policy",
                    format!("a world of kind `{}` has no scripted controller", W::KIND),
                )
            }),
        }
    }
}

impl std::str::FromStr for PolicyKind {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "learned" => Ok(Self::Learned),
            "scripted" => Ok(Self::Scripted),
            other => Err(Error::config(
                "policy",
                format!("unknown policy `{other}` (known: learned, scripted)"),
            )),
        }
    }
}
