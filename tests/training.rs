//! The training loop end to end (issue 5): every preset on both arenas, determinism across
//! thread counts, exact resume, and checkpoint error paths.

use std::path::Path;

use cwyc_core::experiment::ConfigLayers;
use cwyc_core::experiment::run_log::REPRODUCIBLE_TOPICS;
use cwyc_core::experiment::{Error, Event, Resume, TrainOptions, train, train_with};
use cwyc_core::record::read_messages;
use cwyc_env::ArenaExperiment as ExperimentConfig;

/// A config small enough for a test: 100-step episodes, tiny networks, few updates.
fn tiny(preset: &str, env: &str, steps: u64) -> ExperimentConfig {
    ConfigLayers {
        preset: Some(preset.into()),
        env_preset: Some(env.into()),
        file: None,
        sets: [
            "env.episode_len=100",
            "agent.rollouts=3",
            "agent.sac.hidden=[32, 32]",
            "agent.sac.train_iterations=8",
            "agent.sac.batch_size=32",
            "agent.forward_model.iterations=10",
            "run.checkpoint_every=2",
            "run.scene_every=2",
            "run.weights_every=1",
            "run.flush_every=8",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("steps={steps}")])
        .collect(),
    }
    .resolve::<cwyc_env::ArenaConfig>()
    .unwrap()
}

fn opts(dir: &Path, threads: usize) -> TrainOptions {
    TrainOptions {
        run_dir: dir.to_path_buf(),
        resume: Resume::Never,
        threads,
        max_cycles: None,
    }
}

/// The log's reproducible messages as `(topic, log_time, json)`.
pub(crate) fn stream(dir: &Path) -> Vec<(String, u64, serde_json::Value)> {
    let (msgs, complete) = read_messages(&dir.join("log.mcap")).unwrap();
    assert!(complete, "a finished run's log has its summary");
    msgs.into_iter()
        .filter(|m| REPRODUCIBLE_TOPICS.contains(&m.topic.as_str()))
        .map(|m| (m.topic, m.log_time, m.json))
        .collect()
}

fn topics(s: &[(String, u64, serde_json::Value)]) -> Vec<&str> {
    let mut t: Vec<&str> = s.iter().map(|m| m.0.as_str()).collect();
    t.sort();
    t.dedup();
    t
}

#[test]
fn every_preset_trains_on_both_arenas() {
    for preset in cwyc_core::experiment::AGENT_PRESETS {
        for (env, _) in cwyc_env::ARENA_PRESETS {
            let dir = tempfile::tempdir().unwrap();
            let c = tiny(preset.name, env, 600);
            let s = train(Some(&c), &opts(dir.path(), 2), &mut || false)
                .unwrap_or_else(|e| panic!("{} on {env}: {e}", preset.name));
            assert!(s.finished && s.env_steps >= 600 && s.cycles == 2, "{s:?}");
            assert_eq!(s.final_competence.len(), 5);
            for f in ["config.toml", "log.mcap", "summary.json"] {
                assert!(dir.path().join(f).is_file(), "{f}");
            }
            let ckpt = s.checkpoint.as_ref().unwrap();
            for f in ["state.bin", "learner-0.bin", "graph.dot", "graph.json"] {
                assert!(ckpt.join(f).is_file(), "{f}");
            }
            let st = stream(dir.path());
            let t = topics(&st);
            for want in [
                "/meta",
                "/competence",
                "/allocation",
                "/planner",
                "/rollouts",
                "/losses",
                "/arena",
            ] {
                assert!(
                    t.contains(&want),
                    "{} on {env}: no {want} in {t:?}",
                    preset.name
                );
            }
            // The logged competence is the summary's.
            let last = st.iter().rev().find(|m| m.0 == "/competence").unwrap();
            for (task, v) in &s.final_competence {
                assert_eq!(last.2["per_task"][task].as_f64().unwrap(), *v);
            }
            // Env steps in the log add up to the rollouts' lengths.
            let steps: u64 = st
                .iter()
                .filter(|m| m.0 == "/rollouts")
                .map(|m| m.2["steps"].as_u64().unwrap())
                .sum();
            assert_eq!(steps, s.env_steps);
        }
    }
}

