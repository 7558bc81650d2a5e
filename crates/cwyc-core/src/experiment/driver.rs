//! The training driver: run directory, cycles, logging, checkpoints, resume, progress, on any
//! [`World`] (one loop, the world a parameter: the arena, a point-mass world, a Python
//! Gymnasium environment all train through [`train_with`]).
//!
//! A run directory holds `config.toml` (the fully resolved config), `log.mcap`
//! ([`crate::experiment::run_log`]), `checkpoints/` ([`crate::experiment::run_checkpoint`]) and, when the run stops,
//! `summary.json` ([`Summary`]). Resuming loads the newest checkpoint and rewrites the log to
//! the messages written up to it, so an interrupted and resumed run produces the same log
//! stream (every topic but `/timing`) as an uninterrupted one.
//!
//! The driver prints nothing: where a session starts, what it warns about and each completed
//! cycle reach the caller as [`Event`]s ([`train_with`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::experiment::failure::{Error, Result};
use crate::experiment::run_checkpoint::{self as checkpoint, Progress};
use crate::experiment::run_lock::RunLock;
use crate::experiment::run_log::{
    Allocation, Competence, GoalWeights, Losses, NetWeights, PlannerMatrix, RolloutRecord, RunLog,
    RunMeta, SacLossRecord, SurpriseEvent, Timing, Topic,
};
use crate::experiment::settings::ExperimentConfig;
use crate::experiment::world::{self, SubgoalProbes, World};
use crate::{Agent, Environment, LearnReport, Recorded};

/// Whether to continue a run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Resume {
    /// Start a new run; an existing run in the directory is an error.
    Never,
    /// Resume if the run directory has a checkpoint, else start.
    Auto,
    /// Resume; a missing checkpoint is an error.
    Required,
}

/// Options of [`train`] that do not change what is learned.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Whether to continue.
    pub resume: Resume,
    /// Threads for rollouts and SAC updates (results do not depend on it).
    pub threads: usize,
    /// Stop (with a checkpoint) after this many cycles of this session, as if interrupted.
    pub max_cycles: Option<u64>,
}

/// What `summary.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `cwyc` version.
    pub version: String,
    /// Agent preset.
    pub preset: String,
    /// The kind of world ([`World::KIND`]).
    #[serde(default = "arena_kind")]
    pub world: String,
    /// World preset.
    pub env_preset: String,
    /// Seed.
    pub seed: u64,
    /// Completed cycles.
    pub cycles: u64,
    /// Environment steps done.
    pub env_steps: u64,
    /// The step budget.
    pub steps_budget: u64,
    /// Whether the budget was reached (false: interrupted).
    pub finished: bool,
    /// Wall-clock seconds over all sessions.
    pub wall_time_s: f64,
    /// Environment steps per wall-clock second.
    pub steps_per_s: f64,
    /// Final success rate per task.
    pub final_competence: BTreeMap<String, f64>,
    /// Best success rate seen per task.
    pub best_competence: BTreeMap<String, f64>,
    /// Final overall competence (mean over tasks).
    pub final_overall: f64,
    /// Best overall competence seen.
    pub best_overall: f64,
    /// The world's achievable overall competence, where it knows it ([`World::max_competence`]).
    pub max_competence: Option<f64>,
    /// The newest checkpoint.
    pub checkpoint: Option<PathBuf>,
    /// What the session warned about (a newest checkpoint that could not be used).
    #[serde(default)]
    pub warnings: Vec<String>,
}

/// What the training loop tells its caller ([`train_with`]). What it is told cannot change
/// what is learned.
#[derive(Clone, Copy, Debug)]
pub enum Event<'a> {
    /// Every check has passed and the session is about to run its first cycle.
    Start {
        /// Cycles completed before this session (0 for a new run).
        cycle: u64,
        /// Environment steps done before this session.
        env_steps: u64,
        /// The step budget.
        steps_budget: u64,
        /// The checkpoint resumed from (`None`: a new run).
        resumed_from: Option<&'a Path>,
        /// What the session warns about (a newest checkpoint that could not be used and was
        /// skipped); also in `summary.json`.
        warnings: &'a [String],
    },
    /// A cycle completed (after its checkpoint, if one was due, has been written).
    Cycle(&'a CycleStatus),
}

