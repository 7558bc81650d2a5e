//! Arena configuration: presets and TOML, with validation.
//!
//! Every value has a documented default. Where the paper is explicit we use its value (arena
//! 20 × 20, T_T = 1600, Sec. 3.1 / Suppl. D); where it is silent we say what we chose and how
//! it relates to the original code (`docs/original.md` §2–§4), whose
//! scene was 29.6 × 29.6 with object and goal rings of radius 5–10.
//!
//! Unknown keys are rejected (`deny_unknown_fields`), so a misspelt key is an error, not a
//! silently ignored setting.

use serde::{Deserialize, Serialize};

use crate::error::{ArenaError, Result};

/// Names of the built-in presets, with a one-line description each.
pub const ARENA_PRESETS: &[(&str, &str)] = &[
    (
        "tool-use",
        "Sec. 3.1: tool, heavy object (needs the tool), 50% object, random object; 5 tasks",
    ),
    (
        "distractor",
        "Suppl. F: two light objects plus two random distractors; 5 tasks",
    ),
];

/// The whole arena: size, episode length, physics, agent, objects, spawn and goal rules, tasks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArenaConfig {
    /// Half the side of the free interior: the walls' inner faces are at `±half_size`.
    /// Default 10, the paper's 20 × 20 arena (Suppl. D).
    pub half_size: f32,
    /// Thickness of the walls outside the interior.
    pub wall_thickness: f32,
    /// Maximal rollout length T_T in env steps (Suppl. D: 1600). The env never ends an
    /// episode itself; rollouts use this as their time limit.
    pub episode_len: usize,
    /// Physics parameters.
    pub physics: PhysicsConfig,
    /// The agent ball.
    pub agent: BallConfig,
    /// The objects, in observation order.
    pub objects: Vec<ObjectConfig>,
    /// Where objects start.
    pub spawn: RingConfig,
    /// Where goals are drawn.
    pub goals: RingConfig,
    /// Success rule of the tasks defined on this arena.
    pub tasks: TaskRuleConfig,
}

/// Physical constants of the simulation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Seconds of simulated time per env step (the original: 5 × 0.01 s).
    pub dt: f32,
    /// Solver substeps per env step (the original: 5 MuJoCo steps per env step).
    pub substeps: usize,
    /// Gravity used for the ground's normal force in Coulomb friction (m/s²).
    pub gravity: f32,
    /// Coulomb coefficient of friction between bodies and the ground (Suppl. C: "the motion of
    /// the agent is subject to … friction"). The original had none (`docs/original.md` §2);
    /// 0.01 gives the agent a deceleration of 0.098 m/s², a quarter of its full thrust.
    pub ground_friction: f32,
    /// Viscous drag of moving bodies, in 1/s (rapier's `linear_damping`).
    pub linear_damping: f32,
    /// Coulomb friction of contacts between bodies and with walls (the original's MuJoCo μ = 1).
    pub contact_friction: f32,
    /// Restitution of contacts (0 = inelastic).
    pub restitution: f32,
    /// A gap of at most this much between the agent (or a held object) and an object counts as
    /// touching it, which is what picks objects up.
    pub touch_distance: f32,
    /// Env steps over which a freshly attached object is pulled from where it was touched to
    /// the agent's centre: the possession joint's anchor shrinks linearly to zero, so the joint
    /// force carries the object in (0: the anchor is zero from the start and the joint closes
    /// the gap as fast as its solver can). Afterwards a held object sits at the agent's centre,
    /// as in the original, so the subgoal "agent at the tool" is reachable (`docs/arena.md`).
    pub pull_steps: u32,
    /// Fraction of a held object's mass (and so of its ground friction) that the agent carries,
    /// in `(0, 1]`. 0.01 (default): close to the original, which placed a held object on the
    /// agent every step, so carrying cost nothing; the joint stays well conditioned (rapier
    /// needs a positive mass). Carrying the tool and the heavy object the agent then
    /// accelerates at 0.272 m/s² (free: 0.277). 1: physical, 0.066 m/s² carrying both, which
    /// made the heavy task's last leg the bottleneck of learning: in the `cwyc` runs it came
    /// 2–3·10⁶ steps later than with 0.01 (`docs/arena.md`, `docs/results.md`).
    pub held_mass_fraction: f32,
}

