//! CWYC on a Python environment: a Gymnasium environment as a world of core's experiment
//! driver ([`cwyc_core::experiment::World`]), so it trains with the same run directory, lock,
//! log, checkpoints, exact resume, `summary.json` and evaluation as the arena.
//!
//! The world's description ([`PythonWorld`], the `env` table of the run's `config.toml`) is
//! what the Python side read from the environment's spaces (coordinates and their ranges, the
//! tasks, the action width, `T_T`) and, where it has one, the importable factory
//! (`module:callable`) the environment is re-made from on resume. The description cannot make
//! environments by itself: the Python side installs an adapter factory
//! (`cwyc.training._GymAdapter` over the user's environment), which [`PyEnv`] calls with the
//! GIL taken per call (`reset(seed) -> (obs, goals)`, `step(action) -> obs`); everything else
//! runs with the GIL released.

use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use serde::{Deserialize, Serialize};

use cwyc_core::env::{EnvSpec, Environment};
use cwyc_core::experiment::{self, ConfigLayers, ExperimentConfig, Resume, World, eval};
use cwyc_core::{GoalSpace, TaskSpec};

use crate::training::{Session, check_config_sizes, experiment_err, run_session};
use crate::{ConfigError, CwycError};

/// A Python exception raised by the environment, carried through the agent unchanged.
#[derive(Debug)]
pub(crate) struct PythonError(pub(crate) PyErr);

impl std::fmt::Display for PythonError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "the Python environment raised {}", self.0)
    }
}

impl std::error::Error for PythonError {}

/// One task of a Python world: its name, goal coordinates (by name), δ and hold steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PythonTask {
    /// The task's name.
    pub name: String,
    /// The coordinates of its goal space.
    pub goal: Vec<String>,
    /// Precision δ (Eq. S2).
    pub delta: f32,
    /// Steps within δ that success needs.
    pub hold_steps: u32,
}

/// A Python (Gymnasium) world as the driver sees it: the layout read from the environment's
/// spaces and its factory. Equal descriptions are the same world; the installed adapter
/// factory is not part of the description.
#[derive(Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PythonWorld {
    /// `module:callable` that makes the environment (a class or a function of no arguments),
    /// when the environment came from an importable one; the run is re-made from it on resume.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub factory: Option<String>,
    /// A name per observation coordinate.
    pub coordinates: Vec<String>,
    /// The observation space's ranges (`±inf` where unbounded).
    pub bounds: Vec<[f32; 2]>,
    /// The tasks.
    pub tasks: Vec<PythonTask>,
    /// Width of the action vector.
    pub action_dim: usize,
    /// `T_T`.
    pub episode_len: usize,
    /// The adapter factory the Python side installed (`None` in a description read from
    /// disk until it is installed).
    #[serde(skip)]
    pub make_adapter: Option<Arc<Py<PyAny>>>,
}

impl std::fmt::Debug for PythonWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PythonWorld")
            .field("factory", &self.factory)
            .field("coordinates", &self.coordinates)
            .field("tasks", &self.tasks)
            .field("action_dim", &self.action_dim)
            .field("episode_len", &self.episode_len)
            .field("installed", &self.make_adapter.is_some())
            .finish()
    }
}

impl PartialEq for PythonWorld {
    fn eq(&self, o: &Self) -> bool {
        // Bounds compare bit for bit, so that equal infinities are equal and a NaN is not
        // silently equal to anything.
        let bits = |b: &[[f32; 2]]| -> Vec<[u32; 2]> {
            b.iter()
                .map(|[lo, hi]| [lo.to_bits(), hi.to_bits()])
                .collect()
        };
        self.factory == o.factory
            && self.coordinates == o.coordinates
            && bits(&self.bounds) == bits(&o.bounds)
            && self.tasks == o.tasks
            && self.action_dim == o.action_dim
            && self.episode_len == o.episode_len
    }
}

/// The name of every Python world's preset (it has no others: the description comes from
/// the environment).
const PRESET: &str = "python";

impl PythonWorld {
    fn env_spec(&self) -> experiment::Result<EnvSpec> {
        let mut specs = Vec::with_capacity(self.tasks.len());
        for t in &self.tasks {
            let names: Vec<&str> = t.goal.iter().map(String::as_str).collect();
            specs.push(TaskSpec {
                name: t.name.clone(),
                goal_space: GoalSpace::resolve(&names, &self.coordinates)?,
                delta: t.delta,
                hold_steps: t.hold_steps,
            });
        }
        let spec = EnvSpec {
            coordinates: self.coordinates.clone(),
            bounds: self.bounds.clone(),
            tasks: specs,
            action_dim: self.action_dim,
            episode_len: self.episode_len,
            step_seconds: 1.0,
        };
        spec.validate()?;
        Ok(spec)
    }
}

impl World for PythonWorld {
    type Env = PyEnv;
    type Frame = ();

    const KIND: &'static str = "python";
    const FRAME_TOPIC: Option<(&'static str, &'static str)> = None;

