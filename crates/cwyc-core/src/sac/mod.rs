//! Goal-conditioned soft actor-critic: one learner per task (paper §A.7, Suppl. D).
//!
//! The policy and critics see the goal next to the observation, `s̃ = [s, g]` (UVFA, Schaul et
//! al. 2015; the original did the same with absolute goals and no input normalisation,
//! `docs/original.md` §12).
//!
//! # What is followed from where
//!
//! | aspect | here (default) | original (`docs/original.md` §12) | why |
//! |---|---|---|---|
//! | value function | twin Q + twin target Q, **no V network** (SAC v2, Haarnoja et al. 2018b) | V and target V (SAC v1) | v2 is the maintained form; one network fewer, same fixed point |
//! | critic target | `y = c·r + γ(1−d)(min_k Q̄_k(s̃',a') − α log π(a'|s̃'))`, `a' ~ π(·|s̃')` | `c·r + γ(1−d)V̄(s')` | the soft state value estimated from the target Qs replaces V̄ |
//! | actor loss | `E[α log π(ã|s̃) − min_k Q_k(s̃,ã)]` ([`ActorCritic::Min`]) | `Q₁` only ([`ActorCritic::Q1`]) | the min is SAC v2/TD3 practice and reduces over-estimation; `Q1` is offered |
//! | temperature | fixed `α` with reward scale `c` = 5 ([`Entropy::Fixed`], Suppl. D) **or** tuned to a target entropy ([`Entropy::Auto`], SAC v2 Eq. 18) | fixed, α = 1 with c = 5 (≡ α = 0.2) | the paper's values are the default; auto-tuning is current practice |
//! | time limit | bootstraps through truncation; only `terminal` stops it | treated as terminal (`docs/original.md` §13) | Pardo et al. 2018; [`SacConfig::time_limit_as_terminal`] restores the original |
//! | target init | copy of the online critics | independent random init of V̄ | standard; the original only delays learning |
//! | update order | critic step, then actor step against the *updated* critics, then α, then Polyak | all four from the same pre-update parameters (one TF session call) | the sequential order is the reference PyTorch/SB3 order, matched by `bench/torch_sac.py` |
//! | 10⁻³ policy regulariser | not applied | computed but never added | same effect as the original |
//!
//! Initial weights and every noise sample come from our own [`Rng`]; optimizer moments, step
//! counters and `log α` are plain host state, so a checkpoint ([`checkpoint`]) restores a
//! learner bit for bit.
//!
//! # Performance
//! The gradient step does not use candle's autograd: [`Sac::update`] runs the hand-written
//! forward and backward of the whole step (`sac::fused`, the plan of `docs/sac.md`, P13):
//! gemm-crate matmuls straight on the parameters' candle storage, activations and gradients
//! in buffers preallocated per batch size, bias + ReLU and the tanh-Gaussian head as single
//! passes, and one policy forward for `[s̃'; s̃]`. The
//! gradients feed the fused in-place [`Adam`] (which also checks the new weights), then the
//! in-place Polyak update ([`ops::Polyak`]); the temperature stays on the host and the targets
//! are plain tensors. The candle graph of the same losses (`sac/reference.rs`, compiled for the
//! tests) is the readable spec: the hand-written gradients are checked against its autograd. Several learners are
//! trained in parallel with one OS thread per chunk of learners
//! ([`crate::task_learner::train_parallel`]); the step itself is single-threaded and does not read
//! `RAYON_NUM_THREADS`, but acting goes through candle, whose intra-op threads should be off
//! (`RAYON_NUM_THREADS=1`), see `docs/sac.md`.

pub mod checkpoint;
mod fused;
pub mod networks;
pub mod ops;
#[cfg(test)]
mod reference;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::optim::{Adam, AdamConfig, OptimError};
use crate::replay::Batch;
use crate::rng::Rng;
use networks::{Actor, Mode, TargetCritic, TwinCritic};

