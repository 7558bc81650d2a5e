//! The `cwyc` binary end to end: the training commands on a tiny budget, a SIGKILLed run that
//! resumes, and every bad-input path exiting non-zero with a message naming the problem.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const TINY: &[&str] = &[
    "--set",
    "env.episode_len=100",
    "--set",
    "agent.rollouts=2",
    "--set",
    "agent.sac.hidden=[32, 32]",
    "--set",
    "agent.sac.train_iterations=5",
    "--set",
    "agent.forward_model.iterations=5",
    "--set",
    "run.checkpoint_every=1",
    "--set",
    "run.flush_every=4",
];

fn cwyc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cwyc"))
        .args(args)
        .output()
        .expect("the cwyc binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = cwyc(args);
    assert!(
        out.status.success(),
        "cwyc {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn fails(args: &[&str], want: &[&str]) {
    let out = cwyc(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "cwyc {args:?} succeeded");
    for w in want {
        assert!(err.contains(w), "cwyc {args:?}: `{w}` not in: {err}");
    }
}

fn train_args<'a>(dir: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec!["train", "--run-dir", dir, "--no-bar", "--threads", "2"];
    v.extend_from_slice(TINY);
    v.extend_from_slice(extra);
    v
}

/// The cycle of the newest finished checkpoint of the run in `dir` (`checkpoints/cycle-N`), if
/// any.
fn newest_checkpoint(dir: &Path) -> Option<u64> {
    std::fs::read_dir(dir.join("checkpoints"))
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()?
                .strip_prefix("cycle-")?
                .parse::<u64>()
                .ok()
        })
        .max()
}