/// The controllable ball.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BallConfig {
    /// Radius (original: 0.5).
    pub radius: f32,
    /// Mass in kg (original: 2.618, MuJoCo density 5 times the sphere's volume).
    pub mass: f32,
    /// Force in N for an action component of 1; actions are clipped to `[-1, 1]²` (S11).
    pub max_force: f32,
    /// The agent starts uniformly in `[-start_half_extent, start_half_extent]²` (original: 1).
    pub start_half_extent: f32,
}

/// What an object does (Suppl. C).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    /// Never moves; a solid obstacle.
    Static,
    /// Picked up easily: attaches to the agent at the first touch.
    Tool,
    /// Immovable unless the object named by `needs` is held; then it attaches when touched by
    /// the agent or by a held object.
    Heavy,
    /// Like a tool in a fraction `p_responsive` of episodes (drawn at reset, invisible in the
    /// observation before contact); otherwise an immovable obstacle.
    Unreliable,
    /// Moves by itself (random walk tied to its spawn point); cannot be held and passes
    /// through the agent and other objects, so nothing the agent does moves it.
    Random,
}

impl ObjectKind {
    /// The kind's name as written in TOML.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Static => "static",
            Self::Tool => "tool",
            Self::Heavy => "heavy",
            Self::Unreliable => "unreliable",
            Self::Random => "random",
        }
    }
}

/// One object. Kind-specific keys are optional and rejected for other kinds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectConfig {
    /// Name, used in coordinate names (`<name>.x`) and as the task name.
    pub name: String,
    /// Kind.
    pub kind: ObjectKind,
    /// Half the side of the square (original: 0.6).
    #[serde(default = "default_object_half_size")]
    pub half_size: f32,
    /// Mass in kg (matters while the object is held, or for the random walk).
    #[serde(default = "default_object_mass")]
    pub mass: f32,
    /// Fixed start position instead of a random one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<[f32; 2]>,
    /// `heavy` only: the object that must be held to move this one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub needs: Option<String>,
    /// `unreliable` only: probability that it responds in an episode (default 0.5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_responsive: Option<f64>,
    /// `random` only: the random walk.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub walk: Option<RandomWalkConfig>,
}

fn default_object_half_size() -> f32 {
    0.6
}

fn default_object_mass() -> f32 {
    0.5
}

/// The random object's motion (the original's MuJoCo joint parameters, `docs/original.md` §3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomWalkConfig {
    /// Velocity kick per axis per env step, with a random sign (original: 0.01 m/s).
    pub kick: f32,
    /// Spring constant pulling it to its spawn point in N/m (original: 0.1).
    pub stiffness: f32,
    /// Viscous damping in N·s/m (original: 0.5).
    pub damping: f32,
}

impl Default for RandomWalkConfig {
    fn default() -> Self {
        Self {
            kick: 0.01,
            stiffness: 0.1,
            damping: 0.5,
        }
    }
}

/// A ring around the arena centre to sample positions from, with rejection rules.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RingConfig {
    /// Smallest distance from the centre.
    pub min_radius: f32,
    /// Largest distance from the centre.
    pub max_radius: f32,
    /// Smallest distance to every object (and, for goals, to every earlier goal).
    pub min_separation: f32,
}

/// Success rule of the arena's tasks (S2 with the original's optional hold).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskRuleConfig {
    /// Precision δ of Eq. S2 (paper and original: 1.0). Keep it below the contact distance of
    /// agent and a solid object (radius + half size = 1.1), so a goal at a solid object's centre
    /// cannot be reached by locomotion alone.
    pub delta: f32,
    /// Consecutive steps within δ for success, counted only after the goal was out of reach in
    /// the task's segment (`cwyc_core::task::SuccessTracker`). The paper's S2 is 1; the
    /// original and our default use 5.
    pub hold_steps: u32,
}

