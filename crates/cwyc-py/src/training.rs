//! Training, run logs and the analyses of a run directory: thin bindings over
//! core's experiment driver (`cwyc_core::experiment`) and the arena's analyses
//! (`cwyc_env::analysis`).
//!
//! Everything heavy runs with the GIL released. Results cross into Python as JSON text (the
//! Python side, `cwyc/training.py` and `cwyc/log.py`, decodes them), which keeps this layer free
//! of per-type conversion code.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::time::Instant;

use pyo3::exceptions::{PyFileNotFoundError, PyKeyboardInterrupt, PyRuntimeWarning};
use pyo3::prelude::*;

use cwyc_core::experiment::{
    AGENT_PRESETS, ConfigLayers, CycleStatus, Error, Event, ExperimentConfig, Resume, TrainOptions,
    World, eval,
};
use cwyc_core::record::{McapLog, RecordError, for_each_raw};
use cwyc_env::ArenaConfig;
use cwyc_env::analysis::{goal_map, reachability};

use crate::args;
use crate::{CheckpointError, ConfigError, CwycError, LogError, RunDirError, TrainingError, to_py};

/// Maps a training-side error onto the Python exception hierarchy.
pub(crate) fn experiment_err(err: Error) -> PyErr {
    let msg = err.to_string();
    match err {
        Error::Config { .. } | Error::UnknownPreset { .. } => ConfigError::new_err(msg),
        Error::Checkpoint { .. } => CheckpointError::new_err(msg),
        Error::RunDir { .. } | Error::RunExists { .. } => RunDirError::new_err(msg),
        Error::Record(e) => record_err(e),
        Error::Core(cwyc_core::Error::Environment(source)) => {
            match source.downcast::<cwyc_env::ArenaError>() {
                Ok(arena) => to_py(*arena),
                Err(other) => match other.downcast::<crate::gym::PythonError>() {
                    // The Python world's own exception, raised as itself.
                    Ok(raised) => raised.0,
                    Err(other) => CwycError::new_err(other.to_string()),
                },
            }
        }
        Error::Core(_) => TrainingError::new_err(msg),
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

fn parse_resume(resume: &Bound<'_, PyAny>) -> PyResult<Resume> {
    resume_named(&args::string(resume, "resume")?)
}

/// `never`, `auto` or `required` as a [`Resume`].
pub(crate) fn resume_named(resume: &str) -> PyResult<Resume> {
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
pub(crate) fn layers(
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
            let stored = cwyc_core::experiment::read_run_config::<ArenaConfig>(dir)
                .map_err(experiment_err)?;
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

/// The sizes of a resolved config that allocate up front (environments, episode buffers,
/// network layers, batches) are bounded by the config's own validation
/// (`cwyc_core::experiment::settings::limits`, which `cwyc.LIMITS` shows), which every resolved
/// config has passed; this only checks the world's episode length, which a Python world's
/// description does not hold until its spaces are read.
pub(crate) fn check_config_sizes<W>(
    _cfg: &ExperimentConfig<W>,
    episode_len: usize,
) -> PyResult<()> {
    let (lo, hi) = args::EPISODE_LEN;
    let v = episode_len as u64;
    if v < lo || v > hi {
        return Err(ConfigError::new_err(format!(
            "env.episode_len must be in [{lo}, {hi}], got {episode_len}"
        )));
    }
    Ok(())
}

/// `threads`: `None` (all cores) or a count within [`args::THREADS`].
fn thread_count(threads: Option<&Bound<'_, PyAny>>) -> PyResult<usize> {
    Ok(
        args::opt_usize_in(threads, "threads", args::THREADS)?.unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map_or(1, |n| n.get())
                .min(args::THREADS.1 as usize)
        }),
    )
}

/// Resolves a config from its layers: `(preset, env, (file name, TOML text), ["key=value"])`.
/// Returns the resolved config as TOML.
#[pyfunction]
#[pyo3(signature = (preset = None, env = None, config = None, sets = Vec::new()))]
pub(crate) fn resolve_config(
    preset: Option<&Bound<'_, PyAny>>,
    env: Option<&Bound<'_, PyAny>>,
    config: Option<(String, String)>,
    sets: Vec<String>,
) -> PyResult<String> {
    let preset = args::opt_string(preset, "preset")?;
    let env = args::opt_string(env, "env")?;
    let cfg = layers(preset, env, config, sets, None)?
        .resolve::<ArenaConfig>()
        .map_err(experiment_err)?;
    check_config_sizes(&cfg, cfg.env.episode_len)?;
    cfg.to_toml_string().map_err(experiment_err)
}

/// The agent presets with a one-line description each.
#[pyfunction]
pub(crate) fn presets() -> Vec<(String, String)> {
    AGENT_PRESETS
        .iter()
        .map(|p| (p.name.to_string(), p.description().to_string()))
        .collect()
}

/// A line of progress for stderr (`progress=True`): cycle, env steps of the budget, speed and
/// the competence of every task.
fn progress_line(s: &CycleStatus) -> String {
    let comp: Vec<String> = s
        .competence
        .iter()
        .map(|(n, x)| format!("{n} {x:.2}"))
        .collect();
    format!(
        "cycle {} | {}/{} env steps | {:.0} steps/s | {}",
        s.cycle,
        s.env_steps,
        s.steps_budget,
        s.timing.steps_per_s,
        comp.join(" ")
    )
}

/// `text` as a C string for Python's warning machinery (an interior NUL becomes a space).
fn c_string(text: &str) -> std::ffi::CString {
    std::ffi::CString::new(text.replace('\0', " ")).expect("invariant: no interior NUL")
}

/// Raises each of `warnings` (what an analysis skipped to reach a usable checkpoint,
/// [`eval::Loaded::warnings`]) as a `RuntimeWarning`.
pub(crate) fn warn_all(py: Python<'_>, warnings: &[String]) -> PyResult<()> {
    for w in warnings {
        PyErr::warn(py, &py.get_type::<PyRuntimeWarning>(), &c_string(w), 1)?;
    }
    Ok(())
}

/// Trains (or resumes) a run with the GIL released; returns `(run_dir, summary JSON)`.
///
/// What the session warns about (a newest checkpoint that could not be used) is raised as a
/// `RuntimeWarning`; `progress=True` prints a line on stderr every 10 s.
///
/// The Python signal handlers run after every cycle: an exception they raise (Ctrl-C's
/// `KeyboardInterrupt`) stops training, which writes a checkpoint first, and is then raised.
/// `callback`, if given, is called with the JSON of the cycle's `CycleStatus` (its counters,
/// competence and timing, and the `/allocation`, `/planner` and `/losses` records and G's
/// statistics the cycle logged: the same text the log holds) after every `report_every`-th
/// cycle and after the last cycle of the budget, with the GIL held only for that call; an
/// exception it raises stops training the same way and is then raised.
#[pyfunction]
#[pyo3(signature = (
    preset = None, env = None, config = None, sets = Vec::new(), run_dir = None,
    resume = None, threads = None, progress = None, max_cycles = None, callback = None,
    report_every = 1
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train(
    py: Python<'_>,
    preset: Option<&Bound<'_, PyAny>>,
    env: Option<&Bound<'_, PyAny>>,
    config: Option<(String, String)>,
    sets: Vec<String>,
    run_dir: Option<PathBuf>,
    resume: Option<&Bound<'_, PyAny>>,
    threads: Option<&Bound<'_, PyAny>>,
    progress: Option<&Bound<'_, PyAny>>,
    max_cycles: Option<&Bound<'_, PyAny>>,
    callback: Option<Py<PyAny>>,
    report_every: u64,
) -> PyResult<(String, String)> {
    if report_every == 0 {
        return Err(ConfigError::new_err(
            "report_every must be an integer >= 1, got 0",
        ));
    }
    let preset = args::opt_string(preset, "preset")?;
    let env = args::opt_string(env, "env")?;
    let resume = match resume {
        Some(r) => parse_resume(r)?,
        None => Resume::Never,
    };
    let threads = thread_count(threads)?;
    let progress = match progress {
        Some(p) => args::boolean(p, "progress")?,
        None => false,
    };
    let max_cycles = match max_cycles {
        Some(m) if !m.is_none() => Some(args::int_in(m, "max_cycles", (0, u64::MAX))?),
        _ => None,
    };
    let resume_dir = match (&resume, &run_dir) {
        (Resume::Never, _) => None,
        (_, dir) => dir.as_deref(),
    };
    let cfg: ExperimentConfig<ArenaConfig> = layers(preset, env, config, sets, resume_dir)?
        .resolve::<ArenaConfig>()
        .map_err(experiment_err)?;
    check_config_sizes(&cfg, cfg.env.episode_len)?;
    let run_dir = run_dir.unwrap_or_else(|| default_run_dir(&cfg));
    run_session(
        py,
        &cfg,
        Session {
            run_dir,
            resume,
            threads,
            progress,
            max_cycles,
            callback,
            report_every,
        },
    )
}

/// `runs/<preset>-<env preset>-seed<seed>`.
pub(crate) fn default_run_dir<W>(cfg: &ExperimentConfig<W>) -> PathBuf {
    PathBuf::from(format!(
        "runs/{}-{}-seed{}",
        cfg.preset, cfg.env_preset, cfg.seed
    ))
}

/// How a training call runs (everything but the config).
pub(crate) struct Session {
    pub run_dir: PathBuf,
    pub resume: Resume,
    pub threads: usize,
    pub progress: bool,
    pub max_cycles: Option<u64>,
    pub callback: Option<Py<PyAny>>,
    pub report_every: u64,
}

/// One training session of `cfg` on any world through core's driver, with the GIL released,
/// Python's signal handlers polled and the callback called after every `report_every`-th
/// cycle. Returns the run directory and the summary's JSON.
pub(crate) fn run_session<W: World>(
    py: Python<'_>,
    cfg: &ExperimentConfig<W>,
    session: Session,
) -> PyResult<(String, String)> {
    let Session {
        run_dir,
        resume,
        threads,
        progress,
        max_cycles,
        callback,
        report_every,
    } = session;
    let opts = TrainOptions {
        run_dir: run_dir.clone(),
        resume,
        threads,
        max_cycles,
    };
    let (result, mut pending) = py.detach(|| {
        // The first exception of a signal handler or of the callback; it stops training.
        let pending: RefCell<Option<PyErr>> = RefCell::new(None);
        let mut should_stop = || {
            if pending.borrow().is_some() {
                return true;
            }
            match Python::attach(|py| py.check_signals()) {
                Ok(()) => false,
                Err(e) => {
                    *pending.borrow_mut() = Some(e);
                    true
                }
            }
        };
        let mut last_line: Option<Instant> = None;
        let mut on_event = |event: Event<'_>| {
            let status = match event {
                Event::Start {
                    warnings,
                    resumed_from,
                    env_steps,
                    ..
                } => {
                    for w in warnings {
                        let warned = Python::attach(|py| {
                            PyErr::warn(py, &py.get_type::<PyRuntimeWarning>(), &c_string(w), 1)
                        });
                        if let Err(e) = warned {
                            pending.borrow_mut().get_or_insert(e);
                        }
                    }
                    if let (true, Some(ckpt)) = (progress, resumed_from) {
                        eprintln!("resuming from {} ({env_steps} env steps)", ckpt.display());
                    }
                    return;
                }
                Event::Cycle(status) => status,
            };
            if progress && last_line.is_none_or(|t| t.elapsed().as_secs_f64() >= 10.0) {
                last_line = Some(Instant::now());
                eprintln!("{}", progress_line(status));
            }
            let Some(cb) = &callback else { return };
            let last = status.env_steps >= status.steps_budget;
            if (!status.cycle.is_multiple_of(report_every) && !last) || pending.borrow().is_some() {
                return;
            }
            let text = serde_json::to_string(status).expect("invariant: a status serialises");
            if let Err(e) = Python::attach(|py| cb.call1(py, (text,)).map(drop)) {
                *pending.borrow_mut() = Some(e);
            }
        };
        // Boxed: the error enum is large (clippy::result_large_err).
        let result =
            cwyc_core::experiment::train_with(Some(cfg), &opts, &mut should_stop, &mut on_event)
                .map_err(Box::new);
        (result, pending.into_inner())
    });
    match result {
        // The callback raised on the budget's last cycle: the run is finished and saved, and
        // the exception is still the caller's.
        Ok(_) if pending.is_some() => Err(pending.take().expect("invariant: checked")),
        Ok(summary) => {
            let text = serde_json::to_string(&summary)
                .map_err(|e| CwycError::new_err(format!("summary: {e}")))?;
            Ok((run_dir.display().to_string(), text))
        }
        Err(e) => match (*e, pending.take()) {
            (Error::Interrupted { cycle }, Some(p)) => {
                // Ctrl-C: Python's own KeyboardInterrupt, with a note (Python ≥ 3.11) naming
                // the call that continues the run, as `cwyc train` prints its command.
                if p.is_instance_of::<PyKeyboardInterrupt>(py) {
                    let note = format!(
                        "interrupted after cycle {cycle}: checkpoint written; continue the run \
                         with cwyc.train(run_dir={:?}, resume=\"auto\")",
                        run_dir.display().to_string()
                    );
                    let value = p.value(py);
                    if value.hasattr("add_note")? {
                        value.call_method1("add_note", (note,))?;
                    }
                }
                Err(p)
            }
            // Stopping failed (e.g. the checkpoint could not be written): the signal's
            // exception still wins, with the failure as its cause.
            (e, Some(p)) => {
                p.set_cause(py, Some(experiment_err(e)));
                Err(p)
            }
            (e, None) => Err(experiment_err(e)),
        },
    }
}

/// `(messages as (index, topic, log_time_ns, json), complete)`.
type LogMessages = (Vec<(u64, String, u64, String)>, bool);

/// The messages of an MCAP run log in file order, as `(index, topic, log_time_ns, json)`
/// (`index`: the message's position among all messages of the file, 0-based), and whether the
/// log is complete (false: its writer was killed; the messages up to the last flush are
/// returned). `topics` keeps only those topics (the others are not parsed). A message whose
/// payload is not JSON is a `LogError` naming its topic and index.
#[pyfunction]
#[pyo3(signature = (path, topics = None))]
pub(crate) fn read_log_messages(
    py: Python<'_>,
    path: PathBuf,
    topics: Option<Vec<String>>,
) -> PyResult<LogMessages> {
    py.detach(|| {
        let mut out = Vec::new();
        let mut index = 0u64;
        let mut bad: Option<String> = None;
        let complete = for_each_raw(&path, |topic, _schema, log_time, data| {
            let i = index;
            index += 1;
            if topics
                .as_ref()
                .is_some_and(|t| !t.iter().any(|x| x == topic))
            {
                return true;
            }
            match serde_json::from_slice::<serde_json::Value>(data) {
                Ok(json) => {
                    out.push((i, topic.to_string(), log_time, json.to_string()));
                    true
                }
                Err(e) => {
                    bad = Some(format!(
                        "log {}: message #{i} (topic {topic}, log_time {log_time}) is not \
                         JSON: {e}",
                        path.display()
                    ));
                    false
                }
            }
        })
        .map_err(record_err)?;
        match bad {
            Some(msg) => Err(LogError::new_err(msg)),
            None => Ok((out, complete)),
        }
    })
}

/// The episode seeds of logged training rollouts: for each `(cycle, worker)` of the log's
/// `/rollouts` topic (`cycle` 1-based, the cycle just finished) the seed the driver reset that
/// rollout's environment with, as [`cwyc_core::Agent::rollout_streams`] derives it from the
/// run's `seed` for the 0-based cycle `cycle - 1`. A world that records its own ground truth
/// per reset seed matches it to the logged rollouts with these (`cwyc.surprise_score`).
#[pyfunction]
pub(crate) fn episode_seeds(seed: u64, rollouts: Vec<(u64, u64)>) -> PyResult<Vec<u64>> {
    rollouts
        .into_iter()
        .map(|(cycle, worker)| {
            if cycle == 0 {
                return Err(ConfigError::new_err(
                    "cycle: logged cycles are 1-based (the cycle just finished), got 0",
                ));
            }
            let worker = usize::try_from(worker)
                .map_err(|_| ConfigError::new_err(format!("worker {worker} is out of range")))?;
            Ok(cwyc_core::Agent::episode_seed(seed, cycle - 1, worker))
        })
        .collect()
}

/// Writes an MCAP log in the run-log format from raw payloads `(topic, log_time_ns, bytes)`,
/// one channel per topic, for tests of damaged logs (`finish=False` leaves the file as a
/// killed writer would). Not part of the API.
#[pyfunction]
#[pyo3(signature = (path, messages, finish = true))]
pub(crate) fn _write_raw_log(
    path: PathBuf,
    messages: Vec<(String, u64, Vec<u8>)>,
    finish: bool,
) -> PyResult<()> {
    let mut log = McapLog::create(&path, usize::MAX).map_err(record_err)?;
    let mut channels = std::collections::BTreeMap::new();
    for (topic, t, data) in &messages {
        let channel = match channels.get(topic) {
            Some(&c) => c,
            None => {
                let c = log
                    .channel::<serde_json::Value>(topic, "cwyc.Test")
                    .map_err(record_err)?;
                channels.insert(topic.clone(), c);
                c
            }
        };
        log.write_raw(channel, *t, data).map_err(record_err)?;
    }
    if finish {
        log.finish().map_err(record_err)
    } else {
        log.flush().map_err(record_err)?;
        std::mem::forget(log);
        Ok(())
    }
}

/// The checkpoint directory `checkpoint` of the run in `run_dir` (it must be that run's), or
/// without it the newest usable one (`eval::load_latest_with`); `install` completes the run's
/// config as there.
pub(crate) fn load_for_eval<W: World>(
    run_dir: &Path,
    checkpoint: Option<&Path>,
    install: impl FnOnce(ExperimentConfig<W>) -> cwyc_core::experiment::Result<ExperimentConfig<W>>,
) -> cwyc_core::experiment::Result<eval::Loaded<W>> {
    let Some(dir) = checkpoint else {
        return eval::load_latest_with(run_dir, install);
    };
    let config = install(cwyc_core::experiment::read_run_config::<W>(run_dir)?)?;
    let (agent, progress) = cwyc_core::experiment::run_checkpoint::load(dir, &config)?;
    Ok(eval::Loaded {
        config,
        agent,
        progress,
        checkpoint: dir.to_path_buf(),
        warnings: Vec::new(),
    })
}

/// `cwyc eval`: per-task success and chain hand-overs from the run's newest checkpoint (or
/// `checkpoint`, a checkpoint directory of the run), with the learned or the scripted
/// low-level control, from start states of the run's seed (or `seed`), as the JSON of
/// `cwyc_core::experiment::eval::EvalReport`.
#[pyfunction]
#[pyo3(signature = (run_dir, episodes = None, stochastic = None, threads = None, policy = None, checkpoint = None, seed = None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate(
    py: Python<'_>,
    run_dir: PathBuf,
    episodes: Option<&Bound<'_, PyAny>>,
    stochastic: Option<&Bound<'_, PyAny>>,
    threads: Option<&Bound<'_, PyAny>>,
    policy: Option<&Bound<'_, PyAny>>,
    checkpoint: Option<PathBuf>,
    seed: Option<u64>,
) -> PyResult<String> {
    let episodes = args::opt_usize_in(episodes, "episodes", args::EPISODES)?.unwrap_or(20);
    let stochastic = match stochastic {
        Some(s) => args::boolean(s, "stochastic")?,
        None => false,
    };
    let policy = args::opt_string(policy, "policy")?;
    let policy: cwyc_core::experiment::PolicyKind = policy
        .as_deref()
        .unwrap_or("learned")
        .parse()
        .map_err(experiment_err)?;
    let threads = thread_count(threads)?;
    py.detach(|| {
        let mut loaded = load_for_eval::<ArenaConfig>(&run_dir, checkpoint.as_deref(), Ok)
            .map_err(experiment_err)?;
        if let Some(seed) = seed {
            loaded.config.seed = seed;
        }
        let opts = eval::EvalOptions {
            episodes,
            deterministic: !stochastic,
            threads,
            policy,
        };
        let report = eval::evaluate(&loaded, &opts).map_err(experiment_err)?;
        let json = serde_json::to_string(&report).expect("invariant: the report serialises");
        Ok((json, loaded.warnings))
    })
    .and_then(|(json, warnings)| warn_all(py, &warnings).map(|()| json))
}

