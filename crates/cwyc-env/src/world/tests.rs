//! The arena as the experiment driver's world: the agent built for it, its rollouts, and
//! config layering on its presets.

use cwyc_core::experiment::settings::{AGENT_PRESETS, AgentConfig};
use cwyc_core::experiment::world::build;
use cwyc_core::experiment::{ConfigLayers, Error};
use cwyc_core::{Agent, GoalProposalConfig, PlannerConfig, RolloutSpec, SelectorConfig};

use crate::scripted::Scripted;
use crate::{Arena, ArenaConfig, ArenaExperiment as ExperimentConfig};

mod agent {
    use super::*;

    fn small(preset: &str) -> ExperimentConfig {
        let mut c = ConfigLayers {
            preset: Some(preset.into()),
            ..ConfigLayers::default()
        }
        .resolve::<ArenaConfig>()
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
                assert_eq!(l.policy.updates(), 5);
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

mod layers {
    use super::*;

    fn layers(preset: &str, sets: &[&str]) -> ConfigLayers {
        ConfigLayers {
            preset: Some(preset.into()),
            sets: sets.iter().map(|s| s.to_string()).collect(),
            ..ConfigLayers::default()
        }
    }

    #[test]
    fn the_preset_key_selects_the_preset_wherever_it_is_given() {
        let sac = layers("sac", &[]).resolve::<ArenaConfig>().unwrap();
        let by_set = ConfigLayers {
            sets: vec!["preset=sac".into()],
            ..ConfigLayers::default()
        }
        .resolve::<ArenaConfig>()
        .unwrap();
        assert_eq!(by_set, sac);
        let by_file = ConfigLayers {
            file: Some(("f.toml".into(), "preset = \"sac\"\nseed = 3\n".into())),
            ..ConfigLayers::default()
        }
        .resolve::<ArenaConfig>()
        .unwrap();
        assert_eq!(by_file.agent, sac.agent);
        assert_eq!((by_file.preset.as_str(), by_file.seed), ("sac", 3));
        // A run's own config.toml used as a file reproduces that run.
        let own = ConfigLayers {
            file: Some(("config.toml".into(), sac.to_toml_string().unwrap())),
            ..ConfigLayers::default()
        }
        .resolve::<ArenaConfig>()
        .unwrap();
        assert_eq!(own, sac);
        let env = ConfigLayers {
            sets: vec!["env_preset=distractor".into()],
            ..ConfigLayers::default()
        }
        .resolve::<ArenaConfig>()
        .unwrap();
        assert_eq!(env.env, ArenaConfig::preset("distractor").unwrap());
        for (layers, needle) in [
            (
                layers("cwyc", &["preset=sac"]),
                "contradicts `cwyc` from the preset argument",
            ),
            (
                ConfigLayers {
                    file: Some(("f.toml".into(), "preset = \"crafted\"".into())),
                    sets: vec!["preset=sac".into()],
                    ..ConfigLayers::default()
                },
                "contradicts `crafted` from preset in f.toml",
            ),
            (layers("cwyc", &["preset=bogus"]), "contradicts"),
            (
                ConfigLayers {
                    sets: vec!["preset=bogus".into()],
                    ..ConfigLayers::default()
                },
                "bogus",
            ),
            (
                ConfigLayers {
                    sets: vec!["env_preset=moon".into()],
                    ..ConfigLayers::default()
                },
                "moon",
            ),
            (layers("cwyc", &["preset=3"]), "must be a string"),
        ] {
            let err = layers.resolve::<ArenaConfig>().unwrap_err().to_string();
            assert!(err.contains(needle), "{err}");
        }
        let mut text = sac.to_toml_string().unwrap();
        text = text.replace("preset = \"sac\"", "preset = \"bogus\"");
        let err = ExperimentConfig::from_toml_str(&text, "config.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bogus"), "{err}");
    }

    #[test]
    fn every_preset_resolves_on_every_arena() {
        for p in AGENT_PRESETS {
            assert!(!p.description().is_empty(), "{} has no description", p.name);
            for (env, _) in crate::ARENA_PRESETS {
                let c = ConfigLayers {
                    env_preset: Some(env.to_string()),
                    ..layers(p.name, &[])
                }
                .resolve::<ArenaConfig>()
                .unwrap_or_else(|e| panic!("{} on {env}: {e}", p.name));
                assert_eq!(c.preset, p.name);
                // The written config reads back to the same value.
                let text = c.to_toml_string().unwrap();
                assert_eq!(ExperimentConfig::from_toml_str(&text, "t").unwrap(), c);
            }
        }
    }

    #[test]
    fn presets_select_their_alternatives() {
        let sac = layers("sac", &[]).resolve::<ArenaConfig>().unwrap();
        assert!(matches!(sac.agent.selector, SelectorConfig::Uniform(_)));
        assert!(matches!(sac.agent.planner, PlannerConfig::Direct(_)));
        let crafted = layers("crafted", &[]).resolve::<ArenaConfig>().unwrap();
        assert!(matches!(crafted.agent.planner, PlannerConfig::Crafted(_)));
        assert!(matches!(
            crafted.agent.goal_proposal,
            GoalProposalConfig::Crafted(_)
        ));
        let cwyc = layers("cwyc", &[]).resolve::<ArenaConfig>().unwrap();
        assert_eq!(cwyc, ExperimentConfig::default());
    }

    #[test]
    fn sets_override_and_switch_kinds() {
        let c = layers(
            "cwyc",
            &[
                "agent.sac.lr=0.001",
                "seed=7",
                "agent.planner.kind=\"direct\"",
            ],
        )
        .resolve::<ArenaConfig>()
        .unwrap();
        assert_eq!(c.agent.sac.lr, 0.001);
        assert_eq!(c.seed, 7);
        assert!(matches!(c.agent.planner, PlannerConfig::Direct(_)));
        // Switching back to the learned kinds from a preset that replaced them gives every
        // setting of the learned kind its default, not some older value.
        let c = layers(
            "crafted",
            &[
                "agent.planner.kind=learned",
                "agent.goal_proposal.kind=learned",
            ],
        )
        .resolve::<ArenaConfig>()
        .unwrap();
        assert_eq!(c.agent, AgentConfig::default());
        // A bare word is a string.
        let c = layers("cwyc", &["agent.selector.kind=uniform"])
            .resolve::<ArenaConfig>()
            .unwrap();
        assert!(matches!(c.agent.selector, SelectorConfig::Uniform(_)));
        let c = layers(
            "cwyc",
            &["agent.sac.entropy={ mode = \"auto\", initial_alpha = 0.1 }"],
        )
        .resolve::<ArenaConfig>()
        .unwrap();
        assert!(matches!(
            c.agent.sac.entropy,
            cwyc_core::Entropy::Auto { initial_alpha, target: None } if initial_alpha == 0.1
        ));
    }

    #[test]
    fn errors_name_the_key() {
        let e = layers("cwyc", &["agent.sac.lrr=0.1"])
            .resolve::<ArenaConfig>()
            .unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("agent.sac") && msg.contains("lrr"), "{msg}");
        let e = layers("cwyc", &["agent.sac.lr=fast"])
            .resolve::<ArenaConfig>()
            .unwrap_err();
        assert!(e.to_string().contains("agent.sac.lr"), "{e}");
        let e = layers("cwyc", &["seed"])
            .resolve::<ArenaConfig>()
            .unwrap_err();
        assert!(e.to_string().contains("key.path=value"), "{e}");
        let e = layers("nope", &[]).resolve::<ArenaConfig>().unwrap_err();
        assert!(matches!(e, Error::UnknownPreset { .. }), "{e}");
        let e = layers("cwyc", &["agent.rollouts=0"])
            .resolve::<ArenaConfig>()
            .unwrap_err();
        assert!(e.to_string().contains("agent.rollouts"), "{e}");
        let e = layers("cwyc", &["agent.sac.lr=-1"])
            .resolve::<ArenaConfig>()
            .unwrap_err();
        assert!(e.to_string().contains("agent.sac"), "{e}");
    }

