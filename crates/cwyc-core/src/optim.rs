//! Adam (Kingma & Ba) with state we own, fused into one in-place pass per parameter.
//!
//! `candle_nn::AdamW` keeps its moments private (so a checkpoint could not restore them) and
//! issues about eleven tensor ops per parameter. [`Adam`] keeps the first and second moments in
//! plain `Vec<f32>` next to each [`Var`] and updates parameter and moments in a single
//! [`InplaceOp2`] pass (the "fused Adam" of `docs/sac.md` P5). The update is exactly
//! `torch.optim.Adam` without weight decay: `m ← β₁m + (1-β₁)g`, `v ← β₂v + (1-β₂)g²`,
//! `p ← p - lr·m̂/(√v̂ + ε)` with bias corrections.
//!
//! Non-finite gradients are rejected before any parameter is touched, so a NaN never enters
//! the weights silently ([`Adam::step`] returns [`OptimError::NonFinite`]).

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp1, InplaceOp2, Layout, Var, bail};
use serde::{Deserialize, Serialize};

/// Adam hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to `√v̂` (PyTorch convention).
    pub eps: f64,
}

impl Default for AdamConfig {
    /// SAC's optimiser of Suppl. D: lr 3·10⁻⁴, β = (0.9, 0.999), ε = 10⁻⁸.
    fn default() -> Self {
        Self {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Errors of [`Adam`].
#[derive(Debug, thiserror::Error)]
pub enum OptimError {
    /// A gradient contains NaN or infinity; no parameter was changed.
    #[error("non-finite gradient for parameter {index} (shape {shape:?})")]
    NonFinite {
        /// Index of the parameter in the optimiser's list.
        index: usize,
        /// Its shape.
        shape: Vec<usize>,
    },
    /// The saved state does not match the parameters.
    #[error("optimiser state does not match the parameters: {0}")]
    StateMismatch(String),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The serialisable state of an [`Adam`] optimiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    /// Number of steps taken.
    pub t: u64,
    /// First moments, one vector per parameter, in parameter order.
    pub m: Vec<Vec<f32>>,
    /// Second moments, one vector per parameter, in parameter order.
    pub v: Vec<Vec<f32>>,
}

/// Adam over a fixed, ordered list of parameters.
pub struct Adam {
    config: AdamConfig,
    vars: Vec<Var>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: u64,
}

struct AdamKernel<'a> {
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
    lr_t: f32,
    bc2_sqrt: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
}

fn contiguous(l: &Layout) -> candle_core::Result<std::ops::Range<usize>> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(a..b),
        None => bail!("fused op needs contiguous tensors"),
    }
}

impl InplaceOp2 for AdamKernel<'_> {
    fn name(&self) -> &'static str {
        "fused-adam"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let CpuStorage::F32(p) = s1 else {
            bail!("fused-adam: f32 parameters only")
        };
        let CpuStorage::F32(g) = s2 else {
            bail!("fused-adam: f32 gradients only")
        };
        let (p, g) = (&mut p[contiguous(l1)?], &g[contiguous(l2)?]);
        let (mut m, mut v) = (self.m.borrow_mut(), self.v.borrow_mut());
        if p.len() != g.len() || p.len() != m.len() {
            bail!("fused-adam: length mismatch");
        }
        self.update(p, g, &mut m, &mut v);
        Ok(())
    }
}

