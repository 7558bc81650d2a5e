//! `cwyc eval`: per-task success of the agent (with its planner and goal proposal), from a
//! run's newest checkpoint or from a fresh agent of a preset, and how each link of its task
//! chains hands over.
//!
//! Each task is the forced final task of `episodes` rollouts from start states derived from the
//! run's seed (`eval` stream, the same for every checkpoint, so numbers are comparable over a
//! run). Chains come from the planner as in training (its ε-greedy exploration included), goals
//! from G, actions from the policies' modes unless `--stochastic`, or from the world's scripted
//! controller ([`PolicyKind::Scripted`], where it has one): with a preset's B and G and scripted low-level
//! control, the report shows whether the chain machinery itself works (every link of a
//! controllable task's chain should hand over). The paper reports training-time success rates
//! (the original had no separate evaluation); this is the extra, cleaner measurement.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::experiment::driver::read_run_config;
use crate::experiment::failure::{Error, Result};
use crate::experiment::policy::PolicyKind;
use crate::experiment::run_checkpoint as checkpoint;
use crate::experiment::settings::ExperimentConfig;
use crate::experiment::world::World;
use crate::rng::{derive_seed, tag};
use crate::{Agent, Rng, Rollout, RolloutJob, RolloutSpec, TaskSpec};

/// A run's newest checkpoint, loaded.
pub struct Loaded<W> {
    /// The run's config.
    pub config: ExperimentConfig<W>,
    /// The agent.
    pub agent: Agent,
    /// The checkpoint's counters.
    pub progress: checkpoint::Progress,
    /// The checkpoint directory.
    pub checkpoint: PathBuf,
    /// The newer entries of `checkpoints/` that could not be used and were skipped for
    /// [`Loaded::checkpoint`], each naming itself and why (empty when the newest was used).
    pub warnings: Vec<String>,
}

/// Loads the newest usable checkpoint of `run_dir`: as resume does, a newer one that cannot be
/// used (corrupt, another config's, or no checkpoint at all, such as a file named
/// `cycle-N`) is skipped, and [`Loaded::warnings`] names it and the one used.
///
/// # Errors
/// [`Error::RunDir`] if the directory has no config or checkpoint or none is usable;
/// [`Error::Checkpoint`] if its only checkpoint cannot be used.
pub fn load_latest<W: World>(run_dir: &Path) -> Result<Loaded<W>> {
    load_latest_with(run_dir, Ok)
}

/// The config of the run in `run_dir` (its `config.toml`) passed through `install`, checked
/// to describe the same run.
///
/// # Errors
/// [`Error::RunDir`] for a missing directory or config, or an installed config of another
/// run; `install`'s error.
pub(crate) fn installed_config<W: World>(
    run_dir: &Path,
    install: impl FnOnce(ExperimentConfig<W>) -> Result<ExperimentConfig<W>>,
) -> Result<ExperimentConfig<W>> {
    if !run_dir.is_dir() {
        return Err(Error::RunDir {
            path: run_dir.to_path_buf(),
            reason: if run_dir.exists() {
                "is not a directory".into()
            } else {
                "does not exist".into()
            },
        });
    }
    let stored: ExperimentConfig<W> = read_run_config(run_dir)?;
    let config = install(stored.clone())?;
    if !config.same_run_as(&stored) {
        return Err(Error::RunDir {
            path: run_dir.to_path_buf(),
            reason: "holds a run of another world or config (config.toml)".into(),
        });
    }
    Ok(config)
}

/// [`load_latest`] with the run's config passed through `install` first: a world whose
/// description cannot make environments by itself (a Python world, whose factory lives in the
/// interpreter) gets what it needs there. What `install` returns must describe the same run.
///
/// # Errors
/// As [`load_latest`]; `install`'s error; [`Error::RunDir`] if the installed config is
/// another run's.
pub fn load_latest_with<W: World>(
    run_dir: &Path,
    install: impl FnOnce(ExperimentConfig<W>) -> Result<ExperimentConfig<W>>,
) -> Result<Loaded<W>> {
    let config = installed_config(run_dir, install)?;
    let Some(usable) =
        checkpoint::load_newest(run_dir, &config, &crate::experiment::world::no_install)?
    else {
        return Err(checkpoint::no_checkpoint(run_dir, "has no checkpoint"));
    };
    Ok(Loaded {
        config,
        agent: usable.agent,
        progress: usable.progress,
        checkpoint: usable.dir,
        warnings: usable.warnings,
    })
}

