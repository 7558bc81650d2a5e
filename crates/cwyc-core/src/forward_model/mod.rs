//! Forward model and surprise (components \[2\] and \[8\] of Fig. 2; paper Suppl. A.2 and G).
//!
//! - The model `f(s, a) → Δs` is an MLP trained with the square loss and Adam (Suppl. A.8).
//! - Prediction error, Eq. S3: `e(t) = ‖(f(s_t, a_t) + s_t) − s_{t+1}‖²`, and per goal space
//!   `e_i(t) = Σ_{d ∈ m_i} (ŝ_{t+1,d} − s_{t+1,d})²` (raw units).
//! - Surprise, Eqs. S13–S14: `surprise.rs`, the trait [`SurpriseRule`] with the paper's rule
//!   and the original's; the model holds the rule its config names and applies it to a
//!   rollout ([`ForwardModel::surprise`]).
//! - Checkpoints ([`ForwardModel::state`]) hold the learned values only (weights, Adam
//!   moments, normalisers, error statistics, replay); the settings come from the config when
//!   the model is built again ([`ForwardModel::restore`]).
//!
//! Choices (paper vs original):
//! - Architecture: paper 2 × 64 (default); the original 9 × 100. Activation: paper silent, the
//!   original's tanh.
//! - Inputs and target are normalised with running mean/std (std floor 0.01) of the stored
//!   observations and actions, and the network predicts the normalised `Δs` (original; the
//!   paper is silent). Without it, coordinates in ±10 next to flags in {0, 1} make the square
//!   loss dominated by the large coordinates ([`ForwardModelConfig::normalize`]).
//! - Paper and original: lr 1e-4, batch 64, 100 iterations per cycle; ours lr 1e-3 and 1000
//!   iterations, batch 64 (why: `docs/components.md`, forward model). Adam ε 1e-8
//!   (PyTorch default; the original used 1e-5).
//! - The replay holds transitions FIFO (capacity 10⁶ as the original) and batches draw
//!   transitions uniformly (the original drew an episode, then a step).
//! - Surprise is computed with `&self` before the model trains on the rollout, so each
//!   rollout is judged by a model that has not yet seen it (the training loop's order).
//! - Training and prediction run through a hand-written forward and backward pass
//!   (`dense::MlpStep`, tested against candle's autograd) with `tanh` as a rational
//!   approximation (max error 4.3·10⁻⁷, `dense::fast_tanh`): the 1000 steps of an update took
//!   0.29 s through candle and take 0.07 s (`docs/benchmarks.md`). The parameters stay candle
//!   variables (the checkpoint holds them as plain vectors).

pub mod surprise;

pub use surprise::{
    DerivativeSurprise, NoSurprise, RunningErrorSurprise, SurpriseConfig, SurpriseRule,
    derivative_surprise, robust_derivative_surprise,
};

use candle_core::Device;
use serde::{Deserialize, Serialize};

use crate::dense::{MlpStep, Params};
use crate::error::{Error, Result};
use crate::nn::{self, Activation, Mlp};
use crate::optim::{Adam, AdamConfig, AdamState};
use crate::rng::Rng;
use crate::rollout_record::{Rollout, Surprise};
use crate::task::GoalSpace;

const COMPONENT: &str = "forward_model";

fn tensor_err(source: candle_core::Error) -> Error {
    Error::Tensor {
        component: COMPONENT.into(),
        source,
    }
}

/// Settings of the forward model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForwardModelConfig {
    /// Hidden layer widths. Paper: [64, 64] (Suppl. D); original: 9 × 100.
    pub hidden: Vec<usize>,
    /// Hidden activation. Paper: silent; original: tanh.
    pub activation: Activation,
    /// Adam learning rate. Paper and original: 1e-4; ours 1e-3 (module docs: surprise).
    pub lr: f64,
    /// Adam ε. Paper: silent (we use PyTorch's 1e-8); original 1e-5.
    pub adam_eps: f64,
    /// Batch size. Paper and original: 64.
    pub batch_size: usize,
    /// Gradient steps per [`ForwardModel::update`] (training cycle). Paper and original: 100;
    /// ours 1000 (module docs: surprise).
    pub iterations: usize,
    /// Transitions kept for training (FIFO). Paper: silent; original 10⁶.
    pub capacity: usize,
    /// Normalise inputs and the `Δs` target with running statistics. Paper: silent;
    /// original: yes.
    pub normalize: bool,
    /// How surprise is computed. Paper: `derivative`; original: `running_error`.
    pub surprise: SurpriseConfig,
}