/// A completed cycle, as [`Event::Cycle`] reports it: its counters, competence and timing,
/// and the records the cycle wrote to the run log (`allocation`, `planner`, `losses`, the
/// goal proposal's statistics), the same values, so a live view of the run and its log agree.
/// Reporting it is output only: it cannot change what is learned.
#[derive(Clone, Debug, Serialize)]
pub struct CycleStatus {
    /// Cycles completed (over all sessions of the run).
    pub cycle: u64,
    /// Environment steps done.
    pub env_steps: u64,
    /// The step budget.
    pub steps_budget: u64,
    /// Wall-clock seconds over all sessions.
    pub wall_time_s: f64,
    /// Success rate per task (its competence, Sec. 3.1) after this cycle.
    pub competence: BTreeMap<String, f64>,
    /// Mean competence over the tasks.
    pub overall: f64,
    /// Best overall competence seen.
    pub best_overall: f64,
    /// The checkpoint written after this cycle, if one was.
    pub checkpoint: Option<PathBuf>,
    /// Where the cycle's time went (the `/timing` topic's record).
    pub timing: Timing,
    /// The task selector after this cycle: the `/allocation` record the cycle logged (the
    /// policy for the next cycle, `Q^Π`, learning progress, the rollouts per final task).
    pub allocation: Allocation,
    /// The planner's B after this cycle: the `/planner` record the cycle logged.
    pub planner: PlannerMatrix,
    /// The cycle's losses: the `/losses` record the cycle logged (SAC per task with data, the
    /// forward model, G per trained network).
    pub losses: Losses,
    /// The goal proposal's statistics per learned network, from the
    /// `/goal_proposal/weights` record the cycle logged (every `run.weights_every` cycles, when
    /// G has learned networks); `None` in the cycles that logged none.
    pub goal_proposal: Option<Vec<GoalNetworkStatus>>,
}

/// One goal-proposal network in [`CycleStatus::goal_proposal`]: the fields of its
/// [`NetWeights`] record but the weights themselves.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GoalNetworkStatus {
    /// Current task.
    pub current: String,
    /// Next task.
    pub next: String,
    /// Stored positives ([`NetWeights::positives`]).
    pub positives: usize,
    /// [`NetWeights::subgoal_error`].
    pub subgoal_error: Option<f64>,
    /// [`NetWeights::subgoal_within`].
    pub subgoal_within: Option<f64>,
}

impl From<&NetWeights> for GoalNetworkStatus {
    fn from(n: &NetWeights) -> Self {
        Self {
            current: n.current.clone(),
            next: n.next.clone(),
            positives: n.positives,
            subgoal_error: n.subgoal_error,
            subgoal_within: n.subgoal_within,
        }
    }
}

/// The records a cycle wrote to the log that its [`CycleStatus`] carries too.
struct CycleRecords {
    allocation: Allocation,
    planner: PlannerMatrix,
    losses: Losses,
    goal_proposal: Option<Vec<GoalNetworkStatus>>,
}

fn arena_kind() -> String {
    "arena".into()
}

/// Reads `config.toml` of a run directory.
///
/// # Errors
/// [`Error::RunDir`] if it is missing, [`Error::Config`] if it does not parse.
pub fn read_run_config<W: World>(run_dir: &Path) -> Result<ExperimentConfig<W>> {
    let path = run_dir.join("config.toml");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::RunDir {
        path: run_dir.to_path_buf(),
        reason: format!("cannot read config.toml: {e}"),
    })?;
    ExperimentConfig::from_toml_str(&text, &path.display().to_string())
}

fn map_of<T: Clone>(names: &[String], v: &[T]) -> BTreeMap<String, T> {
    names.iter().cloned().zip(v.iter().cloned()).collect()
}

/// The kind of world a run directory's `config.toml` describes (its `world` key; `arena` when
/// it has none), so a front end knows which [`World`] to read it with.
///
/// # Errors
/// [`Error::RunDir`] if it is missing or unreadable, [`Error::Config`] if it is no TOML or
/// `world` is not a string.
pub fn run_world_kind(run_dir: &Path) -> Result<String> {
    let path = run_dir.join("config.toml");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::RunDir {
        path: run_dir.to_path_buf(),
        reason: format!("cannot read config.toml: {e}"),
    })?;
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| Error::config(path.display().to_string(), e.to_string()))?;
    match table.get("world") {
        None => Ok("arena".into()),
        Some(toml::Value::String(s)) => Ok(s.clone()),
        Some(_) => Err(Error::config("world", "must be a string")),
    }
}

struct Session<'a, W> {
    config: &'a ExperimentConfig<W>,
    names: Vec<String>,
    log: RunLog,
    frame_ns: u64,
    /// The states on which G's subgoals are compared with the ideal ones
    /// ([`NetWeights::subgoal_error`]).
    probes: SubgoalProbes,
}

/// How many states per network [`NetWeights::subgoal_error`] averages over.
const SUBGOAL_PROBES: usize = 32;

