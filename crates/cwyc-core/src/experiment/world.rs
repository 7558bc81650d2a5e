//! The world seam of the experiment driver: what [`crate::experiment::driver`] needs to know
//! about a world beyond the [`Environment`] trait itself.
//!
//! A [`World`] is the world's *description*: plain data that goes into the run's
//! `config.toml` as its `env` table, that is checked on resume (a run continues only on the
//! world it started on), and from which the driver makes one [`Environment`] per parallel
//! rollout. The tool-use arena's description (`ArenaConfig` of crate `cwyc-env`) is one; core's tests
//! hold a point-mass world; the Python wheel describes a Gymnasium environment by its
//! importable factory and the layout read from its spaces.
//!
//! The agent is built for a world here ([`build`], [`build_with`]; checkpoints restore into it,
//! [`crate::experiment::run_checkpoint::load_with`]), and the states on
//! which G's subgoals are measured ([`SubgoalProbes`]) are drawn from it.

use std::collections::BTreeMap;
use std::fmt::Debug;

use schemars::JsonSchema;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::rng::{derive_seed, tag};
use crate::{Agent, Controller, EnvSpec, Environment, Rng, RolloutSpec, planner};

use crate::experiment::failure::Result;
use crate::experiment::settings::ExperimentConfig;

/// A world the experiment driver can train on: its description (this type, stored in
/// `config.toml`) and how to make its environments.
///
/// Contract: [`make`](Self::make) gives environments whose [`Environment::spec`] is the same
/// for every call on equal descriptions, and an episode depends only on its seed, so a run is
/// rebuilt from the description and its checkpoint alone.
pub trait World:
    Clone + Debug + PartialEq + Serialize + DeserializeOwned + Send + Sync + 'static
{
    /// The environment one rollout plays in.
    type Env: Environment<Frame = Self::Frame>;
    /// A recorded picture of the world at one step (`()` for a world that draws nothing);
    /// logged on [`World::FRAME_TOPIC`].
    type Frame: Send + Serialize + JsonSchema;

    /// What kind of world this is (`arena`, `python`, …): the `world` key of a run's
    /// `config.toml`, so a front end can tell which description its `env` table holds.
    const KIND: &'static str;

    /// The log topic and schema name of the world's frames (the arena's: `/arena`,
    /// `foxglove.SceneUpdate`); `None` for a world without frames.
    const FRAME_TOPIC: Option<(&'static str, &'static str)>;

    /// The preset used when no layer names one (the arena's `tool-use`).
    fn default_preset() -> &'static str;

    /// The world's presets by name, for the config's base layer; `None` for an unknown name.
    fn preset(name: &str) -> Option<Self>;

    /// The preset names, for error messages.
    fn preset_names() -> Vec<String>;

    /// Checks the description (sizes that allocate are bounded).
    ///
    /// # Errors
    /// [`crate::experiment::Error::Config`] naming the key under `env`.
    fn validate(&self) -> Result<()>;

    /// A fresh environment.
    ///
    /// # Errors
    /// The world's own errors (as [`crate::Error::Environment`] inside [`crate::experiment::Error::Core`]).
    fn make(&self) -> Result<Self::Env>;

    /// The world's facts. By default those of a freshly made environment; a world whose
    /// description already holds them (a Python world's, read from its spaces) may answer
    /// without making one.
    ///
    /// # Errors
    /// As [`make`](Self::make).
    fn spec(&self) -> Result<EnvSpec> {
        Ok(self.make()?.spec().clone())
    }

    /// The best overall competence the world allows (Sec. 3.2: 0.7 in the tool-use arena),
    /// when the world knows it.
    fn max_competence(&self) -> Option<f64> {
        None
    }

    /// Half the side of a square world, for maps over it (the arena's `half_size`).
    fn half_size(&self) -> Option<f32> {
        None
    }

    /// A ground-truth controller of the world (the arena's scripted one), if it has one: used
    /// by `eval --policy scripted` and to find hand-over states for [`SubgoalProbes`].
    fn scripted(&self) -> Option<Box<dyn Controller<Self::Env>>> {
        None
    }
}

/// Components of your own, installed into every agent the driver builds for a run (a new
/// run's, and a resumed run's before its checkpoint is restored into them): replace
/// `agent.selector`, `agent.planner`, `agent.goals` (`GoalProposal::from_impl`), the forward
/// model's surprise rule (`set_surprise_rule`) or the task learners
/// (`TaskLearner::new_boxed`). Checkpoints name the implementations
/// ([`crate::Implementations`]), so resuming with other ones is a clear error.
pub type Install<'a> = &'a dyn Fn(&mut Agent) -> crate::Result<()>;