impl Default for ArenaConfig {
    fn default() -> Self {
        Self::tool_use()
    }
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt: 0.05,
            substeps: 5,
            gravity: 9.81,
            ground_friction: 0.01,
            linear_damping: 0.05,
            contact_friction: 1.0,
            restitution: 0.0,
            touch_distance: 0.05,
            pull_steps: 4,
            held_mass_fraction: 0.01,
        }
    }
}

impl Default for BallConfig {
    fn default() -> Self {
        Self {
            radius: 0.5,
            mass: 2.618,
            max_force: 1.0,
            start_half_extent: 1.0,
        }
    }
}

impl Default for RingConfig {
    /// Objects and goals on a ring of radius 3.5–8 around the centre, at least 2 apart (centre to centre), so no two squares overlap.
    /// The original's 5–10 ring belonged to a 29.6 arena; this keeps the same shape inside the
    /// paper's 20 × 20 arena with every object and goal inside the walls.
    fn default() -> Self {
        Self {
            min_radius: 3.5,
            max_radius: 8.0,
            min_separation: 2.0,
        }
    }
}

impl Default for TaskRuleConfig {
    fn default() -> Self {
        Self {
            delta: 1.0,
            hold_steps: 5,
        }
    }
}

impl ObjectConfig {
    /// An object of `kind` with default size and mass.
    pub fn new(name: &str, kind: ObjectKind) -> Self {
        Self {
            name: name.to_string(),
            kind,
            half_size: default_object_half_size(),
            mass: default_object_mass(),
            position: None,
            needs: None,
            p_responsive: None,
            walk: None,
        }
    }

    /// The probability that an `unreliable` object responds (default 0.5); 1 for other kinds.
    pub fn responsive_probability(&self) -> f64 {
        match self.kind {
            ObjectKind::Unreliable => self.p_responsive.unwrap_or(0.5),
            _ => 1.0,
        }
    }

    /// The random walk of a `random` object (defaults if not given).
    pub fn walk_or_default(&self) -> RandomWalkConfig {
        self.walk.clone().unwrap_or_default()
    }
}

impl ArenaConfig {
    /// The paper's tool-use arena (Sec. 3.1): `tool`, `heavy` (needs the tool, 3 kg),
    /// `unreliable` (responds in 50% of episodes), `random`; tasks `locomotion`, `tool`,
    /// `heavy`, `unreliable`, `random`.
    pub fn tool_use() -> Self {
        let mut heavy = ObjectConfig::new("heavy", ObjectKind::Heavy);
        heavy.mass = 3.0;
        heavy.needs = Some("tool".into());
        let mut unreliable = ObjectConfig::new("unreliable", ObjectKind::Unreliable);
        unreliable.p_responsive = Some(0.5);
        let mut random = ObjectConfig::new("random", ObjectKind::Random);
        random.mass = 10.0;
        random.walk = Some(RandomWalkConfig::default());
        Self {
            half_size: 10.0,
            wall_thickness: 0.5,
            episode_len: 1600,
            physics: PhysicsConfig::default(),
            agent: BallConfig::default(),
            objects: vec![
                ObjectConfig::new("tool", ObjectKind::Tool),
                heavy,
                unreliable,
                random,
            ],
            spawn: RingConfig::default(),
            goals: RingConfig::default(),
            tasks: TaskRuleConfig::default(),
        }
    }

    /// The distractor arena (mentioned in Suppl. F, not specified there): two light objects
    /// that attach at the first touch (`object0`, `object1`) and two random objects
    /// (`distractor0`, `distractor1`). Every controllable task is solved by locomotion first,
    /// as in Suppl. F's crafted graph for this setting; the distractors test that learning
    /// progress turns attention away from what cannot be controlled.
    pub fn distractor() -> Self {
        let mut cfg = Self::tool_use();
        let mut objects = vec![
            ObjectConfig::new("object0", ObjectKind::Tool),
            ObjectConfig::new("object1", ObjectKind::Tool),
        ];
        for name in ["distractor0", "distractor1"] {
            let mut r = ObjectConfig::new(name, ObjectKind::Random);
            r.mass = 10.0;
            r.walk = Some(RandomWalkConfig::default());
            objects.push(r);
        }
        cfg.objects = objects;
        cfg
    }