/// Waits until the run in `dir` has a finished checkpoint of cycle `at_least` or later. (Not
/// one exact name: with `checkpoint_every = 1` and cycles of a few tens of milliseconds each
/// checkpoint is replaced within one poll.)
fn wait_for_checkpoint(dir: &Path, at_least: u64, timeout: Duration) {
    let start = Instant::now();
    while newest_checkpoint(dir).is_none_or(|c| c < at_least) {
        assert!(
            start.elapsed() < timeout,
            "no checkpoint of cycle {at_least} or later in {}",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_killed_run_resumes_and_the_analysis_commands_work() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_cwyc"))
        .args(train_args(d, &["--steps", "1000000"]))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_checkpoint(&dir, 2, Duration::from_secs(300));
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();
    // The log is readable up to its last flush although it has no summary section.
    let (msgs, complete) = cwyc_core::record::read_messages(&dir.join("log.mcap")).unwrap();
    assert!(!complete);
    assert!(msgs.iter().any(|m| m.topic == "/competence"));
    // A fresh start in the same directory is refused, naming the flag that continues it.
    let before = newest_checkpoint(&dir).unwrap();
    fails(
        &train_args(d, &["--steps", "1000000"]),
        &["already holds a run", "--resume auto", "--run-dir"],
    );
    assert_eq!(newest_checkpoint(&dir), Some(before));
    // Damage in the killed run's log (its header's length) is named as damage, by the reader
    // and by resume, and is not read as a log cut short; a log cut short is named as such.
    // Both refusals leave the log as it was.
    let log = dir.join("log.mcap");
    let good = std::fs::read(&log).unwrap();
    let mut flipped = good.clone();
    flipped[12] ^= 0x10;
    let resume_auto = train_args(d, &["--steps", "1000000", "--resume", "auto"]);
    for (bytes, want) in [
        (&flipped[..], "not a killed writer's cut-off tail"),
        (
            &good[..200],
            "cut off where its writer stopped; no damage found",
        ),
    ] {
        std::fs::write(&log, bytes).unwrap();
        if bytes.len() == good.len() {
            let e = cwyc_core::record::read_messages(&log)
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{e}");
        }
        fails(&resume_auto, &[want]);
        assert_eq!(std::fs::read(&log).unwrap(), bytes);
    }
    std::fs::write(&log, &good).unwrap();
    // `--resume auto` with the same command line continues from the newest checkpoint.
    let out = ok(&train_args(
        d,
        &[
            "--steps",
            "1000000",
            "--resume",
            "auto",
            "--max-cycles",
            "1",
        ],
    ));
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["cycles"].as_u64().unwrap(), before + 1);
    assert_eq!(summary["finished"], false);
    let (msgs, complete) = cwyc_core::record::read_messages(&dir.join("log.mcap")).unwrap();
    assert!(complete);
    let cycles: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == "/competence")
        .map(|m| m.json["cycle"].as_u64().unwrap())
        .collect();
    assert_eq!(
        cycles,
        (1..=before + 1).collect::<Vec<_>>(),
        "one clean stream"
    );

    let eval: serde_json::Value =
        serde_json::from_str(&ok(&["eval", "--run-dir", d, "--episodes", "2", "--json"])).unwrap();
    assert_eq!(eval["tasks"].as_object().unwrap().len(), 5);
    assert_eq!(eval["policy"], "learned");
    assert!(eval["checkpoint"].as_str().unwrap().contains("checkpoints"));
    assert!(ok(&["eval", "--run-dir", d, "--episodes", "1"]).contains("overall"));
    // The run's B and G with scripted low-level control.
    let scripted: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "--run-dir",
        d,
        "--episodes",
        "1",
        "--policy",
        "scripted",
        "--json",
    ]))
    .unwrap();
    assert_eq!(scripted["policy"], "scripted");
    // Surprise against the physics' events, with the run's forward model.
    let sur: serde_json::Value = serde_json::from_str(&ok(&[
        "surprise",
        "--run-dir",
        d,
        "--episodes",
        "3",
        "--json",
    ]))
    .unwrap();
    assert_eq!(sur["episodes"], 3);
    assert_eq!(sur["window"], 3);
    for (name, t) in sur["tasks"].as_object().unwrap() {
        assert!(
            t["events_flagged"].as_u64() <= t["events"].as_u64(),
            "{name}: {t}"
        );
        assert!(
            t["flags_near_event"].as_u64() <= t["flags"].as_u64(),
            "{name}: {t}"
        );
        assert_eq!(t["recall"].is_null(), t["events"] == 0, "{name}: {t}");
        assert_eq!(t["precision"].is_null(), t["flags"] == 0, "{name}: {t}");
    }
    assert_eq!(sur["tasks"]["random"]["events"], 0);
    assert!(
        ok(&[
            "surprise",
            "--run-dir",
            d,
            "--episodes",
            "1",
            "--policy",
            "random"
        ])
        .contains("recall")
    );
    fails(
        &["surprise", "--run-dir", d, "--policy", "magic"],
        &["unknown policy `magic`", "scripted, random"],
    );
    fails(
        &["eval", "--run-dir", d, "--preset", "sac"],
        &["--run-dir evaluates the run's own config"],
    );
    assert!(ok(&["graph", "--run-dir", d]).starts_with("digraph"));
    let g: serde_json::Value =
        serde_json::from_str(&ok(&["graph", "--run-dir", d, "--format", "json"])).unwrap();
    assert_eq!(g["b"].as_array().unwrap().len(), 5);
    let out = tmp.path().join("reach.json");
    ok(&[
        "reachability",
        "--run-dir",
        d,
        "--task",
        "tool",
        "--grid",
        "2",
        "--starts",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    let map: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(map["success"].as_array().unwrap().len(), 2);
    assert!(out.with_extension("png").metadata().unwrap().len() > 0);

    // A corrupt checkpoint is named, not loaded: the analyses fall back to the older one as
    // resume does, saying so, and fail naming both when neither can be used.
    let checkpoints: Vec<_> = (before..=before + 1)
        .map(|c| dir.join(format!("checkpoints/cycle-{c:08}/state.bin")))
        .collect();
    let cut = |state: &Path| {
        let bytes = std::fs::read(state).unwrap();
        std::fs::write(state, &bytes[..bytes.len() - 1]).unwrap();
    };
    cut(&checkpoints[1]);
    let out = cwyc(&["eval", "--run-dir", d, "--episodes", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let older = format!(
        "using the older {}",
        dir.join(format!("checkpoints/cycle-{before:08}")).display()
    );
    assert!(
        err.contains("warning: checkpoint") && err.contains("truncated") && err.contains(&older),
        "{err}"
    );
    cut(&checkpoints[0]);
    fails(
        &["eval", "--run-dir", d],
        &[
            "no usable checkpoint",
            "state.bin",
            "truncated",
            "the older ones",
        ],
    );
    fails(
        &[
            "reachability",
            "--run-dir",
            d,
            "--task",
            "nope",
            "--out",
            "x.json",
        ],
        &["state.bin"],
    );
}

#[test]
fn sigterm_and_sigint_checkpoint_and_stop() {
    for signal in ["-TERM", "-INT"] {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        let d = dir.to_str().unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_cwyc"))
            .args(train_args(d, &["--steps", "1000000"]))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        wait_for_checkpoint(&dir, 1, Duration::from_secs(300));
        let status = Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        // Exit code 3: stopped cleanly with a checkpoint (2 is an error).
        assert_eq!(
            out.status.code(),
            Some(3),
            "{signal}: exit status {:?}",
            out.status
        );
        assert!(err.contains("interrupted after cycle"), "{signal}: {err}");
        // A stop on request is no error, and the program prints the exact command that
        // continues the run (the library does not know it).
        assert!(!err.contains("error:"), "{signal}: {err}");
        let command = format!("cwyc train --run-dir {d} --resume auto --threads 2");
        assert!(err.contains(&command), "{signal}: {err}");
        // `--no-bar`: progress as plain lines from the driver's events.
        assert!(err.contains("cycle 1 | "), "{signal}: {err}");
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["finished"], false);
        let cycles = summary["cycles"].as_u64().unwrap();
        // The stop wrote a checkpoint of the last finished cycle, and the log is complete.
        assert!(
            dir.join(format!("checkpoints/cycle-{cycles:08}/state.bin"))
                .is_file()
        );
        let (_, complete) = cwyc_core::record::read_messages(&dir.join("log.mcap")).unwrap();
        assert!(complete);
        // That command, as printed, continues the same run (its config, from config.toml).
        let words: Vec<&str> = command.split(' ').skip(1).collect();
        let mut again = words.clone();
        again.extend(["--no-bar", "--max-cycles", "1"]);
        let resumed: serde_json::Value = serde_json::from_str(&ok(&again)).unwrap();
        assert_eq!(resumed["cycles"].as_u64(), Some(cycles + 1), "{signal}");
    }
}

#[test]
fn eval_with_scripted_control_reports_every_chain_link() {
    // `cwyc eval --preset crafted --policy scripted`: the preset's B and G in the real arena
    // with the scripted controller; per task its success and, per chain link, how often it
    // handed over and after how many steps.
    let r: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "--preset",
        "crafted",
        "--policy",
        "scripted",
        "--episodes",
        "4",
        "--json",
        "--threads",
        "2",
    ]))
    .unwrap();
    assert_eq!(r["policy"], "scripted");
    assert_eq!(r["preset"], "crafted");
    assert!(r["checkpoint"].is_null());
    let heavy = &r["tasks"]["heavy"];
    assert_eq!(heavy["episodes"], 4);
    assert_eq!(heavy["success"], 1.0);
    let links = heavy["links"].as_array().unwrap();
    let pairs: Vec<(&str, &str)> = links
        .iter()
        .map(|l| (l["from"].as_str().unwrap(), l["to"].as_str().unwrap()))
        .collect();
    assert_eq!(pairs, [("locomotion", "tool"), ("tool", "heavy")]);
    for l in links {
        assert_eq!(l["reached"], 4);
        assert_eq!(l["handed_over"], 4);
        assert!(l["median_steps"].as_f64().unwrap() > 5.0);
    }
    assert_eq!(
        r["tasks"]["heavy"]["chains"]["locomotion -> tool -> heavy"],
        4
    );
    // The table names the links too.
    let table = ok(&[
        "eval",
        "--preset",
        "crafted",
        "--policy",
        "scripted",
        "--episodes",
        "2",
    ]);
    assert!(table.contains("locomotion->tool 2/2"), "{table}");
}