/// One link `from → to` of the chains of a task's episodes.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LinkEval {
    /// The task whose (sub)goal must be reached.
    pub from: String,
    /// The task that takes over.
    pub to: String,
    /// Episodes in which `from` became active in this link.
    pub reached: usize,
    /// Of those, how many reached `from`'s subgoal and handed over to `to`.
    pub handed_over: usize,
    /// `handed_over / reached` (0 if never reached).
    pub rate: f64,
    /// Median steps from `from` becoming active to the hand-over.
    pub median_steps: Option<f64>,
    /// Mean steps from `from` becoming active to the hand-over.
    pub mean_steps: Option<f64>,
    /// `reached`, counting only episodes in which the final task's object responded.
    pub reached_when_responsive: usize,
    /// `handed_over`, counting only episodes in which the final task's object responded.
    pub handed_over_when_responsive: usize,
    /// Median distance, in the hand-over state, between the coordinates `from` controls and
    /// those of `to` (loco → tool: agent to tool). 0 when the hand-over delivers the next
    /// object already held; a gap above the contact distance (1.1) means `to`'s learner must
    /// first fetch its object. `None` without hand-overs or for goal spaces of unequal width.
    pub median_gap_at_hand_over: Option<f64>,
    /// Median distance between `from`'s first subgoal in the link and the ideal one, `to`'s
    /// current coordinates (the crafted subgoal, Suppl. F), when `from` becomes active: the
    /// error of G's proposal (0 for `crafted`). `None` for unequal widths.
    pub median_subgoal_error: Option<f64>,
}

/// Success of one task as final task.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TaskEval {
    /// Fraction of successful episodes.
    pub success: f64,
    /// Mean length of the successful episodes (steps).
    pub mean_steps_when_solved: Option<f64>,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes in which the task's object responded (all of them except for a 50 % object's
    /// unresponsive episodes; `episodes` for locomotion).
    pub responsive_episodes: usize,
    /// Success over the responsive episodes (0 if there were none).
    pub success_when_responsive: f64,
    /// Every chain the planner drew, with how many episodes used it.
    pub chains: BTreeMap<String, usize>,
    /// Every link of those chains, in order of first appearance.
    pub links: Vec<LinkEval>,
}

/// What `cwyc eval` reports.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EvalReport {
    /// The checkpoint evaluated (`None`: a fresh agent from a config).
    pub checkpoint: Option<PathBuf>,
    /// The preset of the config the agent was built from.
    pub preset: String,
    /// Its env steps (0 for a fresh agent).
    pub env_steps: u64,
    /// The low-level controller: `learned` or `scripted`.
    pub policy: String,
    /// Per task.
    pub tasks: BTreeMap<String, TaskEval>,
    /// Mean success over tasks.
    pub overall: f64,
}

/// How to evaluate.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    /// Episodes per task.
    pub episodes: usize,
    /// Policy modes instead of samples (learned policies only).
    pub deterministic: bool,
    /// Threads (results do not depend on it).
    pub threads: usize,
    /// The low-level controller.
    pub policy: PolicyKind,
}

/// Most episodes per task (each has its own environment while the task is evaluated).
pub const MAX_EPISODES: usize = 10_000;

/// The episode seed and the random stream of evaluation episode `episode` of task `task`
/// under `seed` (the run's seed, or `cwyc eval --seed`): the environment is reset with the
/// seed, and the planner's draw, G's exploration noise and the policies' samples come from the
/// stream, in that order. [`evaluate_agent`] runs exactly these, so an evaluation episode can
/// be replayed step by step with [`crate::experiment::acting::Actor`].
pub fn episode_streams(seed: u64, task: usize, episode: u64) -> (u64, Rng) {
    (
        derive_seed(seed, &[tag("eval"), task as u64, episode]),
        Rng::derive(seed, &[tag("eval/act"), task as u64, episode]),
    )
}

/// [`evaluate_agent`] on a checkpoint: the report names it and its env steps.
///
/// # Errors
/// As [`evaluate_agent`].
pub fn evaluate<W: World>(loaded: &Loaded<W>, opts: &EvalOptions) -> Result<EvalReport> {
    let mut report = evaluate_agent(&loaded.agent, &loaded.config, opts)?;
    report.checkpoint = Some(loaded.checkpoint.clone());
    report.env_steps = loaded.progress.env_steps;
    Ok(report)
}

/// Runs `opts.episodes` rollouts per task with `agent`'s Π-free chain machinery (each task
/// forced as final task, B and G as configured) and `opts.policy`'s low-level control.
///
/// # Errors
/// [`Error::Config`] for zero episodes; a rollout's error.
pub fn evaluate_agent<W: World>(
    agent: &Agent,
    config: &ExperimentConfig<W>,
    opts: &EvalOptions,
) -> Result<EvalReport> {
    if !(1..=MAX_EPISODES).contains(&opts.episodes) {
        return Err(Error::config(
            "episodes",
            format!("must be in 1..={MAX_EPISODES}, got {}", opts.episodes),
        ));
    }
    let seed = config.seed;
    let controller = opts.policy.controller(agent, &config.env)?;
    let mut envs: Vec<W::Env> = (0..opts.episodes)
        .map(|_| config.env.make())
        .collect::<Result<_>>()?;
    let names = agent.task_names();
    let mut tasks = BTreeMap::new();
    let mut total = 0.0;
    for (i, name) in names.iter().enumerate() {
        let jobs = (0..opts.episodes)
            .map(|e| {
                let spec = RolloutSpec {
                    final_task: Some(i),
                    deterministic: opts.deterministic,
                    ..RolloutSpec::default()
                };
                let (env_seed, rng) = episode_streams(seed, i, e as u64);
                RolloutJob {
                    env_seed,
                    rng,
                    spec,
                }
            })
            .collect();
        let eps = agent.collect_with(controller.as_ref(), &mut envs, jobs, opts.threads)?;
        let rollouts: Vec<Rollout> = eps.into_iter().map(|e| e.rollout).collect();
        let t = task_eval(&rollouts, i, agent.tasks());
        total += t.success;
        tasks.insert(name.clone(), t);
    }
    Ok(EvalReport {
        checkpoint: None,
        preset: config.preset.clone(),
        env_steps: 0,
        policy: opts.policy.name().to_string(),
        overall: total / tasks.len().max(1) as f64,
        tasks,
    })
}

