//! The policy and the twin critics of the SAC learner, over candle tensors.
//!
//! Training does not build candle graphs: [`super::Sac::update`] runs the hand-written
//! forward and backward of `sac::fused` on these parameters. The candle-graph forward passes
//! with gradients (`Mode::Train`, `Mode::Frozen`, `Actor::sample`, the critics' `forward`)
//! are compiled for the tests only, as the autograd reference the hand-written gradients are
//! checked against; acting uses the untracked `Actor::heads`.
//!
//! Weights are [`Linear`] layers stored `(in, out)` and initialised from our own [`Rng`]
//! (PyTorch's default uniform `±1/√in`; the original used Glorot-uniform weights and zero
//! biases, `docs/original.md` §12 — both are standard and the choice does not matter for SAC).

use candle_core::{Device, Tensor, Var};

use super::ops::bias_relu;
#[cfg(test)]
use super::ops::{frozen_linear, frozen_matmul};
use crate::nn::Linear;
use crate::rng::Rng;

/// How a forward pass treats the parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Mode {
    /// Parameters are tracked (their gradients are wanted).
    #[cfg(test)]
    Train,
    /// Parameters are constants and the input is untracked: no graph at all (critic targets,
    /// acting).
    Detached,
    /// Parameters are constants but the input is tracked: gradients flow through the layer to
    /// the input only, without the weight-gradient matmul (the critics in the actor loss).
    #[cfg(test)]
    Frozen,
}

fn linear(l: &Linear, x: &Tensor, mode: Mode) -> candle_core::Result<Tensor> {
    match mode {
        #[cfg(test)]
        Mode::Train => l.forward(x),
        Mode::Detached => x
            .matmul(&l.w.as_detached_tensor())?
            .broadcast_add(&l.b.as_detached_tensor()),
        #[cfg(test)]
        Mode::Frozen => frozen_linear(x, l.w.as_tensor(), l.b.as_tensor()),
    }
}

/// `relu(x·W + b)` with the fused bias + ReLU op.
fn linear_relu(l: &Linear, x: &Tensor, mode: Mode) -> candle_core::Result<Tensor> {
    match mode {
        #[cfg(test)]
        Mode::Train => bias_relu(&x.matmul(l.w.as_tensor())?, l.b.as_tensor(), true),
        Mode::Detached => bias_relu(
            &x.matmul(&l.w.as_detached_tensor())?,
            &l.b.as_detached_tensor(),
            false,
        ),
        #[cfg(test)]
        Mode::Frozen => bias_relu(
            &frozen_matmul(x, l.w.as_tensor())?,
            &l.b.as_detached_tensor(),
            false,
        ),
    }
}

fn layers(
    input: usize,
    hidden: &[usize],
    rng: &mut Rng,
    dev: &Device,
) -> candle_core::Result<Vec<Linear>> {
    let mut dims = vec![input];
    dims.extend_from_slice(hidden);
    dims.windows(2)
        .map(|w| Linear::init(w[0], w[1], rng, dev))
        .collect()
}

fn trunk(ls: &[Linear], x: &Tensor, mode: Mode) -> candle_core::Result<Tensor> {
    let mut h = x.clone();
    for l in ls {
        h = linear_relu(l, &h, mode)?;
    }
    Ok(h)
}

/// `ln(2π)/2`.
pub(crate) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// The tanh-squashed Gaussian policy `a = tanh(μ(s) + σ(s)·ε)`, `ε ~ N(0, I)` (SAC paper,
/// Haarnoja et al. 2018, App. C): ReLU trunk, then two separate heads for the mean and the
/// log-std (two heads rather than one split head: `narrow` gives strided views, `docs/sac.md` P11).
#[derive(Clone, Debug)]
pub struct Actor {
    pub(crate) trunk: Vec<Linear>,
    pub(crate) mean: Linear,
    pub(crate) log_std: Linear,
    log_std_min: f32,
    log_std_max: f32,
}

impl Actor {
    pub(crate) fn init(
        input: usize,
        hidden: &[usize],
        action: usize,
        log_std_range: (f32, f32),
        rng: &mut Rng,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let trunk = layers(input, hidden, rng, dev)?;
        let h = *hidden.last().unwrap_or(&input);
        Ok(Self {
            trunk,
            mean: Linear::init(h, action, rng, dev)?,
            log_std: Linear::init(h, action, rng, dev)?,
            log_std_min: log_std_range.0,
            log_std_max: log_std_range.1,
        })
    }

