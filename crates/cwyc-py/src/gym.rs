//! CWYC on a Python environment: a Gymnasium environment behind core's `Environment` trait,
//! trained by the same cycle as the arena (`cwyc_core::Agent::cycle`).
//!
//! The Gymnasium API (spaces, action scaling, `terminated`/`truncated`, goals) is handled by
//! the Python adapter `cwyc.training._GymAdapter`; this side calls its `reset(seed) -> (obs,
//! goals)` and `step(action) -> obs` with the GIL taken per call, and runs everything else with
//! the GIL released.

use std::cell::RefCell;

use pyo3::prelude::*;

use cwyc_core::env::{EnvSpec, Environment};
use cwyc_core::{Agent, GoalSpace, TaskSpec};

use crate::training::layers;
use crate::{ConfigError, CwycError, TrainingError};

/// A Python exception raised by the environment, carried through the agent unchanged.
#[derive(Debug)]
struct PythonError(PyErr);

impl std::fmt::Display for PythonError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "the Python environment raised {}", self.0)
    }
}

impl std::error::Error for PythonError {}

/// One Python environment (through its adapter).
struct PyEnv {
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
    fn check(&self, what: &str, got: usize, expected: usize) -> cwyc_core::Result<()> {
        if got == expected {
            Ok(())
        } else {
            Err(cwyc_core::Error::Dimension {
                what: format!("{what} from the Python environment"),
                expected,
                got,
            })
        }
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
        self.check("observation", obs.len(), self.spec.obs_dim())?;
        self.check("goals", goals.len(), self.goals.len())?;
        self.obs = obs;
        self.goals = goals;
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f32]) -> cwyc_core::Result<&[f32]> {
        self.check("action", action.len(), self.spec.action_dim)?;
        let obs: Vec<f32> = Python::attach(|py| {
            self.adapter
                .call_method1(py, "step", (action.to_vec(),))?
                .extract(py)
        })
        .map_err(wrap)?;
        self.check("observation", obs.len(), self.spec.obs_dim())?;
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

/// A task as the Python side describes it: name, goal coordinates (names), δ, hold steps.
type TaskArg = (String, Vec<String>, f32, u32);

/// Trains the CWYC agent on Python environments (`make_adapter()` is called once per rollout
/// of a cycle, for an adapter of its own) and returns the JSON of `{cycles, env_steps, competence, overall, curve, planner}`.
#[pyfunction]
#[pyo3(signature = (
    make_adapter, coordinates, bounds, tasks, action_dim, episode_len, seed, steps,
    preset = None, sets = Vec::new(), threads = 1, callback = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_env(
    py: Python<'_>,
    make_adapter: Py<PyAny>,
    coordinates: Vec<String>,
    bounds: Vec<(f32, f32)>,
    tasks: Vec<TaskArg>,
    action_dim: usize,
    episode_len: usize,
    seed: u64,
    steps: u64,
    preset: Option<String>,
    sets: Vec<String>,
    threads: usize,
    callback: Option<Py<PyAny>>,
) -> PyResult<String> {
    if let Some(bad) = sets.iter().find(|s| !s.trim_start().starts_with("agent.")) {
        return Err(ConfigError::new_err(format!(
            "overrides: only agent.* keys apply to your own environment, got `{bad}`"
        )));
    }
    let config = layers(preset, None, None, sets, None)?
        .resolve()
        .map_err(crate::training::experiment_err)?;
    let mut specs = Vec::with_capacity(tasks.len());
    for (name, goal, delta, hold_steps) in &tasks {
        let names: Vec<&str> = goal.iter().map(String::as_str).collect();
        let goal_space = GoalSpace::resolve(&names, &coordinates).map_err(core_err)?;
        specs.push(TaskSpec {
            name: name.clone(),
            goal_space,
            delta: *delta,
            hold_steps: *hold_steps,
        });
    }
    let spec = EnvSpec {
        coordinates,
        bounds: bounds.iter().map(|&(lo, hi)| [lo, hi]).collect(),
        tasks: specs,
        action_dim,
        episode_len,
        step_seconds: 1.0,
    };
    let mut agent = Agent::new(&config.agent, &spec, seed).map_err(core_err)?;
    let adapters = (0..config.agent.rollouts)
        .map(|_| make_adapter.call0(py))
        .collect::<PyResult<Vec<_>>>()?;
    let mut offsets = Vec::with_capacity(spec.tasks.len());
    let mut width = 0;
    for t in &spec.tasks {
        offsets.push(width);
        width += t.goal_space.dim();
    }
    let mut envs: Vec<PyEnv> = adapters
        .into_iter()
        .map(|adapter| PyEnv {
            adapter,
            spec: spec.clone(),
            obs: vec![0.0; spec.obs_dim()],
            goals: vec![0.0; width],
            offsets: offsets.clone(),
        })
        .collect();
    let threads = threads.max(1);
    let (result, pending) = py.detach(|| {
        // The first exception of a signal handler or of the callback; it stops training.
        let pending: RefCell<Option<PyErr>> = RefCell::new(None);
        let result = run(
            &mut agent,
            &mut envs,
            steps,
            threads,
            callback.as_ref(),
            &pending,
        );
        (result, pending.into_inner())
    });
    if let Some(e) = pending {
        return Err(e);
    }
    match result {
        Ok(v) => Ok(v.to_string()),
        Err(e) => Err(core_err(e)),
    }
}

/// The cycles of [`train_env`] until `steps` env steps (or a pending Python exception).
fn run(
    agent: &mut Agent,
    envs: &mut [PyEnv],
    steps: u64,
    threads: usize,
    callback: Option<&Py<PyAny>>,
    pending: &RefCell<Option<PyErr>>,
) -> Result<serde_json::Value, cwyc_core::Error> {
    let names = agent.task_names();
    let (mut cycle, mut env_steps) = (0u64, 0u64);
    let mut curve = Vec::new();
    while env_steps < steps {
        if let Err(e) = Python::attach(|py| py.check_signals()) {
            *pending.borrow_mut() = Some(e);
            break;
        }
        env_steps += agent.cycle(envs, cycle, None, threads)?.steps();
        cycle += 1;
        let sr = agent.history.competences();
        let status = serde_json::json!({
            "cycle": cycle,
            "env_steps": env_steps,
            "competence": names.iter().cloned().zip(sr.iter().map(|&x| x.into())).collect::<serde_json::Map<_, _>>(),
            "overall": sr.iter().sum::<f64>() / sr.len() as f64,
        });
        if let Some(cb) = callback {
            let text = status.to_string();
            if let Err(e) = Python::attach(|py| cb.call1(py, (text,)).map(drop)) {
                *pending.borrow_mut() = Some(e);
                break;
            }
        }
        curve.push(status);
    }
    let last = curve
        .last()
        .cloned()
        .unwrap_or_else(|| serde_json::json!({}));
    Ok(serde_json::json!({
        "cycles": cycle,
        "env_steps": env_steps,
        "competence": last.get("competence").cloned().unwrap_or_default(),
        "overall": last.get("overall").cloned().unwrap_or_default(),
        "curve": curve,
        "planner": agent.planner.state()?,
    }))
}

/// A core error as a Python exception; an exception of the environment is raised as itself.
fn core_err(e: cwyc_core::Error) -> PyErr {
    match e {
        cwyc_core::Error::Environment(source) => match source.downcast::<PythonError>() {
            Ok(p) => p.0,
            Err(other) => CwycError::new_err(other.to_string()),
        },
        e @ (cwyc_core::Error::Config { .. } | cwyc_core::Error::UnknownName { .. }) => {
            ConfigError::new_err(e.to_string())
        }
        e => TrainingError::new_err(e.to_string()),
    }
}
