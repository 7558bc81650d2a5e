//! Acting with a loaded agent (`cwyc_core::experiment::acting`): stepping the arena yourself
//! with an [`Actor`]'s actions reproduces `cwyc eval`'s episodes bit for bit (observations,
//! actions, goals, chains, hand-overs), with the learned policies of a trained run and with
//! the scripted controller under crafted B and G (where every link hands over); its errors;
//! and `cwyc env render --policy learned`, whose GIF has one frame per state of that episode.

use std::path::Path;
use std::process::{Command, Output};

use cwyc_core::experiment::acting::{self, Actor};
use cwyc_core::experiment::eval::{self, EvalOptions, Loaded};
use cwyc_core::experiment::{ConfigLayers, Error, PolicyKind, World, world};
use cwyc_core::{Controller, Environment, Rng, Rollout, RolloutSpec};
use cwyc_env::{Arena, ArenaConfig};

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
    "run.keep_checkpoints=5",
];

/// Episodes per task in the comparisons.
const EPISODES: u64 = 3;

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
    assert_eq!(out.status.code(), Some(2), "cwyc {args:?}: {err}");
    for w in want {
        assert!(err.contains(w), "cwyc {args:?}: `{w}` not in: {err}");
    }
}

/// Trains a tiny run (3 cycles of 2 × 100 steps, seed 7) into `dir` with the binary.
fn tiny_run(dir: &Path) {
    let d = dir.to_str().unwrap();
    let mut args = vec![
        "train",
        "--run-dir",
        d,
        "--no-bar",
        "--threads",
        "2",
        "--seed",
        "7",
        "--steps",
        "600",
    ];
    args.extend_from_slice(TINY);
    ok(&args);
}

/// One episode as the actor played it: what a [`Rollout`] records of it.
#[derive(Debug, PartialEq)]
struct Played {
    observations: Vec<f32>,
    actions: Vec<f32>,
    goals: Vec<f32>,
    active: Vec<usize>,
    chain: Vec<usize>,
    solved_at: Vec<Option<usize>>,
}

impl Played {
    fn of(r: &Rollout) -> Self {
        Self {
            observations: r.observations().to_vec(),
            actions: r.actions().to_vec(),
            goals: (0..r.len()).flat_map(|t| r.goal(t).to_vec()).collect(),
            active: r.active().to_vec(),
            chain: r.chain().to_vec(),
            solved_at: r.solved_at().to_vec(),
        }
    }

    fn success(&self) -> bool {
        self.solved_at.last().copied().flatten().is_some()
    }

    fn len(&self) -> usize {
        self.active.len()
    }
}

/// Plays evaluation episode `episode` of `task` on `env` with `actor`, stepping the arena
/// here: `controller` acts for the actor (`None`: its learned policies), until the episode is
/// done.
fn play(
    actor: &mut Actor,
    env: &mut Arena,
    task: usize,
    episode: u64,
    deterministic: bool,
    controller: Option<&dyn Controller<Arena>>,
) -> Played {
    let (env_seed, stream) = actor.episode_streams(task, episode);
    let mut obs = Environment::reset(env, env_seed).unwrap().to_vec();
    actor
        .reset(task, Environment::goal(env, task), stream)
        .unwrap();
    let mut p = Played {
        observations: obs.clone(),
        actions: Vec::new(),
        goals: Vec::new(),
        active: Vec::new(),
        chain: actor.episode().unwrap().chain().to_vec(),
        solved_at: Vec::new(),
    };
    loop {
        let action = match controller {
            Some(c) => actor.act_with(c, &*env, &obs, deterministic).unwrap(),
            None => actor.act(&obs, deterministic).unwrap(),
        };
        let ep = actor.episode().unwrap();
        if ep.done() {
            break;
        }
        p.actions.extend_from_slice(&action);
        p.goals.extend_from_slice(ep.goal().unwrap());
        p.active.push(ep.subtask());
        obs = Environment::step(env, &action).unwrap().to_vec();
        p.observations.extend_from_slice(&obs);
    }
    let ep = actor.episode().unwrap();
    assert_eq!(ep.steps(), p.len());
    p.solved_at = ep.solved_at().to_vec();
    p
}

