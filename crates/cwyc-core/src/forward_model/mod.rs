//! Forward model and surprise (components \[2\] and \[8\] of Fig. 2; paper Suppl. A.2 and G).
//!
//! - The model `f(s, a) → Δs` is an MLP trained with the square loss and Adam (Suppl. A.8).
//! - Prediction error, Eq. S3: `e(t) = ‖(f(s_t, a_t) + s_t) − s_{t+1}‖²`, and per goal space
//!   `e_i(t) = Σ_{d ∈ m_i} (ŝ_{t+1,d} − s_{t+1,d})²` (raw units).
//! - Surprise, Eqs. S13–S14: `surprise.rs`, the trait [`SurpriseRule`] with the paper's rule
//!   and the original's; the model holds the rule its config names and applies it to a
//!   rollout ([`ForwardModel::surprise`]).
//! - Checkpoints ([`ForwardModel::state`]) hold the learned values only (weights, Adam
//!   moments, normalisers, error statistics, replay); the settings come from the config when
//!   the model is built again ([`ForwardModel::restore`]).
//!
//! Choices (paper vs original):
//! - Architecture: paper 2 × 64 (default); the original 9 × 100. Activation: paper silent, the
//!   original's tanh.
//! - Inputs and target are normalised with running mean/std (std floor 0.01) of the stored
//!   observations and actions, and the network predicts the normalised `Δs` (original; the
//!   paper is silent). Without it, coordinates in ±10 next to flags in {0, 1} make the square
//!   loss dominated by the large coordinates ([`ForwardModelConfig::normalize`]).
//! - Paper and original: lr 1e-4, batch 64, 100 iterations per cycle; ours lr 1e-3 and 1000
//!   iterations, batch 64 (why: `docs/components.md`, forward model). Adam ε 1e-8
//!   (PyTorch default; the original used 1e-5).
//! - The replay holds transitions FIFO (capacity 10⁶ as the original) and batches draw
//!   transitions uniformly (the original drew an episode, then a step).
//! - Surprise is computed with `&self` before the model trains on the rollout, so each
//!   rollout is judged by a model that has not yet seen it (the training loop's order).
//! - Training and prediction run through a hand-written forward and backward pass
//!   (`dense::MlpStep`, tested against candle's autograd) with `tanh` as a rational
//!   approximation (max error 4.3·10⁻⁷, `dense::fast_tanh`): the 1000 steps of an update took
//!   0.29 s through candle and take 0.07 s (`docs/benchmarks.md`). The parameters stay candle
//!   variables (the checkpoint holds them as plain vectors).
//!
//! Files, by role:
//! - `mod.rs`: [`ForwardModel`], its construction, replay and surprise rule;
//! - `config.rs`: [`ForwardModelConfig`] (defaults, checks);
//! - `stats.rs`: [`RunningStats`], the normalisers and error statistics;
//! - `predict.rs`: prediction and the prediction error of Eq. S3;
//! - `train.rs`: [`ForwardModel::update`], the training batches;
//! - `state.rs`: the checkpoint ([`ForwardModelState`]) and its restore;
//! - `surprise.rs`: the surprise rules (Eqs. S13–S14);
//! - `tests.rs`: the tests.

mod config;
mod predict;
mod state;
mod stats;
pub mod surprise;
#[cfg(test)]
mod tests;
mod train;

pub use config::ForwardModelConfig;
pub use state::ForwardModelState;
pub use stats::RunningStats;
use stats::STD_FLOOR;
pub use surprise::{
    DerivativeSurprise, NoSurprise, RunningErrorSurprise, ShortRollouts, SurpriseConfig,
    SurpriseRule, derivative_surprise, robust_derivative_surprise,
};

use candle_core::Device;

use crate::dense::MlpStep;
use crate::error::{Error, Result};
use crate::nn::Mlp;
use crate::optim::{Adam, AdamConfig};
use crate::rng::Rng;
use crate::rollout_record::{Rollout, Surprise};
use crate::task::GoalSpace;

const COMPONENT: &str = "forward_model";