/// The entropy temperature α.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum Entropy {
    /// A fixed temperature. With [`SacConfig::reward_scale`] = 5 and α = 1 this is the paper's
    /// setting (Suppl. D "reward scale: 5"; SAC v1 fixes α = 1 and scales rewards instead).
    Fixed {
        /// The temperature α.
        alpha: f32,
    },
    /// α tuned by gradient descent on `J(α) = E[−α(log π(a|s) + H̄)]` (SAC v2, Haarnoja et al.
    /// 2018b, Eq. 18; parameterised as `log α`, the SB3 form).
    Auto {
        /// Target entropy `H̄`; `None` means `−action_dim` (the SAC v2 heuristic).
        target: Option<f32>,
        /// Initial α.
        initial_alpha: f32,
    },
}

/// The unit of distance of [`SacConfig::reward_scale`].
///
/// The SAC objective weighs the scaled reward against the entropy bonus `α H` (α = 1, in nats,
/// whatever the world): with the reward in a world's own units, how precisely a policy aims
/// for its goal against how much it explores depends on the world's scale. In the units of
/// the task's success radius δ it does not. Measured (`docs/components.md`, "Scales"): in a
/// world of `[−1, 1]²` with δ = 0.15, the world's units left both policies so noisy that
/// reaching took 11.5 steps to hand over (of 25) and the push after it succeeded in 0.6 of the
/// hand-overs; in units of δ, 6.3 steps and 0.84, and the push held ≥ 0.8 in three seeds. But
/// in a Python version of that world (contact judged at the step's end, goals up to 0.99 from
/// the centre) reaching stayed below 0.8 for 1.4·10⁴ env steps where the world's units reach
/// 1.0 by 4.5·10³; so `world` stays the default.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardUnit {
    /// `reward_scale` as it stands (the paper's, default; equal to `delta` where δ = 1).
    World,
    /// `reward_scale / δ` for a task of success radius δ (ours).
    Delta,
}

/// Which critic the actor loss uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorCritic {
    /// `min(Q₁, Q₂)` (SAC v2 / TD3 practice).
    Min,
    /// `Q₁` only (the original, `docs/original.md` §12).
    Q1,
}