/// Installs nothing: the components the config names.
pub fn no_install(_: &mut Agent) -> crate::Result<()> {
    Ok(())
}

/// [`build`], then `install`.
///
/// # Errors
/// As [`build`]; `install`'s error.
pub fn build_with<W: World>(config: &ExperimentConfig<W>, install: Install<'_>) -> Result<Agent> {
    let mut agent = build(config)?;
    install(&mut agent)?;
    Ok(agent)
}

/// A fresh agent for the world and agent of `config`, seeded with `config.seed`. The world is
/// made once first, so a world that cannot be made fails here, before anything is written.
///
/// # Errors
/// The world's errors; the components' config errors.
pub fn build<W: World>(config: &ExperimentConfig<W>) -> Result<Agent> {
    let spec = checked_spec(config)?;
    Ok(Agent::new(&config.agent, &spec, config.seed)?)
}

/// The world's facts ([`World::spec`]; by default after making one environment).
///
/// # Errors
/// The world's errors.
pub fn checked_spec<W: World>(config: &ExperimentConfig<W>) -> Result<EnvSpec> {
    config.env.spec()
}

/// The observations on which [`Agent::subgoal_gap`] measures G, per network `(current,
/// next)`: states in which `current` starts its segment of a working chain. For a chain's
/// first task these are the world's start states; for a later one, where the world has a
/// scripted controller ([`World::scripted`]) and the crafted planner applies to its tasks, the
/// hand-over states of the crafted chains (Suppl. F's B and G with scripted control), e.g. in
/// the arena for `tool → heavy` the tool just picked up, which is where the learned network is
/// used. Other networks get the start states. Every state comes from seeds of its own; no
/// training stream is drawn from.
#[derive(Clone, Debug, Default)]
pub struct SubgoalProbes {
    start: Vec<Vec<f32>>,
    handed_over: BTreeMap<(usize, usize), Vec<Vec<f32>>>,
}

impl SubgoalProbes {
    /// `count` states per network for the world and seed of `config`.
    ///
    /// # Errors
    /// The world's errors.
    pub fn new<W: World>(config: &ExperimentConfig<W>, count: usize) -> Result<Self> {
        let mut env = config.env.make()?;
        let start = (0..count as u64)
            .map(|i| {
                let seed = derive_seed(config.seed, &[tag("subgoal-probe"), i]);
                Ok(env.reset(seed)?.to_vec())
            })
            .collect::<Result<Vec<_>>>()?;
        let mut handed_over: BTreeMap<(usize, usize), Vec<Vec<f32>>> = BTreeMap::new();
        let mut crafted = config.clone();
        crafted.agent.planner = planner::PlannerConfig::Crafted(Default::default());
        crafted.agent.goal_proposal = crate::GoalProposalConfig::Crafted(Default::default());
        if let (Some(scripted), Ok(agent)) = (config.env.scripted(), build(&crafted)) {
            let mut plan_rng = Rng::seed_from_u64(0);
            for last in 0..agent.tasks().len() {
                if agent.planner.plan(last, &mut plan_rng).len() < 3 {
                    continue;
                }
                for i in 0..count as u64 {
                    let seed =
                        derive_seed(config.seed, &[tag("subgoal-probe/chain"), last as u64, i]);
                    let mut rng =
                        Rng::derive(config.seed, &[tag("subgoal-probe/act"), last as u64, i]);
                    let spec = RolloutSpec {
                        final_task: Some(last),
                        ..RolloutSpec::default()
                    };
                    let r = agent
                        .rollout_with(scripted.as_ref(), &mut env, seed, &spec, &mut rng)?
                        .rollout;
                    for m in 1..r.chain().len().saturating_sub(1) {
                        if let Some(ts) = r.solved_at()[m - 1] {
                            let states = handed_over
                                .entry((r.chain()[m], r.chain()[m + 1]))
                                .or_default();
                            if states.len() < count {
                                states.push(r.obs(ts + 1).to_vec());
                            }
                        }
                    }
                }
            }
        }
        Ok(Self { start, handed_over })
    }

    /// The states for network `(current, next)`.
    pub fn for_pair(&self, current: usize, next: usize) -> &[Vec<f32>] {
        self.handed_over
            .get(&(current, next))
            .map_or(&self.start, |v| v.as_slice())
    }
}
