//! Dense layers over raw `f32` buffers, for the hand-written gradient steps: the SAC step
//! (`sac::fused`) and the forward model's square-loss step ([`MlpStep`]).
//!
//! The parameters stay candle [`Var`]s (acting, checkpoints and the optimiser see them as
//! before); a step reads their storage in place through [`Params`], runs every matmul as one
//! call of the `gemm` crate's kernel on the calling thread (`gemm::Parallelism::None`, so the
//! same inputs give the same bits whatever the thread count), and hands the gradients, in the
//! order of the network's `vars()`, to [`Adam::step_flat`](crate::optim::Adam::step_flat).
//! Why not candle's autograd: on networks this small it spends most of a step outside the
//! matmuls (`docs/sac.md`; the forward model's 1000 steps per cycle took 0.28 s through
//! candle, `docs/benchmarks.md`).

use std::ops::Range;

use candle_core::{CpuStorage, Storage, StorageRef, Tensor, Var};

use crate::nn::{Activation, Mlp};

/// A strided view of a row-major buffer as a `rows × cols` matrix: element `(r, c)` is
/// `data[r·rs + c·cs]`.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// The first `rows·cols` values of `data` as a row-major `rows × cols` matrix.
    pub(crate) fn rm(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose (a view; nothing is copied).
    pub(crate) fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    /// Whether every element the view addresses lies inside `data`.
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// `C ← A·B` (or `C ← C + A·B` with `acc`), `C` row-major `a.rows × b.cols` in the first
/// values of `c`. One call of the `gemm` crate's kernel on the calling thread.
///
/// # Panics
/// If the shapes do not match or a view reaches outside its buffer (checked before the call,
/// which is what makes the `unsafe` block sound).
#[allow(unsafe_code)]
pub(crate) fn matmul(c: &mut [f32], a: Mat<'_>, b: Mat<'_>, acc: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(k, b.rows, "matmul: inner dimensions");
    assert!(a.in_bounds() && b.in_bounds(), "matmul: view out of bounds");
    assert!(c.len() >= m * n, "matmul: output too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !acc {
            c[..m * n].fill(0.0);
        }
        return;
    }
    // SAFETY: `a` and `b` are valid for reads at every `(i, p)` / `(p, j)` they address
    // (`in_bounds`), `c` for writes at `i·n + j < m·n ≤ c.len()`; `c` is a unique borrow, so it
    // aliases neither input. With `read_dst = false` gemm never reads `c`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            acc,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Read access to the storage of a list of parameter tensors, held for one gradient step
/// (the read locks are released when this is dropped, before any parameter is written).
pub(crate) struct Params<'a> {
    guards: Vec<(StorageRef<'a>, Range<usize>)>,
}

impl<'a> Params<'a> {
    /// Locks `tensors` for reading.
    ///
    /// # Errors
    /// If a tensor is not a contiguous f32 CPU tensor.
    pub(crate) fn of_tensors(
        tensors: impl Iterator<Item = &'a Tensor>,
    ) -> candle_core::Result<Self> {
        let mut guards = Vec::new();
        for t in tensors {
            let (s, l) = t.storage_and_layout();
            let Some((a, b)) = l.contiguous_offsets() else {
                candle_core::bail!("hand-written step: non-contiguous parameter")
            };
            if !matches!(&*s, Storage::Cpu(CpuStorage::F32(_))) {
                candle_core::bail!("hand-written step: f32 CPU parameters only");
            }
            guards.push((s, a..b));
        }
        Ok(Self { guards })
    }

    /// Locks the tensors of `vars` for reading.
    ///
    /// # Errors
    /// As [`Params::of_tensors`].
    pub(crate) fn of_vars(vars: &'a [Var]) -> candle_core::Result<Self> {
        Self::of_tensors(vars.iter().map(|v| v.as_tensor()))
    }

    /// The values of parameter `i`.
    pub(crate) fn get(&self, i: usize) -> &[f32] {
        let (s, r) = &self.guards[i];
        match &**s {
            Storage::Cpu(CpuStorage::F32(v)) => &v[r.clone()],
            _ => unreachable!("checked in of_tensors"),
        }
    }

    /// Layer `l` of the `W, b` pairs starting at parameter `first`, `W: (i, o)`.
    pub(crate) fn dense(&self, first: usize, l: usize, i: usize, o: usize) -> Dense<'_> {
        let (w, b) = (self.get(first + 2 * l), self.get(first + 2 * l + 1));
        debug_assert_eq!((w.len(), b.len()), (i * o, o));
        Dense { w, b, i, o }
    }
}

