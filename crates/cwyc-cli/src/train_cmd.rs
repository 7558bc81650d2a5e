//! `cwyc train`, `eval`, `reachability`, `graph`, `config`, `presets`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use cwyc_core::experiment::{
    AGENT_PRESETS, ConfigLayers, Error, PolicyKind, Resume, TrainOptions, eval, read_run_config,
    run_checkpoint, task_graph as graph, train_with,
};
use cwyc_env::analysis::{reachability, surprise_check};
use cwyc_env::{ArenaConfig, ArenaExperiment};

use crate::progress::Reporter;

/// The config layers of a command line.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ConfigArgs {
    /// Agent preset (`cwyc presets` lists them).
    #[arg(long)]
    pub preset: Option<String>,
    /// Arena preset (`tool-use` or `distractor`).
    #[arg(long = "env")]
    pub env_preset: Option<String>,
    /// A TOML file merged over the preset.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set agent.sac.lr=1e-3` (repeatable, applied in order).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Seed (same as `--set seed=N`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Budget in env steps (same as `--set steps=N`).
    #[arg(long)]
    pub steps: Option<u64>,
}

impl ConfigArgs {
    /// The merged, validated config.
    pub fn resolve(&self) -> Result<ArenaExperiment> {
        let file = match &self.config {
            Some(p) => Some((
                p.display().to_string(),
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            )),
            None => None,
        };
        let mut sets = self.sets.clone();
        if let Some(s) = self.seed {
            sets.push(format!("seed={s}"));
        }
        if let Some(s) = self.steps {
            sets.push(format!("steps={s}"));
        }
        Ok(ConfigLayers {
            preset: self.preset.clone(),
            env_preset: self.env_preset.clone(),
            file,
            sets,
        }
        .resolve::<ArenaConfig>()?)
    }
}

/// `cwyc train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Run directory (default `runs/<preset>-<env>-seed<seed>`).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// `never` (the default: a --run-dir that holds a run is refused), `auto` (continue the
    /// run in --run-dir if it has a checkpoint, else start it) or `required` (continue it; no
    /// checkpoint is an error), as Python's `resume=`. Resuming a --run-dir without
    /// --preset/--env/--config takes the run's own config.toml, with --set/--seed/--steps over
    /// it. `--resume DIR` is the deprecated spelling of `--run-dir DIR --resume required`.
    #[arg(long, value_name = "never|auto|required")]
    resume: Option<String>,
    /// Threads for rollouts and learning (results do not depend on it; default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Plain progress lines instead of a progress bar.
    #[arg(long)]
    no_bar: bool,
    /// Stop after this many cycles of this session (with a checkpoint), as if interrupted.
    #[arg(long, hide = true)]
    max_cycles: Option<u64>,
}

