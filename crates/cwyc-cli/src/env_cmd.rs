//! `cwyc env`: the arena's coordinate layout and tasks, and rendered episodes.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use cwyc_core::Rng;
use cwyc_env::render::{render, save_gif, save_png};
use cwyc_env::scripted::scripted_action;
use cwyc_env::{ARENA_PRESETS, Arena, ArenaConfig};

/// Which arena to use: a preset, or a TOML file.
#[derive(clap::Args, Debug, Clone)]
pub struct ArenaArgs {
    /// Arena preset (see `cwyc env info --list`).
    #[arg(long, default_value = "tool-use")]
    pub preset: String,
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
            None => Ok(ArenaConfig::preset(&self.preset)?),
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
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Who acts.
        #[arg(long, value_enum, default_value = "scripted")]
        policy: PolicyKind,
        /// The task the scripted policy solves (and whose goal is highlighted).
        #[arg(long, default_value = "heavy")]
        task: String,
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
            steps,
            every,
            size,
            out,
        } => {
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
            let mut env = Arena::new(arena.load()?)?;
            let task_index = env.task_index(&task)?;
            env.reset(seed)?;
            let steps = steps.unwrap_or(env.episode_len());
            // Frames are kept in memory for the GIF: bound what they take.
            const MAX_BYTES: u64 = 1 << 30;
            let frame_bytes = 3 * u64::from(size) * u64::from(size);
            let frames_needed = if is_png {
                1
            } else {
                steps as u64 / every as u64 + 1
            };
            if frames_needed.saturating_mul(frame_bytes) > MAX_BYTES {
                bail!(
                    "{frames_needed} frames of {size}×{size} px need more than 1 GiB: lower \
                     --steps or --size, or raise --every"
                );
            }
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