    /// All parameters in a fixed order: trunk layers (`W, b`), mean head, log-std head.
    pub fn vars(&self) -> Vec<Var> {
        self.trunk
            .iter()
            .chain([&self.mean, &self.log_std])
            .flat_map(|l| [l.w.clone(), l.b.clone()])
            .collect()
    }

    /// `(μ, log σ)`; `log σ = min + ½(max − min)(tanh(x) + 1)` keeps it in `[min, max]` smoothly
    /// (CleanRL's form; a `clamp` would cost ~14 backward ops, `docs/sac.md` P11). The original
    /// clipped to `[−20, 2]` (`docs/original.md` §12).
    pub(crate) fn heads(&self, s: &Tensor, mode: Mode) -> candle_core::Result<(Tensor, Tensor)> {
        let h = trunk(&self.trunk, s, mode)?;
        let mean = linear(&self.mean, &h, mode)?;
        let half = 0.5 * (self.log_std_max - self.log_std_min) as f64;
        let log_std = linear(&self.log_std, &h, mode)?
            .tanh()?
            .affine(half, self.log_std_min as f64 + half)?;
        Ok((mean, log_std))
    }

    /// A reparameterised sample `a = tanh(u)`, `u = μ + σ·ε`, and its log-density `(batch, 1)`.
    ///
    /// The density includes the tanh change of variables (SAC paper, App. C, Eq. 21):
    /// `log π(a|s) = Σᵢ [log N(uᵢ; μᵢ, σᵢ) − log(1 − tanh² uᵢ)]`, with the stable identity
    /// `−log(1 − tanh² u) = 2(|u| + log(1 + e^{−2|u|})) − 2 ln 2` (the exponent is ≤ 0, so it never
    /// overflows, and no `1e-6` floor is needed as in the original's `log(1 − a² + 1e-6)`, which
    /// loses precision in f32 once |u| ≳ 6; `docs/sac.md` P11).
    #[cfg(test)]
    pub(crate) fn sample(
        &self,
        s: &Tensor,
        eps: &Tensor,
        mode: Mode,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let (mean, log_std) = self.heads(s, mode)?;
        let u = (mean + (log_std.exp()? * eps)?)?;
        let a = u.tanh()?;
        let au = u.abs()?;
        let softplus = ((au.affine(-2.0, 0.0)?.exp()? + 1.0)?.log()? + &au)?;
        // Constant w.r.t. the parameters: −ε²/2 − ln(2π)/2 − 2 ln 2.
        let c = eps
            .sqr()?
            .affine(-0.5, -HALF_LN_2PI - 2.0 * std::f64::consts::LN_2)?;
        let logp =
            ((c - log_std)? + softplus.affine(2.0, 0.0)?)?.sum_keepdim(candle_core::D::Minus1)?;
        Ok((a, logp))
    }
}

/// Twin Q critics `Q₁, Q₂: (s, a) → ℝ` (Fujimoto et al. 2018, "clipped double Q", as in SAC v2;
/// the original also had twin Qs, `docs/original.md` §12).
#[derive(Clone, Debug)]
pub struct TwinCritic {
    pub(crate) q: [Vec<Linear>; 2],
}

impl TwinCritic {
    pub(crate) fn init(
        input: usize,
        hidden: &[usize],
        rng: &mut Rng,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let mut dims = hidden.to_vec();
        dims.push(1);
        let q1 = layers(input, &dims, rng, dev)?;
        let q2 = layers(input, &dims, rng, dev)?;
        Ok(Self { q: [q1, q2] })
    }

    /// All parameters in a fixed order: `Q₁` layers (`W, b`), then `Q₂`.
    pub fn vars(&self) -> Vec<Var> {
        self.q
            .iter()
            .flatten()
            .flat_map(|l| [l.w.clone(), l.b.clone()])
            .collect()
    }

