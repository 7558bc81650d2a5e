//! The SAC gradient step written by hand over raw `f32` buffers (`docs/sac.md`, plan item 1;
//! `docs/sac.md` P13).
//!
//! candle's autograd spends most of a SAC step outside the matmuls: every gradient is
//! accumulated as `zeros_like + add`, every broadcast bias gets a reduction op, every matmul
//! allocates a zeroed output, and the backward of each matmul computes both operands'
//! gradients. Here the forward and backward of each whole MLP are written out once: the
//! matmuls go straight to the `gemm` crate on the parameters' candle storage (read in place,
//! no copy), activations and gradients live in a [`Workspace`] preallocated per batch size, and
//! bias + ReLU, ReLU mask + bias gradient, and the tanh-Gaussian head are one pass each. The
//! parameters stay candle [`Var`](candle_core::Var)s (acting, checkpoints and the public
//! [`Actor`](super::networks::Actor)/[`TwinCritic`](super::networks::TwinCritic) views are
//! unchanged); the gradients, in the order of the networks' `vars()`, go to
//! [`Adam::step_flat`](crate::optim::Adam::step_flat).
//!
//! The maths is that of the candle graph it replaces (kept as the test reference,
//! `sac::tests`): SAC v2 (Haarnoja et al. 2018b) Eq. 5 for the critics, Eq. 7 with the
//! reparameterisation (Eq. 11, 13) for the actor, the tanh change of variables of App. C
//! Eq. 21 in its stable form, twin targets (paper Suppl. D / §A.7 settings).
//!
//! Every matmul runs on the calling thread (`gemm::Parallelism::None`), so a step does not
//! depend on how many threads the process has, and the same inputs give the same bits.

use std::ops::Range;

use super::networks::HALF_LN_2PI;
pub(crate) use crate::dense::Params;
use crate::dense::{Dense, Mat, col_sum, matmul, relu_mask};
use crate::replay::Batch;

/// `out = x·W + b` for `x: (n, i)`, then `max(0, ·)` if `relu` (the bias and the ReLU in the
/// same pass over the gemm output). As candle's `relu`, a NaN pre-activation gives 0; NaN
/// weights are caught by the weight check after the step.
fn dense_fwd(l: Dense<'_>, x: &[f32], n: usize, out: &mut [f32], relu: bool) {
    matmul(out, Mat::rm(x, n, l.i), Mat::rm(l.w, l.i, l.o), false);
    for row in out[..n * l.o].chunks_exact_mut(l.o) {
        for (y, &b) in row.iter_mut().zip(l.b) {
            let z = *y + b;
            *y = if relu { z.max(0.0) } else { z };
        }
    }
}

/// The backward of a layer's parameters: `gW = xᵀ·dy` (`(i, o)`) and `gb = Σ_rows dy`, for
/// `x: (n, i)`, `dy = ∂L/∂(x·W + b): (n, o)`; `g` holds `gW` then `gb` (the order of `vars()`).
fn dense_param_grad(x: &[f32], dy: &[f32], n: usize, i: usize, o: usize, g: &mut [f32]) {
    let (gw, gb) = g[..i * o + o].split_at_mut(i * o);
    matmul(gw, Mat::rm(x, n, i).t(), Mat::rm(dy, n, o), false);
    col_sum(dy, n, o, gb);
}

/// Shapes of one network as a chain of dense layers, and where its parameters and gradients
/// sit in `vars()` order.
#[derive(Clone, Debug)]
pub(crate) struct Chain {
    /// Widths `d₀ … d_L` (input, hidden…, last).
    pub(crate) dims: Vec<usize>,
    /// Index of the first `W` in the parameter list.
    pub(crate) first: usize,
    /// Offset of the first gradient value in the flat gradient buffer.
    pub(crate) grad_offset: usize,
}

impl Chain {
    fn layers(&self) -> usize {
        self.dims.len() - 1
    }

    /// Offset of layer `l`'s `gW` in the flat gradient buffer.
    fn grad_at(&self, l: usize) -> usize {
        self.grad_offset
            + self.dims[..=l]
                .windows(2)
                .map(|w| w[0] * w[1] + w[1])
                .sum::<usize>()
    }

    /// Number of gradient values of the whole chain.
    pub(crate) fn grad_len(&self) -> usize {
        self.grad_at(self.layers()) - self.grad_offset
    }

