//! The subgoal of Eq. S10, `s* = argmax G(s')` subject to fixed coordinates
//! ([`FreeCoordinates`]): maximising `G` is minimising `Σ_p (w¹_p s_k + w²_p s_l + w³_p)²`,
//! linear least squares in the free coordinates, solved with the SVD pseudo-inverse (minimum
//! norm; γ drops out). Not clipped here ([`crate::goal_proposal::GoalProposal::propose_within`]
//! clamps).

use nalgebra::{DMatrix, DVector};

use super::{FreeCoordinates, RelationalGoals, component};
use crate::error::{Error, Result};
use crate::rng::Rng;

impl RelationalGoals {
    /// The full maximiser `s*` of Eq. S10 for the network `(current, next)`, with the
    /// exploration noise of [`GoalInit::ZeroNoise`] drawn from `rng` when one is given.
    ///
    /// [`GoalInit::ZeroNoise`]: super::GoalInit::ZeroNoise
    pub(super) fn argmax(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        rng: Option<&mut Rng>,
    ) -> Result<Vec<f32>> {
        let (c, n) = (chain[pos], chain[pos + 1]);
        let net = self.net(c, n).ok_or_else(|| Error::State {
            component: component(c, n),
            reason: "no network for a task to itself".into(),
        })?;
        let [w1, w2, w3] = &net.host;
        let (mut w1, mut w2, w3) = (w1.clone(), w2.clone(), w3);
        if let Some((a, b)) = rng.and_then(|rng| self.noise(rng)) {
            w1.iter_mut().zip(&a).for_each(|(w, x)| *w += x);
            w2.iter_mut().zip(&b).for_each(|(w, x)| *w += x);
        }
        let coords = |tasks: &[usize]| -> Vec<usize> {
            tasks
                .iter()
                .flat_map(|&t| self.goal_spaces[t].indices.iter().copied())
                .collect()
        };
        let free: Vec<bool> = match self.config.free_coordinates {
            FreeCoordinates::Paper => {
                let fixed = coords(&chain[pos + 1..]);
                (0..self.obs_dim).map(|d| !fixed.contains(&d)).collect()
            }
            FreeCoordinates::Original => {
                let var = coords(&chain[..=pos]);
                (0..self.obs_dim).map(|d| var.contains(&d)).collect()
            }
        };
        let free_idx: Vec<usize> = (0..self.obs_dim).filter(|&d| free[d]).collect();
        let col = |d: usize| free_idx.iter().position(|&f| f == d);
        let mut rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
        for (p, &(k, l)) in self.pairs.iter().enumerate() {
            if !free[k] && !free[l] {
                continue;
            }
            let (a, b, c3) = (f64::from(w1[p]), f64::from(w2[p]), f64::from(w3[p]));
            let mut coef = Vec::new();
            let mut rhs = -c3;
            match col(k) {
                Some(ck) => coef.push((ck, a)),
                None => rhs -= a * f64::from(obs[k]),
            }
            match col(l) {
                Some(cl) => coef.push((cl, b)),
                None => rhs -= b * f64::from(obs[l]),
            }
            rows.push((coef, rhs));
        }
        let mut out: Vec<f32> = obs.to_vec();
        if rows.is_empty() || free_idx.is_empty() {
            return Ok(out);
        }
        let mut a = DMatrix::<f64>::zeros(rows.len(), free_idx.len());
        let mut b = DVector::<f64>::zeros(rows.len());
        for (r, (coef, rhs)) in rows.iter().enumerate() {
            for &(cidx, v) in coef {
                a[(r, cidx)] = v;
            }
            b[r] = *rhs;
        }
        // nalgebra's `svd()` iterates until convergence, which never comes for a NaN/inf entry
        // (a corrupt checkpoint or a diverged network); check, and cap the iterations.
        if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("{}: weights or observation in Eq. S10", component(c, n)),
            });
        }
        let max_niter = 100 * (a.nrows() + a.ncols()).max(10);
        let svd = a
            .try_svd(true, true, f64::EPSILON, max_niter)
            .ok_or_else(|| Error::State {
                component: component(c, n),
                reason: format!("SVD for Eq. S10 did not converge in {max_niter} iterations"),
            })?;
        let smax = svd.singular_values.iter().copied().fold(0.0, f64::max);
        if smax <= 0.0 {
            return Ok(out);
        }
        let x = svd.solve(&b, smax * 1e-9).map_err(|reason| Error::State {
            component: component(c, n),
            reason: reason.into(),
        })?;
        for (j, &d) in free_idx.iter().enumerate() {
            out[d] = x[j] as f32;
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("{}: subgoal", component(c, n)),
            });
        }
        Ok(out)
    }
}
