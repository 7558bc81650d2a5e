//! Crash safety of `cwyc train` as a process: SIGKILL at 20 random moments (checkpoints are
//! written and pruned every cycle, so many land inside those), each followed by
//! `--resume auto`; after every kill each `cycle-*` checkpoint is complete, and the finished
//! run's log equals an uninterrupted run's.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cwyc_core::experiment::run_log::REPRODUCIBLE_TOPICS;
use cwyc_core::record::read_messages;
use cwyc_core::rng::Rng;

const SETS: &[&str] = &[
    "env.episode_len=100",
    "agent.rollouts=3",
    "agent.sac.hidden=[16, 16]",
    "agent.sac.train_iterations=4",
    "agent.sac.batch_size=16",
    "agent.forward_model.iterations=10",
    "run.checkpoint_every=1",
    "run.keep_checkpoints=2",
    "run.flush_every=4",
];

fn start(dir: &Path) -> Child {
    command(dir).spawn().unwrap()
}

fn command(dir: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_cwyc"));
    cmd.args([
        "train", "--preset", "cwyc", "--steps", "12000", "--seed", "3",
    ])
    .arg("--run-dir")
    .arg(dir)
    .args(["--resume", "auto", "--threads", "1", "--no-bar"])
    .stdout(Stdio::null())
    .stderr(Stdio::null());
    for s in SETS {
        cmd.args(["--set", s]);
    }
    cmd
}

fn stream(dir: &Path) -> Vec<(String, u64, serde_json::Value)> {
    let (msgs, complete) = read_messages(&dir.join("log.mcap")).unwrap();
    assert!(complete);
    msgs.into_iter()
        .filter(|m| REPRODUCIBLE_TOPICS.contains(&m.topic.as_str()))
        .map(|m| (m.topic, m.log_time, m.json))
        .collect()
}

/// Every `cycle-*` directory holds all of a checkpoint's files.
fn checkpoints_complete(dir: &Path) -> usize {
    let mut n = 0;
    for (_, c) in cwyc_core::experiment::run_checkpoint::list(dir).unwrap() {
        for f in ["state.bin", "graph.dot", "graph.json"]
            .into_iter()
            .map(String::from)
            .chain((0..5).map(|i| format!("learner-{i}.bin")))
        {
            assert!(c.join(&f).is_file(), "{} lacks {f}", c.display());
        }
        n += 1;
    }
    n
}

#[test]
fn twenty_sigkills_lose_nothing() {
    let straight = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    assert!(start(straight.path()).wait().unwrap().success());
    let full = t0.elapsed();
    eprintln!("an uninterrupted run takes {full:?}");

    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng::seed_from_u64(11);
    let (mut kills, mut leftovers, mut finished_early) = (0, 0, 0);
    while kills < 20 {
        let mut child = start(dir.path());
        // A moment in the first 40 % of a whole run's time (start-up and resume included).
        let wait = full.mul_f32(0.4 * rng.uniform());
        std::thread::sleep(wait);
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "a resumed run failed: {status:?}");
            finished_early += 1;
            assert!(
                finished_early < 40,
                "the run keeps finishing before the kill ({kills} kills so far)"
            );
            // Finished: start over from scratch so that every kill lands inside a run.
            std::fs::remove_dir_all(dir.path()).unwrap();
            std::fs::create_dir_all(dir.path()).unwrap();
            continue;
        }
        child.kill().unwrap();
        child.wait().unwrap();
        kills += 1;
        checkpoints_complete(dir.path());
        if !dot_files(dir.path()).is_empty() {
            leftovers += 1;
        }
    }
    let t = Instant::now();
    let mut last = start(dir.path());
    while last.try_wait().unwrap().is_none() {
        assert!(t.elapsed() < Duration::from_secs(600), "resume hangs");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(last.wait().unwrap().success());
    eprintln!(
        "20 SIGKILLs ({leftovers} inside a checkpoint write or pruning, {finished_early} runs \
         finished before their kill); whole run {full:?}"
    );
    checkpoints_complete(dir.path());
    assert_eq!(stream(straight.path()), stream(dir.path()));
}