#[test]
fn config_and_presets_print_what_train_would_use() {
    let presets = ok(&["presets"]);
    for p in [
        "cwyc",
        "sac",
        "crafted",
        "no-selector",
        "random-planner",
        "random-goals",
        "no-surprise",
        "tool-use",
        "distractor",
    ] {
        assert!(presets.contains(p), "{p} missing from: {presets}");
    }
    let sac = ok(&["config", "--preset", "sac", "--set", "seed=3"]);
    assert!(
        sac.contains("seed = 3") && sac.contains("kind = \"uniform\""),
        "{sac}"
    );
    let d = ok(&["config", "--env", "distractor", "--preset", "crafted"]);
    assert!(
        d.contains("distractor0") && d.contains("\"object1\""),
        "{d}"
    );
}

#[test]
fn bad_input_exits_non_zero_naming_the_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("r");
    let d = d.to_str().unwrap();
    fails(
        &["train", "--preset", "nope", "--run-dir", d],
        &["unknown preset `nope`", "cwyc"],
    );
    fails(
        &["train", "--env", "moon", "--run-dir", d],
        &["unknown preset `moon`", "tool-use"],
    );
    fails(
        &["train", "--set", "agent.sac.lrr=0.1", "--run-dir", d],
        &["agent.sac", "lrr"],
    );
    fails(
        &["train", "--set", "agent.sac.lr=fast", "--run-dir", d],
        &["agent.sac.lr"],
    );
    fails(
        &["train", "--set", "steps", "--run-dir", d],
        &["key.path=value"],
    );
    fails(
        &["config", "--set", "agent.rollouts=0"],
        &["agent.rollouts"],
    );
    fails(
        &["train", "--config", "/nonexistent/cfg.toml", "--run-dir", d],
        &["/nonexistent/cfg.toml"],
    );
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "[agent]\nrollouts = \"five\"\n").unwrap();
    fails(
        &["config", "--config", bad.to_str().unwrap()],
        &["agent.rollouts"],
    );
    fails(
        &["eval", "--run-dir", "/nonexistent/run"],
        &["/nonexistent/run", "does not exist"],
    );
    fails(
        &["eval", "--preset", "crafted"],
        &["no trained policies", "--policy scripted"],
    );
    fails(
        &["eval", "--preset", "crafted", "--policy", "magic"],
        &["unknown policy `magic`", "learned, scripted"],
    );
    fails(
        &[
            "eval",
            "--preset",
            "crafted",
            "--policy",
            "scripted",
            "--episodes",
            "0",
        ],
        &["--episodes"],
    );
    fails(
        &["graph", "--run-dir", tmp.path().to_str().unwrap()],
        &["config.toml"],
    );
    fails(
        &["train", "--resume", tmp.path().to_str().unwrap()],
        &["no checkpoint"],
    );
}

