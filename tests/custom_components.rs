//! Components of your own, written outside `cwyc-core` against its public traits only, train,
//! checkpoint and resume through the experiment driver exactly like the built-in ones
//! (`train_custom` with an `Install`); a checkpoint names its implementations, so resuming it
//! with other components is a clear error.

use std::path::Path;

use cwyc_core::experiment::run_checkpoint::{self, read_state};
use cwyc_core::experiment::{ConfigLayers, Resume, TrainOptions, train_custom, train_with};
use cwyc_core::forward_model::ForwardModel;
use cwyc_core::goal_proposal::NetworkLoss;
use cwyc_core::selector::SelectorObservation;
use cwyc_core::{
    Agent, Batch, GoalLearner, GoalProposal, GoalProposer, GoalSpace, LearnerLosses, ReplayBuffer,
    Rng, Rollout, Sac, Surprise, SurpriseRule, TaskLearner, TaskPlanner, TaskSelector,
};
use cwyc_env::{ArenaConfig, ArenaExperiment};

use crate::training::stream;

fn counter(state: &serde_json::Value, what: &str) -> cwyc_core::Result<u64> {
    state["count"]
        .as_u64()
        .ok_or_else(|| cwyc_core::Error::State {
            component: what.into(),
            reason: format!("no count in {state}"),
        })
}

/// Π: the final tasks in turn.
#[derive(Clone, Debug)]
struct RoundRobin {
    n: usize,
    count: u64,
}

impl TaskSelector for RoundRobin {
    fn name(&self) -> &str {
        "test::round_robin"
    }
    fn n_tasks(&self) -> usize {
        self.n
    }
    fn probabilities(&self) -> Vec<f64> {
        let next = (self.count % self.n as u64) as usize;
        (0..self.n)
            .map(|i| f64::from(u8::from(i == next)))
            .collect()
    }
    fn observe(&mut self, _: &SelectorObservation<'_>) -> cwyc_core::Result<()> {
        self.count += 1;
        Ok(())
    }
    fn state(&self) -> cwyc_core::Result<serde_json::Value> {
        Ok(serde_json::json!({ "count": self.count }))
    }
    fn restore(&mut self, state: &serde_json::Value) -> cwyc_core::Result<()> {
        self.count = counter(state, "selector")?;
        Ok(())
    }
    fn box_clone(&self) -> Box<dyn TaskSelector> {
        Box::new(self.clone())
    }
}

/// B: every object task after locomotion; counts the rollouts it saw.
#[derive(Clone, Debug)]
struct LocomotionFirst {
    n: usize,
    count: u64,
}

impl TaskPlanner for LocomotionFirst {
    fn name(&self) -> &str {
        "test::locomotion_first"
    }
    fn n_tasks(&self) -> usize {
        self.n
    }
    fn plan(&self, final_task: usize, _: &mut Rng) -> Vec<usize> {
        if final_task == 0 {
            vec![0]
        } else {
            vec![0, final_task]
        }
    }
    fn b_row(&self, task: usize) -> Vec<f64> {
        let mut row = vec![0.0; self.n + 1];
        row[usize::from(task != 0)] = 1.0;
        row
    }
    fn observe(&mut self, _: &Rollout) -> cwyc_core::Result<()> {
        self.count += 1;
        Ok(())
    }
    fn state(&self) -> cwyc_core::Result<serde_json::Value> {
        Ok(serde_json::json!({ "count": self.count }))
    }
    fn restore(&mut self, state: &serde_json::Value) -> cwyc_core::Result<()> {
        self.count = counter(state, "planner")?;
        Ok(())
    }
    fn box_clone(&self) -> Box<dyn TaskPlanner> {
        Box::new(self.clone())
    }
}

/// G: the next task's current coordinates, a little jittered; counts the rollouts it saw.
struct NextHere {
    obs_dim: usize,
    spaces: Vec<GoalSpace>,
    count: u64,
}

