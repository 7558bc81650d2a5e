//! Training, run logs and the analyses of a run directory: thin bindings over `cwyc_cli`.
//!
//! Everything heavy runs with the GIL released. Results cross into Python as JSON text (the
//! Python side, `cwyc/training.py` and `cwyc/log.py`, decodes them), which keeps this layer free
//! of per-type conversion code.

use std::path::{Path, PathBuf};

use numpy::PyArray2;
use numpy::ndarray::Array2;
use pyo3::exceptions::{PyFileNotFoundError, PyKeyboardInterrupt};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use cwyc_cli::error::Error;
use cwyc_cli::experiment::{ConfigLayers, ExperimentConfig, PRESETS};
use cwyc_cli::{Report, Resume, TrainOptions, eval, reachability};
use cwyc_core::record::{RecordError, read_messages};
use cwyc_env::Arena;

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

/// `G_{current→next}(s)` over the arena (paper Fig. 5), from the run's newest checkpoint.
///
/// `s` is the start state of an episode drawn with `seed`; the goal coordinates of task
/// `current` (the ones G proposes) are moved over a `grid × grid` lattice spanning the
/// interior. Returns a dict with `xs`, `ys` (lattice coordinates), `values` (`values[row, col]`
/// at `(xs[col], ys[row])`, float32), `state` (the base observation), `coordinates` (their
/// names), `varied` (the two varied coordinate names), `env_steps` of the checkpoint; `None`
/// when the run has no learned network for that pair yet.
#[pyfunction]
#[pyo3(signature = (run_dir, current, next, grid = 41, seed = 0))]
pub(crate) fn goal_value_map<'py>(
    py: Python<'py>,
    run_dir: PathBuf,
    current: &str,
    next: &str,
    grid: usize,
    seed: u64,
) -> PyResult<Option<Bound<'py, PyDict>>> {
    if grid < 2 {
        return Err(ConfigError::new_err("grid must be at least 2"));
    }
    let computed = py.detach(|| -> PyResult<_> {
        let loaded = eval::load_latest(&run_dir).map_err(cli_err)?;
        let names = loaded.agent.task_names();
        let index = |t: &str| {
            names.iter().position(|n| n == t).ok_or_else(|| {
                ConfigError::new_err(format!("unknown task `{t}` (tasks: {})", names.join(", ")))
            })
        };
        let (c, n) = (index(current)?, index(next)?);
        let mut arena = Arena::new(loaded.config.env.clone()).map_err(to_py)?;
        let state = arena.reset(seed).map_err(to_py)?.to_vec();
        let coords = arena.coordinate_names().to_vec();
        let gs = &arena.tasks()[c].goal_space;
        let (ix, iy) = match gs.indices.as_slice() {
            [ix, iy] => (*ix, *iy),
            _ => {
                return Err(CwycError::new_err(format!(
                    "task `{current}` has a {}-dimensional goal space, expected 2",
                    gs.indices.len()
                )));
            }
        };
        let e = loaded.config.env.half_size;
        let xs: Vec<f32> = (0..grid)
            .map(|i| -e + 2.0 * e * i as f32 / (grid - 1) as f32)
            .collect();
        let mut values = Vec::with_capacity(grid * grid);
        let mut s = state.clone();
        for &y in &xs {
            for &x in &xs {
                s[ix] = x;
                s[iy] = y;
                match loaded.agent.goals.value(c, n, &s) {
                    Ok(Some(v)) => values.push(v),
                    Ok(None) => return Ok(None),
                    Err(err) => return Err(TrainingError::new_err(err.to_string())),
                }
            }
        }
        let varied = vec![coords[ix].clone(), coords[iy].clone()];
        Ok(Some((
            xs,
            values,
            state,
            coords,
            varied,
            loaded.progress.env_steps,
        )))
    })?;
    let Some((xs, values, state, coords, varied, env_steps)) = computed else {
        return Ok(None);
    };
    let d = PyDict::new(py);
    let arr = Array2::from_shape_vec((grid, grid), values)
        .map_err(|e| CwycError::new_err(e.to_string()))?;
    d.set_item("xs", xs.clone())?;
    d.set_item("ys", xs)?;
    d.set_item("values", PyArray2::from_owned_array(py, arr))?;
    d.set_item("state", state)?;
    d.set_item("coordinates", coords)?;
    d.set_item("varied", varied)?;
    d.set_item("env_steps", env_steps)?;
    d.set_item("current", current)?;
    d.set_item("next", next)?;
    Ok(Some(d))
}