impl<'a, W: World> Session<'a, W> {
    /// The session's log and what it measures G on (only learned networks are measured; the
    /// fixed kinds need no probes).
    fn new(
        config: &'a ExperimentConfig<W>,
        agent: &Agent,
        log: RunLog,
        spec: &crate::EnvSpec,
    ) -> Result<Self> {
        Ok(Self {
            config,
            names: agent.task_names(),
            log,
            frame_ns: spec.step_ns(),
            probes: if agent.goals.pairs().is_empty() {
                SubgoalProbes::default()
            } else {
                SubgoalProbes::new(config, SUBGOAL_PROBES)?
            },
        })
    }

    /// `/meta`, once at the start of a new run's log.
    fn write_meta(&mut self, agent: &Agent, spec: &crate::EnvSpec) -> Result<()> {
        let config = self.config;
        let meta = RunMeta {
            version: env!("CARGO_PKG_VERSION").into(),
            preset: config.preset.clone(),
            world: config.world.clone(),
            env_preset: config.env_preset.clone(),
            seed: config.seed,
            tasks: self.names.clone(),
            coordinates: spec.coordinates.clone(),
            pairs: agent.goals.pairs().iter().map(|&(k, l)| [k, l]).collect(),
            max_competence: config.env.max_competence(),
            half_size: config.env.half_size(),
            config: config.to_toml_string()?,
        };
        self.log.write(Topic::Meta, 0, &meta)?;
        self.log.flush()
    }

    /// One training cycle (Algorithm 1) with its log messages, the counters advanced; the
    /// status reports no checkpoint (the caller writes one when it is due).
    fn run_cycle(
        &mut self,
        agent: &mut Agent,
        envs: &mut [W::Env],
        progress: &mut Progress,
        threads: usize,
        clock: &Clock,
    ) -> Result<CycleStatus> {
        let config = self.config;
        let cycle_start = Instant::now();
        let c = progress.cycle;
        let scene = config.run.scene_every > 0 && c.is_multiple_of(config.run.scene_every);
        let t0 = self.time(progress.env_steps) + 1;
        let frames = (scene && W::FRAME_TOPIC.is_some()).then_some(crate::FrameSchedule {
            every: config.run.scene_stride,
            start_ns: t0,
        });
        let cycle = agent.cycle(envs, c, frames, threads)?;
        let steps = cycle.steps();
        let crate::Cycle {
            rollouts,
            rollout_s,
            learn: report,
        } = cycle;
        progress.cycle += 1;
        progress.env_steps += steps;
        let sr = agent.history.competences();
        for (b, &x) in progress.best.iter_mut().zip(&sr) {
            *b = b.max(x);
        }
        let overall = sr.iter().sum::<f64>() / sr.len() as f64;
        progress.best_overall = progress.best_overall.max(overall);
        let records = self.log_cycle(agent, progress, &rollouts, &report)?;
        let cycle_s = cycle_start.elapsed().as_secs_f64();
        progress.wall_time_s = clock.wall_before + clock.start.elapsed().as_secs_f64();
        let timing = Timing {
            cycle: progress.cycle,
            env_steps: progress.env_steps,
            wall_time_s: progress.wall_time_s,
            cycle_s,
            rollout_s,
            learn_s: report.learn_s,
            sac_s: report.sac_s,
            forward_model_s: report.forward_model_s,
            goal_proposal_s: report.goal_proposal_s,
            steps_per_s: steps as f64 / cycle_s.max(1e-9),
        };
        self.log
            .write(Topic::Timing, self.time(progress.env_steps), &timing)?;
        self.log.flush()?;
        Ok(CycleStatus {
            cycle: progress.cycle,
            env_steps: progress.env_steps,
            steps_budget: config.steps,
            wall_time_s: progress.wall_time_s,
            competence: map_of(&self.names, &sr),
            overall,
            best_overall: progress.best_overall,
            checkpoint: None,
            timing,
            allocation: records.allocation,
            planner: records.planner,
            losses: records.losses,
            goal_proposal: records.goal_proposal,
        })
    }

    /// A checkpoint of `agent` and `progress` (which records the log's length first).
    fn save(&self, dir: &Path, agent: &Agent, progress: &mut Progress) -> Result<PathBuf> {
        progress.log_messages = self.log.written();
        checkpoint::save(
            dir,
            self.config,
            agent,
            progress,
            self.config.run.keep_checkpoints,
        )
    }

    fn time(&self, env_steps: u64) -> u64 {
        env_steps * self.frame_ns
    }