    /// Every `u64` seed and budget (documented range 0 to 2⁶⁴ − 1) is accepted and round-trips
    /// through `config.toml` (an integer up to 2⁶³ − 1, a decimal string above); a config
    /// written as before still reads; what is out of range is an error stating the range.
    #[test]
    fn every_u64_seed_and_budget_round_trips_through_config_toml() {
        for v in [
            1,
            i64::MAX as u64,
            i64::MAX as u64 + 1,
            u64::MAX - 1,
            u64::MAX,
        ] {
            for sets in [
                [format!("seed={v}"), format!("steps={v}")],
                [format!("seed=\"{v}\""), format!("steps=\"{v}\"")],
            ] {
                let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
                let c = layers("cwyc", &sets).resolve::<ArenaConfig>().unwrap();
                assert_eq!((c.seed, c.steps), (v, v));
                let text = c.to_toml_string().unwrap();
                let integer = format!("\nseed = {v}\n");
                let string = format!("\nseed = \"{v}\"\n");
                let wide = i64::try_from(v).is_err();
                assert!(
                    text.contains(if wide { &string } else { &integer }),
                    "{v}: {text}"
                );
                let back = ExperimentConfig::from_toml_str(&text, "config.toml").unwrap();
                assert_eq!(back, c);
            }
        }
        // A config.toml of before (integers) reads as it did and is written the same.
        let c = ExperimentConfig::default();
        let text = c.to_toml_string().unwrap();
        assert!(text.contains("\nseed = 0\n") && text.contains("\nsteps = 10000000\n"));
        assert_eq!(ExperimentConfig::from_toml_str(&text, "x").unwrap(), c);
        for bad in [
            "-1",
            "18446744073709551616",
            "\"18446744073709551616\"",
            "1.5",
            "\"-3\"",
            "\"\"",
        ] {
            let e = layers("cwyc", &[&format!("seed={bad}")])
                .resolve::<ArenaConfig>()
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("seed") && e.contains("18446744073709551615"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn same_run_ignores_budget_only() {
        let a = ExperimentConfig::default();
        let mut b = a.clone();
        b.steps += 1;
        b.run.scene_every = 3;
        assert!(a.same_run_as(&b));
        b.seed = 1;
        assert!(!a.same_run_as(&b));
    }
}

/// `docs/reliability.md` states the bounds the code enforces (the substeps' bound was
/// documented as 1000 while the arena refused more than 100).
#[test]
fn the_documented_bounds_are_the_enforced_ones() {
    use cwyc_core::experiment::settings::limits;
    let doc = include_str!("../../../../docs/reliability.md").replace('\n', " ");
    let doc = doc.split_whitespace().collect::<Vec<_>>().join(" ");
    for stated in [
        format!("`env.physics.substeps` ≤ {}", crate::config::MAX_SUBSTEPS),
        format!("`env.half_size` ≤ {}", crate::config::MAX_HALF_SIZE),
        format!("`env.physics.gravity` ≤ {}", crate::config::MAX_GRAVITY),
        format!("`agent.rollouts` ≤ {}", limits::ROLLOUTS),
        format!(
            "network widths ≤ {} in ≤ {} layers",
            limits::HIDDEN_WIDTH,
            limits::HIDDEN_LAYERS
        ),
    ] {
        // The number whole (`≤ 100` is not `≤ 1000`).
        let whole = doc
            .match_indices(&stated)
            .any(|(at, _)| !doc[at + stated.len()..].starts_with(|c: char| c.is_ascii_digit()));
        assert!(whole, "docs/reliability.md does not state {stated}");
    }
    let mut c = ExperimentConfig::default();
    c.env.physics.substeps = crate::config::MAX_SUBSTEPS;
    c.validate().unwrap();
    c.env.physics.substeps += 1;
    assert!(
        c.validate()
            .unwrap_err()
            .to_string()
            .contains("physics.substeps")
    );
}
