//! Checkpoints of a training run: everything needed to continue exactly.
//!
//! A checkpoint is a directory `checkpoints/cycle-NNNNNNNN/` holding
//! - `state.bin`: a `crate::storage` container (magic `CWYC-RUN`, format version, payload
//!   length, CRC-32) holding the MessagePack encoding of [`RunState`]: the counters, the agent's component states (history,
//!   selector, planner, G with its buffers, forward model with its replay) and the learning
//!   stream;
//! - `learner-<i>.bin`: each task's SAC learner with its Adam moments, replay buffer and stream
//!   (`crate::sac::checkpoint`, the same container with its own magic and version);
//! - `graph.dot` and `graph.json`: the task graph B at that point (for people, not for resume).
//!
//! Atomicity: the directory is written as `.tmp-cycle-NNNNNNNN`, every file is synced, and the
//! directory is renamed into place; an old checkpoint is pruned by renaming it to
//! `.old-cycle-NNNNNNNN` before deleting it. So a `cycle-*` directory either is complete or does
//! not exist; a crash leaves at worst a `.tmp-*` or `.old-*` directory, which is ignored and
//! removed by the next checkpoint, and a failed write removes its `.tmp-*` at once. Rollout
//! arenas need no state: each episode is rebuilt from its seed.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::experiment::failure::{Error, Result};
use crate::experiment::settings::ExperimentConfig;
use crate::experiment::world::{self, World};
use crate::{Agent, AgentState};

const MAGIC: &[u8; 8] = b"CWYC-RUN";
/// Version of `state.bin`; bump on any change of [`RunState`] or the component states.
/// 2: the selector's and the planner's states are their learned values only
/// ([`crate::TaskSelector::state`], [`crate::TaskPlanner::state`]), no longer their
/// settings.
/// 3: the goal proposal's and the forward model's states are their learned values only
/// ([`crate::GoalProposer::state`], [`crate::forward_model::ForwardModelState`]), no
/// longer their settings, widths and goal spaces.
/// 4: the learned planner's state holds its failed retests per edge (`retest_growth`).
/// (The `config` string gained a `world` key with the generic driver; that is no format
/// change: a config without it reads as an arena's.)
pub const FORMAT_VERSION: u32 = 4;

/// Counters of a run (part of every checkpoint).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Completed cycles.
    pub cycle: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Wall-clock seconds over all sessions.
    pub wall_time_s: f64,
    /// Best success rate seen per task.
    pub best: Vec<f64>,
    /// Best overall competence seen.
    pub best_overall: f64,
    /// Messages in `log.mcap` at this point.
    pub log_messages: u64,
}

/// Everything in `state.bin`.
#[derive(Serialize, Deserialize)]
pub struct RunState {
    /// The run's config as TOML (checked against the run directory's `config.toml`).
    pub config: String,
    /// Counters.
    pub progress: Progress,
    /// The agent's components.
    pub agent: AgentState,
}

/// The checkpoint directories of `run_dir`, oldest first.
///
/// # Errors
/// [`Error::Io`] if the directory cannot be listed.
pub fn list(run_dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let dir = run_dir.join("checkpoints");
    if !dir.exists() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for entry in fs::read_dir(&dir).map_err(Error::io(&dir))? {
        let entry = entry.map_err(Error::io(&dir))?;
        let name = entry.file_name();
        let Some(n) = name
            .to_str()
            .and_then(|s| s.strip_prefix("cycle-"))
            .and_then(|s| s.parse::<u64>().ok())
        else {
            continue;
        };
        out.push((n, entry.path()));
    }
    out.sort();
    Ok(out)
}

/// The newest checkpoint of `run_dir`, if any.
///
/// # Errors
/// As [`list`].
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    Ok(list(run_dir)?.pop().map(|(_, p)| p))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::storage::write_synced(path, bytes).map_err(Error::from_storage)
}

/// Writes a checkpoint of `agent` and `progress` into `run_dir/checkpoints/`, then deletes all
/// but the newest `keep`. Returns the new directory.
///
/// # Errors
/// [`Error::Io`], [`Error::Core`] if something cannot be written or read.
pub fn save<W: World>(
    run_dir: &Path,
    config: &ExperimentConfig<W>,
    agent: &Agent,
    progress: &Progress,
    keep: usize,
) -> Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    fs::create_dir_all(&root).map_err(Error::io(&root))?;
    remove_leftovers(&root)?;
    let name = format!("cycle-{:08}", progress.cycle);
    let tmp = root.join(format!(".tmp-{name}"));
    let dst = root.join(&name);
    if let Err(e) = write_dir(&tmp, config, agent, progress) {
        // A failed write (a full disk) leaves no partial checkpoint behind.
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if dst.exists() {
        discard(&root, &dst)?;
    }
    fs::rename(&tmp, &dst).map_err(Error::io(&dst))?;
    sync_dir(&root);
    let all = list(run_dir)?;
    for (_, old) in all.iter().take(all.len().saturating_sub(keep.max(1))) {
        discard(&root, old)?;
    }
    Ok(dst)
}

