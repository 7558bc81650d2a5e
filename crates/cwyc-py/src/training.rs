//! Training, run logs and the analyses of a run directory: thin bindings over `cwyc_cli`.
//!
//! Everything heavy runs with the GIL released. Results cross into Python as JSON text (the
//! Python side, `cwyc/training.py` and `cwyc/log.py`, decodes them), which keeps this layer free
//! of per-type conversion code.

use std::path::{Path, PathBuf};

use pyo3::exceptions::{PyFileNotFoundError, PyKeyboardInterrupt};
use pyo3::prelude::*;

use cwyc_cli::error::Error;
use cwyc_cli::experiment::{ConfigLayers, ExperimentConfig, PRESETS};
use cwyc_cli::{Report, Resume, TrainOptions, eval, goal_map, reachability};
use cwyc_core::record::{RecordError, read_messages};

use crate::{CheckpointError, ConfigError, CwycError, LogError, RunDirError, TrainingError, to_py};

/// Maps a training-side error onto the Python exception hierarchy.
pub(crate) fn cli_err(err: Error) -> PyErr {
    let msg = err.to_string();
    match err {
        Error::Config { .. } | Error::UnknownPreset { .. } => ConfigError::new_err(msg),
        Error::Checkpoint { .. } => CheckpointError::new_err(msg),
        Error::RunDir { .. } => RunDirError::new_err(msg),
        Error::Record(e) => record_err(e),
        Error::Arena(e) => to_py(e),
        Error::Core(_) | Error::Sac(_) => TrainingError::new_err(msg),
        Error::Interrupted { .. } => PyKeyboardInterrupt::new_err(msg),
        Error::Io { .. } => CwycError::new_err(msg),
    }
}

fn record_err(err: RecordError) -> PyErr {
    let msg = err.to_string();
    match &err {
        RecordError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        _ => LogError::new_err(msg),
    }
}

fn parse_resume(resume: &str) -> PyResult<Resume> {
    match resume {
        "never" => Ok(Resume::Never),
        "auto" => Ok(Resume::Auto),
        "required" => Ok(Resume::Required),
        other => Err(ConfigError::new_err(format!(
            "resume must be \"never\", \"auto\" or \"required\", got {other:?}"
        ))),
    }
}

/// The config layers of a call. When resuming a run directory that has a `config.toml` and no
/// preset, arena or config file is given, the run's own config is the base layer (its preset,
/// arena and file), so `overrides` (e.g. a larger `steps`) apply on top of what the run used.
fn layers(
    preset: Option<String>,
    env: Option<String>,
    config: Option<(String, String)>,
    sets: Vec<String>,
    resume_dir: Option<&Path>,
) -> PyResult<ConfigLayers> {
    if let Some(dir) = resume_dir
        && preset.is_none()
        && env.is_none()
        && config.is_none()
    {
        let path = dir.join("config.toml");
        if path.is_file() {
            let stored = cwyc_cli::train::read_run_config(dir).map_err(cli_err)?;
            let text = std::fs::read_to_string(&path)
                .map_err(|e| CwycError::new_err(format!("{}: {e}", path.display())))?;
            return Ok(ConfigLayers {
                preset: Some(stored.preset),
                env_preset: Some(stored.env_preset),
                file: Some((path.display().to_string(), text)),
                sets,
            });
        }
    }
    Ok(ConfigLayers {
        preset,
        env_preset: env,
        file: config,
        sets,
    })
}

/// Resolves a config from its layers: `(preset, env, (file name, TOML text), ["key=value"])`.
/// Returns the resolved config as TOML.
#[pyfunction]
#[pyo3(signature = (preset = None, env = None, config = None, sets = Vec::new()))]
pub(crate) fn resolve_config(
    preset: Option<String>,
    env: Option<String>,
    config: Option<(String, String)>,
    sets: Vec<String>,
) -> PyResult<String> {
    let cfg = layers(preset, env, config, sets, None)?
        .resolve()
        .map_err(cli_err)?;
    cfg.to_toml_string().map_err(cli_err)
}

/// The agent presets with a one-line description each.
#[pyfunction]
pub(crate) fn presets() -> Vec<(String, String)> {
    PRESETS
        .iter()
        .map(|p| (p.name.to_string(), p.description().to_string()))
        .collect()
}