impl Default for ForwardModelConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            lr: 1e-3,
            adam_eps: 1e-8,
            batch_size: 64,
            iterations: 1000,
            capacity: 1_000_000,
            normalize: true,
            surprise: SurpriseConfig::default(),
        }
    }
}

impl ForwardModelConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Config {
                field: format!("forward_model.{field}"),
                reason: reason.into(),
            })
        };
        if self.hidden.contains(&0) {
            return bad("hidden", "layer widths must be positive");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be positive");
        }
        if !(self.adam_eps.is_finite() && self.adam_eps > 0.0) {
            return bad("adam_eps", "must be positive");
        }
        if self.batch_size == 0 || self.capacity == 0 {
            return bad("batch_size", "batch size and capacity must be positive");
        }
        self.surprise.validate()
    }
}

/// Per-dimension running mean and variance (Welford), all-time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningStats {
    count: f64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl RunningStats {
    /// Empty statistics of `dim` dimensions.
    pub fn new(dim: usize) -> Self {
        Self {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    /// Adds one sample.
    pub fn push(&mut self, x: &[f32]) {
        self.count += 1.0;
        for ((m, m2), &x) in self.mean.iter_mut().zip(&mut self.m2).zip(x) {
            let d = f64::from(x) - *m;
            *m += d / self.count;
            *m2 += d * (f64::from(x) - *m);
        }
    }

    /// Mean of dimension `d` (0 without samples).
    pub fn mean(&self, d: usize) -> f64 {
        self.mean[d]
    }

    /// Population standard deviation of dimension `d`, at least `floor`.
    pub fn std(&self, d: usize, floor: f64) -> f64 {
        if self.count == 0.0 {
            return 1.0_f64.max(floor);
        }
        (self.m2[d] / self.count).sqrt().max(floor)
    }

    /// Number of samples.
    pub fn count(&self) -> f64 {
        self.count
    }
}

const STD_FLOOR: f64 = 0.01;

/// The checkpoint state of a [`ForwardModel`]: its learned values only (the settings, widths
/// and goal spaces come from the config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForwardModelState {
    /// MLP parameters in [`Mlp::vars`] order.
    pub weights: Vec<Vec<f32>>,
    /// Adam moments.
    pub adam: AdamState,
    /// Observation normaliser.
    pub obs_stats: RunningStats,
    /// Action normaliser.
    pub act_stats: RunningStats,
    /// Running statistics of the absolute prediction error (original surprise).
    pub err_stats: RunningStats,
    /// Stored transitions `(s, a, s')`, row-major.
    pub buffer: Vec<f32>,
    /// Next ring position once the buffer is full.
    pub next: usize,
    /// Number of [`ForwardModel::update`] calls.
    pub updates: u64,
}

/// The forward model with its replay, normalisers and optimiser.
pub struct ForwardModel {
    config: ForwardModelConfig,
    obs_dim: usize,
    act_dim: usize,
    goal_spaces: Vec<GoalSpace>,
    mlp: Mlp,
    adam: Adam,
    obs_stats: RunningStats,
    act_stats: RunningStats,
    err_stats: RunningStats,
    buffer: Vec<f32>,
    next: usize,
    updates: u64,
    /// Buffers of the hand-written training step.
    step: MlpStep,
    /// The surprise rule ([`ForwardModelConfig::surprise`] or one set by the program).
    rule: Box<dyn SurpriseRule>,
}

impl ForwardModel {
    /// A fresh model for observations of `obs_dim`, actions of `act_dim` and the tasks' goal
    /// spaces (surprise is reported per task), initialised from `rng`.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or a goal space outside the observation.
    pub fn new(
        config: &ForwardModelConfig,
        obs_dim: usize,
        act_dim: usize,
        goal_spaces: Vec<GoalSpace>,
        rng: &mut Rng,
    ) -> Result<Self> {
        config.validate()?;
        if goal_spaces
            .iter()
            .any(|g| g.indices.iter().any(|&i| i >= obs_dim))
        {
            return Err(Error::Config {
                field: "forward_model.goal_spaces".into(),
                reason: format!("a coordinate lies outside the observation of {obs_dim}"),
            });
        }
        let dev = Device::Cpu;
        let mlp = Mlp::init(
            obs_dim + act_dim,
            &config.hidden,
            obs_dim,
            config.activation,
            rng,
            &dev,
        )
        .map_err(tensor_err)?;
        let step = MlpStep::new(&mlp);
        let adam = Adam::new(
            mlp.vars(),
            AdamConfig {
                lr: config.lr,
                eps: config.adam_eps,
                ..AdamConfig::default()
            },
        );
        Ok(Self {
            config: config.clone(),
            obs_dim,
            act_dim,
            goal_spaces,
            mlp,
            adam,
            obs_stats: RunningStats::new(obs_dim),
            act_stats: RunningStats::new(act_dim),
            err_stats: RunningStats::new(obs_dim),
            buffer: Vec::new(),
            next: 0,
            updates: 0,
            step,
            rule: surprise::build(&config.surprise)?,
        })
    }

    fn row(&self) -> usize {
        2 * self.obs_dim + self.act_dim
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.buffer.len() / self.row()
    }

    /// Whether no transition is stored.
    pub fn is_empty(&self) -> bool {
        self.buffer.is_empty()
    }

    /// Number of [`ForwardModel::update`] calls so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Stores the rollout's transitions and updates the normalisers.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a rollout of other widths (its values are finite by
    /// construction, [`Rollout::new`]).
    pub fn observe(&mut self, r: &Rollout) -> Result<()> {
        self.check_dims(r)?;
        let cap = self.config.capacity * self.row();
        for t in 0..r.len() {
            self.obs_stats.push(r.obs(t));
            self.act_stats.push(r.action(t));
            let row: Vec<f32> = [r.obs(t), r.action(t), r.obs(t + 1)].concat();
            if self.buffer.len() < cap {
                self.buffer.extend_from_slice(&row);
            } else {
                let at = self.next * self.row();
                self.buffer[at..at + row.len()].copy_from_slice(&row);
                self.next = (self.next + 1) % self.config.capacity;
            }
        }
        Ok(())
    }

    /// The widths of a rollout (its lengths are consistent by construction).
    fn check_dims(&self, r: &Rollout) -> Result<()> {
        for (what, expected, got) in [
            (
                "forward_model: observation width",
                self.obs_dim,
                r.obs_dim(),
            ),
            ("forward_model: action width", self.act_dim, r.action_dim()),
        ] {
            if expected != got {
                return Err(Error::Dimension {
                    what: what.into(),
                    expected,
                    got,
                });
            }
        }
        Ok(())
    }

    /// Network input `[norm(s), norm(a)]` for `n` rows, written into `x` (cleared first).
    fn input_into(&self, s: &[f32], a: &[f32], n: usize, x: &mut Vec<f32>) {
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

    fn delta_scale(&self, d: usize) -> f32 {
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

    /// The configured surprise rule ([`ForwardModelConfig::surprise`], or the last one given
    /// to [`ForwardModel::set_surprise_config`]); after [`ForwardModel::set_surprise_rule`]
    /// it no longer describes the rule in force.
    pub fn surprise_config(&self) -> &SurpriseConfig {
        &self.config.surprise
    }

    /// Whether the model has all-time error statistics, which the original's rule
    /// ([`SurpriseConfig::RunningError`]) needs; they are kept only while training with a rule
    /// that asks for them ([`SurpriseRule::keeps_error_statistics`]).
    pub fn has_error_statistics(&self) -> bool {
        self.err_stats.count() > 0.0
    }

    /// All-time statistics of the absolute prediction error per observation dimension over
    /// the training batches (empty unless the rule keeps them).
    pub fn error_statistics(&self) -> &RunningStats {
        &self.err_stats
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// The tasks' goal spaces (surprise is reported per task).
    pub fn goal_spaces(&self) -> &[GoalSpace] {
        &self.goal_spaces
    }

    /// Replaces the surprise rule by the one `surprise` names (the model, its statistics and
    /// its training are unchanged), so that diagnostics can compare the rules on one trained
    /// model.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings (the rule is then unchanged).
    pub fn set_surprise_config(&mut self, surprise: SurpriseConfig) -> Result<()> {
        self.rule = surprise::build(&surprise)?;
        self.config.surprise = surprise;
        Ok(())
    }

    /// Puts a rule of your own in place of the configured one.
    pub fn set_surprise_rule(&mut self, rule: Box<dyn SurpriseRule>) {
        self.rule = rule;
    }

    /// The installed surprise rule's name ([`SurpriseRule::name`]).
    pub fn surprise_rule_name(&self) -> &str {
        self.rule.name()
    }

    /// The surprise mask of a rollout (`T × K`) under the model's rule ([`SurpriseRule`]),
    /// before the model has trained on it.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a rollout of other widths or lengths; the rule's errors
    /// ([`Error::NonFinite`] naming `forward_model` if the prediction is not finite).
    pub fn surprise(&self, r: &Rollout) -> Result<Surprise> {
        self.check_dims(r)?;
        self.rule.surprise(self, r)
    }

    /// Trains for [`ForwardModelConfig::iterations`] batches; returns the mean loss, or
    /// `None` while nothing is stored.
    ///
    /// # Errors
    /// [`Error::NonFiniteLoss`] naming `forward_model` (the parameters are left as they were
    /// before that batch), [`Error::Optim`] for a non-finite gradient (nothing is updated),
    /// [`Error::NonFinite`] for a weight that a finite step made non-finite, [`Error::Tensor`].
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

    /// The checkpoint state.
    ///
    /// # Errors
    /// [`Error::Tensor`] if the weights cannot be read.
    pub fn state(&self) -> Result<ForwardModelState> {
        Ok(ForwardModelState {
            weights: nn::export_vars(&self.mlp.vars()).map_err(tensor_err)?,
            adam: self.adam.state(),
            obs_stats: self.obs_stats.clone(),
            act_stats: self.act_stats.clone(),
            err_stats: self.err_stats.clone(),
            buffer: self.buffer.clone(),
            next: self.next,
            updates: self.updates,
        })
    }

    /// Puts a checkpoint state back into a model built from the same settings; it continues
    /// exactly where the saved one was (with the rule it has now). Nothing changes unless the
    /// whole state fits.
    ///
    /// # Errors
    /// [`Error::State`] naming `forward_model` if weights, moments, normalisers or the replay
    /// do not fit the settings.
    pub fn restore(&mut self, state: ForwardModelState) -> Result<()> {
        let mut m = self.restored(state)?;
        std::mem::swap(&mut m.rule, &mut self.rule);
        *self = m;
        Ok(())
    }

    /// A model of this one's settings holding `state`.
    fn restored(&self, state: ForwardModelState) -> Result<Self> {
        // Initial weights are drawn and then overwritten by the state.
        let mut m = Self::new(
            &self.config,
            self.obs_dim,
            self.act_dim,
            self.goal_spaces.clone(),
            &mut Rng::seed_from_u64(0),
        )?;
        let bad = |reason: String| Error::State {
            component: COMPONENT.into(),
            reason,
        };
        if !state.weights.iter().flatten().all(|x| x.is_finite()) {
            return Err(bad("non-finite weight".into()));
        }
        nn::import_vars(&m.mlp.vars(), &state.weights).map_err(|e| bad(e.to_string()))?;
        if !nn::all_finite(&m.mlp.vars()).map_err(|e| bad(e.to_string()))? {
            return Err(bad("non-finite weight".into()));
        }
        m.adam
            .load_state(state.adam)
            .map_err(|e| bad(e.to_string()))?;
        if !state.buffer.len().is_multiple_of(m.row()) {
            return Err(bad(
                "buffer length is not a whole number of transitions".into()
            ));
        }
        if !state.buffer.iter().all(|x| x.is_finite()) {
            return Err(bad("non-finite value in the replay buffer".into()));
        }
        let cap = m.config.capacity.saturating_mul(m.row());
        if state.buffer.len() > cap {
            return Err(bad(format!(
                "buffer holds {} values, capacity is {cap}",
                state.buffer.len()
            )));
        }
        if state.next >= m.config.capacity {
            return Err(bad(format!(
                "write position {} not below capacity {}",
                state.next, m.config.capacity
            )));
        }
        for (what, stats, dim) in [
            ("obs_stats", &state.obs_stats, m.obs_dim),
            ("act_stats", &state.act_stats, m.act_dim),
            ("err_stats", &state.err_stats, m.obs_dim),
        ] {
            if stats.mean.len() != dim || stats.m2.len() != dim {
                return Err(bad(format!(
                    "{what} has width {}, expected {dim}",
                    stats.mean.len()
                )));
            }
            let finite = stats.mean.iter().chain(&stats.m2).all(|x| x.is_finite());
            if !(finite && stats.count.is_finite() && stats.count >= 0.0) {
                return Err(bad(format!("{what} holds non-finite or negative values")));
            }
        }
        m.obs_stats = state.obs_stats;
        m.act_stats = state.act_stats;
        m.err_stats = state.err_stats;
        m.buffer = state.buffer;
        m.next = state.next;
        m.updates = state.updates;
        Ok(m)
    }
}

fn check_finite(x: &[f32]) -> Result<()> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite {
            what: format!("{COMPONENT}: prediction error"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout_record::RolloutParts;
    use crate::test_support::{goal_spaces, locomotion_rollout};

    /// A synthetic arena rollout: the agent moves by `0.3·a` with random actions (turning back
    /// before the walls), the random
    /// object circles smoothly, the others rest; optionally the tool jumps by 2 at `jump`.
    fn rollout(steps: usize, rng: &mut Rng, jump: Option<usize>) -> Rollout {
        let mut s = vec![0.0f32; 16];
        for v in s.iter_mut().take(8) {
            *v = rng.uniform_range(-8.0, 8.0);
        }
        let phase = rng.uniform_range(0.0, std::f32::consts::TAU);
        s[8] = 5.0 * phase.cos();
        s[9] = 5.0 * phase.sin();
        let (mut obs, mut act) = (s.clone(), Vec::new());
        for t in 0..steps {
            let mut a = [rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)];
            // Turn back before the walls (a wall contact would be a genuine surprise).
            for d in 0..2 {
                if (s[d] + 0.3 * a[d]).abs() > 9.0 {
                    a[d] = -a[d];
                }
                s[d] += 0.3 * a[d];
            }
            s[10] = 0.3 * a[0];
            s[11] = 0.3 * a[1];
            let ang = phase + 0.02 * (t + 1) as f32;
            s[8] = 5.0 * ang.cos();
            s[9] = 5.0 * ang.sin();
            if jump == Some(t) {
                s[2] += 2.0;
                s[3] -= 1.0;
            }
            obs.extend_from_slice(&s);
            act.extend_from_slice(&a);
        }
        locomotion_rollout(obs, act, steps)
    }

    fn trained(surprise: SurpriseConfig) -> (ForwardModel, Rng) {
        let cfg = ForwardModelConfig {
            lr: 3e-3,
            iterations: 1000,
            surprise,
            ..ForwardModelConfig::default()
        };
        let mut rng = Rng::seed_from_u64(4);
        let mut fm = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut rng).unwrap();
        for _ in 0..50 {
            let r = rollout(100, &mut rng, None);
            fm.observe(&r).unwrap();
        }
        let l0 = fm.update(&mut rng).unwrap().unwrap();
        let l1 = fm.update(&mut rng).unwrap().unwrap();
        eprintln!("forward model loss: {l0:.4} then {l1:.4}");
        assert!(l1 < l0);
        (fm, rng)
    }

    fn check_contact_fires_only_there(fm: &ForwardModel, rng: &mut Rng, name: &str) {
        for trial in 0..3 {
            let smooth = rollout(400, rng, None);
            let m = fm.surprise(&smooth).unwrap();
            let counts: Vec<usize> = (0..5).map(|k| m.count(k)).collect();
            eprintln!("{name} trial {trial}: smooth rollout surprises per task {counts:?}");
            assert_eq!(counts, vec![0; 5], "{name}: smooth motion fired");
            let bump = rollout(400, rng, Some(200));
            let m = fm.surprise(&bump).unwrap();
            let counts: Vec<usize> = (0..5).map(|k| m.count(k)).collect();
            eprintln!("{name} trial {trial}: tool jump at 200, surprises per task {counts:?}");
            assert!(
                m.get(200, 1),
                "{name}: the contact did not fire in the tool space"
            );
            assert!((0..400).all(|t| !m.get(t, 1) || (200..=201).contains(&t)));
            assert_eq!(counts[0] + counts[2] + counts[3] + counts[4], 0);
        }
    }

    #[test]
    fn a_contact_fires_surprise_in_its_goal_space_only() {
        let (fm, mut rng) = trained(SurpriseConfig::default());
        check_contact_fires_only_there(&fm, &mut rng, "derivative (paper)");
    }

    #[test]
    fn original_running_error_surprise_fires_on_the_contact_too() {
        let (mut fm, mut rng) = trained(SurpriseConfig::RunningError {
            sigmas: 5.0,
            burn_in_updates: 3,
        });
        let bump = rollout(400, &mut rng, Some(200));
        // Burn-in: two updates so far, so no surprise yet.
        assert_eq!(fm.surprise(&bump).unwrap().count(1), 0);
        fm.update(&mut rng).unwrap();
        check_contact_fires_only_there(&fm, &mut rng, "running error (original)");
    }

    #[test]
    fn derivative_burn_in_silences_the_first_updates_only() {
        let (mut fm, mut rng) = trained(SurpriseConfig::Derivative {
            sigmas: 5.0,
            min_jump: 0.01,
            burn_in_updates: 3,
        });
        let bump = rollout(400, &mut rng, Some(200));
        // Two updates so far: the contact is not flagged yet.
        assert_eq!(fm.surprise(&bump).unwrap().count(1), 0);
        fm.update(&mut rng).unwrap();
        assert!(fm.surprise(&bump).unwrap().get(200, 1));
        check_contact_fires_only_there(&fm, &mut rng, "derivative with burn-in");
        // A stored config without the key keeps the paper's rule (no burn-in).
        let c: SurpriseConfig =
            serde_json::from_str(r#"{"kind":"derivative","sigmas":5,"min_jump":0.01}"#).unwrap();
        assert_eq!(c, SurpriseConfig::default());
    }

    #[test]
    fn surprise_config_parses_and_rejects_stray_keys() {
        let c: ForwardModelConfig = serde_json::from_str(
            r#"{"surprise":{"kind":"running_error","sigmas":5,"burn_in_updates":49}}"#,
        )
        .unwrap();
        assert_eq!(
            c.surprise,
            SurpriseConfig::RunningError {
                sigmas: 5.0,
                burn_in_updates: 49
            }
        );
        assert_eq!(c.hidden, vec![64, 64]);
        for bad in [
            r#"{"surprise":{"kind":"derivative","sigmas":5,"min_jump":0,"x":1}}"#,
            r#"{"surprise":{"kind":"off","sigmas":5}}"#,
            r#"{"hiden":[64]}"#,
        ] {
            assert!(
                serde_json::from_str::<ForwardModelConfig>(bad).is_err(),
                "{bad}"
            );
        }
        let c: ForwardModelConfig = serde_json::from_str(r#"{"lr":-1}"#).unwrap();
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("forward_model.lr")
        );
    }

    #[test]
    fn state_round_trips_and_continues_identically() {
        let cfg = ForwardModelConfig {
            iterations: 5,
            ..ForwardModelConfig::default()
        };
        let mut rng = Rng::seed_from_u64(1);
        let mut a = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut rng).unwrap();
        a.observe(&rollout(50, &mut rng, None)).unwrap();
        a.update(&mut rng).unwrap();
        let json = serde_json::to_string(&a.state().unwrap()).unwrap();
        // Built from the same settings (other initial weights), then restored.
        let mut b =
            ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut Rng::seed_from_u64(9)).unwrap();
        b.restore(serde_json::from_str(&json).unwrap()).unwrap();
        assert_eq!(a.state().unwrap(), b.state().unwrap());
        let r = rollout(50, &mut rng, Some(20));
        let mut rb = Rng::from_state(&rng.state());
        for fm in [&mut a, &mut b] {
            fm.observe(&r).unwrap();
        }
        let la = a.update(&mut rng).unwrap();
        let lb = b.update(&mut rb).unwrap();
        assert_eq!(la, lb);
        assert_eq!(a.state().unwrap(), b.state().unwrap());
        assert_eq!(a.surprise(&r).unwrap(), b.surprise(&r).unwrap());
        assert_eq!(a.errors(&r).unwrap(), b.errors(&r).unwrap());
    }

    #[test]
    fn nan_is_an_error_naming_the_forward_model() {
        let mut rng = Rng::seed_from_u64(2);
        let mut fm = ForwardModel::new(
            &ForwardModelConfig::default(),
            16,
            2,
            goal_spaces(),
            &mut rng,
        )
        .unwrap();
        // A rollout with a non-finite value cannot be built, so the model never stores one.
        let mut parts = rollout(10, &mut rng, None).into_parts();
        parts.observations[5] = f32::NAN;
        assert!(matches!(Rollout::new(parts), Err(Error::NonFinite { .. })));
        assert!(fm.is_empty());
        // A NaN that reached the replay (e.g. from an old checkpoint) makes the loss NaN.
        fm.observe(&rollout(10, &mut rng, None)).unwrap();
        let before = fm.state().unwrap().weights;
        fm.buffer[3] = f32::NAN;
        fm.config.batch_size = 4096;
        let err = fm.update(&mut rng).unwrap_err();
        assert!(matches!(err, Error::NonFiniteLoss { .. }), "{err}");
        assert!(err.to_string().contains("forward_model"), "{err}");
        assert_eq!(fm.state().unwrap().weights, before);
    }

    #[test]
    fn corrupt_state_and_malformed_rollouts_are_errors() {
        let cfg = ForwardModelConfig {
            iterations: 1,
            capacity: 100,
            ..ForwardModelConfig::default()
        };
        let mut rng = Rng::seed_from_u64(4);
        let mut fm = ForwardModel::new(&cfg, 16, 2, goal_spaces(), &mut rng).unwrap();
        fm.observe(&rollout(30, &mut rng, None)).unwrap();
        let good = fm.state().unwrap();
        let row = fm.row();
        let mut corrupt = Vec::new();
        let mut s = good.clone();
        s.buffer = vec![0.0; 101 * row];
        corrupt.push(("buffer over capacity", s));
        let mut s = good.clone();
        s.next = 100;
        corrupt.push(("write position", s));
        let mut s = good.clone();
        s.obs_stats.mean.pop();
        corrupt.push(("obs_stats width", s));
        let mut s = good.clone();
        s.act_stats.m2.push(0.0);
        corrupt.push(("act_stats width", s));
        let mut s = good.clone();
        s.err_stats.count = f64::NAN;
        corrupt.push(("err_stats count", s));
        let mut s = good.clone();
        s.weights[0][0] = f32::INFINITY;
        corrupt.push(("weight", s));
        let mut s = good.clone();
        s.buffer[0] = f32::NAN;
        corrupt.push(("buffer value", s));
        for (what, s) in corrupt {
            let err = fm.restore(s).err();
            assert!(matches!(err, Some(Error::State { .. })), "{what}: {err:?}");
            assert_eq!(
                fm.state().unwrap(),
                good,
                "{what}: a refused state changed the model"
            );
        }
        fm.restore(good).unwrap();

        // Rollouts of other widths (a consistent rollout of another world).
        let r = rollout(20, &mut rng, None).into_parts();
        let narrow = RolloutParts {
            obs_dim: 8,
            observations: r.observations[..21 * 8].to_vec(),
            ..r.clone()
        };
        let one_handed = RolloutParts {
            action_dim: 1,
            actions: r.actions[..20].to_vec(),
            ..r
        };
        for bad in [narrow, one_handed] {
            let bad = Rollout::new(bad).unwrap();
            assert!(matches!(fm.observe(&bad), Err(Error::Dimension { .. })));
            assert!(matches!(fm.errors(&bad), Err(Error::Dimension { .. })));
            assert!(matches!(fm.surprise(&bad), Err(Error::Dimension { .. })));
        }
    }
}