fn write_dir<W: World>(
    tmp: &Path,
    config: &ExperimentConfig<W>,
    agent: &Agent,
    progress: &Progress,
) -> Result<()> {
    fs::create_dir_all(tmp).map_err(Error::io(tmp))?;
    let state = RunState {
        config: config.to_toml_string()?,
        progress: progress.clone(),
        agent: agent.state()?,
    };
    let payload = rmp_serde::to_vec_named(&state)
        .map_err(|e| Error::config("checkpoint", format!("cannot encode the state: {e}")))?;
    let bytes = crate::storage::seal(MAGIC, FORMAT_VERSION, &payload);
    write_synced(&tmp.join("state.bin"), &bytes)?;
    for (i, l) in agent.learners.iter().enumerate() {
        l.save(tmp.join(format!("learner-{i}.bin")))?;
    }
    let graph = crate::experiment::task_graph::Graph::of(agent);
    write_synced(&tmp.join("graph.dot"), graph.to_dot().as_bytes())?;
    write_synced(&tmp.join("graph.json"), graph.to_json().as_bytes())
}

fn sync_dir(dir: &Path) {
    crate::storage::sync_dir(dir);
}

/// Removes checkpoint directory `dir` so that it is never seen half-deleted: it is first
/// renamed out of the `cycle-*` namespace (atomic), then deleted.
fn discard(root: &Path, dir: &Path) -> Result<()> {
    let name = dir
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let gone = root.join(format!(".old-{name}"));
    if gone.exists() {
        fs::remove_dir_all(&gone).map_err(Error::io(&gone))?;
    }
    fs::rename(dir, &gone).map_err(Error::io(dir))?;
    sync_dir(root);
    fs::remove_dir_all(&gone).map_err(Error::io(&gone))
}

/// Deletes what an interrupted [`save`] left: `.tmp-*` (an unfinished checkpoint) and `.old-*`
/// (a discarded one).
fn remove_leftovers(root: &Path) -> Result<()> {
    for entry in fs::read_dir(root).map_err(Error::io(root))? {
        let entry = entry.map_err(Error::io(root))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(".tmp-") || name.starts_with(".old-") {
            let p = entry.path();
            fs::remove_dir_all(&p).map_err(Error::io(&p))?;
        }
    }
    Ok(())
}

/// Reads `state.bin` of checkpoint directory `dir`.
///
/// # Errors
/// [`Error::Checkpoint`] naming the file for a missing, truncated, corrupt or foreign file or
/// another format version.
pub fn read_state(dir: &Path) -> Result<RunState> {
    let path = dir.join("state.bin");
    let bad = |reason: String| Error::Checkpoint {
        path: path.clone(),
        reason,
    };
    let bytes = fs::read(&path).map_err(|e| bad(format!("cannot read: {e}")))?;
    let payload =
        crate::storage::open(&bytes, MAGIC, FORMAT_VERSION, "cwyc run checkpoint").map_err(bad)?;
    rmp_serde::from_slice(payload).map_err(|e| bad(format!("cannot decode: {e}")))
}

/// Loads checkpoint directory `dir` for `config`.
///
/// # Errors
/// As [`read_state`]; [`Error::Checkpoint`] if the checkpoint belongs to another config or a
/// learner file is bad; the components' state checks.
pub fn load<W: World>(dir: &Path, config: &ExperimentConfig<W>) -> Result<(Agent, Progress)> {
    load_with(dir, config, &world::no_install)
}

/// [`load`] into an agent with `install`'s components ([`world::Install`]): the agent is
/// built for `config`, `install` runs, then every learner restores its file
/// ([`crate::TaskLearner::restore`]) and the components the checkpoint's state.
///
/// # Errors
/// As [`load`]; [`Error::Config`] (key `checkpoint`) if the checkpoint was written by other
/// implementations than those installed.
pub fn load_with<W: World>(
    dir: &Path,
    config: &ExperimentConfig<W>,
    install: world::Install<'_>,
) -> Result<(Agent, Progress)> {
    let state = read_state(dir)?;
    let saved = ExperimentConfig::<W>::from_toml_str(&state.config, "checkpoint config")?;
    if !saved.same_run_as(config) {
        return Err(Error::Checkpoint {
            path: dir.to_path_buf(),
            reason: "written by a run with another config".into(),
        });
    }
    let mut agent = world::build_with(config, install)?;
    let k = agent.tasks().len();
    for (i, learner) in agent.learners.iter_mut().enumerate() {
        let path = dir.join(format!("learner-{i}.bin"));
        learner.restore(&path).map_err(|e| Error::Checkpoint {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    }
    agent.restore(state.agent).map_err(|e| match e {
        crate::Error::State { component, reason } if component == "agent" => {
            Error::config("checkpoint", reason)
        }
        e => e.into(),
    })?;
    if state.progress.best.len() != k {
        return Err(Error::Checkpoint {
            path: dir.to_path_buf(),
            reason: format!(
                "{} best competences for {k} tasks",
                state.progress.best.len()
            ),
        });
    }
    Ok((agent, state.progress))
}