/// One dense layer's parameters: `W: (i, o)` row-major and `b: (o)`.
#[derive(Clone, Copy)]
pub(crate) struct Dense<'a> {
    pub(crate) w: &'a [f32],
    pub(crate) b: &'a [f32],
    pub(crate) i: usize,
    pub(crate) o: usize,
}

/// The forward pass and the square-loss gradient of an [`Mlp`] (hidden layers with the
/// MLP's activation, a linear output layer), written out by hand over preallocated buffers.
///
/// The maths is candle's graph for `nn::mse(mlp.forward(x), y)` (tested against it): the
/// loss is `mean((f(x) − y)²)` over all `n · out` values, so `∂L/∂f = 2 (f − y) / (n · out)`;
/// `tanh' = 1 − tanh²` and the ReLU's gradient is `[h > 0]`, both taken from the stored
/// outputs. `tanh` is [`fast_tanh`].
pub(crate) struct MlpStep {
    /// Widths `d₀ … d_L` (input, hidden…, output).
    dims: Vec<usize>,
    activation: Activation,
    /// `h[l]`: the output of layer `l` (after the activation for hidden layers), `(n, d_{l+1})`.
    h: Vec<Vec<f32>>,
    /// `d[l]`: `∂L/∂h[l]`, turned into `∂L/∂z[l]` in place by the activation's derivative.
    d: Vec<Vec<f32>>,
    /// `gW₀, gb₀, gW₁, …` in the order of [`Mlp::vars`].
    grads: Vec<f32>,
    rows: usize,
}

impl MlpStep {
    /// Buffers for `mlp`'s shapes (sized on the first call).
    pub(crate) fn new(mlp: &Mlp) -> Self {
        let mut dims = vec![mlp.layers()[0].input_dim()];
        dims.extend(mlp.layers().iter().map(|l| l.output_dim()));
        let grads = dims.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
        Self {
            activation: mlp.activation(),
            h: vec![Vec::new(); dims.len() - 1],
            d: vec![Vec::new(); dims.len() - 1],
            grads: vec![0.0; grads],
            dims,
            rows: 0,
        }
    }

    fn resize(&mut self, n: usize) {
        if n != self.rows {
            for (l, &w) in self.dims[1..].iter().enumerate() {
                self.h[l].resize(n * w, 0.0);
                self.d[l].resize(n * w, 0.0);
            }
            self.rows = n;
        }
    }

    /// The network's output for the `n` rows of `x` (`(n, d₀)` row-major), `(n, d_L)`.
    ///
    /// # Panics
    /// If `x` or `p` do not fit the shapes (a caller's bug; the forward model checks its
    /// inputs first).
    pub(crate) fn forward(&mut self, p: &Params<'_>, x: &[f32], n: usize) -> &[f32] {
        assert_eq!(x.len(), n * self.dims[0], "MlpStep: input rows");
        self.resize(n);
        let last = self.dims.len() - 2;
        for l in 0..=last {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let layer = p.dense(0, l, i, o);
            let (prev, rest) = self.h.split_at_mut(l);
            let input = if l == 0 { x } else { &prev[l - 1][..] };
            let out = &mut rest[0][..n * o];
            matmul(out, Mat::rm(input, n, i), Mat::rm(layer.w, i, o), false);
            let act = (l < last).then_some(self.activation);
            for row in out.chunks_exact_mut(o) {
                for (y, &b) in row.iter_mut().zip(layer.b) {
                    let z = *y + b;
                    *y = match act {
                        None => z,
                        Some(Activation::Tanh) => fast_tanh(z),
                        Some(Activation::Relu) => z.max(0.0),
                    };
                }
            }
        }
        &self.h[last][..n * self.dims[last + 1]]
    }