impl AdamKernel<'_> {
    /// The fused update of one parameter tensor: `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
    /// `p ← p − lr_t·m/(√v/√(1−β₂ᵗ) + ε)` with `lr_t = lr/(1−β₁ᵗ)` (torch's Adam, bias
    /// corrections folded into two scalars). Returns whether every new `p` is finite (checked
    /// in the same pass, so the SAC step needs no separate scan of its weights).
    ///
    /// The loop is compiled three times, for AVX-512F, AVX2 and the baseline (SSE2), and the
    /// widest the CPU has is picked at run time: the square root and the division make the
    /// baseline build compute-bound. The results are the same bits on every path (IEEE
    /// `sqrt`/`div` are exactly rounded and nothing is contracted into an FMA).
    fn update(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked on the line above).
                #[allow(unsafe_code)]
                return unsafe { self.update_avx512(p, g, m, v) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked on the line above).
                #[allow(unsafe_code)]
                return unsafe { self.update_avx2(p, g, m, v) };
            }
        }
        self.update_body(p, g, m, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn update_avx512(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) -> bool {
        self.update_body(p, g, m, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn update_avx2(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) -> bool {
        self.update_body(p, g, m, v)
    }

    #[inline(always)]
    #[allow(clippy::eq_op)] // `p - p` is NaN exactly for non-finite `p`.
    fn update_body(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) -> bool {
        let (b1, b2) = (self.beta1, self.beta2);
        let (lr_t, bc2_sqrt, eps) = (self.lr_t, self.bc2_sqrt, self.eps);
        let one = |p: &mut f32, g: f32, m: &mut f32, v: &mut f32, acc: &mut f32| {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= lr_t * *m / (v.sqrt() / bc2_sqrt + eps);
            *acc += *p - *p;
        };
        // Blocks of 16 with one accumulator lane per element, so the loop vectorises.
        const W: usize = 16;
        let mut acc = [0.0f32; W];
        let n = p.len().min(g.len()).min(m.len()).min(v.len());
        let (p, g, m, v) = (&mut p[..n], &g[..n], &mut m[..n], &mut v[..n]);
        let mut pc = p.chunks_exact_mut(W);
        let mut gc = g.chunks_exact(W);
        let mut mc = m.chunks_exact_mut(W);
        let mut vc = v.chunks_exact_mut(W);
        for (((p, g), m), v) in (&mut pc).zip(&mut gc).zip(&mut mc).zip(&mut vc) {
            for ((((p, &g), m), v), a) in p.iter_mut().zip(g).zip(m).zip(v).zip(&mut acc) {
                one(p, g, m, v, a);
            }
        }
        let rest = pc
            .into_remainder()
            .iter_mut()
            .zip(gc.remainder())
            .zip(mc.into_remainder())
            .zip(vc.into_remainder());
        for (((p, &g), m), v) in rest {
            one(p, g, m, v, &mut acc[0]);
        }
        acc.iter().sum::<f32>() == 0.0
    }
}

/// [`AdamKernel`] with the gradient given as a host slice (the hand-written SAC step,
/// `sac::fused`), applied in place to the parameter's storage.
struct AdamSliceKernel<'a> {
    kernel: AdamKernel<'a>,
    g: &'a [f32],
    /// Set to whether every updated parameter value is finite.
    finite: std::cell::Cell<bool>,
}

impl InplaceOp1 for AdamSliceKernel<'_> {
    fn name(&self) -> &'static str {
        "fused-adam-slice"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
        let CpuStorage::F32(p) = s else {
            bail!("fused-adam: f32 parameters only")
        };
        let p = &mut p[contiguous(l)?];
        let (mut m, mut v) = (self.kernel.m.borrow_mut(), self.kernel.v.borrow_mut());
        if p.len() != self.g.len() || p.len() != m.len() {
            bail!("fused-adam: length mismatch");
        }
        self.finite
            .set(self.kernel.update(p, self.g, &mut m, &mut v));
        Ok(())
    }
}

impl Adam {
    /// An optimiser for `vars` (their order defines the order of the saved state).
    pub fn new(vars: Vec<Var>, config: AdamConfig) -> Self {
        let m = vars
            .iter()
            .map(|v| vec![0.0; v.elem_count()])
            .collect::<Vec<_>>();
        let v = m.clone();
        Self {
            config,
            vars,
            m,
            v,
            t: 0,
        }
    }