    fn dense<'p>(&self, p: &'p Params<'_>, l: usize) -> Dense<'p> {
        p.dense(self.first, l, self.dims[l], self.dims[l + 1])
    }
}

/// Activations and back-propagated gradients of one ReLU chain for `n` rows.
#[derive(Default)]
struct ChainBufs {
    /// `h[l]`: the output of layer `l` (after the ReLU for hidden layers), `(n, d_{l+1})`.
    h: Vec<Vec<f32>>,
    /// `d[l]`: `∂L/∂h[l]`, turned into `∂L/∂z[l]` in place by the ReLU mask.
    d: Vec<Vec<f32>>,
}

impl ChainBufs {
    fn resize(&mut self, c: &Chain, n: usize) {
        let sizes: Vec<usize> = c.dims[1..].iter().map(|&w| n * w).collect();
        for v in [&mut self.h, &mut self.d] {
            v.resize_with(sizes.len(), Vec::new);
            for (b, &s) in v.iter_mut().zip(&sizes) {
                b.resize(s, 0.0);
            }
        }
    }
}

/// Forward through layers `0..upto` of `c`, all with ReLU (the trunk), from `x: (n, d₀)`.
fn trunk_fwd(c: &Chain, p: &Params<'_>, upto: usize, x: &[f32], n: usize, b: &mut ChainBufs) {
    for l in 0..upto {
        let (prev, rest) = b.h.split_at_mut(l);
        let input = if l == 0 { x } else { &prev[l - 1][..] };
        dense_fwd(c.dense(p, l), input, n, &mut rest[0], true);
    }
}

/// Backward through the ReLU trunk layers `0..upto` of `c` for the `n` rows starting at row
/// `row0` of the activations in `b.h` (the policy's buffers hold the stacked `[s̃'; s̃]`),
/// starting from `b.d[upto − 1]` (`∂L/∂h` of the trunk's output for those rows, consumed;
/// `x` is the input of those rows). With `grads`, writes every trunk layer's `gW, gb` at its
/// offset; with `dx = (out, cols, acc)`, writes `∂L/∂x` restricted to the input columns `cols`
/// (through the rows of `W₀` they multiply), `(n, cols.len())`, added to `out` if `acc`.
#[allow(clippy::too_many_arguments)]
fn trunk_bwd(
    c: &Chain,
    p: &Params<'_>,
    upto: usize,
    x: &[f32],
    n: usize,
    row0: usize,
    b: &mut ChainBufs,
    mut grads: Option<&mut [f32]>,
    mut dx: Option<(&mut [f32], Range<usize>, bool)>,
) {
    for l in (0..upto).rev() {
        let (i, o) = (c.dims[l], c.dims[l + 1]);
        let (lower, upper) = b.d.split_at_mut(l);
        let dl = &mut upper[0][..n * o];
        relu_mask(dl, &b.h[l][row0 * o..(row0 + n) * o]);
        let input = if l == 0 {
            x
        } else {
            &b.h[l - 1][row0 * i..(row0 + n) * i]
        };
        if let Some(g) = grads.as_deref_mut() {
            let at = c.grad_at(l) - c.grad_offset;
            dense_param_grad(input, dl, n, i, o, &mut g[at..]);
        }
        let w = c.dense(p, l).w;
        if l > 0 {
            matmul(
                &mut lower[l - 1],
                Mat::rm(dl, n, o),
                Mat::rm(w, i, o).t(),
                false,
            );
        } else if let Some((out, cols, acc)) = dx.take() {
            let wr = &w[cols.start * o..cols.end * o];
            matmul(out, Mat::rm(dl, n, o), Mat::rm(wr, cols.len(), o).t(), acc);
        }
    }
}

