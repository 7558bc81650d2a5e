//! Benchmark of the SAC learner (not a test): the workload of `docs/sac.md` P1.
//!
//! ```text
//! cargo run --release -p cwyc-core --example bench_sac [-- ROUNDS | --help]
//! ```
//!
//! Batch 64, input 24 (= obs 22 + goal 2), action 2, 2 × 256 hidden, twin Q + targets,
//! automatic entropy (target −2), Polyak τ = 5·10⁻³. Prints one JSON line per measurement:
//! * `one_learner_1_thread`: one gradient step (median over rounds of 200 steps after 30
//!   warm-up steps; batches pre-sampled, as the torch peer `bench/torch_sac.py`);
//! * `cycle_5x200_2_threads`: one training cycle, 5 task learners × 200 steps on 2 OS threads
//!   via `train_parallel` (replay sampling included); `cycle_5x200_1_thread` the same on one
//!   thread, to show the scaling;
//! * `infer_batch1`: one deterministic `act` call (host slice → tensor → host);
//! * `matmul_64x256x256` / `matmul_512`: candle's matmul alone on one thread, the attainable
//!   matmul rate to compare the step's GFLOP/s with;
//! * `fma_peak_1_core`: the core's arithmetic ceiling, 12 independent chains of 8-wide fused
//!   multiply-adds held in registers (no memory traffic; AVX2 + FMA, skipped elsewhere), and as
//!   `cycle_s` the time the matmul FLOPs the step really computes
//!   (`Sac::executed_update_flops`) over a 5 × 200 cycle would take on 2 cores at that
//!   ceiling: no implementation of the same updates can be faster on this machine.
//!
//! candle's intra-op threads are switched off by re-running the binary with
//! `RAYON_NUM_THREADS=1` if it is not set (candle reads it on every matmul).

use std::time::Instant;

use cwyc_core::replay::{Batch, Transition};
use cwyc_core::{Entropy, ReplayBuffer, Rng, Sac, SacConfig, TaskLearner, train_parallel};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const OBS: usize = 22;
const GOAL: usize = 2;
const ACT: usize = 2;

