//! CWYC on an environment of your own: a point-mass world with one pushable box, written
//! against the public [`Environment`] trait only, trains through the same cycle
//! ([`Agent::cycle`]) the `cwyc` program runs on the arena.

mod worlds;

use cwyc_core::env::{EnvSpec, Environment};
use cwyc_core::{
    ActRequest, Agent, AgentConfig, Controller, Error, FrameSchedule, Rng, RolloutJob, RolloutSpec,
};
use worlds::TestWorld;

/// The point-mass world of `tests/worlds` (a point agent in `[−1, 1]²` and a box it pushes
/// along when it touches it; tasks `reach` and `push`), with faults to inject for the error
/// paths. Rewards and success are the agent's business (core's tasks), as in the arena.
struct PointMass {
    world: worlds::PointMass,
    /// Fails every step after this many (to test error paths); `usize::MAX` = never.
    fail_after: usize,
    steps: usize,
    /// A broken world: `reset` returns one value too few, or `goal` one value too few.
    short_reset: bool,
    short_goal: bool,
}

#[derive(Debug, thiserror::Error)]
#[error("the point mass refuses to move: {0}")]
struct PointMassError(String);

impl PointMass {
    fn new() -> Self {
        Self {
            world: worlds::PointMass::make(),
            fail_after: usize::MAX,
            steps: 0,
            short_reset: false,
            short_goal: false,
        }
    }
}

impl Environment for PointMass {
    type Frame = [f32; 4];

    fn spec(&self) -> &EnvSpec {
        self.world.spec()
    }

    fn reset(&mut self, seed: u64) -> cwyc_core::Result<&[f32]> {
        self.steps = 0;
        let obs = self.world.reset(seed)?;
        Ok(&obs[..4 - usize::from(self.short_reset)])
    }

    fn step(&mut self, action: &[f32]) -> cwyc_core::Result<&[f32]> {
        if action.len() != 2 || action.iter().any(|a| !a.is_finite()) {
            return Err(Error::environment(PointMassError(format!(
                "action {action:?}"
            ))));
        }
        if self.steps >= self.fail_after {
            return Err(Error::environment(PointMassError("worn out".into())));
        }
        self.steps += 1;
        self.world.step(action)
    }

    fn goal(&self, task: usize) -> &[f32] {
        let g = self.world.goal(task);
        &g[..2 - usize::from(self.short_goal)]
    }

    fn frame(&self, log_time_ns: u64) -> [f32; 4] {
        self.world.frame(log_time_ns)
    }
}

/// The full CWYC agent (learned Π, B, G, surprise), small enough for a test.
fn config() -> AgentConfig {
    let mut c = AgentConfig {
        rollouts: 4,
        ..AgentConfig::default()
    };
    c.sac.hidden = vec![64, 64];
    c.sac.train_iterations = 40;
    c.sac.batch_size = 128;
    c.forward_model.iterations = 20;
    c.forward_model.hidden = vec![32];
    if let cwyc_core::GoalProposalConfig::Learned(g) = &mut c.goal_proposal {
        g.iterations = 10;
    }
    c
}

fn envs(n: usize) -> Vec<PointMass> {
    (0..n).map(|_| PointMass::new()).collect()
}

#[test]
fn the_loop_learns_to_reach_in_the_point_mass_world() {
    let env = PointMass::new();
    let mut agent = Agent::new(&config(), env.spec(), 3).unwrap();
    let mut envs = envs(4);
    let mut reached = None;
    let mut steps = 0;
    for c in 0..150u64 {
        let cycle = agent.cycle(&mut envs, c, None, 2).unwrap();
        steps += cycle.steps();
        assert_eq!(cycle.rollouts.len(), 4);
        assert_eq!(cycle.learn.sac.len(), 2);
        let reach = agent.history.competences()[0];
        if c % 10 == 0 {
            eprintln!(
                "cycle {c}: {steps} steps, competence {:?}",
                agent.history.competences()
            );
        }
        if agent.history.attempts(0) >= 20 && reach >= 0.8 {
            reached = Some(c);
            break;
        }
    }
    let c = reached.unwrap_or_else(|| {
        panic!(
            "reach not learned in 150 cycles: competence {:?}",
            agent.history.competences()
        )
    });
    eprintln!("reach ≥ 0.8 at cycle {c} ({steps} env steps)");
}

