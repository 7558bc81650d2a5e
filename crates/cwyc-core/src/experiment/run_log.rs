//! The run log `log.mcap`: one JSON-schema channel per topic, readable in Foxglove and from
//! Python (`cwyc.read_log`).
//!
//! Log times are *simulated* time, `env_steps · dt` (the world's [`crate::EnvSpec::step_seconds`];
//! 0.05 s per env step in the arena), so that the same
//! seed gives the same log byte for byte apart from the `/timing` topic (wall-clock seconds),
//! and so that Foxglove's timeline is the agent's experience. A cycle's messages carry the time
//! at its end; a logged rollout's scenes start at the cycle's start and advance by `dt` per
//! step.
//!
//! | topic | message | when |
//! |---|---|---|
//! | `/meta` | [`RunMeta`] | once, at time 0 |
//! | `/competence` | [`Competence`] | every cycle (Fig. 3a) |
//! | `/allocation` | [`Allocation`] | every cycle (Fig. 1c) |
//! | `/planner` | [`PlannerMatrix`] | every cycle (Fig. 3b/c) |
//! | `/rollouts` | [`RolloutRecord`] | every rollout |
//! | `/surprise` | [`SurpriseEvent`] | per rollout and task with a surprise |
//! | `/losses` | [`Losses`] | every cycle |
//! | `/goal_proposal/weights` | [`GoalWeights`] | every `run.weights_every` cycles (Fig. 4a / S1) |
//! | `/timing` | [`Timing`] | every cycle (wall clock: not reproducible) |
//! | the world's frame topic (the arena's `/arena`, `foxglove.SceneUpdate`) | the world's frame | one rollout every `run.scene_every` cycles, for a world with frames ([`crate::experiment::World::FRAME_TOPIC`]) |

use std::collections::BTreeMap;
use std::path::Path;

use crate::record::{Channel, McapLog, for_each_raw};
use schemars::JsonSchema;
use serde::Serialize;

use crate::experiment::failure::{Error, Result};

/// Describes the run: written once at the start of the log.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct RunMeta {
    /// Version of `cwyc` that wrote the log.
    pub version: String,
    /// Agent preset.
    pub preset: String,
    /// The kind of world ([`crate::experiment::World::KIND`]).
    pub world: String,
    /// World preset.
    pub env_preset: String,
    /// Seed.
    pub seed: u64,
    /// Task names in index order.
    pub tasks: Vec<String>,
    /// Observation coordinate names in order.
    pub coordinates: Vec<String>,
    /// The coordinate pairs `(k, l)` of G's weights, in the order of [`GoalWeights`].
    pub pairs: Vec<[usize; 2]>,
    /// The best overall competence this world allows, where it knows it (Sec. 3.2: 0.7 in
    /// tool-use: the 50 % object counts 0.5, the random object 0).
    pub max_competence: Option<f64>,
    /// Half the side of a square world (the arena's `half_size`, for maps over it).
    pub half_size: Option<f32>,
    /// The resolved config as TOML.
    pub config: String,
}

/// Competence per task (Fig. 3a): the success rate over the attempts actually made among the
/// last Z as final task ([`crate::History::competence`]; S12 with the attempts as
/// denominator), so a task with few attempts is not shown at `n·p/Z`.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Competence {
    /// Cycle number (1-based: the cycle just finished).
    pub cycle: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Success rate per task.
    pub per_task: BTreeMap<String, f64>,
    /// Mean over the tasks (the paper's "overall" competence).
    pub overall: f64,
}

/// Resource allocation (Fig. 1c): the selector's probabilities and values.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Allocation {
    /// Cycle number.
    pub cycle: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// `p(τ = i)` for the next cycle (Eq. S5's policy).
    pub probability: BTreeMap<String, f64>,
    /// `Q^Π_i` (Eq. S5).
    pub q: BTreeMap<String, f64>,
    /// Learning progress `ρ_i`.
    pub progress: BTreeMap<String, f64>,
    /// Rollouts with each final task in this cycle.
    pub chosen: BTreeMap<String, u64>,
}

