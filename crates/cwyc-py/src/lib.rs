//! Python bindings of cwyc: the native module `cwyc._cwyc` of the `cwyc` wheel.
//!
//! It exposes the arena ([`PyArena`], Python class `cwyc.Arena`), training, run logs and the
//! analyses of a run directory (module `training`), a run's trained agent acting (module
//! `acting`, `cwyc.load`), and the exception hierarchy rooted at `cwyc.CwycError`. The
//! pure-Python package around it lives in `python/cwyc/`.

// pyo3's macros expand to code that the workspace's `unsafe_code = "deny"` lint would reject.
#![allow(unsafe_code)]

mod acting;
mod args;
mod gym;
mod training;

use std::sync::Mutex;

use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use cwyc_env::render::render;
use cwyc_env::{ARENA_PRESETS, Arena, ArenaConfig, ArenaError};

pyo3::create_exception!(
    _cwyc,
    CwycError,
    PyException,
    "Base class of every error raised by cwyc."
);
pyo3::create_exception!(
    _cwyc,
    ConfigError,
    CwycError,
    "An invalid configuration: unknown key, value out of range, unknown preset."
);
pyo3::create_exception!(
    _cwyc,
    ActionError,
    CwycError,
    "An invalid action: wrong length or a non-finite component."
);
pyo3::create_exception!(
    _cwyc,
    ResetNeeded,
    CwycError,
    "A step before the first reset, or after the episode ended (terminated or truncated)."
);
pyo3::create_exception!(
    _cwyc,
    SpawnError,
    CwycError,
    "No start arrangement or goal could be sampled."
);

pyo3::create_exception!(
    _cwyc,
    CheckpointError,
    CwycError,
    "A checkpoint is missing, truncated, corrupt, of another version, or of another run."
);
pyo3::create_exception!(
    _cwyc,
    RunDirError,
    CwycError,
    "A run directory holds another run, has no checkpoint to resume, or lacks a file."
);
pyo3::create_exception!(
    _cwyc,
    TrainingError,
    CwycError,
    "A learning component failed during training (non-finite loss, bad state)."
);
pyo3::create_exception!(
    _cwyc,
    LogError,
    CwycError,
    "A run log (log.mcap) could not be read or written."
);

/// Maps an arena error to the matching Python exception class.
fn to_py(err: ArenaError) -> PyErr {
    let msg = err.to_string();
    match err {
        ArenaError::ActionLength { .. } | ArenaError::NonFiniteAction { .. } => {
            ActionError::new_err(msg)
        }
        ArenaError::Spawn { .. } => SpawnError::new_err(msg),
        ArenaError::Config { .. }
        | ArenaError::Toml(_)
        | ArenaError::UnknownPreset { .. }
        | ArenaError::UnknownTask { .. } => ConfigError::new_err(msg),
        _ => CwycError::new_err(msg),
    }
}

/// The arena config from a TOML text if given, else from a preset name (both checked to be
/// strings).
fn load_config(
    preset: Option<&Bound<'_, PyAny>>,
    config: Option<&Bound<'_, PyAny>>,
) -> PyResult<ArenaConfig> {
    let preset = args::opt_string(preset, "preset")?;
    let preset = preset.as_deref().unwrap_or(DEFAULT_PRESET);
    match args::opt_string(config, "config")? {
        Some(text) => ArenaConfig::from_toml_str(&text),
        None => ArenaConfig::preset(preset),
    }
    .map_err(to_py)
}

/// The arena preset of `Arena()` and `VecArena(n)`.
const DEFAULT_PRESET: &str = "tool-use";

/// The tool-use arena (paper Sec. 3.1): a reward-free physics world.
///
/// `Arena(preset="tool-use", config=None)`: `config` is a TOML string that replaces the preset.
#[pyclass(name = "Arena", module = "cwyc._cwyc")]
pub struct PyArena {
    inner: Mutex<Arena>,
    /// Whether `reset` has been called: a step before it is refused ([`ResetNeeded`]).
    started: std::sync::atomic::AtomicBool,
}

impl PyArena {
    fn with<T>(&self, f: impl FnOnce(&mut Arena) -> T) -> T {
        let mut guard = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut guard)
    }
}