#[test]
fn bench_cycle_reports_the_run_time_against_rollout_length() {
    // `cwyc bench cycle --json`: per thread count, where a cycle's time goes, and 10⁷ steps'
    // run time predicted from the fixed learning cost and the per-step rollout cost.
    let mut args = vec![
        "bench",
        "cycle",
        "--cycles",
        "2",
        "--warmup",
        "1",
        "--threads",
        "1,2",
        "--json",
    ];
    args.extend_from_slice(TINY);
    let out = ok(&args);
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{out}");
    for (r, threads) in lines.iter().zip([1, 2]) {
        assert_eq!(r["threads"], threads);
        let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
        let (learn, per_step) = (f("learn_s"), f("rollout_s_per_env_step"));
        // Two rollouts of at most 100 steps per cycle.
        assert!(f("steps_per_cycle") > 0.0 && f("steps_per_cycle") <= 200.0);
        assert!(learn > 0.0 && per_step > 0.0 && f("cycle_s") >= learn);
        // The components overlap inside the learning phase, none lasts longer than it.
        for k in ["sac_s", "forward_model_s", "goal_proposal_s"] {
            assert!(f(k) <= learn + 1e-9, "{k} {} > learn {learn}", f(k));
        }
        let table = r["hours_per_1e7_steps_at_rollout_length"]
            .as_array()
            .unwrap();
        let mut last = 0.0;
        for row in table {
            let len = row["rollout_length"].as_f64().unwrap();
            let hours = row["hours"].as_f64().unwrap();
            let want = 1e7 / (2.0 * len) * (learn + 2.0 * len * per_step) / 3600.0;
            assert!((hours - want).abs() <= 1e-9 * want, "{row}");
            // Shorter rollouts: more cycles, each with the same learning cost.
            assert!(hours > last, "{table:?}");
            last = hours;
        }
    }
}

/// Runs `cwyc args` with stdout on `/dev/full`, where every write fails with ENOSPC.
fn into_full_stdout(args: &[&str]) -> Output {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full opens");
    Command::new(env!("CARGO_BIN_EXE_cwyc"))
        .args(args)
        .stdout(Stdio::from(full))
        .stderr(Stdio::piped())
        .output()
        .expect("the cwyc binary runs")
}

/// `cwyc args` into a full stdout: exit status 2 and one `error:` line naming stdout and the
/// cause, never a panic (`println!` panics with "failed printing to stdout").
fn full_stdout_fails(args: &[&str]) {
    let out = into_full_stdout(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "cwyc {args:?}: {err}");
    assert_eq!(out.status.code(), Some(2), "cwyc {args:?}: {err}");
    let last = err.trim_end().lines().last().unwrap_or("");
    assert!(
        last.starts_with("error: writing to stdout") && last.contains("No space left on device"),
        "cwyc {args:?}: {err}"
    );
}