/// The `--threads` value: all cores by default, at least 1.
fn threads(given: Option<usize>) -> Result<usize> {
    match given {
        Some(0) => bail!("--threads must be at least 1"),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

/// `--resume`'s value: `never`, `auto` or `required` (Python's `resume=`), or the deprecated
/// `--resume DIR` (`--run-dir DIR --resume required`), with a warning that says so.
fn parse_resume(value: Option<&str>) -> (Resume, Option<PathBuf>) {
    match value {
        None | Some("never") => (Resume::Never, None),
        Some("auto") => (Resume::Auto, None),
        Some("required") => (Resume::Required, None),
        Some(dir) => {
            eprintln!(
                "warning: `--resume {dir}` is deprecated: write `--run-dir {dir} --resume required` \
                 (--resume takes never, auto or required, as Python's resume=)"
            );
            (Resume::Required, Some(PathBuf::from(dir)))
        }
    }
}

/// `s` as one shell word (single-quoted unless it is plain).
fn shell_word(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-./+=:,@%".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The command that continues the run in `dir` exactly: its own `config.toml` is the config
/// of a `--resume auto` without config options.
fn resume_command(dir: &std::path::Path, threads: Option<usize>) -> String {
    let mut cmd = format!(
        "cwyc train --run-dir {} --resume auto",
        shell_word(&dir.display().to_string())
    );
    if let Some(t) = threads {
        cmd.push_str(&format!(" --threads {t}"));
    }
    cmd
}

/// Runs `cwyc train`.
pub fn run_train(args: TrainArgs) -> Result<()> {
    let (resume, legacy_dir) = parse_resume(args.resume.as_deref());
    let given_dir = match (legacy_dir, args.run_dir.clone()) {
        (Some(a), Some(b)) if a != b => {
            bail!(
                "--resume {} and --run-dir {} differ",
                a.display(),
                b.display()
            )
        }
        (Some(a), _) => Some(a),
        (None, b) => b,
    };
    // Resuming a run directory without --preset/--env/--config: the run's own config is the
    // base layer (its preset, arena and config.toml), so --set/--seed/--steps apply over
    // what the run used (as in Python's `train(run_dir=…, resume=…)`).
    let stored = match &given_dir {
        Some(dir)
            if resume != Resume::Never
                && args.config.preset.is_none()
                && args.config.env_preset.is_none()
                && args.config.config.is_none()
                && dir.join("config.toml").is_file() =>
        {
            Some(dir)
        }
        _ => None,
    };
    let config = match stored {
        Some(dir) => {
            let run = read_run_config::<ArenaConfig>(dir)?;
            let mut layers = args.config.clone();
            layers.preset = Some(run.preset);
            layers.env_preset = Some(run.env_preset);
            layers.config = Some(dir.join("config.toml"));
            layers.resolve()?
        }
        None => args.config.resolve()?,
    };
    let run_dir = given_dir.unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/{}-{}-seed{}",
            config.preset, config.env_preset, config.seed
        ))
    });
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                eprintln!("second interrupt: exiting without a checkpoint");
                std::process::exit(130);
            }
            eprintln!("interrupt: finishing the cycle and writing a checkpoint …");
        })
        .context("installing the SIGINT/SIGTERM handler")?;
    }
    let opts = TrainOptions {
        run_dir: run_dir.clone(),
        resume,
        threads: threads(args.threads)?,
        max_cycles: args.max_cycles,
    };
    eprintln!("run directory: {}", run_dir.display());
    let mut reporter = Reporter::new(args.no_bar);
    let result = train_with(
        Some(&config),
        &opts,
        &mut || stop.load(Ordering::SeqCst),
        &mut |e| reporter.event(e),
    );
    reporter.finish();
    let summary = result.map_err(|e| with_flags(e, &run_dir, args.threads))?;
    outln!(
        "{}",
        serde_json::to_string_pretty(&summary).context("summary")?
    )?;
    Ok(())
}

/// The driver's error with the command-line flags that answer it: a fresh start in a directory
/// that holds a run is continued with `--resume auto`; an interrupted run is no error, and its
/// message (printed without `error:`, `main`) is the command that continues it.
fn with_flags(e: Error, run_dir: &std::path::Path, threads: Option<usize>) -> anyhow::Error {
    match &e {
        Error::RunExists { .. } => anyhow::Error::new(e)
            .context("pass --resume auto to continue that run, or choose another --run-dir"),
        Error::Interrupted { cycle } => {
            let text = format!(
                "interrupted after cycle {cycle}: checkpoint written; continue the run with\n  {}",
                resume_command(run_dir, threads)
            );
            anyhow::Error::new(e).context(text)
        }
        _ => e.into(),
    }
}

/// The newest usable checkpoint of run directory `dir`, for the analysis commands: what was
/// skipped (a newer checkpoint that cannot be used, a stray `cycle-N` file) is printed as a
/// warning on stderr, naming the checkpoint used instead.
fn load_run(dir: &std::path::Path) -> Result<eval::Loaded<ArenaConfig>> {
    let loaded = eval::load_latest::<ArenaConfig>(dir)?;
    for w in &loaded.warnings {
        eprintln!("warning: {w}");
    }
    Ok(loaded)
}

