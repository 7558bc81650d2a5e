//! Custom candle ops of the SAC learner (`docs/sac.md` P5–P7, P12).
//!
//! * [`Polyak`]: the in-place soft target update `θ̄ ← θ̄ + τ(θ − θ̄)` as one pass, with no
//!   tensor graph recorded (a graph-building `θ̄·(1−τ) + θ·τ` grows every step, `docs/sac.md` P7).
//! * [`frozen_linear`]: `x·W + b` where `W, b` are constants but `x` is tracked. Its backward
//!   returns only `∂L/∂x = g·Wᵀ`; candle's own matmul backward would also compute the weight
//!   gradient (`xᵀ·g`) even for detached weights (`docs/sac.md` P6), 18.5 MFLOP per SAC step
//!   wasted.
//! * [`first_non_finite`]: scans a tensor's storage in place (no copy) for NaN/∞.
//!
//! The forward value of the frozen layer is computed by candle's own (untracked) matmul and
//! only passed through the op, so no raw gemm call is needed here. The only `unsafe` is the
//! call of the AVX-512F/AVX2 builds of the Polyak and finite-scan loops after the run-time
//! CPU check (the hand-written training step, `sac::fused`, spends a tenth of its time in
//! these memory-bound passes and in Adam; the baseline SSE2 build is up to 4× narrower).

use candle_core::{CpuStorage, CustomOp2, InplaceOp2, Layout, Shape, Storage, Tensor, bail};

fn contiguous(l: &Layout) -> candle_core::Result<std::ops::Range<usize>> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(a..b),
        None => bail!("custom op needs contiguous tensors"),
    }
}

/// Soft (Polyak) target update with rate τ, applied in place to the target tensor:
/// `θ̄ ← θ̄ + τ(θ − θ̄) = (1−τ)θ̄ + τθ` (SAC paper, Haarnoja et al. 2018, Alg. 1; τ = 5·10⁻³ in
/// Suppl. D). Fails if a resulting target weight is NaN/∞ (checked in the same pass).
pub struct Polyak(pub f32);

impl InplaceOp2 for Polyak {
    fn name(&self) -> &'static str {
        "polyak"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let CpuStorage::F32(t) = s1 else {
            bail!("polyak: f32 only")
        };
        let CpuStorage::F32(o) = s2 else {
            bail!("polyak: f32 only")
        };
        let (t, o) = (&mut t[contiguous(l1)?], &o[contiguous(l2)?]);
        if t.len() != o.len() {
            bail!(
                "polyak: {} target values, {} online values",
                t.len(),
                o.len()
            );
        }
        if !polyak(t, o, self.0) {
            bail!("polyak: non-finite target weight");
        }
        Ok(())
    }
}

/// `t ← t + τ(o − t)` elementwise; whether every new `t` is finite. Dispatches at run time to
/// an AVX-512F or AVX2 build of the same loop where the CPU has it (same bits on every path:
/// no FMA contraction), as [`all_finite`].
fn polyak(t: &mut [f32], o: &[f32], tau: f32) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked on the line above).
            #[allow(unsafe_code)]
            return unsafe { polyak_avx512(t, o, tau) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            #[allow(unsafe_code)]
            return unsafe { polyak_avx2(t, o, tau) };
        }
    }
    polyak_body(t, o, tau)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn polyak_avx512(t: &mut [f32], o: &[f32], tau: f32) -> bool {
    polyak_body(t, o, tau)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn polyak_avx2(t: &mut [f32], o: &[f32], tau: f32) -> bool {
    polyak_body(t, o, tau)
}

#[inline(always)]
#[allow(clippy::eq_op)] // `t - t` is NaN exactly for non-finite `t` (see `all_finite`).
fn polyak_body(t: &mut [f32], o: &[f32], tau: f32) -> bool {
    // Blocks of 16 with one accumulator lane per element, so the loop vectorises.
    const W: usize = 16;
    let mut acc = [0.0f32; W];
    let mut tc = t.chunks_exact_mut(W);
    let mut oc = o.chunks_exact(W);
    for (t, o) in (&mut tc).zip(&mut oc) {
        for ((t, &o), a) in t.iter_mut().zip(o).zip(&mut acc) {
            *t += tau * (o - *t);
            *a += *t - *t;
        }
    }
    for (t, &o) in tc.into_remainder().iter_mut().zip(oc.remainder()) {
        *t += tau * (o - *t);
        acc[0] += *t - *t;
    }
    acc.iter().sum::<f32>() == 0.0
}

/// Passes a precomputed forward value through and defines the backward of `x·W` w.r.t. `x` only.
struct FrozenMatmul {
    /// `Wᵀ`, shape `(out, in)` (a transposed view of the constant weight).
    w_t: Tensor,
}

impl CustomOp2 for FrozenMatmul {
    fn name(&self) -> &'static str {
        "frozen-matmul"
    }

    fn cpu_fwd(
        &self,
        _x: &CpuStorage,
        _lx: &Layout,
        y: &CpuStorage,
        ly: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(y) = y else {
            bail!("frozen-matmul: f32 only")
        };
        Ok((
            CpuStorage::F32(y[contiguous(ly)?].to_vec()),
            ly.shape().clone(),
        ))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _y: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((Some(grad.matmul(&self.w_t)?), None))
    }
}