/// `cwyc eval`'s rollout of episode `episode` of `task` (the streams `evaluate_agent` uses).
fn eval_rollout<W: World<Env = Arena>>(
    loaded: &Loaded<W>,
    env: &mut Arena,
    task: usize,
    episode: u64,
    deterministic: bool,
    controller: Option<&dyn Controller<Arena>>,
) -> Played {
    let (env_seed, mut rng) = eval::episode_streams(loaded.config.seed, task, episode);
    let spec = RolloutSpec {
        final_task: Some(task),
        deterministic,
        ..RolloutSpec::default()
    };
    let r = match controller {
        Some(c) => loaded
            .agent
            .rollout_with(c, env, env_seed, &spec, &mut rng)
            .unwrap(),
        None => loaded
            .agent
            .rollout(env, env_seed, &spec, &mut rng)
            .unwrap(),
    };
    Played::of(&r.rollout)
}

/// Every episode of `EPISODES` per task played by `actor` equals eval's rollout of it, and
/// `evaluate`'s report is the actor's episodes' numbers; returns the episodes per task.
fn compare(
    actor: &mut Actor,
    reference: &Loaded<ArenaConfig>,
    deterministic: bool,
    policy: PolicyKind,
) -> Vec<Vec<Played>> {
    let scripted = match policy {
        PolicyKind::Learned => None,
        PolicyKind::Scripted => reference.config.env.scripted(),
    };
    let controller = scripted.as_deref();
    let mut env = reference.config.env.make().unwrap();
    let mut per_task = Vec::new();
    for task in 0..actor.tasks().len() {
        let mut eps = Vec::new();
        for e in 0..EPISODES {
            let mine = play(actor, &mut env, task, e, deterministic, controller);
            let theirs = eval_rollout(reference, &mut env, task, e, deterministic, controller);
            assert!(
                mine == theirs,
                "task {task}, episode {e}, deterministic {deterministic}: the actor's episode \
                 differs from eval's\n actor: chain {:?} solved {:?} len {}\n  eval: chain {:?} \
                 solved {:?} len {}",
                mine.chain,
                mine.solved_at,
                mine.len(),
                theirs.chain,
                theirs.solved_at,
                theirs.len()
            );
            eps.push(mine);
        }
        per_task.push(eps);
    }
    let opts = EvalOptions {
        episodes: EPISODES as usize,
        deterministic,
        threads: 2,
        policy,
    };
    let report = eval::evaluate_agent(&reference.agent, &reference.config, &opts).unwrap();
    let names = reference.agent.task_names();
    for (task, eps) in per_task.iter().enumerate() {
        let t = &report.tasks[&names[task]];
        let solved: Vec<usize> = eps
            .iter()
            .filter(|p| p.success())
            .map(Played::len)
            .collect();
        assert_eq!(t.success, solved.len() as f64 / eps.len() as f64, "{task}");
        assert_eq!(
            t.mean_steps_when_solved,
            (!solved.is_empty()).then(|| solved.iter().sum::<usize>() as f64 / solved.len() as f64),
            "{task}"
        );
        let chains: usize = t.chains.values().sum();
        assert_eq!(chains, eps.len());
        for p in eps {
            let label: Vec<&str> = p.chain.iter().map(|&c| names[c].as_str()).collect();
            assert!(t.chains.contains_key(&label.join(" -> ")), "{label:?}");
        }
        let handed: usize = t.links.iter().map(|l| l.handed_over).sum();
        let mine: usize = eps
            .iter()
            .map(|p| p.solved_at[..p.chain.len() - 1].iter().flatten().count())
            .sum();
        assert_eq!(handed, mine, "task {task}: hand-overs");
    }
    per_task
}

