//! The experiment config (arena + agent + run settings), the presets, and config layering.
//!
//! A config is built in layers ([`ConfigLayers`]), each a TOML table merged over the one
//! before:
//! 1. the defaults (the full CWYC agent of Suppl. D on the chosen arena preset),
//! 2. the agent preset (`presets/<name>.toml`, pure config data; a preset's
//!    `[on_env.<arena>]` table is merged too when that arena preset is used),
//! 3. a user file (the CLI's `--config FILE.toml`),
//! 4. `key.path=value` overrides, in order (the CLI's `--set`).
//!
//! Tables merge key by key; arrays and scalars replace. A table whose `kind` (or `mode`) differs
//! from the one it is merged over *replaces* it (switching `agent.planner.kind` from `learned` to
//! `crafted` drops the learned planner's settings instead of reporting them as unknown keys),
//! and what it leaves out takes the new kind's defaults. Errors name the dotted key path, or the
//! layer (`override key=value`, the file name) when the layer itself is malformed.
//!
//! `preset` and `env_preset` are not labels: whichever layer names them (the preset arguments, a
//! file's top-level keys, an override `preset=…`) chooses layers 1–2, layers that name different
//! ones are an error, and unknown names are rejected, so a run's recorded identity is what it
//! ran.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::experiment::failure::{Error, Result};
use crate::experiment::world::World;

/// A training run: what to train, on which world, for how long, and how to record it. `W` is
/// the world's description ([`World`]; the arena's `ArenaConfig` in crate `cwyc-env`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, bound = "W: World")]
pub struct ExperimentConfig<W> {
    /// Which kind of world `env` describes ([`World::KIND`]): `arena` for the tool-use arena
    /// (the default, so a `config.toml` written before worlds had kinds reads as an arena's).
    #[serde(default = "arena_kind")]
    pub world: String,
    /// The agent preset this config started from (`cwyc presets`). Wherever it is given (the
    /// preset argument, a config file's `preset`, an override `preset=…`) it selects that
    /// preset's layer, so the recorded name is what ran; layers that disagree are an error.
    pub preset: String,
    /// The world preset the `env` table started from (the arena's `tool-use`); selected like
    /// `preset`.
    pub env_preset: String,
    /// The one seed every random stream is derived from: any of 0 to 2⁶⁴ − 1. TOML integers
    /// are 64-bit signed, so `config.toml` holds one above 2⁶³ − 1 as a decimal string
    /// (`seed = "18446744073709551615"`, [`wide_u64`]); either form is read.
    #[serde(default, with = "wide_u64")]
    pub seed: u64,
    /// Budget in environment steps (the sum of rollout lengths; paper Fig. 3: 10⁷); written
    /// like `seed`.
    #[serde(default = "default_steps", with = "wide_u64")]
    pub steps: u64,
    /// The world's description ([`World`]).
    pub env: W,
    /// The agent: every component of Fig. 2 and the loop's own settings.
    #[serde(default)]
    pub agent: AgentConfig,
    /// Checkpoints, logs and progress reports (they do not change what is learned).
    #[serde(default)]
    pub run: RunConfig,
}

fn arena_kind() -> String {
    "arena".into()
}

/// The TOML form of a `u64` config value (`seed`, `steps`): every one round-trips although
/// TOML integers are 64-bit signed. A value up to 2⁶³ − 1 is written as an integer (so every
/// config written before reads and writes the same), a larger one as its decimal string; an
/// integer or a decimal string is read, anything else (a negative number, a float, a string
/// that is no number in range) is an error stating the range.
pub mod wide_u64 {
    use serde::{Deserializer, Serializer, de};

    /// Writes `v` as an integer when TOML can hold it, else as a decimal string.
    ///
    /// # Errors
    /// The serializer's.
    #[allow(clippy::trivially_copy_pass_by_ref)] // serde's `with` passes a reference
    pub fn serialize<S: Serializer>(v: &u64, s: S) -> Result<S::Ok, S::Error> {
        if i64::try_from(*v).is_ok() {
            s.serialize_u64(*v)
        } else {
            s.serialize_str(&v.to_string())
        }
    }

