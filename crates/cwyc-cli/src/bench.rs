//! `cwyc bench`: throughput measurements (see docs/benchmarks.md for results).

use std::time::Instant;

use anyhow::{Result, bail};
use cwyc_core::Rng;
use cwyc_env::Arena;

use crate::env_cmd::ArenaArgs;

/// The most envs `bench env` steps in its threaded run: as many as a config may roll out at
/// once (`agent.rollouts`); every one is a whole physics world in memory.
pub const MAX_ENVS: usize = 1024;
/// The most env steps of one `bench env` measurement (per env in the threaded run).
pub const MAX_STEPS: usize = 1_000_000_000;
/// The most threads of a measurement (`bench env`, `cycle`, `full`).
pub const MAX_THREADS: usize = 1024;
/// The most measured cycles, and the most warm-up cycles, of `bench cycle`.
pub const MAX_CYCLES: u64 = 1_000_000;

/// `value` of the option `name` is in `1..=max`, or the error says the range.
fn bounded<T: PartialOrd + From<u8> + std::fmt::Display>(
    name: &str,
    value: T,
    max: T,
) -> Result<()> {
    if value < T::from(1) || value > max {
        bail!("{name} must be in 1..={max}, got {value}");
    }
    Ok(())
}

/// `cwyc bench …`
#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// Env steps per second: one env on one core, then several envs stepped on threads.
    Env {
        #[command(flatten)]
        arena: ArenaArgs,
        /// Env steps per measurement (per env for the threaded run), 1 to 10^9.
        #[arg(long, default_value_t = 400_000)]
        steps: usize,
        /// Envs in the threaded run, 1 to 1024.
        #[arg(long, default_value_t = 5)]
        envs: usize,
        /// Threads in the threaded run, 1 to 1024.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Print JSON lines instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Env steps per second of whole training cycles (rollouts + learning) and where the time
    /// goes, for each thread count.
    Cycle {
        #[command(flatten)]
        config: crate::train_cmd::ConfigArgs,
        /// Cycles measured (after the warm-up), 1 to 10^6.
        #[arg(long, default_value_t = 5)]
        cycles: u64,
        /// Cycles run first and not measured (they fill the replay buffers), 0 to 10^6.
        #[arg(long, default_value_t = 2)]
        warmup: u64,
        /// Thread counts to measure, comma separated, each 1 to 1024.
        #[arg(long, default_value = "1,2", value_delimiter = ',')]
        threads: Vec<usize>,
        /// Print JSON lines instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Memory and checkpoint cost at the end of a long run: fills every replay buffer (SAC,
    /// forward model) and G's buffers to capacity with synthetic rollouts, then runs one cycle,
    /// writes and reads a checkpoint, and reports sizes, times and the peak RSS.
    Full {
        #[command(flatten)]
        config: crate::train_cmd::ConfigArgs,
        /// Threads, 1 to 1024.
        #[arg(long, default_value_t = 2)]
        threads: usize,
    },
}

/// Synthetic full-length rollouts (random walks of every coordinate) until every learner's
/// replay buffer and the forward model's buffer are full.
fn fill_buffers(agent: &mut cwyc_core::Agent, config: &cwyc_env::ArenaExperiment) -> Result<usize> {
    let arena = Arena::new(config.env.clone())?;
    let (n, k, t_max) = (arena.obs_dim(), agent.tasks().len(), arena.episode_len());
    let cap = config
        .agent
        .sac
        .buffer_size
        .max(config.agent.forward_model.capacity);
    let mut rng = Rng::seed_from_u64(7);
    let mut rollouts = 0;
    let mut pushed = 0;
    while pushed < cap * k.max(1) {
        let mut obs = vec![0.0f32; (t_max + 1) * n];
        for v in obs.iter_mut() {
            *v = rng.uniform_range(-9.0, 9.0);
        }
        let actions: Vec<f32> = (0..t_max * 2)
            .map(|_| rng.uniform_range(-1.0, 1.0))
            .collect();
        let task = rollouts % k;
        let goal_dims: Vec<usize> = agent.tasks().iter().map(|t| t.goal_space.dim()).collect();
        let goal = vec![0.5; goal_dims[task]];
        let rollout = cwyc_core::Rollout::new(cwyc_core::RolloutParts::unsolved(
            task,
            &goal,
            goal_dims,
            obs,
            actions,
            vec![-1.0; t_max],
        ))?;
        let mut recorded = cwyc_env::Recorded {
            rollout,
            frames: Vec::new(),
        };
        agent.ingest(std::slice::from_mut(&mut recorded))?;
        rollouts += 1;
        pushed += t_max;
    }
    Ok(rollouts)
}

/// Peak resident memory of this process in bytes (Linux `VmHWM`), if known.
fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Measures training cycles of `config` with `threads` threads.
fn bench_cycle(
    config: &cwyc_env::ArenaExperiment,
    cycles: u64,
    warmup: u64,
    threads: usize,
    json: bool,
) -> Result<()> {
    let mut agent = cwyc_core::experiment::world::build(config)?;
    let mut arenas: Vec<Arena> = (0..config.agent.rollouts)
        .map(|_| Arena::new(config.env.clone()))
        .collect::<Result<_, _>>()?;
    /// Seconds summed over the measured cycles.
    #[derive(Default)]
    struct Totals {
        rollout: f64,
        sac: f64,
        forward_model: f64,
        goal_proposal: f64,
        learn: f64,
        cycle: f64,
    }
    let mut totals = Totals::default();
    let mut steps = 0u64;
    for c in 0..warmup + cycles {
        let t0 = Instant::now();
        let cycle = agent.cycle(&mut arenas, c, None, threads)?;
        let whole = t0.elapsed().as_secs_f64();
        let (rollout_s, rep) = (cycle.rollout_s, &cycle.learn);
        if c >= warmup {
            steps += cycle.steps();
            totals.rollout += rollout_s;
            totals.sac += rep.sac_s;
            totals.forward_model += rep.forward_model_s;
            totals.goal_proposal += rep.goal_proposal_s;
            totals.learn += rep.learn_s;
            totals.cycle += whole;
        }
    }
    let n = cycles as f64;
    let rate = steps as f64 / totals.cycle;
    let hours_1e7 = 1e7 / rate / 3600.0;
    let rss = peak_rss().unwrap_or(0) as f64 / (1u64 << 20) as f64;
    // Run time against rollout length: a cycle costs its learning phase (fixed: 200 SAC steps
    // per learner, the forward model's and G's updates, whatever the rollouts' length) plus
    // its rollouts (proportional to their env steps), so 10⁷ env steps at an average rollout
    // length ℓ take 10⁷ / (N ℓ) cycles of `learn + N ℓ · rollout_per_step` seconds.
    let rollouts = config.agent.rollouts as f64;
    let learn = totals.learn / n;
    let per_step = totals.rollout / steps.max(1) as f64;
    let predict = |len: f64| 1e7 / (rollouts * len) * (learn + rollouts * len * per_step) / 3600.0;
    let lengths = [1600.0, 800.0, 400.0, 200.0];
    if json {
        outln!(
            "{}",
            serde_json::json!({
                "preset": config.preset, "threads": threads, "cycles": cycles,
                "env_steps_per_s": rate, "cycle_s": totals.cycle / n,
                "rollout_s": totals.rollout / n, "learn_s": learn, "sac_s": totals.sac / n,
                "forward_model_s": totals.forward_model / n,
                "goal_proposal_s": totals.goal_proposal / n,
                "steps_per_cycle": steps as f64 / n, "hours_per_1e7_steps": hours_1e7,
                "rollout_s_per_env_step": per_step,
                "hours_per_1e7_steps_at_rollout_length": lengths
                    .iter()
                    .map(|&l| serde_json::json!({"rollout_length": l, "hours": predict(l)}))
                    .collect::<Vec<_>>(),
                "peak_rss_mib": rss,
            })
        )?;
    } else {
        outln!(
            "{} on {threads} thread(s): {rate:.0} env steps/s, {:.3} s/cycle ({:.0} steps): \
             rollouts {:.3} s, learning {learn:.3} s (together: SAC {:.3} s, forward model \
             {:.3} s, G {:.3} s); 10^7 steps at this rate: {:.2} h; peak RSS {rss:.0} MiB",
            config.preset,
            totals.cycle / n,
            steps as f64 / n,
            totals.rollout / n,
            totals.sac / n,
            totals.forward_model / n,
            totals.goal_proposal / n,
            hours_1e7
        )?;
        let table: Vec<String> = lengths
            .iter()
            .map(|&l| format!("{l:.0} steps: {:.2} h", predict(l)))
            .collect();
        outln!(
            "  10^7 steps at an average rollout length of {} (learning {learn:.3} s per cycle, \
             rollouts {:.1} µs per env step)",
            table.join(", "),
            per_step * 1e6
        )?;
    }
    Ok(())
}

/// Steps `env` for `steps` env steps with the benchmark policy (a uniform random force held
/// for 10 steps, resets every T_T steps) and returns a checksum of the observations.
fn drive(env: &mut Arena, steps: usize, seed: u64) -> Result<f64> {
    let mut rng = Rng::seed_from_u64(seed);
    let mut action = [0.0f32; 2];
    let mut checksum = 0.0f64;
    let episode = env.episode_len();
    for t in 0..steps {
        if t % episode == 0 {
            env.reset(seed.wrapping_add((t / episode) as u64))?;
        }
        if t % 10 == 0 {
            action = [rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)];
        }
        checksum += env.step(&action)?[0] as f64;
    }
    Ok(checksum)
}