#[test]
fn same_seed_same_log_whatever_the_thread_count() {
    let c = tiny("cwyc", "tool-use", 1200);
    let (a, b, other) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    train(Some(&c), &opts(a.path(), 1), &mut || false).unwrap();
    train(Some(&c), &opts(b.path(), 2), &mut || false).unwrap();
    let (sa, sb) = (stream(a.path()), stream(b.path()));
    assert!(sa.len() > 20);
    assert_eq!(sa, sb, "1 vs 2 threads");
    // And the seed matters.
    let mut c2 = c.clone();
    c2.seed = 1;
    train(Some(&c2), &opts(other.path(), 2), &mut || false).unwrap();
    let so = stream(other.path());
    let rollouts = |s: &[(String, u64, serde_json::Value)]| -> Vec<serde_json::Value> {
        s.iter()
            .filter(|m| m.0 == "/rollouts")
            .map(|m| m.2.clone())
            .collect()
    };
    assert_ne!(rollouts(&sa), rollouts(&so));
}

#[test]
fn an_interrupted_and_resumed_run_equals_an_uninterrupted_one() {
    // 8 cycles straight vs 3 cycles, stop (checkpoint at 2 and at the stop), resume, 5 more.
    let c = tiny("cwyc", "tool-use", 2400);
    let straight = tempfile::tempdir().unwrap();
    let s1 = train(Some(&c), &opts(straight.path(), 2), &mut || false).unwrap();
    assert_eq!(s1.cycles, 8);

    let resumed = tempfile::tempdir().unwrap();
    let mut first = opts(resumed.path(), 2);
    first.max_cycles = Some(3);
    let part = train(Some(&c), &first, &mut || false).unwrap();
    assert!(!part.finished && part.cycles == 3);
    // A stop requested by the caller checkpoints and reports the interruption.
    let mut calls = 0;
    let mut auto = opts(resumed.path(), 1);
    auto.resume = Resume::Auto;
    let e = train(Some(&c), &auto, &mut || {
        calls += 1;
        calls > 2
    })
    .unwrap_err();
    assert!(matches!(e, Error::Interrupted { cycle: 5 }), "{e}");
    // Resume with the run directory's own config; the driver tells where it starts and every
    // cycle after it (it prints nothing itself).
    let mut rest = opts(resumed.path(), 2);
    rest.resume = Resume::Required;
    let mut events = Vec::new();
    let s2 = train_with::<cwyc_env::ArenaConfig>(None, &rest, &mut || false, &mut |e| {
        events.push(match e {
            Event::Start {
                cycle,
                env_steps,
                resumed_from,
                warnings,
                ..
            } => {
                assert!(warnings.is_empty(), "{warnings:?}");
                assert!(env_steps > 0);
                let from = resumed_from.expect("a resumed session names its checkpoint");
                format!(
                    "start {cycle} {}",
                    from.file_name().unwrap().to_str().unwrap()
                )
            }
            Event::Cycle(st) => {
                assert_eq!(
                    (st.timing.cycle, st.timing.env_steps),
                    (st.cycle, st.env_steps)
                );
                assert!(st.timing.cycle_s > 0.0 && st.timing.steps_per_s > 0.0);
                assert_eq!(
                    st.checkpoint.is_some(),
                    st.cycle % 2 == 0,
                    "cycle {}",
                    st.cycle
                );
                format!("cycle {}", st.cycle)
            }
        })
    })
    .unwrap();
    assert_eq!(
        events,
        ["start 5 cycle-00000005", "cycle 6", "cycle 7", "cycle 8"]
    );
    assert!(s2.finished);
    assert_eq!(s1.cycles, s2.cycles);
    assert_eq!(s1.env_steps, s2.env_steps);
    assert_eq!(s1.final_competence, s2.final_competence);
    assert_eq!(stream(straight.path()), stream(resumed.path()));
    // Bit-identical learners at the end.
    let ck1 = s1.checkpoint.unwrap();
    let ck2 = s2.checkpoint.unwrap();
    for i in 0..5 {
        let f = format!("learner-{i}.bin");
        assert!(
            std::fs::read(ck1.join(&f)).unwrap() == std::fs::read(ck2.join(&f)).unwrap(),
            "{f} differs"
        );
    }
}