    /// The parameters, in order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Changes the learning rate (e.g. for schedules).
    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One Adam step with the gradients in `grads`. Parameters without a gradient are skipped
    /// (their moments are left as they are, like `torch.optim.Adam` with `grad = None`).
    ///
    /// # Errors
    /// [`OptimError::NonFinite`] if any gradient holds NaN or ±∞; then nothing is updated.
    pub fn step(&mut self, grads: &GradStore) -> Result<(), OptimError> {
        let mut gs = Vec::with_capacity(self.vars.len());
        for (index, var) in self.vars.iter().enumerate() {
            let g = match grads.get(var) {
                Some(g) => Some(if g.is_contiguous() {
                    g.clone()
                } else {
                    g.contiguous()?
                }),
                None => None,
            };
            if let Some(g) = &g {
                let finite = g
                    .flatten_all()?
                    .to_vec1::<f32>()?
                    .iter()
                    .all(|x| x.is_finite());
                if !finite {
                    return Err(OptimError::NonFinite {
                        index,
                        shape: var.dims().to_vec(),
                    });
                }
            }
            gs.push(g);
        }
        self.t += 1;
        let (b1, b2) = (self.config.beta1 as f32, self.config.beta2 as f32);
        let lr_t = (self.config.lr / (1.0 - self.config.beta1.powi(self.t as i32))) as f32;
        let bc2_sqrt = ((1.0 - self.config.beta2.powi(self.t as i32)) as f32).sqrt();
        for ((var, g), (m, v)) in self
            .vars
            .iter()
            .zip(&gs)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            let Some(g) = g else { continue };
            let kernel = AdamKernel {
                m: RefCell::new(m),
                v: RefCell::new(v),
                lr_t,
                bc2_sqrt,
                beta1: b1,
                beta2: b2,
                eps: self.config.eps as f32,
            };
            var.as_tensor().inplace_op2(g, &kernel)?;
        }
        Ok(())
    }

    /// One Adam step with all gradients in one flat slice, concatenated in parameter order
    /// (every parameter gets a gradient). The gradients are checked for NaN/±∞ in one
    /// vectorised pass before any parameter is touched. Returns the index of the first
    /// parameter that holds a NaN/±∞ *after* the step (a finite step can overflow, or a weight
    /// was already bad), or `None`: the same pass checks them.
    ///
    /// # Errors
    /// [`OptimError::StateMismatch`] if `grads` does not have one value per parameter value;
    /// [`OptimError::NonFinite`] naming the first parameter with a NaN/±∞ gradient (nothing is
    /// updated then).
    pub fn step_flat(&mut self, grads: &[f32]) -> Result<Option<usize>, OptimError> {
        let total: usize = self.m.iter().map(Vec::len).sum();
        if grads.len() != total {
            return Err(OptimError::StateMismatch(format!(
                "{} gradient values for {total} parameter values",
                grads.len()
            )));
        }
        if !crate::sac::ops::all_finite(grads) {
            let mut at = 0;
            for (index, m) in self.m.iter().enumerate() {
                if !crate::sac::ops::all_finite(&grads[at..at + m.len()]) {
                    return Err(OptimError::NonFinite {
                        index,
                        shape: self.vars[index].dims().to_vec(),
                    });
                }
                at += m.len();
            }
        }
        self.t += 1;
        let (b1, b2) = (self.config.beta1 as f32, self.config.beta2 as f32);
        let lr_t = (self.config.lr / (1.0 - self.config.beta1.powi(self.t as i32))) as f32;
        let bc2_sqrt = ((1.0 - self.config.beta2.powi(self.t as i32)) as f32).sqrt();
        let (mut at, mut bad) = (0, None);
        for (index, (var, (m, v))) in self
            .vars
            .iter()
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
            .enumerate()
        {
            let len = m.len();
            let op = AdamSliceKernel {
                kernel: AdamKernel {
                    m: RefCell::new(m),
                    v: RefCell::new(v),
                    lr_t,
                    bc2_sqrt,
                    beta1: b1,
                    beta2: b2,
                    eps: self.config.eps as f32,
                },
                g: &grads[at..at + len],
                finite: std::cell::Cell::new(false),
            };
            var.as_tensor().inplace_op1(&op)?;
            if !op.finite.get() && bad.is_none() {
                bad = Some(index);
            }
            at += len;
        }
        Ok(bad)
    }

    /// The state, for checkpoints.
    pub fn state(&self) -> AdamState {
        AdamState {
            t: self.t,
            m: self.m.clone(),
            v: self.v.clone(),
        }
    }

    /// Restores a state saved by [`Adam::state`].
    ///
    /// # Errors
    /// [`OptimError::StateMismatch`] if the number or sizes of the moments do not match, or a
    /// moment is not finite (a second moment negative); nothing is changed then.
    pub fn load_state(&mut self, state: AdamState) -> Result<(), OptimError> {
        if state.m.len() != self.vars.len() || state.v.len() != self.vars.len() {
            return Err(OptimError::StateMismatch(format!(
                "{} parameters, state has {} / {} moments",
                self.vars.len(),
                state.m.len(),
                state.v.len()
            )));
        }
        for (i, var) in self.vars.iter().enumerate() {
            if state.m[i].len() != var.elem_count() || state.v[i].len() != var.elem_count() {
                return Err(OptimError::StateMismatch(format!(
                    "parameter {i} has {} elements",
                    var.elem_count()
                )));
            }
            let finite = state.m[i].iter().all(|x| x.is_finite())
                && state.v[i].iter().all(|x| x.is_finite() && *x >= 0.0);
            if !finite {
                return Err(OptimError::StateMismatch(format!(
                    "parameter {i}: a non-finite moment (or a negative second moment)"
                )));
            }
        }
        self.t = state.t;
        self.m = state.m;
        self.v = state.v;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    /// Our fused Adam must match candle-nn's AdamW with zero weight decay (== torch Adam).
    #[test]
    fn matches_candle_adamw_without_weight_decay() {
        use candle_nn::Optimizer;
        let dev = Device::Cpu;
        let init = [0.5f32, -1.0, 2.0, 0.1];
        let a = Var::from_tensor(&Tensor::new(&init, &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::new(&init, &dev).unwrap()).unwrap();
        let cfg = AdamConfig {
            lr: 0.05,
            ..Default::default()
        };
        let mut ours = Adam::new(vec![a.clone()], cfg);
        let mut theirs = candle_nn::AdamW::new(
            vec![b.clone()],
            candle_nn::ParamsAdamW {
                lr: 0.05,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        for _ in 0..20 {
            let la = (a.as_tensor().sqr().unwrap().sum_all().unwrap()
                + a.as_tensor().sum_all().unwrap())
            .unwrap();
            ours.step(&la.backward().unwrap()).unwrap();
            let lb = (b.as_tensor().sqr().unwrap().sum_all().unwrap()
                + b.as_tensor().sum_all().unwrap())
            .unwrap();
            theirs.step(&lb.backward().unwrap()).unwrap();
        }
        let (x, y) = (
            a.as_tensor().to_vec1::<f32>().unwrap(),
            b.as_tensor().to_vec1::<f32>().unwrap(),
        );
        for (x, y) in x.iter().zip(&y) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
    }

    #[test]
    fn nan_gradient_is_rejected_and_weights_unchanged() {
        let dev = Device::Cpu;
        let a = Var::from_tensor(&Tensor::new(&[1.0f32, 2.0], &dev).unwrap()).unwrap();
        let mut opt = Adam::new(vec![a.clone()], AdamConfig::default());
        let nan = Tensor::new(&[f32::NAN, 1.0], &dev).unwrap();
        let loss = a.as_tensor().mul(&nan).unwrap().sum_all().unwrap();
        let err = opt.step(&loss.backward().unwrap()).unwrap_err();
        assert!(
            matches!(err, OptimError::NonFinite { index: 0, .. }),
            "{err}"
        );
        assert_eq!(a.as_tensor().to_vec1::<f32>().unwrap(), vec![1.0, 2.0]);
        assert_eq!(opt.steps(), 0);
    }

    #[test]
    fn state_round_trip_gives_identical_next_step() {
        let dev = Device::Cpu;
        let mk = || Var::from_tensor(&Tensor::new(&[0.3f32, -0.7, 1.1], &dev).unwrap()).unwrap();
        let (a, b) = (mk(), mk());
        let mut oa = Adam::new(vec![a.clone()], AdamConfig::default());
        let mut ob = Adam::new(vec![b.clone()], AdamConfig::default());
        let loss = |v: &Var| v.as_tensor().sqr().unwrap().sum_all().unwrap();
        for _ in 0..5 {
            oa.step(&loss(&a).backward().unwrap()).unwrap();
        }
        b.set(a.as_tensor()).unwrap();
        let json = serde_json::to_string(&oa.state()).unwrap();
        ob.load_state(serde_json::from_str(&json).unwrap()).unwrap();
        oa.step(&loss(&a).backward().unwrap()).unwrap();
        ob.step(&loss(&b).backward().unwrap()).unwrap();
        assert_eq!(
            a.as_tensor().to_vec1::<f32>().unwrap(),
            b.as_tensor().to_vec1::<f32>().unwrap()
        );
        assert!(
            ob.load_state(AdamState {
                t: 1,
                m: vec![],
                v: vec![]
            })
            .is_err()
        );
        // Non-finite or negative moments are refused, and the optimiser keeps its own.
        let before = ob.state();
        for (m, v) in [(f32::NAN, 0.1), (0.1, f32::INFINITY), (0.1, -1.0)] {
            let bad = AdamState {
                t: 9,
                m: vec![vec![m; 3]],
                v: vec![vec![v; 3]],
            };
            assert!(ob.load_state(bad).is_err(), "m {m}, v {v}");
            assert_eq!(ob.state(), before);
        }
    }
}