    /// Forward and backward of `mean((f(x) − y)²)` for `n` rows: returns the loss; the
    /// gradients are in [`MlpStep::grads`] and the prediction in [`MlpStep::output`].
    ///
    /// # Panics
    /// As [`MlpStep::forward`], and if `y` is not `(n, d_L)`.
    pub(crate) fn mse(&mut self, p: &Params<'_>, x: &[f32], y: &[f32], n: usize) -> f32 {
        let last = self.dims.len() - 2;
        let out = self.dims[last + 1];
        assert_eq!(y.len(), n * out, "MlpStep: target rows");
        self.forward(p, x, n);
        let scale = 2.0 / (n * out) as f32;
        let mut loss = 0.0f64;
        for ((d, &f), &t) in self.d[last].iter_mut().zip(&self.h[last]).zip(y) {
            let e = f - t;
            loss += f64::from(e) * f64::from(e);
            *d = scale * e;
        }
        let mut at = self.grads.len();
        for l in (0..=last).rev() {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let (lower, upper) = self.d.split_at_mut(l);
            let dl = &mut upper[0][..n * o];
            if l < last {
                let h = &self.h[l][..n * o];
                match self.activation {
                    Activation::Tanh => {
                        for (d, &h) in dl.iter_mut().zip(h) {
                            *d *= 1.0 - h * h;
                        }
                    }
                    Activation::Relu => relu_mask(dl, h),
                }
            }
            at -= i * o + o;
            let input = if l == 0 { x } else { &self.h[l - 1][..n * i] };
            let (gw, gb) = self.grads[at..at + i * o + o].split_at_mut(i * o);
            matmul(gw, Mat::rm(input, n, i).t(), Mat::rm(dl, n, o), false);
            col_sum(dl, n, o, gb);
            if l > 0 {
                let w = p.dense(0, l, i, o).w;
                matmul(
                    &mut lower[l - 1],
                    Mat::rm(dl, n, o),
                    Mat::rm(w, i, o).t(),
                    false,
                );
            }
        }
        (loss / (n * out) as f64) as f32
    }

    /// The gradients of the last [`MlpStep::mse`], in the order of [`Mlp::vars`].
    pub(crate) fn grads(&self) -> &[f32] {
        &self.grads
    }

    /// The prediction of the last [`MlpStep::forward`] or [`MlpStep::mse`] (`n` rows).
    pub(crate) fn output(&self) -> &[f32] {
        let last = self.dims.len() - 2;
        &self.h[last][..self.rows * self.dims[last + 1]]
    }
}

/// `tanh(x)` as the ratio of an odd degree-13 and an even degree-6 polynomial on
/// `[−7.9988, 7.9988]` (beyond it `tanh` is ±1 in f32), `x` itself below `|x| < 4·10⁻⁴`: the
/// rational approximation of Eigen's `generic_fast_tanh_float`. Plain multiplies and adds,
/// no branch the compiler cannot turn into a select, so a loop over it vectorises; about 6×
/// faster than the libm `tanhf` (which was a third of the forward model's training time),
/// max absolute error 4.3·10⁻⁷ against the exact value (libm: 1.0·10⁻⁷; tested). NaN stays
/// NaN.
pub(crate) fn fast_tanh(a: f32) -> f32 {
    let x = a.clamp(-7.998_811_7, 7.998_811_7);
    let x2 = x * x;
    let mut p = x2 * -2.760_768_5e-16 + 2.000_188e-13;
    p = x2 * p + -8.604_672e-11;
    p = x2 * p + 5.122_297e-8;
    p = x2 * p + 1.485_722_4e-5;
    p = x2 * p + 6.372_619_3e-4;
    p = x2 * p + 4.893_524_6e-3;
    p *= x;
    let mut q = x2 * 1.198_258_4e-6 + 1.185_347_1e-4;
    q = x2 * q + 2.268_434_6e-3;
    q = x2 * q + 4.893_525e-3;
    if a.abs() < 4e-4 { a } else { p / q }
}

/// The ReLU backward in place, `d ← d·[h > 0]` given the ReLU's output `h` (so `d` becomes
/// `∂L/∂z` of the pre-activation). Written as a select with an unconditional store, so it
/// compiles to SIMD compare + and (a conditional store did not vectorise and cost a quarter
/// of the step).
pub(crate) fn relu_mask(d: &mut [f32], h: &[f32]) {
    for (d, &h) in d.iter_mut().zip(h) {
        *d = if h > 0.0 { *d } else { 0.0 };
    }
}