/// The task planner's matrix B (Eq. S6), rows = tasks, columns = predecessors.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct PlannerMatrix {
    /// Cycle number.
    pub cycle: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Column labels: `start`, then the tasks.
    pub columns: Vec<String>,
    /// `B(task, ·)` per task.
    pub rows: BTreeMap<String, Vec<f64>>,
}

/// One rollout.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct RolloutRecord {
    /// Cycle number.
    pub cycle: u64,
    /// Environment steps at the end of the cycle.
    pub env_steps: u64,
    /// Worker index within the cycle.
    pub worker: usize,
    /// The final task.
    pub final_task: String,
    /// The chain κ.
    pub chain: Vec<String>,
    /// Step at which each chain task succeeded.
    pub solved_at: Vec<Option<usize>>,
    /// Whether the final task succeeded.
    pub success: bool,
    /// Number of steps.
    pub steps: usize,
}

/// The surprise of one task in one rollout (Eq. S14).
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct SurpriseEvent {
    /// Cycle number.
    pub cycle: u64,
    /// Environment steps at the end of the cycle.
    pub env_steps: u64,
    /// Worker index.
    pub worker: usize,
    /// The surprised task.
    pub task: String,
    /// The steps with a surprise.
    pub steps: Vec<usize>,
    /// The task that was active at each of those steps.
    pub active: Vec<String>,
}

/// Mean SAC losses of one learner over the cycle.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct SacLossRecord {
    /// Critic loss (mean of both Q heads).
    pub critic: f32,
    /// Actor loss.
    pub actor: f32,
    /// Temperature α.
    pub alpha: f32,
    /// Policy entropy estimate.
    pub entropy: f32,
    /// Mean Q.
    pub q_mean: f32,
    /// Transitions in the learner's replay buffer.
    pub buffer: usize,
}

/// Training losses of the cycle.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Losses {
    /// Cycle number.
    pub cycle: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Per task (only learners with data).
    pub sac: BTreeMap<String, SacLossRecord>,
    /// Forward model's mean loss.
    pub forward_model: Option<f32>,
    /// Per trained network `current->next`.
    pub goal_proposal: BTreeMap<String, f32>,
}

/// One goal-proposal network's weights.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct NetWeights {
    /// Current task.
    pub current: String,
    /// Next task.
    pub next: String,
    /// Stored positives.
    pub positives: usize,
    /// `min(|w¹_kl|, |w²_kl|)` per pair of [`RunMeta::pairs`].
    pub min_abs: Vec<f32>,
    /// Mean distance between G's noiseless subgoal and the ideal one (the next task's
    /// coordinates) over 32 fixed states in which the current task starts its segment of a
    /// working chain ([`crate::experiment::world::SubgoalProbes`]; the poster's plot of G's error against
    /// its positives; [`crate::Agent::subgoal_gap`]). `null` when the goal spaces
    /// differ in size.
    pub subgoal_error: Option<f64>,
    /// Fraction of those states whose subgoal lies within the current task's δ of the ideal
    /// one.
    pub subgoal_within: Option<f64>,
}

/// Goal-proposal weights (Fig. 4a / S1).
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct GoalWeights {
    /// Cycle number.
    pub cycle: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Every learned network.
    pub networks: Vec<NetWeights>,
}

/// Wall-clock time of the cycle (the only topic that differs between identical runs).
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct Timing {
    /// Cycle number.
    pub cycle: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Seconds since the run started (summed over resumed sessions).
    pub wall_time_s: f64,
    /// Seconds of this cycle.
    pub cycle_s: f64,
    /// Seconds of rollouts.
    pub rollout_s: f64,
    /// Seconds of the learning phase (SAC, forward model and G together: they overlap).
    pub learn_s: f64,
    /// Seconds of SAC updates (from the start of the learning phase to the last learner's
    /// last step).
    pub sac_s: f64,
    /// Seconds of the forward model's update (beside the SAC updates).
    pub forward_model_s: f64,
    /// Seconds of G's update (beside the SAC updates).
    pub goal_proposal_s: f64,
    /// Environment steps per second of this cycle (rollouts and learning).
    pub steps_per_s: f64,
}