/// Preallocated buffers of one [`super::Sac::update`] (resized only when the batch size
/// changes) and the shapes of the three networks.
pub(crate) struct Workspace {
    /// Batch size the buffers are sized for.
    n: usize,
    /// `s̃ = [s, g]` width.
    input: usize,
    act: usize,
    /// Policy trunk (`input → hidden…`), then the mean head and the log-std head.
    pub(crate) pi: Chain,
    /// `Q₁` (`input + act → hidden… → 1`); `Q₂` is the same shapes after it.
    pub(crate) q: [Chain; 2],
    /// Policy activations for the stacked rows `[s̃'; s̃]` (`2n` rows).
    pi_b: ChainBufs,
    /// Head outputs and per-element values of the tanh-Gaussian, `(2n, act)` each.
    mean: Vec<f32>,
    /// Pre-activation of the log-std head, then `tanh` of it.
    tz: Vec<f32>,
    /// `σ = exp(log σ)`.
    std: Vec<f32>,
    /// `a = tanh(u)`.
    a: Vec<f32>,
    /// The noise `ε`, `(2n, act)`.
    eps: Vec<f32>,
    /// `log π(a|s̃)` per row, `(2n)`.
    logp: Vec<f32>,
    /// Gradients of the heads, `(n, act)`: `∂L/∂μ`, `∂L/∂z` of the log-std head.
    dmean: Vec<f32>,
    dz: Vec<f32>,
    /// `[s̃', a']`, `[s̃, a]` (critic step) and `[s̃, ã]` (actor step), `(n, input + act)`.
    qin_next: Vec<f32>,
    qin: Vec<f32>,
    /// `[s̃'; s̃]`, `(2n, input)`.
    s_both: Vec<f32>,
    /// Critic activations, one per twin.
    q_b: [ChainBufs; 2],
    /// Target values `Q̄₁, Q̄₂` and the critic target `y`, `(n)`.
    qt: [Vec<f32>; 2],
    y: Vec<f32>,
    /// `∂L/∂q` of a critic, `(n)`, and `∂L/∂a` of the actor loss, `(n, act)`.
    dq: [Vec<f32>; 2],
    da: Vec<f32>,
    /// The rows a twin back-propagates in the actor step, and their `∂L/∂ã`, `(rows, act)`.
    rows: Vec<usize>,
    dxc: Vec<f32>,
    /// Flat gradients of the policy and of both critics, in `vars()` order.
    pub(crate) g_actor: Vec<f32>,
    pub(crate) g_critic: Vec<f32>,
}

/// Outputs of the critic half of a step.
pub(crate) struct CriticOut {
    /// `J_Q`.
    pub(crate) loss: f32,
    /// Mean `Q₁(s̃, a)`.
    pub(crate) q_mean: f32,
}

/// Outputs of the actor half of a step.
pub(crate) struct ActorOut {
    /// `J_π`.
    pub(crate) loss: f32,
    /// Mean `log π(ã|s̃)` over the batch.
    pub(crate) mean_logp: f32,
}

/// The constants of the step that come from the config and the current temperature.
#[derive(Clone, Copy)]
pub(crate) struct StepConsts {
    pub(crate) alpha: f32,
    pub(crate) reward_scale: f32,
    pub(crate) discount: f32,
    pub(crate) time_limit_as_terminal: bool,
    pub(crate) log_std_min: f32,
    pub(crate) log_std_max: f32,
    /// Whether the actor loss uses `min(Q₁, Q₂)` (else `Q₁`).
    pub(crate) min_q: bool,
}

/// Row-wise `out = [a, b]` for `rows` rows of widths `da`, `db`.
fn hcat_into(a: &[f32], da: usize, b: &[f32], db: usize, rows: usize, out: &mut [f32]) {
    for r in 0..rows {
        let o = &mut out[r * (da + db)..(r + 1) * (da + db)];
        o[..da].copy_from_slice(&a[r * da..(r + 1) * da]);
        o[da..].copy_from_slice(&b[r * db..(r + 1) * db]);
    }
}

