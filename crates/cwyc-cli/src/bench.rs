//! `cwyc bench`: throughput measurements (see docs/benchmarks.md for results).

use std::time::Instant;

use anyhow::{Result, bail};
use cwyc_core::Rng;
use cwyc_env::Arena;

use crate::env_cmd::ArenaArgs;

/// `cwyc bench …`
#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// Env steps per second: one env on one core, then several envs stepped on threads.
    Env {
        #[command(flatten)]
        arena: ArenaArgs,
        /// Env steps per measurement (per env for the threaded run).
        #[arg(long, default_value_t = 400_000)]
        steps: usize,
        /// Envs in the threaded run.
        #[arg(long, default_value_t = 5)]
        envs: usize,
        /// Threads in the threaded run.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Print JSON lines instead of text.
        #[arg(long)]
        json: bool,
    },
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
            if steps == 0 || envs == 0 || threads == 0 {
                bail!("--steps, --envs and --threads must be at least 1");
            }
            let cfg = arena.load()?;
            // One env, one core.
            let mut env = Arena::new(cfg.clone())?;
            drive(&mut env, steps.min(20_000), 99)?; // warm-up
            let t0 = Instant::now();
            let sum = drive(&mut env, steps, 1)?;
            let single = steps as f64 / t0.elapsed().as_secs_f64();
            report(json, "rapier", 1, 1, single, sum);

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
            );
            Ok(())
        }
    }
}

fn report(json: bool, engine: &str, envs: usize, threads: usize, rate: f64, checksum: f64) {
    if json {
        println!(
            "{}",
            serde_json::json!({"engine": engine, "envs": envs, "threads": threads, "env_steps_per_s": rate, "checksum": checksum})
        );
    } else {
        println!("{engine}: {envs} env(s) on {threads} thread(s): {rate:.0} env steps/s");
    }
}
