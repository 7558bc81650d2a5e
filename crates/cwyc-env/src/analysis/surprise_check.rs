//! `cwyc surprise`: does a run's forward model flag what matters (Eqs. S13–S14)?
//!
//! Episodes are played in the arena (scripted control of the controllable tasks in turn, or
//! random forces), the run's forward model computes the surprise mask of each (as the training
//! loop does before it trains on a rollout), and the flags are compared with **interaction
//! events taken from the physics**, not from the forward model: the transition in which an
//! object's possession joint is created (a pickup; the heavy object's attachment; the touch of
//! a free object, which always attaches it). Per task:
//! - recall: the fraction of its object's events with a flag in that task within ±`window`
//!   steps;
//! - carried events: the attachments of *another* object while this one is held (the heavy
//!   object's attachment to the carried tool), reported apart and not part of the recall:
//!   whether they move the held object depends on the physics. With full-mass carrying the
//!   attached object drags on the tool; with the default light carrying
//!   (`held_mass_fraction = 0.01`) the tool's path does not change at all (measured on the
//!   final checkpoint of a `cwyc` run: the tool's error derivative stays below 10⁻⁴ at all 7
//!   attachments, against 0.08–0.12 at its own pickups), so nothing there can be surprising;
//! - precision: the fraction of its flags within ±`window` steps of one of its events, carried
//!   ones included (a flag there answers a real interaction);
//! - flags while immovable: flags at steps where the object cannot move at all (the heavy
//!   object while the object it needs is not held; an unresponsive 50 % object), which can only
//!   be noise.
//!
//! The random object has no events (nothing attaches it), so every flag there counts against
//! precision; so does a locomotion flag away from a pickup (the agent moving alone).

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::config::ObjectKind;
use crate::scripted::scripted_action;
use crate::{ACTION_DIM, Arena};
use cwyc_core::rng::{derive_seed, tag};
use cwyc_core::{Environment, Rng, Rollout, RolloutParts, SurpriseConfig};
use serde::Serialize;

use crate::ArenaConfig;
use cwyc_core::experiment::eval::Loaded;
use cwyc_core::experiment::{Error, Result};

/// How the diagnostic episodes are played.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Play {
    /// The scripted controller on the controllable object tasks in turn (heavy, which picks
    /// up the tool first, then the 50 % object, then the tool).
    Scripted,
    /// A uniform random force, held for 10 steps.
    Random,
}

impl std::str::FromStr for Play {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "scripted" => Ok(Self::Scripted),
            "random" => Ok(Self::Random),
            other => Err(Error::config(
                "policy",
                format!("unknown policy `{other}` (known: scripted, random)"),
            )),
        }
    }
}

/// One task's numbers.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct TaskSurprise {
    /// Interaction events of the task's object.
    pub events: usize,
    /// Events with a flag within the window.
    pub events_flagged: usize,
    /// `events_flagged / events` (`None` without events).
    pub recall: Option<f64>,
    /// Attachments of another object while this one was held (not in the recall).
    pub carried_events: usize,
    /// Carried events with a flag within the window.
    pub carried_flagged: usize,
    /// Surprise flags in the task's goal space.
    pub flags: usize,
    /// Flags within the window of an event.
    pub flags_near_event: usize,
    /// `flags_near_event / flags` (`None` without flags).
    pub precision: Option<f64>,
    /// Flags at steps where the object could not move (locked or unresponsive).
    pub flags_while_immovable: usize,
}

/// The surprise rule named `name` with its default settings (`derivative`, the paper's
/// S13–S14; `robust_derivative`; `running_error`, the original's, here without its burn-in so
/// that it can be measured on any checkpoint; `off`).
///
/// # Errors
/// [`Error::Config`] for an unknown name.
pub fn surprise_rule(name: &str) -> Result<SurpriseConfig> {
    Ok(match name {
        "derivative" => SurpriseConfig::default(),
        "robust_derivative" => SurpriseConfig::RobustDerivative {
            sigmas: 5.0,
            min_jump: 0.01,
            burn_in_updates: 0,
        },
        "running_error" => SurpriseConfig::RunningError {
            sigmas: 5.0,
            burn_in_updates: 0,
        },
        "off" => SurpriseConfig::Off {},
        other => {
            return Err(Error::config(
                "surprise",
                format!(
                    "unknown surprise rule `{other}` (known: derivative, robust_derivative, running_error, off)"
                ),
            ));
        }
    })
}