fn tensor_err(source: candle_core::Error) -> Error {
    Error::Tensor {
        component: COMPONENT.into(),
        source,
    }
}

/// The forward model with its replay, normalisers and optimiser.
pub struct ForwardModel {
    config: ForwardModelConfig,
    obs_dim: usize,
    act_dim: usize,
    goal_spaces: Vec<GoalSpace>,
    mlp: Mlp,
    adam: Adam,
    obs_stats: RunningStats,
    act_stats: RunningStats,
    err_stats: RunningStats,
    buffer: Vec<f32>,
    next: usize,
    updates: u64,
    /// Buffers of the hand-written training step.
    step: MlpStep,
    /// The surprise rule ([`ForwardModelConfig::surprise`] or one set by the program).
    rule: Box<dyn SurpriseRule>,
    /// Each goal space's length scale (its task's δ; 1 unless set,
    /// [`ForwardModel::with_goal_scales`]): the derivative rules' `min_jump` is in units of
    /// its square.
    goal_scales: Vec<f64>,
}

impl ForwardModel {
    /// A fresh model for observations of `obs_dim`, actions of `act_dim` and the tasks' goal
    /// spaces (surprise is reported per task), initialised from `rng`.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or a goal space outside the observation.
    pub fn new(
        config: &ForwardModelConfig,
        obs_dim: usize,
        act_dim: usize,
        goal_spaces: Vec<GoalSpace>,
        rng: &mut Rng,
    ) -> Result<Self> {
        config.validate()?;
        if goal_spaces
            .iter()
            .any(|g| g.indices.iter().any(|&i| i >= obs_dim))
        {
            return Err(Error::Config {
                field: "forward_model.goal_spaces".into(),
                reason: format!("a coordinate lies outside the observation of {obs_dim}"),
            });
        }
        let goal_spaces_len = goal_spaces.len();
        let dev = Device::Cpu;
        let mlp = Mlp::init(
            obs_dim + act_dim,
            &config.hidden,
            obs_dim,
            config.activation,
            rng,
            &dev,
        )
        .map_err(tensor_err)?;
        let step = MlpStep::new(&mlp);
        let adam = Adam::new(
            mlp.vars(),
            AdamConfig {
                lr: config.lr,
                eps: config.adam_eps,
                ..AdamConfig::default()
            },
        );
        Ok(Self {
            config: config.clone(),
            obs_dim,
            act_dim,
            goal_spaces,
            mlp,
            adam,
            obs_stats: RunningStats::new(obs_dim),
            act_stats: RunningStats::new(act_dim),
            err_stats: RunningStats::new(obs_dim),
            buffer: Vec::new(),
            next: 0,
            updates: 0,
            step,
            rule: surprise::build(&config.surprise)?,
            goal_scales: vec![1.0; goal_spaces_len],
        })
    }

    /// The same model with each goal space's length scale set (the agent gives its tasks'
    /// δ): the derivative rules read `min_jump` in units of `scale²`, so the floor is a jump
    /// of the error worth `√min_jump · δ` (0.1 δ by default) in every world
    /// (`docs/components.md`, "Scales").
    ///
    /// # Errors
    /// [`Error::Config`] naming `forward_model.goal_scales` unless there is one positive,
    /// finite scale per goal space.
    pub fn with_goal_scales(mut self, scales: &[f32]) -> Result<Self> {
        if scales.len() != self.goal_spaces.len()
            || !scales.iter().all(|s| s.is_finite() && *s > 0.0)
        {
            return Err(Error::Config {
                field: "forward_model.goal_scales".into(),
                reason: format!(
                    "need one positive scale for each of the {} goal spaces, got {scales:?}",
                    self.goal_spaces.len()
                ),
            });
        }
        self.goal_scales = scales.iter().map(|&s| f64::from(s)).collect();
        Ok(self)
    }

    /// Each goal space's length scale ([`ForwardModel::with_goal_scales`]).
    pub fn goal_scales(&self) -> &[f64] {
        &self.goal_scales
    }