#[test]
fn a_full_stdout_is_an_error_naming_stdout() {
    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("frame.png");
    let scripted = [
        "eval",
        "--preset",
        "crafted",
        "--policy",
        "scripted",
        "--episodes",
        "1",
        "--threads",
        "2",
    ];
    let mut scripted_json = scripted.to_vec();
    scripted_json.push("--json");
    for args in [
        &["presets"][..],
        &["env", "info"],
        &["env", "info", "--list"],
        &["env", "info", "--toml"],
        &["config"],
        &["config", "--preset", "sac"],
        &scripted,
        &scripted_json,
        &[
            "bench",
            "env",
            "--steps",
            "10",
            "--envs",
            "1",
            "--threads",
            "1",
        ],
        &[
            "bench",
            "env",
            "--steps",
            "10",
            "--envs",
            "1",
            "--threads",
            "1",
            "--json",
        ],
        &[
            "env",
            "render",
            "--steps",
            "2",
            "--size",
            "16",
            "--out",
            png.to_str().unwrap(),
        ],
    ] {
        full_stdout_fails(args);
    }
}

#[test]
fn a_trained_run_into_a_full_stdout_and_its_analyses() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    // `train` writes summary.json, then fails printing it.
    full_stdout_fails(&train_args(d, &["--steps", "200"]));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["finished"], true);
    let reach = tmp.path().join("reach.json");
    let reach = reach.to_str().unwrap();
    for args in [
        &["eval", "--run-dir", d, "--episodes", "1"][..],
        &["eval", "--run-dir", d, "--episodes", "1", "--json"],
        &["graph", "--run-dir", d],
        &["graph", "--run-dir", d, "--format", "json"],
        &["surprise", "--run-dir", d, "--episodes", "1"],
        &["surprise", "--run-dir", d, "--episodes", "1", "--json"],
        &[
            "reachability",
            "--run-dir",
            d,
            "--grid",
            "1",
            "--starts",
            "1",
            "--out",
            reach,
        ],
    ] {
        full_stdout_fails(args);
    }

    // `reachability --out` never names the PNG heat map's path: the JSON would be overwritten.
    for name in ["same.png", "same.PNG"] {
        let out = tmp.path().join(name);
        let o = out.to_str().unwrap();
        fails(
            &[
                "reachability",
                "--run-dir",
                d,
                "--grid",
                "1",
                "--starts",
                "1",
                "--out",
                o,
            ],
            &["--out", name, "PNG heat map", "same.json"],
        );
        assert!(!out.exists(), "{name} written");
    }
    // Without an extension: the JSON at the name, the PNG beside it.
    let bare = tmp.path().join("bare");
    let stdout = ok(&[
        "reachability",
        "--run-dir",
        d,
        "--grid",
        "1",
        "--starts",
        "1",
        "--out",
        bare.to_str().unwrap(),
    ]);
    let map: serde_json::Value = serde_json::from_slice(&std::fs::read(&bare).unwrap()).unwrap();
    assert_eq!(map["grid"], 1);
    assert!(bare.with_extension("png").metadata().unwrap().len() > 0);
    assert!(stdout.contains("bare.png"), "{stdout}");

    // A window past every step index matches every flag with every event of its episode, as a
    // window longer than the episodes does (`f + window` must not overflow into "nothing
    // matches"), and a wider window never matches less.
    let surprise = |window: &str| -> serde_json::Value {
        let r: serde_json::Value = serde_json::from_str(&ok(&[
            "surprise",
            "--run-dir",
            d,
            "--episodes",
            "3",
            "--window",
            window,
            "--json",
        ]))
        .unwrap();
        r["tasks"].clone()
    };
    let wide = surprise("1000000");
    assert_eq!(surprise("18446744073709551614"), wide);
    assert_eq!(surprise("18446744073709551615"), wide);
    let narrow = surprise("3");
    for (name, t) in wide.as_object().unwrap() {
        for k in ["events_flagged", "flags_near_event", "carried_flagged"] {
            assert!(
                t[k].as_u64().unwrap() >= narrow[name][k].as_u64().unwrap(),
                "{name} {k}: {t} against ±3: {}",
                narrow[name]
            );
        }
    }
}

#[test]
fn reachability_refuses_an_out_that_is_its_png_before_loading_anything() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("same.png");
    fails(
        &[
            "reachability",
            "--run-dir",
            "/nonexistent/run",
            "--out",
            out.to_str().unwrap(),
        ],
        &["--out", "same.png", "PNG heat map"],
    );
    assert!(!out.exists());
}