    /// A built-in preset by name (see [`ARENA_PRESETS`]).
    ///
    /// # Errors
    /// [`ArenaError::UnknownPreset`] for a name not in [`ARENA_PRESETS`].
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "tool-use" => Ok(Self::tool_use()),
            "distractor" => Ok(Self::distractor()),
            _ => Err(ArenaError::UnknownPreset {
                name: name.to_string(),
                known: ARENA_PRESETS
                    .iter()
                    .map(|p| p.0)
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }

    /// Parses and validates a TOML description. Missing keys take their defaults (those of
    /// the tool-use preset); unknown keys are errors.
    ///
    /// # Errors
    /// [`ArenaError::Toml`] for syntax errors and unknown keys, [`ArenaError::Config`] for
    /// invalid values.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as TOML (round-trips through [`ArenaConfig::from_toml_str`]).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("invariant: arena config serialises to TOML")
    }

    /// Index of the object called `name`.
    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.name == name)
    }

    /// Checks every value and their consistency.
    ///
    /// The checks run in a fixed order (the arena's own scalars, physics, agent, tasks, each
    /// object in turn, the spawn and goal rings, then whether objects can be placed without
    /// overlapping), and the first failing one is reported.
    ///
    /// # Errors
    /// [`ArenaError::Config`] naming the first problem found: non-positive sizes or masses,
    /// a probability outside `[0, 1]`, duplicate or reserved names, a `heavy` whose `needs`
    /// is missing or not a tool, kind-specific keys on the wrong kind, spawn or goal rings
    /// that do not fit inside the walls, fixed positions that overlap or leave the arena.
    pub fn validate(&self) -> Result<()> {
        self.validate_scalars()?;
        validate_physics(&self.physics)?;
        self.validate_agent()?;
        self.validate_tasks()?;
        let mut names: Vec<&str> = vec!["agent", "locomotion"];
        for o in &self.objects {
            self.validate_object(o, &mut names)?;
        }
        let max_half = self.max_half_size();
        validate_ring("spawn", &self.spawn, max_half, self.half_size)?;
        validate_ring("goals", &self.goals, max_half, self.half_size)?;
        self.validate_spawn_room(max_half)?;
        self.validate_fixed_positions()
    }

    /// The arena's own scalars: size, wall thickness and episode length.
    fn validate_scalars(&self) -> Result<()> {
        positive("half_size", self.half_size)?;
        at_most("half_size", self.half_size, MAX_HALF_SIZE)?;
        positive("wall_thickness", self.wall_thickness)?;
        if self.episode_len == 0 {
            return err("episode_len", "must be at least 1".into());
        }
        Ok(())
    }

    /// The agent's ball, and that its start square lies inside the walls.
    fn validate_agent(&self) -> Result<()> {
        let a = &self.agent;
        positive("agent.radius", a.radius)?;
        positive("agent.mass", a.mass)?;
        positive("agent.max_force", a.max_force)?;
        non_negative("agent.start_half_extent", a.start_half_extent)?;
        if a.start_half_extent + a.radius > self.half_size {
            return err(
                "agent.start_half_extent",
                format!(
                    "the agent would start outside the walls (half_size {})",
                    self.half_size
                ),
            );
        }
        Ok(())
    }

    /// The task rules: the success radius, and a hold time that fits in an episode.
    fn validate_tasks(&self) -> Result<()> {
        positive("tasks.delta", self.tasks.delta)?;
        if self.tasks.hold_steps == 0 || self.tasks.hold_steps as usize > self.episode_len {
            return err(
                "tasks.hold_steps",
                format!(
                    "must be in 1..=episode_len ({}): a goal must be holdable within an episode",
                    self.episode_len
                ),
            );
        }
        Ok(())
    }

    /// One object on its own: its name (not reserved, not taken by an earlier object in
    /// `names`, to which it is then added), size and mass, the keys its kind allows, what a
    /// heavy object needs, its random walk and its fixed position.
    fn validate_object<'a>(&self, o: &'a ObjectConfig, names: &mut Vec<&'a str>) -> Result<()> {
        let f = |k: &str| format!("objects.{}.{k}", o.name);
        if o.name.is_empty()
            || !o
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return err(
                "objects.name",
                format!(
                    "`{}` must be non-empty ASCII letters, digits, `_` or `-`",
                    o.name
                ),
            );
        }
        if names.contains(&o.name.as_str()) {
            return err(
                &f("name"),
                format!("`{}` is used twice or reserved", o.name),
            );
        }
        names.push(&o.name);
        positive(&f("half_size"), o.half_size)?;
        positive(&f("mass"), o.mass)?;
        let only = |key: &str, kind: ObjectKind| -> Result<()> {
            err(
                &f(key),
                format!(
                    "only applies to kind = \"{}\", not \"{}\"",
                    kind.as_str(),
                    o.kind.as_str()
                ),
            )
        };
        if o.needs.is_some() && o.kind != ObjectKind::Heavy {
            only("needs", ObjectKind::Heavy)?;
        }
        if o.p_responsive.is_some() && o.kind != ObjectKind::Unreliable {
            only("p_responsive", ObjectKind::Unreliable)?;
        }
        if o.walk.is_some() && o.kind != ObjectKind::Random {
            only("walk", ObjectKind::Random)?;
        }
        if let Some(pr) = o.p_responsive
            && !(0.0..=1.0).contains(&pr)
        {
            return err(
                &f("p_responsive"),
                format!("is a probability and must be in [0, 1], got {pr}"),
            );
        }
        if o.kind == ObjectKind::Heavy {
            let Some(needs) = &o.needs else {
                return err(
                    &f("needs"),
                    "a heavy object must name the object it needs".into(),
                );
            };
            match self.objects.iter().find(|x| &x.name == needs) {
                Some(x) if x.kind == ObjectKind::Tool => {}
                Some(x) => {
                    return err(
                        &f("needs"),
                        format!("`{needs}` is a {} object, not a tool", x.kind.as_str()),
                    );
                }
                None => return err(&f("needs"), format!("no object called `{needs}`")),
            }
        }
        if let Some(w) = &o.walk {
            non_negative(&f("walk.kick"), w.kick)?;
            non_negative(&f("walk.stiffness"), w.stiffness)?;
            non_negative(&f("walk.damping"), w.damping)?;
        }
        if let Some([x, y]) = o.position {
            let lim = self.half_size - o.half_size;
            if !(x.is_finite() && y.is_finite()) || x.abs() > lim || y.abs() > lim {
                return err(
                    &f("position"),
                    format!("[{x}, {y}] puts the object outside the arena (|x|, |y| ≤ {lim})"),
                );
            }
        }
        Ok(())
    }

    /// The largest half size of any body: every object's and the agent's radius.
    fn max_half_size(&self) -> f32 {
        self.objects
            .iter()
            .map(|o| o.half_size)
            .fold(0.0f32, f32::max)
            .max(self.agent.radius)
    }

    /// Whether sampled objects have room: the spawn ring must keep them off the agent's start
    /// square and `spawn.min_separation` must keep them off each other.
    fn validate_spawn_room(&self, max_half: f32) -> Result<()> {
        let a = &self.agent;
        // Objects must not overlap each other or the agent's start square.
        let start_reach = a.start_half_extent * std::f32::consts::SQRT_2 + a.radius;
        if self.spawn.min_radius < start_reach + max_half
            && self.objects.iter().any(|o| o.position.is_none())
        {
            return err(
                "spawn.min_radius",
                format!(
                    "{} lets objects overlap the agent's start area (needs ≥ {:.3})",
                    self.spawn.min_radius,
                    start_reach + max_half
                ),
            );
        }
        if self.spawn.min_separation < 2.0 * max_half * std::f32::consts::SQRT_2 {
            return err(
                "spawn.min_separation",
                format!(
                    "{} lets objects overlap (needs ≥ {:.3})",
                    self.spawn.min_separation,
                    2.0 * max_half * std::f32::consts::SQRT_2
                ),
            );
        }
        Ok(())
    }

    /// Objects at fixed positions, in order: each must stay off the agent's start square and
    /// off every earlier fixed object.
    fn validate_fixed_positions(&self) -> Result<()> {
        let a = &self.agent;
        let fixed: Vec<(&ObjectConfig, [f32; 2])> = self
            .objects
            .iter()
            .filter_map(|o| o.position.map(|p| (o, p)))
            .collect();
        for (i, (o1, p1)) in fixed.iter().enumerate() {
            let d0 = (p1[0].abs() - o1.half_size).max(p1[1].abs() - o1.half_size);
            if d0 < a.start_half_extent + a.radius {
                return err(
                    &format!("objects.{}.position", o1.name),
                    "overlaps the agent's start area".into(),
                );
            }
            for (o2, p2) in &fixed[i + 1..] {
                let gap =
                    (p1[0] - p2[0]).abs().max((p1[1] - p2[1]).abs()) - o1.half_size - o2.half_size;
                if gap < 0.0 {
                    return err(
                        &format!("objects.{}.position", o2.name),
                        format!("overlaps `{}`", o1.name),
                    );
                }
            }
        }
        Ok(())
    }
}