/// Hyper-parameters of one SAC learner. `Default` gives the paper's values (Suppl. D).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Adam learning rate of the policy, the critics and `log α` (Suppl. D: 3·10⁻⁴).
    pub lr: f64,
    /// Mini-batch size (Suppl. D: 64).
    pub batch_size: usize,
    /// Discount γ (Suppl. D: 0.99). The agent caps it by the rollout length, see
    /// [`SacConfig::max_horizon_fraction`].
    pub discount: f32,
    /// Largest horizon `1/(1 − γ)` of the discount as a fraction of the rollout length `T_T`
    /// (ours; the paper has no such rule, default 0.4): the agent's learners use
    /// `γ = min(discount, 1 − 1/(max_horizon_fraction · T_T))` ([`SacConfig::for_rollout_len`]).
    /// On the arena (`T_T` = 1600) that is the paper's 0.99 exactly; on a world of 25-step
    /// episodes 0.9, of 40 steps 0.9375. Why (`docs/components.md`, "Scales"): a truncated
    /// rollout bootstraps, so with 0.99 a state of a 25-step world is valued over ≈ 100 steps
    /// it can never have, and the push learner of such a world, after a few hundred episodes
    /// that could not move the box, fell from 0.96–1.00 success to 0.63–0.82 for 10⁴ steps
    /// (3 seeds); at 0.9 it held 0.92–1.00. A large value (e.g. 1e9) keeps `discount` everywhere.
    pub max_horizon_fraction: f32,
    /// Polyak rate τ of the target critics, applied after every gradient step (Suppl. D: 5·10⁻³,
    /// target update interval 1).
    pub tau: f32,
    /// Hidden layer widths of the policy and each critic (Suppl. D: 2 layers of 256).
    pub hidden: Vec<usize>,
    /// Replay capacity in transitions (Suppl. D: 10⁶).
    pub buffer_size: usize,
    /// Gradient steps per training cycle (Suppl. D: 200 train iterations).
    pub train_iterations: usize,
    /// Reward scale `c` in the critic target (Suppl. D: 5), per unit of distance that
    /// [`SacConfig::reward_unit`] names.
    pub reward_scale: f32,
    /// The unit of distance the reward scale refers to (default `world`, the paper's:
    /// `reward_scale` as it stands; `delta`, ours: a task's learner scales its reward
    /// `−‖s − g‖` by `reward_scale / δ`). Equal wherever δ = 1, as on the arena. The agent
    /// applies it to the distance reward only: the sparse reward (0 / −1, HER's) has no unit.
    /// Not the default yet: it makes the point-mass push work but slows reaching in another
    /// world of that scale ([`RewardUnit`]).
    pub reward_unit: RewardUnit,
    /// The temperature (default: fixed α = 1, which with reward scale 5 is the paper's setting).
    pub entropy: Entropy,
    /// Which critic the actor loss uses (default `min`, current practice; `q1` is the original).
    pub actor_critic: ActorCritic,
    /// Treat time-limit truncations as terminal, as the original did (default `false`).
    pub time_limit_as_terminal: bool,
    /// Lower bound of the policy's log-std (default −5, CleanRL; the original clipped at −20).
    pub log_std_min: f32,
    /// Upper bound of the policy's log-std (default 2, as the original).
    pub log_std_max: f32,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            batch_size: 64,
            discount: 0.99,
            max_horizon_fraction: 0.4,
            tau: 5e-3,
            hidden: vec![256, 256],
            buffer_size: 1_000_000,
            train_iterations: 200,
            reward_scale: 5.0,
            reward_unit: RewardUnit::World,
            entropy: Entropy::Fixed { alpha: 1.0 },
            actor_critic: ActorCritic::Min,
            time_limit_as_terminal: false,
            log_std_min: -5.0,
            log_std_max: 2.0,
        }
    }
}

/// How errors name a learner: ``learner `tool` ``.
pub(crate) fn learner(name: &str) -> String {
    format!("learner `{name}`")
}

fn bad(field: &str, reason: &str) -> Error {
    Error::Config {
        field: format!("sac.{field}"),
        reason: reason.into(),
    }
}

impl SacConfig {
    /// The discount a learner of rollouts of at most `rollout_len` (`T_T`) steps uses:
    /// `min(discount, max(0, 1 − 1/(max_horizon_fraction · T_T)))` (see
    /// [`SacConfig::max_horizon_fraction`]).
    pub fn discount_for(&self, rollout_len: usize) -> f32 {
        let cap = 1.0 - 1.0 / (f64::from(self.max_horizon_fraction) * rollout_len as f64);
        // Computed in f64 and compared there, so that the paper's 0.99 is kept bit for bit
        // wherever the cap is above it.
        if cap >= f64::from(self.discount) {
            self.discount
        } else {
            cap.max(0.0) as f32
        }
    }

    /// This config with [`SacConfig::discount_for`] `rollout_len` as its discount (and the
    /// fraction kept, so validation and serialisation still show the rule).
    pub fn for_rollout_len(&self, rollout_len: usize) -> Self {
        Self {
            discount: self.discount_for(rollout_len),
            ..self.clone()
        }
    }

    /// The reward scale a learner of a task of success radius `delta` uses:
    /// `reward_scale / δ` in units of δ ([`RewardUnit::Delta`]), else `reward_scale`.
    pub fn reward_scale_for(&self, delta: f32) -> f32 {
        match self.reward_unit {
            RewardUnit::Delta => self.reward_scale / delta,
            RewardUnit::World => self.reward_scale,
        }
    }

