//! The readable reference of the SAC step: its two losses as candle graphs (SAC v2, Haarnoja et
//! al. 2018b, Eq. 3, 5, 7, 13), compiled for the tests only. This is the spec that the
//! hand-written forward and backward of `sac/fused.rs` are tested against
//! (`hand_written_gradients_match_candle_autograd` compares every gradient value, and these
//! losses are themselves checked against finite differences).

use candle_core::Tensor;

use super::networks::Mode;
use super::{ActorCritic, Sac};
use crate::replay::Batch;

/// Row-wise concatenation of two row-major matrices with `rows` rows.
pub(crate) fn hcat(a: &[f32], da: usize, b: &[f32], db: usize, rows: usize, out: &mut Vec<f32>) {
    out.clear();
    out.reserve(rows * (da + db));
    for r in 0..rows {
        out.extend_from_slice(&a[r * da..(r + 1) * da]);
        out.extend_from_slice(&b[r * db..(r + 1) * db]);
    }
}

impl Sac {
    /// The critic loss `J_Q` on a batch with the next-action noise `eps_next (n, act)`, as a
    /// candle graph: the autograd reference of the hand-written step (tests only).
    ///
    /// `y = c·r + γ(1 − d)(min_k Q̄_k(s̃', a') − α log π(a'|s̃'))`, `a' = tanh(μ(s̃') + σ(s̃')ε)`
    /// (SAC v2 Eq. 3, 5 with twin targets), where `d = terminal` (or `terminal ∨ truncated` with
    /// [`SacConfig::time_limit_as_terminal`]). `y` carries no graph.
    pub(crate) fn critic_loss(
        &self,
        b: &Batch,
        eps_next: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let n = b.size;
        let (od, gd, ad) = (self.obs_dim, self.goal_dim, self.action_dim);
        let dev = &self.dev;
        let mut buf = Vec::new();
        hcat(&b.next_obs, od, &b.goal, gd, n, &mut buf);
        let s2 = Tensor::from_slice(&buf, (n, od + gd), dev)?;
        let (a2, logp2) = self.actor.sample(&s2, eps_next, Mode::Detached)?;
        let qin2 = Tensor::cat(&[&s2, &a2], 1)?;
        let min_q = self
            .target
            .forward(0, &qin2)?
            .minimum(&self.target.forward(1, &qin2)?)?;
        let v_next = (min_q - logp2.affine(self.alpha() as f64, 0.0)?)?;
        let not_done: Vec<f32> = (0..n)
            .map(|r| {
                let d = b.terminal[r] > 0.5
                    || (self.config.time_limit_as_terminal && b.truncated[r] > 0.5);
                if d { 0.0 } else { 1.0 }
            })
            .collect();
        let not_done = Tensor::from_slice(&not_done, (n, 1), dev)?;
        let r = Tensor::from_slice(&b.reward, (n, 1), dev)?;
        let y = (r.affine(self.config.reward_scale as f64, 0.0)?
            + (not_done * v_next)?.affine(self.config.discount as f64, 0.0)?)?
        .detach();
        hcat(&b.obs, od, &b.goal, gd, n, &mut buf);
        let mut sa = Vec::new();
        hcat(&buf, od + gd, &b.action, ad, n, &mut sa);
        let qin = Tensor::from_slice(&sa, (n, od + gd + ad), dev)?;
        let q1 = self.critic.forward(0, &qin, Mode::Train)?;
        let q2 = self.critic.forward(1, &qin, Mode::Train)?;
        let loss =
            ((&q1 - &y)?.sqr()?.mean_all()? + (q2 - &y)?.sqr()?.mean_all()?)?.affine(0.5, 0.0)?;
        Ok((loss, q1))
    }

    /// The actor loss `J_π = E[α log π(ã|s̃) − Q(s̃, ã)]`, `ã = tanh(μ(s̃) + σ(s̃)ε)` (SAC v2
    /// Eq. 7, 13), with the critics frozen (gradients reach only the policy), and `log π(ã|s̃)`;
    /// the candle-graph reference of the hand-written step (tests only).
    pub(crate) fn actor_loss(
        &self,
        s: &Tensor,
        eps: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let (a, logp) = self.actor.sample(s, eps, Mode::Train)?;
        let qin = Tensor::cat(&[s, &a], 1)?;
        let q1 = self.critic.forward(0, &qin, Mode::Frozen)?;
        let q = match self.config.actor_critic {
            ActorCritic::Q1 => q1,
            ActorCritic::Min => q1.minimum(&self.critic.forward(1, &qin, Mode::Frozen)?)?,
        };
        let loss = (logp.affine(self.alpha() as f64, 0.0)? - q)?.mean_all()?;
        Ok((loss, logp))
    }
}