/// The error of a failed check: `field` is the config key, `reason` what is wrong with it.
fn err(field: &str, reason: String) -> Result<()> {
    Err(ArenaError::Config {
        field: field.to_string(),
        reason,
    })
}

/// Checks that `v` is finite and `> 0`.
fn positive(field: &str, v: f32) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        err(
            field,
            format!("must be a positive number, got {}", readable(v)),
        )
    }
}

/// The most solver substeps per env step (`physics.substeps`).
pub const MAX_SUBSTEPS: usize = 100;
/// The largest arena (`half_size`, in the units of positions: 100 times the default's), so
/// that positions keep the precision of `f32` physics.
pub const MAX_HALF_SIZE: f32 = 1000.0;
/// The strongest gravity (`physics.gravity`, m/s²: about 100 g).
pub const MAX_GRAVITY: f32 = 1000.0;

/// Checks that `v` is at most `max`.
fn at_most(field: &str, v: f32, max: f32) -> Result<()> {
    if v <= max {
        Ok(())
    } else {
        err(field, format!("must be at most {max}, got {}", readable(v)))
    }
}

/// `v` as people write it: `1e30`, not thirty-one digits (`f32`'s `Display` writes every digit).
fn readable(v: f32) -> String {
    if v.is_finite() && v != 0.0 && !(1e-4..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Checks that `v` is finite and `≥ 0`.
fn non_negative(field: &str, v: f32) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        err(
            field,
            format!("must be a non-negative number, got {}", readable(v)),
        )
    }
}