#[test]
fn cycles_do_not_depend_on_the_thread_count() {
    let run = |threads: usize| {
        let mut agent = Agent::new(&config(), PointMass::new().spec(), 11).unwrap();
        let mut envs = envs(4);
        let mut rollouts = Vec::new();
        for c in 0..3 {
            let cycle = agent.cycle(&mut envs, c, None, threads).unwrap();
            rollouts.extend(cycle.rollouts.into_iter().map(|r| r.rollout));
        }
        let state = serde_json::to_string(&agent.state().unwrap()).unwrap();
        let weights: Vec<Vec<f32>> = agent
            .learners
            .iter()
            .map(|l| {
                l.policy
                    .act(
                        &[0.1, 0.2, 0.3, 0.4],
                        &[0.5, 0.6],
                        true,
                        &mut Rng::seed_from_u64(0),
                    )
                    .unwrap()
            })
            .collect();
        (rollouts, state, weights)
    };
    let one = run(1);
    let two = run(2);
    assert!(one.0 == two.0, "rollouts differ between 1 and 2 threads");
    assert!(
        one.1 == two.1,
        "agent states differ between 1 and 2 threads"
    );
    assert_eq!(one.2, two.2);
    // Different workers get different episodes.
    assert_ne!(one.0[0].observations(), one.0[1].observations());
}

#[test]
fn rollouts_record_frames_and_follow_the_environment() {
    let mut env = PointMass::new();
    let agent = Agent::new(&config(), env.spec(), 5).unwrap();
    let spec = RolloutSpec {
        final_task: Some(0),
        frames: Some(FrameSchedule {
            every: 3,
            start_ns: 1_000,
        }),
        ..RolloutSpec::default()
    };
    let (seed, mut rng) = agent.rollout_streams(0, 0);
    let ep = agent.rollout(&mut env, seed, &spec, &mut rng).unwrap();
    let t = ep.rollout.len();
    assert!(t > 0 && t <= 25);
    // A frame at steps 0, 3, 6, …, stamped 1000 ns + t · 0.1 s.
    let at: Vec<u64> = ep.frames.iter().map(|f| f.time_ns).collect();
    let want: Vec<u64> = (0..=t)
        .step_by(3)
        .map(|s| 1_000 + s as u64 * 100_000_000)
        .collect();
    assert_eq!(at, want);
    assert_eq!(ep.frames[0].frame.to_vec(), ep.rollout.obs(0));
    assert_eq!(ep.rollout.solvable(), [true, true]);
    assert_eq!(ep.rollout.env_seed(), seed);
    // The final goal is the environment's, and rewards are −‖s' − g‖ of the reach task.
    env.reset(seed).unwrap();
    let goal = env.goal(0).to_vec();
    assert_eq!(ep.rollout.goal(0), goal.as_slice());
    let r0 = -((ep.rollout.obs(1)[0] - goal[0]).powi(2) + (ep.rollout.obs(1)[1] - goal[1]).powi(2))
        .sqrt();
    assert!((ep.rollout.reward(0) - r0).abs() < 1e-6);
}

/// A controller that asks for a 3-d action in a 2-d world.
struct Wrong;

impl Controller<PointMass> for Wrong {
    fn act(&self, _: &ActRequest<'_, PointMass>, _: &mut Rng) -> cwyc_core::Result<Vec<f32>> {
        Ok(vec![0.0; 3])
    }
}

#[test]
fn the_environments_errors_and_misuse_reach_the_caller() {
    let mut env = PointMass::new();
    let agent = Agent::new(&config(), env.spec(), 5).unwrap();
    let mut rng = Rng::seed_from_u64(1);
    let e = agent
        .rollout_with(&Wrong, &mut env, 1, &RolloutSpec::default(), &mut rng)
        .unwrap_err();
    assert!(matches!(e, Error::Environment(_)), "{e:?}");
    assert!(e.to_string().contains("refuses to move"), "{e}");
    // A failure in the middle of a cycle stops it with that error.
    let mut envs = envs(4);
    envs[2].fail_after = 3;
    let mut learning = Agent::new(&config(), env.spec(), 5).unwrap();
    let e = learning.cycle(&mut envs, 0, None, 2).unwrap_err();
    assert!(e.to_string().contains("worn out"), "{e}");
    // Fewer environments than rollouts.
    let e = agent
        .collect(
            &mut [PointMass::new()],
            vec![
                RolloutJob {
                    env_seed: 0,
                    rng: Rng::seed_from_u64(0),
                    spec: RolloutSpec::default()
                };
                2
            ],
            1,
        )
        .unwrap_err();
    assert!(
        e.to_string().contains("1 environments for 2 rollouts"),
        "{e}"
    );
    // An environment of another layout than the agent was built for.
    let mut other = PointMass::new();
    other.world.spec.tasks.pop();
    let e = agent
        .rollout(&mut other, 0, &RolloutSpec::default(), &mut rng)
        .unwrap_err();
    assert!(e.to_string().contains("built for"), "{e}");
    // A world that breaks its own layout: an error, not a panic.
    let mut short = PointMass::new();
    short.short_reset = true;
    let e = agent
        .rollout(&mut short, 0, &RolloutSpec::default(), &mut rng)
        .unwrap_err();
    assert!(e.to_string().contains("environment's reset"), "{e}");
    let mut short = PointMass::new();
    short.short_goal = true;
    let e = agent
        .rollout(&mut short, 0, &RolloutSpec::default(), &mut rng)
        .unwrap_err();
    assert!(e.to_string().contains("environment's goal of task"), "{e}");
}