impl Workspace {
    /// Shapes for a policy `input → hidden… → (μ, log σ) ∈ ℝ^act` and critics
    /// `input + act → hidden… → 1`.
    pub(crate) fn new(input: usize, hidden: &[usize], act: usize) -> Self {
        let mut pd = vec![input];
        pd.extend_from_slice(hidden);
        let pi = Chain {
            dims: pd,
            first: 0,
            grad_offset: 0,
        };
        let mut qd = vec![input + act];
        qd.extend_from_slice(hidden);
        qd.push(1);
        let q1 = Chain {
            dims: qd,
            first: 0,
            grad_offset: 0,
        };
        let q2 = Chain {
            first: 2 * q1.layers(),
            grad_offset: q1.grad_len(),
            ..q1.clone()
        };
        let h = *hidden.last().unwrap_or(&input);
        let g_actor = vec![0.0; pi.grad_len() + 2 * (h * act + act)];
        let g_critic = vec![0.0; 2 * q1.grad_len()];
        Self {
            n: 0,
            input,
            act,
            pi,
            q: [q1, q2],
            pi_b: ChainBufs::default(),
            mean: Vec::new(),
            tz: Vec::new(),
            std: Vec::new(),
            a: Vec::new(),
            eps: Vec::new(),
            logp: Vec::new(),
            dmean: Vec::new(),
            dz: Vec::new(),
            qin_next: Vec::new(),
            qin: Vec::new(),
            s_both: Vec::new(),
            q_b: Default::default(),
            qt: Default::default(),
            y: Vec::new(),
            dq: Default::default(),
            da: Vec::new(),
            rows: Vec::new(),
            dxc: Vec::new(),
            g_actor,
            g_critic,
        }
    }

    /// Sizes every buffer for batch size `n` (allocates only when `n` changes).
    fn resize(&mut self, n: usize) {
        if n == self.n {
            return;
        }
        self.n = n;
        let (i, a) = (self.input, self.act);
        self.pi_b.resize(&self.pi, 2 * n);
        for v in [
            &mut self.mean,
            &mut self.tz,
            &mut self.std,
            &mut self.a,
            &mut self.eps,
        ] {
            v.resize(2 * n * a, 0.0);
        }
        self.logp.resize(2 * n, 0.0);
        for v in [&mut self.dmean, &mut self.dz, &mut self.da, &mut self.dxc] {
            v.resize(n * a, 0.0);
        }
        for v in [&mut self.qin_next, &mut self.qin] {
            v.resize(n * (i + a), 0.0);
        }
        self.s_both.resize(2 * n * i, 0.0);
        for k in 0..2 {
            self.q_b[k].resize(&self.q[k], n);
            self.qt[k].resize(n, 0.0);
            self.dq[k].resize(n, 0.0);
        }
        self.y.resize(n, 0.0);
        self.rows.reserve(n);
    }

    /// The noise buffer `(2n, act)` for a batch of `n` rows (next-action noise first, then the
    /// actor step's), to be filled before [`Workspace::critic_step`]; sizes every buffer.
    pub(crate) fn noise_mut(&mut self, n: usize) -> &mut [f32] {
        self.resize(n);
        &mut self.eps[..]
    }

    /// The critic half of a step on `b` (policy forward on `[s̃'; s̃]`, target, critic loss and
    /// gradients into `g_critic`); `pp`, `qp`, `tp` are the policy, critic and target
    /// parameters in `vars()` order, `od` the observation width. Call
    /// [`Workspace::noise_mut`] first.
    pub(crate) fn critic_step(
        &mut self,
        pp: &Params<'_>,
        qp: &Params<'_>,
        tp: &Params<'_>,
        b: &Batch,
        od: usize,
        k: &StepConsts,
    ) -> CriticOut {
        debug_assert_eq!(self.n, b.size);
        self.policy_fwd(pp, &b.obs, &b.next_obs, &b.goal, od, k);
        self.critic(qp, tp, &b.action, &b.reward, &b.terminal, &b.truncated, k)
    }

    /// The actor half of the step whose critic half ran last, against the critics `qp`
    /// (after their update); gradients into `g_actor`.
    pub(crate) fn actor_step(
        &mut self,
        pp: &Params<'_>,
        qp: &Params<'_>,
        k: &StepConsts,
    ) -> ActorOut {
        self.actor(pp, qp, k)
    }