impl GoalProposer for NextHere {
    fn name(&self) -> &str {
        "test::next_here"
    }
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn goal_spaces(&self) -> &[GoalSpace] {
        &self.spaces
    }
    fn propose(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        rng: &mut Rng,
    ) -> cwyc_core::Result<Vec<f32>> {
        let mut g = self.spaces[chain[pos + 1]].achieved(obs);
        for x in &mut g {
            *x += 0.1 * rng.normal();
        }
        Ok(g)
    }
    fn propose_noiseless(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
    ) -> cwyc_core::Result<Option<Vec<f32>>> {
        Ok(Some(self.spaces[chain[pos + 1]].achieved(obs)))
    }
    fn observe(&mut self, _: &Rollout, _: &mut Rng) -> cwyc_core::Result<()> {
        self.count += 1;
        Ok(())
    }
    fn update(&mut self, _: u64) -> cwyc_core::Result<Vec<NetworkLoss>> {
        Ok(Vec::new())
    }
    fn state(&self) -> cwyc_core::Result<Vec<u8>> {
        Ok(self.count.to_le_bytes().to_vec())
    }
    fn restore(&mut self, state: &[u8]) -> cwyc_core::Result<()> {
        let bytes: [u8; 8] = state.try_into().map_err(|_| cwyc_core::Error::State {
            component: "goal_proposal".into(),
            reason: format!("{} bytes, not 8", state.len()),
        })?;
        self.count = u64::from_le_bytes(bytes);
        Ok(())
    }
}

/// Surprise: every tenth step of a rollout, in every goal space.
#[derive(Debug)]
struct EveryTenth;

impl SurpriseRule for EveryTenth {
    fn name(&self) -> &str {
        "test::every_tenth"
    }
    fn surprise(&self, model: &ForwardModel, r: &Rollout) -> cwyc_core::Result<Surprise> {
        let k = model.goal_spaces().len();
        let mut s = Surprise::none(r.len(), k);
        for t in (9..r.len()).step_by(10) {
            for i in 0..k {
                s.set(t, i, true);
            }
        }
        Ok(s)
    }
}

/// The low level: SAC, with actions damped by 10 % (a learner of another kind).
#[derive(Debug)]
struct Damped(Sac);