#[test]
fn a_set_holding_a_newline_is_refused_not_cut_short() {
    // `--set $'agent.sac.lr=0.002\nagent.sac.tau=0.5'` used to set the learning rate and drop
    // the second line.
    let out = cwyc(&["config", "--set", "agent.sac.lr=0.002\nagent.sac.tau=0.5"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("agent.sac.lr=0.002\\nagent.sac.tau=0.5") && err.contains("control character"),
        "{err}"
    );
    assert!(out.stdout.is_empty());
}

/// `cwyc args` under an address-space limit of 8 GiB and a 120 s deadline, so that an
/// unbounded allocation or loop ends the test instead of the machine.
fn bounded_run(args: &[&str]) -> Output {
    let mut line = String::from("ulimit -v 8388608; exec");
    for a in std::iter::once(env!("CARGO_BIN_EXE_cwyc")).chain(args.iter().copied()) {
        line.push_str(&format!(" '{a}'"));
    }
    let mut child = Command::new("bash")
        .args(["-c", &line])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(120) {
            child.kill().unwrap();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn bench_counts_are_bounded() {
    let cases: &[(&[&str], &str)] = &[
        (
            &["bench", "env", "--steps", "1", "--envs", "1000000000000"],
            "--envs must be in 1..=1024, got 1000000000000",
        ),
        (
            &["bench", "env", "--steps", "1", "--envs", "0"],
            "--envs must be in 1..=1024",
        ),
        (
            &["bench", "env", "--steps", "10000000000", "--envs", "1"],
            "--steps must be in 1..=1000000000",
        ),
        (
            &["bench", "env", "--steps", "1", "--threads", "100000"],
            "--threads must be in 1..=1024",
        ),
        (
            &["bench", "cycle", "--cycles", "2000000"],
            "--cycles must be in 1..=1000000",
        ),
        (
            &[
                "bench",
                "cycle",
                "--cycles",
                "1",
                "--warmup",
                "18446744073709551615",
            ],
            "--warmup must be in 0..=1000000",
        ),
        (
            &["bench", "cycle", "--threads", "1,100000"],
            "--threads must be in 1..=1024",
        ),
        (
            &["bench", "full", "--threads", "100000"],
            "--threads must be in 1..=1024",
        ),
    ];
    for (args, want) in cases {
        let out = bounded_run(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{args:?}: {:?} {err}",
            out.status
        );
        assert!(err.contains(want), "{args:?}: `{want}` not in: {err}");
    }
    // The bounds themselves are accepted.
    let out = ok(&[
        "bench",
        "env",
        "--steps",
        "1",
        "--envs",
        "1024",
        "--threads",
        "2",
        "--json",
    ]);
    assert!(out.contains("\"envs\":1024"), "{out}");
}

/// The `cycle-*` entries of `dir/checkpoints` that are directories, by cycle.
fn checkpoint_dirs(dir: &Path) -> Vec<u64> {
    let mut v: Vec<u64> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .filter_map(|e| {
            e.file_name()
                .to_str()?
                .strip_prefix("cycle-")?
                .parse::<u64>()
                .ok()
        })
        .collect();
    v.sort_unstable();
    v
}

/// A file named like the newest checkpoint (`echo hi > D/checkpoints/cycle-00000009`) is no
/// checkpoint: every analysis command uses the newest real one and says what it skipped,
/// resume does the same, pruning keeps `run.keep_checkpoints` real checkpoints, a checkpoint
/// of a stray's cycle replaces it and a stray older than every checkpoint kept is pruned.
#[test]
fn a_junk_newest_checkpoint_is_skipped_by_every_command_and_never_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    ok(&train_args(d, &["--steps", "400"]));
    assert_eq!(checkpoint_dirs(&dir), [1, 2]);
    let ckpts = dir.join("checkpoints");
    for n in [0, 5, 9] {
        std::fs::write(ckpts.join(format!("cycle-{n:08}")), "hi\n").unwrap();
    }
    let skipped = "cycle-00000009 is not a checkpoint (not a directory); skipped";
    let reach = tmp.path().join("reach.json");
    let reach = reach.to_str().unwrap();
    for args in [
        &["eval", "--run-dir", d, "--episodes", "1"][..],
        &["graph", "--run-dir", d],
        &["surprise", "--run-dir", d, "--episodes", "1"],
        &[
            "reachability",
            "--run-dir",
            d,
            "--grid",
            "1",
            "--starts",
            "1",
            "--out",
            reach,
        ],
    ] {
        let out = cwyc(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "cwyc {args:?} failed: {err}");
        assert!(err.contains(skipped), "cwyc {args:?}: {err}");
        assert!(err.contains("cycle-00000005 is not a checkpoint"), "{err}");
        assert!(
            !err.contains("cycle-00000000"),
            "a stray older than the one used: {err}"
        );
    }
    let stdout = ok(&["eval", "--run-dir", d, "--episodes", "1"]);
    assert!(stdout.contains("cycle-00000002"), "{stdout}");

    let out = cwyc(&train_args(d, &["--steps", "1000", "--resume", "auto"]));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "resume failed: {err}");
    assert!(err.contains(skipped), "{err}");
    // Two real checkpoints kept (the stray of cycle 9 does not count), cycle 5's stray replaced
    // by the checkpoint of cycle 5, cycle 0's pruned with the checkpoints older than those kept.
    assert_eq!(checkpoint_dirs(&dir), [4, 5]);
    assert!(ckpts.join("cycle-00000009").is_file());
    assert!(!ckpts.join("cycle-00000000").exists());
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["cycles"], 5);
    assert!(
        summary["warnings"].to_string().contains(skipped),
        "{summary}"
    );
}