#[test]
fn run_directory_and_checkpoint_errors_are_clear() {
    let c = tiny("sac", "tool-use", 300);
    let dir = tempfile::tempdir().unwrap();
    // Resume required but nothing there.
    let mut o = opts(dir.path(), 1);
    o.resume = Resume::Required;
    let e = train(Some(&c), &o, &mut || false).unwrap_err();
    assert!(e.to_string().contains("no checkpoint"), "{e}");
    let s = train(Some(&c), &opts(dir.path(), 1), &mut || false).unwrap();
    // A second fresh start in the same directory is refused.
    let e = train(Some(&c), &opts(dir.path(), 1), &mut || false).unwrap_err();
    assert!(matches!(e, Error::RunExists { .. }), "{e}");
    assert!(e.to_string().contains("already holds a run"), "{e}");
    // Another config cannot resume this run.
    let mut other = c.clone();
    other.seed = 5;
    let mut auto = opts(dir.path(), 1);
    auto.resume = Resume::Auto;
    let e = train(Some(&other), &auto, &mut || false).unwrap_err();
    assert!(e.to_string().contains("another config"), "{e}");

    let ckpt = s.checkpoint.unwrap();
    let state = ckpt.join("state.bin");
    let good = std::fs::read(&state).unwrap();
    let check = |bytes: &[u8], want: &str| {
        std::fs::write(&state, bytes).unwrap();
        let e = train(Some(&c), &auto, &mut || false).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::Checkpoint { .. }), "{msg}");
        assert!(msg.contains(want) && msg.contains("state.bin"), "{msg}");
    };
    check(&good[..good.len() / 2], "truncated");
    let mut flipped = good.clone();
    let n = flipped.len() - 10;
    flipped[n] ^= 0x40;
    check(&flipped, "checksum");
    check(b"PK\x03\x04 not a checkpoint at all", "magic");
    let mut version = good.clone();
    version[8] = 99;
    check(&version, "version");
    // A learner file cut short names the learner's file.
    std::fs::write(&state, &good).unwrap();
    let learner = ckpt.join("learner-3.bin");
    let bytes = std::fs::read(&learner).unwrap();
    std::fs::write(&learner, &bytes[..bytes.len() - 100]).unwrap();
    let e = train(Some(&c), &auto, &mut || false).unwrap_err();
    assert!(e.to_string().contains("learner-3.bin"), "{e}");
}

/// The whole pipeline learns: the `sac` preset through the training loop (rollouts, replay,
/// updates, history) masters locomotion in a small object-free arena, the setting of
/// `sac_learning.rs` (half size 5, goals 1–4 away, 200-step episodes, 2 × 64 units, lr 10⁻³,
/// automatic entropy, reward scale 1, 500 updates per 5 rollouts), and `eval` agrees.
/// Measured (release, seed 0): competence 0.6 after 15.6k steps, 0.9 after 22.9k, 1.0 after 29.9k.
#[test]
fn the_training_loop_learns_locomotion() {
    let c = ConfigLayers {
        preset: Some("sac".into()),
        env_preset: None,
        file: None,
        sets: [
            "env.objects=[]",
            "env.half_size=5.0",
            "env.spawn.max_radius=4.0",
            "env.goals.min_radius=1.0",
            "env.goals.max_radius=4.0",
            "env.episode_len=200",
            "agent.sac.hidden=[64, 64]",
            "agent.sac.lr=1e-3",
            "agent.sac.reward_scale=1.0",
            "agent.sac.entropy={ mode = \"auto\", initial_alpha = 0.1 }",
            "agent.sac.train_iterations=500",
            "agent.history.window=10",
            "run.checkpoint_every=1000",
            "run.scene_every=0",
            "steps=28000",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
    }
    .resolve::<cwyc_env::ArenaConfig>()
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = train(Some(&c), &opts(dir.path(), 2), &mut || false).unwrap();
    let comp = s.final_competence["locomotion"];
    assert!(comp >= 0.8, "competence {comp} after {} steps", s.env_steps);
    let loaded =
        cwyc_core::experiment::eval::load_latest::<cwyc_env::ArenaConfig>(dir.path()).unwrap();
    let opts = cwyc_core::experiment::eval::EvalOptions {
        episodes: 20,
        deterministic: true,
        threads: 2,
        policy: cwyc_core::experiment::PolicyKind::Learned,
    };
    let e = cwyc_core::experiment::eval::evaluate(&loaded, &opts).unwrap();
    let sr = e.tasks["locomotion"].success;
    assert!(sr >= 0.8, "eval success {sr}");
}
