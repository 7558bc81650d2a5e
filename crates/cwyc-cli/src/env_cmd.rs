//! `cwyc env`: the arena's coordinate layout and tasks, and rendered episodes (of a random,
//! the scripted or a run's trained agent, `--policy learned --run-dir D`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use cwyc_core::Rng;
use cwyc_core::experiment::acting::{self, Actor};
use cwyc_env::render::{Frame, render, save_gif, save_png};
use cwyc_env::scripted::scripted_action;
use cwyc_env::{ARENA_PRESETS, Arena, ArenaConfig};

/// Which arena to use: a preset, or a TOML file.
#[derive(clap::Args, Debug, Clone)]
pub struct ArenaArgs {
    /// Arena preset (see `cwyc env info --list`) [default: tool-use].
    #[arg(long)]
    pub preset: Option<String>,
    /// Arena description in TOML (replaces the preset).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
}

impl ArenaArgs {
    /// The validated arena config.
    pub fn load(&self) -> Result<ArenaConfig> {
        match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                ArenaConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
            }
            None => Ok(ArenaConfig::preset(
                self.preset.as_deref().unwrap_or("tool-use"),
            )?),
        }
    }

    /// The first option given of `--preset` and `--config`, if any.
    fn given(&self) -> Option<&'static str> {
        if self.preset.is_some() {
            Some("--preset")
        } else if self.config.is_some() {
            Some("--config")
        } else {
            None
        }
    }
}

/// Policies that `cwyc env render` can run.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyKind {
    /// A uniform random force, held for 10 steps.
    Random,
    /// The hand-written controller that solves every controllable task.
    Scripted,
    /// A run's trained agent (`--run-dir`): the whole hierarchy, B's chain, G's subgoals and
    /// the task policies, as `cwyc eval` runs it.
    Learned,
}

/// `cwyc env …`
#[derive(clap::Subcommand, Debug)]
pub enum EnvCommand {
    /// Print the observation layout (the name of every coordinate) and the task list.
    Info {
        #[command(flatten)]
        arena: ArenaArgs,
        /// List the presets instead.
        #[arg(long)]
        list: bool,
        /// Print the resolved arena config as TOML instead.
        #[arg(long)]
        toml: bool,
    },
    /// Run one episode and write it as an animated GIF (or a PNG of the first frame).
    Render {
        #[command(flatten)]
        arena: ArenaArgs,
        /// Episode seed (default 0). With `--policy learned` the seed of `cwyc eval --seed`
        /// (default: the run's): the episode is `cwyc eval`'s episode `--episode` of the task.
        #[arg(long)]
        seed: Option<u64>,
        /// Who acts.
        #[arg(long, value_enum, default_value = "scripted")]
        policy: PolicyKind,
        /// The task the scripted policy solves, or the learned agent's final task (whose goal
        /// is highlighted).
        #[arg(long, default_value = "heavy")]
        task: String,
        /// The run whose trained agent acts (`--policy learned`), in the run's own arena.
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// The checkpoint that acts instead of the newest: a cycle number (`40`), a name in
        /// RUN_DIR/checkpoints (`cycle-00000040`) or a checkpoint directory's path.
        #[arg(long, value_name = "CYCLE|NAME|PATH")]
        checkpoint: Option<String>,
        /// Which of `cwyc eval`'s episodes of the task to render (`--policy learned`; default
        /// 0, the first).
        #[arg(long)]
        episode: Option<u64>,
        /// Sample the learned policies' actions instead of taking their modes (as `cwyc eval
        /// --stochastic`).
        #[arg(long)]
        stochastic: bool,
        /// Maximal number of env steps (default: the episode length T_T).
        #[arg(long)]
        steps: Option<usize>,
        /// Record every N-th step.
        #[arg(long, default_value_t = 4)]
        every: usize,
        /// Frame size in pixels.
        #[arg(long, default_value_t = 320)]
        size: u32,
        /// Output file: `.gif` for the episode, `.png` for its first frame.
        #[arg(long, default_value = "episode.gif")]
        out: PathBuf,
    },
}