/// The reachability map of `task` from the run's newest checkpoint (paper Fig. 4b), as the
/// JSON that `cwyc reachability` writes.
#[pyfunction]
#[pyo3(signature = (run_dir, task = None, grid = None, starts = None, threads = None))]
pub(crate) fn reachability_map(
    py: Python<'_>,
    run_dir: PathBuf,
    task: Option<&Bound<'_, PyAny>>,
    grid: Option<&Bound<'_, PyAny>>,
    starts: Option<&Bound<'_, PyAny>>,
    threads: Option<&Bound<'_, PyAny>>,
) -> PyResult<String> {
    let task = args::opt_string(task, "task")?.unwrap_or_else(|| "heavy".into());
    let grid = args::opt_usize_in(grid, "grid", args::REACH_GRID)?.unwrap_or(10);
    let starts = args::opt_usize_in(starts, "starts", args::STARTS)?.unwrap_or(20);
    let threads = thread_count(threads)?;
    py.detach(|| {
        let loaded = eval::load_latest::<ArenaConfig>(&run_dir).map_err(experiment_err)?;
        let map = reachability::reachability(&loaded, &task, grid, starts, threads)
            .map_err(experiment_err)?;
        let json = serde_json::to_string(&map).expect("invariant: the map serialises");
        Ok((json, loaded.warnings))
    })
    .and_then(|(json, warnings)| warn_all(py, &warnings).map(|()| json))
}