    /// The config of one task's learner, as the agent builds it: the discount for rollouts
    /// of `rollout_len` steps ([`SacConfig::for_rollout_len`]) and the reward scale for a
    /// task of success radius `delta` ([`SacConfig::reward_scale_for`]), with the unit then
    /// `world` (the scale is already in the task's units).
    pub fn for_task(&self, rollout_len: usize, delta: f32) -> Self {
        Self {
            reward_scale: self.reward_scale_for(delta),
            reward_unit: RewardUnit::World,
            ..self.for_rollout_len(rollout_len)
        }
    }

    /// Checks every value's range.
    ///
    /// # Errors
    /// [`Error::Config`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(bad("lr", "must be positive and finite"));
        }
        if self.batch_size == 0 {
            return Err(bad("batch_size", "must be positive"));
        }
        if !(0.0..=1.0).contains(&self.discount) {
            return Err(bad("discount", "must be in [0, 1]"));
        }
        if self.max_horizon_fraction.is_nan() || self.max_horizon_fraction <= 0.0 {
            return Err(bad(
                "max_horizon_fraction",
                "must be positive (a large value keeps `discount` at every rollout length)",
            ));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return Err(bad("tau", "must be in (0, 1]"));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(bad(
                "hidden",
                "needs at least one layer, all widths positive",
            ));
        }
        if self.buffer_size == 0 {
            return Err(bad("buffer_size", "must be positive"));
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return Err(bad("reward_scale", "must be positive and finite"));
        }
        match self.entropy {
            Entropy::Fixed { alpha } if !(alpha.is_finite() && alpha >= 0.0) => {
                return Err(bad("entropy.alpha", "must be finite and ≥ 0"));
            }
            Entropy::Auto {
                target,
                initial_alpha,
            } => {
                if !(initial_alpha.is_finite() && initial_alpha > 0.0) {
                    return Err(bad("entropy.initial_alpha", "must be positive and finite"));
                }
                if target.is_some_and(|t| !t.is_finite()) {
                    return Err(bad("entropy.target", "must be finite"));
                }
            }
            _ => {}
        }
        if !(self.log_std_min.is_finite()
            && self.log_std_max.is_finite()
            && self.log_std_min < self.log_std_max)
        {
            return Err(bad("log_std_min", "need finite log_std_min < log_std_max"));
        }
        Ok(())
    }
}

/// Diagnostics of one gradient step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SacLosses {
    /// `J_Q = ½ E[(Q₁ − y)²] + ½ E[(Q₂ − y)²]` (SAC v2 Eq. 5, summed over the twins).
    pub critic: f32,
    /// `J_π = E[α log π(ã|s̃) − Q(s̃, ã)]` (SAC v2 Eq. 7 with the reparameterisation).
    pub actor: f32,
    /// `J(α) = −log α · E[log π + H̄]` (0 for a fixed temperature).
    pub alpha_loss: f32,
    /// The temperature used in this step.
    pub alpha: f32,
    /// The policy's entropy estimate `−E[log π(ã|s̃)]`.
    pub entropy: f32,
    /// Mean `Q₁(s̃, a)` on the batch.
    pub q_mean: f32,
}

/// Adam on the scalar `log α`, on the host (one value; a tensor graph would cost more than the
/// arithmetic, `docs/sac.md` P10).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScalarAdam {
    /// First moment.
    pub m: f64,
    /// Second moment.
    pub v: f64,
    /// Steps taken.
    pub t: u64,
}

impl ScalarAdam {
    fn step(&mut self, x: &mut f32, g: f64, cfg: &AdamConfig) {
        self.t += 1;
        self.m = cfg.beta1 * self.m + (1.0 - cfg.beta1) * g;
        self.v = cfg.beta2 * self.v + (1.0 - cfg.beta2) * g * g;
        let mh = self.m / (1.0 - cfg.beta1.powi(self.t as i32));
        let vh = self.v / (1.0 - cfg.beta2.powi(self.t as i32));
        *x -= (cfg.lr * mh / (vh.sqrt() + cfg.eps)) as f32;
    }
}