/// Runs an `env` subcommand.
pub fn run(cmd: EnvCommand) -> Result<()> {
    match cmd {
        EnvCommand::Info { arena, list, toml } => {
            if list {
                for (name, about) in ARENA_PRESETS {
                    outln!("{name:<12} {about}")?;
                }
                return Ok(());
            }
            let cfg = arena.load()?;
            if toml {
                out!("{}", cfg.to_toml_string())?;
                return Ok(());
            }
            let env = Arena::new(cfg)?;
            outln!("observation ({} coordinates):", env.obs_dim())?;
            for (i, name) in env.coordinate_names().iter().enumerate() {
                outln!("  {i:>3}  {name}")?;
            }
            outln!("tasks ({}):", env.tasks().len())?;
            for (i, t) in env.tasks().iter().enumerate() {
                outln!(
                    "  {i:>3}  {:<12} goal space {:<24} delta {}",
                    t.name,
                    t.goal_space.names.join(", "),
                    t.delta
                )?;
            }
            outln!(
                "action: (F_x, F_y) in [-1, 1]^2; episode length T_T = {}",
                env.episode_len()
            )?;
            Ok(())
        }
        EnvCommand::Render {
            arena,
            seed,
            policy,
            task,
            run_dir,
            checkpoint,
            episode,
            stochastic,
            steps,
            every,
            size,
            out,
        } => {
            let learned = Learned {
                run_dir,
                checkpoint,
                episode,
                stochastic,
            };
            learned.check(policy, &arena)?;
            if every == 0 {
                bail!("--every must be at least 1");
            }
            cwyc_env::render::check_frame_size(size).context("--size")?;
            let ext = out
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase());
            let is_png = match ext.as_deref() {
                Some("png") => true,
                Some("gif") => false,
                _ => bail!(
                    "--out {}: the file name must end in .gif (the episode) or .png (its first frame)",
                    out.display()
                ),
            };
            if policy == PolicyKind::Learned {
                let run_dir = learned.run_dir.as_deref().expect("invariant: checked");
                let frames = FrameOptions {
                    steps,
                    every,
                    size,
                    is_png,
                };
                return render_learned(&learned, run_dir, &task, seed, &frames, &out);
            }
            let seed = seed.unwrap_or(0);
            let mut env = Arena::new(arena.load()?)?;
            let task_index = env.task_index(&task)?;
            env.reset(seed)?;
            let steps = steps.unwrap_or(env.episode_len());
            check_frames(is_png, steps, every, size)?;
            let spec = env.tasks()[task_index].clone();
            let goal = env.goal(task_index).to_vec();
            let mut rng = Rng::derive(seed, &[cwyc_core::rng::tag("cli/render-policy")]);
            let mut frames = vec![render(&env, size, Some(task_index))?];
            let mut action = [0.0f32; 2];
            let mut solved_at = None;
            for t in 0..steps {
                action = match policy {
                    PolicyKind::Scripted => scripted_action(&env, task_index),
                    PolicyKind::Random if t % 10 == 0 => {
                        [rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)]
                    }
                    PolicyKind::Random => action,
                    PolicyKind::Learned => unreachable!("invariant: rendered by render_learned"),
                };
                let obs = env.step(&action)?;
                if solved_at.is_none() && spec.within(obs, &goal) {
                    solved_at = Some(t + 1);
                }
                if !is_png && (t + 1) % every == 0 {
                    frames.push(render(&env, size, Some(task_index))?);
                }
                if solved_at.is_some_and(|s| t + 1 >= s + 10 * every) {
                    break;
                }
            }
            if is_png {
                save_png(&frames[0], &out)?;
            } else {
                save_gif(&frames, 40, &out)?;
            }
            match solved_at {
                Some(s) => outln!("task `{task}` solved at step {s}")?,
                None => outln!("task `{task}` not solved in {steps} steps")?,
            }
            outln!(
                "wrote {} ({} frame{})",
                out.display(),
                if is_png { 1 } else { frames.len() },
                if is_png || frames.len() == 1 { "" } else { "s" }
            )?;
            Ok(())
        }
    }
}

/// Bound on the frames a GIF keeps in memory.
const MAX_FRAME_BYTES: u64 = 1 << 30;

/// Refuses a render whose frames would take more than [`MAX_FRAME_BYTES`].
fn check_frames(is_png: bool, steps: usize, every: usize, size: u32) -> Result<()> {
    let frame_bytes = 3 * u64::from(size) * u64::from(size);
    let frames_needed = if is_png {
        1
    } else {
        (steps as u64).div_ceil(every as u64) + 1
    };
    if frames_needed.saturating_mul(frame_bytes) > MAX_FRAME_BYTES {
        bail!(
            "{frames_needed} frames of {size}×{size} px need more than 1 GiB: lower \
             --steps or --size, or raise --every"
        );
    }
    Ok(())
}

/// The options of `cwyc env render` that only `--policy learned` takes.
struct Learned {
    run_dir: Option<PathBuf>,
    checkpoint: Option<String>,
    episode: Option<u64>,
    stochastic: bool,
}

