//! Hindsight goal relabelling where it matters: a sparse-reward reaching world in which SAC
//! alone rarely sees a success, and SAC with HER's `future` relabelling learns the task in
//! the same number of env steps (`crate::relabel`, `docs/components.md`).

use cwyc_core::env::{EnvSpec, Environment};
use cwyc_core::rng::tag;
use cwyc_core::{
    Agent, AgentConfig, GoalProposalConfig, GoalSpace, PlannerConfig, RelabelConfig, Reward, Rng,
    SelectorConfig, SurpriseConfig, TaskSpec,
};

/// Distance moved per step at full action.
const SPEED: f32 = 0.1;

/// A point in `[−1, 1]²` driven by its action; one task, `reach`, with a small δ, so a
/// random walk of an episode rarely ends within δ of its goal.
struct Reach {
    spec: EnvSpec,
    obs: Vec<f32>,
    goal: Vec<f32>,
}

impl Reach {
    fn new() -> Self {
        let coordinates = vec!["x".to_string(), "y".to_string()];
        let task = TaskSpec {
            name: "reach".into(),
            goal_space: GoalSpace::resolve(&["x", "y"], &coordinates).unwrap(),
            delta: 0.05,
            hold_steps: 1,
        };
        Self {
            spec: EnvSpec {
                bounds: vec![[-1.0, 1.0]; 2],
                coordinates,
                tasks: vec![task],
                action_dim: 2,
                episode_len: 40,
                step_seconds: 0.1,
            },
            obs: vec![0.0; 2],
            goal: vec![0.0; 2],
        }
    }
}

impl Environment for Reach {
    type Frame = ();

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> cwyc_core::Result<&[f32]> {
        let mut rng = Rng::derive(seed, &[tag("reach/reset")]);
        for v in self.obs.iter_mut() {
            *v = rng.uniform_range(-0.5, 0.5);
        }
        // Goals anywhere (at most 2.5 away: 25 of the 40 steps at full speed).
        for g in self.goal.iter_mut() {
            *g = rng.uniform_range(-0.9, 0.9);
        }
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f32]) -> cwyc_core::Result<&[f32]> {
        for (o, a) in self.obs.iter_mut().zip(action) {
            *o = (*o + SPEED * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        Ok(&self.obs)
    }

    fn goal(&self, _task: usize) -> &[f32] {
        &self.goal
    }

    fn frame(&self, _: u64) {}
}

/// Plain goal-conditioned SAC on the one task (the `sac` preset's components), sparse reward.
fn config(relabel: RelabelConfig) -> AgentConfig {
    let mut c = AgentConfig {
        rollouts: 4,
        reward: Reward::Sparse,
        relabel,
        ..AgentConfig::default()
    };
    c.selector = SelectorConfig::Uniform(Default::default());
    c.planner = PlannerConfig::Direct(Default::default());
    c.goal_proposal = GoalProposalConfig::Crafted(Default::default());
    c.forward_model.surprise = SurpriseConfig::Off {};
    c.forward_model.iterations = 1;
    c.forward_model.hidden = vec![8];
    c.sac.hidden = vec![64, 64];
    c.sac.train_iterations = 40;
    c.sac.batch_size = 128;
    c
}

/// The reach competence after `budget` env steps (and the steps actually taken), with the
/// curve every 2000 steps.
fn train(relabel: RelabelConfig, budget: u64) -> (f64, u64, Vec<(u64, f64)>) {
    let mut envs: Vec<Reach> = (0..4).map(|_| Reach::new()).collect();
    let spec = envs[0].spec().clone();
    let mut agent = Agent::new(&config(relabel), &spec, 5).unwrap();
    let (mut steps, mut cycle, mut curve) = (0, 0, Vec::new());
    while steps < budget {
        steps += agent.cycle(&mut envs, cycle, None, 2).unwrap().steps();
        cycle += 1;
        if curve.last().is_none_or(|&(s, _)| steps >= s + 2000) {
            curve.push((steps, agent.history.competences()[0]));
        }
    }
    (agent.history.competences()[0], steps, curve)
}

#[test]
fn her_learns_a_sparse_reward_task_that_sac_alone_does_not_in_the_same_steps() {
    // Measured (seed 5): with HER 0.32 at 10.5k env steps, 0.96 at 14.6k, 1.0 from 16.6k;
    // without, 0.02–0.08 all the way to 30k.
    let budget = 20_000;
    let (with, steps_with, curve_with) = train(RelabelConfig::Future { k: 4 }, budget);
    let (without, steps_without, curve_without) = train(RelabelConfig::Off {}, budget);
    eprintln!("HER: {curve_with:?}\nwithout: {curve_without:?}");
    eprintln!(
        "after {budget} env steps: HER {with:.2} ({steps_with}), without {without:.2} \
         ({steps_without})"
    );
    assert!(
        with >= 0.8,
        "SAC + HER: {with} after {steps_with} env steps"
    );
    assert!(
        without <= 0.3,
        "SAC alone: {without} (HER {with}) after {steps_without} env steps"
    );
}

#[test]
fn relabelling_stores_k_copies_from_the_learners_own_stream() {
    let mut envs: Vec<Reach> = (0..4).map(|_| Reach::new()).collect();
    let spec = envs[0].spec().clone();
    let collect = |relabel: RelabelConfig, threads: usize, envs: &mut Vec<Reach>| {
        let mut agent = Agent::new(&config(relabel), &spec, 5).unwrap();
        let jobs = agent.training_jobs(0, None);
        let mut rollouts = agent.collect(envs, jobs, threads).unwrap();
        let steps: usize = rollouts.iter().map(|r| r.rollout.len()).sum();
        agent.ingest(&mut rollouts).unwrap();
        (
            steps,
            agent.learners[0].replay.len(),
            agent.learners[0].rng.state(),
        )
    };
    let (steps, stored, plain_rng) = collect(RelabelConfig::Off {}, 1, &mut envs);
    assert_eq!(stored, steps);
    let (steps4, stored4, her_rng) = collect(RelabelConfig::Future { k: 4 }, 1, &mut envs);
    assert_eq!((steps4, stored4), (steps, 5 * steps));
    assert_ne!(
        her_rng, plain_rng,
        "the copies draw from the learner's stream"
    );
    // The same copies on another thread count.
    assert_eq!(
        collect(RelabelConfig::Future { k: 4 }, 2, &mut envs),
        (steps4, stored4, her_rng)
    );
}
