//! The checkpoint of the relational networks: [`LearnedGoalsState`] (one [`NetState`] per
//! network: weights, Adam moments, buffers), what [`GoalProposer::state`] encodes, and its
//! checked restore. Learned values only; the settings come from the config.
//!
//! [`GoalProposer::state`]: crate::goal_proposal::GoalProposer::state

use serde::{Deserialize, Serialize};

use super::{RelationalGoals, RowBuffer, component, tensor_err};
use crate::error::{Error, Result};
use crate::nn;
use crate::optim::AdamState;
use crate::rng::Rng;

/// The checkpoint state of one network `G_{current→next}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetState {
    /// `w¹` per pair.
    pub w1: Vec<f32>,
    /// `w²` per pair.
    pub w2: Vec<f32>,
    /// `w³` per pair.
    pub w3: Vec<f32>,
    /// `β = ln γ`.
    pub beta: f32,
    /// Adam moments (over `w¹, w², w³, β`).
    pub adam: AdamState,
    /// Positive states.
    pub positives: RowBuffer,
    /// Undetermined states.
    pub negatives: RowBuffer,
    /// Whether new positives arrived while below [`LearnedGoalConfig::reset_below_positives`].
    ///
    /// [`LearnedGoalConfig::reset_below_positives`]: super::LearnedGoalConfig::reset_below_positives
    pub needs_reset: bool,
}

/// What [`RelationalGoals`] checkpoints ([`GoalProposer::state`], MessagePack): its learned
/// values only; the settings come from the config when it is built again.
///
/// [`GoalProposer::state`]: crate::goal_proposal::GoalProposer::state
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnedGoalsState {
    /// Per network `current * K + next` (`None` on the diagonal).
    pub nets: Vec<Option<NetState>>,
}

impl RelationalGoals {
    /// The learned values, typed ([`GoalProposer::state`] encodes them).
    ///
    /// # Errors
    /// [`Error::Tensor`] if parameters cannot be read.
    ///
    /// [`GoalProposer::state`]: crate::goal_proposal::GoalProposer::state
    pub fn learned_state(&self) -> Result<LearnedGoalsState> {
        let k = self.goal_spaces.len();
        let mut nets = Vec::with_capacity(self.nets.len());
        for (i, net) in self.nets.iter().enumerate() {
            nets.push(match net {
                None => None,
                Some(net) => {
                    let v = nn::export_vars(&[
                        net.w1.clone(),
                        net.w2.clone(),
                        net.w3.clone(),
                        net.beta.clone(),
                    ])
                    .map_err(tensor_err(i / k, i % k))?;
                    Some(NetState {
                        w1: v[0].clone(),
                        w2: v[1].clone(),
                        w3: v[2].clone(),
                        beta: v[3][0],
                        adam: net.adam.state(),
                        positives: net.positives.clone(),
                        negatives: net.negatives.clone(),
                        needs_reset: net.needs_reset,
                    })
                }
            });
        }
        Ok(LearnedGoalsState { nets })
    }

    /// Puts learned values back into networks built from the same settings; every network
    /// continues exactly where it was. Nothing changes unless the whole state fits.
    ///
    /// # Errors
    /// [`Error::State`] naming the network if a saved network does not fit the settings.
    pub fn restore_learned(&mut self, state: LearnedGoalsState) -> Result<()> {
        if state.nets.len() != self.nets.len() {
            return Err(Error::State {
                component: "goal_proposal".into(),
                reason: format!(
                    "{} networks saved, {} expected",
                    state.nets.len(),
                    self.nets.len()
                ),
            });
        }
        let k = self.goal_spaces.len();
        let (obs_dim, pos_cap, neg_cap) = (
            self.obs_dim,
            self.config.positive_capacity,
            self.config.negative_capacity,
        );
        // Check everything first, so that a bad network leaves the others untouched.
        for (i, (net, saved)) in self.nets.iter().zip(&state.nets).enumerate() {
            let bad = |reason: String| Error::State {
                component: component(i / k, i % k),
                reason,
            };
            match (net, saved) {
                (None, None) => {}
                (Some(_), Some(s)) => {
                    if !s
                        .w1
                        .iter()
                        .chain(&s.w2)
                        .chain(&s.w3)
                        .chain(std::iter::once(&s.beta))
                        .all(|x| x.is_finite())
                    {
                        return Err(bad("non-finite weight".into()));
                    }
                    s.positives
                        .validate(obs_dim, pos_cap)
                        .map_err(|r| bad(format!("positives: {r}")))?;
                    s.negatives
                        .validate(obs_dim, neg_cap)
                        .map_err(|r| bad(format!("negatives: {r}")))?;
                }
                _ => {
                    return Err(bad(
                        "network present in only one of state and settings".into()
                    ));
                }
            }
        }
        let mut fresh = Vec::with_capacity(self.nets.len());
        for (i, (net, saved)) in self.nets.iter().zip(state.nets).enumerate() {
            let bad = |reason: String| Error::State {
                component: component(i / k, i % k),
                reason,
            };
            let s = match (net, saved) {
                (Some(_), Some(s)) => s,
                _ => {
                    fresh.push(None);
                    continue;
                }
            };
            // A network of the settings' shape (its drawn initial values are overwritten).
            let mut net = self.fresh_net(i / k, i % k, &mut Rng::seed_from_u64(0))?;
            nn::import_vars(
                &[
                    net.w1.clone(),
                    net.w2.clone(),
                    net.w3.clone(),
                    net.beta.clone(),
                ],
                &[s.w1, s.w2, s.w3, vec![s.beta]],
            )
            .map_err(|e| bad(e.to_string()))?;
            let vars = [&net.w1, &net.w2, &net.w3, &net.beta].map(|v| v.clone());
            if !nn::all_finite(&vars).map_err(|e| bad(e.to_string()))? {
                return Err(bad("non-finite weight".into()));
            }
            net.adam
                .load_state(s.adam)
                .map_err(|e| bad(e.to_string()))?;
            net.positives = s.positives;
            net.negatives = s.negatives;
            net.needs_reset = s.needs_reset;
            net.refresh_host().map_err(|e| bad(e.to_string()))?;
            fresh.push(Some(net));
        }
        self.nets = fresh;
        Ok(())
    }
}