#[test]
fn a_loaded_agent_replays_evals_episodes_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    tiny_run(&dir);
    let reference = acting::load::<ArenaConfig>(&dir, None).unwrap();
    assert!(reference.checkpoint.ends_with("cycle-00000003"));
    let mut actor = Actor::from_loaded(acting::load::<ArenaConfig>(&dir, None).unwrap());
    assert_eq!(actor.seed(), 7);
    assert_eq!(actor.env_steps(), reference.progress.env_steps);
    let mut chains = std::collections::BTreeSet::new();
    for deterministic in [true, false] {
        for eps in compare(&mut actor, &reference, deterministic, PolicyKind::Learned) {
            chains.extend(eps.into_iter().map(|p| p.chain));
        }
    }
    // The planner's draws reach the actor: some chain has a subtask.
    assert!(chains.iter().any(|c| c.len() > 1), "{chains:?}");

    // --seed: another seed is other episodes, and still eval's.
    let mut other = Loaded {
        config: reference.config.clone(),
        ..acting::load::<ArenaConfig>(&dir, None).unwrap()
    };
    other.config.seed = 8;
    actor.set_seed(8);
    let mut env = other.config.env.make().unwrap();
    let a = play(&mut actor, &mut env, 2, 0, true, None);
    assert_eq!(a, eval_rollout(&other, &mut env, 2, 0, true, None));
    assert_ne!(a, eval_rollout(&reference, &mut env, 2, 0, true, None));

    // A named checkpoint: the first cycle's, three ways.
    let first = acting::load::<ArenaConfig>(&dir, Some("1")).unwrap();
    assert!(first.checkpoint.ends_with("cycle-00000001"));
    assert!(first.progress.env_steps < reference.progress.env_steps);
    let path = dir.join("checkpoints/cycle-00000001");
    for given in ["cycle-00000001", path.to_str().unwrap()] {
        let l = acting::load::<ArenaConfig>(&dir, Some(given)).unwrap();
        assert_eq!(l.checkpoint, first.checkpoint, "{given}");
    }
    match acting::load::<ArenaConfig>(&dir, Some("99")) {
        Err(Error::RunDir { reason, .. }) => assert!(reason.contains("no checkpoint `99`")),
        other => panic!("{:?}", other.err()),
    }
    match acting::load::<ArenaConfig>(&tmp.path().join("nothing"), None) {
        Err(Error::RunDir { reason, .. }) => assert!(reason.contains("does not exist")),
        other => panic!("{:?}", other.err()),
    }
    match acting::load::<ArenaConfig>(&tmp.path().join("nothing"), Some("1")) {
        Err(Error::RunDir { reason, .. }) => assert!(reason.contains("does not exist")),
        other => panic!("{:?}", other.err()),
    }
    // The first cycle's agent acts differently from the last's (it is another checkpoint).
    let mut early = Actor::from_loaded(first);
    let b = play(&mut early, &mut env, 0, 0, true, None);
    let c = play(
        &mut Actor::from_loaded(acting::load::<ArenaConfig>(&dir, None).unwrap()),
        &mut env,
        0,
        0,
        true,
        None,
    );
    assert_ne!(b.actions, c.actions);
}

#[test]
fn crafted_chains_with_scripted_control_hand_over_as_in_eval() {
    // Crafted B and G with the scripted controller (`cwyc eval --preset crafted --policy
    // scripted`): every controllable task's chain hands over at each link, so the actor's
    // hand-overs, G's re-proposals and the final success are all exercised.
    let config = ConfigLayers {
        preset: Some("crafted".into()),
        sets: vec!["seed=3".into()],
        ..ConfigLayers::default()
    }
    .resolve::<ArenaConfig>()
    .unwrap();
    let reference = Loaded {
        agent: world::build(&config).unwrap(),
        config: config.clone(),
        progress: Default::default(),
        checkpoint: Default::default(),
        warnings: Vec::new(),
    };
    let mut actor = Actor::new(world::build(&config).unwrap(), config.seed);
    let per_task = compare(&mut actor, &reference, true, PolicyKind::Scripted);
    let heavy = &per_task[2];
    assert!(
        heavy.iter().all(|p| p.chain.len() == 3),
        "{:?}",
        heavy[0].chain
    );
    assert!(
        heavy.iter().all(Played::success),
        "the scripted chain solves heavy"
    );
    assert!(
        heavy
            .iter()
            .all(|p| p.solved_at.iter().all(Option::is_some)),
        "every link hands over"
    );
}

