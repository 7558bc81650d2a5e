//! Small worlds of different scales for the hierarchy tests, each with a task that needs
//! another one first and ground-truth events of that need (`events`), for surprise recall and
//! precision against the world's own rules rather than the forward model.
//!
//! - [`PointMass`]: `[−1, 1]²`, a point agent (0.15 per step) and a box that moves with the
//!   agent on every step that starts with the agent within 0.15 of it (so, once touched, it
//!   keeps its offset and follows); 25-step episodes, δ 0.15. Tasks `reach`, `push`. Event:
//!   the box's first move.
//! - [`StickyKey`]: `[0, 20]²`, an agent (1.5 per step) and a key that sticks to it (sits on
//!   it) for the rest of the episode once the agent comes within 1.5 of it; 40-step episodes,
//!   δ 1.0. Tasks `agent`, `key`. Event: the step the key attaches.

#![allow(dead_code)]

use cwyc_core::env::{EnvSpec, Environment};
use cwyc_core::rng::tag;
use cwyc_core::{GoalSpace, Rng, Rollout, TaskSpec};

fn spec(
    coordinates: &[&str],
    lo: f32,
    hi: f32,
    tasks: &[(&str, [&str; 2])],
    delta: f32,
    episode_len: usize,
) -> EnvSpec {
    let coordinates: Vec<String> = coordinates.iter().map(|s| s.to_string()).collect();
    let tasks = tasks
        .iter()
        .map(|(name, dims)| TaskSpec {
            name: (*name).into(),
            goal_space: GoalSpace::resolve(dims, &coordinates).unwrap(),
            delta,
            hold_steps: 2,
        })
        .collect();
    EnvSpec {
        bounds: vec![[lo, hi]; coordinates.len()],
        coordinates,
        tasks,
        action_dim: 2,
        episode_len,
        step_seconds: 0.1,
    }
}

/// A world of these tests: an environment plus its ground-truth enabling events.
pub trait TestWorld: Environment + Send {
    /// A fresh world.
    fn make() -> Self;
    /// The task whose objects move only after another task acted (push, key).
    const ENABLED: usize;
    /// The task that enables it (reach, agent).
    const ENABLER: usize;
    /// The steps `t` (transitions `o_t → o_{t+1}`) of `rollout` at which the enabling
    /// interaction happens, from the world's rules.
    fn events(rollout: &Rollout) -> Vec<usize>;
    /// Puts the agent (coordinates 0–1) at `offset` from the enabled task's object
    /// (coordinates 2–3), as a hand-over leaves it, before the first step of an episode;
    /// returns the observation.
    fn place_agent_at_object(&mut self, offset: [f32; 2]) -> [f32; 4];
}

/// See the module docs.
pub struct PointMass {
    /// Public so that a test can break the layout.
    pub spec: EnvSpec,
    obs: [f32; 4],
    goals: [f32; 4],
}

impl PointMass {
    pub const EDGE: f32 = 1.0;
    pub const SPEED: f32 = 0.15;
    /// The distance within which a step that starts there moves the box with the agent.
    ///
    /// Contact is judged at the step's start. Judged at its end (the earlier rule), the box
    /// followed only moves `a` with `‖d + a‖ ≤ 0.15` for the agent's offset `d` from the box,
    /// so a full step in most directions left it behind and SAC's exploration alone lost the
    /// contact: the push learner by itself, starting in contact (`diagnose_push_alone`),
    /// succeeded in 0.03–0.12 of its episodes over 4·10⁴ steps and its mode in 0.3–0.6 (on an
    /// end-of-episode success rule), and even the crafted baseline (true graph, ideal
    /// subgoals) left the box where it was (box-to-goal gain after the hand-over
    /// −0.004 ± 0.023 over 7.6·10⁴ steps). With the contact judged at the start, the same
    /// learner succeeds in 0.84 of its episodes after 5·10³ steps and 0.98–1.00 after 10⁴ (the
    /// agent's "reached, then held").
    pub const CONTACT: f32 = 0.15;
    /// As core's `point_mass.rs`.
    pub const EPISODE: usize = 25;

    /// The observation.
    pub fn obs(&self) -> [f32; 4] {
        self.obs
    }
}

impl TestWorld for PointMass {
    const ENABLED: usize = 1;
    const ENABLER: usize = 0;

    fn make() -> Self {
        Self {
            spec: spec(
                &["agent.x", "agent.y", "box.x", "box.y"],
                -Self::EDGE,
                Self::EDGE,
                &[
                    ("reach", ["agent.x", "agent.y"]),
                    ("push", ["box.x", "box.y"]),
                ],
                0.15,
                Self::EPISODE,
            ),
            obs: [0.0; 4],
            goals: [0.0; 4],
        }
    }

    fn place_agent_at_object(&mut self, offset: [f32; 2]) -> [f32; 4] {
        self.obs[0] = (self.obs[2] + offset[0]).clamp(-Self::EDGE, Self::EDGE);
        self.obs[1] = (self.obs[3] + offset[1]).clamp(-Self::EDGE, Self::EDGE);
        self.obs
    }

    fn events(r: &Rollout) -> Vec<usize> {
        // Once touched the box keeps its offset and follows for the rest of the episode (it
        // stops only when the agent does): its first move.
        (0..r.len())
            .find(|&t| r.obs(t)[2..4] != r.obs(t + 1)[2..4])
            .into_iter()
            .collect()
    }
}