/// The documented seed range is 0 to 2⁶⁴ − 1 and a budget any `u64`: values above 2⁶³ − 1
/// (beyond TOML's integers) are accepted, written to `config.toml` as decimal strings, and a
/// run with them trains and resumes.
#[test]
fn seeds_and_budgets_above_i64_max_are_accepted_and_resume() {
    let out = ok(&[
        "config",
        "--seed",
        "18446744073709551615",
        "--steps",
        "9223372036854775808",
    ]);
    assert!(out.contains("\nseed = \"18446744073709551615\"\n"), "{out}");
    assert!(out.contains("\nsteps = \"9223372036854775808\"\n"), "{out}");
    let out = ok(&["config", "--set", "seed=9223372036854775807"]);
    assert!(out.contains("\nseed = 9223372036854775807\n"), "{out}");
    fails(
        &["config", "--set", "seed=-1"],
        &["seed", "[0, 18446744073709551615]"],
    );
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let first: serde_json::Value = serde_json::from_str(&ok(&train_args(
        d,
        &["--seed", "18446744073709551615", "--steps", "200"],
    )))
    .unwrap();
    assert_eq!(first["seed"].as_u64(), Some(u64::MAX));
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(text.contains("seed = \"18446744073709551615\""), "{text}");
    let resumed: serde_json::Value = serde_json::from_str(&ok(&train_args(
        d,
        &[
            "--seed",
            "18446744073709551615",
            "--steps",
            "400",
            "--resume",
            "auto",
        ],
    )))
    .unwrap();
    assert_eq!(resumed["cycles"], 2);
}

/// `--resume DIR` with config options applies them over the run's own config (a run of seed
/// 7 is extended by `--steps`), a refusal names the keys that differ, a file given as a run
/// directory is said to be no directory, and the config's bounds are stated readably.
#[test]
fn resume_takes_the_runs_config_and_refusals_say_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    ok(&train_args(d, &["--seed", "7", "--steps", "200"]));
    let out: serde_json::Value =
        serde_json::from_str(&ok(&["train", "--resume", d, "--steps", "400", "--no-bar"])).unwrap();
    assert_eq!(
        (out["seed"].as_u64(), out["cycles"].as_u64()),
        (Some(7), Some(2))
    );
    fails(
        &train_args(d, &["--seed", "3", "--steps", "600", "--resume", "auto"]),
        &["another config", "seed: 3 given, 7 in the run"],
    );
    let file = tmp.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let f = file.to_str().unwrap();
    for args in [
        &train_args(f, &["--steps", "200"])[..],
        &["train", "--resume", f],
        &["eval", "--run-dir", f],
        &["graph", "--run-dir", f],
    ] {
        fails(args, &[f, "is not a directory"]);
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"x");
    for (set, want) in [
        (
            "agent.selector.alpha=nan",
            "must be a number in (0, 1], got NaN",
        ),
        (
            "agent.goal_proposal.batch_size=1000000000000",
            "agent.goal_proposal.batch_size",
        ),
        (
            "env.half_size=1e30",
            "half_size: must be at most 1000, got 1e30",
        ),
        (
            "env.physics.gravity=1e30",
            "physics.gravity: must be at most 1000",
        ),
        (
            "env.physics.substeps=101",
            "physics.substeps: must be in 1..=100",
        ),
    ] {
        let out = cwyc(&["config", "--set", set]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{set} accepted");
        assert!(err.contains(want) && err.len() < 200, "{set}: {err}");
    }
    ok(&["config", "--set", "env.physics.substeps=100"]);
}