    /// Reads an integer in [0, 2⁶⁴ − 1] or its decimal string.
    ///
    /// # Errors
    /// A message stating the range.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        d.deserialize_any(Visitor)
    }

    struct Visitor;

    const RANGE: &str = "an integer in [0, 18446744073709551615] (or its decimal string)";

    impl de::Visitor<'_> for Visitor {
        type Value = u64;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(RANGE)
        }

        fn visit_u64<E: de::Error>(self, v: u64) -> Result<u64, E> {
            Ok(v)
        }

        fn visit_i64<E: de::Error>(self, v: i64) -> Result<u64, E> {
            u64::try_from(v).map_err(|_| E::custom(format!("must be {RANGE}, got {v}")))
        }

        fn visit_str<E: de::Error>(self, v: &str) -> Result<u64, E> {
            let digits = v.trim();
            if !digits.is_empty()
                && digits.bytes().all(|b| b.is_ascii_digit())
                && let Ok(n) = digits.parse()
            {
                return Ok(n);
            }
            Err(E::custom(format!("must be {RANGE}, got {v:?}")))
        }
    }
}

fn default_steps() -> u64 {
    10_000_000
}

impl<W: World> ExperimentConfig<W> {
    /// The defaults (the full CWYC agent, 10⁷ steps, seed 0) on world `env` of preset
    /// `env_preset`.
    pub fn with_world(env_preset: impl Into<String>, env: W) -> Self {
        Self {
            world: W::KIND.into(),
            preset: "cwyc".into(),
            env_preset: env_preset.into(),
            seed: 0,
            steps: default_steps(),
            env,
            agent: AgentConfig::default(),
            run: RunConfig::default(),
        }
    }
}

/// The defaults on the world's default description (the arena's: the full CWYC agent on
/// `tool-use`, 10⁷ steps, seed 0).
impl<W: World + Default> Default for ExperimentConfig<W> {
    fn default() -> Self {
        Self::with_world(W::default_preset(), W::default())
    }
}

/// The bounds of every config size that allocates up front (episode buffers, environments,
/// network layers, batches, buffers), checked by [`ExperimentConfig::validate`] (and, for a
/// world's `episode_len`, by each [`World::validate`]): the one place they are defined; the
/// wheel's `cwyc.LIMITS` reads them from here. A typo such as `agent.rollouts = 1000000` is an
/// error stating the bound, not a process aborted on a failed allocation.
pub mod limits {
    /// `agent.rollouts`: environments and episode buffers per cycle.
    pub const ROLLOUTS: usize = 1024;
    /// `env.episode_len`: steps preallocated per rollout.
    pub const EPISODE_LEN: usize = 100_000;
    /// Mini-batch sizes (`agent.sac.batch_size`, `agent.forward_model.batch_size`,
    /// `agent.goal_proposal.batch_size`).
    pub const BATCH_SIZE: usize = 65_536;
    /// Replay buffers (`agent.sac.buffer_size`, `agent.forward_model.capacity`).
    pub const BUFFER: usize = 100_000_000;
    /// `agent.history.window`.
    pub const HISTORY_WINDOW: usize = 1_000_000;
    /// Width of a hidden layer (`agent.sac.hidden`, `agent.forward_model.hidden`).
    pub const HIDDEN_WIDTH: usize = 4096;
    /// Number of hidden layers.
    pub const HIDDEN_LAYERS: usize = 16;
}

/// The agent of Fig. 2 and Algorithm 1 (defined in `cwyc-core`, which builds the agent).
pub use crate::AgentConfig;

/// How a run is recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Write a checkpoint every this many cycles (and at the end and on SIGINT/SIGTERM).
    pub checkpoint_every: u64,
    /// How many checkpoints to keep (the oldest are deleted).
    pub keep_checkpoints: usize,
    /// Log one rollout as an arena scene every this many cycles (0 = never).
    pub scene_every: u64,
    /// In a logged scene, one frame every this many env steps.
    pub scene_stride: usize,
    /// Log the goal-proposal weights every this many cycles (0 = never).
    pub weights_every: u64,
    /// Flush the log after this many messages (a killed run's log is readable up to the last
    /// flush; the log is also flushed at the end of every cycle).
    pub flush_every: usize,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            checkpoint_every: 100,
            keep_checkpoints: 2,
            scene_every: 50,
            scene_stride: 2,
            weights_every: 10,
            flush_every: 256,
        }
    }
}