/// What `cwyc surprise` reports.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SurpriseReport {
    /// The checkpoint whose forward model was used.
    pub checkpoint: PathBuf,
    /// The surprise rule applied (the run's own unless overridden).
    pub rule: SurpriseConfig,
    /// Its env steps.
    pub env_steps: u64,
    /// How the episodes were played.
    pub policy: Play,
    /// Episodes played.
    pub episodes: usize,
    /// Matching window (± steps).
    pub window: usize,
    /// Per task.
    pub tasks: BTreeMap<String, TaskSurprise>,
}

/// How many `events` (inclusive transition ranges `(first, last)`) have a flag within
/// ±`window` steps, and how many `flags` (transition indices) lie within ±`window` of an event.
/// The sums saturate, so a window longer than the episodes (up to `usize::MAX`) matches every
/// flag with every event instead of overflowing.
pub fn match_flags(events: &[(usize, usize)], flags: &[usize], window: usize) -> (usize, usize) {
    let near = |(a, b): (usize, usize), f: usize| {
        f.saturating_add(window) >= a && f <= b.saturating_add(window)
    };
    let hit = events
        .iter()
        .filter(|&&e| flags.iter().any(|&f| near(e, f)))
        .count();
    let good = flags
        .iter()
        .filter(|&&f| events.iter().any(|&e| near(e, f)))
        .count();
    (hit, good)
}

