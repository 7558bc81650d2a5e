//! Hardening of the run directory: one writer at a time, rejected commands leave it
//! byte-identical, an unusable newest checkpoint falls back to the previous one, damaged logs
//! are reported instead of read, and no `--set` input panics.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;

use cwyc_core::experiment::ConfigLayers;
use cwyc_core::experiment::run_log::REPRODUCIBLE_TOPICS;
use cwyc_core::experiment::{Error, Resume, TrainOptions, train};
use cwyc_core::record::read_messages;
use cwyc_core::rng::Rng;
use cwyc_env::ArenaExperiment as ExperimentConfig;

fn tiny(steps: u64, extra: &[&str]) -> ExperimentConfig {
    ConfigLayers {
        preset: Some("sac".into()),
        sets: [
            "env.episode_len=100",
            "agent.rollouts=3",
            "agent.sac.hidden=[16, 16]",
            "agent.sac.train_iterations=4",
            "agent.sac.batch_size=16",
            "agent.forward_model.iterations=10",
            "run.checkpoint_every=2",
            "run.keep_checkpoints=3",
            "run.flush_every=8",
        ]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .chain([format!("steps={steps}")])
        .collect(),
        ..ConfigLayers::default()
    }
    .resolve::<cwyc_env::ArenaConfig>()
    .unwrap()
}

fn opts(dir: &Path, resume: Resume) -> TrainOptions {
    TrainOptions {
        run_dir: dir.to_path_buf(),
        resume,
        threads: 1,
        max_cycles: None,
    }
}