/// One built-in agent preset: a name, what it is, and its config layer.
pub struct Preset {
    /// Its name, as the preset argument gives it.
    pub name: &'static str,
    /// The TOML layer (its first line is a `#` comment describing it).
    pub toml: &'static str,
}

impl Preset {
    /// The one-line description (the file's first comment).
    pub fn description(&self) -> &'static str {
        self.toml
            .lines()
            .next()
            .and_then(|l| l.strip_prefix('#'))
            .map_or("", str::trim)
    }
}

/// A [`Preset`] whose layer is `presets/<name>.toml`.
macro_rules! preset {
    ($name:literal) => {
        Preset {
            name: $name,
            toml: include_str!(concat!("../../presets/", $name, ".toml")),
        }
    };
}

/// The agent presets (paper Sec. 3.2 and the ablations of Fig. S3), in `cwyc presets` order.
pub const AGENT_PRESETS: &[Preset] = &[
    preset!("cwyc"),
    preset!("sac"),
    preset!("crafted"),
    preset!("no-selector"),
    preset!("random-planner"),
    preset!("random-goals"),
    preset!("no-surprise"),
];

/// The preset called `name`.
///
/// # Errors
/// [`Error::UnknownPreset`].
pub fn preset(name: &str) -> Result<&'static Preset> {
    AGENT_PRESETS
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| Error::UnknownPreset {
            name: name.into(),
            known: AGENT_PRESETS
                .iter()
                .map(|p| p.name)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// The layers of a config, in the order they are merged.
#[derive(Clone, Debug, Default)]
pub struct ConfigLayers {
    /// Agent preset (default `cwyc`).
    pub preset: Option<String>,
    /// Arena preset (default `tool-use`).
    pub env_preset: Option<String>,
    /// Contents of a user TOML file, with the file name for error messages.
    pub file: Option<(String, String)>,
    /// `key.path=value` overrides.
    pub sets: Vec<String>,
}

impl ConfigLayers {
    /// Merges the layers and validates the result.
    ///
    /// # Errors
    /// [`Error::UnknownPreset`] (agent or arena), [`Error::Config`] naming the key for a TOML
    /// syntax error, an unknown key, a wrong type or an invalid value.
    pub fn resolve<W: World>(&self) -> Result<ExperimentConfig<W>> {
        self.resolve_with(None)
    }

    /// [`resolve`](Self::resolve) on a world given by value instead of by preset (a Python
    /// world's description, read from its spaces): `world` is the base of the `env` table, and
    /// its name is the `env_preset` unless a layer names the same one.
    ///
    /// # Errors
    /// As [`resolve`](Self::resolve); a layer naming another `env_preset` is an error.
    pub fn resolve_on<W: World>(&self, name: &str, world: W) -> Result<ExperimentConfig<W>> {
        self.resolve_with(Some((name, world)))
    }

    fn resolve_with<W: World>(&self, given: Option<(&str, W)>) -> Result<ExperimentConfig<W>> {
        let file = match &self.file {
            Some((name, text)) => Some((name.as_str(), parse_table(text, name)?)),
            None => None,
        };
        let sets = self
            .sets
            .iter()
            .map(|s| Ok((s.as_str(), parse_set(s)?)))
            .collect::<Result<Vec<_>>>()?;
        // `preset` and `env_preset` name what the run is: whichever layer gives them selects
        // that preset's layer (so the recorded identity is what ran), and layers that disagree
        // are an error.
        let (given_name, given_world) = match given {
            Some((name, w)) => (Some(name.to_string()), Some(w)),
            None => (None, None),
        };
        let env_flag = given_name.clone().or_else(|| self.env_preset.clone());
        let chosen = |key: &str, flag: &Option<String>, flag_name: &str| -> Result<String> {
            let mut found: Option<(String, String)> =
                flag.as_ref().map(|v| (v.clone(), flag_name.to_string()));
            let from_layers = file
                .iter()
                .map(|(name, t)| (t.get(key), format!("{key} in {name}")))
                .chain(
                    sets.iter()
                        .map(|(s, v)| (v.get(key), format!("override {s}"))),
                );
            for (value, source) in from_layers {
                let Some(value) = value else { continue };
                let Some(name) = value.as_str() else {
                    return Err(Error::config(&source, format!("`{key}` must be a string")));
                };
                match &found {
                    Some((prev, prev_source)) if prev != name => {
                        return Err(Error::config(
                            &source,
                            format!("{key} `{name}` contradicts `{prev}` from {prev_source}"),
                        ));
                    }
                    _ => found = Some((name.to_string(), source)),
                }
            }
            Ok(found.map_or_else(
                || {
                    if key == "preset" {
                        "cwyc".into()
                    } else {
                        W::default_preset().into()
                    }
                },
                |(v, _)| v,
            ))
        };
        let preset_name = &chosen("preset", &self.preset, "the preset argument")?;
        let env_name = &chosen("env_preset", &env_flag, "the world preset argument")?;
        let p = preset(preset_name)?;
        let env = match given_world {
            Some(w) => w,
            None => W::preset(env_name).ok_or_else(|| Error::UnknownPreset {
                name: env_name.into(),
                known: W::preset_names().join(", "),
            })?,
        };
        let mut base = ExperimentConfig::with_world(env_name.clone(), env);
        base.preset = preset_name.into();
        let mut value =
            toml::Value::try_from(&base).map_err(|e| Error::config("defaults", e.to_string()))?;
        let mut layer = parse_table(p.toml, &format!("preset {preset_name}"))?;
        let on_env = layer.remove("on_env");
        merge(&mut value, toml::Value::Table(layer));
        if let Some(toml::Value::Table(mut envs)) = on_env
            && let Some(extra) = envs.remove(env_name)
        {
            merge(&mut value, extra);
        }
        if let Some((_, table)) = file {
            merge(&mut value, toml::Value::Table(table));
        }
        for (_, set) in sets {
            merge(&mut value, set);
        }
        let config = from_value(value)?;
        config.validate()?;
        Ok(config)
    }
}

impl<W: World> ExperimentConfig<W> {
    /// Parses a fully written config (a run directory's `config.toml`).
    ///
    /// # Errors
    /// [`Error::Config`] naming the key.
    pub fn from_toml_str(text: &str, source: &str) -> Result<Self> {
        let config = from_value(toml::Value::Table(parse_table(text, source)?))?;
        config.validate()?;
        Ok(config)
    }

    /// The config as TOML (every key written out).
    ///
    /// # Errors
    /// [`Error::Config`] if a value has no TOML form.
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::config("config", e.to_string()))
    }

    /// Checks every component's settings and the loop's own.
    ///
    /// # Errors
    /// [`Error::Config`] naming the section.
    pub fn validate(&self) -> Result<()> {
        preset(&self.preset).map_err(|e| Error::config("preset", e.to_string()))?;
        if self.world != W::KIND {
            return Err(Error::config(
                "world",
                format!(
                    "this config describes a world of kind `{}`, not `{}`",
                    self.world,
                    W::KIND
                ),
            ));
        }
        if W::preset(&self.env_preset).is_none() && W::preset(W::default_preset()).is_some() {
            return Err(Error::config(
                "env_preset",
                format!(
                    "unknown world preset `{}` (known: {})",
                    self.env_preset,
                    W::preset_names().join(", ")
                ),
            ));
        }
        self.env.validate()?;
        let a = &self.agent;
        let wrap = |key: &str, r: std::result::Result<(), String>| {
            r.map_err(|reason| Error::config(format!("agent.{key}"), reason))
        };
        wrap("sac", a.sac.validate().map_err(|e| e.to_string()))?;
        a.relabel.validate()?;
        wrap("history", a.history.validate().map_err(|e| e.to_string()))?;
        wrap(
            "forward_model",
            a.forward_model.validate().map_err(|e| e.to_string()),
        )?;
        wrap("selector", a.selector.validate().map_err(|e| e.to_string()))?;
        wrap("planner", a.planner.validate().map_err(|e| e.to_string()))?;
        wrap(
            "goal_proposal",
            a.goal_proposal.validate().map_err(|e| e.to_string()),
        )?;
        if a.rollouts == 0 {
            return Err(Error::config("agent.rollouts", "must be at least 1"));
        }
        // Sizes that allocate: bounded so that a typo is an error, not an aborted process.
        let goal_batch = match &a.goal_proposal {
            crate::GoalProposalConfig::Learned(g) => g.batch_size,
            _ => 0,
        };
        let sizes: [(&str, usize, usize); 7] = [
            ("agent.rollouts", a.rollouts, limits::ROLLOUTS),
            ("agent.sac.batch_size", a.sac.batch_size, limits::BATCH_SIZE),
            ("agent.sac.buffer_size", a.sac.buffer_size, limits::BUFFER),
            (
                "agent.forward_model.batch_size",
                a.forward_model.batch_size,
                limits::BATCH_SIZE,
            ),
            (
                "agent.forward_model.capacity",
                a.forward_model.capacity,
                limits::BUFFER,
            ),
            (
                "agent.goal_proposal.batch_size",
                goal_batch,
                limits::BATCH_SIZE,
            ),
            (
                "agent.history.window",
                a.history.window,
                limits::HISTORY_WINDOW,
            ),
        ];
        for (key, v, max) in sizes {
            if v > max {
                return Err(Error::config(
                    key,
                    format!("must be at most {max}, got {v}"),
                ));
            }
        }
        for (key, hidden) in [
            ("agent.sac.hidden", &a.sac.hidden),
            ("agent.forward_model.hidden", &a.forward_model.hidden),
        ] {
            if hidden.len() > limits::HIDDEN_LAYERS
                || hidden.iter().any(|&h| h > limits::HIDDEN_WIDTH)
            {
                return Err(Error::config(
                    key,
                    format!(
                        "at most {} layers of at most {} units, got {hidden:?}",
                        limits::HIDDEN_LAYERS,
                        limits::HIDDEN_WIDTH
                    ),
                ));
            }
        }
        // The margin against the world's ranges is checked when the agent is built for them.
        if !(a.goal_margin.is_finite() && a.goal_margin >= 0.0) {
            return Err(Error::config(
                "agent.goal_margin",
                format!("must be a finite number ≥ 0, got {}", a.goal_margin),
            ));
        }
        if self.steps == 0 {
            return Err(Error::config("steps", "must be at least 1"));
        }
        let r = &self.run;
        for (key, v) in [
            ("run.checkpoint_every", r.checkpoint_every as usize),
            ("run.keep_checkpoints", r.keep_checkpoints),
            ("run.scene_stride", r.scene_stride),
            ("run.flush_every", r.flush_every),
        ] {
            if v == 0 {
                return Err(Error::config(key, "must be at least 1"));
            }
        }
        Ok(())
    }

    /// The keys in which `self` (a config given) describes another run than `other` (a run's
    /// own, [`same_run_as`]), each as `key: A given, B in the run` (at most `max`, then `…`),
    /// for an error that says what differs.
    ///
    /// [`same_run_as`]: Self::same_run_as
    pub fn differences(&self, other: &Self, max: usize) -> Vec<String> {
        fn flat(prefix: &str, v: &toml::Value, out: &mut Vec<(String, String)>) {
            match v {
                toml::Value::Table(t) => {
                    for (k, v) in t {
                        let key = if prefix.is_empty() {
                            k.clone()
                        } else {
                            format!("{prefix}.{k}")
                        };
                        flat(&key, v, out);
                    }
                }
                v => out.push((prefix.to_string(), v.to_string())),
            }
        }
        let values = |c: &Self| {
            let mut c = c.clone();
            c.steps = 0;
            c.run = RunConfig::default();
            let mut out = Vec::new();
            if let Ok(v) = toml::Value::try_from(&c) {
                flat("", &v, &mut out);
            }
            out.into_iter()
                .collect::<std::collections::BTreeMap<_, _>>()
        };
        let (a, b) = (values(self), values(other));
        let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
        keys.sort();
        keys.dedup();
        let none = "(absent)".to_string();
        let mut out: Vec<String> = keys
            .into_iter()
            .filter(|k| a.get(*k) != b.get(*k))
            .map(|k| {
                format!(
                    "{k}: {} given, {} in the run",
                    a.get(k).unwrap_or(&none),
                    b.get(k).unwrap_or(&none)
                )
            })
            .collect();
        if out.len() > max {
            out.truncate(max);
            out.push("…".into());
        }
        out
    }

    /// Whether `other` describes the same run (everything but the step budget equal): a run
    /// may be resumed with a larger `steps`, nothing else may change.
    pub fn same_run_as(&self, other: &Self) -> bool {
        let mut a = self.clone();
        a.steps = other.steps;
        a.run = other.run.clone();
        &a == other
    }
}