/// `x·W` with `W: (in, out)` treated as a constant: gradients flow to `x` only, and the unused
/// weight gradient is never computed.
///
/// # Shapes
/// `x: (batch, in)` → `(batch, out)`.
pub fn frozen_matmul(x: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
    let w = w.detach();
    // Untracked forward value: neither operand records a graph.
    let y = x.detach().matmul(&w)?;
    let x = if x.is_contiguous() {
        x.clone()
    } else {
        x.contiguous()?
    };
    x.apply_op2(&y, FrozenMatmul { w_t: w.t()? })
}

/// `x·W + b` with `W: (in, out)` and `b: (1, out)` treated as constants (see [`frozen_matmul`]).
///
/// # Shapes
/// `x: (batch, in)` → `(batch, out)`.
pub fn frozen_linear(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    frozen_matmul(x, w)?.broadcast_add(&b.detach())
}

/// `relu(z + b)` for `z: (n, out)`, `b: (1, out)` in one pass; its backward is one masking pass
/// plus a column sum for the bias, instead of candle's ~6 ops for broadcast-add + ReLU
/// (`docs/sac.md` P12).
struct BiasRelu {
    /// Whether the bias needs a gradient (false for constant biases).
    bias_grad: bool,
}

impl CustomOp2 for BiasRelu {
    fn name(&self) -> &'static str {
        "bias-relu"
    }

    fn cpu_fwd(
        &self,
        z: &CpuStorage,
        lz: &Layout,
        b: &CpuStorage,
        lb: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (CpuStorage::F32(z), CpuStorage::F32(b)) = (z, b) else {
            bail!("bias-relu: f32 only")
        };
        let (z, b) = (&z[contiguous(lz)?], &b[contiguous(lb)?]);
        let (n, o) = lz.shape().dims2()?;
        if b.len() != o || z.len() != n * o {
            bail!("bias-relu: bias of {} for {n}x{o}", b.len());
        }
        let mut out = Vec::with_capacity(n * o);
        for row in z.chunks_exact(o) {
            out.extend(row.iter().zip(b).map(|(&z, &b)| (z + b).max(0.0)));
        }
        Ok((CpuStorage::F32(out), lz.shape().clone()))
    }

    fn bwd(
        &self,
        _z: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = if grad.is_contiguous() {
            grad.clone()
        } else {
            grad.contiguous()?
        };
        let dz = grad.apply_op2_no_bwd(res, &ReluMask)?;
        let db = if self.bias_grad {
            Some(dz.sum_keepdim(0)?)
        } else {
            None
        };
        Ok((Some(dz), db))
    }
}

/// `g · [y > 0]` (the ReLU backward given the ReLU's output `y`).
struct ReluMask;