/// `gb[j] = Σ_r d[r·o + j]` (the gradient of a broadcast bias).
pub(crate) fn col_sum(d: &[f32], n: usize, o: usize, gb: &mut [f32]) {
    gb.fill(0.0);
    for row in d[..n * o].chunks_exact(o) {
        for (g, &x) in gb.iter_mut().zip(row) {
            *g += x;
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;
    use crate::nn;
    use crate::rng::Rng;

    /// The hand-written forward and gradient equal candle's autograd on the same loss (up to
    /// [`fast_tanh`]'s error).
    #[test]
    fn mlp_step_matches_candle_autograd() {
        let dev = Device::Cpu;
        for (hidden, act) in [
            (vec![8, 8], Activation::Tanh),
            (vec![8, 8], Activation::Relu),
            (vec![5], Activation::Tanh),
            (vec![6, 4, 7], Activation::Relu),
        ] {
            let mut rng = Rng::seed_from_u64(3);
            let mlp = Mlp::init(4, &hidden, 3, act, &mut rng, &dev).unwrap();
            let n = 7;
            let x: Vec<f32> = (0..n * 4).map(|_| rng.uniform_range(-2.0, 2.0)).collect();
            let y: Vec<f32> = (0..n * 3).map(|_| rng.uniform_range(-1.0, 1.0)).collect();
            let vars = mlp.vars();
            let (loss, grads, pred) = {
                let p = Params::of_vars(&vars).unwrap();
                let mut step = MlpStep::new(&mlp);
                let loss = step.mse(&p, &x, &y, n);
                (loss, step.grads().to_vec(), step.output().to_vec())
            };
            let xt = nn::matrix(&x, n, 4, &dev).unwrap();
            let yt = nn::matrix(&y, n, 3, &dev).unwrap();
            let f = mlp.forward(&xt).unwrap();
            let l = nn::mse(&f, &yt).unwrap();
            let want_pred = f.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * (1.0 + b.abs());
            assert!(
                close(loss, l.to_scalar::<f32>().unwrap()),
                "{hidden:?} {act:?}"
            );
            assert!(pred.iter().zip(&want_pred).all(|(&a, &b)| close(a, b)));
            let g = l.backward().unwrap();
            let want: Vec<f32> = vars
                .iter()
                .flat_map(|v| {
                    let t = g.get(v).unwrap().flatten_all().unwrap();
                    t.to_vec1::<f32>().unwrap()
                })
                .collect();
            assert_eq!(grads.len(), want.len());
            for (k, (&a, &b)) in grads.iter().zip(&want).enumerate() {
                assert!(close(a, b), "{hidden:?} {act:?} grad {k}: {a} vs {b}");
            }
            // A ReLU unit that is off everywhere passes no gradient: covered when the check
            // above holds on a net with dead units; make sure the nets here have some.
            assert!(grads.iter().any(|&g| g != 0.0));
        }
    }

    #[test]
    fn fast_tanh_is_accurate_odd_and_saturates() {
        let (mut worst, mut x) = (0.0f64, -12.0f32);
        while x < 12.0 {
            let e = (f64::from(fast_tanh(x)) - f64::from(x).tanh()).abs();
            worst = worst.max(e);
            assert_eq!(fast_tanh(-x), -fast_tanh(x));
            x += 1.3e-4;
        }
        assert!(worst < 5e-7, "max abs error {worst:e}");
        assert_eq!(fast_tanh(0.0), 0.0);
        assert_eq!(fast_tanh(1e-5), 1e-5);
        assert!((fast_tanh(50.0) - 1.0).abs() < 1e-6 && fast_tanh(f32::INFINITY) <= 1.0);
        assert!(fast_tanh(f32::NAN).is_nan());
    }

    /// A second call with another batch size resizes the buffers and still matches the
    /// one-shot forward.
    #[test]
    fn forward_resizes_between_batch_sizes() {
        let dev = Device::Cpu;
        let mut rng = Rng::seed_from_u64(8);
        let mlp = Mlp::init(3, &[6], 2, Activation::Tanh, &mut rng, &dev).unwrap();
        let vars = mlp.vars();
        let p = Params::of_vars(&vars).unwrap();
        let mut step = MlpStep::new(&mlp);
        let x: Vec<f32> = (0..30).map(|i| (i as f32 * 0.3).sin()).collect();
        let big = step.forward(&p, &x, 10).to_vec();
        let small = step.forward(&p, &x[..6], 2).to_vec();
        assert_eq!(&big[..4], &small[..]);
        assert_eq!(step.output().len(), 4);
    }
}