pub use crate::env::step_ns;

/// The open log with its channels.
pub struct RunLog {
    log: McapLog,
    written: u64,
    meta: Channel,
    competence: Channel,
    allocation: Channel,
    planner: Channel,
    rollouts: Channel,
    surprise: Channel,
    losses: Channel,
    weights: Channel,
    timing: Channel,
    /// The world's frames: its topic name and channel (none for a world without frames).
    frames: Option<(String, Channel)>,
}

/// Topics whose messages are identical between runs with the same seed and config.
pub const REPRODUCIBLE_TOPICS: &[&str] = &[
    "/meta",
    "/competence",
    "/allocation",
    "/planner",
    "/rollouts",
    "/surprise",
    "/losses",
    "/goal_proposal/weights",
    "/arena",
];
// (`/arena` is the arena's frame topic; a world's own frame topic is as reproducible.)

impl RunLog {
    /// Creates (truncates) the log at `path` and registers the channels; `frames` is the
    /// topic and schema name of the world's frames of type `F`, if it has any.
    ///
    /// # Errors
    /// [`crate::experiment::Error::Record`] if the file cannot be written.
    pub fn create<F: Serialize + JsonSchema>(
        path: &Path,
        flush_every: usize,
        frames: Option<(&str, &str)>,
    ) -> Result<Self> {
        let mut log = McapLog::create(path, flush_every)?;
        Ok(Self {
            meta: log.channel::<RunMeta>("/meta", "cwyc.RunMeta")?,
            competence: log.channel::<Competence>("/competence", "cwyc.Competence")?,
            allocation: log.channel::<Allocation>("/allocation", "cwyc.Allocation")?,
            planner: log.channel::<PlannerMatrix>("/planner", "cwyc.PlannerMatrix")?,
            rollouts: log.channel::<RolloutRecord>("/rollouts", "cwyc.Rollout")?,
            surprise: log.channel::<SurpriseEvent>("/surprise", "cwyc.SurpriseEvent")?,
            losses: log.channel::<Losses>("/losses", "cwyc.Losses")?,
            weights: log.channel::<GoalWeights>("/goal_proposal/weights", "cwyc.GoalWeights")?,
            timing: log.channel::<Timing>("/timing", "cwyc.Timing")?,
            frames: match frames {
                Some((topic, schema)) => {
                    Some((topic.to_string(), log.channel::<F>(topic, schema)?))
                }
                None => None,
            },
            log,
            written: 0,
        })
    }

    /// Rewrites the log at `path` keeping its first `keep` messages (those written up to the
    /// checkpoint being resumed, which records the count), so that the resumed run continues
    /// one clean stream whatever the interrupted session wrote after that checkpoint.
    ///
    /// # Errors
    /// [`crate::experiment::Error::RunDir`] if the old log ends (cut off) before `keep` messages;
    /// [`crate::experiment::Error::Record`] ([`crate::record::RecordError::Corrupt`]) for damage
    /// before them;
    /// [`crate::experiment::Error::Record`] / [`crate::experiment::Error::Io`] if the new log cannot be written.
    pub fn resume<F: Serialize + JsonSchema>(
        path: &Path,
        flush_every: usize,
        frames: Option<(&str, &str)>,
        keep: u64,
    ) -> Result<Self> {
        let tmp = path.with_extension("mcap.resume");
        let result = Self::copy_prefix::<F>(path, &tmp, flush_every, frames, keep);
        if result.is_err() {
            // A refused resume leaves the run directory as it was.
            let _ = std::fs::remove_file(&tmp);
        }
        result
    }

