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

use crate::ArenaConfig;

use crate::experiment::error::{Error, Result};

/// A training run: what to train, on which arena, for how long, and how to record it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// The agent preset this config started from (`cwyc presets`). Wherever it is given (the
    /// preset argument, a config file's `preset`, an override `preset=…`) it selects that
    /// preset's layer, so the recorded name is what ran; layers that disagree are an error.
    pub preset: String,
    /// The arena preset the `env` table started from; selected like `preset`.
    pub env_preset: String,
    /// The one seed every random stream is derived from.
    pub seed: u64,
    /// Budget in environment steps (the sum of rollout lengths; paper Fig. 3: 10⁷).
    pub steps: u64,
    /// The arena (crate `cwyc-env`).
    pub env: ArenaConfig,
    /// The agent: every component of Fig. 2 and the loop's own settings.
    pub agent: AgentConfig,
    /// Checkpoints, logs and progress reports (they do not change what is learned).
    pub run: RunConfig,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        Self {
            preset: "cwyc".into(),
            env_preset: "tool-use".into(),
            seed: 0,
            steps: 10_000_000,
            env: ArenaConfig::tool_use(),
            agent: AgentConfig::default(),
            run: RunConfig::default(),
        }
    }
}

/// The agent of Fig. 2 and Algorithm 1 (defined in `cwyc-core`, which builds the agent).
pub use cwyc_core::AgentConfig;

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
pub const PRESETS: &[Preset] = &[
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
    PRESETS
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| Error::UnknownPreset {
            name: name.into(),
            known: PRESETS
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
    pub fn resolve(&self) -> Result<ExperimentConfig> {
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
                        "tool-use".into()
                    }
                },
                |(v, _)| v,
            ))
        };
        let preset_name = &chosen("preset", &self.preset, "the preset argument")?;
        let env_name = &chosen("env_preset", &self.env_preset, "the arena preset argument")?;
        let p = preset(preset_name)?;
        let env = ArenaConfig::preset(env_name).map_err(|_| Error::UnknownPreset {
            name: env_name.into(),
            known: crate::PRESETS
                .iter()
                .map(|p| p.0)
                .collect::<Vec<_>>()
                .join(", "),
        })?;
        let base = ExperimentConfig {
            preset: preset_name.into(),
            env_preset: env_name.into(),
            env,
            ..ExperimentConfig::default()
        };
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