    /// Writes the cycle's messages (all topics but `/timing`) and returns the records of them
    /// that the cycle's status carries, the very values written.
    fn log_cycle(
        &mut self,
        agent: &Agent,
        p: &Progress,
        rollouts: &[Recorded<W::Frame>],
        report: &LearnReport,
    ) -> Result<CycleRecords> {
        let names = &self.names;
        let now = self.time(p.env_steps);
        let (cycle, env_steps) = (p.cycle, p.env_steps);
        let sr = agent.history.competences();
        let overall = sr.iter().sum::<f64>() / sr.len() as f64;
        for (w, recorded) in rollouts.iter().enumerate() {
            let r = &recorded.rollout;
            let rec = RolloutRecord {
                cycle,
                env_steps,
                worker: w,
                final_task: names[r.final_task()].clone(),
                chain: r.chain().iter().map(|&c| names[c].clone()).collect(),
                solved_at: r.solved_at().to_vec(),
                success: r.final_success(),
                steps: r.len(),
            };
            self.log.write(Topic::Rollouts, now, &rec)?;
            for (i, name) in names.iter().enumerate() {
                let steps: Vec<usize> = (0..r.len()).filter(|&t| r.surprise().get(t, i)).collect();
                if !steps.is_empty() {
                    let active = steps
                        .iter()
                        .map(|&t| names[r.active()[t]].clone())
                        .collect();
                    let ev = SurpriseEvent {
                        cycle,
                        env_steps,
                        worker: w,
                        task: name.clone(),
                        steps,
                        active,
                    };
                    self.log.write(Topic::Surprise, now, &ev)?;
                }
            }
            for f in &recorded.frames {
                self.log.write_frame(f.time_ns, &f.frame)?;
            }
        }
        let comp = Competence {
            cycle,
            env_steps,
            per_task: map_of(names, &sr),
            overall,
        };
        self.log.write(Topic::Competence, now, &comp)?;
        let mut chosen: BTreeMap<String, u64> = names.iter().map(|n| (n.clone(), 0)).collect();
        for recorded in rollouts {
            *chosen
                .get_mut(&names[recorded.rollout.final_task()])
                .expect("invariant: known task") += 1;
        }
        let alloc = Allocation {
            cycle,
            env_steps,
            probability: map_of(names, &agent.selector.probabilities()),
            q: map_of(names, &agent.selector.values()),
            progress: map_of(names, &report.progress),
            chosen,
        };
        self.log.write(Topic::Allocation, now, &alloc)?;
        let mut columns = vec!["start".to_string()];
        columns.extend(names.iter().cloned());
        let planner = PlannerMatrix {
            cycle,
            env_steps,
            columns,
            rows: (0..names.len())
                .map(|i| (names[i].clone(), agent.planner.b_row(i)))
                .collect(),
        };
        self.log.write(Topic::Planner, now, &planner)?;
        let mut sac = BTreeMap::new();
        for (i, l) in report.sac.iter().enumerate() {
            if let Some(l) = l {
                sac.insert(
                    names[i].clone(),
                    SacLossRecord {
                        critic: l.critic,
                        actor: l.actor,
                        alpha: l.alpha,
                        entropy: l.entropy,
                        q_mean: l.q_mean,
                        buffer: agent.learners[i].replay.len(),
                    },
                );
            }
        }
        let losses = Losses {
            cycle,
            env_steps,
            sac,
            forward_model: report.forward_model,
            goal_proposal: report
                .goal_proposal
                .iter()
                .map(|g| (format!("{}->{}", names[g.current], names[g.next]), g.loss))
                .collect(),
        };
        self.log.write(Topic::Losses, now, &losses)?;
        let mut goal_proposal = None;
        let every = self.config.run.weights_every;
        if every > 0 && cycle % every == 0 {
            let mut networks = Vec::new();
            for c in 0..names.len() {
                for n in (0..names.len()).filter(|&n| n != c) {
                    if let Some(min_abs) = agent.goals.pair_weights(c, n) {
                        let gap = agent.subgoal_gap(c, n, self.probes.for_pair(c, n))?;
                        networks.push(NetWeights {
                            current: names[c].clone(),
                            next: names[n].clone(),
                            positives: agent.goals.positives(c, n),
                            min_abs,
                            subgoal_error: gap.map(|g| g.mean_distance),
                            subgoal_within: gap.map(|g| g.within_delta),
                        });
                    }
                }
            }
            if !networks.is_empty() {
                let w = GoalWeights {
                    cycle,
                    env_steps,
                    networks,
                };
                self.log.write(Topic::Weights, now, &w)?;
                goal_proposal = Some(w.networks.iter().map(GoalNetworkStatus::from).collect());
            }
        }
        Ok(CycleRecords {
            allocation: alloc,
            planner,
            losses,
            goal_proposal,
        })
    }
}

/// What [`prepare`] found: the config to run and, when resuming, the checkpoint loaded.
struct Start<W> {
    config: ExperimentConfig<W>,
    begin: Begin,
    warnings: Vec<String>,
}

