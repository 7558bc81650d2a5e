//! The arena: a rapier2d world with the agent, objects, ground friction and possession joints.
//!
//! # Physics (paper Suppl. C)
//! Top-down, no gravity in the plane. The agent is a ball driven by a force `(F_x, F_y)`
//! (Eq. S11), each component clipped to `[-1, 1]` and scaled by `agent.max_force`. One env
//! step is one rapier pipeline call of `physics.dt` seconds with `physics.substeps` solver
//! substeps (the original ran 5 MuJoCo steps of 0.01 s per env step).
//!
//! * **Ground friction.** Every free dynamic body (the agent, tools, held objects) feels
//!   Coulomb friction with the ground, `|F| ≤ μ m g`, opposing its motion, plus viscous drag
//!   (`physics.linear_damping`). Friction is applied as a force for the whole step, computed
//!   from the velocity the body would have without it and clamped so it can stop a body but
//!   never reverse it; a body at rest stays at rest while the applied force is below `μ m g`
//!   (static friction). Contacts between bodies and with walls have their own Coulomb
//!   friction (`physics.contact_friction`).
//! * **Possession by joints.** When the agent touches a pickable object (a gap of at most
//!   `physics.touch_distance`), a rapier fixed joint attaches it. The joint's anchor starts at
//!   the offset where the object was touched and shrinks linearly to zero over
//!   `physics.pull_steps` env steps, so the joint force pulls the object in; from then on the
//!   object is carried at the agent's centre (as in the original, where a held object was
//!   placed on the agent). It moves physically with the agent: its mass and ground friction
//!   load the agent, scaled by `physics.held_mass_fraction` (default 0.01, close to the
//!   original, whose held objects cost nothing; 1 is fully physical). A held object collides only with the walls: not with the agent it sits
//!   on, not with other held objects, and not with free objects (the original's held objects
//!   collided with nothing), so carrying the tool does not keep the agent from touching the
//!   next object. Its possession flag `p^i` is 1 while it is held. Nothing is released before
//!   the next reset (as in the original).
//! * **Object kinds.** *static*: a fixed body. *tool*: dynamic, attaches at the first touch.
//!   *heavy*: its translation is locked (no push, however hard, moves it) until it is touched
//!   by the agent while the object it `needs` is held; then it is unlocked, attached and
//!   pulled in like any other, so it ends up on the tool. *unreliable*: at reset it is drawn responsive with probability
//!   `p_responsive`; responsive, it behaves like a tool; otherwise it is locked in place and
//!   never attaches. Nothing in the observation shows which until it is touched.
//!   *random*: a dynamic body tied to its spawn point by a weak spring with damping and kicked
//!   by random velocity impulses every step (the original's MuJoCo parameters); it collides
//!   only with walls, so the agent can neither hold nor push it.
//!
//! # Reproducibility
//! [`Arena::reset`] rebuilds the rapier world from the config in a fixed order, so an episode
//! depends only on its seed, never on earlier episodes. The start arrangement, goals and the
//! unreliable draw come from one seeded stream, the random walk from another.

use rapier2d::prelude::*;

use cwyc_core::env::{EnvSpec, Environment};
use cwyc_core::rng::{Rng, tag};
use cwyc_core::task::{GoalSpace, TaskSpec};

use crate::config::{ArenaConfig, ObjectConfig, ObjectKind, PhysicsConfig};
use crate::error::{ArenaError, Result};

/// Dimension of the action `(F_x, F_y)` (Eq. S11).
pub const ACTION_DIM: usize = 2;

const MAX_SPAWN_ATTEMPTS: usize = 10_000;

const G_WALL: Group = Group::GROUP_1;
const G_AGENT: Group = Group::GROUP_2;
const G_OBJECT: Group = Group::GROUP_3;
const G_HELD: Group = Group::GROUP_4;
const G_RANDOM: Group = Group::GROUP_5;