fn config() -> SacConfig {
    SacConfig {
        reward_scale: 1.0,
        entropy: Entropy::Auto {
            target: Some(-2.0),
            initial_alpha: 1.0,
        },
        ..SacConfig::default()
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn filled_replay(rng: &mut Rng, n: usize) -> ReplayBuffer {
    let mut r = ReplayBuffer::new(1_000_000, OBS, GOAL, ACT).expect("replay");
    let mut v = |k: usize| (0..k).map(|_| rng.normal()).collect::<Vec<f32>>();
    for i in 0..n {
        let (o, g, a, n2) = (v(OBS), v(GOAL), v(ACT), v(OBS));
        let a: Vec<f32> = a.iter().map(|x| x.tanh()).collect();
        r.push(&Transition {
            obs: &o,
            goal: &g,
            action: &a,
            reward: -o[0].abs(),
            next_obs: &n2,
            terminal: i % 100 == 0,
            truncated: i % 1600 == 0,
        })
        .expect("push");
    }
    r
}

fn line(
    name: &str,
    ms: Option<f64>,
    cycle: Option<f64>,
    us: Option<f64>,
    gflops: Option<f64>,
    per_round: &[f64],
) {
    println!(
        "{}",
        serde_json::json!({"peer": "cwyc", "name": name, "ms_per_step": ms, "cycle_s": cycle,
            "infer_us": us, "gflops": gflops, "per_round": per_round})
    );
}

const USAGE: &str = "usage: bench_sac [ROUNDS]   (default 5)

Prints one JSON line per measurement (peer, name, ms_per_step, cycle_s, infer_us, gflops,
per_round): one_learner_1_thread, cycle_5x200_2_threads, cycle_5x200_1_thread,
infer_batch1, matmul_64x256x256, matmul_512, fma_peak_1_core (the core's FMA ceiling; its
cycle_s is the floor of a 5 x 200 cycle on 2 cores at that ceiling, from the matmul FLOPs
the step computes, Sac::executed_update_flops). GFLOP/s count the 146.0 MFLOP of matmul of
one step (Sac::update_flops). Re-runs itself with RAYON_NUM_THREADS=1 CANDLE_NUM_THREADS=1
unless RAYON_NUM_THREADS is set.";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::args().any(|a| a == "--help" || a == "-h") {
        println!("{USAGE}");
        return Ok(());
    }
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let status = std::process::Command::new(std::env::current_exe()?)
            .args(std::env::args_os().skip(1))
            .env("RAYON_NUM_THREADS", "1")
            .env("CANDLE_NUM_THREADS", "1")
            .status()?;
        std::process::exit(status.code().unwrap_or(1));
    }
    let rounds: usize = match std::env::args().nth(1) {
        None => 5,
        Some(s) => match s.parse() {
            Ok(r) if r > 0 => r,
            _ => {
                return Err(
                    format!("bench_sac: ROUNDS must be a positive integer, got {s:?}").into(),
                );
            }
        },
    };
    let cfg = config();
    let mut data = Rng::seed_from_u64(1);
    let replay = filled_replay(&mut data, 20_000);

    // One learner, one thread, pre-sampled batches.
    let mut rng = Rng::seed_from_u64(2);
    let mut sac = Sac::new(OBS, GOAL, ACT, &cfg, &mut rng, "bench")?;
    let flops = sac.update_flops(cfg.batch_size);
    let executed = sac.executed_update_flops(cfg.batch_size);
    let batches: Vec<Batch> = (0..200)
        .map(|_| replay.sample(cfg.batch_size, &mut data))
        .collect::<Result<_, _>>()?;
    for b in batches.iter().take(30) {
        sac.update(b, &mut rng)?;
    }
    let mut per_step = Vec::new();
    for _ in 0..rounds {
        let t = Instant::now();
        for b in &batches {
            sac.update(b, &mut rng)?;
        }
        per_step.push(t.elapsed().as_secs_f64() * 1e3 / batches.len() as f64);
    }
    let ms = median(per_step.clone());
    line(
        "one_learner_1_thread",
        Some(ms),
        None,
        None,
        Some(flops / ms / 1e6),
        &per_step,
    );

    // The real case: 5 task learners × 200 steps on 2 OS threads.
    let mut learners: Vec<TaskLearner> = (0..5)
        .map(|k| {
            let mut rng = Rng::derive(3, &[k]);
            let sac = Sac::new(OBS, GOAL, ACT, &cfg, &mut rng, format!("task{k}"))?;
            TaskLearner::new(sac, replay.clone(), rng)
        })
        .collect::<Result<_, _>>()?;
    for r in train_parallel(&mut learners, 30, 2) {
        r?;
    }
    let steps = 5.0 * cfg.train_iterations as f64;
    for threads in [2, 1] {
        let mut cycles = Vec::new();
        for _ in 0..rounds {
            let t = Instant::now();
            for r in train_parallel(&mut learners, cfg.train_iterations, threads) {
                r?;
            }
            cycles.push(t.elapsed().as_secs_f64());
        }
        let cycle = median(cycles.clone());
        line(
            &format!(
                "cycle_5x200_{threads}_thread{}",
                if threads > 1 { "s" } else { "" }
            ),
            Some(cycle * 1e3 / steps),
            Some(cycle),
            None,
            Some(flops * steps / cycle / 1e9),
            &cycles,
        );
    }

    // Batch-1 inference.
    let obs: Vec<f32> = (0..OBS).map(|i| (i as f32 * 0.1).sin()).collect();
    let goal = [0.5f32, -0.5];
    let mut lat = Vec::new();
    for _ in 0..rounds.max(3) {
        let n = 5000;
        let t = Instant::now();
        for _ in 0..n {
            std::hint::black_box(sac.act(&obs, &goal, true, &mut rng)?);
        }
        lat.push(t.elapsed().as_secs_f64() * 1e6 / n as f64);
    }
    line(
        "infer_batch1",
        None,
        None,
        Some(median(lat.clone())),
        None,
        &lat,
    );

    // candle's matmul alone (the attainable rate on this machine with this build).
    for (name, m, k, n, reps) in [
        ("matmul_64x256x256", 64, 256, 256, 2000),
        ("matmul_512", 512, 512, 512, 40),
    ] {
        let a =
            candle_core::Tensor::ones((m, k), candle_core::DType::F32, &candle_core::Device::Cpu)?;
        let b =
            candle_core::Tensor::ones((k, n), candle_core::DType::F32, &candle_core::Device::Cpu)?;
        let mut rates = Vec::new();
        for _ in 0..rounds {
            let t = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(a.matmul(&b)?);
            }
            rates.push(2.0 * (m * k * n * reps) as f64 / t.elapsed().as_secs_f64() / 1e9);
        }
        line(name, None, None, None, Some(median(rates.clone())), &rates);
    }

    // The arithmetic ceiling of one core.
    let rates: Vec<f64> = (0..rounds).filter_map(|_| fma_peak_gflops()).collect();
    if let Some(best) = rates.iter().copied().reduce(f64::max) {
        line(
            "fma_peak_1_core",
            None,
            Some(executed * steps / (2.0 * best * 1e9)),
            None,
            Some(best),
            &rates,
        );
    }
    Ok(())
}

/// GFLOP/s of 12 independent 8-wide FMA chains kept in registers for 2·10⁷ iterations (one
/// FMA = 2 FLOP per lane): the core's peak, which no matmul can beat. `None` without AVX2+FMA.
fn fma_peak_gflops() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        const ITERS: usize = 20_000_000;
        let t = Instant::now();
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        #[allow(unsafe_code)]
        let sink = unsafe { fma_chains(ITERS) };
        let s = t.elapsed().as_secs_f64();
        std::hint::black_box(sink);
        return Some((ITERS * 12 * 8 * 2) as f64 / s / 1e9);
    }
    None
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx2,fma")]
fn fma_chains(iters: usize) -> f32 {
    use std::arch::x86_64::{_mm256_cvtss_f32, _mm256_fmadd_ps, _mm256_set1_ps};
    let a = _mm256_set1_ps(std::hint::black_box(0.999_999));
    let b = _mm256_set1_ps(std::hint::black_box(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..iters {
        for r in &mut acc {
            *r = _mm256_fmadd_ps(a, *r, b);
        }
    }
    acc.iter().map(|&r| _mm256_cvtss_f32(r)).sum()
}
