//! [`ForwardModelConfig`], the settings of the forward model (architecture, Adam, batches,
//! replay capacity, normalisation, Suppl. A.8 and D) and of its surprise rule (Eqs. S13–S14),
//! with their defaults (paper vs original per field) and checks.

use serde::{Deserialize, Serialize};

use super::SurpriseConfig;
use crate::error::{Error, Result};
use crate::nn::Activation;

/// Settings of the forward model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForwardModelConfig {
    /// Hidden layer widths. Paper: [64, 64] (Suppl. D); original: 9 × 100.
    pub hidden: Vec<usize>,
    /// Hidden activation. Paper: silent; original: tanh.
    pub activation: Activation,
    /// Adam learning rate. Paper and original: 1e-4; ours 1e-3 (module docs: surprise).
    pub lr: f64,
    /// Adam ε. Paper: silent (we use PyTorch's 1e-8); original 1e-5.
    pub adam_eps: f64,
    /// Batch size. Paper and original: 64.
    pub batch_size: usize,
    /// Gradient steps per [`ForwardModel::update`] (training cycle). Paper and original: 100;
    /// ours 1000 (module docs: surprise).
    ///
    /// [`ForwardModel::update`]: super::ForwardModel::update
    pub iterations: usize,
    /// Transitions kept for training (FIFO). Paper: silent; original 10⁶.
    pub capacity: usize,
    /// Normalise inputs and the `Δs` target with running statistics. Paper: silent;
    /// original: yes.
    pub normalize: bool,
    /// How surprise is computed. Paper: `derivative`; original: `running_error`.
    pub surprise: SurpriseConfig,
}

impl Default for ForwardModelConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            lr: 1e-3,
            adam_eps: 1e-8,
            batch_size: 64,
            iterations: 1000,
            capacity: 1_000_000,
            normalize: true,
            surprise: SurpriseConfig::default(),
        }
    }
}

impl ForwardModelConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Config {
                field: format!("forward_model.{field}"),
                reason: reason.into(),
            })
        };
        if self.hidden.contains(&0) {
            return bad("hidden", "layer widths must be positive");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be positive");
        }
        if !(self.adam_eps.is_finite() && self.adam_eps > 0.0) {
            return bad("adam_eps", "must be positive");
        }
        if self.batch_size == 0 || self.capacity == 0 {
            return bad("batch_size", "batch size and capacity must be positive");
        }
        self.surprise.validate()
    }
}