/// The config options of `cwyc eval` without `--run-dir` (a fresh agent): those of
/// [`ConfigArgs`] but `--seed` (eval's own), hidden from `eval --help`, which shows what
/// evaluating a run accepts (its `after_help` names these).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct FreshAgentArgs {
    /// Agent preset of a fresh agent (without --run-dir).
    #[arg(long, hide = true)]
    preset: Option<String>,
    /// Arena preset of a fresh agent (without --run-dir).
    #[arg(long = "env", hide = true)]
    env_preset: Option<String>,
    /// A TOML file merged over the preset (without --run-dir).
    #[arg(long, hide = true, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Override one config key (without --run-dir; repeatable).
    #[arg(long = "set", hide = true, value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Budget in env steps (without --run-dir; has no effect on an evaluation).
    #[arg(long, hide = true)]
    steps: Option<u64>,
}

impl FreshAgentArgs {
    fn given(&self) -> Option<&'static str> {
        [
            (self.preset.is_some(), "--preset"),
            (self.env_preset.is_some(), "--env"),
            (self.config.is_some(), "--config"),
            (!self.sets.is_empty(), "--set"),
            (self.steps.is_some(), "--steps"),
        ]
        .into_iter()
        .find_map(|(given, name)| given.then_some(name))
    }

    fn layers(&self, seed: Option<u64>) -> ConfigArgs {
        ConfigArgs {
            preset: self.preset.clone(),
            env_preset: self.env_preset.clone(),
            config: self.config.clone(),
            sets: self.sets.clone(),
            seed,
            steps: self.steps,
        }
    }
}

/// `cwyc eval`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Without --run-dir a fresh agent is evaluated, built from the config \
options of `cwyc config` (--preset, --env, --config, --set), e.g. \
`cwyc eval --preset crafted --policy scripted` (tests the chain machinery); --checkpoint needs \
--run-dir."
)]
pub struct EvalArgs {
    /// Run directory: evaluate its newest checkpoint (or --checkpoint).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// The checkpoint to evaluate instead of the newest: a cycle number (`40`), a name in
    /// RUN_DIR/checkpoints (`cycle-00000040`) or a checkpoint directory's path.
    #[arg(long, value_name = "CYCLE|NAME|PATH")]
    checkpoint: Option<String>,
    /// Seed of the evaluation's start states and action noise (default: the run's seed, so
    /// every checkpoint of a run is evaluated on the same episodes).
    #[arg(long)]
    seed: Option<u64>,
    #[command(flatten)]
    fresh: FreshAgentArgs,
    /// Low-level control: `learned` (the SAC learners) or `scripted` (the arena's scripted
    /// controller driven to the chain's subgoals).
    #[arg(long, default_value = "learned")]
    policy: String,
    /// Episodes per task.
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Sample actions instead of taking the policies' modes.
    #[arg(long)]
    stochastic: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Threads.
    #[arg(long)]
    threads: Option<usize>,
}

/// The checkpoint directory `--checkpoint` names in run directory `dir`: a cycle number, a
/// name in `dir/checkpoints`, or a path.
fn checkpoint_dir(dir: &std::path::Path, given: &str) -> Result<PathBuf> {
    let candidates = match given.parse::<u64>() {
        Ok(n) => vec![dir.join("checkpoints").join(format!("cycle-{n:08}"))],
        Err(_) => vec![PathBuf::from(given), dir.join("checkpoints").join(given)],
    };
    match candidates.iter().find(|p| p.is_dir()) {
        Some(p) => Ok(p.clone()),
        None => bail!(
            "--checkpoint {given}: no such checkpoint (give a cycle number, a name in {} or a \
             checkpoint directory)",
            dir.join("checkpoints").display()
        ),
    }
}

/// The checkpoint of run directory `dir` that `--checkpoint` names (the newest usable one
/// without it, [`load_run`]).
fn load_checkpoint(
    dir: &std::path::Path,
    checkpoint: Option<&str>,
) -> Result<eval::Loaded<ArenaConfig>> {
    let Some(given) = checkpoint else {
        return load_run(dir);
    };
    let config = read_run_config::<ArenaConfig>(dir)?;
    let path = checkpoint_dir(dir, given)?;
    let (agent, progress) = run_checkpoint::load(&path, &config)?;
    Ok(eval::Loaded {
        config,
        agent,
        progress,
        checkpoint: path,
        warnings: Vec::new(),
    })
}