impl CustomOp2 for ReluMask {
    fn name(&self) -> &'static str {
        "relu-mask"
    }

    fn cpu_fwd(
        &self,
        g: &CpuStorage,
        lg: &Layout,
        y: &CpuStorage,
        ly: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (CpuStorage::F32(g), CpuStorage::F32(y)) = (g, y) else {
            bail!("relu-mask: f32 only")
        };
        let (g, y) = (&g[contiguous(lg)?], &y[contiguous(ly)?]);
        if g.len() != y.len() {
            bail!("relu-mask: length mismatch");
        }
        let out = g
            .iter()
            .zip(y)
            .map(|(&g, &y)| if y > 0.0 { g } else { 0.0 })
            .collect();
        Ok((CpuStorage::F32(out), lg.shape().clone()))
    }
}

/// `relu(z + b)` with `z: (n, out)`, `b: (1, out)`; gradients reach `z` and (if `bias_grad`)
/// `b`, matching candle's `z.broadcast_add(b)?.relu()`.
pub fn bias_relu(z: &Tensor, b: &Tensor, bias_grad: bool) -> candle_core::Result<Tensor> {
    let z = if z.is_contiguous() {
        z.clone()
    } else {
        z.contiguous()?
    };
    z.apply_op2(b, BiasRelu { bias_grad })
}

