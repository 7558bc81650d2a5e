//! A hand-written controller that solves every controllable task of the arena.
//!
//! It exists to prove that the physics makes each task solvable (tests use it), and to render
//! meaningful episodes (`cwyc env render --policy scripted`). It reads ground truth from the
//! [`Arena`] (which objects are held and where everything is), so it is not a learning
//! baseline.
//!
//! For task `locomotion` it drives the agent to the goal (any goal: [`scripted_action_to`] takes
//! a subgoal, which is how the task chains of Algorithm 1 run with scripted low-level control). For an object's task it first
//! fetches what the object needs (the tool for the heavy object), then touches the object,
//! which attaches it, then carries it so that the object, not the agent, lands on the goal.
//! Motion is a PD controller on the agent position with gains scaled by the carried mass,
//! and a one-waypoint detour around the first solid obstacle on the straight path.

use cwyc_core::rollout::{ActRequest, Controller};
use cwyc_core::{Error, Rng};
use rapier2d::math::Vector;

use crate::arena::Arena;
use crate::config::ObjectKind;

/// The scripted controller as a low-level [`Controller`] of the agent's rollouts
/// ([`cwyc_core::Agent::rollout_with`]): for the active task it drives to the chain's (sub)goal
/// with [`scripted_action_to`], reading ground truth from the arena. It draws no randomness.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scripted;

impl Controller<Arena> for Scripted {
    fn act(&self, r: &ActRequest<'_, Arena>, _rng: &mut Rng) -> cwyc_core::Result<Vec<f32>> {
        if r.task >= r.env.tasks().len() || r.goal.len() != 2 {
            return Err(Error::Config {
                field: "policy".into(),
                reason: format!(
                    "the scripted controller needs a task of the arena with a 2-d position \
                     goal, got task {} with a {}-d goal",
                    r.task,
                    r.goal.len()
                ),
            });
        }
        Ok(scripted_action_to(r.env, r.task, [r.goal[0], r.goal[1]]).to_vec())
    }
}

/// Natural frequency of the PD controller, in rad/s.
const OMEGA: f32 = 0.7;

/// The scripted controller's action for `task` (an index into [`Arena::tasks`]) and the goal
/// the arena drew for it at reset, in the arena's current state.
pub fn scripted_action(arena: &Arena, task: usize) -> [f32; 2] {
    let goal = arena.goal(task);
    scripted_action_to(arena, task, [goal[0], goal[1]])
}

/// The scripted controller's action for `task` with goal `goal` (the task's goal-space
/// coordinates, e.g. a subgoal proposed in a task chain), in the arena's current state.
pub fn scripted_action_to(arena: &Arena, task: usize, goal: [f32; 2]) -> [f32; 2] {
    let cfg = arena.config();
    let p = v(arena.agent_position());
    let obs = arena.obs();
    let n = cfg.objects.len();
    let vel = Vector::new(obs[2 + 2 * n], obs[3 + 2 * n]);
    let goal = v(goal);

    // Where the agent should go, and which object (if any) it is trying to touch.
    let (target, approaching) = if task == 0 {
        (goal, None)
    } else {
        let o = task - 1;
        let needs = cfg.objects[o]
            .needs
            .as_ref()
            .and_then(|name| cfg.object_index(name));
        match needs {
            Some(nd) if !arena.is_held(nd) && !arena.is_held(o) => {
                (v(arena.object_position(nd)), Some(nd))
            }
            _ if arena.is_held(o) => (goal - (v(arena.object_position(o)) - p), None),
            _ => (v(arena.object_position(o)), Some(o)),
        }
    };

    // Detour around the first solid obstacle that blocks the straight path (not around one the
    // target lies at: a goal on an object means "go and touch it").
    let carry_extent = (0..n)
        .filter(|&i| arena.is_held(i))
        .map(|i| {
            (v(arena.object_position(i)) - p).length()
                + cfg.objects[i].half_size * std::f32::consts::SQRT_2
        })
        .fold(0.0f32, f32::max);
    let mut aim = target;
    let mut best = f32::INFINITY;
    for (i, oc) in cfg.objects.iter().enumerate() {
        if Some(i) == approaching || arena.is_held(i) || oc.kind == ObjectKind::Random {
            continue;
        }
        let c = v(arena.object_position(i));
        let clearance =
            cfg.agent.radius.max(carry_extent) + oc.half_size * std::f32::consts::SQRT_2 + 0.4;
        if (target - c).length() < clearance {
            continue;
        }
        let seg = target - p;
        let len = seg.length();
        if len < 1e-6 {
            continue;
        }
        let dir = seg / len;
        let along = (c - p).dot(dir);
        if along <= 0.0 || along >= len {
            continue;
        }
        let perp = (c - p) - dir * along;
        if perp.length() < clearance && along < best {
            best = along;
            // Pass on the side the agent is already on.
            let side = if perp.length() > 1e-6 {
                -perp / perp.length()
            } else {
                Vector::new(-dir.y, dir.x)
            };
            aim = c + side * (clearance + 0.3);
        }
    }

    // PD control with gains for the carried mass: x'' = (F_max / M) a.
    let mass = cfg.agent.mass
        + (0..n)
            .filter(|&i| arena.is_held(i))
            .map(|i| cfg.objects[i].mass)
            .sum::<f32>();
    let c = cfg.agent.max_force / mass;
    let (kp, kd) = (OMEGA * OMEGA / c, 2.0 * OMEGA / c);
    let a = (aim - p) * kp - vel * kd;
    [a.x.clamp(-1.0, 1.0), a.y.clamp(-1.0, 1.0)]
}

fn v(p: [f32; 2]) -> Vector {
    Vector::new(p[0], p[1])
}