#[pymethods]
impl PyArena {
    #[new]
    #[pyo3(signature = (preset = None, config = None))]
    fn new(preset: Option<&Bound<'_, PyAny>>, config: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let cfg = load_config(preset, config)?;
        Ok(Self {
            inner: Mutex::new(Arena::new(cfg).map_err(to_py)?),
            started: std::sync::atomic::AtomicBool::new(false),
        })
    }

    /// Starts an episode from `seed` (an integer in [0, 2⁶⁴ − 1]); returns the observation
    /// (float32).
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let seed = args::int_in(seed, "seed", args::SEED)?;
        let obs = self
            .with(|a| a.reset(seed).map(|o| PyArray1::from_slice(py, o)))
            .map_err(to_py)?;
        self.started
            .store(true, std::sync::atomic::Ordering::Relaxed);
        Ok(obs)
    }

    /// Applies the force `(F_x, F_y)` (clipped to [-1, 1]) for one step; returns the
    /// observation. `action` is any 1-d array-like of 2 real numbers.
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        if !self.started.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(ResetNeeded::new_err(
                "step before reset: call reset(seed) to start an episode first",
            ));
        }
        let (shape, action) = args::real_array(action, "action")?;
        if shape.len() != 1 {
            return Err(ActionError::new_err(format!(
                "action must be a 1-d array of {} components, got shape {}",
                cwyc_env::ACTION_DIM,
                args::shape_str(&shape)
            )));
        }
        self.with(|a| a.step(&action).map(|o| PyArray1::from_slice(py, o)))
            .map_err(to_py)
    }

    /// The current observation.
    fn observation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        self.with(|a| PyArray1::from_slice(py, a.obs()))
    }

    /// The goal of task `task` (index or name) drawn at the last reset.
    fn goal<'py>(
        &self,
        py: Python<'py>,
        task: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        self.with(|a| {
            let i = task_index(a, task)?;
            Ok(PyArray1::from_slice(py, a.goal(i)))
        })
    }

    /// An RGB frame of the arena, shape `(size, size, 3)`, dtype uint8; `size` in
    /// [16, 4096]. `highlight` (a task index) draws that task's goal bold.
    #[pyo3(signature = (size = None, highlight = None))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        size: Option<&Bound<'py, PyAny>>,
        highlight: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let size = match size {
            Some(s) => args::int_in(s, "size", args::RENDER_SIZE)?,
            None => 320,
        };
        let size = u32::try_from(size).expect("invariant: within RENDER_SIZE");
        let tasks = self.with(|a| a.tasks().len());
        let highlight =
            args::opt_usize_in(highlight, "highlight", (0, tasks.saturating_sub(1) as u64))?;
        let frame = self.with(|a| render(a, size, highlight)).map_err(to_py)?;
        let arr =
            Array3::from_shape_vec((frame.height as usize, frame.width as usize, 3), frame.rgb)
                .map_err(|e| CwycError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// The name of every observation coordinate.
    #[getter]
    fn coordinate_names(&self) -> Vec<String> {
        self.with(|a| a.coordinate_names().to_vec())
    }

    /// Task names, locomotion first.
    #[getter]
    fn task_names(&self) -> Vec<String> {
        self.with(|a| a.tasks().iter().map(|t| t.name.clone()).collect())
    }

    /// Core's success rule (`cwyc_core::SuccessTracker`: "reached, then held") over a
    /// trajectory of task `task` (an index) towards `goal`: `observations[0]` is the state the
    /// task starts from, row `t + 1` the state after step `t`; returns, per step, whether the
    /// task is solved then. For testing that the Gymnasium envs follow the same rule.
    fn _success_trace(
        &self,
        task: usize,
        observations: numpy::PyReadonlyArray2<'_, f32>,
        goal: Vec<f32>,
    ) -> PyResult<Vec<bool>> {
        let spec = self.with(|a| a.tasks().get(task).cloned());
        let spec = spec.ok_or_else(|| ConfigError::new_err(format!("no task {task}")))?;
        let obs = observations.as_array();
        let rows: Vec<Vec<f32>> = obs.rows().into_iter().map(|r| r.to_vec()).collect();
        let Some((first, rest)) = rows.split_first() else {
            return Ok(Vec::new());
        };
        let mut tracker = cwyc_core::SuccessTracker::begin(&spec, first, &goal);
        Ok(rest
            .iter()
            .map(|o| tracker.update(&spec, o, &goal))
            .collect())
    }

    /// Per task: name, goal coordinate indices and names, precision δ.
    #[getter]
    fn tasks<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.with(|a| {
            a.tasks()
                .iter()
                .map(|t| {
                    let d = PyDict::new(py);
                    d.set_item("name", &t.name)?;
                    d.set_item("goal_coordinates", &t.goal_space.names)?;
                    d.set_item("goal_indices", &t.goal_space.indices)?;
                    d.set_item("delta", t.delta)?;
                    d.set_item("hold_steps", t.hold_steps)?;
                    Ok(d)
                })
                .collect()
        })
    }

    /// Observation dimension.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.with(|a| a.obs_dim())
    }

    /// The maximal rollout length T_T.
    #[getter]
    fn episode_len(&self) -> usize {
        self.with(|a| a.episode_len())
    }

    /// Half the side of the interior (walls at ±half_size).
    #[getter]
    fn half_size(&self) -> f32 {
        self.with(|a| a.config().half_size)
    }

    /// Steps since the last reset.
    #[getter]
    fn steps(&self) -> usize {
        self.with(|a| a.steps())
    }

    /// The resolved arena config as TOML.
    fn config_toml(&self) -> String {
        self.with(|a| a.config().to_toml_string())
    }
}