/// One goal-conditioned SAC learner (policy, twin critics, target critics, optimizers, α).
pub struct Sac {
    name: String,
    config: SacConfig,
    obs_dim: usize,
    goal_dim: usize,
    action_dim: usize,
    actor: Actor,
    critic: TwinCritic,
    target: TargetCritic,
    actor_opt: Adam,
    critic_opt: Adam,
    log_alpha: f32,
    alpha_opt: ScalarAdam,
    updates: u64,
    dev: Device,
    /// Buffers of the hand-written gradient step ([`fused`]).
    work: fused::Workspace,
}

impl std::fmt::Debug for Sac {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sac")
            .field("name", &self.name)
            .field("obs_dim", &self.obs_dim)
            .field("goal_dim", &self.goal_dim)
            .field("action_dim", &self.action_dim)
            .field("updates", &self.updates)
            .field("alpha", &self.alpha())
            .finish_non_exhaustive()
    }
}

impl Sac {
    /// A fresh learner. All initial weights are drawn from `rng` in a fixed order (policy trunk,
    /// heads, `Q₁`, `Q₂`); the targets start as copies of the critics.
    ///
    /// # Errors
    /// [`Error::Config`] for an invalid config or a zero observation/action width.
    pub fn new(
        obs_dim: usize,
        goal_dim: usize,
        action_dim: usize,
        config: &SacConfig,
        rng: &mut Rng,
        name: impl Into<String>,
    ) -> Result<Self> {
        config.validate()?;
        if obs_dim == 0 || action_dim == 0 {
            return Err(bad("obs_dim/action_dim", "must be positive"));
        }
        let name = name.into();
        let dev = Device::Cpu;
        let ce = |source| Error::Tensor {
            component: learner(&name),
            source,
        };
        let input = obs_dim + goal_dim;
        let actor = Actor::init(
            input,
            &config.hidden,
            action_dim,
            (config.log_std_min, config.log_std_max),
            rng,
            &dev,
        )
        .map_err(ce)?;
        let critic = TwinCritic::init(input + action_dim, &config.hidden, rng, &dev).map_err(ce)?;
        let target = TargetCritic::copy_of(&critic).map_err(ce)?;
        let adam = AdamConfig {
            lr: config.lr,
            ..AdamConfig::default()
        };
        let log_alpha = match config.entropy {
            Entropy::Fixed { alpha } => alpha.ln(),
            Entropy::Auto { initial_alpha, .. } => initial_alpha.ln(),
        };
        Ok(Self {
            actor_opt: Adam::new(actor.vars(), adam),
            critic_opt: Adam::new(critic.vars(), adam),
            name,
            config: config.clone(),
            obs_dim,
            goal_dim,
            action_dim,
            actor,
            critic,
            target,
            log_alpha,
            alpha_opt: ScalarAdam::default(),
            updates: 0,
            dev,
            work: fused::Workspace::new(input, &config.hidden, action_dim),
        })
    }

