//! Surprise (S13–S14) on a small forward model trained in the real arena, scored by
//! `cwyc surprise`'s diagnostic against the physics' interaction events.
//!
//! The model is the default one (`ForwardModelConfig::default()`), trained as the loop trains
//! it (one `update` per cycle of 5 rollouts, surprise computed before it sees a rollout) on
//! rollouts of a `crafted` agent's chains with the scripted low-level controller, final tasks
//! drawn in turn: real pickups, attachments, carries, the random object's walk and the
//! unresponsive 50 % object, the data a working chain produces. 30 cycles, 150 rollouts (the
//! `crafted` run reaches that many rollouts at ≈ 1.3·10⁵ env steps).

use cwyc_core::RolloutSpec;
use cwyc_core::experiment::eval::Loaded;
use cwyc_core::experiment::run_checkpoint::Progress;
use cwyc_env::Arena;
use cwyc_env::analysis::surprise_check::{Play, check};
use cwyc_env::scripted::Scripted;

/// At the default light carrying (`held_mass_fraction` 0.01). The heavy object's attachment
/// to the carried tool is a *carried* event of the tool, outside its recall: under light
/// carrying it does not change the tool's path (with full mass it did, and the recall bound
/// was measured with those events counted).
#[test]
fn surprise_flags_pickups_and_attachments_and_nothing_else() {
    let config = crate::chains::config("crafted", &[]);
    let mut agent = cwyc_core::experiment::world::build(&config).unwrap();
    let mut arena = Arena::new(config.env.clone()).unwrap();
    let k = agent.task_names().len();
    let mut rng = cwyc_core::Rng::seed_from_u64(11);
    for cycle in 1..=30u64 {
        let mut rollouts = Vec::new();
        for w in 0..5 {
            let spec = RolloutSpec {
                final_task: Some((5 * cycle as usize + w) % k),
                ..RolloutSpec::default()
            };
            let (seed, mut r) = agent.rollout_streams(cycle, w);
            rollouts.push(
                agent
                    .rollout_with(&Scripted, &mut arena, seed, &spec, &mut r)
                    .unwrap()
                    .rollout,
            );
        }
        for r in &rollouts {
            agent.forward_model.observe(r).unwrap();
        }
        agent.forward_model.update(&mut rng).unwrap();
    }
    let mut loaded = Loaded {
        config,
        agent,
        progress: Progress::default(),
        checkpoint: "test".into(),
        warnings: Vec::new(),
    };
    let scripted = check(&mut loaded, 20, Play::Scripted, 3, None).unwrap();
    let random = check(&mut loaded, 20, Play::Random, 3, None).unwrap();
    for (play, report) in [("scripted", &scripted), ("random", &random)] {
        for (name, t) in &report.tasks {
            eprintln!(
                "{play} {name}: {} events, recall {:?}, {} flags, precision {:?}, {} while immovable",
                t.events, t.recall, t.flags, t.precision, t.flags_while_immovable
            );
        }
    }
    for name in ["tool", "heavy", "unreliable"] {
        let t = &scripted.tasks[name];
        assert!(t.events > 0, "{name}: no events in scripted play");
        assert!(t.recall.unwrap() >= 0.7, "{name}: recall {:?}", t.recall);
        assert!(
            t.precision.unwrap_or(0.0) >= 0.8,
            "{name}: precision {:?}",
            t.precision
        );
    }
    // Every attachment of the heavy object happens to the carried tool: a carried event of
    // the tool, not one of its own.
    let tool = &scripted.tasks["tool"];
    assert_eq!(
        tool.carried_events, scripted.tasks["heavy"].events,
        "{tool:?}"
    );
    // The heavy object while the tool is not held cannot move: at most one flag per 20
    // episodes, in either kind of play.
    for report in [&scripted, &random] {
        let heavy = &report.tasks["heavy"];
        assert!(heavy.flags_while_immovable <= 1, "{heavy:?}");
        // The random object's walk is not an interaction.
        assert!(
            report.tasks["random"].flags <= 2,
            "{:?}",
            report.tasks["random"]
        );
    }
}
