//! A trained agent that acts (`cwyc.load`): bindings over
//! `cwyc_core::experiment::acting` (the [`Actor`] of a run's checkpoint). The Python class
//! `cwyc.TrainedAgent` (`python/cwyc/acting.py`) wraps [`PyActor`]: it checks the arguments,
//! reads the observation forms of the Gymnasium envs and maps an own world's actions onto its
//! action space; this layer takes plain vectors.

use std::path::PathBuf;
use std::sync::Mutex;

use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use cwyc_core::Rng;
use cwyc_core::experiment::acting::{self, Actor};
use cwyc_core::experiment::eval::Loaded;
use cwyc_core::experiment::{World, run_world_kind};
use cwyc_core::rng::tag;
use cwyc_env::ArenaConfig;

use crate::gym::PythonWorld;
use crate::training::{experiment_err, warn_all};

/// A run's trained agent, loaded from a checkpoint, acting one step at a time.
#[pyclass(name = "Actor", module = "cwyc._cwyc")]
pub struct PyActor {
    actor: Mutex<Actor>,
    /// The `world` of the run's config (`arena`, `python`).
    world: String,
    /// The arena's resolved config as TOML (arena runs only).
    env_config: Option<String>,
    coordinates: Vec<String>,
    action_dim: usize,
    episode_len: usize,
    /// Each task's stream for [`PyActor::predict`] without a seed.
    predict_streams: Mutex<Vec<Rng>>,
}

impl PyActor {
    fn with<T>(&self, f: impl FnOnce(&mut Actor) -> T) -> T {
        let mut guard = self.actor.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut guard)
    }

    fn of<W: World>(loaded: Loaded<W>, world: &str, env_config: Option<String>) -> PyResult<Self> {
        let spec = loaded.config.env.spec().map_err(experiment_err)?;
        let actor = Actor::from_loaded(loaded);
        let k = actor.tasks().len();
        let seed = actor.seed();
        Ok(Self {
            actor: Mutex::new(actor),
            world: world.to_string(),
            env_config,
            coordinates: spec.coordinates.clone(),
            action_dim: spec.action_dim,
            episode_len: spec.episode_len,
            predict_streams: Mutex::new(
                (0..k as u64)
                    .map(|i| Rng::derive(seed, &[tag("predict"), i]))
                    .collect(),
            ),
        })
    }
}

/// Loads the newest usable checkpoint of the run in `run_dir` (or `checkpoint`, a checkpoint
/// directory of it) for acting, with the GIL released; what was skipped to reach it is a
/// `RuntimeWarning`. `seed` replaces the run's seed for the evaluation and default episode
/// streams (as `cwyc.evaluate(seed=…)`). A Python world's run needs no environment here.
#[pyfunction]
#[pyo3(signature = (run_dir, checkpoint = None, seed = None))]
pub(crate) fn load_actor(
    py: Python<'_>,
    run_dir: PathBuf,
    checkpoint: Option<PathBuf>,
    seed: Option<u64>,
) -> PyResult<PyActor> {
    let given = checkpoint.map(|p| p.display().to_string());
    let (actor, warnings) = py.detach(|| {
        let kind = if run_dir.join("config.toml").is_file() {
            run_world_kind(&run_dir).map_err(experiment_err)?
        } else {
            // No run here: the arena's loader names what is missing.
            ArenaConfig::KIND.to_string()
        };
        let given = given.as_deref();
        let (actor, warnings) = if kind == PythonWorld::KIND {
            let loaded = acting::load::<PythonWorld>(&run_dir, given).map_err(experiment_err)?;
            let warnings = loaded.warnings.clone();
            (PyActor::of(loaded, &kind, None)?, warnings)
        } else {
            let loaded = acting::load::<ArenaConfig>(&run_dir, given).map_err(experiment_err)?;
            let warnings = loaded.warnings.clone();
            let toml = loaded.config.env.to_toml_string();
            (PyActor::of(loaded, &kind, Some(toml))?, warnings)
        };
        if let Some(s) = seed {
            actor.with(|a| a.set_seed(s));
            let k = actor.with(|a| a.tasks().len()) as u64;
            *actor
                .predict_streams
                .lock()
                .unwrap_or_else(|e| e.into_inner()) = (0..k)
                .map(|i| Rng::derive(s, &[tag("predict"), i]))
                .collect();
        }
        Ok::<_, PyErr>((actor, warnings))
    })?;
    warn_all(py, &warnings)?;
    Ok(actor)
}

#[pymethods]
impl PyActor {
    /// The run's world kind: `arena` or `python`.
    #[getter]
    fn world(&self) -> &str {
        &self.world
    }

    /// The run's arena as TOML (`cwyc.Arena(config=…)`); `None` for a Python world.
    #[getter]
    fn env_config(&self) -> Option<String> {
        self.env_config.clone()
    }