    /// The learner's name (used in every error).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// `(obs_dim, goal_dim, action_dim)`.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.obs_dim, self.goal_dim, self.action_dim)
    }

    /// Gradient steps taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The current temperature α (0 for `Fixed { alpha: 0 }`).
    pub fn alpha(&self) -> f32 {
        match self.config.entropy {
            Entropy::Fixed { alpha } => alpha,
            Entropy::Auto { .. } => self.log_alpha.exp(),
        }
    }

    /// The target entropy `H̄` of automatic tuning (`None` for a fixed temperature).
    pub fn target_entropy(&self) -> Option<f32> {
        match self.config.entropy {
            Entropy::Fixed { .. } => None,
            Entropy::Auto { target, .. } => Some(target.unwrap_or(-(self.action_dim as f32))),
        }
    }

    /// The policy.
    pub fn actor(&self) -> &Actor {
        &self.actor
    }

    /// The online critics.
    pub fn critic(&self) -> &TwinCritic {
        &self.critic
    }

    fn candle(&self) -> impl Fn(candle_core::Error) -> Error + '_ {
        move |source| Error::Tensor {
            component: learner(&self.name),
            source,
        }
    }

    fn check_input(&self, what: &str, v: &[f32], n: usize) -> Result<()> {
        if v.len() != n {
            return Err(Error::Dimension {
                what: format!("{}: {what}", learner(&self.name)),
                expected: n,
                got: v.len(),
            });
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(self.non_finite(what));
        }
        Ok(())
    }

    fn non_finite(&self, what: impl std::fmt::Display) -> Error {
        Error::NonFinite {
            what: format!("{}: {what}", learner(&self.name)),
        }
    }

    /// An action for one observation and goal, in `[-1, 1]^action_dim`.
    ///
    /// `deterministic` gives the policy's mode `tanh(μ)` (evaluation) and draws nothing from
    /// `rng`; otherwise `tanh(μ + σ·ε)` with `ε` drawn from `rng` (exploration during
    /// training, as the original; no random warm-up actions, `docs/original.md` §12).
    ///
    /// # Errors
    /// [`Error::Dimension`] for wrong lengths, [`Error::NonFinite`] for NaN/∞ in the inputs
    /// or the action.
    pub fn act(
        &self,
        obs: &[f32],
        goal: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        self.check_input("observation", obs, self.obs_dim)?;
        self.check_input("goal", goal, self.goal_dim)?;
        let mut x = Vec::with_capacity(self.obs_dim + self.goal_dim);
        x.extend_from_slice(obs);
        x.extend_from_slice(goal);
        let ce = self.candle();
        let s = Tensor::from_slice(&x, (1, x.len()), &self.dev).map_err(&ce)?;
        let (mean, log_std) = self.actor.heads(&s, Mode::Detached).map_err(&ce)?;
        let mean = mean
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(&ce)?;
        let a: Vec<f32> = if deterministic {
            mean.iter().map(|m| m.tanh()).collect()
        } else {
            let ls = log_std
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(&ce)?;
            mean.iter()
                .zip(&ls)
                .map(|(m, l)| (m + l.exp() * rng.normal()).tanh())
                .collect()
        };
        if a.iter().any(|x| !x.is_finite()) {
            return Err(self.non_finite("action (policy weights)"));
        }
        Ok(a)
    }

    fn check_batch(&self, b: &Batch) -> Result<()> {
        let n = b.size;
        if n == 0 {
            return Err(Error::Dimension {
                what: format!("{}: batch size", learner(&self.name)),
                expected: self.config.batch_size,
                got: 0,
            });
        }
        for (what, v, d) in [
            ("batch obs", &b.obs, self.obs_dim),
            ("batch goal", &b.goal, self.goal_dim),
            ("batch action", &b.action, self.action_dim),
            ("batch reward", &b.reward, 1),
            ("batch next_obs", &b.next_obs, self.obs_dim),
            ("batch terminal", &b.terminal, 1),
            ("batch truncated", &b.truncated, 1),
        ] {
            self.check_input(what, v, n * d)?;
        }
        Ok(())
    }

    fn opt_error(&self, net: &str, e: OptimError) -> Error {
        match e {
            OptimError::NonFinite { index, shape } => self.non_finite(format!(
                "{net} gradient (parameter {index}, shape {shape:?})"
            )),
            OptimError::Candle(source) => Error::Tensor {
                component: learner(&self.name),
                source,
            },
            other => Error::Optim {
                component: learner(&self.name),
                source: other,
            },
        }
    }

    /// One SAC gradient step on `batch`: critic step, actor step against the updated critics,
    /// temperature step (if automatic), Polyak update of the targets (SAC v2 Alg. 1).
    /// The `2·n·action_dim` noise samples are drawn from `rng` (next actions first).
    ///
    /// # Errors
    /// [`Error::Dimension`] for a malformed batch; [`Error::NonFinite`] naming the learner if
    /// a batch value, a loss, a gradient or a weight is NaN/∞. The check runs before the
    /// parameters it guards are written: a non-finite loss or gradient leaves the learner as it
    /// was before that network's step.
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<SacLosses> {
        self.check_batch(batch)?;
        let n = batch.size;
        rng.fill_normal(self.work.noise_mut(n));
        let alpha = self.alpha();
        let consts = self.step_consts();
        let ce = |source| Error::Tensor {
            component: learner(&self.name),
            source,
        };

        // The policy's parameters are only read until its own Adam step below.
        let pp = fused::Params::of_vars(self.actor_opt.vars()).map_err(ce)?;
        // Critic.
        let critic = {
            let qp = fused::Params::of_vars(self.critic_opt.vars()).map_err(ce)?;
            let tp = fused::Params::of_tensors(self.target.params.iter()).map_err(ce)?;
            self.work
                .critic_step(&pp, &qp, &tp, batch, self.obs_dim, &consts)
        };
        if !critic.loss.is_finite() {
            return Err(self.non_finite("critic loss"));
        }
        let bad_critic = self
            .critic_opt
            .step_flat(&self.work.g_critic)
            .map_err(|e| self.opt_error("critic", e))?;

        // Actor, against the updated critics.
        let actor = {
            let qp = fused::Params::of_vars(self.critic_opt.vars()).map_err(ce)?;
            self.work.actor_step(&pp, &qp, &consts)
        };
        drop(pp);
        if !actor.loss.is_finite() {
            return Err(self.non_finite("actor loss"));
        }
        let bad_actor = self
            .actor_opt
            .step_flat(&self.work.g_actor)
            .map_err(|e| self.opt_error("actor", e))?;
        let (critic_loss, q_mean) = (critic.loss, critic.q_mean);
        let (actor_loss, mean_logp) = (actor.loss, actor.mean_logp);

        // Temperature: ∂J(α)/∂log α = −(E[log π] + H̄).
        let mut alpha_loss = 0.0;
        if let Some(h) = self.target_entropy() {
            let g = -(mean_logp as f64 + h as f64);
            alpha_loss = (self.log_alpha as f64 * g) as f32;
            let cfg = *self.actor_opt.config();
            self.alpha_opt.step(&mut self.log_alpha, g, &cfg);
            if !self.log_alpha.is_finite() {
                return Err(self.non_finite("log alpha"));
            }
        }

        // Weights: Adam rejects non-finite gradients, but a finite step can still overflow; the
        // Adam pass checked every new weight (all of them get a gradient).
        for (net, bad) in [("actor", bad_actor), ("critic", bad_critic)] {
            if let Some(i) = bad {
                return Err(self.non_finite(format!("{net} weights (parameter {i})")));
            }
        }

        // Polyak averaging of the targets (in place, no graph; the op checks the new targets).
        let tau = self.config.tau;
        for (i, (t, v)) in self
            .target
            .params
            .iter()
            .zip(self.critic_opt.vars())
            .enumerate()
        {
            if t.inplace_op2(v.as_tensor(), &ops::Polyak(tau)).is_err() {
                return Err(self.non_finite(format!("target critic weights (parameter {i})")));
            }
        }
        self.updates += 1;
        Ok(SacLosses {
            critic: critic_loss,
            actor: actor_loss,
            alpha_loss,
            alpha,
            entropy: -mean_logp,
            q_mean,
        })
    }

    /// The config values and the temperature the hand-written step needs.
    fn step_consts(&self) -> fused::StepConsts {
        fused::StepConsts {
            alpha: self.alpha(),
            reward_scale: self.config.reward_scale,
            discount: self.config.discount,
            time_limit_as_terminal: self.config.time_limit_as_terminal,
            log_std_min: self.config.log_std_min,
            log_std_max: self.config.log_std_max,
            min_q: self.config.actor_critic == ActorCritic::Min,
        }
    }

    /// Checks every online and target weight for NaN/∞.
    ///
    /// # Errors
    /// [`Error::NonFinite`] naming the learner and the tensor.
    pub fn check_weights(&self) -> Result<()> {
        self.check_online_weights()?;
        for (i, t) in self.target.params.iter().enumerate() {
            if ops::first_non_finite(t).map_err(self.candle())?.is_some() {
                return Err(self.non_finite(format!("target critic weights (parameter {i})")));
            }
        }
        Ok(())
    }

    fn check_online_weights(&self) -> Result<()> {
        let groups: [(&str, Vec<Tensor>); 2] = [
            (
                "actor",
                self.actor
                    .vars()
                    .iter()
                    .map(|v| v.as_tensor().clone())
                    .collect(),
            ),
            (
                "critic",
                self.critic
                    .vars()
                    .iter()
                    .map(|v| v.as_tensor().clone())
                    .collect(),
            ),
        ];
        for (net, ts) in groups {
            for (i, t) in ts.iter().enumerate() {
                if ops::first_non_finite(t).map_err(self.candle())?.is_some() {
                    return Err(self.non_finite(format!("{net} weights (parameter {i})")));
                }
            }
        }
        Ok(())
    }

    /// The number of floating-point operations of the matmuls in one [`Sac::update`] with batch
    /// `n` (forward `2·n·in·out` per layer, weight gradient and input gradient the same again
    /// where computed), as in `docs/sac.md` P2: the nominal count, what autograd would do.
    pub fn update_flops(&self, n: usize) -> f64 {
        self.matmul_flops(n, false)
    }

    /// The matmul FLOPs the hand-written step (`sac::fused`) really computes in one
    /// [`Sac::update`] with batch `n`: [`Sac::update_flops`] less what the actor half skips
    /// (`docs/sac.md`): its backward passes through the frozen twins cover `n` rows together
    /// instead of `2n`, and their first layers only the action columns. A twin left with a
    /// single row is padded to two (at most 2 rows more), which this count leaves out.
    pub fn executed_update_flops(&self, n: usize) -> f64 {
        self.matmul_flops(n, true)
    }

    /// [`Sac::update_flops`] (`executed = false`) or [`Sac::executed_update_flops`].
    fn matmul_flops(&self, n: usize, executed: bool) -> f64 {
        let (i, a) = (self.obs_dim + self.goal_dim, self.action_dim);
        let h = &self.config.hidden;
        let chain = |input: usize, out: usize| -> Vec<(usize, usize)> {
            let mut d = vec![input];
            d.extend_from_slice(h);
            d.push(out);
            d.windows(2).map(|w| (w[0], w[1])).collect()
        };
        let f = |(x, y): (usize, usize)| 2.0 * n as f64 * x as f64 * y as f64;
        let policy: Vec<_> = {
            let mut l = chain(i, a);
            l.push((*h.last().unwrap_or(&i), a)); // second head
            l
        };
        let q = chain(i + a, 1);
        let fwd = |ls: &[(usize, usize)]| ls.iter().map(|&l| f(l)).sum::<f64>();
        // Critic: π(s') fwd, 2 target-Q fwd, 2 Q fwd, 2 Q bwd (weights all layers, inputs of
        // layers ≥ 2).
        let q_bwd_w = fwd(&q);
        let q_bwd_x = q.iter().skip(1).map(|&l| f(l)).sum::<f64>();
        let critic = fwd(&policy) + 4.0 * fwd(&q) + 2.0 * (q_bwd_w + q_bwd_x);
        // Actor: π fwd, 2 Q fwd, 2 Q bwd (inputs only, all layers; executed: n rows over both
        // twins, and of the first layer only the action columns), π bwd (weights; inputs of
        // layers ≥ 2).
        let q_frozen_bwd = if executed {
            f((a, q[0].1)) + q_bwd_x
        } else {
            2.0 * fwd(&q)
        };
        let pi_bwd = fwd(&policy) + policy.iter().skip(1).map(|&l| f(l)).sum::<f64>();
        let actor = fwd(&policy) + 2.0 * fwd(&q) + q_frozen_bwd + pi_bwd;
        critic + actor
    }
}

#[cfg(test)]
mod tests;