/// The physics table: step length, solver substeps, friction, restitution, touch distance
/// and the share of a held object's mass that the agent carries.
fn validate_physics(p: &PhysicsConfig) -> Result<()> {
    positive("physics.dt", p.dt)?;
    if p.substeps == 0 || p.substeps > MAX_SUBSTEPS {
        return err(
            "physics.substeps",
            format!("must be in 1..={MAX_SUBSTEPS}, got {}", p.substeps),
        );
    }
    non_negative("physics.gravity", p.gravity)?;
    at_most("physics.gravity", p.gravity, MAX_GRAVITY)?;
    non_negative("physics.ground_friction", p.ground_friction)?;
    non_negative("physics.linear_damping", p.linear_damping)?;
    non_negative("physics.contact_friction", p.contact_friction)?;
    if !(0.0..=1.0).contains(&p.restitution) {
        return err(
            "physics.restitution",
            format!("must be in [0, 1], got {}", p.restitution),
        );
    }
    non_negative("physics.touch_distance", p.touch_distance)?;
    if !(p.held_mass_fraction > 0.0 && p.held_mass_fraction <= 1.0) {
        return err(
            "physics.held_mass_fraction",
            format!("must be in (0, 1], got {}", p.held_mass_fraction),
        );
    }
    Ok(())
}

