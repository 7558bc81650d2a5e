//! Prediction: the model's input (normalised `[s, a]`), its forward pass, the predicted next
//! observation `ŝ_{t+1} = s_t + scale · f(s_t, a_t)`, and the prediction error of Eq. S3 per
//! goal space, `e_i(t) = Σ_{d ∈ m_i} (ŝ_{t+1,d} − s_{t+1,d})²`, that surprise reads.

use super::{ForwardModel, RunningStats, STD_FLOOR, tensor_err};
use crate::dense::{MlpStep, Params};
use crate::error::{Error, Result};
use crate::rollout_record::Rollout;

impl ForwardModel {
    /// Network input `[norm(s), norm(a)]` for `n` rows, written into `x` (cleared first).
    pub(super) fn input_into(&self, s: &[f32], a: &[f32], n: usize, x: &mut Vec<f32>) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        x.clear();
        if !self.config.normalize {
            for i in 0..n {
                x.extend_from_slice(&s[i * od..(i + 1) * od]);
                x.extend_from_slice(&a[i * ad..(i + 1) * ad]);
            }
            return;
        }
        // Each column's mean and std once per call, not per value (the same f64 arithmetic).
        let stats = |st: &RunningStats, dims: usize| -> Vec<(f64, f64)> {
            (0..dims)
                .map(|d| (st.mean(d), st.std(d, STD_FLOOR)))
                .collect()
        };
        let (so, sa) = (stats(&self.obs_stats, od), stats(&self.act_stats, ad));
        let norm = |v: f32, (m, sd): (f64, f64)| ((f64::from(v) - m) / sd) as f32;
        for i in 0..n {
            x.extend(
                s[i * od..(i + 1) * od]
                    .iter()
                    .zip(&so)
                    .map(|(&v, &st)| norm(v, st)),
            );
            x.extend(
                a[i * ad..(i + 1) * ad]
                    .iter()
                    .zip(&sa)
                    .map(|(&v, &st)| norm(v, st)),
            );
        }
    }

    /// The network's output for the `n` rows of (normalised) input `x`, through the
    /// hand-written forward pass that training uses ([`MlpStep`]).
    fn net_forward(&self, x: &[f32], n: usize) -> Result<Vec<f32>> {
        let vars = self.mlp.vars();
        let p = Params::of_vars(&vars).map_err(tensor_err)?;
        Ok(MlpStep::new(&self.mlp).forward(&p, x, n).to_vec())
    }

    pub(super) fn delta_scale(&self, d: usize) -> f32 {
        if self.config.normalize {
            self.obs_stats.std(d, STD_FLOOR) as f32
        } else {
            1.0
        }
    }

    /// Predicted next observations `ŝ_{t+1} = s_t + scale · f(s_t, a_t)` for `n` rows of
    /// observations `s` and actions `a` (row-major).
    ///
    /// # Errors
    /// [`Error::Dimension`] for wrong lengths; [`Error::Tensor`] if candle fails.
    pub fn predict(&self, s: &[f32], a: &[f32]) -> Result<Vec<f32>> {
        let n = s.len() / self.obs_dim.max(1);
        if s.len() != n * self.obs_dim || a.len() != n * self.act_dim {
            return Err(Error::Dimension {
                what: "forward_model: actions for the observations".into(),
                expected: n * self.act_dim,
                got: a.len(),
            });
        }
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut x = Vec::with_capacity(n * (self.obs_dim + self.act_dim));
        self.input_into(s, a, n, &mut x);
        let out = self.net_forward(&x, n)?;
        Ok(out
            .iter()
            .enumerate()
            .map(|(k, dlt)| s[k] + self.delta_scale(k % self.obs_dim) * dlt)
            .collect())
    }

    /// Per-task prediction errors `e_i(t)` (Eq. S3 restricted to `m_i`) of a rollout,
    /// row-major `T × K`, and the per-dimension absolute errors, row-major `T × n`.
    ///
    /// # Errors
    /// As [`ForwardModel::predict`].
    pub fn errors(&self, r: &Rollout) -> Result<(Vec<f32>, Vec<f32>)> {
        self.check_dims(r)?;
        let t = r.len();
        let n = self.obs_dim;
        let pred = self.predict(&r.observations()[..t * n], r.actions())?;
        let abs: Vec<f32> = pred
            .iter()
            .zip(&r.observations()[n..])
            .map(|(p, o)| (p - o).abs())
            .collect();
        let k = self.goal_spaces.len();
        let mut e = vec![0.0f32; t * k];
        for step in 0..t {
            for (i, g) in self.goal_spaces.iter().enumerate() {
                e[step * k + i] = g
                    .indices
                    .iter()
                    .map(|&d| abs[step * n + d] * abs[step * n + d])
                    .sum();
            }
        }
        Ok((e, abs))
    }
}
