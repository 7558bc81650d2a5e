//! The relational goal-proposal networks `G_{i,j}` of CWYC (component \[6\] of Fig. 2; paper
//! Suppl. A.5, A.6, E), [`RelationalGoals`], the `learned` kind of [`super::GoalProposalConfig`].
//!
//! Naming: the paper's `G_{i,j}` proposes the goal of task `j` (the *current* task) so that
//! task `i` (the *next* one) becomes solvable; the original code called it `G[j][i]`. Here
//! the network is addressed by `(current, next)` to avoid both conventions.
//!
//! - Eq. S8: `G(s) = exp(−γ Σ_{k<l} ‖w¹_kl s_k + w²_kl s_l + w³_kl‖²)` over coordinate pairs
//!   (trainable `w¹, w², w³`; γ as configured): the pairs of the goal-space coordinates
//!   (default) or all pairs of the observation (paper; [`LearnedGoalConfig::pairs`]).
//! - Eq. S9, target: `r^G(s_t) = min(1, succ_next · Γ(s_t) + surprise_next(t))` for the states
//!   `s_t` during the current task; `Γ(s) = 1` for the switching state (the state in which the
//!   current task succeeded and the chain moved on to `next`), counted only if `next` then
//!   succeeded. A surprise at transition `t` labels the state `s_t` it started from (paper) or
//!   the state `s_{t+d}` it led to (default, [`LearnedGoalConfig::surprise_delay`]); a switch
//!   labels the hand-over state (paper) or the next task's first response
//!   ([`LearnedGoalConfig::switching_state`]).
//! - Suppl. E data rules: undetermined (label-0) states after the first positive of a rollout
//!   are discarded; optionally (paper 20 %, default 0, [`LearnedGoalConfig::pu_discard`]) the
//!   undetermined candidates of each batch are scored with the current network and the most
//!   positive-like dropped (PU learning); positives and negatives are balanced (half a batch
//!   each); L1 (paper 1e-5, default 0: [`LearnedGoalConfig::l1`]) and L2 penalties on `w`.
//! - Eq. S10, subgoal: `s* = argmax G(s')` subject to fixed coordinates. Maximising `G` is
//!   minimising `Σ_p (w¹_p s_k + w²_p s_l + w³_p)²`, linear least squares in the free
//!   coordinates: stack one row per pair, move the fixed coordinates to the right-hand side,
//!   solve with the SVD pseudo-inverse (minimum norm; γ drops out). The goal is `s*` at the
//!   current task's coordinates.
//!
//! Subgoals are **not clipped** here (paper: Eq. S10 is unconstrained, and trained offsets
//! `w³` can put `s*` outside the arena); [`super::GoalProposal::propose_within`] clamps them.
//!
//! Choices (paper vs original, `docs/original.md` §11), see the field docs of
//! [`LearnedGoalConfig`]; the defaults marked "measured" were chosen by the tests in
//! `tests.rs` (numbers in `docs/components.md`).
//!
//! Checkpoint: [`GoalProposer::state`] holds each network's weights, Adam moments and buffers
//! ([`LearnedGoalsState`], MessagePack), never the settings: resuming builds the networks from
//! the config and restores them.
//!
//! Files, by role:
//! - `mod.rs`: [`RelationalGoals`] and its [`GoalProposer`] implementation;
//! - `config.rs`: [`LearnedGoalConfig`] (defaults, checks) and the choices it names;
//! - `network.rs`: the networks of Eq. S8, their construction, initialisation and forward pass;
//! - `labels.rs`: Eq. S9's positives and Suppl. E's undetermined states, per rollout;
//! - `buffer.rs`: [`RowBuffer`], the states each network trains on;
//! - `train.rs`: one network's training step (balanced batches, PU rule, penalties);
//! - `argmax.rs`: the least-squares argmax of Eq. S10;
//! - `state.rs`: the checkpoint ([`LearnedGoalsState`]) and its restore;
//! - `tests.rs`: the tests.

mod argmax;
mod buffer;
mod config;
mod labels;
mod network;
mod state;
#[cfg(test)]
mod tests;
mod train;

use candle_core::{Device, Tensor};

pub use buffer::RowBuffer;
pub use config::{
    FreeCoordinates, GoalInit, LearnedGoalConfig, NegativeSource, PairCoordinates, Replacement,
    SwitchingState,
};
use network::Net;
pub use state::{LearnedGoalsState, NetState};

use super::{GoalProposer, NetworkLoss};
use crate::error::{Error, Result};
use crate::nn;
use crate::rng::Rng;
use crate::rollout_record::Rollout;
use crate::task::GoalSpace;