/// One link's tallies while the episodes are read.
struct LinkTally {
    from: usize,
    to: usize,
    reached: usize,
    steps: Vec<usize>,
    reached_resp: usize,
    handed_resp: usize,
    gaps: Vec<f64>,
    errors: Vec<f64>,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    let h = v.len();
    (h > 0).then(|| {
        if h % 2 == 1 {
            v[h / 2]
        } else {
            0.5 * (v[h / 2 - 1] + v[h / 2])
        }
    })
}

/// Distance between task `a`'s and task `b`'s coordinates in `obs` (`None` for unequal
/// widths).
fn gap(tasks: &[TaskSpec], a: usize, b: usize, obs: &[f32]) -> Option<f64> {
    let g = tasks[b].goal_space.achieved(obs);
    (tasks[a].goal_space.dim() == g.len()).then(|| tasks[a].goal_space.distance(obs, &g) as f64)
}

/// Task `i`'s numbers over its episodes (task 0 is locomotion, task `o + 1` object `o`).
fn task_eval(eps: &[Rollout], i: usize, tasks: &[TaskSpec]) -> TaskEval {
    let names: Vec<&str> = tasks.iter().map(|t| t.name.as_str()).collect();
    let n = eps.len();
    let solved: Vec<usize> = eps
        .iter()
        .filter(|r| r.final_success())
        .map(|r| r.len())
        .collect();
    let responsive = |r: &Rollout| r.solvable()[i];
    let resp = eps.iter().filter(|e| responsive(e)).count();
    let resp_solved = eps
        .iter()
        .filter(|r| responsive(r) && r.final_success())
        .count();
    let mut chains = BTreeMap::new();
    let mut links: Vec<LinkTally> = Vec::new();
    for r in eps {
        let resp = responsive(r) as usize;
        let label: Vec<&str> = r.chain().iter().map(|&c| names[c]).collect();
        *chains.entry(label.join(" -> ")).or_insert(0) += 1;
        let mut start = 0;
        for m in 0..r.chain().len().saturating_sub(1) {
            let (from, to) = (r.chain()[m], r.chain()[m + 1]);
            let k = match links.iter().position(|l| l.from == from && l.to == to) {
                Some(k) => k,
                None => {
                    links.push(LinkTally {
                        from,
                        to,
                        reached: 0,
                        steps: Vec::new(),
                        reached_resp: 0,
                        handed_resp: 0,
                        gaps: Vec::new(),
                        errors: Vec::new(),
                    });
                    links.len() - 1
                }
            };
            let l = &mut links[k];
            l.reached += 1;
            l.reached_resp += resp;
            if start < r.len() {
                let dim = tasks[from].goal_space.dim();
                let goal = r.goal(start);
                // The ideal subgoal is `to`'s coordinates: the error is their distance to it.
                let ideal = &tasks[to].goal_space;
                if ideal.dim() == dim {
                    l.errors.push(ideal.distance(r.obs(start), goal) as f64);
                }
            }
            match r.solved_at()[m] {
                Some(t) => {
                    l.steps.push(t + 1 - start);
                    l.handed_resp += resp;
                    l.gaps.extend(gap(tasks, from, to, r.obs(t + 1)));
                    start = t + 1;
                }
                None => break,
            }
        }
    }
    let links = links
        .into_iter()
        .map(|l| {
            let h = l.steps.len();
            let steps: Vec<f64> = l.steps.iter().map(|&s| s as f64).collect();
            LinkEval {
                from: names[l.from].to_string(),
                to: names[l.to].to_string(),
                reached: l.reached,
                handed_over: h,
                rate: if l.reached > 0 {
                    h as f64 / l.reached as f64
                } else {
                    0.0
                },
                mean_steps: (h > 0).then(|| steps.iter().sum::<f64>() / h as f64),
                median_steps: median(steps),
                reached_when_responsive: l.reached_resp,
                handed_over_when_responsive: l.handed_resp,
                median_gap_at_hand_over: median(l.gaps),
                median_subgoal_error: median(l.errors),
            }
        })
        .collect();
    TaskEval {
        success: solved.len() as f64 / n.max(1) as f64,
        mean_steps_when_solved: (!solved.is_empty())
            .then(|| solved.iter().sum::<usize>() as f64 / solved.len() as f64),
        episodes: n,
        responsive_episodes: resp,
        success_when_responsive: if resp > 0 {
            resp_solved as f64 / resp as f64
        } else {
            0.0
        },
        chains,
        links,
    }
}