/// Many arenas stepped in one call, with the GIL released (for vectorised envs).
///
/// `VecArena(n, preset="tool-use", config=None)`. Observations come back as one
/// `(n, obs_dim)` float32 array.
#[pyclass(name = "VecArena", module = "cwyc._cwyc")]
pub struct PyVecArena {
    inner: Mutex<Vec<Arena>>,
    obs_dim: usize,
}

impl PyVecArena {
    fn gather<'py>(
        py: Python<'py>,
        arenas: &[Arena],
        obs_dim: usize,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let flat: Vec<f32> = arenas
            .iter()
            .flat_map(|a| a.obs().iter().copied())
            .collect();
        let arr = Array2::from_shape_vec((arenas.len(), obs_dim), flat)
            .map_err(|e| CwycError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }
}

#[pymethods]
impl PyVecArena {
    #[new]
    #[pyo3(signature = (n, preset = None, config = None))]
    fn new(
        n: &Bound<'_, PyAny>,
        preset: Option<&Bound<'_, PyAny>>,
        config: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let n = args::usize_in(n, "n", args::NUM_ENVS)?;
        let cfg = load_config(preset, config)?;
        let arenas = (0..n)
            .map(|_| Arena::new(cfg.clone()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(to_py)?;
        let obs_dim = arenas[0].obs_dim();
        Ok(Self {
            inner: Mutex::new(arenas),
            obs_dim,
        })
    }

    /// Number of arenas.
    fn __len__(&self) -> usize {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    /// Resets arena `i` with `seed`; returns its observation.
    fn reset_one<'py>(
        &self,
        py: Python<'py>,
        i: &Bound<'py, PyAny>,
        seed: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let mut arenas = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let n = arenas.len();
        let i = args::usize_in(i, "i", (0, n as u64 - 1))?;
        let seed = args::int_in(seed, "seed", args::SEED)?;
        arenas[i]
            .reset(seed)
            .map(|o| PyArray1::from_slice(py, o))
            .map_err(to_py)
    }

    /// Steps every arena with its row of `actions` (shape `(n, 2)`); returns `(n, obs_dim)`.
    /// All actions are checked before any arena moves.
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (shape, flat) = args::real_array(actions, "actions")?;
        let mut arenas = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        if shape != [arenas.len(), cwyc_env::ACTION_DIM] {
            return Err(ActionError::new_err(format!(
                "actions must have shape ({}, {}), got {}",
                arenas.len(),
                cwyc_env::ACTION_DIM,
                args::shape_str(&shape)
            )));
        }
        for (i, row) in flat.chunks_exact(cwyc_env::ACTION_DIM).enumerate() {
            Arena::check_action(row)
                .map_err(|e| ActionError::new_err(format!("arena {i}: {e}")))?;
        }
        let arenas_ref: &mut Vec<Arena> = &mut arenas;
        py.detach(|| {
            for (a, row) in arenas_ref
                .iter_mut()
                .zip(flat.chunks_exact(cwyc_env::ACTION_DIM))
            {
                a.step(row).map(|_| ())?;
            }
            Ok::<(), ArenaError>(())
        })
        .map_err(to_py)?;
        Self::gather(py, &arenas, self.obs_dim)
    }

    /// The current observations, `(n, obs_dim)`.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let arenas = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        Self::gather(py, &arenas, self.obs_dim)
    }

