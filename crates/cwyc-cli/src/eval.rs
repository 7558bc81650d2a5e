//! `cwyc eval`: per-task success of the learned agent (with its planner and goal proposal),
//! from a run's newest checkpoint.
//!
//! Each task is the forced final task of `episodes` rollouts from start states derived from the
//! run's seed (`eval` stream, the same for every checkpoint, so numbers are comparable over a
//! run). Chains come from the planner as in training (its ε-greedy exploration included), goals
//! from G, actions from the policies' modes unless `--stochastic`. The paper reports
//! training-time success rates (reference §4: the original had no
//! separate evaluation); this is the extra, cleaner measurement.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cwyc_core::Rng;
use cwyc_core::rng::{derive_seed, tag};
use cwyc_env::Arena;
use serde::Serialize;

use crate::agent::{Agent, RolloutSpec};
use crate::checkpoint;
use crate::error::{Error, Result};
use crate::experiment::ExperimentConfig;
use crate::train::read_run_config;

/// A run's newest checkpoint, loaded.
pub struct Loaded {
    /// The run's config.
    pub config: ExperimentConfig,
    /// The agent.
    pub agent: Agent,
    /// The checkpoint's counters.
    pub progress: checkpoint::Progress,
    /// The checkpoint directory.
    pub checkpoint: PathBuf,
}

/// Loads the newest checkpoint of `run_dir`.
///
/// # Errors
/// [`Error::RunDir`] if the directory has no config or checkpoint; [`Error::Checkpoint`].
pub fn load_latest(run_dir: &Path) -> Result<Loaded> {
    if !run_dir.is_dir() {
        return Err(Error::RunDir {
            path: run_dir.to_path_buf(),
            reason: "does not exist".into(),
        });
    }
    let config = read_run_config(run_dir)?;
    let Some(dir) = checkpoint::latest(run_dir)? else {
        return Err(Error::RunDir {
            path: run_dir.to_path_buf(),
            reason: "has no checkpoint".into(),
        });
    };
    let (agent, progress) = checkpoint::load(&dir, &config)?;
    Ok(Loaded {
        config,
        agent,
        progress,
        checkpoint: dir,
    })
}

/// Success of one task.
#[derive(Clone, Debug, Serialize)]
pub struct TaskEval {
    /// Fraction of successful episodes.
    pub success: f64,
    /// Mean length of the successful episodes (steps).
    pub mean_steps_when_solved: Option<f64>,
    /// Episodes run.
    pub episodes: usize,
}

/// What `cwyc eval` reports.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// The checkpoint evaluated.
    pub checkpoint: PathBuf,
    /// Its env steps.
    pub env_steps: u64,
    /// Per task.
    pub tasks: BTreeMap<String, TaskEval>,
    /// Mean success over tasks.
    pub overall: f64,
}

/// Runs `episodes` rollouts per task on `threads` threads.
///
/// # Errors
/// A rollout's error.
pub fn evaluate(
    loaded: &Loaded,
    episodes: usize,
    deterministic: bool,
    threads: usize,
) -> Result<EvalReport> {
    let agent = &loaded.agent;
    let seed = loaded.config.seed;
    let mut arenas: Vec<Arena> = (0..episodes.max(1))
        .map(|_| Arena::new(loaded.config.env.clone()))
        .collect::<std::result::Result<_, _>>()?;
    let mut tasks = BTreeMap::new();
    let mut total = 0.0;
    for (i, name) in agent.task_names().iter().enumerate() {
        let jobs = (0..episodes)
            .map(|e| {
                let tags = [tag("eval"), i as u64, e as u64];
                let spec = RolloutSpec {
                    final_task: Some(i),
                    deterministic,
                    ..RolloutSpec::default()
                };
                let act = [tag("eval/act"), i as u64, e as u64];
                (derive_seed(seed, &tags), Rng::derive(seed, &act), spec)
            })
            .collect();
        let eps = agent.collect(&mut arenas, jobs, threads)?;
        let solved: Vec<usize> = eps
            .iter()
            .filter(|e| e.rollout.final_success)
            .map(|e| e.len())
            .collect();
        let success = solved.len() as f64 / episodes.max(1) as f64;
        total += success;
        tasks.insert(
            name.clone(),
            TaskEval {
                success,
                mean_steps_when_solved: (!solved.is_empty())
                    .then(|| solved.iter().sum::<usize>() as f64 / solved.len() as f64),
                episodes,
            },
        );
    }
    Ok(EvalReport {
        checkpoint: loaded.checkpoint.clone(),
        env_steps: loaded.progress.env_steps,
        overall: total / tasks.len().max(1) as f64,
        tasks,
    })
}