/// Runs `cwyc eval`.
pub fn run_eval(args: EvalArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let policy: PolicyKind = args.policy.parse()?;
    let threads = threads(args.threads)?;
    let opts = eval::EvalOptions {
        episodes: args.episodes,
        deterministic: !args.stochastic,
        threads,
        policy,
    };
    let report = match &args.run_dir {
        Some(dir) => {
            if let Some(flag) = args.fresh.given() {
                bail!(
                    "--run-dir evaluates the run's own config; drop {flag} (the options \
                     --preset/--env/--config/--set/--steps build a fresh agent, without --run-dir)"
                );
            }
            let mut loaded = load_checkpoint(dir, args.checkpoint.as_deref())?;
            if let Some(seed) = args.seed {
                loaded.config.seed = seed;
            }
            eval::evaluate(&loaded, &opts)?
        }
        None => {
            if args.checkpoint.is_some() {
                bail!("--checkpoint needs --run-dir (the run whose checkpoint it is)");
            }
            if policy == PolicyKind::Learned {
                bail!(
                    "without --run-dir there are no trained policies: give --run-dir DIR or --policy scripted"
                );
            }
            let config = args.fresh.layers(args.seed).resolve()?;
            let agent = cwyc_core::experiment::world::build(&config)?;
            eval::evaluate_agent(&agent, &config, &opts)?
        }
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(());
    }
    match &report.checkpoint {
        Some(c) => outln!(
            "checkpoint {} ({} env steps), {} policy, {} episodes per task",
            c.display(),
            report.env_steps,
            report.policy,
            args.episodes
        )?,
        None => outln!(
            "fresh `{}` agent, {} policy, {} episodes per task",
            report.preset,
            report.policy,
            args.episodes
        )?,
    }
    outln!(
        "{:<14} {:>8} {:>11} {:>14}  chain links (handed over / reached, median steps)",
        "task",
        "success",
        "responsive",
        "steps (solved)"
    )?;
    for (name, t) in &report.tasks {
        let steps = t
            .mean_steps_when_solved
            .map_or("-".to_string(), |s| format!("{s:.0}"));
        let links: Vec<String> = t
            .links
            .iter()
            .map(|l| {
                let m = l
                    .median_steps
                    .map_or("-".to_string(), |s| format!("{s:.0}"));
                format!("{}->{} {}/{} ({m})", l.from, l.to, l.handed_over, l.reached)
            })
            .collect();
        outln!(
            "{name:<14} {:>8.2} {:>11.2} {steps:>14}  {}",
            t.success,
            t.success_when_responsive,
            links.join(", ")
        )?;
    }
    outln!("{:<14} {:>8.2}", "overall", report.overall)?;
    Ok(())
}

/// `cwyc surprise`.
#[derive(clap::Args, Debug)]
pub struct SurpriseArgs {
    /// Run directory: its newest checkpoint's forward model is checked.
    #[arg(long)]
    run_dir: PathBuf,
    /// Episodes to play.
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// How to play them: `scripted` (the controllable tasks in turn) or `random`.
    #[arg(long, default_value = "scripted")]
    policy: String,
    /// A flag counts for an event within this many steps of it (either side).
    #[arg(long, default_value_t = 3)]
    window: usize,
    /// Apply another surprise rule to the run's forward model: `derivative` (S13–S14),
    /// `robust_derivative`, `running_error` (the original's), `off`; default: the run's own.
    #[arg(long)]
    rule: Option<String>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Runs `cwyc surprise`.
pub fn run_surprise(args: SurpriseArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let play: surprise_check::Play = args.policy.parse()?;
    let rule = args
        .rule
        .as_deref()
        .map(surprise_check::surprise_rule)
        .transpose()?;
    let mut loaded = load_run(&args.run_dir)?;
    let r = surprise_check::check(&mut loaded, args.episodes, play, args.window, rule)?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&r)?)?;
        return Ok(());
    }
    outln!(
        "checkpoint {} ({} env steps), {} episodes ({:?} play), window ±{}, rule {:?}",
        r.checkpoint.display(),
        r.env_steps,
        r.episodes,
        r.policy,
        r.window,
        r.rule
    )?;
    outln!(
        "{:<14} {:>7} {:>7} {:>9} {:>7} {:>9} {:>11}",
        "task",
        "events",
        "recall",
        "carried",
        "flags",
        "precision",
        "immovable"
    )?;
    let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2}"));
    for (name, t) in &r.tasks {
        outln!(
            "{name:<14} {:>7} {:>7} {:>9} {:>7} {:>9} {:>11}",
            t.events,
            f(t.recall),
            format!("{}/{}", t.carried_flagged, t.carried_events),
            t.flags,
            f(t.precision),
            t.flags_while_immovable
        )?;
    }
    Ok(())
}

