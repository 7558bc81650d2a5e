//! The CWYC agent on the arena: [`cwyc_core::Agent`] built for an [`ExperimentConfig`], the
//! arena's episode type, and the probe states on which G's subgoals are measured.
//!
//! The agent itself, its rollouts (Algorithm 1) and its learning cycle live in `cwyc-core`
//! (`agent.rs`, `rollout.rs`, `learn.rs`) over the environment trait
//! [`cwyc_core::Environment`], which the arena implements.

use std::collections::BTreeMap;

use crate::scene::SceneUpdate;
use crate::scripted::Scripted;
use crate::{Arena, env_spec};
use cwyc_core::rng::{derive_seed, tag};
use cwyc_core::{AgentState, Rng, RolloutSpec, TaskLearner};

pub use cwyc_core::{Agent, LearnReport, SubgoalGap};

use crate::experiment::config::ExperimentConfig;
use crate::experiment::error::{Error, Result};

/// A rollout on the arena, with its recorded Foxglove scenes.
pub type Recorded = cwyc_core::Recorded<SceneUpdate>;

/// The arena's facts for the agent, after building the arena once: an invalid arena, or one
/// in which no start arrangement can be sampled, fails here, before anything is written.
fn checked_spec(config: &ExperimentConfig) -> Result<cwyc_core::EnvSpec> {
    Arena::new(config.env.clone())?;
    Ok(env_spec(&config.env))
}

/// A fresh agent for the arena and agent of `config`, seeded with `config.seed`.
///
/// # Errors
/// [`Error::Arena`] for an invalid arena, the components' config errors.
pub fn build(config: &ExperimentConfig) -> Result<Agent> {
    Ok(Agent::new(
        &config.agent,
        &checked_spec(config)?,
        config.seed,
    )?)
}

/// The agent of `config` with the state of a checkpoint ([`Agent::from_state`]).
///
/// # Errors
/// As [`build`]; [`Error::Config`] (key `checkpoint`) if the state does not fit the config
/// (task count, learner names), [`Error::Core`] if a component's state is invalid.
pub fn restore(
    config: &ExperimentConfig,
    state: AgentState,
    learners: Vec<TaskLearner>,
) -> Result<Agent> {
    let spec = checked_spec(config)?;
    Agent::from_state(&config.agent, &spec, config.seed, state, learners).map_err(|e| match e {
        cwyc_core::Error::State { component, reason } if component == "agent" => {
            Error::config("checkpoint", reason)
        }
        e => e.into(),
    })
}

/// The observations on which [`Agent::subgoal_gap`] measures G, per network `(current,
/// next)`: states in which `current` starts its segment of a working chain. For a chain's
/// first task these are the arena's start states; for a later one, the hand-over states of
/// the crafted chains (Suppl. F's B and G with the scripted controller), e.g. for `tool →
/// heavy` the tool just picked up, which is where the learned network is used. Networks that
/// no crafted chain uses get the start states. Every state comes from seeds of its own; no
/// training stream is drawn from.
#[derive(Clone, Debug, Default)]
pub struct SubgoalProbes {
    start: Vec<Vec<f32>>,
    handed_over: BTreeMap<(usize, usize), Vec<Vec<f32>>>,
}