    /// `Q_k(x)` for `x = [s, a]`, `(batch, 1)`.
    #[cfg(test)]
    pub(crate) fn forward(&self, k: usize, x: &Tensor, mode: Mode) -> candle_core::Result<Tensor> {
        let ls = &self.q[k];
        let (last, hidden) = ls
            .split_last()
            .ok_or_else(|| candle_core::Error::Msg("critic without layers".into()))?;
        let h = trunk(hidden, x, mode)?;
        linear(last, &h, mode)
    }
}

/// Target critics: plain tensors (never `Var`s, so no graph can attach to them), in the order
/// of [`TwinCritic::vars`], updated in place by Polyak averaging.
#[derive(Clone, Debug)]
pub(crate) struct TargetCritic {
    pub(crate) params: Vec<Tensor>,
    #[cfg(test)]
    layers_per_q: usize,
}

impl TargetCritic {
    /// A copy of the online critics (SAC v2 practice; the original initialised its target V
    /// independently, `docs/original.md` §12, which only delays learning).
    pub(crate) fn copy_of(c: &TwinCritic) -> candle_core::Result<Self> {
        let params = c
            .vars()
            .iter()
            .map(|v| Ok(v.as_tensor().copy()?.detach()))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self {
            params,
            #[cfg(test)]
            layers_per_q: c.q[0].len(),
        })
    }

    /// `Q̄_k(x)`, untracked.
    #[cfg(test)]
    pub(crate) fn forward(&self, k: usize, x: &Tensor) -> candle_core::Result<Tensor> {
        let n = self.layers_per_q;
        let p = &self.params[2 * n * k..2 * n * (k + 1)];
        let mut h = x.clone();
        for l in 0..n {
            h = if l + 1 < n {
                bias_relu(&h.matmul(&p[2 * l])?, &p[2 * l + 1], false)?
            } else {
                h.matmul(&p[2 * l])?.broadcast_add(&p[2 * l + 1])?
            };
        }
        Ok(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stable log-density equals the textbook formula where the latter is accurate.
    #[test]
    fn stable_log_prob_matches_naive_formula() {
        let dev = Device::Cpu;
        let mut rng = Rng::seed_from_u64(3);
        let actor = Actor::init(3, &[8], 2, (-5.0, 2.0), &mut rng, &dev).unwrap();
        let s = Tensor::new(&[[0.1f32, -0.4, 0.9], [1.0, 0.5, -1.5]], &dev).unwrap();
        let eps = Tensor::new(&[[0.3f32, -1.2], [2.0, 0.1]], &dev).unwrap();
        let (a, logp) = actor.sample(&s, &eps, Mode::Detached).unwrap();
        let (mean, log_std) = actor.heads(&s, Mode::Detached).unwrap();
        let (m, ls, e) = (
            mean.to_vec2::<f32>().unwrap(),
            log_std.to_vec2::<f32>().unwrap(),
            eps.to_vec2::<f32>().unwrap(),
        );
        let a = a.to_vec2::<f32>().unwrap();
        let logp = logp.to_vec2::<f32>().unwrap();
        for r in 0..2 {
            let mut lp = 0.0f64;
            for j in 0..2 {
                let (m, ls, e) = (m[r][j] as f64, ls[r][j] as f64, e[r][j] as f64);
                let u = m + ls.exp() * e;
                assert!((u.tanh() - a[r][j] as f64).abs() < 1e-6);
                lp += -0.5 * e * e - HALF_LN_2PI - ls - (1.0 - u.tanh().powi(2)).ln();
            }
            assert!(
                (lp - logp[r][0] as f64).abs() < 1e-4,
                "{lp} vs {}",
                logp[r][0]
            );
        }
    }

    #[test]
    fn log_prob_stays_finite_for_saturated_actions() {
        let dev = Device::Cpu;
        let mut rng = Rng::seed_from_u64(3);
        let actor = Actor::init(1, &[4], 1, (-5.0, 2.0), &mut rng, &dev).unwrap();
        let s = Tensor::new(&[[1.0f32]], &dev).unwrap();
        let eps = Tensor::new(&[[40.0f32]], &dev).unwrap();
        let (a, logp) = actor.sample(&s, &eps, Mode::Detached).unwrap();
        assert!(a.to_vec2::<f32>().unwrap()[0][0] <= 1.0);
        assert!(logp.to_vec2::<f32>().unwrap()[0][0].is_finite());
    }
}