/// A spawn or goal ring (`label` is `spawn` or `goals`): its radii and separation, and that
/// a body of half size `max_half` on its outer edge stays inside walls at `half_size`.
fn validate_ring(label: &str, ring: &RingConfig, max_half: f32, half_size: f32) -> Result<()> {
    non_negative(&format!("{label}.min_radius"), ring.min_radius)?;
    positive(&format!("{label}.max_radius"), ring.max_radius)?;
    non_negative(&format!("{label}.min_separation"), ring.min_separation)?;
    if ring.min_radius > ring.max_radius {
        return err(
            &format!("{label}.min_radius"),
            format!("{} exceeds max_radius {}", ring.min_radius, ring.max_radius),
        );
    }
    if ring.max_radius + max_half > half_size {
        return err(
            &format!("{label}.max_radius"),
            format!(
                "{} plus the largest half size {max_half} reaches past the walls at {}",
                ring.max_radius, half_size
            ),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Light carrying (0.01) is the default everywhere, also for a physics table that leaves
    /// the field out.
    #[test]
    fn held_mass_fraction_defaults_to_light() {
        assert_eq!(PhysicsConfig::default().held_mass_fraction, 0.01);
        let text = toml::to_string(&PhysicsConfig::default()).unwrap();
        assert!(text.contains("held_mass_fraction = 0.01"), "{text}");
        let partial: PhysicsConfig = toml::from_str("pull_steps = 4").unwrap();
        assert_eq!(partial.held_mass_fraction, 0.01);
        for (name, _) in ARENA_PRESETS {
            let cfg = ArenaConfig::preset(name).unwrap();
            assert_eq!(cfg.physics.held_mass_fraction, 0.01, "{name}");
        }
    }

    #[test]
    fn presets_are_valid_and_round_trip_through_toml() {
        for (name, _) in ARENA_PRESETS {
            let cfg = ArenaConfig::preset(name).unwrap();
            cfg.validate().unwrap();
            let text = cfg.to_toml_string();
            assert_eq!(ArenaConfig::from_toml_str(&text).unwrap(), cfg, "{text}");
        }
        assert!(
            ArenaConfig::preset("maze")
                .unwrap_err()
                .to_string()
                .contains("tool-use")
        );
    }

    #[test]
    fn bad_configs_are_named() {
        let check = |text: &str, needle: &str| {
            let e = ArenaConfig::from_toml_str(text).unwrap_err().to_string();
            assert!(e.contains(needle), "`{e}` should mention `{needle}`");
        };
        check("half_sise = 3.0", "half_sise");
        check("[physics]\nfriction = 1.0", "friction");
        check(
            "[[objects]]\nname = \"u\"\nkind = \"unreliable\"\np_responsive = 1.5",
            "p_responsive",
        );
        check(
            "[[objects]]\nname = \"t\"\nkind = \"tool\"\np_responsive = 0.5",
            "only applies",
        );
        check("[[objects]]\nname = \"h\"\nkind = \"heavy\"", "needs");
        check(
            "[[objects]]\nname = \"h\"\nkind = \"heavy\"\nneeds = \"x\"",
            "no object called",
        );
        check(
            "[[objects]]\nname = \"a\"\nkind = \"static\"\nposition = [12.0, 0.0]",
            "outside the arena",
        );
        check(
            "[[objects]]\nname = \"a\"\nkind = \"static\"\nposition = [5.0, 0.0]\n[[objects]]\nname = \"b\"\nkind = \"static\"\nposition = [5.5, 0.5]",
            "overlaps `a`",
        );
        check("[spawn]\nmax_radius = 9.8", "past the walls");
        check("[spawn]\nmin_separation = 0.5", "overlap");
        check("[[objects]]\nname = \"a\"\nkind = \"wizard\"", "wizard");
        check("[tasks]\ndelta = -1.0", "tasks.delta");
        check(
            "[[objects]]\nname = \"x\"\nkind = \"tool\"\n[[objects]]\nname = \"x\"\nkind = \"tool\"",
            "used twice",
        );
    }
}