#[test]
fn an_inconsistent_environment_is_refused_when_the_agent_is_built() {
    let check = |edit: &dyn Fn(&mut EnvSpec), want: &str| {
        let mut spec = PointMass::new().world.spec;
        edit(&mut spec);
        let e = Agent::new(&config(), &spec, 0).err().expect("refused");
        assert!(e.to_string().contains(want), "{e} (wanted `{want}`)");
    };
    check(
        &|s| s.bounds.pop().map(drop).unwrap_or(()),
        "3 ranges for 4 coordinates",
    );
    check(
        &|s| s.bounds[1] = [1.0, -1.0],
        "`agent.y`: [1, -1] is no range",
    );
    check(
        &|s| s.tasks[1].name = "reach".into(),
        "two tasks are called `reach`",
    );
    check(&|s| s.action_dim = 0, "env.action_dim");
    check(&|s| s.episode_len = 0, "env.episode_len");
    check(&|s| s.step_seconds = f32::NAN, "env.step_seconds");
    check(&|s| s.tasks.clear(), "at least one task");
    check(
        &|s| s.tasks[0].goal_space.indices = vec![9, 1],
        "outside an observation of 4",
    );
    // A margin wider than the world: refused for a goal coordinate, named. The margin is in
    // units of δ (0.15 here): 7·0.15 > 1.
    let mut c = config();
    c.goal_margin = 7.0;
    let e = Agent::new(&c, PointMass::new().spec(), 0)
        .err()
        .expect("refused");
    assert!(e.to_string().contains("agent.goal_margin"), "{e}");
    assert!(e.to_string().contains("`agent.x`"), "{e}");
    // A narrow coordinate no goal lives in (a flag in [0, 1]) is fine with the default margin,
    // and left free; goal coordinates are shrunk by the margin.
    let mut spec = PointMass::new().world.spec;
    spec.coordinates.push("flag".into());
    spec.bounds.push([0.0, 1.0]);
    let mut c = config();
    c.goal_margin = 0.6;
    let agent = Agent::new(&c, &spec, 0).unwrap();
    let b = agent.goal_bounds();
    assert_eq!(b.range(4), Some([f32::NEG_INFINITY, f32::INFINITY]));
    let m = 0.6 * spec.tasks[0].delta;
    assert_eq!(b.range(0), Some([-1.0 + m, 1.0 - m]));
    // 6.6·0.15 < 1 leaves room; in world units 6.6 would not.
    c.goal_margin = 6.6;
    assert!(Agent::new(&c, &spec, 0).is_ok());
}

/// The learners discount by the world's rollout length (`sac.max_horizon_fraction`): the
/// horizon `1/(1 − γ)` is at most 0.4 `T_T`, so 0.9 for this world's 25-step rollouts, and the
/// paper's 0.99 where `T_T` is long (the arena's 1600). Their reward scale is the paper's 5,
/// or 5 / δ = 5 / 0.15 with `sac.reward_unit = "delta"`.
#[test]
fn the_learners_discount_follows_the_rollout_length() {
    let learners = |spec: &EnvSpec, c: &AgentConfig| -> Vec<cwyc_core::SacConfig> {
        let agent = Agent::new(c, spec, 0).unwrap();
        agent
            .learners
            .iter()
            .map(|l| {
                let sac: &cwyc_core::Sac = l.policy.as_any().downcast_ref().unwrap();
                sac.config().clone()
            })
            .collect()
    };
    let discounts = |spec: &EnvSpec, c: &AgentConfig| -> Vec<f32> {
        learners(spec, c).iter().map(|l| l.discount).collect()
    };
    let mut delta = config();
    delta.sac.reward_unit = cwyc_core::sac::RewardUnit::Delta;
    let scales: Vec<f32> = learners(&PointMass::new().world.spec, &delta)
        .iter()
        .map(|l| l.reward_scale)
        .collect();
    assert!(
        scales.iter().all(|s| (s - 5.0 / 0.15).abs() < 1e-4),
        "{scales:?}"
    );
    assert!(
        learners(&PointMass::new().world.spec, &config())
            .iter()
            .all(|l| l.reward_scale == 5.0)
    );
    let mut spec = PointMass::new().world.spec;
    let c = config();
    let short = discounts(&spec, &c);
    assert_eq!(short.len(), spec.tasks.len());
    assert!(short.iter().all(|g| (g - 0.9).abs() < 1e-6), "{short:?}");
    spec.episode_len = 1600;
    assert!(discounts(&spec, &c).iter().all(|&g| g == 0.99));
    // The rule off: the configured discount everywhere.
    spec.episode_len = 25;
    let mut off = config();
    off.sac.max_horizon_fraction = 1e9;
    assert!(discounts(&spec, &off).iter().all(|&g| g == 0.99));
}