    fn default_preset() -> &'static str {
        PRESET
    }

    fn preset(_name: &str) -> Option<Self> {
        None
    }

    fn preset_names() -> Vec<String> {
        vec![PRESET.into()]
    }

    fn validate(&self) -> experiment::Result<()> {
        let max = experiment::settings::limits::EPISODE_LEN;
        if self.episode_len > max {
            return Err(experiment::Error::config(
                "env.episode_len",
                format!("must be at most {max}, got {}", self.episode_len),
            ));
        }
        self.env_spec().map(drop)
    }

    fn spec(&self) -> experiment::Result<EnvSpec> {
        self.env_spec()
    }

    fn make(&self) -> experiment::Result<PyEnv> {
        let Some(make) = &self.make_adapter else {
            return Err(experiment::Error::config(
                "env",
                format!(
                    "the Python environment is not loaded ({}); train or evaluate the run \
                     from Python with env= given",
                    match &self.factory {
                        Some(f) => format!("its factory `{f}` was not imported"),
                        None => "it was given as an instance, not as an importable factory".into(),
                    }
                ),
            ));
        };
        let spec = self.env_spec()?;
        let adapter = Python::attach(|py| make.call0(py))
            .map_err(|e| cwyc_core::Error::environment(PythonError(e)))?;
        let mut offsets = Vec::with_capacity(spec.tasks.len());
        let mut width = 0;
        for t in &spec.tasks {
            offsets.push(width);
            width += t.goal_space.dim();
        }
        Ok(PyEnv {
            adapter,
            obs: vec![0.0; spec.obs_dim()],
            goals: vec![0.0; width],
            offsets,
            spec,
        })
    }
}

/// One Python environment (through its adapter).
pub(crate) struct PyEnv {
    adapter: Py<PyAny>,
    spec: EnvSpec,
    obs: Vec<f32>,
    goals: Vec<f32>,
    /// Where each task's goal starts in `goals`.
    offsets: Vec<usize>,
}

fn wrap(e: PyErr) -> cwyc_core::Error {
    cwyc_core::Error::environment(PythonError(e))
}

impl PyEnv {
    fn check(&self, what: &str, got: &[f32], expected: usize) -> cwyc_core::Result<()> {
        if got.len() != expected {
            return Err(cwyc_core::Error::Dimension {
                what: format!("{what} from the Python environment"),
                expected,
                got: got.len(),
            });
        }
        if got.iter().any(|x| !x.is_finite()) {
            return Err(cwyc_core::Error::NonFinite {
                what: format!("{what} from the Python environment"),
            });
        }
        Ok(())
    }
}

impl Environment for PyEnv {
    type Frame = ();

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> cwyc_core::Result<&[f32]> {
        let (obs, goals): (Vec<f32>, Vec<f32>) =
            Python::attach(|py| self.adapter.call_method1(py, "reset", (seed,))?.extract(py))
                .map_err(wrap)?;
        self.check("observation", &obs, self.spec.obs_dim())?;
        self.check("goals", &goals, self.goals.len())?;
        self.obs = obs;
        self.goals = goals;
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f32]) -> cwyc_core::Result<&[f32]> {
        if action.len() != self.spec.action_dim {
            return Err(cwyc_core::Error::Dimension {
                what: "action".into(),
                expected: self.spec.action_dim,
                got: action.len(),
            });
        }
        let obs: Vec<f32> = Python::attach(|py| {
            self.adapter
                .call_method1(py, "step", (action.to_vec(),))?
                .extract(py)
        })
        .map_err(wrap)?;
        self.check("observation", &obs, self.spec.obs_dim())?;
        self.obs = obs;
        Ok(&self.obs)
    }

    fn goal(&self, task: usize) -> &[f32] {
        let end = self
            .offsets
            .get(task + 1)
            .copied()
            .unwrap_or(self.goals.len());
        &self.goals[self.offsets[task]..end]
    }

    fn frame(&self, _log_time_ns: u64) {}
}

fn parse_world(description: &str, make_adapter: Py<PyAny>) -> PyResult<PythonWorld> {
    let mut world: PythonWorld =
        serde_json::from_str(description).map_err(|e| ConfigError::new_err(format!("env: {e}")))?;
    world.make_adapter = Some(Arc::new(make_adapter));
    Ok(world)
}

/// The config layers of a Python world's call: the agent preset, `sets` (`agent.*`, `seed`,
/// `steps`, `run.*`; the world's description comes from the environment, not from keys) and,
/// when resuming a run directory with a `config.toml` and no preset, that run's own settings
/// without its `env` table, so that a changed environment is refused as another run's.
fn world_layers(
    preset: Option<String>,
    sets: Vec<String>,
    resume_dir: Option<&std::path::Path>,
) -> PyResult<ConfigLayers> {
    if let Some(bad) = sets.iter().find(|s| {
        let key = s.trim_start();
        key.starts_with("env.") || key.starts_with("env=") || key.starts_with("env_preset")
    }) {
        return Err(ConfigError::new_err(format!(
            "overrides: the description of your own environment comes from the environment \
             itself, not from `env.*` keys, got `{bad}`"
        )));
    }
    let mut file = None;
    if let Some(dir) = resume_dir
        && preset.is_none()
    {
        let path = dir.join("config.toml");
        if path.is_file() {
            let text = std::fs::read_to_string(&path)
                .map_err(|e| CwycError::new_err(format!("{}: {e}", path.display())))?;
            let mut table: toml::Table = text
                .parse()
                .map_err(|e| ConfigError::new_err(format!("{}: {e}", path.display())))?;
            table.remove("env");
            file = Some((path.display().to_string(), table.to_string()));
        }
    }
    Ok(ConfigLayers {
        preset,
        env_preset: None,
        file,
        sets,
    })
}