/// Names of leftovers (dot files: temporary or retired checkpoints) in `dir/checkpoints`.
fn dot_files(dir: &Path) -> Vec<String> {
    let root = dir.join("checkpoints");
    if !root.exists() {
        return Vec::new();
    }
    std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

/// No leftover temporary or retired checkpoint, and every checkpoint complete.
fn assert_intact(dir: &Path, kib: u64) {
    assert_eq!(dot_files(dir), Vec::<String>::new(), "limit {kib} KiB");
    checkpoints_complete(dir);
}

/// A disk that refuses writes, stood in for by a file-size limit (`ulimit -f`, SIGXFSZ
/// ignored): every write past it fails with EFBIG through the same paths ENOSPC takes
/// (the log writer, a checkpoint file, `config.toml`), without needing a small filesystem.
/// At each limit the run stops with a clear error (exit status 2, no panic, no abort), leaves
/// no temporary checkpoint behind, keeps every checkpoint complete, and a resume without the
/// limit finishes with the log of an uninterrupted run.
#[test]
fn a_disk_that_refuses_writes_is_a_clear_error_that_loses_nothing() {
    let straight = tempfile::tempdir().unwrap();
    assert!(start(straight.path()).wait().unwrap().success());
    let log_kib = std::fs::metadata(straight.path().join("log.mcap"))
        .unwrap()
        .len()
        / 1024;
    let mut failed = 0;
    for kib in [1, 32, 1024, 16384] {
        let dir = tempfile::tempdir().unwrap();
        let inner = command(dir.path());
        let mut line = format!("ulimit -f {kib}; trap '' XFSZ; exec");
        for a in std::iter::once(inner.get_program()).chain(inner.get_args()) {
            line.push_str(&format!(" '{}'", a.to_str().unwrap()));
        }
        let o = Command::new("bash").args(["-c", &line]).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!stderr.contains("panicked"), "limit {kib} KiB: {stderr}");
        if !o.status.success() {
            failed += 1;
            eprintln!(
                "limit {kib} KiB: {}",
                stderr.trim().lines().last().unwrap_or("")
            );
            assert_eq!(o.status.code(), Some(2), "limit {kib} KiB: {stderr}");
            assert!(
                stderr.contains("File too large"),
                "limit {kib} KiB: the error names the cause: {stderr}"
            );
            assert_intact(dir.path(), kib);
            let out = command(dir.path()).output().unwrap();
            assert!(
                out.status.success(),
                "limit {kib} KiB: resume failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        } else {
            assert!(
                kib > log_kib,
                "a {kib} KiB limit below the log's {log_kib} KiB held"
            );
        }
        assert_intact(dir.path(), kib);
        assert_eq!(
            stream(straight.path()),
            stream(dir.path()),
            "limit {kib} KiB"
        );
    }
    assert!(failed >= 2, "only {failed} limits made a write fail");
}

/// A closed stdout ends the program as SIGPIPE does any Unix filter, without a panic.
#[test]
fn a_closed_pipe_is_not_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    for args in [&["presets"][..], &["env", "info"], &["config"]] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_cwyc"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert!(
            out.status.success() || out.status.signal() == Some(libc_sigpipe()),
            "{args:?}: {:?}",
            out.status
        );
    }
}

const fn libc_sigpipe() -> i32 {
    13
}

/// Bad sizes and names on the command line are clear errors (exit status 2), never an abort,
/// and write nothing.
#[test]
fn bad_command_line_values_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.bmp");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                "env".into(),
                "render".into(),
                "--size".into(),
                "65536".into(),
            ],
            "must be in 16..=4096",
        ),
        (
            vec![
                "env".into(),
                "render".into(),
                "--out".into(),
                out.display().to_string(),
            ],
            "must end in .gif",
        ),
        (
            vec![
                "train".into(),
                "--threads".into(),
                "0".into(),
                "--steps".into(),
                "10".into(),
            ],
            "--threads must be at least 1",
        ),
        (
            vec![
                "config".into(),
                "--set".into(),
                "env.tasks.hold_steps=5000".into(),
            ],
            "hold_steps",
        ),
        (
            vec![
                "config".into(),
                "--set".into(),
                "agent.rollouts=1000000".into(),
            ],
            "at most 1024",
        ),
        (
            vec!["config".into(), "--set".into(), "preset=bogus".into()],
            "bogus",
        ),
    ];
    for (args, needle) in cases {
        let o = Command::new(env!("CARGO_BIN_EXE_cwyc"))
            .args(&args)
            .current_dir(dir.path())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written"
    );
}