#[test]
fn actor_errors_name_the_problem() {
    let config = ConfigLayers::default().resolve::<ArenaConfig>().unwrap();
    let mut actor = Actor::new(world::build(&config).unwrap(), 0);
    let config_err = |r: Result<Vec<f32>, Error>, key: &str, want: &str| match r {
        Err(Error::Config { key: k, reason }) => {
            assert_eq!(k, key);
            assert!(reason.contains(want), "{reason}");
        }
        other => panic!("{other:?}"),
    };
    let obs = vec![0.0; 16];
    config_err(actor.act(&obs, true), "task", "no episode has started");
    match actor.task_index("hammer") {
        Err(Error::Config { key, reason }) => {
            assert_eq!(key, "task");
            assert!(
                reason.contains("known: locomotion, tool, heavy"),
                "{reason}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(actor.task_index("heavy").unwrap(), 2);
    let rng = || Rng::seed_from_u64(0);
    assert!(matches!(
        actor.reset(7, &[0.0, 0.0], rng()),
        Err(Error::Config { key, .. }) if key == "task"
    ));
    assert!(matches!(
        actor.reset(2, &[0.0], rng()),
        Err(Error::Config { key, .. }) if key == "goal"
    ));
    assert!(matches!(
        actor.reset(2, &[f32::NAN, 0.0], rng()),
        Err(Error::Config { key, .. }) if key == "goal"
    ));
    actor.reset(2, &[1.0, 2.0], rng()).unwrap();
    assert_eq!(
        actor.episode().unwrap().goal(),
        None,
        "proposed at the first action"
    );
    config_err(
        actor.act(&obs[..3], true),
        "obs",
        "observes 16 coordinates, got 3",
    );
    let mut bad = obs.clone();
    bad[4] = f32::INFINITY;
    config_err(actor.act(&bad, true), "obs", "obs[4] is inf");
    assert_eq!(
        actor.episode().unwrap().steps(),
        0,
        "a refused act changes nothing"
    );
    let a = actor.act(&obs, true).unwrap();
    assert_eq!(a.len(), 2);
    assert!(actor.episode().unwrap().goal().is_some());
    actor.end_episode();
    assert!(actor.episode().is_none());

    // One learner: its mode is the learner's, samples come from the stream given.
    let p = actor.policy(2).unwrap();
    assert_eq!(p.task().name, "heavy");
    let goal = [1.0, -2.0];
    let mode = p.predict(&obs, &goal, true, &mut rng()).unwrap();
    let direct = actor.agent().learners[2]
        .policy
        .act(&obs, &goal, true, &mut rng())
        .unwrap();
    assert_eq!(mode, direct);
    let s1 = p.predict(&obs, &goal, false, &mut rng()).unwrap();
    let s2 = p.predict(&obs, &goal, false, &mut rng()).unwrap();
    assert_eq!(s1, s2);
    assert_ne!(s1, mode);
    config_err(
        p.predict(&obs, &[0.0], true, &mut rng()),
        "goal",
        "goals have 2",
    );
    config_err(
        p.predict(&obs[1..], &goal, true, &mut rng()),
        "obs",
        "have 16",
    );
    config_err(
        p.predict(&obs, &[f32::NAN, 0.0], true, &mut rng()),
        "goal",
        "goal[0] is NaN",
    );
    assert!(actor.policy(5).is_err());
}

/// The number of frames of the GIF at `path`.
fn gif_frames(path: &Path) -> usize {
    use image::AnimationDecoder;
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let decoder = image::codecs::gif::GifDecoder::new(file).unwrap();
    decoder.into_frames().count()
}

/// The episode length `cwyc env render --policy learned` reports on stdout.
fn rendered_steps(stdout: &str, task: &str) -> usize {
    for line in stdout.lines() {
        if let Some(rest) = line.strip_prefix(&format!("task `{task}` solved at step ")) {
            return rest.parse().unwrap();
        }
        if let Some(rest) = line.strip_prefix(&format!("task `{task}` not solved in ")) {
            return rest.trim_end_matches(" steps").parse().unwrap();
        }
    }
    panic!("no episode length in {stdout}");
}

#[test]
fn env_render_plays_the_trained_agent_into_a_gif() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    tiny_run(&dir);
    let d = dir.to_str().unwrap();
    let gif = tmp.path().join("ep.gif");
    let g = gif.to_str().unwrap();
    for (task, episode, every, seed) in [
        ("locomotion", 0, 1, None),
        ("heavy", 1, 7, None),
        ("tool", 2, 3, Some(11)),
    ] {
        let e = episode.to_string();
        let n = every.to_string();
        let mut args = vec![
            "env",
            "render",
            "--run-dir",
            d,
            "--policy",
            "learned",
            "--task",
            task,
            "--episode",
            &e,
            "--every",
            &n,
            "--size",
            "32",
            "--out",
            g,
        ];
        let s = seed.map(|s: u64| s.to_string());
        if let Some(s) = &s {
            args.extend_from_slice(&["--seed", s]);
        }
        let out = ok(&args);
        let steps = rendered_steps(&out, task);
        // The same episode, played here: eval's episode under the run's seed (or --seed).
        let mut actor = Actor::from_loaded(acting::load::<ArenaConfig>(&dir, None).unwrap());
        if let Some(s) = seed {
            actor.set_seed(s);
        }
        let config = acting::load::<ArenaConfig>(&dir, None).unwrap().config;
        let mut env = config.env.make().unwrap();
        let i = actor.task_index(task).unwrap();
        let played = play(&mut actor, &mut env, i, episode, true, None);
        assert_eq!(steps, played.len(), "{out}");
        let label: Vec<&str> = played
            .chain
            .iter()
            .map(|&c| actor.tasks()[c].name.as_str())
            .collect();
        assert!(
            out.contains(&format!("chain {}", label.join(" -> "))),
            "{out}"
        );
        // Frames at 0, every, 2·every, … and the last state.
        let frames = steps.div_ceil(every) + 1;
        assert_eq!(gif_frames(&gif), frames, "{out}");
        assert!(out.contains(&format!("({frames} frames)")), "{out}");
    }
    // --checkpoint picks another checkpoint; a PNG is the first frame.
    let png = tmp.path().join("first.png");
    let out = ok(&[
        "env",
        "render",
        "--run-dir",
        d,
        "--policy",
        "learned",
        "--checkpoint",
        "1",
        "--size",
        "32",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.contains("cycle-00000001"), "{out}");
    assert!(out.contains("(1 frame)"), "{out}");
    assert!(png.is_file());

    fails(
        &["env", "render", "--policy", "learned", "--out", g],
        &["--policy learned needs --run-dir"],
    );
    fails(
        &["env", "render", "--run-dir", d, "--out", g],
        &["--run-dir is for --policy learned", "not --policy scripted"],
    );
    fails(
        &[
            "env",
            "render",
            "--policy",
            "random",
            "--checkpoint",
            "1",
            "--out",
            g,
        ],
        &[
            "--checkpoint is for --policy learned",
            "not --policy random",
        ],
    );
    fails(
        &[
            "env",
            "render",
            "--run-dir",
            d,
            "--policy",
            "learned",
            "--preset",
            "distractor",
            "--out",
            g,
        ],
        &["drop --preset"],
    );
    fails(
        &[
            "env",
            "render",
            "--run-dir",
            d,
            "--policy",
            "learned",
            "--task",
            "hammer",
            "--out",
            g,
        ],
        &["unknown task `hammer`", "known: locomotion, tool, heavy"],
    );
    fails(
        &[
            "env",
            "render",
            "--run-dir",
            d,
            "--policy",
            "learned",
            "--checkpoint",
            "99",
            "--out",
            g,
        ],
        &["no checkpoint `99`"],
    );
    let missing = tmp.path().join("missing");
    fails(
        &[
            "env",
            "render",
            "--run-dir",
            missing.to_str().unwrap(),
            "--policy",
            "learned",
            "--out",
            g,
        ],
        &["does not exist"],
    );
}