    /// The task names, in index order.
    #[getter]
    fn tasks(&self) -> Vec<String> {
        self.with(|a| a.agent().task_names())
    }

    /// Per task: name, goal coordinate names and indices, δ and hold steps.
    #[getter]
    fn task_specs<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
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

    /// The name of every observation coordinate.
    #[getter]
    fn coordinate_names(&self) -> Vec<String> {
        self.coordinates.clone()
    }

    /// The width of the actions.
    #[getter]
    fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The run's episode length T_T.
    #[getter]
    fn episode_len(&self) -> usize {
        self.episode_len
    }

    /// The checkpoint directory loaded.
    #[getter]
    fn checkpoint(&self) -> String {
        self.with(|a| a.checkpoint().map(|p| p.display().to_string()))
            .unwrap_or_default()
    }

    /// The env steps the agent was trained for.
    #[getter]
    fn env_steps(&self) -> u64 {
        self.with(|a| a.env_steps())
    }

    /// The seed of the evaluation and default episode streams (the run's, or `load`'s `seed`).
    #[getter]
    fn seed(&self) -> u64 {
        self.with(|a| a.seed())
    }

    /// The env seed of `cwyc.evaluate`'s episode `episode` of task `task` (an index).
    fn eval_seed(&self, task: usize, episode: u64) -> u64 {
        self.with(|a| a.episode_streams(task, episode).0)
    }

    /// Starts an episode of task `task` (an index) towards `goal`: its stream is evaluation
    /// episode `eval_episode`'s, else derived from `seed`, else the actor's next one.
    #[pyo3(signature = (task, goal, seed = None, eval_episode = None))]
    fn reset(
        &self,
        task: usize,
        goal: Vec<f32>,
        seed: Option<u64>,
        eval_episode: Option<u64>,
    ) -> PyResult<()> {
        self.with(|a| {
            let stream = match (eval_episode, seed) {
                (Some(e), _) => a.episode_streams(task, e).1,
                (None, Some(s)) => Rng::derive(s, &[tag("act")]),
                (None, None) => a.next_stream(),
            };
            a.reset(task, &goal, stream)
        })
        .map_err(experiment_err)
    }

    /// Ends the running episode.
    fn end_episode(&self) {
        self.with(|a| a.end_episode());
    }

    /// The action for `obs` (the state, `obs_dim` floats) in the running episode.
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: Vec<f32>,
        deterministic: bool,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let a = self
            .with(|a| a.act(&obs, deterministic))
            .map_err(experiment_err)?;
        Ok(PyArray1::from_vec(py, a))
    }

    /// The running episode as a dict (`task, chain, position, subtask, goal, final_goal,
    /// steps, solved_at, solved, done, truncated`; `goal` is `None` before the first action),
    /// or `None` without one.
    fn episode<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.with(|a| {
            let Some(e) = a.episode() else {
                return Ok(None);
            };
            let d = PyDict::new(py);
            d.set_item("task", e.task())?;
            d.set_item("chain", e.chain().to_vec())?;
            d.set_item("position", e.position())?;
            d.set_item("subtask", e.subtask())?;
            d.set_item("goal", e.goal().map(|g| PyArray1::from_slice(py, g)))?;
            d.set_item("final_goal", PyArray1::from_slice(py, e.final_goal()))?;
            d.set_item("steps", e.steps())?;
            d.set_item("solved_at", e.solved_at().to_vec())?;
            d.set_item("solved", e.solved())?;
            d.set_item("done", e.done())?;
            d.set_item("truncated", e.truncated())?;
            Ok(Some(d))
        })
    }

    /// Task `task`'s policy alone for each row of `obs` and `goal` (equal counts): its mode
    /// when `deterministic`, else samples from a stream derived from `seed`, or from the
    /// task's own stream (the next samples of it) without one.
    #[pyo3(signature = (task, obs, goal, deterministic, seed = None))]
    fn predict(
        &self,
        task: usize,
        obs: Vec<Vec<f32>>,
        goal: Vec<Vec<f32>>,
        deterministic: bool,
        seed: Option<u64>,
    ) -> PyResult<Vec<Vec<f32>>> {
        let actor = self.actor.lock().unwrap_or_else(|e| e.into_inner());
        let policy = actor.policy(task).map_err(experiment_err)?;
        let mut streams = self
            .predict_streams
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let mut own = seed.map(|s| Rng::derive(s, &[tag("predict")]));
        let rng = match own.as_mut() {
            Some(r) => r,
            None => &mut streams[task],
        };
        obs.iter()
            .zip(&goal)
            .map(|(o, g)| policy.predict(o, g, deterministic, rng))
            .collect::<Result<_, _>>()
            .map_err(experiment_err)
    }
}