/// Runs the diagnostic with the forward model of `loaded`, under its own surprise rule or
/// `rule`.
///
/// # Errors
/// [`Error::Config`] for zero episodes; arena and forward-model errors.
pub fn check(
    loaded: &mut Loaded<ArenaConfig>,
    episodes: usize,
    play: Play,
    window: usize,
    rule: Option<SurpriseConfig>,
) -> Result<SurpriseReport> {
    if !(1..=cwyc_core::experiment::eval::MAX_EPISODES).contains(&episodes) {
        return Err(Error::config(
            "episodes",
            format!(
                "must be in 1..={}, got {episodes}",
                cwyc_core::experiment::eval::MAX_EPISODES
            ),
        ));
    }
    if let Some(rule) = rule {
        if cwyc_core::forward_model::surprise::build(&rule)?.keeps_error_statistics()
            && !loaded.agent.forward_model.has_error_statistics()
        {
            return Err(Error::config(
                "surprise",
                "the run's forward model kept no all-time error statistics (it was trained with \
                 another surprise rule); `running_error` can only be checked on a run trained with it",
            ));
        }
        loaded.agent.forward_model.set_surprise_config(rule)?;
    }
    let loaded = &*loaded;
    let cfg = &loaded.config;
    let mut arena = Arena::new(cfg.env.clone())?;
    let names: Vec<String> = arena.tasks().iter().map(|t| t.name.clone()).collect();
    let k = names.len();
    let n = arena.obs_dim();
    let objects = cfg.env.objects.clone();
    let t_max = arena.episode_len();
    let pull = cfg.env.physics.pull_steps as usize;
    // The controllable object tasks the scripted play cycles through.
    let order: Vec<usize> = [ObjectKind::Heavy, ObjectKind::Unreliable, ObjectKind::Tool]
        .iter()
        .flat_map(|kind| {
            objects
                .iter()
                .enumerate()
                .filter(move |(_, o)| o.kind == *kind)
                .map(|(i, _)| i + 1)
        })
        .collect();
    let mut tasks: Vec<TaskSurprise> = vec![TaskSurprise::default(); k];
    for e in 0..episodes {
        let seed = derive_seed(cfg.seed, &[tag("surprise-check"), e as u64]);
        let mut rng = Rng::derive(cfg.seed, &[tag("surprise-check/act"), e as u64]);
        let task = if order.is_empty() {
            0
        } else {
            order[e % order.len()]
        };
        let mut obs = arena.reset(seed)?.to_vec();
        let goal = arena.goal(task).to_vec();
        let spec = arena.tasks()[task].clone();
        let mut rewards = Vec::with_capacity(t_max);
        let responsive: Vec<bool> = (0..objects.len()).map(|i| arena.is_responsive(i)).collect();
        let mut actions = Vec::with_capacity(t_max * ACTION_DIM);
        let mut events: Vec<Vec<(usize, usize)>> = vec![Vec::new(); k];
        let mut carried: Vec<Vec<(usize, usize)>> = vec![Vec::new(); k];
        // Per step and object: could it move at all during this transition?
        let mut immovable: Vec<Vec<bool>> = vec![Vec::with_capacity(t_max); k];
        let mut a = [0.0f32; 2];
        for t in 0..t_max {
            let held_before: Vec<bool> = (0..objects.len()).map(|i| arena.is_held(i)).collect();
            match play {
                Play::Scripted => a = scripted_action(&arena, task),
                Play::Random => {
                    if t % 10 == 0 {
                        a = [rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)];
                    }
                }
            }
            obs.extend_from_slice(arena.step(&a)?);
            actions.extend_from_slice(&a);
            rewards.push(spec.reward(&obs[(t + 1) * n..], &goal));
            for (i, o) in objects.iter().enumerate() {
                if !held_before[i] && arena.is_held(i) {
                    events[i + 1].push((t, t + pull));
                    events[0].push((t, t + pull));
                    for j in (0..objects.len()).filter(|&j| j != i && held_before[j]) {
                        carried[j + 1].push((t, t + pull));
                    }
                }
                let needs_missing = o
                    .needs
                    .as_ref()
                    .and_then(|name| cfg.env.object_index(name))
                    .is_some_and(|nd| !held_before[nd]);
                let locked = o.kind == ObjectKind::Static
                    || (o.kind == ObjectKind::Heavy && !held_before[i] && needs_missing)
                    || !responsive[i];
                immovable[i + 1].push(locked);
            }
            immovable[0].push(false);
        }
        // The episode as a rollout of `task` that never counted as solved (the scripted play
        // carries on to the time limit).
        let goal_dims = arena.tasks().iter().map(|t| t.goal_space.dim()).collect();
        let mut parts = RolloutParts::unsolved(task, &goal, goal_dims, obs, actions, rewards);
        parts.env_seed = seed;
        parts.solvable = (0..k).map(|i| arena.task_solvable(i)).collect();
        let rollout = Rollout::new(parts)?;
        let mask = loaded.agent.forward_model.surprise(&rollout)?;
        for (i, ts) in tasks.iter_mut().enumerate() {
            let flags: Vec<usize> = (0..t_max).filter(|&t| mask.get(t, i)).collect();
            let (hit, _) = match_flags(&events[i], &flags, window);
            let (carried_hit, _) = match_flags(&carried[i], &flags, window);
            let all: Vec<(usize, usize)> = events[i].iter().chain(&carried[i]).copied().collect();
            let (_, good) = match_flags(&all, &flags, window);
            ts.events += events[i].len();
            ts.events_flagged += hit;
            ts.carried_events += carried[i].len();
            ts.carried_flagged += carried_hit;
            ts.flags += flags.len();
            ts.flags_near_event += good;
            if i > 0 {
                ts.flags_while_immovable += flags.iter().filter(|&&t| immovable[i][t]).count();
            }
        }
    }
    for ts in &mut tasks {
        ts.recall = (ts.events > 0).then(|| ts.events_flagged as f64 / ts.events as f64);
        ts.precision = (ts.flags > 0).then(|| ts.flags_near_event as f64 / ts.flags as f64);
    }
    Ok(SurpriseReport {
        checkpoint: loaded.checkpoint.clone(),
        rule: loaded.agent.forward_model.surprise_config().clone(),
        env_steps: loaded.progress.env_steps,
        policy: play,
        episodes,
        window,
        tasks: names.into_iter().zip(tasks).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_match_events_within_the_window() {
        // Events at 10 and 50 (single steps); flags at 12 (near 10), 30 (noise), 52 and 53
        // (near 50), 54 (4 steps after 50: outside the window).
        let (hit, good) = match_flags(&[(10, 10), (50, 50)], &[12, 30, 52, 53, 54], 3);
        assert_eq!((hit, good), (2, 3));
        assert_eq!(
            match_flags(&[(10, 10), (50, 50)], &[12, 30, 52, 53], 1),
            (0, 0)
        );
        // An event lasting 10..=14 (a pull): a flag at 17 is within 3 of its end, 6 is not.
        assert_eq!(match_flags(&[(10, 14)], &[6, 17], 3), (1, 1));
        assert_eq!(match_flags(&[(10, 14)], &[7], 3), (1, 1));
        assert_eq!(match_flags(&[], &[5], 3), (0, 0));
        assert_eq!(match_flags(&[(5, 5)], &[], 3), (0, 0));
    }

    #[test]
    fn a_window_past_every_index_matches_everything() {
        // `cwyc surprise --window 18446744073709551614`: `f + window` must not wrap (or
        // overflow) into "nothing matches".
        let events = [(0, 0), (10, 14), (usize::MAX - 1, usize::MAX)];
        let flags = [0, 7, 1000, usize::MAX];
        for window in [usize::MAX - 1, usize::MAX] {
            assert_eq!(
                match_flags(&events, &flags, window),
                (3, 4),
                "window {window}"
            );
        }
        assert_eq!(match_flags(&[(1000, 1000)], &[0], usize::MAX - 1), (1, 1));
    }
}