/// The point-mass world as a world of the experiment driver: its description is plain data
/// (the run's `config.toml` holds it), so a run is re-made from its directory alone.
mod through_the_driver {
    use super::*;
    use cwyc_core::experiment::eval::{EvalOptions, evaluate, load_latest};
    use cwyc_core::experiment::run_log::REPRODUCIBLE_TOPICS;
    use cwyc_core::experiment::{
        Event, ExperimentConfig, PolicyKind, Resume, TrainOptions, World, train, train_with,
    };
    use serde::{Deserialize, Serialize};
    use std::path::Path;

    /// The description: the rollout length is the one setting of this world.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct PointMassWorld {
        episode_len: usize,
    }

    impl World for PointMassWorld {
        type Env = PointMass;
        type Frame = [f32; 4];
        const KIND: &'static str = "point-mass";
        const FRAME_TOPIC: Option<(&'static str, &'static str)> =
            Some(("/point_mass", "test.PointMassFrame"));

        fn default_preset() -> &'static str {
            "point-mass"
        }

        fn preset(name: &str) -> Option<Self> {
            (name == "point-mass").then_some(Self { episode_len: 25 })
        }

        fn preset_names() -> Vec<String> {
            vec!["point-mass".into()]
        }

        fn validate(&self) -> cwyc_core::experiment::Result<()> {
            if !(1..=1000).contains(&self.episode_len) {
                return Err(cwyc_core::experiment::Error::config(
                    "env.episode_len",
                    "must be in 1..=1000",
                ));
            }
            Ok(())
        }

        fn make(&self) -> cwyc_core::experiment::Result<PointMass> {
            let mut env = PointMass::new();
            env.world.spec.episode_len = self.episode_len;
            Ok(env)
        }

        fn max_competence(&self) -> Option<f64> {
            Some(1.0)
        }
    }

    fn experiment(steps: u64) -> ExperimentConfig<PointMassWorld> {
        let mut c = ExperimentConfig::with_world("point-mass", PointMassWorld { episode_len: 25 });
        c.agent = config();
        c.seed = 11;
        c.steps = steps;
        c.run.checkpoint_every = 3;
        c.run.scene_every = 2;
        c.run.weights_every = 2;
        c
    }

    fn opts(dir: &Path, resume: Resume, threads: usize) -> TrainOptions {
        TrainOptions {
            run_dir: dir.to_path_buf(),
            resume,
            threads,
            max_cycles: None,
        }
    }

    /// Every message of a log on the reproducible topics and the world's frame topic.
    fn messages(dir: &Path) -> Vec<(String, u64, Vec<u8>)> {
        let mut out = Vec::new();
        let complete = cwyc_core::record::for_each_raw(&dir.join("log.mcap"), |t, _, time, d| {
            if REPRODUCIBLE_TOPICS.contains(&t) || t == "/point_mass" {
                out.push((t.to_string(), time, d.to_vec()));
            }
            true
        })
        .unwrap();
        assert!(complete);
        out
    }

    #[test]
    fn trains_with_a_run_directory_log_and_checkpoints_and_resumes_exactly() {
        let tmp = tempfile::tempdir().unwrap();
        let whole = tmp.path().join("whole");
        let s = train(
            Some(&experiment(1500)),
            &opts(&whole, Resume::Never, 2),
            &mut || false,
        )
        .unwrap();
        assert!(s.finished && s.env_steps >= 1500, "{s:?}");
        assert_eq!(
            (s.world.as_str(), s.max_competence),
            ("point-mass", Some(1.0))
        );
        for f in ["config.toml", "log.mcap", "summary.json", "checkpoints"] {
            assert!(whole.join(f).exists(), "{f} missing");
        }
        let all = messages(&whole);
        let frames = all.iter().filter(|m| m.0 == "/point_mass").count();
        assert!(frames > 0, "no frames logged");
        assert!(all.iter().any(|m| m.0 == "/meta"));

        // Interrupted after 4 cycles, then resumed from the directory alone, on another
        // thread count: the same log, message for message.
        let part = tmp.path().join("part");
        let mut first = opts(&part, Resume::Never, 1);
        first.max_cycles = Some(4);
        let s1 = train(Some(&experiment(1500)), &first, &mut || false).unwrap();
        assert!(!s1.finished && s1.cycles == 4);
        let mut resumed_from = None;
        let s2 = train_with::<PointMassWorld>(
            None,
            &opts(&part, Resume::Required, 2),
            &mut || false,
            &mut |e| {
                if let Event::Start { cycle, .. } = e {
                    resumed_from = Some(cycle);
                }
            },
        )
        .unwrap();
        assert_eq!(resumed_from, Some(4));
        assert_eq!(
            (s2.cycles, s2.env_steps, &s2.final_competence),
            (s.cycles, s.env_steps, &s.final_competence)
        );
        assert!(messages(&part) == all, "the resumed run's log differs");

        // Evaluation and the analyses read the run as they read an arena's.
        let loaded = load_latest::<PointMassWorld>(&part).unwrap();
        let report = evaluate(
            &loaded,
            &EvalOptions {
                episodes: 8,
                deterministic: true,
                threads: 2,
                policy: PolicyKind::Learned,
            },
        )
        .unwrap();
        assert_eq!(report.tasks["reach"].episodes, 8);
        assert_eq!(report.env_steps, s.env_steps);
        let e = evaluate(
            &loaded,
            &EvalOptions {
                episodes: 8,
                deterministic: true,
                threads: 2,
                policy: PolicyKind::Scripted,
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("no scripted controller"), "{e}");

        // Another world's description in the directory is another run.
        let mut other = experiment(3000);
        other.env.episode_len = 30;
        let e = train(Some(&other), &opts(&part, Resume::Auto, 1), &mut || false).unwrap_err();
        assert!(e.to_string().contains("another config"), "{e}");
        // And an arena's reader refuses it by kind (here: a world of another kind).
        let text = std::fs::read_to_string(part.join("config.toml")).unwrap();
        assert!(text.contains("world = \"point-mass\""), "{text}");
    }

    #[test]
    fn a_world_error_mid_run_is_the_callers_and_leaves_a_resumable_run() {
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        struct Failing {
            fail_after: usize,
        }
        impl World for Failing {
            type Env = PointMass;
            type Frame = [f32; 4];
            const KIND: &'static str = "failing-point-mass";
            const FRAME_TOPIC: Option<(&'static str, &'static str)> = None;
            fn default_preset() -> &'static str {
                "failing"
            }
            fn preset(_: &str) -> Option<Self> {
                None
            }
            fn preset_names() -> Vec<String> {
                Vec::new()
            }
            fn validate(&self) -> cwyc_core::experiment::Result<()> {
                Ok(())
            }
            fn make(&self) -> cwyc_core::experiment::Result<PointMass> {
                let mut env = PointMass::new();
                env.fail_after = self.fail_after;
                Ok(env)
            }
        }
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        let mut c = ExperimentConfig::with_world("failing", Failing { fail_after: 10 });
        c.agent = config();
        c.steps = 500;
        let e = train(Some(&c), &opts(&dir, Resume::Never, 1), &mut || false).unwrap_err();
        assert!(e.to_string().contains("worn out"), "{e}");
        assert!(e.world_source().is_some(), "{e:?}");
        // Nothing was checkpointed: the directory holds a run that cannot be resumed, and
        // that no new run replaces.
        let log = std::fs::read(dir.join("log.mcap")).unwrap();
        let e = train(Some(&c), &opts(&dir, Resume::Required, 1), &mut || false).unwrap_err();
        assert!(e.to_string().contains("no checkpoint"), "{e}");
        let mut other = c.clone();
        other.seed = 9;
        let e = train(Some(&other), &opts(&dir, Resume::Never, 1), &mut || false).unwrap_err();
        assert!(e.to_string().contains("already holds a run"), "{e}");
        let e = train(Some(&other), &opts(&dir, Resume::Auto, 1), &mut || false).unwrap_err();
        assert!(e.to_string().contains("another run"), "{e}");
        assert_eq!(std::fs::read(dir.join("log.mcap")).unwrap(), log);
        // The same run again starts from the beginning (it redoes what it had done).
        let e = train(Some(&c), &opts(&dir, Resume::Auto, 1), &mut || false).unwrap_err();
        assert!(e.to_string().contains("worn out"), "{e}");
    }
}