impl GoalLearner for Damped {
    fn kind(&self) -> &'static str {
        "test::damped"
    }
    fn name(&self) -> &str {
        self.0.name()
    }
    fn dims(&self) -> (usize, usize, usize) {
        self.0.dims()
    }
    fn batch_size(&self) -> usize {
        self.0.config().batch_size
    }
    fn updates(&self) -> u64 {
        self.0.updates()
    }
    fn act(
        &self,
        obs: &[f32],
        goal: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> cwyc_core::Result<Vec<f32>> {
        let mut a = self.0.act(obs, goal, deterministic, rng)?;
        for x in &mut a {
            *x *= 0.9;
        }
        Ok(a)
    }
    fn update(&mut self, batch: &Batch, rng: &mut Rng) -> cwyc_core::Result<LearnerLosses> {
        self.0.update(batch, rng)
    }
    fn save(&self, path: &Path, replay: &ReplayBuffer, rng: &Rng) -> cwyc_core::Result<()> {
        GoalLearner::save(&self.0, path, replay, rng)
    }
    fn restore(&mut self, path: &Path) -> cwyc_core::Result<(ReplayBuffer, Rng)> {
        GoalLearner::restore(&mut self.0, path)
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
}

/// Installs all five.
fn install(agent: &mut Agent) -> cwyc_core::Result<()> {
    let k = agent.tasks().len();
    let names = agent.task_names();
    let spaces: Vec<GoalSpace> = agent.tasks().iter().map(|t| t.goal_space.clone()).collect();
    let obs_dim = agent.learners[0].policy.dims().0;
    agent.selector = Box::new(RoundRobin { n: k, count: 0 });
    agent.planner = Box::new(LocomotionFirst { n: k, count: 0 });
    agent.goals = GoalProposal::from_impl(Box::new(NextHere {
        obs_dim,
        spaces,
        count: 0,
    }))?;
    agent.forward_model.set_surprise_rule(Box::new(EveryTenth));
    let sac_config = agent.config().sac.clone();
    for (i, learner) in agent.learners.iter_mut().enumerate() {
        let (o, g, a) = learner.policy.dims();
        let sac = Sac::new(
            o,
            g,
            a,
            &sac_config,
            &mut Rng::derive(7, &[i as u64]),
            format!("sac[{}]", names[i]),
        )?;
        *learner = TaskLearner::new(
            Damped(sac),
            ReplayBuffer::new(10_000, o, g, a)?,
            Rng::derive(8, &[i as u64]),
        )?;
    }
    Ok(())
}

fn config() -> ArenaExperiment {
    ConfigLayers {
        sets: [
            "env.episode_len=60",
            "agent.rollouts=3",
            "agent.sac.hidden=[16, 16]",
            "agent.sac.train_iterations=4",
            "agent.sac.batch_size=16",
            "agent.forward_model.iterations=5",
            "run.checkpoint_every=2",
            "steps=1200",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        ..ConfigLayers::default()
    }
    .resolve::<ArenaConfig>()
    .unwrap()
}

fn opts(dir: &Path, resume: Resume, threads: usize, max_cycles: Option<u64>) -> TrainOptions {
    TrainOptions {
        run_dir: dir.to_path_buf(),
        resume,
        threads,
        max_cycles,
    }
}

#[test]
fn own_components_train_checkpoint_and_resume_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let c = config();
    let whole = tmp.path().join("whole");
    let s = train_custom(
        Some(&c),
        &opts(&whole, Resume::Never, 2, None),
        &install,
        &mut || false,
        &mut |_| {},
    )
    .unwrap();
    assert!(s.finished && s.cycles >= 4, "{s:?}");

    // The run used them: round-robin final tasks, chains after locomotion, surprise on every
    // tenth step.
    let all = stream(&whole);
    let rollouts: Vec<&serde_json::Value> = all
        .iter()
        .filter(|m| m.0 == "/rollouts")
        .map(|m| &m.2)
        .collect();
    for r in &rollouts {
        let chain: Vec<&str> = r["chain"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_str().unwrap())
            .collect();
        assert_eq!(chain[0], "locomotion", "{r}");
    }
    let first_cycle: Vec<&str> = rollouts
        .iter()
        .filter(|r| r["cycle"] == 1)
        .map(|r| r["final_task"].as_str().unwrap())
        .collect();
    assert_eq!(
        first_cycle, ["locomotion"; 3],
        "all rollouts of a cycle draw from Π before it learns"
    );
    assert!(all.iter().any(|m| m.0 == "/surprise"));

    // The checkpoint names the implementations.
    let (_, newest) = run_checkpoint::list(&whole).unwrap().pop().unwrap();
    let state = read_state(&newest).unwrap();
    let imps = state.agent.implementations.unwrap();
    assert_eq!(
        (
            imps.selector.as_str(),
            imps.planner.as_str(),
            imps.goal_proposal.as_str(),
            imps.surprise.as_str()
        ),
        (
            "test::round_robin",
            "test::locomotion_first",
            "test::next_here",
            "test::every_tenth"
        )
    );
    assert_eq!(imps.learners, vec!["test::damped"; 5]);

    // Interrupted after 3 cycles, resumed on another thread count: the same log.
    let part = tmp.path().join("part");
    let s1 = train_custom(
        Some(&c),
        &opts(&part, Resume::Never, 1, Some(3)),
        &install,
        &mut || false,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(s1.cycles, 3);
    let s2 = train_custom::<ArenaConfig>(
        None,
        &opts(&part, Resume::Required, 2, None),
        &install,
        &mut || false,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(
        (s2.cycles, s2.env_steps, &s2.final_competence),
        (s.cycles, s.env_steps, &s.final_competence)
    );
    assert!(stream(&part) == all, "the resumed run's log differs");

    // The restored agent holds the components' learned values.
    let (agent, _) = run_checkpoint::load_with(&newest, &c, &install).unwrap();
    assert_eq!(agent.selector.state().unwrap()["count"], 3 * s.cycles);
    assert!(agent.learners.iter().any(|l| l.policy.updates() > 0));

    // Resuming with the built-in components is refused, naming both.
    let e = train_with::<ArenaConfig>(
        None,
        &opts(&part, Resume::Auto, 1, None),
        &mut || false,
        &mut |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("test::round_robin") && e.contains("bandit"),
        "{e}"
    );
}