impl Learned {
    /// Refuses `--policy learned` without `--run-dir` (or with another arena than the run's),
    /// and the learned agent's options with another policy.
    fn check(&self, policy: PolicyKind, arena: &ArenaArgs) -> Result<()> {
        if policy == PolicyKind::Learned {
            if self.run_dir.is_none() {
                bail!(
                    "--policy learned needs --run-dir DIR: the run whose trained agent acts \
                     (its newest checkpoint, or --checkpoint)"
                );
            }
            if let Some(flag) = arena.given() {
                bail!("--run-dir renders the run in its own arena (its config.toml): drop {flag}");
            }
            return Ok(());
        }
        for (given, flag) in [
            (self.run_dir.is_some(), "--run-dir"),
            (self.checkpoint.is_some(), "--checkpoint"),
            (self.episode.is_some(), "--episode"),
            (self.stochastic, "--stochastic"),
        ] {
            if given {
                bail!(
                    "{flag} is for --policy learned (a run's trained agent), not --policy {}",
                    if policy == PolicyKind::Random {
                        "random"
                    } else {
                        "scripted"
                    }
                );
            }
        }
        Ok(())
    }
}

/// What frames `cwyc env render` records.
struct FrameOptions {
    /// Most env steps (default `T_T`).
    steps: Option<usize>,
    /// A frame every this many steps.
    every: usize,
    /// Pixels per side.
    size: u32,
    /// Only the first frame, as PNG.
    is_png: bool,
}

/// `cwyc env render --policy learned --run-dir D`: `cwyc eval`'s episode `--episode` of
/// `task` (its start state and random stream under `--seed`, by default the run's), played by
/// the run's trained agent through its whole hierarchy
/// ([`cwyc_core::experiment::acting::Actor`]) until the final task is solved or `--steps`
/// steps (default `T_T`, where `cwyc eval` stops) have passed. Frames at steps `0, every,
/// 2·every, …` and at the episode's last state.
fn render_learned(
    l: &Learned,
    run_dir: &Path,
    task: &str,
    seed: Option<u64>,
    f: &FrameOptions,
    out: &Path,
) -> Result<()> {
    let loaded = acting::load::<ArenaConfig>(run_dir, l.checkpoint.as_deref())?;
    for w in &loaded.warnings {
        eprintln!("warning: {w}");
    }
    let mut env = Arena::new(loaded.config.env.clone())?;
    let mut actor = Actor::from_loaded(loaded);
    if let Some(s) = seed {
        actor.set_seed(s);
    }
    let task_index = actor.task_index(task)?;
    let steps = f.steps.unwrap_or(env.episode_len());
    check_frames(f.is_png, steps, f.every, f.size)?;
    let episode = l.episode.unwrap_or(0);
    let (env_seed, stream) = actor.episode_streams(task_index, episode);
    let mut obs = env.reset(env_seed)?.to_vec();
    actor.reset(task_index, env.goal(task_index), stream)?;
    let draw = |env: &Arena| render(env, f.size, Some(task_index));
    let mut frames: Vec<Frame> = vec![draw(&env)?];
    let mut t = 0;
    loop {
        // The observation after the last step is read too: it may solve the final task.
        let action = actor.act(&obs, !l.stochastic)?;
        if t >= steps || actor.episode().is_some_and(|e| e.done()) {
            break;
        }
        obs = env.step(&action)?.to_vec();
        t += 1;
        if !f.is_png && t % f.every == 0 {
            frames.push(draw(&env)?);
        }
    }
    if !f.is_png && t % f.every != 0 {
        frames.push(draw(&env)?);
    }
    let ep = actor
        .episode()
        .expect("invariant: the episode was started above");
    let names: Vec<&str> = actor.tasks().iter().map(|t| t.name.as_str()).collect();
    outln!(
        "checkpoint {} ({} env steps): `cwyc eval`'s episode {episode} of `{task}` (seed {}, \
         episode seed {env_seed}), {} actions",
        actor
            .checkpoint()
            .map_or(String::new(), |p| p.display().to_string()),
        actor.env_steps(),
        actor.seed(),
        if l.stochastic {
            "sampled"
        } else {
            "the policies' modal"
        }
    )?;
    let chain: Vec<&str> = ep.chain().iter().map(|&c| names[c]).collect();
    let hand_overs: Vec<String> = ep
        .chain()
        .windows(2)
        .zip(ep.solved_at())
        .map_while(|(link, at)| {
            at.map(|s| format!("{} -> {} at step {}", names[link[0]], names[link[1]], s + 1))
        })
        .collect();
    outln!(
        "chain {}{}",
        chain.join(" -> "),
        if hand_overs.is_empty() {
            String::new()
        } else {
            format!(": handed over {}", hand_overs.join(", "))
        }
    )?;
    match ep.solved_at().last().copied().flatten() {
        Some(s) => outln!("task `{task}` solved at step {}", s + 1)?,
        None => outln!("task `{task}` not solved in {t} steps")?,
    }
    if f.is_png {
        save_png(&frames[0], out)?;
    } else {
        save_gif(&frames, 40, out)?;
    }
    outln!(
        "wrote {} ({} frame{})",
        out.display(),
        frames.len(),
        if frames.len() == 1 { "" } else { "s" }
    )?;
    Ok(())
}