impl SubgoalProbes {
    /// `count` states per network for the arena and seed of `config`. Where the crafted
    /// planner does not apply to the arena's tasks, every network gets the start states.
    ///
    /// # Errors
    /// [`Error::Arena`] if the arena cannot be built or stepped.
    pub fn new(config: &ExperimentConfig, count: usize) -> Result<Self> {
        let mut arena = Arena::new(config.env.clone())?;
        let start = (0..count as u64)
            .map(|i| {
                let seed = derive_seed(config.seed, &[tag("subgoal-probe"), i]);
                Ok(arena.reset(seed)?.to_vec())
            })
            .collect::<Result<Vec<_>>>()?;
        let mut handed_over: BTreeMap<(usize, usize), Vec<Vec<f32>>> = BTreeMap::new();
        let mut crafted = config.clone();
        crafted.agent.planner = cwyc_core::PlannerConfig::Crafted(Default::default());
        crafted.agent.goal_proposal = cwyc_core::GoalProposalConfig::Crafted(Default::default());
        if let Ok(agent) = build(&crafted) {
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
                        .rollout_with(&Scripted, &mut arena, seed, &spec, &mut rng)?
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::config::ConfigLayers;

    fn small(preset: &str) -> ExperimentConfig {
        let mut c = ConfigLayers {
            preset: Some(preset.into()),
            ..ConfigLayers::default()
        }
        .resolve()
        .unwrap();
        c.env.episode_len = 60;
        c.agent.sac.hidden = vec![16, 16];
        c.agent.sac.train_iterations = 5;
        c.agent.rollouts = 3;
        c
    }

    #[test]
    fn rollout_follows_the_chain_and_records_consistently() {
        let mut c = small("crafted");
        c.env.episode_len = 200;
        let agent = build(&c).unwrap();
        let mut arena = Arena::new(c.env.clone()).unwrap();
        let heavy = agent
            .tasks()
            .iter()
            .position(|t| t.name == "heavy")
            .unwrap();
        let spec = RolloutSpec {
            final_task: Some(heavy),
            ..RolloutSpec::default()
        };
        let (seed, mut rng) = agent.rollout_streams(0, 0);
        let r = agent
            .rollout(&mut arena, seed, &spec, &mut rng)
            .unwrap()
            .rollout;
        // Crafted graph: locomotion → tool → heavy.
        assert_eq!(r.chain(), [0, 1, heavy]);
        let t = r.len();
        assert_eq!(
            (0..t).filter(|&s| r.terminal(s)).count(),
            r.solved_at().iter().flatten().count()
        );
        // Rewards are −‖s'_m − g‖ of the active task on the next state, for its goal.
        for s in 0..t {
            let task = &agent.tasks()[r.active()[s]];
            assert_eq!(r.goal(s).len(), 2);
            assert_eq!(task.reward(r.obs(s + 1), r.goal(s)), r.reward(s));
        }
        // An untrained agent does not solve the heavy task in 200 steps: truncated at the end.
        assert!(!r.final_success());
        assert_eq!(t, 200);
        assert!(r.truncated(t - 1) && !(0..t - 1).any(|s| r.truncated(s)));
        // Same seed and stream: the same episode.
        let (seed, mut rng) = agent.rollout_streams(0, 0);
        let again = agent.rollout(&mut arena, seed, &spec, &mut rng).unwrap();
        assert_eq!(again.rollout, r);
    }

    #[test]
    fn collect_is_independent_of_threads() {
        let c = small("cwyc");
        let agent = build(&c).unwrap();
        let jobs = || agent.training_jobs(4, None);
        let mut arenas: Vec<Arena> = (0..3).map(|_| Arena::new(c.env.clone()).unwrap()).collect();
        let one = agent.collect(&mut arenas, jobs(), 1).unwrap();
        let two = agent.collect(&mut arenas, jobs(), 2).unwrap();
        for (a, b) in one.iter().zip(&two) {
            assert_eq!(a.rollout, b.rollout);
        }
        // Different workers get different episodes.
        assert_ne!(one[0].rollout.observations(), one[1].rollout.observations());
    }

    #[test]
    fn a_reached_goal_ends_the_rollout_and_bad_specs_are_errors() {
        let c = small("sac");
        let agent = build(&c).unwrap();
        let mut arena = Arena::new(c.env.clone()).unwrap();
        let (seed, mut rng) = agent.rollout_streams(0, 0);
        let start = arena.reset(seed).unwrap()[..2].to_vec();
        // A goal 2 m to the side: the scripted controller reaches it, holds it for
        // `hold_steps`, and the rollout ends on that step as a terminal transition.
        let spec = RolloutSpec {
            final_task: Some(0),
            final_goal: Some(vec![start[0] + 2.0, start[1]]),
            ..RolloutSpec::default()
        };
        let mut c2 = c.clone();
        c2.env.episode_len = 400;
        let agent2 = build(&c2).unwrap();
        let r = agent2
            .rollout_with(&Scripted, &mut arena, seed, &spec, &mut rng)
            .unwrap()
            .rollout;
        assert!(r.final_success());
        let t = r.len();
        assert!(t < 400, "{t}");
        assert!(r.terminal(t - 1) && (0..t).filter(|&s| r.terminal(s)).count() == 1);
        let bad = RolloutSpec {
            final_task: Some(99),
            ..RolloutSpec::default()
        };
        let e = agent.rollout(&mut arena, seed, &bad, &mut rng).unwrap_err();
        assert!(e.to_string().contains("final_task"), "{e}");
        let bad = RolloutSpec {
            final_task: Some(0),
            final_goal: Some(vec![1.0]),
            ..RolloutSpec::default()
        };
        let e = agent.rollout(&mut arena, seed, &bad, &mut rng).unwrap_err();
        assert!(e.to_string().contains("final_goal"), "{e}");
    }

    #[test]
    fn learn_feeds_every_learner_the_steps_of_its_task() {
        let c = small("crafted");
        let mut agent = build(&c).unwrap();
        let mut arenas: Vec<Arena> = (0..3).map(|_| Arena::new(c.env.clone()).unwrap()).collect();
        let jobs = agent.training_jobs(0, None);
        let mut eps = agent.collect(&mut arenas, jobs, 2).unwrap();
        let mut per_task = vec![0; agent.tasks().len()];
        for e in &eps {
            for &a in e.rollout.active() {
                per_task[a] += 1;
            }
        }
        let report = agent.learn(&mut eps, 2).unwrap();
        for (i, l) in agent.learners.iter().enumerate() {
            assert_eq!(l.replay.len(), per_task[i], "task {i}");
            assert_eq!(report.sac[i].is_some(), per_task[i] > 0);
            if per_task[i] > 0 {
                assert_eq!(l.sac.updates(), 5);
            }
        }
        let attempts: u64 = (0..agent.tasks().len())
            .map(|i| agent.history.attempts(i))
            .sum();
        assert_eq!(attempts, 3);
        assert!(report.forward_model.is_some());
    }

    /// `label_burn_in_updates`: G stores nothing from the cycles before the forward model has
    /// had that many updates, and everything from the first cycle after.
    #[test]
    fn g_waits_for_the_forward_model_only_when_told() {
        let stored = |agent: &Agent| -> usize {
            let k = agent.tasks().len();
            (0..k)
                .flat_map(|c| (0..k).map(move |n| (c, n)))
                .map(|(c, n)| agent.goals.negatives(c, n) + agent.goals.positives(c, n))
                .sum()
        };
        let per_cycle = |wait: u64| -> Vec<usize> {
            let mut c = small("cwyc");
            if let cwyc_core::goal_proposal::GoalProposalConfig::Learned(l) =
                &mut c.agent.goal_proposal
            {
                l.label_burn_in_updates = wait;
            }
            let mut agent = build(&c).unwrap();
            let mut arenas: Vec<Arena> =
                (0..3).map(|_| Arena::new(c.env.clone()).unwrap()).collect();
            (0..3u64)
                .map(|cycle| {
                    let jobs = agent.training_jobs(cycle, None);
                    let mut eps = agent.collect(&mut arenas, jobs, 2).unwrap();
                    agent.learn(&mut eps, 2).unwrap();
                    stored(&agent)
                })
                .collect()
        };
        let now = per_cycle(0);
        assert!(now[0] > 0, "{now:?}");
        let later = per_cycle(2);
        assert_eq!(later[..2], [0, 0], "{later:?}");
        assert!(later[2] > 0, "{later:?}");
    }
}
