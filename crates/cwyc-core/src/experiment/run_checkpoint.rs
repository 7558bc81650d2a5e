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

/// The checkpoint directories of `run_dir`, oldest first: the `cycle-N` entries of
/// `checkpoints/` that are directories holding a `state.bin` file. Anything else of that name
/// (a file, an empty directory) is no checkpoint ([`strays`]): it is never loaded and never
/// counted when old checkpoints are pruned.
///
/// # Errors
/// [`Error::Io`] if the directory cannot be listed.
pub fn list(run_dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    Ok(scan(run_dir)?.0)
}

/// The `cycle-N` entries of `run_dir/checkpoints/` that are not checkpoints (not a directory,
/// or one without a `state.bin` file), oldest first, each with what it is.
///
/// # Errors
/// [`Error::Io`] if the directory cannot be listed.
pub fn strays(run_dir: &Path) -> Result<Vec<(u64, PathBuf, &'static str)>> {
    Ok(scan(run_dir)?.1)
}

/// A stray's warning ([`strays`]): `what` it is and that it is skipped.
pub(crate) fn stray_warning(path: &Path, what: &str) -> String {
    format!("{} is not a checkpoint ({what}); skipped", path.display())
}

/// [`Error::RunDir`] for a run without a checkpoint: `reason`, followed by the strays that
/// are no checkpoints, if any ([`strays`]).
pub(crate) fn no_checkpoint(run_dir: &Path, reason: &str) -> Error {
    let strays: Vec<String> = strays(run_dir)
        .unwrap_or_default()
        .iter()
        .map(|(_, p, what)| format!("{} is not a checkpoint ({what})", p.display()))
        .collect();
    Error::RunDir {
        path: run_dir.to_path_buf(),
        reason: if strays.is_empty() {
            reason.to_string()
        } else {
            format!("{reason}: {}", strays.join(", "))
        },
    }
}

type Scan = (Vec<(u64, PathBuf)>, Vec<(u64, PathBuf, &'static str)>);

/// [`list`] and [`strays`] in one listing.
fn scan(run_dir: &Path) -> Result<Scan> {
    let dir = run_dir.join("checkpoints");
    if !dir.is_dir() {
        return Ok((Vec::new(), Vec::new()));
    }
    let (mut real, mut stray) = (Vec::new(), Vec::new());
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
        let path = entry.path();
        if !path.is_dir() {
            stray.push((n, path, "not a directory"));
        } else if !path.join("state.bin").is_file() {
            stray.push((n, path, "a directory without state.bin"));
        } else {
            real.push((n, path));
        }
    }
    real.sort();
    stray.sort();
    Ok((real, stray))
}

/// The newest checkpoint of `run_dir`, if any.
///
/// # Errors
/// As [`list`].
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    Ok(list(run_dir)?.pop().map(|(_, p)| p))
}

/// The newest usable checkpoint of a run, loaded ([`load_newest`]).
pub struct Usable {
    /// The checkpoint directory.
    pub dir: PathBuf,
    /// The agent restored from it.
    pub agent: Agent,
    /// Its counters.
    pub progress: Progress,
    /// The newer entries skipped, each naming itself and why (a stray that is no checkpoint,
    /// a corrupt checkpoint, one of another config), and the one used instead.
    pub warnings: Vec<String>,
}

/// Loads the newest checkpoint of `run_dir` that can be used for `config`, skipping newer
/// ones that cannot (corrupt, foreign, or no checkpoint at all: [`strays`]), each with a
/// warning naming it and the one used instead. `Ok(None)` if the run has no checkpoint.
///
/// # Errors
/// The newest checkpoint's error when it is the only one; [`Error::RunDir`] listing every
/// checkpoint and why when none is usable; [`Error::Io`] if the directory cannot be listed.
pub fn load_newest<W: World>(
    run_dir: &Path,
    config: &ExperimentConfig<W>,
    install: world::Install<'_>,
) -> Result<Option<Usable>> {
    let (checkpoints, strays) = scan(run_dir)?;
    let mut failures: Vec<(PathBuf, Error)> = Vec::new();
    for (n, dir) in checkpoints.iter().rev() {
        match load_with(dir, config, install) {
            Ok((agent, progress)) => {
                let mut warnings: Vec<String> = strays
                    .iter()
                    .filter(|(s, ..)| s > n)
                    .map(|(_, p, what)| stray_warning(p, what))
                    .collect();
                for (bad, e) in &failures {
                    warnings.push(format!(
                        "checkpoint {} cannot be used ({e}); using the older {}",
                        bad.display(),
                        dir.display()
                    ));
                }
                return Ok(Some(Usable {
                    dir: dir.clone(),
                    agent,
                    progress,
                    warnings,
                }));
            }
            Err(e) => failures.push((dir.clone(), e)),
        }
    }
    let mut failures = failures.into_iter();
    let Some((_, newest)) = failures.next() else {
        return Ok(None);
    };
    let older: Vec<String> = failures
        .map(|(p, e)| format!("{}: {e}", p.display()))
        .collect();
    if older.is_empty() {
        return Err(newest);
    }
    Err(Error::RunDir {
        path: run_dir.to_path_buf(),
        reason: format!(
            "no usable checkpoint: {newest}; the older ones: {}",
            older.join("; ")
        ),
    })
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
    if dst.symlink_metadata().is_ok() {
        discard(&root, &dst)?;
    }
    fs::rename(&tmp, &dst).map_err(Error::io(&dst))?;
    sync_dir(&root);
    // Only checkpoints count towards `keep`; a stray older than the oldest one kept goes
    // with the checkpoints pruned (one newer stays until a checkpoint of its cycle replaces
    // it, and is skipped with a warning until then).
    let (all, strays) = scan(run_dir)?;
    let pruned = all.len().saturating_sub(keep.max(1));
    let oldest_kept = all.get(pruned).map_or(u64::MAX, |(n, _)| *n);
    for (_, old) in all.iter().take(pruned) {
        discard(&root, old)?;
    }
    for (n, old, _) in &strays {
        if *n < oldest_kept {
            discard(&root, old)?;
        }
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
    if gone.symlink_metadata().is_ok() {
        remove(&gone)?;
    }
    fs::rename(dir, &gone).map_err(Error::io(dir))?;
    sync_dir(root);
    remove(&gone)
}

/// Removes `path`, a directory with its contents or anything else (a stray file or link).
fn remove(path: &Path) -> Result<()> {
    let is_dir = path.symlink_metadata().is_ok_and(|m| m.is_dir());
    if is_dir {
        fs::remove_dir_all(path).map_err(Error::io(path))
    } else {
        fs::remove_file(path).map_err(Error::io(path))
    }
}

/// Deletes what an interrupted [`save`] left: `.tmp-*` (an unfinished checkpoint) and `.old-*`
/// (a discarded one).
fn remove_leftovers(root: &Path) -> Result<()> {
    for entry in fs::read_dir(root).map_err(Error::io(root))? {
        let entry = entry.map_err(Error::io(root))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(".tmp-") || name.starts_with(".old-") {
            remove(&entry.path())?;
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