fn groups(kind: Role) -> InteractionGroups {
    let (member, filter) = match kind {
        Role::Wall => (G_WALL, Group::ALL),
        Role::Agent => (G_AGENT, G_WALL | G_OBJECT),
        Role::Object => (G_OBJECT, G_WALL | G_AGENT | G_OBJECT | G_HELD),
        Role::Held => (G_HELD, G_WALL),
        Role::Random => (G_RANDOM, G_WALL),
    };
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

#[derive(Clone, Copy)]
enum Role {
    Wall,
    Agent,
    Object,
    Held,
    Random,
}

/// The rapier state of one episode.
struct World {
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
}

impl World {
    fn new(dt: f32, substeps: usize) -> Self {
        // Collision detection runs once per env step (one pipeline call of 0.05 s), so contacts
        // must be predicted a whole step ahead: at the top speed of about 6 m/s a body moves
        // 0.3 m per step, and rapier's default prediction distance (0.02) let the agent sink
        // 5 cm into a wall on impact. Predictive contacts apply no force until bodies touch.
        let params = IntegrationParameters {
            dt,
            num_solver_iterations: substeps,
            normalized_prediction_distance: 0.4,
            ..Default::default()
        };
        Self {
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
        }
    }

    fn step(&mut self) {
        self.pipeline.step(
            Vector::ZERO,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }
}

/// Per-episode state of one object.
struct Object {
    kind: ObjectKind,
    half_size: f32,
    mass: f32,
    body: RigidBodyHandle,
    collider: ColliderHandle,
    /// Index of the object a heavy object needs.
    needs: Option<usize>,
    /// Drawn at reset; only `false` for an unresponsive unreliable object.
    responsive: bool,
    held: bool,
    anchor: Vector,
    /// The possession joint and the offset (object − agent) it was attached at.
    joint: Option<(ImpulseJointHandle, Vector)>,
    /// Env steps since the object was attached.
    held_steps: u32,
}

/// The tool-use arena. See the [module docs](self) for the physics.
pub struct Arena {
    config: ArenaConfig,
    spec: EnvSpec,
    world: World,
    agent: RigidBodyHandle,
    objects: Vec<Object>,
    obs: Vec<f32>,
    goals: Vec<f32>,
    walk_rng: Rng,
    seed: u64,
    t: usize,
}

/// The coordinate names of an arena's observation, in order (Sec. 3.1):
/// `agent.x, agent.y, <o>.x, <o>.y, …, agent.vx, agent.vy, <o>.held, …`.
pub fn coordinate_names(config: &ArenaConfig) -> Vec<String> {
    let mut names = vec!["agent.x".to_string(), "agent.y".to_string()];
    for o in &config.objects {
        names.push(format!("{}.x", o.name));
        names.push(format!("{}.y", o.name));
    }
    names.push("agent.vx".into());
    names.push("agent.vy".into());
    for o in &config.objects {
        names.push(format!("{}.held", o.name));
    }
    names
}

/// The tasks of an arena (Suppl. A.1): `locomotion` (goal space `agent.x, agent.y`), then one
/// task per object, named after it, with goal space `<o>.x, <o>.y`.
pub fn task_specs(config: &ArenaConfig) -> Vec<TaskSpec> {
    let names = coordinate_names(config);
    let mk = |task: &str, entity: &str| TaskSpec {
        name: task.to_string(),
        goal_space: GoalSpace::resolve(&[&format!("{entity}.x"), &format!("{entity}.y")], &names)
            .expect("invariant: every entity has x and y coordinates"),
        delta: config.tasks.delta,
        hold_steps: config.tasks.hold_steps,
    };
    std::iter::once(mk("locomotion", "agent"))
        .chain(config.objects.iter().map(|o| mk(&o.name, &o.name)))
        .collect()
}

/// The arena's facts for the agent ([`cwyc_core::Environment::spec`]): the coordinates of
/// [`coordinate_names`], positions within `±half_size` and everything else unbounded, the
/// tasks of [`task_specs`], the force action of [`ACTION_DIM`] components, `T_T =
/// episode_len` and `physics.dt` seconds per step.
pub fn env_spec(config: &ArenaConfig) -> EnvSpec {
    let coordinates = coordinate_names(config);
    let e = config.half_size;
    let bounds = coordinates
        .iter()
        .map(|n| {
            if n.ends_with(".x") || n.ends_with(".y") {
                [-e, e]
            } else {
                [f32::NEG_INFINITY, f32::INFINITY]
            }
        })
        .collect();
    EnvSpec {
        coordinates,
        bounds,
        tasks: task_specs(config),
        action_dim: ACTION_DIM,
        episode_len: config.episode_len,
        step_seconds: config.physics.dt,
    }
}

fn clip_unit(x: f32) -> f32 {
    x.clamp(-1.0, 1.0)
}

/// Gap between a ball (centre `p`, radius `r`) and an axis-aligned square (centre `c`, half
/// side `h`); negative when they overlap.
fn ball_box_gap(p: Vector, r: f32, c: Vector, h: f32) -> f32 {
    let dx = ((p.x - c.x).abs() - h).max(0.0);
    let dy = ((p.y - c.y).abs() - h).max(0.0);
    (dx * dx + dy * dy).sqrt() - r
}

impl Arena {
    /// Builds an arena from a validated config and resets it with seed 0.
    ///
    /// # Errors
    /// [`ArenaError::Config`] if the config is invalid, [`ArenaError::Spawn`] if no start
    /// arrangement can be sampled.
    pub fn new(config: ArenaConfig) -> Result<Self> {
        config.validate()?;
        let spec = env_spec(&config);
        let mut arena = Self {
            obs: vec![0.0; spec.obs_dim()],
            goals: vec![0.0; 2 * spec.tasks.len()],
            spec,
            world: World::new(config.physics.dt, config.physics.substeps),
            agent: RigidBodyHandle::invalid(),
            objects: Vec::new(),
            walk_rng: Rng::seed_from_u64(0),
            seed: 0,
            t: 0,
            config,
        };
        arena.reset(0)?;
        Ok(arena)
    }

    /// Builds an arena from a preset name (see [`crate::config::ARENA_PRESETS`]).
    ///
    /// # Errors
    /// As [`ArenaConfig::preset`] and [`Arena::new`].
    pub fn from_preset(name: &str) -> Result<Self> {
        Self::new(ArenaConfig::preset(name)?)
    }

    /// The config the arena was built from.
    pub fn config(&self) -> &ArenaConfig {
        &self.config
    }

    /// The name of every observation coordinate, in order.
    pub fn coordinate_names(&self) -> &[String] {
        &self.spec.coordinates
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.spec.obs_dim()
    }

    /// The tasks defined on this arena (locomotion first, then one per object).
    pub fn tasks(&self) -> &[TaskSpec] {
        &self.spec.tasks
    }

    /// Index of the task called `name`.
    ///
    /// # Errors
    /// [`ArenaError::UnknownTask`] listing the tasks that exist.
    pub fn task_index(&self, name: &str) -> Result<usize> {
        self.spec
            .tasks
            .iter()
            .position(|t| t.name == name)
            .ok_or_else(|| ArenaError::UnknownTask {
                name: name.to_string(),
                known: self
                    .spec
                    .tasks
                    .iter()
                    .map(|t| t.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// The current observation.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// The goal of task `task` drawn at the last reset (2 numbers: x, y).
    ///
    /// # Panics
    /// If `task >= self.tasks().len()`.
    pub fn goal(&self, task: usize) -> &[f32] {
        &self.goals[2 * task..2 * task + 2]
    }

    /// All goals, `2 × n_tasks` numbers in task order.
    pub fn goals(&self) -> &[f32] {
        &self.goals
    }

    /// Steps taken since the last reset.
    pub fn steps(&self) -> usize {
        self.t
    }

    /// The seed of the current episode.
    pub fn episode_seed(&self) -> u64 {
        self.seed
    }

    /// Maximal rollout length T_T (the env itself never ends an episode).
    pub fn episode_len(&self) -> usize {
        self.config.episode_len
    }

    /// Whether object `i` responds this episode (`false` only for an unresponsive unreliable
    /// object). This is ground truth for tests and analysis; it is not in the observation.
    pub fn is_responsive(&self, i: usize) -> bool {
        self.objects[i].responsive
    }

    /// Whether object `i` is held.
    pub fn is_held(&self, i: usize) -> bool {
        self.objects[i].held
    }

    /// Position of object `i`.
    pub fn object_position(&self, i: usize) -> [f32; 2] {
        let t = self.world.bodies[self.objects[i].body].translation();
        [t.x, t.y]
    }

    /// Position of the agent.
    pub fn agent_position(&self) -> [f32; 2] {
        let t = self.world.bodies[self.agent].translation();
        [t.x, t.y]
    }

    /// Starts a new episode: rebuilds the world, samples a random arrangement, the
    /// unreliable objects' responsiveness and one goal per task from `seed`.
    ///
    /// # Errors
    /// [`ArenaError::Spawn`] if rejection sampling fails (only for very crowded configs).
    pub fn reset(&mut self, seed: u64) -> Result<&[f32]> {
        // Every random draw of the start comes from one stream, always in this order: the
        // agent's start, the sampled object positions, the unreliable objects'
        // responsiveness, the goals.
        let mut rng = Rng::derive(seed, &[tag("arena/reset")]);
        let start = self.sample_agent_start(&mut rng);
        let positions = self.sample_object_positions(&mut rng)?;
        let responsive = self.draw_responsiveness(&mut rng);
        let goals = self.sample_goals(&mut rng, &positions)?;

        // A fresh rapier world, filled always in this order: walls, agent, objects.
        let phys = &self.config.physics;
        let mut world = World::new(phys.dt, phys.substeps);
        self.insert_walls(&mut world);
        let agent = self.insert_agent(&mut world, start);
        let objects = self.insert_objects(&mut world, &positions, &responsive);

        self.begin_episode(seed, world, agent, objects, goals);
        Ok(&self.obs)
    }

    /// The agent's start: uniform in the square of half extent `agent.start_half_extent`.
    fn sample_agent_start(&self, rng: &mut Rng) -> Vector {
        let s = self.config.agent.start_half_extent;
        Vector::new(rng.uniform_range(-s, s), rng.uniform_range(-s, s))
    }

    /// Every object's start position, in config order: fixed positions as given, the others
    /// by rejection sampling on the spawn ring, at least `spawn.min_separation` from every
    /// fixed object and every object sampled before.
    fn sample_object_positions(&self, rng: &mut Rng) -> Result<Vec<Vector>> {
        let cfg = &self.config;
        let mut placed: Vec<(Vector, f32)> = Vec::with_capacity(cfg.objects.len());
        for o in cfg.objects.iter().filter(|o| o.position.is_some()) {
            let [x, y] = o.position.expect("filtered");
            placed.push((Vector::new(x, y), o.half_size));
        }
        let mut positions = Vec::with_capacity(cfg.objects.len());
        for o in &cfg.objects {
            let p = match o.position {
                Some([x, y]) => Vector::new(x, y),
                None => {
                    let p = sample_ring(
                        rng,
                        cfg.spawn.min_radius,
                        cfg.spawn.max_radius,
                        MAX_SPAWN_ATTEMPTS,
                        |p| {
                            placed
                                .iter()
                                .all(|(q, _)| (p - *q).length() >= cfg.spawn.min_separation)
                        },
                    )
                    .ok_or_else(|| ArenaError::Spawn {
                        what: format!("object `{}`", o.name),
                        attempts: MAX_SPAWN_ATTEMPTS,
                    })?;
                    placed.push((p, o.half_size));
                    p
                }
            };
            positions.push(p);
        }
        Ok(positions)
    }

    /// Whether each object responds this episode, in config order: an unreliable object is
    /// responsive with probability `p_responsive` (one draw each), every other object always.
    fn draw_responsiveness(&self, rng: &mut Rng) -> Vec<bool> {
        self.config
            .objects
            .iter()
            .map(|o| o.kind != ObjectKind::Unreliable || rng.bernoulli(o.responsive_probability()))
            .collect()
    }

    /// One goal per task, in task order, as `[x0, y0, x1, y1, …]`: rejection sampling on the
    /// goal ring, away from every object and from earlier goals (`docs/original.md` §4).
    fn sample_goals(&self, rng: &mut Rng, positions: &[Vector]) -> Result<Vec<f32>> {
        let cfg = &self.config;
        let mut goals = Vec::with_capacity(2 * self.spec.tasks.len());
        let mut taken: Vec<Vector> = Vec::with_capacity(self.spec.tasks.len());
        for task in &self.spec.tasks {
            let g = sample_ring(
                rng,
                cfg.goals.min_radius,
                cfg.goals.max_radius,
                MAX_SPAWN_ATTEMPTS,
                |p| {
                    positions
                        .iter()
                        .chain(&taken)
                        .all(|q| (p - *q).length() >= cfg.goals.min_separation)
                },
            )
            .ok_or_else(|| ArenaError::Spawn {
                what: format!("the goal of task `{}`", task.name),
                attempts: MAX_SPAWN_ATTEMPTS,
            })?;
            taken.push(g);
            goals.extend_from_slice(&[g.x, g.y]);
        }
        Ok(goals)
    }

    /// Walls: one fixed body with four cuboids, inner faces at ±half_size.
    fn insert_walls(&self, world: &mut World) {
        let cfg = &self.config;
        let phys = &cfg.physics;
        let (e, th) = (cfg.half_size, cfg.wall_thickness);
        let walls = world.bodies.insert(RigidBodyBuilder::fixed());
        for (x, y, hx, hy) in [
            (0.0, e + th / 2.0, e + th, th / 2.0),
            (0.0, -e - th / 2.0, e + th, th / 2.0),
            (e + th / 2.0, 0.0, th / 2.0, e + th),
            (-e - th / 2.0, 0.0, th / 2.0, e + th),
        ] {
            world.colliders.insert_with_parent(
                ColliderBuilder::cuboid(hx, hy)
                    .translation(Vector::new(x, y))
                    .friction(phys.contact_friction)
                    .restitution(phys.restitution)
                    .collision_groups(groups(Role::Wall)),
                walls,
                &mut world.bodies,
            );
        }
    }

    /// The agent: a dynamic ball at `start`, its body and then its collider.
    fn insert_agent(&self, world: &mut World, start: Vector) -> RigidBodyHandle {
        let cfg = &self.config;
        let phys = &cfg.physics;
        let agent = world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(start)
                .lock_rotations()
                .can_sleep(false)
                .ccd_enabled(true)
                .linear_damping(phys.linear_damping),
        );
        world.colliders.insert_with_parent(
            ColliderBuilder::ball(cfg.agent.radius)
                .mass(cfg.agent.mass)
                .friction(phys.contact_friction)
                .restitution(phys.restitution)
                .collision_groups(groups(Role::Agent)),
            agent,
            &mut world.bodies,
        );
        agent
    }

    /// The objects in config order, each its body and then its collider, with their
    /// per-episode state (nothing held).
    fn insert_objects(
        &self,
        world: &mut World,
        positions: &[Vector],
        responsive: &[bool],
    ) -> Vec<Object> {
        let cfg = &self.config;
        let phys = &cfg.physics;
        let mut objects = Vec::with_capacity(cfg.objects.len());
        for ((o, &p), &responsive) in cfg.objects.iter().zip(positions).zip(responsive) {
            let (builder, role) = object_body(o, responsive, phys);
            let body = world
                .bodies
                .insert(builder.translation(p).lock_rotations().can_sleep(false));
            let collider = world.colliders.insert_with_parent(
                ColliderBuilder::cuboid(o.half_size, o.half_size)
                    .mass(o.mass)
                    .friction(phys.contact_friction)
                    .restitution(phys.restitution)
                    .collision_groups(groups(role)),
                body,
                &mut world.bodies,
            );
            objects.push(Object {
                kind: o.kind,
                half_size: o.half_size,
                mass: o.mass,
                body,
                collider,
                needs: o.needs.as_ref().and_then(|n| cfg.object_index(n)),
                responsive,
                held: false,
                anchor: p,
                joint: None,
                held_steps: 0,
            });
        }
        objects
    }

    /// Installs a freshly built episode and writes its first observation.
    fn begin_episode(
        &mut self,
        seed: u64,
        world: World,
        agent: RigidBodyHandle,
        objects: Vec<Object>,
        goals: Vec<f32>,
    ) {
        self.world = world;
        self.agent = agent;
        self.objects = objects;
        self.goals = goals;
        self.walk_rng = Rng::derive(seed, &[tag("arena/walk")]);
        self.seed = seed;
        self.t = 0;
        self.write_obs();
    }

    /// Checks an action without changing anything.
    ///
    /// # Errors
    /// [`ArenaError::ActionLength`] or [`ArenaError::NonFiniteAction`].
    pub fn check_action(action: &[f32]) -> Result<()> {
        if action.len() != ACTION_DIM {
            return Err(ArenaError::ActionLength {
                expected: ACTION_DIM,
                got: action.len(),
            });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ArenaError::NonFiniteAction { index, value });
        }
        Ok(())
    }

    /// Applies the force `(F_x, F_y)` (each component clipped to `[-1, 1]`, Eq. S11) for one
    /// env step and returns the new observation.
    ///
    /// # Errors
    /// [`ArenaError::ActionLength`] or [`ArenaError::NonFiniteAction`]; the world is unchanged
    /// after a rejected action.
    pub fn step(&mut self, action: &[f32]) -> Result<&[f32]> {
        Self::check_action(action)?;
        let cfg = &self.config;
        let phys = &cfg.physics;
        let dt = phys.dt;
        let mu_g = phys.ground_friction * phys.gravity;
        let force = Vector::new(clip_unit(action[0]), clip_unit(action[1])) * cfg.agent.max_force;

        // Forces for this step: thrust and ground friction on the agent, ground friction on
        // free and held objects, the spring on random objects.
        {
            let b = &mut self.world.bodies[self.agent];
            let f = force + ground_friction(b.linvel(), force, cfg.agent.mass, mu_g, dt);
            b.reset_forces(false);
            b.add_force(f, true);
        }
        for o in &self.objects {
            let b = &mut self.world.bodies[o.body];
            b.reset_forces(false);
            match o.kind {
                ObjectKind::Random | ObjectKind::Static => {}
                _ if b.is_translation_locked() => {}
                _ => {
                    let m = if o.held {
                        o.mass * phys.held_mass_fraction
                    } else {
                        o.mass
                    };
                    let f = ground_friction(b.linvel(), Vector::ZERO, m, mu_g, dt);
                    b.add_force(f, true);
                }
            }
        }
        for (o, oc) in self.objects.iter().zip(&cfg.objects) {
            if o.kind == ObjectKind::Random {
                let walk = oc.walk_or_default();
                let b = &mut self.world.bodies[o.body];
                let spring = (o.anchor - b.translation()) * walk.stiffness;
                b.add_force(spring, true);
            }
        }

        self.pull_held();
        self.world.step();

        // Random walk kicks (the original's ±0.01 m/s per axis, from the env's own stream).
        let cfg = &self.config;
        for (o, oc) in self.objects.iter().zip(&cfg.objects) {
            if o.kind == ObjectKind::Random {
                let kick = oc.walk_or_default().kick;
                let sx = if self.walk_rng.bernoulli(0.5) {
                    kick
                } else {
                    -kick
                };
                let sy = if self.walk_rng.bernoulli(0.5) {
                    kick
                } else {
                    -kick
                };
                let b = &mut self.world.bodies[o.body];
                let v = b.linvel() + Vector::new(sx, sy);
                b.set_linvel(v, true);
            }
        }

        self.update_possession();
        self.t += 1;
        self.write_obs();
        Ok(&self.obs)
    }

    /// Attaches every pickable object the agent touches (a heavy object only while the object
    /// it needs is held).
    fn update_possession(&mut self) {
        let touch = self.config.physics.touch_distance;
        let radius = self.config.agent.radius;
        let agent_pos = self.world.bodies[self.agent].translation();
        for i in 0..self.objects.len() {
            let o = &self.objects[i];
            if o.held || !o.responsive || matches!(o.kind, ObjectKind::Static | ObjectKind::Random)
            {
                continue;
            }
            if let Some(n) = o.needs
                && !self.objects[n].held
            {
                continue;
            }
            let pos = self.world.bodies[o.body].translation();
            if ball_box_gap(agent_pos, radius, pos, o.half_size) <= touch {
                self.attach(i, agent_pos, pos);
            }
        }
    }

    fn attach(&mut self, i: usize, agent_pos: Vector, pos: Vector) {
        let (body, collider) = (self.objects[i].body, self.objects[i].collider);
        let b = &mut self.world.bodies[body];
        b.lock_translations(false, true);
        // Start the object at the agent's velocity so the joint does not have to yank it.
        let v = self.world.bodies[self.agent].linvel();
        self.world.bodies[body].set_linvel(v, true);
        self.world.colliders[collider].set_collision_groups(groups(Role::Held));
        let fraction = self.config.physics.held_mass_fraction;
        if fraction != 1.0 {
            let m = self.objects[i].mass * fraction;
            self.world.colliders[collider].set_mass(m);
        }
        let offset = pos - agent_pos;
        let first = if self.config.physics.pull_steps == 0 {
            Vector::ZERO
        } else {
            offset
        };
        let joint = FixedJointBuilder::new()
            .local_anchor1(first)
            .local_anchor2(Vector::ZERO)
            .contacts_enabled(false);
        let handle = self.world.joints.insert(self.agent, body, joint, true);
        let o = &mut self.objects[i];
        o.held = true;
        o.joint = Some((handle, offset));
        o.held_steps = 0;
    }

    /// Moves the anchor of every joint still pulling its object in one step closer to the
    /// agent's centre (linear over `physics.pull_steps` steps; see the module docs).
    fn pull_held(&mut self) {
        let pull = self.config.physics.pull_steps;
        // An anchor set here is in force for the whole step that follows.
        for o in &mut self.objects {
            let Some((handle, offset)) = o.joint else {
                continue;
            };
            if o.held_steps < pull {
                o.held_steps += 1;
                let left = (pull - o.held_steps) as f32 / pull as f32;
                if let Some(j) = self.world.joints.get_mut(handle, true) {
                    j.data.set_local_anchor1(offset * left);
                }
            }
        }
    }

    fn write_obs(&mut self) {
        let n = self.objects.len();
        let a = &self.world.bodies[self.agent];
        let (p, v) = (a.translation(), a.linvel());
        self.obs[0] = p.x;
        self.obs[1] = p.y;
        for (i, o) in self.objects.iter().enumerate() {
            let t = self.world.bodies[o.body].translation();
            self.obs[2 + 2 * i] = t.x;
            self.obs[3 + 2 * i] = t.y;
            self.obs[4 + 2 * n + i] = if o.held { 1.0 } else { 0.0 };
        }
        self.obs[2 + 2 * n] = v.x;
        self.obs[3 + 2 * n] = v.y;
    }
}

/// Ground friction force on a body of mass `m` moving at `v` under an applied force `f` for a
/// step of `dt` (Coulomb, `|F| ≤ μ m g`): it removes at most `μ g dt` of speed from the
/// velocity the body would reach without friction, and stops it rather than reversing it.
fn ground_friction(v: Vector, f: Vector, m: f32, mu_g: f32, dt: f32) -> Vector {
    if mu_g <= 0.0 {
        return Vector::ZERO;
    }
    let v_free = v + f * (dt / m);
    let speed = v_free.length();
    let max_dv = mu_g * dt;
    if speed <= max_dv {
        -v_free * (m / dt)
    } else {
        -v_free * (mu_g * m / speed)
    }
}

/// The rigid body of an object of the given kind (before its translation) and its collision
/// role: static objects are fixed; heavy and unresponsive unreliable objects are locked in
/// place; random objects are damped by their walk; the rest move freely.
fn object_body(
    o: &ObjectConfig,
    responsive: bool,
    phys: &PhysicsConfig,
) -> (RigidBodyBuilder, Role) {
    match o.kind {
        ObjectKind::Static => (RigidBodyBuilder::fixed(), Role::Object),
        ObjectKind::Tool => (
            RigidBodyBuilder::dynamic().linear_damping(phys.linear_damping),
            Role::Object,
        ),
        ObjectKind::Heavy => (
            RigidBodyBuilder::dynamic()
                .lock_translations()
                .linear_damping(phys.linear_damping),
            Role::Object,
        ),
        ObjectKind::Unreliable if responsive => (
            RigidBodyBuilder::dynamic().linear_damping(phys.linear_damping),
            Role::Object,
        ),
        ObjectKind::Unreliable => (
            RigidBodyBuilder::dynamic().lock_translations(),
            Role::Object,
        ),
        ObjectKind::Random => {
            let damping = o.walk_or_default().damping / o.mass;
            (
                RigidBodyBuilder::dynamic().linear_damping(damping),
                Role::Random,
            )
        }
    }
}

/// Rejection sampling of a point at radius `U(r_min, r_max)` and a uniform angle (the
/// original's spawn rule, uniform in radius rather than in area).
fn sample_ring(
    rng: &mut Rng,
    r_min: f32,
    r_max: f32,
    attempts: usize,
    ok: impl Fn(Vector) -> bool,
) -> Option<Vector> {
    for _ in 0..attempts {
        let r = rng.uniform_range(r_min, r_max);
        let phi = rng.uniform_range(0.0, std::f32::consts::TAU);
        let p = Vector::new(r * libm::cosf(phi), r * libm::sinf(phi));
        if ok(p) {
            return Some(p);
        }
    }
    None
}

/// The arena as an environment of the CWYC agent: [`Arena::reset`] and [`Arena::step`] with
/// their errors as [`cwyc_core::Error::Environment`], the goals drawn at reset, the 50 %
/// object's responsiveness as ground truth, and Foxglove scenes as frames.
impl Environment for Arena {
    type Frame = crate::scene::SceneUpdate;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> cwyc_core::Result<&[f32]> {
        Arena::reset(self, seed).map_err(cwyc_core::Error::environment)
    }

    fn step(&mut self, action: &[f32]) -> cwyc_core::Result<&[f32]> {
        Arena::step(self, action).map_err(cwyc_core::Error::environment)
    }

    fn goal(&self, task: usize) -> &[f32] {
        Arena::goal(self, task)
    }

    /// Locomotion always; an object's task unless the object is an unresponsive 50 % object.
    fn task_solvable(&self, task: usize) -> bool {
        task == 0 || self.objects.get(task - 1).is_none_or(|o| o.responsive)
    }

    fn frame(&self, log_time_ns: u64) -> Self::Frame {
        crate::scene::scene_update(self, log_time_ns)
    }
}
