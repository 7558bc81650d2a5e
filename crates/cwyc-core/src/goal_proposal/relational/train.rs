//! Training one network on its buffers (Suppl. E): balanced batches (half positives, half
//! undetermined states), the PU rule that drops the most positive-like undetermined candidates
//! ([`super::LearnedGoalConfig::pu_discard`]), the square loss on Eq. S8's output against
//! Eq. S9's labels with L1/L2 penalties on `w`, Adam, and the optional γ clip.

use candle_core::{Tensor, Var};

use super::{RelationalGoals, RowBuffer, component, tensor_err};
use crate::error::{Error, Result};
use crate::nn;
use crate::rng::Rng;

impl RelationalGoals {
    fn batch(&self, buf: &RowBuffer, idx: &[usize]) -> Vec<f32> {
        idx.iter().flat_map(|&i| buf.row(i).to_vec()).collect()
    }

    pub(super) fn train_net(&mut self, c: usize, n: usize, rng: &mut Rng) -> Result<Option<f32>> {
        let k = self.goal_spaces.len();
        let ready = self.nets[c * k + n]
            .as_ref()
            .is_some_and(|net| !net.positives.is_empty() && !net.negatives.is_empty());
        if !ready {
            return Ok(None);
        }
        if self.nets[c * k + n].as_ref().is_some_and(|n| n.needs_reset) {
            let mut fresh = self.fresh_net(c, n, rng)?;
            if let Some(old) = self.nets[c * k + n].take() {
                fresh.positives = old.positives;
                fresh.negatives = old.negatives;
            }
            self.nets[c * k + n] = Some(fresh);
        }
        let terr = tensor_err(c, n);
        let cfg = self.config.clone();
        let half = cfg.batch_size / 2;
        let n_cand = ((half as f64) / (1.0 - cfg.pu_discard)).ceil() as usize;
        let nd = self.obs_dim;
        let mut total = 0.0;
        for _ in 0..cfg.iterations {
            let Some(net) = self.net(c, n) else {
                return Ok(None);
            };
            let noise = self.noise(rng);
            let pi: Vec<usize> = (0..half).map(|_| rng.below(net.positives.len())).collect();
            let ci: Vec<usize> = (0..n_cand)
                .map(|_| rng.below(net.negatives.len()))
                .collect();
            // PU step (Suppl. E): drop the most positive-like undetermined candidates.
            let cand = nn::matrix(&self.batch(&net.negatives, &ci), n_cand, nd, &self.dev)
                .map_err(&terr)?;
            let scores = self
                .forward(net, &cand, noise.as_ref())
                .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
                .map_err(&terr)?;
            let ni: Vec<usize> = least_positive(&scores, half)
                .into_iter()
                .map(|j| ci[j])
                .collect();
            let mut rows = self.batch(&net.positives, &pi);
            rows.extend(self.batch(&net.negatives, &ni));
            let mut labels = vec![1.0f32; half];
            labels.extend(vec![0.0f32; half]);
            let s = nn::matrix(&rows, 2 * half, nd, &self.dev).map_err(&terr)?;
            let y = nn::matrix(&labels, 2 * half, 1, &self.dev).map_err(&terr)?;
            let g = self.forward(net, &s, noise.as_ref()).map_err(&terr)?;
            let mut loss = nn::mse(&g, &y).map_err(&terr)?;
            let penalty = |w: &Var| -> candle_core::Result<Tensor> {
                (w.as_tensor().abs()?.sum_all()? * cfg.l1)?
                    .add(&(w.as_tensor().sqr()?.sum_all()? * cfg.l2)?)
            };
            for w in [&net.w1, &net.w2, &net.w3] {
                loss = loss.add(&penalty(w).map_err(&terr)?).map_err(&terr)?;
            }
            let l = loss.to_scalar::<f32>().map_err(&terr)?;
            if !l.is_finite() {
                return Err(Error::NonFiniteLoss {
                    component: component(c, n),
                    loss: l,
                });
            }
            let grads = loss.backward().map_err(&terr)?;
            let net = self.nets[c * k + n].as_mut().ok_or_else(|| Error::State {
                component: component(c, n),
                reason: "network missing".into(),
            })?;
            net.adam.step(&grads).map_err(|source| Error::Optim {
                component: component(c, n),
                source,
            })?;
            if cfg.train_gamma {
                let b = net.beta.as_tensor().clamp(-2.0f32, 3.0f32).map_err(&terr)?;
                net.beta.set(&b).map_err(&terr)?;
            }
            total += l;
        }
        if let Some(net) = self.nets[c * k + n].as_mut() {
            net.needs_reset = false;
            net.refresh_host().map_err(&terr)?;
        }
        Ok(Some(total / cfg.iterations.max(1) as f32))
    }
}

/// The PU rule of Suppl. E: the indices of the `keep` candidates with the lowest `G` (the
/// least positive-like), ties by index; the others are discarded.
pub(super) fn least_positive(scores: &[f32], keep: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
    order.truncate(keep);
    order
}