fn parse_table(text: &str, source: &str) -> Result<toml::Table> {
    text.parse::<toml::Table>()
        .map_err(|e| Error::config(source, e.to_string()))
}

/// `key.path=value` → a nested table; the value is read as TOML (`0.1`, `true`, `"x"`,
/// `[1, 2]`, `{ kind = "uniform" }`), and as a plain string if it is not valid TOML. A control
/// character anywhere (a newline: two lines pasted into one override) is an error: TOML would
/// read the first line only and drop the rest.
fn parse_set(set: &str) -> Result<toml::Value> {
    if let Some(c) = set.chars().find(|c| c.is_control()) {
        return Err(Error::config(
            format!("override {}", set.escape_debug()),
            format!("contains the control character {c:?}: give one key.path=value per override"),
        ));
    }
    let Some((key, raw)) = set.split_once('=') else {
        return Err(Error::config(
            format!("override {set}"),
            "expected key.path=value",
        ));
    };
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
        return Err(Error::config(
            format!("override {set}"),
            "empty key or key part",
        ));
    }
    let raw = raw.trim();
    let value = match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(raw.into())),
        Err(_) => toml::Value::String(raw.into()),
    };
    let mut v = value;
    for part in key.rsplit('.') {
        let mut t = toml::Table::new();
        t.insert(part.trim().to_string(), v);
        v = toml::Value::Table(t);
    }
    Ok(v)
}