/// `cwyc reachability`.
#[derive(clap::Args, Debug)]
pub struct ReachabilityArgs {
    /// Run directory.
    #[arg(long)]
    run_dir: PathBuf,
    /// The task whose object is brought to the grid points.
    #[arg(long, default_value = "heavy")]
    task: String,
    /// Grid points per side.
    #[arg(long, default_value_t = 10)]
    grid: usize,
    /// Start states per point.
    #[arg(long, default_value_t = 20)]
    starts: usize,
    /// Output JSON file; a PNG heat map is written next to it (the same name ending in
    /// `.png`), so the JSON file's name must not end in `.png`.
    #[arg(long)]
    out: PathBuf,
    /// Threads.
    #[arg(long)]
    threads: Option<usize>,
}

/// Runs `cwyc reachability`.
pub fn run_reachability(args: ReachabilityArgs) -> Result<()> {
    let png = heat_map_path(&args.out)?;
    let loaded = load_run(&args.run_dir)?;
    let threads = threads(args.threads)?;
    let map = reachability::reachability(&loaded, &args.task, args.grid, args.starts, threads)?;
    let text = serde_json::to_string_pretty(&map)?;
    std::fs::write(&args.out, text).with_context(|| format!("writing {}", args.out.display()))?;
    reachability::save_png(&map, &png, 24)?;
    outln!(
        "{}: coverage {:.3} ({}×{} points, {} starts); wrote {} and {}",
        map.task,
        map.coverage,
        map.grid,
        map.grid,
        map.starts,
        args.out.display(),
        png.display()
    )?;
    Ok(())
}

/// Where `cwyc reachability --out OUT` writes its PNG heat map: `OUT` with the extension
/// `.png`. An `OUT` that already ends in `.png` (in any case: on a case-insensitive file system
/// `x.PNG` and `x.png` are one file) is refused, as the heat map would overwrite the JSON.
fn heat_map_path(out: &std::path::Path) -> Result<PathBuf> {
    let png = out.with_extension("png");
    let collides = out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if collides || png == out {
        bail!(
            "--out {}: that is where the PNG heat map goes (the JSON file's name with `.png`); \
             name the JSON file, e.g. --out {}",
            out.display(),
            out.with_extension("json").display()
        );
    }
    Ok(png)
}

/// Output formats of `cwyc graph`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraphFormat {
    /// Graphviz dot.
    Dot,
    /// JSON.
    Json,
}

/// `cwyc graph`.
#[derive(clap::Args, Debug)]
pub struct GraphArgs {
    /// Run directory.
    #[arg(long)]
    run_dir: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = GraphFormat::Dot)]
    format: GraphFormat,
}

/// Runs `cwyc graph`.
pub fn run_graph(args: GraphArgs) -> Result<()> {
    let loaded = load_run(&args.run_dir)?;
    let g = graph::Graph::of(&loaded.agent);
    match args.format {
        GraphFormat::Dot => out!("{}", g.to_dot())?,
        GraphFormat::Json => outln!("{}", g.to_json())?,
    }
    Ok(())
}

/// Runs `cwyc config`.
pub fn run_config(args: ConfigArgs) -> Result<()> {
    out!("{}", args.resolve()?.to_toml_string()?)?;
    Ok(())
}

/// Runs `cwyc presets`.
pub fn run_presets() -> Result<()> {
    outln!("agent presets (--preset):")?;
    for p in AGENT_PRESETS {
        outln!("  {:<15} {}", p.name, p.description())?;
    }
    outln!("arena presets (--env):")?;
    for (name, what) in cwyc_env::ARENA_PRESETS {
        outln!("  {name:<15} {what}")?;
    }
    Ok(())
}