    /// An RGB frame of arena `i`, shape `(size, size, 3)`, dtype uint8 (as `Arena.render`).
    #[pyo3(signature = (i, size = None, highlight = None))]
    fn render_one<'py>(
        &self,
        py: Python<'py>,
        i: &Bound<'py, PyAny>,
        size: Option<&Bound<'py, PyAny>>,
        highlight: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let arenas = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let n = arenas.len();
        let i = args::usize_in(i, "i", (0, n as u64 - 1))?;
        let size = match size {
            Some(s) => args::int_in(s, "size", args::RENDER_SIZE)?,
            None => 320,
        };
        let size = u32::try_from(size).expect("invariant: within RENDER_SIZE");
        let tasks = arenas[i].tasks().len();
        let highlight =
            args::opt_usize_in(highlight, "highlight", (0, tasks.saturating_sub(1) as u64))?;
        let frame = render(&arenas[i], size, highlight).map_err(to_py)?;
        let arr =
            Array3::from_shape_vec((frame.height as usize, frame.width as usize, 3), frame.rgb)
                .map_err(|e| CwycError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// The goals of task `task` (index or name) in every arena, `(n, goal_dim)`.
    fn goals<'py>(
        &self,
        py: Python<'py>,
        task: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let arenas = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let task = task_index(&arenas[0], task)?;
        let dim = arenas[0].goal(task).len();
        let flat: Vec<f32> = arenas
            .iter()
            .flat_map(|a| a.goal(task).iter().copied())
            .collect();
        let arr = Array2::from_shape_vec((arenas.len(), dim), flat)
            .map_err(|e| CwycError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }
}

/// A task argument: its name, or its index (an integer, not a bool or a float).
fn task_index(a: &Arena, task: &Bound<'_, PyAny>) -> PyResult<usize> {
    if let Ok(name) = task.cast::<PyString>() {
        let name = name
            .to_cow()
            .map_err(|e| ConfigError::new_err(format!("task: {e}")))?;
        return a.task_index(&name).map_err(to_py);
    }
    let k = a.tasks().len();
    args::usize_in(task, "task (a task name or index)", (0, k as u64 - 1))
}

/// The built-in arena presets with a one-line description each.
#[pyfunction]
fn arena_presets() -> Vec<(String, String)> {
    ARENA_PRESETS
        .iter()
        .map(|(n, d)| (n.to_string(), d.to_string()))
        .collect()
}

/// The native module.
#[pymodule]
fn _cwyc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyArena>()?;
    m.add_class::<PyVecArena>()?;
    m.add_function(wrap_pyfunction!(arena_presets, m)?)?;
    m.add("LIMITS", args::limits(py)?)?;
    m.add("CwycError", py.get_type::<CwycError>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("ActionError", py.get_type::<ActionError>())?;
    m.add("SpawnError", py.get_type::<SpawnError>())?;
    m.add("ResetNeeded", py.get_type::<ResetNeeded>())?;
    m.add("CheckpointError", py.get_type::<CheckpointError>())?;
    m.add("RunDirError", py.get_type::<RunDirError>())?;
    m.add("TrainingError", py.get_type::<TrainingError>())?;
    m.add("LogError", py.get_type::<LogError>())?;
    m.add_function(wrap_pyfunction!(training::train, m)?)?;
    m.add_function(wrap_pyfunction!(gym::train_world, m)?)?;
    m.add_function(wrap_pyfunction!(gym::run_world, m)?)?;
    m.add_function(wrap_pyfunction!(gym::evaluate_world, m)?)?;
    m.add_function(wrap_pyfunction!(training::resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(training::presets, m)?)?;
    m.add_function(wrap_pyfunction!(training::read_log_messages, m)?)?;
    m.add_function(wrap_pyfunction!(training::reachability_map, m)?)?;
    m.add_function(wrap_pyfunction!(training::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(training::goal_value_map, m)?)?;
    m.add_function(wrap_pyfunction!(training::_write_raw_log, m)?)?;
    m.add_function(wrap_pyfunction!(training::episode_seeds, m)?)?;
    m.add_class::<acting::PyActor>()?;
    m.add_function(wrap_pyfunction!(acting::load_actor, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