/// Trains the CWYC agent on a Python world through core's driver, in `run_dir`: the world's
/// description is the JSON of [`PythonWorld`] and `make_adapter()` makes one adapter per
/// environment the driver asks for. Returns the run directory and the summary's JSON.
#[pyfunction]
#[pyo3(signature = (
    make_adapter, description, preset = None, sets = Vec::new(), run_dir = None,
    resume = "never", threads = 1, progress = false, max_cycles = None, callback = None,
    report_every = 1
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_world(
    py: Python<'_>,
    make_adapter: Py<PyAny>,
    description: &str,
    preset: Option<String>,
    sets: Vec<String>,
    run_dir: Option<PathBuf>,
    resume: &str,
    threads: usize,
    progress: bool,
    max_cycles: Option<u64>,
    callback: Option<Py<PyAny>>,
    report_every: u64,
) -> PyResult<(String, String)> {
    let resume = crate::training::resume_named(resume)?;
    if report_every == 0 {
        return Err(ConfigError::new_err(
            "report_every must be an integer >= 1, got 0",
        ));
    }
    let world = parse_world(description, make_adapter)?;
    let resume_dir = match (&resume, &run_dir) {
        (Resume::Never, _) => None,
        (_, dir) => dir.as_deref(),
    };
    let adapter = world.make_adapter.clone();
    let mut cfg = world_layers(preset, sets, resume_dir)?
        .resolve_on(PRESET, world)
        .map_err(experiment_err)?;
    // Layering goes through the description's data, which does not hold the adapter factory.
    cfg.env.make_adapter = adapter;
    check_config_sizes(&cfg, cfg.env.episode_len)?;
    let run_dir = run_dir.unwrap_or_else(|| crate::training::default_run_dir(&cfg));
    run_session(
        py,
        &cfg,
        Session {
            run_dir,
            resume,
            threads: threads.max(1),
            progress,
            max_cycles,
            callback,
            report_every,
        },
    )
}

/// `(world kind, the env table as JSON)` of a run directory's `config.toml`: the Python side
/// re-makes a Python world's environment from it (its factory and layout).
#[pyfunction]
pub(crate) fn run_world(run_dir: PathBuf) -> PyResult<(String, String)> {
    let kind = experiment::run_world_kind(&run_dir).map_err(experiment_err)?;
    let path = run_dir.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| CwycError::new_err(format!("{}: {e}", path.display())))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e| ConfigError::new_err(format!("{}: {e}", path.display())))?;
    let env = table
        .get("env")
        .cloned()
        .unwrap_or(toml::Value::Table(Default::default()));
    let json = serde_json::to_string(&env).map_err(|e| CwycError::new_err(e.to_string()))?;
    Ok((kind, json))
}

/// `cwyc.evaluate` on a Python world's run: the newest checkpoint (or `checkpoint`) with the
/// environment re-made by `make_adapter`, from start states of the run's seed (or `seed`), as
/// the JSON of `cwyc_core::experiment::eval::EvalReport`.
#[pyfunction]
#[pyo3(signature = (run_dir, make_adapter, episodes = 20, stochastic = false, threads = 1, checkpoint = None, seed = None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate_world(
    py: Python<'_>,
    run_dir: PathBuf,
    make_adapter: Py<PyAny>,
    episodes: usize,
    stochastic: bool,
    threads: usize,
    checkpoint: Option<PathBuf>,
    seed: Option<u64>,
) -> PyResult<String> {
    let adapter = Arc::new(make_adapter);
    py.detach(|| {
        let mut loaded = crate::training::load_for_eval(
            &run_dir,
            checkpoint.as_deref(),
            |mut c: ExperimentConfig<PythonWorld>| {
                c.env.make_adapter = Some(adapter);
                Ok(c)
            },
        )
        .map_err(experiment_err)?;
        if let Some(seed) = seed {
            loaded.config.seed = seed;
        }
        let opts = eval::EvalOptions {
            episodes,
            deterministic: !stochastic,
            threads: threads.max(1),
            policy: experiment::PolicyKind::Learned,
        };
        let report = eval::evaluate(&loaded, &opts).map_err(experiment_err)?;
        let json = serde_json::to_string(&report).expect("invariant: the report serialises");
        Ok((json, loaded.warnings))
    })
    .and_then(|(json, warnings)| crate::training::warn_all(py, &warnings).map(|()| json))
}
