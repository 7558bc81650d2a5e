//! Which low-level controller a rollout acts with (paper Fig. 2, component \[7\]): the tasks'
//! SAC learners or the arena's scripted controller. The seam itself is
//! [`cwyc_core::Controller`]; the scripted controller is [`crate::scripted::Scripted`].

use crate::Arena;
use crate::scripted::Scripted;
use cwyc_core::{Agent, Controller, Learned};
use serde::{Deserialize, Serialize};

use crate::experiment::error::{Error, Result};

/// Which controller a rollout acts with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// The agent's SAC learners.
    #[default]
    Learned,
    /// The arena's scripted controller.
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

    /// The controller this kind names, for `agent`'s rollouts on the arena.
    pub fn controller(self, agent: &Agent) -> Box<dyn Controller<Arena> + '_> {
        match self {
            Self::Learned => Box::new(Learned(&agent.learners)),
            Self::Scripted => Box::new(Scripted),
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
