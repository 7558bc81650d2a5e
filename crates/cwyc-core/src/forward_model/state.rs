//! The checkpoint: [`ForwardModelState`] (weights, Adam moments, normalisers, error
//! statistics, replay), what [`ForwardModel::state`] returns, and its checked restore into a
//! model built from the same settings.

use serde::{Deserialize, Serialize};

use super::{COMPONENT, ForwardModel, RunningStats, tensor_err};
use crate::error::{Error, Result};
use crate::nn;
use crate::optim::AdamState;
use crate::rng::Rng;

/// The checkpoint state of a [`ForwardModel`]: its learned values only (the settings, widths
/// and goal spaces come from the config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForwardModelState {
    /// MLP parameters in [`Mlp::vars`] order.
    ///
    /// [`Mlp::vars`]: crate::nn::Mlp::vars
    pub weights: Vec<Vec<f32>>,
    /// Adam moments.
    pub adam: AdamState,
    /// Observation normaliser.
    pub obs_stats: RunningStats,
    /// Action normaliser.
    pub act_stats: RunningStats,
    /// Running statistics of the absolute prediction error (original surprise).
    pub err_stats: RunningStats,
    /// Stored transitions `(s, a, s')`, row-major.
    pub buffer: Vec<f32>,
    /// Next ring position once the buffer is full.
    pub next: usize,
    /// Number of [`ForwardModel::update`] calls.
    pub updates: u64,
}

impl ForwardModel {
    /// The checkpoint state.
    ///
    /// # Errors
    /// [`Error::Tensor`] if the weights cannot be read.
    pub fn state(&self) -> Result<ForwardModelState> {
        Ok(ForwardModelState {
            weights: nn::export_vars(&self.mlp.vars()).map_err(tensor_err)?,
            adam: self.adam.state(),
            obs_stats: self.obs_stats.clone(),
            act_stats: self.act_stats.clone(),
            err_stats: self.err_stats.clone(),
            buffer: self.buffer.clone(),
            next: self.next,
            updates: self.updates,
        })
    }

    /// Puts a checkpoint state back into a model built from the same settings; it continues
    /// exactly where the saved one was (with the rule it has now). Nothing changes unless the
    /// whole state fits.
    ///
    /// # Errors
    /// [`Error::State`] naming `forward_model` if weights, moments, normalisers or the replay
    /// do not fit the settings.
    pub fn restore(&mut self, state: ForwardModelState) -> Result<()> {
        let mut m = self.restored(state)?;
        std::mem::swap(&mut m.rule, &mut self.rule);
        *self = m;
        Ok(())
    }

    /// A model of this one's settings holding `state`.
    fn restored(&self, state: ForwardModelState) -> Result<Self> {
        // Initial weights are drawn and then overwritten by the state.
        let mut m = Self::new(
            &self.config,
            self.obs_dim,
            self.act_dim,
            self.goal_spaces.clone(),
            &mut Rng::seed_from_u64(0),
        )?;
        m.goal_scales = self.goal_scales.clone();
        let bad = |reason: String| Error::State {
            component: COMPONENT.into(),
            reason,
        };
        if !state.weights.iter().flatten().all(|x| x.is_finite()) {
            return Err(bad("non-finite weight".into()));
        }
        nn::import_vars(&m.mlp.vars(), &state.weights).map_err(|e| bad(e.to_string()))?;
        if !nn::all_finite(&m.mlp.vars()).map_err(|e| bad(e.to_string()))? {
            return Err(bad("non-finite weight".into()));
        }
        m.adam
            .load_state(state.adam)
            .map_err(|e| bad(e.to_string()))?;
        if !state.buffer.len().is_multiple_of(m.row()) {
            return Err(bad(
                "buffer length is not a whole number of transitions".into()
            ));
        }
        if !state.buffer.iter().all(|x| x.is_finite()) {
            return Err(bad("non-finite value in the replay buffer".into()));
        }
        let cap = m.config.capacity.saturating_mul(m.row());
        if state.buffer.len() > cap {
            return Err(bad(format!(
                "buffer holds {} values, capacity is {cap}",
                state.buffer.len()
            )));
        }
        if state.next >= m.config.capacity {
            return Err(bad(format!(
                "write position {} not below capacity {}",
                state.next, m.config.capacity
            )));
        }
        for (what, stats, dim) in [
            ("obs_stats", &state.obs_stats, m.obs_dim),
            ("act_stats", &state.act_stats, m.act_dim),
            ("err_stats", &state.err_stats, m.obs_dim),
        ] {
            if stats.mean.len() != dim || stats.m2.len() != dim {
                return Err(bad(format!(
                    "{what} has width {}, expected {dim}",
                    stats.mean.len()
                )));
            }
            let finite = stats.mean.iter().chain(&stats.m2).all(|x| x.is_finite());
            if !(finite && stats.count.is_finite() && stats.count >= 0.0) {
                return Err(bad(format!("{what} holds non-finite or negative values")));
            }
        }
        m.obs_stats = state.obs_stats;
        m.act_stats = state.act_stats;
        m.err_stats = state.err_stats;
        m.buffer = state.buffer;
        m.next = state.next;
        m.updates = state.updates;
        Ok(m)
    }
}