    /// The policy's forward pass on the stacked rows `[s̃'; s̃]` (`2n` rows; the policy does not
    /// change between the critic and the actor half of a step, so both halves share one pass)
    /// with the noise `ε = eps: (2n, act)` (next-action noise first, as drawn):
    /// `μ = hW_μ + b_μ`, `log σ = min + ½(max − min)(tanh z + 1)` with `z = hW_σ + b_σ`,
    /// `u = μ + σε`, `a = tanh u` and the stable log-density
    /// `log π = Σⱼ [−εⱼ²/2 − ½ln2π − log σⱼ + 2(|uⱼ| + log(1 + e^{−2|uⱼ|})) − 2 ln 2]`
    /// (SAC App. C Eq. 21 with `−log(1 − tanh²u) = 2(|u| + log(1 + e^{−2|u|}) − ln 2)`).
    #[allow(clippy::too_many_arguments)]
    fn policy_fwd(
        &mut self,
        pp: &Params<'_>,
        obs: &[f32],
        next_obs: &[f32],
        goal: &[f32],
        od: usize,
        k: &StepConsts,
    ) {
        let (n, i, a) = (self.n, self.input, self.act);
        let gd = i - od;
        hcat_into(next_obs, od, goal, gd, n, &mut self.s_both[..n * i]);
        hcat_into(obs, od, goal, gd, n, &mut self.s_both[n * i..]);
        let t = self.pi.layers();
        trunk_fwd(&self.pi, pp, t, &self.s_both, 2 * n, &mut self.pi_b);
        let h = &self.pi_b.h[t - 1];
        let hw = self.pi.dims[t];
        let head = |l: usize| pp.dense(self.pi.first, l, hw, a);
        dense_fwd(head(t), h, 2 * n, &mut self.mean, false);
        dense_fwd(head(t + 1), h, 2 * n, &mut self.tz, false);
        let half = 0.5 * (k.log_std_max - k.log_std_min);
        let c0 = -(HALF_LN_2PI as f32) - 2.0 * std::f32::consts::LN_2;
        for r in 0..2 * n {
            let mut lp = 0.0f32;
            for j in r * a..(r + 1) * a {
                let tz = self.tz[j].tanh();
                let ls = k.log_std_min + half * (tz + 1.0);
                let sd = ls.exp();
                let e = self.eps[j];
                let u = self.mean[j] + sd * e;
                let au = u.abs();
                lp += -0.5 * e * e + c0 - ls + 2.0 * (au + (-2.0 * au).exp().ln_1p());
                self.tz[j] = tz;
                self.std[j] = sd;
                self.a[j] = u.tanh();
            }
            self.logp[r] = lp;
        }
    }

    /// The critic half: target `y = c·r + γ(1 − d)(min_k Q̄_k(s̃', a') − α log π(a'|s̃'))` from
    /// the policy rows `0..n` and the target critics `tp` (SAC v2 Eq. 3 with twin targets), then
    /// `J_Q = ½ E[(Q₁ − y)²] + ½ E[(Q₂ − y)²]` (Eq. 5) and its gradient w.r.t. both online
    /// critics into `g_critic` (`∂J/∂Q_k = (Q_k − y)/n`, back-propagated through each chain;
    /// no input gradient is needed).
    #[allow(clippy::too_many_arguments)]
    fn critic(
        &mut self,
        qp: &Params<'_>,
        tp: &Params<'_>,
        action: &[f32],
        reward: &[f32],
        terminal: &[f32],
        truncated: &[f32],
        k: &StepConsts,
    ) -> CriticOut {
        let (n, i, a) = (self.n, self.input, self.act);
        hcat_into(
            &self.s_both[..n * i],
            i,
            &self.a[..n * a],
            a,
            n,
            &mut self.qin_next,
        );
        for q in 0..2 {
            let c = &self.q[q];
            let last = c.layers() - 1;
            trunk_fwd(c, tp, last, &self.qin_next, n, &mut self.q_b[0]);
            let h = &self.q_b[0].h[last - 1];
            dense_fwd(c.dense(tp, last), h, n, &mut self.qt[q], false);
        }
        for r in 0..n {
            let done = terminal[r] > 0.5 || (k.time_limit_as_terminal && truncated[r] > 0.5);
            let not_done = if done { 0.0 } else { 1.0 };
            let v = self.qt[0][r].min(self.qt[1][r]) - k.alpha * self.logp[r];
            self.y[r] = k.reward_scale * reward[r] + k.discount * (not_done * v);
        }
        // Q input [s̃, a]: s̃ is rows n..2n of the stacked policy input.
        hcat_into(&self.s_both[n * i..], i, action, a, n, &mut self.qin);
        let (mut loss, mut q_mean) = (0.0f32, 0.0f32);
        let inv_n = 1.0 / n as f32;
        for q in 0..2 {
            let c = &self.q[q];
            let last = c.layers() - 1;
            let b = &mut self.q_b[q];
            trunk_fwd(c, qp, last, &self.qin, n, b);
            let (lower, top) = b.h.split_at_mut(last);
            let out = &mut top[0];
            dense_fwd(c.dense(qp, last), &lower[last - 1], n, out, false);
            let mut sq = 0.0f32;
            for ((&qv, &y), d) in out[..n].iter().zip(&self.y).zip(&mut self.dq[q]) {
                let e = qv - y;
                sq += e * e;
                *d = e * inv_n;
                if q == 0 {
                    q_mean += qv;
                }
            }
            loss += 0.5 * sq * inv_n;
            // Output layer (width 1): gW, gb, then ∂L/∂h of the trunk's top.
            let g = &mut self.g_critic[c.grad_at(last)..c.grad_at(last + 1)];
            let hw = c.dims[last];
            dense_param_grad(&b.h[last - 1], &self.dq[q], n, hw, 1, g);
            let w = c.dense(qp, last).w;
            matmul(
                &mut b.d[last - 1],
                Mat::rm(&self.dq[q], n, 1),
                Mat::rm(w, hw, 1).t(),
                false,
            );
            let gq = &mut self.g_critic[c.grad_offset..];
            trunk_bwd(c, qp, last, &self.qin, n, 0, b, Some(gq), None);
        }
        CriticOut {
            loss,
            q_mean: q_mean * inv_n,
        }
    }