/// Where a session starts: a new run's agent (built while checking, before anything is
/// written) or a checkpoint's.
enum Begin {
    New(Agent),
    Resume(PathBuf, Agent, Progress),
}

/// Every check of [`train`] before anything is written: whether the directory may be
/// (re)started, the config, the world (made once: a world that cannot be made fails here),
/// and, when resuming, the newest usable checkpoint (an unusable newest one, corrupt or
/// foreign, is skipped with a warning naming both). Reads only.
fn prepare<W: World>(
    config: Option<&ExperimentConfig<W>>,
    opts: &TrainOptions,
    install: world::Install<'_>,
) -> Result<Start<W>> {
    let dir = &opts.run_dir;
    if dir.exists() && !dir.is_dir() {
        return Err(Error::RunDir {
            path: dir.clone(),
            reason: "is not a directory".into(),
        });
    }
    let checkpoints = checkpoint::list(dir)?;
    // A run that has started but not yet written its first checkpoint (its `config.toml` is
    // written once the session holds the directory and has created the log) is a run too: a
    // new run never replaces it. A log without `config.toml` is a session that failed before
    // it committed to its run (a full disk), which the next session overwrites.
    let started = dir.join("config.toml").exists();
    let resuming = match (&opts.resume, checkpoints.is_empty()) {
        (Resume::Never, false) => return Err(Error::RunExists { path: dir.clone() }),
        (Resume::Never, true) if started => return Err(Error::RunExists { path: dir.clone() }),
        (Resume::Required, true) => {
            return Err(checkpoint::no_checkpoint(
                dir,
                "has no checkpoint to resume from",
            ));
        }
        (_, empty) => !empty,
    };
    let stored = if resuming {
        Some(read_run_config(dir)?)
    } else if started {
        // `--resume auto` on a run without a checkpoint starts it again from the beginning,
        // which reproduces what it had done (same seed, same config), so nothing is lost; a
        // directory of another run, or one whose config cannot be read, is refused.
        match read_run_config::<W>(dir) {
            Ok(s) if config.is_none_or(|c| s.same_run_as(c)) => Some(s),
            Ok(s) => {
                let given = config.expect("invariant: a config differs only if given");
                return Err(Error::RunDir {
                    path: dir.clone(),
                    reason: format!(
                        "holds another run that has no checkpoint yet (config.toml: {}); \
                         choose another directory",
                        given.differences(&s, 5).join("; ")
                    ),
                });
            }
            Err(e) => {
                return Err(Error::RunDir {
                    path: dir.clone(),
                    reason: format!(
                        "holds a started run whose config cannot be read ({e}); choose \
                         another directory"
                    ),
                });
            }
        }
    } else {
        None
    };
    let config: ExperimentConfig<W> = match (config, &stored) {
        (Some(c), Some(s)) => {
            if !s.same_run_as(c) {
                return Err(Error::RunDir {
                    path: dir.clone(),
                    reason: format!(
                        "holds a run with another config (config.toml: {}); only `steps` and \
                         `run.*` may change on resume",
                        c.differences(s, 5).join("; ")
                    ),
                });
            }
            c.clone()
        }
        (Some(c), None) => c.clone(),
        (None, Some(s)) => s.clone(),
        (None, None) => {
            return Err(Error::RunDir {
                path: dir.clone(),
                reason: "no config given and no run to resume".into(),
            });
        }
    };
    config.validate()?;
    let mut warnings = Vec::new();
    let mut resumed = None;
    if resuming {
        let usable = checkpoint::load_newest(dir, &config, install)?
            .expect("invariant: resuming has checkpoints");
        warnings = usable.warnings;
        resumed = Some((usable.dir, usable.agent, usable.progress));
    }
    let begin = match resumed {
        Some((ckpt, agent, progress)) => Begin::Resume(ckpt, agent, progress),
        // The agent is built for the world before anything is written, so a world that cannot
        // be made, or an agent that does not fit it, leaves no directory behind.
        None => Begin::New(world::build_with(&config, install)?),
    };
    Ok(Start {
        config,
        begin,
        warnings,
    })
}

/// Writes `bytes` to `path` atomically (`cwyc_core::storage::write_atomic`).
///
/// # Errors
/// [`Error::Io`]; the temporary file is removed and `path` is left as it was.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::storage::write_atomic(path, bytes).map_err(Error::from_storage)
}