impl Environment for PointMass {
    /// The observation.
    type Frame = [f32; 4];

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> cwyc_core::Result<&[f32]> {
        let mut rng = Rng::derive(seed, &[tag("point-mass/reset")]);
        for v in self.obs.iter_mut().chain(self.goals.iter_mut()) {
            *v = rng.uniform_range(-0.8, 0.8);
        }
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f32]) -> cwyc_core::Result<&[f32]> {
        let clamp = |v: f32| v.clamp(-Self::EDGE, Self::EDGE);
        let (ax, ay) = (
            clamp(self.obs[0] + Self::SPEED * action[0].clamp(-1.0, 1.0)),
            clamp(self.obs[1] + Self::SPEED * action[1].clamp(-1.0, 1.0)),
        );
        let touching = ((self.obs[0] - self.obs[2]).powi(2) + (self.obs[1] - self.obs[3]).powi(2))
            .sqrt()
            <= Self::CONTACT;
        if touching {
            self.obs[2] = clamp(self.obs[2] + (ax - self.obs[0]));
            self.obs[3] = clamp(self.obs[3] + (ay - self.obs[1]));
        }
        self.obs[0] = ax;
        self.obs[1] = ay;
        Ok(&self.obs)
    }

    fn goal(&self, task: usize) -> &[f32] {
        &self.goals[2 * task..2 * task + 2]
    }

    fn frame(&self, _: u64) -> [f32; 4] {
        self.obs
    }
}

/// See the module docs. Observation `(agent.x, agent.y, key.x, key.y)`.
pub struct StickyKey {
    spec: EnvSpec,
    obs: [f32; 4],
    goals: [f32; 4],
    held: bool,
}

impl StickyKey {
    pub const SIZE: f32 = 20.0;
    pub const SPEED: f32 = 1.5;
    pub const CONTACT: f32 = 1.5;
}

impl TestWorld for StickyKey {
    const ENABLED: usize = 1;
    const ENABLER: usize = 0;

    fn make() -> Self {
        Self {
            spec: spec(
                &["agent.x", "agent.y", "key.x", "key.y"],
                0.0,
                Self::SIZE,
                &[
                    ("agent", ["agent.x", "agent.y"]),
                    ("key", ["key.x", "key.y"]),
                ],
                1.0,
                40,
            ),
            obs: [0.0; 4],
            goals: [0.0; 4],
            held: false,
        }
    }

    fn place_agent_at_object(&mut self, offset: [f32; 2]) -> [f32; 4] {
        self.obs[0] = (self.obs[2] + offset[0]).clamp(0.0, Self::SIZE);
        self.obs[1] = (self.obs[3] + offset[1]).clamp(0.0, Self::SIZE);
        self.obs
    }

    fn events(r: &Rollout) -> Vec<usize> {
        // The key rests until it attaches, then moves with the agent: its first move.
        (0..r.len())
            .find(|&t| r.obs(t)[2..4] != r.obs(t + 1)[2..4])
            .into_iter()
            .collect()
    }
}

impl Environment for StickyKey {
    type Frame = ();

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> cwyc_core::Result<&[f32]> {
        let mut rng = Rng::derive(seed, &[tag("sticky-key/reset")]);
        for v in self.obs.iter_mut().chain(self.goals.iter_mut()) {
            *v = rng.uniform_range(2.0, Self::SIZE - 2.0);
        }
        self.held = false;
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f32]) -> cwyc_core::Result<&[f32]> {
        let clamp = |v: f32| v.clamp(0.0, Self::SIZE);
        let (ax, ay) = (
            clamp(self.obs[0] + Self::SPEED * action[0].clamp(-1.0, 1.0)),
            clamp(self.obs[1] + Self::SPEED * action[1].clamp(-1.0, 1.0)),
        );
        self.obs[0] = ax;
        self.obs[1] = ay;
        if !self.held
            && ((ax - self.obs[2]).powi(2) + (ay - self.obs[3]).powi(2)).sqrt() <= Self::CONTACT
        {
            self.held = true;
        }
        if self.held {
            // Stuck: the key sits on the agent from the step it is touched on, so whether it
            // is held can be read from the state (distance 0; a loose key is never within
            // the contact distance after a step).
            self.obs[2] = ax;
            self.obs[3] = ay;
        }
        Ok(&self.obs)
    }

    fn goal(&self, task: usize) -> &[f32] {
        &self.goals[2 * task..2 * task + 2]
    }

    fn frame(&self, _: u64) {}
}

/// Surprise against the ground truth over some rollouts, for the enabled task.
#[derive(Clone, Copy, Debug, Default)]
pub struct SurpriseScore {
    pub events: usize,
    pub events_flagged: usize,
    pub flags: usize,
    pub flags_near_event: usize,
    /// Flags more than the window after the rollout's first event (a carried object).
    pub flags_after: usize,
}

impl SurpriseScore {
    pub fn add<W: TestWorld>(&mut self, r: &Rollout, window: usize) {
        let events = W::events(r);
        let s = r.surprise();
        let near = |t: usize, e: usize| t.abs_diff(e) <= window;
        for &e in &events {
            self.events += 1;
            let lo = e.saturating_sub(window);
            let hi = (e + window + 1).min(r.len());
            self.events_flagged += usize::from(s.any_in(W::ENABLED, lo..hi));
        }
        for t in 0..r.len() {
            if s.get(t, W::ENABLED) {
                self.flags += 1;
                let near_one = events.iter().any(|&e| near(t, e));
                self.flags_near_event += usize::from(near_one);
                self.flags_after +=
                    usize::from(!near_one && events.first().is_some_and(|&e| t > e + window));
            }
        }
    }

    pub fn recall(&self) -> Option<f64> {
        (self.events > 0).then(|| self.events_flagged as f64 / self.events as f64)
    }

    pub fn precision(&self) -> Option<f64> {
        (self.flags > 0).then(|| self.flags_near_event as f64 / self.flags as f64)
    }
}