/// Every file under `dir` with its bytes (directories as empty entries).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Option<Vec<u8>>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Option<Vec<u8>>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(root).unwrap().to_path_buf();
            if p.is_dir() {
                out.insert(rel, None);
                walk(root, &p, out);
            } else {
                out.insert(rel, Some(std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = BTreeMap::new();
    if dir.exists() {
        walk(dir, dir, &mut out);
    }
    out
}

fn stream(dir: &Path) -> Vec<(String, u64, serde_json::Value)> {
    let (msgs, complete) = read_messages(&dir.join("log.mcap")).unwrap();
    assert!(complete);
    msgs.into_iter()
        .filter(|m| REPRODUCIBLE_TOPICS.contains(&m.topic.as_str()))
        .map(|m| (m.topic, m.log_time, m.json))
        .collect()
}

#[test]
fn a_second_session_on_a_run_directory_is_refused_while_the_first_runs() {
    let c = tiny(1500, &[]);
    let dir = tempfile::tempdir().unwrap();
    let (held_tx, held_rx) = mpsc::channel();
    let (go_tx, go_rx) = mpsc::channel::<()>();
    let first = {
        let (c, o) = (c.clone(), opts(dir.path(), Resume::Auto));
        std::thread::spawn(move || {
            let mut calls = 0;
            train(Some(&c), &o, &mut || {
                calls += 1;
                // Hold the directory after two cycles (a checkpoint exists) until released.
                if calls == 3 {
                    held_tx.send(()).unwrap();
                    go_rx.recv().unwrap();
                }
                false
            })
            .map_err(Box::new)
        })
    };
    held_rx.recv().unwrap();
    let before = snapshot(dir.path());
    for resume in [Resume::Auto, Resume::Never, Resume::Required] {
        let e = train(Some(&c), &opts(dir.path(), resume.clone()), &mut || false).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("in use by another cwyc process")
                && msg.contains(&format!("pid {}", std::process::id())),
            "{resume:?}: {msg}"
        );
        let e =
            train::<cwyc_env::ArenaConfig>(None, &opts(dir.path(), Resume::Required), &mut || {
                false
            })
            .unwrap_err();
        assert!(e.to_string().contains("in use"), "{e}");
    }
    assert!(
        snapshot(dir.path()) == before,
        "a refused session changed the directory"
    );
    go_tx.send(()).unwrap();
    let s = first.join().unwrap().unwrap();
    assert!(s.finished);
    // The lock went with the first session: the next one resumes (nothing left to do).
    let again =
        train::<cwyc_env::ArenaConfig>(None, &opts(dir.path(), Resume::Required), &mut || false)
            .unwrap();
    assert_eq!(again.cycles, s.cycles);
}

#[test]
fn rejected_commands_leave_the_run_directory_byte_identical() {
    let c = tiny(1500, &[]);
    let dir = tempfile::tempdir().unwrap();
    train(Some(&c), &opts(dir.path(), Resume::Never), &mut || false).unwrap();
    let expect_rejected = |what: &str, config: Option<&ExperimentConfig>, resume, needle: &str| {
        let before = snapshot(dir.path());
        let e = train(config, &opts(dir.path(), resume), &mut || false).unwrap_err();
        assert!(e.to_string().contains(needle), "{what}: {e}");
        assert!(
            snapshot(dir.path()) == before,
            "{what}: the rejected command changed the directory"
        );
    };
    expect_rejected(
        "fresh start",
        Some(&c),
        Resume::Never,
        "already holds a run",
    );
    let mut other = c.clone();
    other.seed = 9;
    expect_rejected("other seed", Some(&other), Resume::Auto, "another config");
    let mut bad = c.clone();
    bad.agent.rollouts = 0;
    expect_rejected("invalid config", Some(&bad), Resume::Auto, "another config");

    // A larger budget with every checkpoint unusable: `steps` in config.toml stays.
    let mut longer = c.clone();
    longer.steps = 6000;
    let ckpts = cwyc_core::experiment::run_checkpoint::list(dir.path()).unwrap();
    assert!(ckpts.len() >= 2, "{ckpts:?}");
    let states: Vec<(PathBuf, Vec<u8>)> = ckpts
        .iter()
        .map(|(_, p)| {
            let f = p.join("state.bin");
            let b = std::fs::read(&f).unwrap();
            (f, b)
        })
        .collect();
    for (f, b) in &states {
        std::fs::write(f, &b[..b.len() / 2]).unwrap();
    }
    expect_rejected(
        "no usable checkpoint",
        Some(&longer),
        Resume::Auto,
        "no usable checkpoint",
    );
    for (f, b) in &states {
        std::fs::write(f, b).unwrap();
    }

    // A damaged log is reported, not copied under fresh CRCs, and no temporary is left.
    let log = dir.path().join("log.mcap");
    let good = std::fs::read(&log).unwrap();
    let mut flipped = good.clone();
    let at = good.len() / 3;
    flipped[at] ^= 0x01;
    std::fs::write(&log, &flipped).unwrap();
    expect_rejected("damaged log", Some(&longer), Resume::Auto, "corrupt");
    std::fs::write(&log, &good).unwrap();

    // A run directory that does not exist is not created by a rejected command.
    let missing = dir.path().join("nothing-here");
    let e = train::<cwyc_env::ArenaConfig>(None, &opts(&missing, Resume::Required), &mut || false)
        .unwrap_err();
    assert!(e.to_string().contains("no checkpoint"), "{e}");
    let e = train(Some(&bad), &opts(&missing, Resume::Auto), &mut || false).unwrap_err();
    assert!(e.to_string().contains("rollouts"), "{e}");
    assert!(!missing.exists());
    // Nor one whose arena cannot be built: no start arrangement can be sampled (the agent is
    // built for the world before the directory is made).
    let crowded = tiny(1500, &["env.spawn.min_separation=100"]);
    let nested = missing.join("a").join("b");
    let e = train(Some(&crowded), &opts(&nested, Resume::Auto), &mut || false).unwrap_err();
    assert!(e.to_string().to_lowercase().contains("spawn"), "{e}");
    assert!(
        !missing.exists(),
        "a rejected command created {}",
        nested.display()
    );

    // A `.lock` that is not a file (it records the holder) is refused before the log is
    // rewritten.
    let lock = dir.path().join(".lock");
    if lock.is_file() {
        std::fs::remove_file(&lock).unwrap();
    }
    std::fs::create_dir(&lock).unwrap();
    expect_rejected(
        "a .lock directory",
        Some(&longer),
        Resume::Auto,
        "is not a file",
    );
    std::fs::remove_dir(&lock).unwrap();

    // The untouched run still resumes with the larger budget.
    let s = train(Some(&longer), &opts(dir.path(), Resume::Auto), &mut || {
        false
    })
    .unwrap();
    assert!(s.finished && s.env_steps >= 6000 && s.warnings.is_empty());
}

#[test]
fn an_unusable_newest_checkpoint_falls_back_to_the_previous_one_and_continues_exactly() {
    let c = tiny(2400, &[]);
    let straight = tempfile::tempdir().unwrap();
    let s1 = train(Some(&c), &opts(straight.path(), Resume::Never), &mut || {
        false
    })
    .unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut part = opts(dir.path(), Resume::Never);
    part.max_cycles = Some(5);
    train(Some(&c), &part, &mut || false).unwrap();
    let ckpts = cwyc_core::experiment::run_checkpoint::list(dir.path()).unwrap();
    let names: Vec<u64> = ckpts.iter().map(|(n, _)| *n).collect();
    assert_eq!(names, vec![2, 4, 5]);
    // The newest is corrupt, and a foreign checkpoint (another seed's) sits beside it.
    let newest = &ckpts[2].1;
    let state = newest.join("state.bin");
    let mut b = std::fs::read(&state).unwrap();
    let n = b.len() - 7;
    b[n] ^= 0x20;
    std::fs::write(&state, &b).unwrap();
    let mut other = c.clone();
    other.seed = 4;
    let foreign_run = tempfile::tempdir().unwrap();
    let mut o = opts(foreign_run.path(), Resume::Never);
    o.max_cycles = Some(2);
    train(Some(&other), &o, &mut || false).unwrap();
    let foreign = dir.path().join("checkpoints/cycle-00000099");
    std::fs::rename(
        foreign_run.path().join("checkpoints/cycle-00000002"),
        &foreign,
    )
    .unwrap();

    let s2 =
        train::<cwyc_env::ArenaConfig>(None, &opts(dir.path(), Resume::Required), &mut || false)
            .unwrap();
    assert_eq!(s2.warnings.len(), 2, "{:?}", s2.warnings);
    assert!(
        s2.warnings[0].contains("cycle-00000099")
            && s2.warnings[0].contains("another config")
            && s2.warnings[1].contains("cycle-00000005")
            && s2.warnings[1].contains("checksum")
            && s2.warnings.iter().all(|w| w.contains("cycle-00000004")),
        "{:?}",
        s2.warnings
    );
    assert_eq!(s1.cycles, s2.cycles);
    assert_eq!(s1.final_competence, s2.final_competence);
    assert_eq!(stream(straight.path()), stream(dir.path()));
}

/// Random `--set` lines (valid keys with random values, random keys, malformed lines) never
/// panic: each either resolves to a valid config or is an error naming a key or the line.
#[test]
fn no_set_line_panics_and_every_error_names_its_key() {
    let keys = [
        "seed",
        "steps",
        "preset",
        "env_preset",
        "agent.rollouts",
        "agent.sac.lr",
        "agent.sac.hidden",
        "agent.selector.kind",
        "agent.selector.epsilon",
        "agent.planner.kind",
        "agent.goal_proposal.kind",
        "agent.history.window",
        "agent.forward_model.iterations",
        "env.episode_len",
        "env.half_size",
        "env.tasks.delta",
        "env.tasks.hold_steps",
        "env.physics.dt",
        "run.keep_checkpoints",
        "run.checkpoint_every",
        "bogus",
        "agent.sac.bogus",
        "agent..x",
        "",
    ];
    let values = [
        "0",
        "1",
        "-1",
        "3.5",
        "1e400",
        "nan",
        "inf",
        "-inf",
        "true",
        "\"x\"",
        "[]",
        "[1, 2]",
        "[16, 16]",
        "{ kind = \"uniform\" }",
        "{ kind = \"bogus\" }",
        "\"sac\"",
        "\"distractor\"",
        "18446744073709551616",
        "9999999999",
        "1e-9",
        "\"",
        "[",
        "=",
        "",
    ];
    let mut rng = Rng::seed_from_u64(7);
    let (mut ok, mut errors) = (0, 0);
    for _ in 0..2000 {
        let n = 1 + (rng.uniform() * 3.0) as usize;
        let sets: Vec<String> = (0..n)
            .map(|_| {
                let k = keys[(rng.uniform() * keys.len() as f32) as usize % keys.len()];
                let v = values[(rng.uniform() * values.len() as f32) as usize % values.len()];
                if rng.uniform() < 0.05 {
                    k.to_string()
                } else {
                    format!("{k}={v}")
                }
            })
            .collect();
        let layers = ConfigLayers {
            sets: sets.clone(),
            ..ConfigLayers::default()
        };
        match std::panic::catch_unwind(|| {
            layers.resolve::<cwyc_env::ArenaConfig>().map_err(Box::new)
        }) {
            Err(_) => panic!("--set {sets:?} panicked"),
            Ok(Ok(c)) => {
                c.validate().unwrap();
                ok += 1;
            }
            Ok(Err(e)) => {
                let Error::Config { key, reason } = &*e else {
                    if matches!(*e, Error::UnknownPreset { .. }) {
                        errors += 1;
                        continue;
                    }
                    panic!("--set {sets:?}: not a config error: {e}");
                };
                assert!(!reason.is_empty(), "{sets:?}");
                let named = sets.iter().any(|s| {
                    let k = s.split('=').next().unwrap_or("");
                    key.contains(s.as_str())
                        || (!k.is_empty() && (key.starts_with(k) || k.starts_with(key.as_str())))
                        || key.split('.').next().is_some_and(|top| k.starts_with(top))
                });
                assert!(named, "--set {sets:?}: error names `{key}`: {reason}");
                errors += 1;
            }
        }
    }
    eprintln!("2000 random --set combinations: {ok} valid, {errors} rejected, 0 panics");
    assert!(ok > 20 && errors > 100, "{ok} / {errors}");
}

/// Random damage to a checkpoint's files (a flipped byte anywhere, a cut) is never a panic:
/// with one checkpoint kept, resuming is an error naming the damaged file.
#[test]
fn damaged_checkpoint_bytes_are_errors_naming_the_file() {
    let c = tiny(600, &["run.keep_checkpoints=1"]);
    let dir = tempfile::tempdir().unwrap();
    let s = train(Some(&c), &opts(dir.path(), Resume::Never), &mut || false).unwrap();
    let ckpt = s.checkpoint.unwrap();
    let mut rng = Rng::seed_from_u64(5);
    let mut longer = c.clone();
    longer.steps = 1200;
    for round in 0..24 {
        let name = if round % 2 == 0 {
            "state.bin".to_string()
        } else {
            format!("learner-{}.bin", round % 5)
        };
        let path = ckpt.join(&name);
        let good = std::fs::read(&path).unwrap();
        let mut bad = good.clone();
        if round % 3 == 0 {
            bad.truncate((rng.uniform() * good.len() as f32) as usize);
        } else {
            let at = ((rng.uniform() * good.len() as f32) as usize).min(good.len() - 1);
            bad[at] ^= 1 << (round % 8);
        }
        std::fs::write(&path, &bad).unwrap();
        let r = std::panic::catch_unwind(|| {
            train(Some(&longer), &opts(dir.path(), Resume::Auto), &mut || {
                false
            })
            .map_err(|e| e.to_string())
        });
        let msg = r
            .unwrap_or_else(|_| panic!("round {round}: damaged {name} panicked"))
            .unwrap_err();
        assert!(msg.contains(&name), "round {round}: {msg}");
        std::fs::write(&path, &good).unwrap();
    }
}