/// The keys that select an alternative in the configs (serde's internal enum tags): `kind` for
/// the components, `mode` for SAC's entropy.
const TAGS: &[&str] = &["kind", "mode"];

/// Merges `over` into `base` (see the module docs for the rules).
fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            let kind_changes = TAGS
                .iter()
                .any(|tag| matches!((b.get(*tag), o.get(*tag)), (Some(x), Some(y)) if x != y));
            if kind_changes {
                *b = o;
                return;
            }
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

fn from_value<W: World>(value: toml::Value) -> Result<ExperimentConfig<W>> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        Error::config(
            if path == "." { "config".into() } else { path },
            e.into_inner().to_string(),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_set_refuses_control_characters() {
        // Two overrides pasted into one (`$'agent.sac.lr=0.002\nagent.sac.tau=0.5'`) would set
        // the first and silently drop the second.
        for set in [
            "agent.sac.lr=0.002\nagent.sac.tau=0.5",
            "agent.sac.lr=0.002\r\nagent.sac.tau=0.5",
            "agent.sac.lr=0.002\n",
            "agent.sac.lr=\"a\u{7}b\"",
            "agent.sac.lr=0.1\t",
            "agent.sac\n.lr=0.1",
            "agent.sac.lr=\u{0}",
        ] {
            let err = parse_set(set).expect_err(set).to_string();
            assert!(err.contains("control character"), "{set:?}: {err}");
            assert!(err.contains("agent.sac"), "{set:?}: {err}");
            assert!(
                !err.contains('\n'),
                "{set:?}: the message is one line: {err}"
            );
        }
        // What stays valid: one key, values with spaces and non-ASCII text.
        let v = parse_set("agent.sac.lr = 0.002").unwrap();
        assert_eq!(v["agent"]["sac"]["lr"].as_float(), Some(0.002));
        let v = parse_set("agent.name=\"größe ünd\"").unwrap();
        assert_eq!(v["agent"]["name"].as_str(), Some("größe ünd"));
        let v = parse_set("agent.sac.hidden=[16, 16]").unwrap();
        assert_eq!(
            v["agent"]["sac"]["hidden"].as_array().map(Vec::len),
            Some(2)
        );
    }
}