/// `--resume` takes Python's words, `never`, `auto` and `required`; resuming a `--run-dir`
/// without --preset/--env/--config takes the run's own config; the old `--resume DIR` still
/// works, with a warning naming the new spelling.
#[test]
fn resume_takes_pythons_vocabulary() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    ok(&train_args(d, &["--seed", "7", "--steps", "200"]));
    fails(
        &train_args(d, &["--seed", "7", "--steps", "200", "--resume", "never"]),
        &["already holds a run", "--resume auto"],
    );
    let out = cwyc(&[
        "train",
        "--run-dir",
        d,
        "--resume",
        "required",
        "--steps",
        "400",
        "--no-bar",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("deprecated"), "{err}");
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (s["seed"].as_u64(), s["cycles"].as_u64()),
        (Some(7), Some(2))
    );
    // `auto` without config options takes the run's config too (seed 7, its TINY sets).
    let s: serde_json::Value = serde_json::from_str(&ok(&[
        "train",
        "--run-dir",
        d,
        "--resume",
        "auto",
        "--steps",
        "600",
        "--no-bar",
    ]))
    .unwrap();
    assert_eq!(
        (s["seed"].as_u64(), s["cycles"].as_u64()),
        (Some(7), Some(3))
    );
    // The old spelling: same behaviour, and a warning naming the new one.
    let out = cwyc(&["train", "--resume", d, "--steps", "800", "--no-bar"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "`--resume {d}` is deprecated: write `--run-dir {d} --resume required`"
        )),
        "{err}"
    );
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["cycles"].as_u64(), Some(4));
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    fails(
        &[
            "train",
            "--run-dir",
            empty.to_str().unwrap(),
            "--resume",
            "required",
        ],
        &["no checkpoint"],
    );
    // The help says the words.
    let help = ok(&["train", "--help"]);
    assert!(help.contains("--resume <never|auto|required>"), "{help}");
}

/// `eval --help` lists what evaluating a run accepts (not the config options, which a
/// `--run-dir` refuses), and `eval` takes `--checkpoint` and `--seed`.
#[test]
fn eval_takes_a_checkpoint_and_a_seed_and_its_help_shows_what_a_run_accepts() {
    let help = ok(&["eval", "--help"]);
    for shown in [
        "--run-dir",
        "--checkpoint",
        "--seed",
        "--episodes",
        "--policy",
    ] {
        assert!(help.contains(shown), "{shown} not in {help}");
    }
    let options = help
        .split("\n\n")
        .find(|p| p.starts_with("Options:"))
        .unwrap();
    for hidden in ["--preset", "--env ", "--config", "--set", "--steps"] {
        assert!(!options.contains(hidden), "{hidden} in {options}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    ok(&train_args(
        d,
        &[
            "--seed",
            "7",
            "--steps",
            "400",
            "--set",
            "run.keep_checkpoints=5",
        ],
    ));
    let eval = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "eval",
            "--run-dir",
            d,
            "--episodes",
            "2",
            "--json",
            "--threads",
            "2",
        ];
        args.extend_from_slice(extra);
        serde_json::from_str(&ok(&args)).unwrap()
    };
    let newest = eval(&[]);
    assert!(
        newest["checkpoint"]
            .as_str()
            .unwrap()
            .ends_with("cycle-00000002")
    );
    let first = eval(&["--checkpoint", "1"]);
    assert!(
        first["checkpoint"]
            .as_str()
            .unwrap()
            .ends_with("cycle-00000001")
    );
    assert!(first["env_steps"].as_u64() < newest["env_steps"].as_u64());
    let path = dir.join("checkpoints/cycle-00000001");
    for given in ["cycle-00000001", path.to_str().unwrap()] {
        assert_eq!(eval(&["--checkpoint", given]), first, "{given}");
    }
    // --seed: the run's own seed is the default; another one evaluates other episodes.
    assert_eq!(eval(&["--seed", "7"]), newest);
    let other = eval(&["--seed", "8", "--policy", "scripted"]);
    let mine = eval(&["--policy", "scripted"]);
    assert_ne!(other["tasks"], mine["tasks"]);
    fails(
        &["eval", "--run-dir", d, "--checkpoint", "99"],
        &["--checkpoint 99", "no such checkpoint"],
    );
    fails(
        &["eval", "--checkpoint", "1", "--policy", "scripted"],
        &["--checkpoint needs --run-dir"],
    );
    fails(
        &["eval", "--run-dir", d, "--preset", "sac"],
        &["drop --preset"],
    );
}