    /// The actor half against the (updated) critics `qp`: `J_π = E[α log π(ã|s̃) − Q(s̃, ã)]`
    /// (SAC v2 Eq. 7 with the reparameterisation `ã = tanh(μ + σε)`, Eq. 11–13) on the policy
    /// rows `n..2n`, with `Q = min(Q₁, Q₂)` or `Q₁`; the critics are constants (only their
    /// input gradient `∂Q/∂ã` is computed). The gradient reaches the policy through
    /// `∂L/∂u = ∂L/∂a·(1 − a²) + (α/n)·2a` (`∂/∂u[−log(1 − tanh²u)] = 2 tanh u`),
    /// `∂L/∂μ = ∂L/∂u`, `∂L/∂log σ = ∂L/∂u·σε − α/n` and the tanh rescale of the log-std,
    /// `∂L/∂z = ∂L/∂log σ · ½(max − min)(1 − tanh²z)`; written to `g_actor`.
    fn actor(&mut self, pp: &Params<'_>, qp: &Params<'_>, k: &StepConsts) -> ActorOut {
        let (n, i, a) = (self.n, self.input, self.act);
        let rows = n..2 * n;
        hcat_into(
            &self.s_both[n * i..],
            i,
            &self.a[n * a..],
            a,
            n,
            &mut self.qin,
        );
        let nq = if k.min_q { 2 } else { 1 };
        for q in 0..nq {
            let c = &self.q[q];
            let last = c.layers() - 1;
            let b = &mut self.q_b[q];
            trunk_fwd(c, qp, last, &self.qin, n, b);
            let (lower, top) = b.h.split_at_mut(last);
            dense_fwd(c.dense(qp, last), &lower[last - 1], n, &mut top[0], false);
        }
        // ∂L/∂Q_k per row: −1/n to the smaller twin (half each on a tie, as candle's `minimum`).
        let inv_n = 1.0 / n as f32;
        let (mut loss, mut logp_sum) = (0.0f32, 0.0f32);
        for r in 0..n {
            let lp = self.logp[n + r];
            let q1 = self.q_b[0].h[self.q[0].layers() - 1][r];
            let qv = if k.min_q {
                let q2 = self.q_b[1].h[self.q[1].layers() - 1][r];
                let (w1, w2) = if q1 < q2 {
                    (1.0, 0.0)
                } else if q2 < q1 {
                    (0.0, 1.0)
                } else {
                    (0.5, 0.5)
                };
                self.dq[0][r] = -inv_n * w1;
                self.dq[1][r] = -inv_n * w2;
                q1.min(q2)
            } else {
                self.dq[0][r] = -inv_n;
                q1
            };
            loss += k.alpha * lp - qv;
            logp_sum += lp;
        }
        // Back through each twin only for the rows it is the smaller one on (both on a tie):
        // the other rows have `∂L/∂Q_k = 0` and would only add exact zeros to `∂L/∂ã`, so with
        // `min(Q₁, Q₂)` the two backward passes cover `n` rows together instead of `2n` (the
        // FLOPs of one of the step's 16 large matmuls). Each row of `∂L/∂ã` is a sum over the
        // hidden units that does not depend on the other rows, and a row both twins reach is
        // still `Q₁`'s part plus `Q₂`'s, so the step gives the same bits as the full pass. A
        // twin's activations are not needed after this pass, so its rows are compacted in place.
        self.da.fill(0.0);
        for q in 0..nq {
            let c = &self.q[q];
            let last = c.layers() - 1;
            let hw = c.dims[last];
            let b = &mut self.q_b[q];
            let rows = &mut self.rows;
            rows.clear();
            rows.extend((0..n).filter(|&r| self.dq[q][r] != 0.0));
            if rows.is_empty() {
                continue;
            }
            if rows.len() == 1 && n > 1 {
                // `gemm` multiplies a one-row matrix by a separate matrix-vector kernel that
                // sums in another order; a second row with `∂L/∂Q_k = 0` (it adds exact
                // zeros) keeps the products on the kernel of the full pass and its bits (a
                // batch of one row is on that kernel in the full pass too).
                if rows[0] == 0 {
                    rows.push(1);
                } else {
                    rows.insert(0, 0);
                }
            }
            let m = rows.len();
            for (j, &r) in rows.iter().enumerate() {
                self.dq[q][j] = self.dq[q][r];
            }
            for l in 0..last {
                let w_l = c.dims[l + 1];
                for (j, &r) in rows.iter().enumerate() {
                    b.h[l].copy_within(r * w_l..(r + 1) * w_l, j * w_l);
                }
            }
            let w = c.dense(qp, last).w;
            matmul(
                &mut b.d[last - 1],
                Mat::rm(&self.dq[q][..m], m, 1),
                Mat::rm(w, hw, 1).t(),
                false,
            );
            // The input is only read for parameter gradients, which this pass does not take.
            let dx = Some((&mut self.dxc[..], i..i + a, false));
            trunk_bwd(c, qp, last, &self.qin, m, 0, b, None, dx);
            for (&r, d) in rows.iter().zip(self.dxc.chunks_exact(a)) {
                for (o, &v) in self.da[r * a..(r + 1) * a].iter_mut().zip(d) {
                    *o += v;
                }
            }
        }
        // Through the tanh-Gaussian head.
        let ca = k.alpha * inv_n;
        let half = 0.5 * (k.log_std_max - k.log_std_min);
        for (j, e) in (rows.start * a..rows.end * a).zip(0..n * a) {
            let av = self.a[j];
            let du = self.da[e] * (1.0 - av * av) + ca * 2.0 * av;
            let dls = du * self.std[j] * self.eps[j] - ca;
            let tz = self.tz[j];
            self.dmean[e] = du;
            self.dz[e] = dls * half * (1.0 - tz * tz);
        }
        let t = self.pi.layers();
        let hw = self.pi.dims[t];
        let h = &self.pi_b.h[t - 1][n * hw..2 * n * hw];
        let tl = self.pi.grad_len();
        let (g_trunk, g_heads) = self.g_actor.split_at_mut(tl);
        let (g_mean, g_ls) = g_heads.split_at_mut(hw * a + a);
        dense_param_grad(h, &self.dmean, n, hw, a, g_mean);
        dense_param_grad(h, &self.dz, n, hw, a, g_ls);
        // ∂L/∂h of the trunk's top = dμ·W_μᵀ + dz·W_σᵀ, for rows n..2n only: the trunk
        // backward runs on the second half of the stacked activations.
        let (wm, ws) = (
            pp.dense(self.pi.first, t, hw, a).w,
            pp.dense(self.pi.first, t + 1, hw, a).w,
        );
        let top = &mut self.pi_b.d[t - 1];
        matmul(
            top,
            Mat::rm(&self.dmean, n, a),
            Mat::rm(wm, hw, a).t(),
            false,
        );
        matmul(top, Mat::rm(&self.dz, n, a), Mat::rm(ws, hw, a).t(), true);
        let x = &self.s_both[n * i..];
        trunk_bwd(
            &self.pi,
            pp,
            t,
            x,
            n,
            n,
            &mut self.pi_b,
            Some(g_trunk),
            None,
        );
        ActorOut {
            loss: loss * inv_n,
            mean_logp: logp_sum * inv_n,
        }
    }
}
