//! Training (Suppl. A.8): batches drawn uniformly from the replay, the square loss on the
//! normalised `Δs` through the hand-written step (`dense::MlpStep`), Adam, and the error
//! statistics the original's surprise rule keeps.

use super::{COMPONENT, ForwardModel, tensor_err};
use crate::dense::Params;
use crate::error::{Error, Result};
use crate::rng::Rng;

impl ForwardModel {
    /// Trains for [`ForwardModelConfig::iterations`] batches; returns the mean loss, or
    /// `None` while nothing is stored.
    ///
    /// # Errors
    /// [`Error::NonFiniteLoss`] naming `forward_model` (the parameters are left as they were
    /// before that batch), [`Error::Optim`] for a non-finite gradient (nothing is updated),
    /// [`Error::NonFinite`] for a weight that a finite step made non-finite, [`Error::Tensor`].
    ///
    /// [`ForwardModelConfig::iterations`]: super::ForwardModelConfig::iterations
    pub fn update(&mut self, rng: &mut Rng) -> Result<Option<f32>> {
        if self.is_empty() {
            return Ok(None);
        }
        let (od, ad, row) = (self.obs_dim, self.act_dim, self.row());
        let bs = self.config.batch_size;
        let mut total = 0.0f32;
        let vars = self.mlp.vars();
        let (mut s, mut a, mut target, mut next, mut x) = (
            Vec::with_capacity(bs * od),
            Vec::with_capacity(bs * ad),
            Vec::with_capacity(bs * od),
            Vec::with_capacity(bs * od),
            Vec::with_capacity(bs * (od + ad)),
        );
        let scales: Vec<f32> = (0..od).map(|d| self.delta_scale(d)).collect();
        for _ in 0..self.config.iterations {
            for v in [&mut s, &mut a, &mut target, &mut next] {
                v.clear();
            }
            for _ in 0..bs {
                let i = rng.below(self.len()) * row;
                let tr = &self.buffer[i..i + row];
                s.extend_from_slice(&tr[..od]);
                a.extend_from_slice(&tr[od..od + ad]);
                next.extend_from_slice(&tr[od + ad..]);
                for d in 0..od {
                    target.push((tr[od + ad + d] - tr[d]) / scales[d]);
                }
            }
            self.input_into(&s, &a, bs, &mut x);
            let l = {
                let p = Params::of_vars(&vars).map_err(tensor_err)?;
                self.step.mse(&p, &x, &target, bs)
            };
            if !l.is_finite() {
                return Err(Error::NonFiniteLoss {
                    component: COMPONENT.into(),
                    loss: l,
                });
            }
            if self.rule.keeps_error_statistics() {
                let p = self.step.output();
                for b in 0..bs {
                    let err: Vec<f32> = (0..od)
                        .map(|d| {
                            let k = b * od + d;
                            (s[k] + scales[d] * p[k] - next[k]).abs()
                        })
                        .collect();
                    self.err_stats.push(&err);
                }
            }
            let bad = self
                .adam
                .step_flat(self.step.grads())
                .map_err(|source| Error::Optim {
                    component: COMPONENT.into(),
                    source,
                })?;
            if bad.is_some() {
                return Err(Error::NonFinite {
                    what: format!("{COMPONENT}: a weight after a gradient step"),
                });
            }
            total += l;
        }
        self.updates += 1;
        Ok(Some(total / self.config.iterations.max(1) as f32))
    }
}
