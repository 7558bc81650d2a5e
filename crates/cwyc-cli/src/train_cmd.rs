//! `cwyc train`, `eval`, `reachability`, `graph`, `config`, `presets`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use cwyc_core::experiment::{
    AGENT_PRESETS, ConfigLayers, Error, PolicyKind, Resume, TrainOptions, eval,
    task_graph as graph, train_with,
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
    fn given(&self) -> bool {
        self.preset.is_some()
            || self.env_preset.is_some()
            || self.config.is_some()
            || !self.sets.is_empty()
            || self.seed.is_some()
            || self.steps.is_some()
    }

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
    /// `auto`: continue the run in --run-dir if it has a checkpoint, else start; a directory:
    /// continue that run (with its own config unless config options are given).
    #[arg(long, value_name = "auto|DIR")]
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

/// Runs `cwyc train`.
pub fn run_train(args: TrainArgs) -> Result<()> {
    let (run_dir, resume) = match args.resume.as_deref() {
        None => (None, Resume::Never),
        Some("auto") => (None, Resume::Auto),
        Some(dir) => (Some(PathBuf::from(dir)), Resume::Required),
    };
    let config = match &run_dir {
        Some(_) if !args.config.given() => None,
        // `--resume DIR` with config options: they apply over the run's own config (its
        // `config.toml` as the `--config` layer), not over the defaults, so `--steps` extends
        // a run of any seed.
        Some(dir) if args.config.config.is_none() && dir.join("config.toml").is_file() => {
            let mut layers = args.config.clone();
            layers.config = Some(dir.join("config.toml"));
            Some(layers.resolve()?)
        }
        _ => Some(args.config.resolve()?),
    };
    let run_dir = match (run_dir, args.run_dir, &config) {
        (Some(a), Some(b), _) if a != b => {
            bail!(
                "--resume {} and --run-dir {} differ",
                a.display(),
                b.display()
            )
        }
        (Some(a), _, _) => a,
        (None, Some(b), _) => b,
        (None, None, Some(c)) => {
            PathBuf::from(format!("runs/{}-{}-seed{}", c.preset, c.env_preset, c.seed))
        }
        (None, None, None) => unreachable!("a config is resolved unless a directory is resumed"),
    };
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
        config.as_ref(),
        &opts,
        &mut || stop.load(Ordering::SeqCst),
        &mut |e| reporter.event(e),
    );
    reporter.finish();
    let summary = result.map_err(with_flags)?;
    outln!(
        "{}",
        serde_json::to_string_pretty(&summary).context("summary")?
    )?;
    Ok(())
}

/// The driver's error with the command-line flags that answer it: a fresh start in a directory
/// that holds a run, and an interrupted run, are continued with `--resume auto`.
fn with_flags(e: Error) -> anyhow::Error {
    match &e {
        Error::RunExists { .. } => anyhow::Error::new(e)
            .context("pass --resume auto to continue that run, or choose another --run-dir"),
        Error::Interrupted { .. } => {
            anyhow::Error::new(e).context("stopped; continue with --resume auto")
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

/// `cwyc eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Run directory: evaluate its newest checkpoint. Without it, a fresh agent is built from
    /// the config options (`--preset crafted --policy scripted` tests the chain machinery).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    #[command(flatten)]
    config: ConfigArgs,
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
            if args.config.given() {
                bail!(
                    "--run-dir evaluates the run's own config; drop --preset/--env/--config/--set/--seed/--steps"
                );
            }
            eval::evaluate(&load_run(dir)?, &opts)?
        }
        None => {
            if policy == PolicyKind::Learned {
                bail!(
                    "without --run-dir there are no trained policies: give --run-dir DIR or --policy scripted"
                );
            }
            let config = args.config.resolve()?;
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