    fn copy_prefix<F: Serialize + JsonSchema>(
        path: &Path,
        tmp: &Path,
        flush_every: usize,
        frames: Option<(&str, &str)>,
        keep: u64,
    ) -> Result<Self> {
        let mut log = Self::create::<F>(tmp, flush_every, frames)?;
        let mut failed = None;
        if keep > 0 {
            // Copy the raw payloads: a long run's log need not be parsed to be resumed. The
            // reader checks CRCs, so damage is reported, not copied under fresh CRCs.
            let read = for_each_raw(path, |topic, _schema, time, data| {
                let ch = match (Topic::from_name(topic), &log.frames) {
                    (Some(t), _) => log.channel(t),
                    (None, Some((name, ch))) if name == topic => *ch,
                    _ => return true, // not ours: left out
                };
                if let Err(e) = log.log.write_raw(ch, time, data) {
                    failed = Some(e);
                    return false;
                }
                log.written += 1;
                log.written < keep
            });
            if let Some(e) = failed {
                return Err(e.into());
            }
            // The copy stops at `keep`, so an error is damage before it.
            read?;
        }
        if log.written < keep {
            return Err(Error::RunDir {
                path: path.to_path_buf(),
                reason: format!(
                    "the log ends after {} messages (cut off where its writer stopped; no damage \
                     found), the checkpoint expects at least {keep}",
                    log.written
                ),
            });
        }
        log.flush()?;
        std::fs::rename(tmp, path).map_err(Error::io(path))?;
        Ok(log)
    }

    fn channel(&self, topic: Topic) -> Channel {
        match topic {
            Topic::Meta => self.meta,
            Topic::Competence => self.competence,
            Topic::Allocation => self.allocation,
            Topic::Planner => self.planner,
            Topic::Rollouts => self.rollouts,
            Topic::Surprise => self.surprise,
            Topic::Losses => self.losses,
            Topic::Weights => self.weights,
            Topic::Timing => self.timing,
        }
    }

    /// Writes one of the world's frames at `log_time_ns` (nothing for a world without frames).
    ///
    /// # Errors
    /// [`crate::experiment::Error::Record`].
    pub fn write_frame<F: Serialize>(&mut self, log_time_ns: u64, frame: &F) -> Result<()> {
        if let Some((_, ch)) = &self.frames {
            self.log.write(*ch, log_time_ns, frame)?;
            self.written += 1;
        }
        Ok(())
    }

    /// Writes `msg` on `topic`'s channel at `log_time_ns`.
    ///
    /// # Errors
    /// [`crate::experiment::Error::Record`].
    pub fn write<T: Serialize>(&mut self, topic: Topic, log_time_ns: u64, msg: &T) -> Result<()> {
        let ch = self.channel(topic);
        self.log.write(ch, log_time_ns, msg)?;
        self.written += 1;
        Ok(())
    }

    /// Messages written so far (recorded in checkpoints, see [`RunLog::resume`]).
    pub fn written(&self) -> u64 {
        self.written
    }

    /// Flushes buffered messages to disk.
    ///
    /// # Errors
    /// [`crate::experiment::Error::Record`].
    pub fn flush(&mut self) -> Result<()> {
        self.log.flush()?;
        Ok(())
    }

    /// Writes the MCAP summary and closes the file.
    ///
    /// # Errors
    /// [`crate::experiment::Error::Record`].
    pub fn finish(self) -> Result<()> {
        self.log.finish()?;
        Ok(())
    }
}

/// The log's own topics (names in [`TOPICS`]); the world's frames have a topic of the
/// world's ([`RunLog::write_frame`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    /// `/meta`
    Meta,
    /// `/competence`
    Competence,
    /// `/allocation`
    Allocation,
    /// `/planner`
    Planner,
    /// `/rollouts`
    Rollouts,
    /// `/surprise`
    Surprise,
    /// `/losses`
    Losses,
    /// `/goal_proposal/weights`
    Weights,
    /// `/timing`
    Timing,
}

/// Every topic with its name, in channel order.
pub const TOPICS: &[(Topic, &str)] = &[
    (Topic::Meta, "/meta"),
    (Topic::Competence, "/competence"),
    (Topic::Allocation, "/allocation"),
    (Topic::Planner, "/planner"),
    (Topic::Rollouts, "/rollouts"),
    (Topic::Surprise, "/surprise"),
    (Topic::Losses, "/losses"),
    (Topic::Weights, "/goal_proposal/weights"),
    (Topic::Timing, "/timing"),
];

impl Topic {
    /// The topic called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        TOPICS.iter().find(|(_, n)| *n == name).map(|(t, _)| *t)
    }
}