/// Trains (or continues) the run of `config` in `opts.run_dir`. `config = None` resumes with
/// the run directory's own `config.toml`. `should_stop` is polled after every cycle; when it
/// returns true a checkpoint is written and [`Error::Interrupted`] returned.
///
/// # Errors
/// [`Error::RunDir`] for a run directory that holds another run (without resume) or no
/// checkpoint (resume required); [`Error::Checkpoint`] for a bad checkpoint; any component's
/// error (a NaN names its component); [`Error::Interrupted`].
pub fn train<W: World>(
    config: Option<&ExperimentConfig<W>>,
    opts: &TrainOptions,
    should_stop: &mut dyn FnMut() -> bool,
) -> Result<Summary> {
    train_with(config, opts, should_stop, &mut |_| {})
}

/// [`train`], telling `on_event` where the session starts ([`Event::Start`], once every check
/// has passed) and about every completed cycle ([`Event::Cycle`], before `should_stop` is
/// polled again).
///
/// # Errors
/// As [`train`].
pub fn train_with<W: World>(
    config: Option<&ExperimentConfig<W>>,
    opts: &TrainOptions,
    should_stop: &mut dyn FnMut() -> bool,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Summary> {
    train_custom(config, opts, &world::no_install, should_stop, on_event)
}

/// [`train_with`] with components of your own ([`world::Install`]): `install` runs on every
/// agent the session builds, before a checkpoint is restored into it, so a run of your own
/// selector, planner, goal proposal, surprise rule or learners trains, checkpoints and resumes
/// like a built-in one (resume with the same `install`; other implementations than the
/// checkpoint's are refused, naming both).
///
/// # Errors
/// As [`train`]; `install`'s error.
pub fn train_custom<W: World>(
    config: Option<&ExperimentConfig<W>>,
    opts: &TrainOptions,
    install: world::Install<'_>,
    should_stop: &mut dyn FnMut() -> bool,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Summary> {
    let dir = &opts.run_dir;
    // Nothing is written before every check has passed, so a rejected command leaves the run
    // directory as it was (a directory that does not exist is created only then). The checks
    // run again once this process holds the directory's lock, as its only writer.
    if !dir.exists() {
        prepare(config, opts, install)?;
        std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
    }
    let mut lock = RunLock::acquire(dir)?;
    let Start {
        config,
        begin,
        warnings,
    } = prepare(config, opts, install)?;
    let resumed_from = match &begin {
        Begin::Resume(ckpt, ..) => Some(ckpt.clone()),
        Begin::New(_) => None,
    };
    let (mut agent, mut progress, log) = open_run(dir, &config, begin)?;
    lock.record_holder()?;
    write_atomic(
        &dir.join("config.toml"),
        config.to_toml_string()?.as_bytes(),
    )?;
    let mut envs: Vec<W::Env> = (0..config.agent.rollouts)
        .map(|_| config.env.make())
        .collect::<Result<_>>()?;
    let spec = envs[0].spec().clone();
    let mut s = Session::new(&config, &agent, log, &spec)?;
    if resumed_from.is_none() {
        s.write_meta(&agent, &spec)?;
    }
    let threads = opts.threads.max(1);
    on_event(Event::Start {
        cycle: progress.cycle,
        env_steps: progress.env_steps,
        steps_budget: config.steps,
        resumed_from: resumed_from.as_deref(),
        warnings: &warnings,
    });
    let clock = Clock {
        start: Instant::now(),
        wall_before: progress.wall_time_s,
    };
    let mut cycles_this_session = 0u64;
    let mut last_checkpoint: Option<PathBuf> = resumed_from;
    // The cycle of the newest checkpoint on disk (the resumed one, or none for a new run).
    let mut saved_at = last_checkpoint.as_ref().map(|_| progress.cycle);
    let interrupted = loop {
        if progress.env_steps >= config.steps {
            break false;
        }
        if opts.max_cycles.is_some_and(|m| cycles_this_session >= m) || should_stop() {
            break true;
        }
        let status = s.run_cycle(&mut agent, &mut envs, &mut progress, threads, &clock)?;
        cycles_this_session += 1;
        let mut saved = None;
        if progress.cycle % config.run.checkpoint_every == 0 {
            let path = s.save(dir, &agent, &mut progress)?;
            saved = Some(path.clone());
            last_checkpoint = Some(path);
            saved_at = Some(progress.cycle);
        }
        on_event(Event::Cycle(&CycleStatus {
            checkpoint: saved,
            ..status
        }));
    };
    if saved_at != Some(progress.cycle) {
        last_checkpoint = Some(s.save(dir, &agent, &mut progress)?);
    }
    s.log.finish()?;
    let summary = summary_of(
        &config,
        &agent,
        &progress,
        !interrupted,
        last_checkpoint,
        warnings,
    );
    let text = serde_json::to_string_pretty(&summary).expect("invariant: summary serialises");
    write_atomic(&dir.join("summary.json"), text.as_bytes())?;
    if interrupted && opts.max_cycles.is_none_or(|m| cycles_this_session < m) {
        return Err(Error::Interrupted {
            cycle: progress.cycle,
        });
    }
    Ok(summary)
}

/// The agent, counters and log a session starts from: the resumed checkpoint's, with the log
/// cut back to the messages written up to it, or the fresh agent with a new log.
fn open_run<W: World>(
    dir: &Path,
    config: &ExperimentConfig<W>,
    begin: Begin,
) -> Result<(Agent, Progress, RunLog)> {
    let log_path = dir.join("log.mcap");
    Ok(match begin {
        Begin::Resume(_, agent, progress) => {
            let log = RunLog::resume::<W::Frame>(
                &log_path,
                config.run.flush_every,
                W::FRAME_TOPIC,
                progress.log_messages,
            )?;
            (agent, progress, log)
        }
        Begin::New(agent) => {
            let k = agent.tasks().len();
            let log =
                RunLog::create::<W::Frame>(&log_path, config.run.flush_every, W::FRAME_TOPIC)?;
            let progress = Progress {
                best: vec![0.0; k],
                ..Progress::default()
            };
            (agent, progress, log)
        }
    })
}

/// Wall-clock time over the sessions of a run.
struct Clock {
    /// When this session's first cycle started.
    start: Instant,
    /// Seconds of the sessions before this one.
    wall_before: f64,
}

/// `summary.json` of a session that ends with `progress`.
fn summary_of<W: World>(
    config: &ExperimentConfig<W>,
    agent: &Agent,
    progress: &Progress,
    finished: bool,
    checkpoint: Option<PathBuf>,
    warnings: Vec<String>,
) -> Summary {
    let names = agent.task_names();
    let sr = agent.history.competences();
    Summary {
        version: env!("CARGO_PKG_VERSION").into(),
        preset: config.preset.clone(),
        world: config.world.clone(),
        env_preset: config.env_preset.clone(),
        seed: config.seed,
        cycles: progress.cycle,
        env_steps: progress.env_steps,
        steps_budget: config.steps,
        finished,
        wall_time_s: progress.wall_time_s,
        steps_per_s: progress.env_steps as f64 / progress.wall_time_s.max(1e-9),
        final_competence: map_of(&names, &sr),
        best_competence: map_of(&names, &progress.best),
        final_overall: sr.iter().sum::<f64>() / sr.len() as f64,
        best_overall: progress.best_overall,
        max_competence: config.env.max_competence(),
        checkpoint,
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EnvSpec, GoalSpace, TaskSpec};

    /// A point agent on `[-1, 1]²` and a box it carries while touching it: two tasks.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    struct Carry {
        episode_len: usize,
    }

    struct CarryEnv {
        spec: EnvSpec,
        obs: [f32; 4],
        goals: [f32; 4],
    }

    impl Environment for CarryEnv {
        type Frame = ();

        fn spec(&self) -> &EnvSpec {
            &self.spec
        }

        fn reset(&mut self, seed: u64) -> crate::Result<&[f32]> {
            let mut rng = crate::Rng::derive(seed, &[crate::rng::tag("carry/reset")]);
            for v in self.obs.iter_mut().chain(self.goals.iter_mut()) {
                *v = rng.uniform_range(-0.8, 0.8);
            }
            Ok(&self.obs)
        }

        fn step(&mut self, action: &[f32]) -> crate::Result<&[f32]> {
            let touching = (self.obs[0] - self.obs[2]).hypot(self.obs[1] - self.obs[3]) <= 0.15;
            for (i, &u) in action.iter().enumerate().take(2) {
                let a = (self.obs[i] + 0.15 * u.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
                if touching {
                    self.obs[i + 2] = (self.obs[i + 2] + a - self.obs[i]).clamp(-1.0, 1.0);
                }
                self.obs[i] = a;
            }
            Ok(&self.obs)
        }

        fn goal(&self, task: usize) -> &[f32] {
            &self.goals[2 * task..2 * task + 2]
        }

        fn frame(&self, _: u64) {}
    }

    impl World for Carry {
        type Env = CarryEnv;
        type Frame = ();
        const KIND: &'static str = "carry";
        const FRAME_TOPIC: Option<(&'static str, &'static str)> = None;

        fn default_preset() -> &'static str {
            "carry"
        }

        fn preset(name: &str) -> Option<Self> {
            (name == "carry").then_some(Self { episode_len: 20 })
        }

        fn preset_names() -> Vec<String> {
            vec!["carry".into()]
        }

        fn validate(&self) -> Result<()> {
            Ok(())
        }

        fn make(&self) -> Result<CarryEnv> {
            let coordinates: Vec<String> = ["agent.x", "agent.y", "box.x", "box.y"]
                .map(String::from)
                .to_vec();
            let tasks = [
                ("reach", ["agent.x", "agent.y"]),
                ("carry", ["box.x", "box.y"]),
            ]
            .iter()
            .map(|(name, dims)| TaskSpec {
                name: (*name).into(),
                goal_space: GoalSpace::resolve(dims, &coordinates).expect("known names"),
                delta: 0.15,
                hold_steps: 1,
            })
            .collect();
            Ok(CarryEnv {
                spec: EnvSpec {
                    bounds: vec![[-1.0, 1.0]; 4],
                    coordinates,
                    tasks,
                    action_dim: 2,
                    episode_len: self.episode_len,
                    step_seconds: 0.1,
                },
                obs: [0.0; 4],
                goals: [0.0; 4],
            })
        }
    }

    /// `v` as JSON text read back, as the log and a front end's callback have it (through the
    /// text, an `f32` keeps its shortest decimal form; `to_value` would widen it).
    fn json<T: Serialize>(v: &T) -> serde_json::Value {
        serde_json::from_str(&serde_json::to_string(v).expect("serialises")).expect("JSON")
    }

    /// The message JSON of every log message on `topic`, in order.
    fn logged(dir: &Path, topic: &str) -> Vec<serde_json::Value> {
        let mut out = Vec::new();
        crate::record::for_each_raw(&dir.join("log.mcap"), |t, _, _, data| {
            if t == topic {
                out.push(serde_json::from_slice(data).expect("JSON"));
            }
            true
        })
        .expect("a readable log");
        out
    }

    #[test]
    fn every_cycle_status_carries_the_records_the_cycle_logged() {
        let mut c = ExperimentConfig::with_world("carry", Carry { episode_len: 20 });
        c.steps = 200;
        c.agent.rollouts = 2;
        c.agent.sac.hidden = vec![16];
        c.agent.sac.batch_size = 16;
        c.agent.sac.train_iterations = 2;
        c.agent.forward_model.hidden = vec![8];
        c.agent.forward_model.iterations = 2;
        c.run.weights_every = 2;
        let dir = tempfile::tempdir().expect("a temporary directory");
        let opts = TrainOptions {
            run_dir: dir.path().join("run"),
            resume: Resume::Never,
            threads: 2,
            max_cycles: None,
        };
        let mut seen = Vec::new();
        train_with(Some(&c), &opts, &mut || false, &mut |e| {
            if let Event::Cycle(s) = e {
                seen.push(s.clone());
            }
        })
        .expect("the run trains");
        // At most 40 steps a cycle (2 rollouts of up to 20 steps).
        assert!(seen.len() >= 5, "{} cycles", seen.len());
        let dir = &opts.run_dir;
        let all = |f: fn(&CycleStatus) -> serde_json::Value| seen.iter().map(f).collect::<Vec<_>>();
        assert_eq!(all(|s| json(&s.allocation)), logged(dir, "/allocation"));
        assert_eq!(all(|s| json(&s.planner)), logged(dir, "/planner"));
        assert_eq!(all(|s| json(&s.losses)), logged(dir, "/losses"));
        assert_eq!(all(|s| json(&s.timing)), logged(dir, "/timing"));
        // The goal proposal's statistics in the cycles that logged G's weights (2, 4, ...), the
        // weights themselves left out.
        let weights = logged(dir, "/goal_proposal/weights");
        let with: Vec<_> = seen.iter().filter(|s| s.goal_proposal.is_some()).collect();
        assert_eq!(
            with.iter().map(|s| s.cycle).collect::<Vec<_>>(),
            (1..=seen.len() as u64)
                .filter(|c| c % 2 == 0)
                .collect::<Vec<_>>(),
            "every second cycle"
        );
        assert_eq!(weights.len(), with.len());
        for (s, w) in with.iter().zip(&weights) {
            let mut networks = w["networks"].as_array().expect("networks").clone();
            assert_eq!(networks.len(), 2, "reach->carry and carry->reach");
            for n in &mut networks {
                n.as_object_mut().expect("a network").remove("min_abs");
            }
            assert_eq!(json(&s.goal_proposal), serde_json::Value::Array(networks));
            assert_eq!(w["cycle"], s.cycle);
        }
        // The status's JSON: the old keys, then the records.
        let text = json(&seen[0]);
        let keys: Vec<_> = text
            .as_object()
            .expect("an object")
            .keys()
            .cloned()
            .collect();
        for k in [
            "cycle",
            "env_steps",
            "steps_budget",
            "wall_time_s",
            "competence",
            "overall",
            "best_overall",
            "checkpoint",
            "timing",
            "allocation",
            "planner",
            "losses",
            "goal_proposal",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
        assert_eq!(text["goal_proposal"], serde_json::Value::Null, "cycle 1");
    }
}