/// Runs a `bench` subcommand.
pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Env {
            arena,
            steps,
            envs,
            threads,
            json,
        } => {
            bounded("--steps", steps, MAX_STEPS)?;
            bounded("--envs", envs, MAX_ENVS)?;
            bounded("--threads", threads, MAX_THREADS)?;
            let cfg = arena.load()?;
            // One env, one core.
            let mut env = Arena::new(cfg.clone())?;
            drive(&mut env, steps.min(20_000), 99)?; // warm-up
            let t0 = Instant::now();
            let sum = drive(&mut env, steps, 1)?;
            let single = steps as f64 / t0.elapsed().as_secs_f64();
            report(json, "rapier", 1, 1, single, sum)?;

            // Several envs split into contiguous chunks, one chunk per thread.
            let mut pool: Vec<Arena> = (0..envs)
                .map(|_| Arena::new(cfg.clone()))
                .collect::<Result<_, _>>()?;
            let chunk = envs.div_ceil(threads);
            let t0 = Instant::now();
            let sums = std::thread::scope(|s| {
                let handles: Vec<_> = pool
                    .chunks_mut(chunk)
                    .enumerate()
                    .map(|(c, part)| {
                        s.spawn(move || -> Result<f64> {
                            let mut total = 0.0;
                            for (k, env) in part.iter_mut().enumerate() {
                                total += drive(env, steps, 1000 + (c * chunk + k) as u64)?;
                            }
                            Ok(total)
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("bench thread panicked"))
                    .collect::<Result<Vec<f64>>>()
            })?;
            let multi = (envs * steps) as f64 / t0.elapsed().as_secs_f64();
            report(
                json,
                "rapier",
                envs,
                threads.min(envs),
                multi,
                sums.iter().sum(),
            )?;
            Ok(())
        }
        BenchCommand::Full { config, threads } => {
            bounded("--threads", threads, MAX_THREADS)?;
            let config = config.resolve()?;
            let mut agent = cwyc_core::experiment::world::build(&config)?;
            let t0 = Instant::now();
            let rollouts = fill_buffers(&mut agent, &config)?;
            outln!(
                "filled the buffers with {rollouts} synthetic rollouts in {:.1} s; peak RSS {:.0} MiB",
                t0.elapsed().as_secs_f64(),
                peak_rss().unwrap_or(0) as f64 / 1048576.0
            )?;
            let mut arenas: Vec<Arena> = (0..config.agent.rollouts)
                .map(|_| Arena::new(config.env.clone()))
                .collect::<Result<_, _>>()?;
            let t0 = Instant::now();
            agent.cycle(&mut arenas, 0, None, threads)?;
            outln!(
                "one cycle with full buffers: {:.2} s",
                t0.elapsed().as_secs_f64()
            )?;
            let dir = std::env::temp_dir().join(format!("cwyc-bench-full-{}", std::process::id()));
            let progress = cwyc_core::experiment::run_checkpoint::Progress {
                best: vec![0.0; agent.tasks().len()],
                ..Default::default()
            };
            let t0 = Instant::now();
            let ckpt =
                cwyc_core::experiment::run_checkpoint::save(&dir, &config, &agent, &progress, 1)?;
            let save_s = t0.elapsed().as_secs_f64();
            let size: u64 = std::fs::read_dir(&ckpt)?
                .filter_map(|e| e.ok()?.metadata().ok())
                .map(|m| m.len())
                .sum();
            drop(agent);
            let t0 = Instant::now();
            let (agent, _) = cwyc_core::experiment::run_checkpoint::load(&ckpt, &config)?;
            let load_s = t0.elapsed().as_secs_f64();
            let rss = peak_rss().unwrap_or(0) as f64 / 1048576.0;
            drop(agent);
            std::fs::remove_dir_all(&dir)?;
            outln!(
                "checkpoint: {:.0} MiB written in {save_s:.1} s, read in {load_s:.1} s; peak RSS {rss:.0} MiB",
                size as f64 / 1048576.0,
            )?;
            Ok(())
        }
        BenchCommand::Cycle {
            config,
            cycles,
            warmup,
            threads,
            json,
        } => {
            bounded("--cycles", cycles, MAX_CYCLES)?;
            if warmup > MAX_CYCLES {
                bail!("--warmup must be in 0..={MAX_CYCLES}, got {warmup}");
            }
            for &t in &threads {
                bounded("--threads", t, MAX_THREADS)?;
            }
            let config = config.resolve()?;
            for t in threads {
                bench_cycle(&config, cycles, warmup, t, json)?;
            }
            Ok(())
        }
    }
}

fn report(
    json: bool,
    engine: &str,
    envs: usize,
    threads: usize,
    rate: f64,
    checksum: f64,
) -> Result<()> {
    if json {
        outln!(
            "{}",
            serde_json::json!({"engine": engine, "envs": envs, "threads": threads, "env_steps_per_s": rate, "checksum": checksum})
        )?;
    } else {
        outln!("{engine}: {envs} env(s) on {threads} thread(s): {rate:.0} env steps/s")?;
    }
    Ok(())
}