/// `G_{current→next}(s)` over the arena (paper Fig. 5) from the run's newest checkpoint, as
/// the JSON of `cwyc_env::analysis::goal_map::GoalValueMap` plus `varied` (the names of the two
/// coordinates moved over the grid: the current task's goal space).
#[pyfunction]
#[pyo3(signature = (run_dir, current, next, grid = None, start = None))]
pub(crate) fn goal_value_map(
    py: Python<'_>,
    run_dir: PathBuf,
    current: &Bound<'_, PyAny>,
    next: &Bound<'_, PyAny>,
    grid: Option<&Bound<'_, PyAny>>,
    start: Option<&Bound<'_, PyAny>>,
) -> PyResult<String> {
    let current = args::string(current, "current")?;
    let next = args::string(next, "next")?;
    let grid = args::opt_usize_in(grid, "grid", args::VALUE_GRID)?.unwrap_or(41);
    let start = match start {
        Some(s) if !s.is_none() => args::int_in(s, "start", args::SEED)?,
        _ => 0,
    };
    let current = current.as_str();
    py.detach(|| {
        let loaded = eval::load_latest::<ArenaConfig>(&run_dir).map_err(experiment_err)?;
        let map = goal_map::goal_value_map(&loaded, current, &next, grid, start)
            .map_err(experiment_err)?;
        let varied: Vec<String> = loaded
            .agent
            .tasks()
            .iter()
            .find(|t| t.name == current)
            .map(|t| t.goal_space.names.clone())
            .unwrap_or_default();
        let mut json = serde_json::to_value(&map).expect("invariant: the map serialises");
        json["varied"] = serde_json::json!(varied);
        Ok((json.to_string(), loaded.warnings))
    })
    .and_then(|(json, warnings)| warn_all(py, &warnings).map(|()| json))
}