/// The learned networks for every ordered pair of distinct tasks.
pub struct RelationalGoals {
    config: LearnedGoalConfig,
    obs_dim: usize,
    goal_spaces: Vec<GoalSpace>,
    /// `(k, l)` per pair, `k < l`, lexicographic.
    pairs: Vec<(usize, usize)>,
    /// Selection matrices `(n, P)`: `S·e1` gathers `s_k`, `S·e2` gathers `s_l`.
    e1: Tensor,
    e2: Tensor,
    nets: Vec<Option<Net>>,
    dev: Device,
}

fn component(current: usize, next: usize) -> String {
    format!("goal_proposal[{current}->{next}]")
}

fn tensor_err(c: usize, n: usize) -> impl Fn(candle_core::Error) -> Error {
    move |source| Error::Tensor {
        component: component(c, n),
        source,
    }
}

impl RelationalGoals {
    fn check(&self, chain: &[usize], pos: usize, obs: &[f32]) -> Result<()> {
        super::check_request(self.obs_dim, self.goal_spaces.len(), chain, pos, obs)
    }
}

impl GoalProposer for RelationalGoals {
    fn name(&self) -> &str {
        "learned"
    }

    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn goal_spaces(&self) -> &[GoalSpace] {
        &self.goal_spaces
    }

    fn propose(&self, chain: &[usize], pos: usize, obs: &[f32], rng: &mut Rng) -> Result<Vec<f32>> {
        self.check(chain, pos, obs)?;
        let s = self.argmax(chain, pos, obs, Some(rng))?;
        Ok(self.goal_spaces[chain[pos]].achieved(&s))
    }

    fn propose_noiseless(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
    ) -> Result<Option<Vec<f32>>> {
        self.check(chain, pos, obs)?;
        let s = self.argmax(chain, pos, obs, None)?;
        Ok(Some(self.goal_spaces[chain[pos]].achieved(&s)))
    }

    fn argmax_state(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        rng: &mut Rng,
    ) -> Result<Option<Vec<f32>>> {
        self.check(chain, pos, obs)?;
        self.argmax(chain, pos, obs, Some(rng)).map(Some)
    }

    fn value(&self, current: usize, next: usize, obs: &[f32]) -> Result<Option<f32>> {
        self.check(&[current, next], 0, obs)?;
        let Some(net) = self.net(current, next) else {
            return Ok(None);
        };
        let terr = tensor_err(current, next);
        let s = nn::matrix(obs, 1, self.obs_dim, &self.dev).map_err(&terr)?;
        self.forward(net, &s, None)
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .map(|v| v.first().copied())
            .map_err(terr)
    }

    fn pairs(&self) -> Vec<(usize, usize)> {
        self.pairs.clone()
    }

    fn pair_weights(&self, current: usize, next: usize) -> Option<Vec<f32>> {
        let net = self.net(current, next)?;
        Some(
            net.host[0]
                .iter()
                .zip(&net.host[1])
                .map(|(a, b)| a.abs().min(b.abs()))
                .collect(),
        )
    }

    fn positives(&self, current: usize, next: usize) -> usize {
        self.net(current, next).map_or(0, |n| n.positives.len())
    }

    fn negatives(&self, current: usize, next: usize) -> usize {
        self.net(current, next).map_or(0, |n| n.negatives.len())
    }

    /// [`LearnedGoalConfig::label_burn_in_updates`].
    fn ingests_after(&self, model_updates: u64) -> bool {
        model_updates >= self.config.label_burn_in_updates
    }

    fn observe(&mut self, r: &Rollout, rng: &mut Rng) -> Result<()> {
        super::check_rollout(self.obs_dim, self.goal_spaces.len(), r)?;
        self.ingest(r, rng);
        Ok(())
    }

    /// Network `(c, n)` draws from its own stream `Rng::derive(base, &[c, n])` (ours; the
    /// original trained all on one stream), so the networks can be trained in parallel later
    /// with results independent of the thread count.
    fn update(&mut self, base: u64) -> Result<Vec<NetworkLoss>> {
        let k = self.goal_spaces.len();
        let mut out = Vec::new();
        for c in 0..k {
            for n in (0..k).filter(|&n| n != c) {
                let mut rng = Rng::derive(base, &[c as u64, n as u64]);
                if let Some(loss) = self.train_net(c, n, &mut rng)? {
                    out.push(NetworkLoss {
                        current: c,
                        next: n,
                        loss,
                    });
                }
            }
        }
        Ok(out)
    }

    fn state(&self) -> Result<Vec<u8>> {
        super::encode_state(&self.learned_state()?)
    }

    fn restore(&mut self, state: &[u8]) -> Result<()> {
        self.restore_learned(super::decode_state(state)?)
    }
}