/// Whether every value is finite, without branches (`x − x` is 0 for finite `x` and NaN for
/// NaN/±∞; 16 independent lanes let the compiler vectorise the sum). Runs an AVX-512F or AVX2
/// build of the loop where the CPU has it (chosen at run time; the answer is the same).
pub fn all_finite(v: &[f32]) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked on the line above).
            #[allow(unsafe_code)]
            return unsafe { all_finite_avx512(v) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            #[allow(unsafe_code)]
            return unsafe { all_finite_avx2(v) };
        }
    }
    all_finite_body(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn all_finite_avx512(v: &[f32]) -> bool {
    all_finite_body(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn all_finite_avx2(v: &[f32]) -> bool {
    all_finite_body(v)
}

#[inline(always)]
#[allow(clippy::eq_op)] // `x - x` is the point: it is NaN exactly for non-finite `x`.
fn all_finite_body(v: &[f32]) -> bool {
    let mut acc = [0.0f32; 16];
    let chunks = v.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += x - x;
        }
    }
    for (a, &x) in acc.iter_mut().zip(rest) {
        *a += x - x;
    }
    acc.iter().sum::<f32>() == 0.0
}

/// The flat index of the first NaN/∞ in `t`, or `None` if all values are finite. Reads the CPU
/// storage in place (no copy).
///
/// # Errors
/// If `t` is not an f32 CPU tensor.
pub fn first_non_finite(t: &Tensor) -> candle_core::Result<Option<usize>> {
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(CpuStorage::F32(v)) = &*storage else {
        bail!("finite check: f32 CPU tensors only")
    };
    let found = match layout.contiguous_offsets() {
        Some((a, b)) if all_finite(&v[a..b]) => None,
        Some((a, b)) => v[a..b].iter().position(|x| !x.is_finite()),
        None => {
            drop(storage);
            t.flatten_all()?
                .to_vec1::<f32>()?
                .iter()
                .position(|x| !x.is_finite())
        }
    };
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn polyak_moves_target_towards_online_in_place() {
        let dev = Device::Cpu;
        let t = Tensor::new(&[0.0f32, 1.0, 2.0], &dev)
            .unwrap()
            .copy()
            .unwrap();
        let o = Tensor::new(&[1.0f32, 1.0, 0.0], &dev).unwrap();
        t.inplace_op2(&o, &Polyak(0.5)).unwrap();
        assert_eq!(t.to_vec1::<f32>().unwrap(), vec![0.5, 1.0, 1.0]);
    }

    /// The frozen layer has the value and input gradient of candle's matmul, and no weight grad.
    #[test]
    fn frozen_linear_matches_matmul_input_gradient() {
        let dev = Device::Cpu;
        let x =
            Var::from_vec((0..6).map(|i| i as f32 * 0.3 - 0.7).collect(), (2, 3), &dev).unwrap();
        let w = Var::from_vec(
            (0..12).map(|i| (i as f32 * 0.37).sin()).collect(),
            (3, 4),
            &dev,
        )
        .unwrap();
        let b = Var::from_vec(vec![0.1f32, -0.2, 0.3, 0.0], (1, 4), &dev).unwrap();
        let y_ref = x
            .as_tensor()
            .matmul(w.as_tensor())
            .unwrap()
            .broadcast_add(b.as_tensor())
            .unwrap();
        let y = frozen_linear(x.as_tensor(), w.as_tensor(), b.as_tensor()).unwrap();
        assert_eq!(y.to_vec2::<f32>().unwrap(), y_ref.to_vec2::<f32>().unwrap());
        let g_ref = y_ref.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let (dx, dx_ref) = (g.get(&x).unwrap(), g_ref.get(&x).unwrap());
        let diff = (dx - dx_ref)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-6, "{diff}");
        assert!(g.get(&w).is_none() && g.get(&b).is_none());
    }

    /// The fused bias + ReLU has the value and gradients of candle's broadcast-add + ReLU.
    #[test]
    fn bias_relu_matches_candle() {
        let dev = Device::Cpu;
        let z = Var::from_vec(
            (0..12).map(|i| (i as f32 * 0.7).sin()).collect(),
            (3, 4),
            &dev,
        )
        .unwrap();
        let b = Var::from_vec(vec![0.1f32, -0.2, 0.3, -0.5], (1, 4), &dev).unwrap();
        let w = Tensor::new(&[[1.0f32], [-2.0], [0.5], [3.0]], &dev).unwrap();
        let y_ref = z
            .as_tensor()
            .broadcast_add(b.as_tensor())
            .unwrap()
            .relu()
            .unwrap();
        let y = bias_relu(z.as_tensor(), b.as_tensor(), true).unwrap();
        assert_eq!(y.to_vec2::<f32>().unwrap(), y_ref.to_vec2::<f32>().unwrap());
        let loss = |y: &Tensor| y.matmul(&w).unwrap().sqr().unwrap().sum_all().unwrap();
        let (g, g_ref) = (
            loss(&y).backward().unwrap(),
            loss(&y_ref).backward().unwrap(),
        );
        for v in [&z, &b] {
            assert_eq!(
                g.get(v)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
                g_ref
                    .get(v)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            );
        }
        let y = bias_relu(z.as_tensor(), b.as_tensor(), false).unwrap();
        let g = loss(&y).backward().unwrap();
        assert!(g.get(&b).is_none() && g.get(&z).is_some());
    }

    #[test]
    fn finite_scan_finds_nan_and_inf() {
        let dev = Device::Cpu;
        let t = Tensor::new(&[1.0f32, f32::NAN, 3.0], &dev).unwrap();
        assert_eq!(first_non_finite(&t).unwrap(), Some(1));
        let t = Tensor::new(&[[1.0f32, 2.0], [f32::INFINITY, 0.0]], &dev).unwrap();
        assert_eq!(first_non_finite(&t.t().unwrap()).unwrap(), Some(1));
        assert_eq!(
            first_non_finite(&Tensor::new(&[1.0f32], &dev).unwrap()).unwrap(),
            None
        );
        let mut v = vec![0.5f32; 37];
        assert!(all_finite(&v));
        for k in [0, 15, 16, 36] {
            v[k] = f32::NEG_INFINITY;
            assert!(!all_finite(&v));
            assert_eq!(
                first_non_finite(&Tensor::new(v.as_slice(), &dev).unwrap()).unwrap(),
                Some(k)
            );
            v[k] = 0.5;
        }
        // Polyak refuses to produce a non-finite target.
        let t = Tensor::new(&[0.0f32, 1.0], &dev).unwrap().copy().unwrap();
        let o = Tensor::new(&[f32::NAN, 1.0], &dev).unwrap();
        assert!(t.inplace_op2(&o, &Polyak(0.5)).is_err());
    }
}