impl ExperimentConfig {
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
        if !crate::PRESETS.iter().any(|(n, _)| *n == self.env_preset) {
            return Err(Error::config(
                "env_preset",
                format!(
                    "unknown arena preset `{}` (known: {})",
                    self.env_preset,
                    crate::PRESETS
                        .iter()
                        .map(|p| p.0)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        self.env
            .validate()
            .map_err(|e| Error::config("env", e.to_string()))?;
        let a = &self.agent;
        let wrap = |key: &str, r: std::result::Result<(), String>| {
            r.map_err(|reason| Error::config(format!("agent.{key}"), reason))
        };
        wrap("sac", a.sac.validate().map_err(|e| e.to_string()))?;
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
        let sizes: [(&str, usize, usize); 8] = [
            ("agent.rollouts", a.rollouts, 1024),
            ("env.episode_len", self.env.episode_len, 100_000),
            ("env.physics.substeps", self.env.physics.substeps, 1000),
            ("agent.sac.batch_size", a.sac.batch_size, 65_536),
            ("agent.sac.buffer_size", a.sac.buffer_size, 100_000_000),
            (
                "agent.forward_model.batch_size",
                a.forward_model.batch_size,
                65_536,
            ),
            (
                "agent.forward_model.capacity",
                a.forward_model.capacity,
                100_000_000,
            ),
            ("agent.history.window", a.history.window, 1_000_000),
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
            if hidden.len() > 16 || hidden.iter().any(|&h| h > 4096) {
                return Err(Error::config(
                    key,
                    format!("at most 16 layers of at most 4096 units, got {hidden:?}"),
                ));
            }
        }
        if !(a.goal_margin.is_finite()
            && a.goal_margin >= 0.0
            && a.goal_margin < self.env.half_size)
        {
            return Err(Error::config(
                "agent.goal_margin",
                format!("must be in [0, env.half_size = {})", self.env.half_size),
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
/// `[1, 2]`, `{ kind = "uniform" }`), and as a plain string if it is not valid TOML.
fn parse_set(set: &str) -> Result<toml::Value> {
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

fn from_value(value: toml::Value) -> Result<ExperimentConfig> {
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
    use cwyc_core::{GoalProposalConfig, PlannerConfig, SelectorConfig};

    fn layers(preset: &str, sets: &[&str]) -> ConfigLayers {
        ConfigLayers {
            preset: Some(preset.into()),
            sets: sets.iter().map(|s| s.to_string()).collect(),
            ..ConfigLayers::default()
        }
    }

    #[test]
    fn the_preset_key_selects_the_preset_wherever_it_is_given() {
        let sac = layers("sac", &[]).resolve().unwrap();
        let by_set = ConfigLayers {
            sets: vec!["preset=sac".into()],
            ..ConfigLayers::default()
        }
        .resolve()
        .unwrap();
        assert_eq!(by_set, sac);
        let by_file = ConfigLayers {
            file: Some(("f.toml".into(), "preset = \"sac\"\nseed = 3\n".into())),
            ..ConfigLayers::default()
        }
        .resolve()
        .unwrap();
        assert_eq!(by_file.agent, sac.agent);
        assert_eq!((by_file.preset.as_str(), by_file.seed), ("sac", 3));
        // A run's own config.toml used as a file reproduces that run.
        let own = ConfigLayers {
            file: Some(("config.toml".into(), sac.to_toml_string().unwrap())),
            ..ConfigLayers::default()
        }
        .resolve()
        .unwrap();
        assert_eq!(own, sac);
        let env = ConfigLayers {
            sets: vec!["env_preset=distractor".into()],
            ..ConfigLayers::default()
        }
        .resolve()
        .unwrap();
        assert_eq!(env.env, ArenaConfig::preset("distractor").unwrap());
        for (layers, needle) in [
            (
                layers("cwyc", &["preset=sac"]),
                "contradicts `cwyc` from the preset argument",
            ),
            (
                ConfigLayers {
                    file: Some(("f.toml".into(), "preset = \"crafted\"".into())),
                    sets: vec!["preset=sac".into()],
                    ..ConfigLayers::default()
                },
                "contradicts `crafted` from preset in f.toml",
            ),
            (layers("cwyc", &["preset=bogus"]), "contradicts"),
            (
                ConfigLayers {
                    sets: vec!["preset=bogus".into()],
                    ..ConfigLayers::default()
                },
                "bogus",
            ),
            (
                ConfigLayers {
                    sets: vec!["env_preset=moon".into()],
                    ..ConfigLayers::default()
                },
                "moon",
            ),
            (layers("cwyc", &["preset=3"]), "must be a string"),
        ] {
            let err = layers.resolve().unwrap_err().to_string();
            assert!(err.contains(needle), "{err}");
        }
        let mut text = sac.to_toml_string().unwrap();
        text = text.replace("preset = \"sac\"", "preset = \"bogus\"");
        let err = ExperimentConfig::from_toml_str(&text, "config.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bogus"), "{err}");
    }

    #[test]
    fn every_preset_resolves_on_every_arena() {
        for p in PRESETS {
            assert!(!p.description().is_empty(), "{} has no description", p.name);
            for (env, _) in crate::PRESETS {
                let c = ConfigLayers {
                    env_preset: Some(env.to_string()),
                    ..layers(p.name, &[])
                }
                .resolve()
                .unwrap_or_else(|e| panic!("{} on {env}: {e}", p.name));
                assert_eq!(c.preset, p.name);
                // The written config reads back to the same value.
                let text = c.to_toml_string().unwrap();
                assert_eq!(ExperimentConfig::from_toml_str(&text, "t").unwrap(), c);
            }
        }
    }

    #[test]
    fn presets_select_their_alternatives() {
        let sac = layers("sac", &[]).resolve().unwrap();
        assert!(matches!(sac.agent.selector, SelectorConfig::Uniform(_)));
        assert!(matches!(sac.agent.planner, PlannerConfig::Direct(_)));
        let crafted = layers("crafted", &[]).resolve().unwrap();
        assert!(matches!(crafted.agent.planner, PlannerConfig::Crafted(_)));
        assert!(matches!(
            crafted.agent.goal_proposal,
            GoalProposalConfig::Crafted(_)
        ));
        let cwyc = layers("cwyc", &[]).resolve().unwrap();
        assert_eq!(cwyc, ExperimentConfig::default());
    }

    #[test]
    fn sets_override_and_switch_kinds() {
        let c = layers(
            "cwyc",
            &[
                "agent.sac.lr=0.001",
                "seed=7",
                "agent.planner.kind=\"direct\"",
            ],
        )
        .resolve()
        .unwrap();
        assert_eq!(c.agent.sac.lr, 0.001);
        assert_eq!(c.seed, 7);
        assert!(matches!(c.agent.planner, PlannerConfig::Direct(_)));
        // Switching back to the learned kinds from a preset that replaced them gives every
        // setting of the learned kind its default, not some older value.
        let c = layers(
            "crafted",
            &[
                "agent.planner.kind=learned",
                "agent.goal_proposal.kind=learned",
            ],
        )
        .resolve()
        .unwrap();
        assert_eq!(c.agent, AgentConfig::default());
        // A bare word is a string.
        let c = layers("cwyc", &["agent.selector.kind=uniform"])
            .resolve()
            .unwrap();
        assert!(matches!(c.agent.selector, SelectorConfig::Uniform(_)));
        let c = layers(
            "cwyc",
            &["agent.sac.entropy={ mode = \"auto\", initial_alpha = 0.1 }"],
        )
        .resolve()
        .unwrap();
        assert!(matches!(
            c.agent.sac.entropy,
            cwyc_core::Entropy::Auto { initial_alpha, target: None } if initial_alpha == 0.1
        ));
    }

    #[test]
    fn errors_name_the_key() {
        let e = layers("cwyc", &["agent.sac.lrr=0.1"])
            .resolve()
            .unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("agent.sac") && msg.contains("lrr"), "{msg}");
        let e = layers("cwyc", &["agent.sac.lr=fast"])
            .resolve()
            .unwrap_err();
        assert!(e.to_string().contains("agent.sac.lr"), "{e}");
        let e = layers("cwyc", &["seed"]).resolve().unwrap_err();
        assert!(e.to_string().contains("key.path=value"), "{e}");
        let e = layers("nope", &[]).resolve().unwrap_err();
        assert!(matches!(e, Error::UnknownPreset { .. }), "{e}");
        let e = layers("cwyc", &["agent.rollouts=0"]).resolve().unwrap_err();
        assert!(e.to_string().contains("agent.rollouts"), "{e}");
        let e = layers("cwyc", &["agent.sac.lr=-1"]).resolve().unwrap_err();
        assert!(e.to_string().contains("agent.sac"), "{e}");
    }

    #[test]
    fn same_run_ignores_budget_only() {
        let a = ExperimentConfig::default();
        let mut b = a.clone();
        b.steps += 1;
        b.run.scene_every = 3;
        assert!(a.same_run_as(&b));
        b.seed = 1;
        assert!(!a.same_run_as(&b));
    }
}