/// Trains (or resumes) a run with the GIL released; returns `(run_dir, summary JSON)`.
///
/// The Python signal handlers run after every cycle: an exception they raise (Ctrl-C's
/// `KeyboardInterrupt`) stops training, which writes a checkpoint first, and is then raised.
#[pyfunction]
#[pyo3(signature = (
    preset = None, env = None, config = None, sets = Vec::new(), run_dir = None,
    resume = "never", threads = None, progress = false, max_cycles = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train(
    py: Python<'_>,
    preset: Option<String>,
    env: Option<String>,
    config: Option<(String, String)>,
    sets: Vec<String>,
    run_dir: Option<PathBuf>,
    resume: &str,
    threads: Option<usize>,
    progress: bool,
    max_cycles: Option<u64>,
) -> PyResult<(String, String)> {
    let resume = parse_resume(resume)?;
    let resume_dir = match (&resume, &run_dir) {
        (Resume::Never, _) => None,
        (_, dir) => dir.as_deref(),
    };
    let cfg: ExperimentConfig = layers(preset, env, config, sets, resume_dir)?
        .resolve()
        .map_err(cli_err)?;
    let run_dir = run_dir.unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/{}-{}-seed{}",
            cfg.preset, cfg.env_preset, cfg.seed
        ))
    });
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let opts = TrainOptions {
        run_dir: run_dir.clone(),
        resume,
        threads,
        report: if progress {
            Report::Auto
        } else {
            Report::Quiet
        },
        max_cycles,
    };
    let mut pending: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut should_stop = || match Python::attach(|py| py.check_signals()) {
            Ok(()) => false,
            Err(e) => {
                pending = Some(e);
                true
            }
        };
        // Boxed: the error enum is large (clippy::result_large_err).
        cwyc_cli::train(Some(&cfg), &opts, &mut should_stop).map_err(Box::new)
    });
    match result {
        Ok(summary) => {
            let text = serde_json::to_string(&summary)
                .map_err(|e| CwycError::new_err(format!("summary: {e}")))?;
            Ok((run_dir.display().to_string(), text))
        }
        Err(e) => match (*e, pending.take()) {
            (Error::Interrupted { .. }, Some(p)) => Err(p),
            // Stopping failed (e.g. the checkpoint could not be written): the signal's
            // exception still wins, with the failure as its cause.
            (e, Some(p)) => {
                p.set_cause(py, Some(cli_err(e)));
                Err(p)
            }
            (e, None) => Err(cli_err(e)),
        },
    }
}

/// `(messages as (topic, log_time_ns, json), complete)`.
type LogMessages = (Vec<(String, u64, String)>, bool);

/// Every message of an MCAP run log in file order, as `(topic, log_time_ns, json)`, and
/// whether the log is complete (false: its writer was killed; the messages up to the last
/// flush are returned). `topics` keeps only those topics.
#[pyfunction]
#[pyo3(signature = (path, topics = None))]
pub(crate) fn read_log_messages(
    py: Python<'_>,
    path: PathBuf,
    topics: Option<Vec<String>>,
) -> PyResult<LogMessages> {
    py.detach(|| {
        let (messages, complete) = read_messages(&path)?;
        let out = messages
            .into_iter()
            .filter(|m| topics.as_ref().is_none_or(|t| t.contains(&m.topic)))
            .map(|m| (m.topic, m.log_time, m.json.to_string()))
            .collect();
        Ok::<_, RecordError>((out, complete))
    })
    .map_err(record_err)
}

/// `cwyc eval`: per-task success and chain hand-overs from the run's newest checkpoint, with
/// the learned or the scripted low-level control, as the JSON of
/// `cwyc_cli::eval::EvalReport`.
#[pyfunction]
#[pyo3(signature = (run_dir, episodes = 20, stochastic = false, threads = None, policy = "learned"))]
pub(crate) fn evaluate(
    py: Python<'_>,
    run_dir: PathBuf,
    episodes: usize,
    stochastic: bool,
    threads: Option<usize>,
    policy: &str,
) -> PyResult<String> {
    if episodes == 0 {
        return Err(ConfigError::new_err("episodes must be at least 1"));
    }
    let policy: cwyc_cli::PolicyKind = policy.parse().map_err(cli_err)?;
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    py.detach(|| {
        let loaded = eval::load_latest(&run_dir).map_err(cli_err)?;
        let opts = eval::EvalOptions {
            episodes,
            deterministic: !stochastic,
            threads,
            policy,
        };
        let report = eval::evaluate(&loaded, &opts).map_err(cli_err)?;
        Ok(serde_json::to_string(&report).expect("invariant: the report serialises"))
    })
}

/// The reachability map of `task` from the run's newest checkpoint (paper Fig. 4b), as the
/// JSON that `cwyc reachability` writes.
#[pyfunction]
#[pyo3(signature = (run_dir, task = "heavy", grid = 10, starts = 20, threads = None))]
pub(crate) fn reachability_map(
    py: Python<'_>,
    run_dir: PathBuf,
    task: &str,
    grid: usize,
    starts: usize,
    threads: Option<usize>,
) -> PyResult<String> {
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    py.detach(|| {
        let loaded = eval::load_latest(&run_dir).map_err(cli_err)?;
        let map =
            reachability::reachability(&loaded, task, grid, starts, threads).map_err(cli_err)?;
        Ok(serde_json::to_string(&map).expect("invariant: the map serialises"))
    })
}

/// `G_{current→next}(s)` over the arena (paper Fig. 5) from the run's newest checkpoint, as
/// the JSON of `cwyc_cli::goal_map::GoalValueMap` plus `varied` (the names of the two
/// coordinates moved over the grid: the current task's goal space).
#[pyfunction]
#[pyo3(signature = (run_dir, current, next, grid = 41, start = 0))]
pub(crate) fn goal_value_map(
    py: Python<'_>,
    run_dir: PathBuf,
    current: &str,
    next: &str,
    grid: usize,
    start: u64,
) -> PyResult<String> {
    py.detach(|| {
        let loaded = eval::load_latest(&run_dir).map_err(cli_err)?;
        let map = goal_map::goal_value_map(&loaded, current, next, grid, start).map_err(cli_err)?;
        let varied: Vec<String> = loaded
            .agent
            .tasks()
            .iter()
            .find(|t| t.name == current)
            .map(|t| t.goal_space.names.clone())
            .unwrap_or_default();
        let mut json = serde_json::to_value(&map).expect("invariant: the map serialises");
        json["varied"] = serde_json::json!(varied);
        Ok(json.to_string())
    })
}