    fn row(&self) -> usize {
        2 * self.obs_dim + self.act_dim
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.buffer.len() / self.row()
    }

    /// Whether no transition is stored.
    pub fn is_empty(&self) -> bool {
        self.buffer.is_empty()
    }

    /// Number of [`ForwardModel::update`] calls so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Stores the rollout's transitions and updates the normalisers.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a rollout of other widths (its values are finite by
    /// construction, [`Rollout::new`]).
    pub fn observe(&mut self, r: &Rollout) -> Result<()> {
        self.check_dims(r)?;
        let cap = self.config.capacity * self.row();
        for t in 0..r.len() {
            self.obs_stats.push(r.obs(t));
            self.act_stats.push(r.action(t));
            let row: Vec<f32> = [r.obs(t), r.action(t), r.obs(t + 1)].concat();
            if self.buffer.len() < cap {
                self.buffer.extend_from_slice(&row);
            } else {
                let at = self.next * self.row();
                self.buffer[at..at + row.len()].copy_from_slice(&row);
                self.next = (self.next + 1) % self.config.capacity;
            }
        }
        Ok(())
    }

    /// The widths of a rollout (its lengths are consistent by construction).
    fn check_dims(&self, r: &Rollout) -> Result<()> {
        for (what, expected, got) in [
            (
                "forward_model: observation width",
                self.obs_dim,
                r.obs_dim(),
            ),
            ("forward_model: action width", self.act_dim, r.action_dim()),
        ] {
            if expected != got {
                return Err(Error::Dimension {
                    what: what.into(),
                    expected,
                    got,
                });
            }
        }
        Ok(())
    }

    /// The configured surprise rule ([`ForwardModelConfig::surprise`], or the last one given
    /// to [`ForwardModel::set_surprise_config`]); after [`ForwardModel::set_surprise_rule`]
    /// it no longer describes the rule in force.
    pub fn surprise_config(&self) -> &SurpriseConfig {
        &self.config.surprise
    }

    /// Whether the model has all-time error statistics, which the original's rule
    /// ([`SurpriseConfig::RunningError`]) needs; they are kept only while training with a rule
    /// that asks for them ([`SurpriseRule::keeps_error_statistics`]).
    pub fn has_error_statistics(&self) -> bool {
        self.err_stats.count() > 0.0
    }

    /// All-time statistics of the absolute prediction error per observation dimension over
    /// the training batches (empty unless the rule keeps them).
    pub fn error_statistics(&self) -> &RunningStats {
        &self.err_stats
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// The tasks' goal spaces (surprise is reported per task).
    pub fn goal_spaces(&self) -> &[GoalSpace] {
        &self.goal_spaces
    }

    /// Replaces the surprise rule by the one `surprise` names (the model, its statistics and
    /// its training are unchanged), so that diagnostics can compare the rules on one trained
    /// model.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings (the rule is then unchanged).
    pub fn set_surprise_config(&mut self, surprise: SurpriseConfig) -> Result<()> {
        self.rule = surprise::build(&surprise)?;
        self.config.surprise = surprise;
        Ok(())
    }

    /// Puts a rule of your own in place of the configured one.
    pub fn set_surprise_rule(&mut self, rule: Box<dyn SurpriseRule>) {
        self.rule = rule;
    }

    /// The installed surprise rule's name ([`SurpriseRule::name`]).
    pub fn surprise_rule_name(&self) -> &str {
        self.rule.name()
    }

    /// The surprise mask of a rollout (`T × K`) under the model's rule ([`SurpriseRule`]),
    /// before the model has trained on it.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a rollout of other widths or lengths; the rule's errors
    /// ([`Error::NonFinite`] naming `forward_model` if the prediction is not finite).
    pub fn surprise(&self, r: &Rollout) -> Result<Surprise> {
        self.check_dims(r)?;
        self.rule.surprise(self, r)
    }
}

fn check_finite(x: &[f32]) -> Result<()> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite {
            what: format!("{COMPONENT}: prediction error"),
        })
    }
}
