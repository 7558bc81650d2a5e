//! The relational goal-proposal networks `G_{i,j}` of CWYC (component \[6\] of Fig. 2; paper
//! Suppl. A.5, A.6, E), [`RelationalGoals`], the `learned` kind of [`super::GoalProposalConfig`].
//!
//! Naming: the paper's `G_{i,j}` proposes the goal of task `j` (the *current* task) so that
//! task `i` (the *next* one) becomes solvable; the original code called it `G[j][i]`. Here
//! the network is addressed by `(current, next)` to avoid both conventions.
//!
//! - Eq. S8: `G(s) = exp(−γ Σ_{k<l} ‖w¹_kl s_k + w²_kl s_l + w³_kl‖²)` over coordinate pairs
//!   (trainable `w¹, w², w³`; γ as configured): the pairs of the goal-space coordinates
//!   (default) or all pairs of the observation (paper; [`LearnedGoalConfig::pairs`]).
//! - Eq. S9, target: `r^G(s_t) = min(1, succ_next · Γ(s_t) + surprise_next(t))` for the states
//!   `s_t` during the current task; `Γ(s) = 1` for the switching state (the state in which the
//!   current task succeeded and the chain moved on to `next`), counted only if `next` then
//!   succeeded. A surprise at transition `t` labels the state `s_t` it started from (paper) or
//!   the state `s_{t+d}` it led to (default, [`LearnedGoalConfig::surprise_delay`]); a switch
//!   labels the hand-over state (paper) or the next task's first response
//!   ([`LearnedGoalConfig::switching_state`]).
//! - Suppl. E data rules: undetermined (label-0) states after the first positive of a rollout
//!   are discarded; optionally (paper 20 %, default 0, [`LearnedGoalConfig::pu_discard`]) the
//!   undetermined candidates of each batch are scored with the current network and the most
//!   positive-like dropped (PU learning); positives and negatives are balanced (half a batch
//!   each); L1 (paper 1e-5, default 0: [`LearnedGoalConfig::l1`]) and L2 penalties on `w`.
//! - Eq. S10, subgoal: `s* = argmax G(s')` subject to fixed coordinates. Maximising `G` is
//!   minimising `Σ_p (w¹_p s_k + w²_p s_l + w³_p)²`, linear least squares in the free
//!   coordinates: stack one row per pair, move the fixed coordinates to the right-hand side,
//!   solve with the SVD pseudo-inverse (minimum norm; γ drops out). The goal is `s*` at the
//!   current task's coordinates.
//!
//! Subgoals are **not clipped** here (paper: Eq. S10 is unconstrained, and trained offsets
//! `w³` can put `s*` outside the arena); [`super::GoalProposal::propose_within`] clamps them.
//!
//! Choices (paper vs original, `docs/original.md` §11), see the field docs of
//! [`LearnedGoalConfig`]; the defaults marked "measured" were chosen by the tests in
//! `relational/tests.rs` (numbers in `docs/components.md`).
//!
//! Checkpoint: [`GoalProposer::state`] holds each network's weights, Adam moments and buffers
//! ([`LearnedGoalsState`], MessagePack), never the settings: resuming builds the networks from
//! the config and restores them.

use candle_core::{Device, Tensor, Var};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::{GoalProposer, NetworkLoss};
use crate::error::{Error, Result};
use crate::nn;
use crate::optim::{Adam, AdamConfig, AdamState};
use crate::rng::Rng;
use crate::rollout_record::Rollout;
use crate::task::GoalSpace;

#[cfg(test)]
mod tests;

/// Initialisation of `w¹, w², w³`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum GoalInit {
    /// Normal with this standard deviation ("all components are initialized randomly", A.8;
    /// the paper gives no scale).
    Normal {
        /// Standard deviation.
        std: f64,
    },
    /// Zero, plus fresh normal noise of this σ added to `w¹, w²` in every forward pass and at
    /// every proposal (original: σ = 1e-5). A plain zero is a stationary point of Eq. S8.
    ZeroNoise {
        /// Noise σ.
        sigma: f64,
    },
}

/// Which coordinates the argmax of Eq. S10 may move.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FreeCoordinates {
    /// Paper: the coordinates of the tasks in `κ(next+)` (next task and later) are fixed,
    /// every other coordinate is free.
    Paper,
    /// Original: the current task's and earlier chain tasks' coordinates are free, everything
    /// else (later tasks, other objects, velocities, flags) fixed at its current value.
    Original,
}

/// Which coordinates Eq. S8 relates pairwise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PairCoordinates {
    /// Every coordinate of the observation (paper S8, original).
    All,
    /// The tasks' goal-space coordinates, i.e. the entities' positions (ours, default;
    /// [`LearnedGoalConfig::pairs`]).
    GoalSpaces,
}

/// Which state a successful switch `current → next` labels positive (`Γ` of Eq. S9).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwitchingState {
    /// The state in which the current task succeeded and the chain moved on (paper, original).
    HandOver,
    /// The hand-over state, unless the next task's coordinates were surprised later in its own
    /// segment: then the state [`LearnedGoalConfig::surprise_delay`] steps after the first such
    /// surprise, where the next learner got hold of its object (ours, default).
    FirstResponse,
}

/// Where the undetermined (negative) states come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NegativeSource {
    /// States during the current task (paper, Eq. S9 "for all s_t that occurred during task j").
    CurrentTask,
    /// All states of the rollout before the first positive, whatever task was active
    /// (original).
    WholeRollout,
}

/// Settings of the learned goal proposal networks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnedGoalConfig {
    /// Adam learning rate. Paper 1e-3 (Suppl. D); original 1e-4.
    pub lr: f64,
    /// Batch size, half positives and half negatives. Paper 64; original 64 + 64.
    pub batch_size: usize,
    /// Gradient steps per [`GoalProposer::update`]. Paper 30; original and default 100.
    /// Why the original's: with [`PairCoordinates::GoalSpaces`] no constant (held-flag) pair
    /// separates positives from negatives, and the positional weights have to grow to O(1)
    /// at Adam's step of ≈ lr per iteration, so learning is limited by gradient steps rather
    /// than positives. Measured on the crafted-chain tests of `tests/goal_proposal.rs`
    /// (goal-space pairs, no PU discard): loco → tool within δ in 90 % of start states after
    /// 18 and 22 positives (seeds 0, 1) with 100 iterations, not within 60 with 30; a 3× larger
    /// lr instead learned in 20 but did not stay. Cost: 3.3× the G update time (≈ 0.1–0.3 s
    /// of a training cycle).
    pub iterations: usize,
    /// L1 penalty on `w`. Paper 1e-5; original and default 0. Why the original's: in a
    /// carrying chain the agent holds the tool in every stored state, positives and negatives
    /// alike, so `agent.x`–`heavy.x` and `tool.x`–`heavy.x` are the same function of the data
    /// and only the sum of their quadratic forms is identified. L1 prefers the sparse end of
    /// that family, and Adam scales its small gradient up once the square loss is fitted, so
    /// over hundreds of updates the weight can move onto the agent's pair alone; S10 moves
    /// the agent freely, the tool's coordinate is then unconstrained and the subgoal drifts
    /// off the heavy object. Measured (`docs/results.md`): `cwyc` seed 0 with L1 had
    /// `tool.x`–`heavy.x` 0.000 and a tool → heavy subgoal 4.28 from the object at 5·10⁶
    /// (0.10 at 3.8·10⁶); the same run with `l1 = 0` kept both pairs (2.19 and 0.25) and the
    /// subgoal within 0.002, and solved the heavy task in 9 of 40 evaluation episodes instead
    /// of 4. Without L1 nothing moves weight between equivalent pairs (the unit fixture keeps
    /// them equal to three digits).
    pub l1: f64,
    /// L2 penalty on `w`. Paper 1e-5; original 0.
    pub l2: f64,
    /// Initial (or fixed) γ. Paper and original 1.
    pub gamma: f64,
    /// Train γ as `exp(β)`, β clipped to [−2, 3] after each step. Paper: false; original:
    /// true (clip inside the forward pass). Measured: no difference (9/7–8 positives either
    /// way), so the paper's fixed γ is the default.
    pub train_gamma: bool,
    /// Use `exp(−½ γ Σ …)` (original) instead of `exp(−γ Σ …)` (paper, default).
    pub half: bool,
    /// Initialisation. Paper: "randomly" (no scale); original: zero + 1e-5 noise. Measured
    /// on the tests below (positives needed for ≥ 95 % of subgoals within δ): zero + noise
    /// 7–10, normal σ = 0.01 7–9, σ = 0.1 6–8, i.e. no difference; the default is the
    /// original's zero + noise because it needs no scale and an untrained network then
    /// proposes points near the origin with random jitter (the original's early exploration),
    /// whereas a random init proposes a fixed arbitrary point per state.
    pub init: GoalInit,
    /// Re-initialise a network whenever new positives arrive while it holds fewer than this
    /// many. Paper: none (0); original 20.
    pub reset_below_positives: usize,
    /// Fraction of the most positive-like undetermined candidates dropped per batch.
    /// Paper 0.2 (Suppl. E); original and default 0 (the original did not implement it).
    /// Why not the paper's: the discarded "most positive-like" negatives are exactly the
    /// states that pin a relation down (the agent holding the tool beside, not at, the heavy
    /// object). Measured on the stored buffers of a `cwyc` run at 5·10⁶ steps (339
    /// `tool → heavy` positives, 335 of them with `agent = tool = heavy`; a fresh network,
    /// goal-space pairs, 300 updates): with 0.2 the subgoal lay 0.3–8.1 from the heavy object
    /// (the y relation lost), with 0 0.02–0.04.
    pub pu_discard: f64,
    /// Keep only the first positive of a rollout (original) instead of all (paper, default).
    pub only_first_positive: bool,
    /// Negatives. Paper `current_task`; original `whole_rollout`.
    pub negatives: NegativeSource,
    /// Free coordinates of the argmax. Paper `paper` (default); original `original`.
    /// Measured: paper 7–10 positives, original 8–14. With the paper's rule, a spurious
    /// relation to an object outside the chain is absorbed by moving that (free) object in
    /// `s*` instead of pulling the subgoal; both give "agent and tool at the heavy object"
    /// for tool → heavy.
    pub free_coordinates: FreeCoordinates,
    /// Which coordinates are related pairwise. Paper, original and default `all` (S8 sums over
    /// every pair of the observation); `goal_spaces` relates only the tasks' coordinates (the
    /// entities' positions: the "positional relations between entities" of Suppl. E). Why the
    /// option: the held flags separate positives from negatives on their own (with
    /// [`Self::surprise_delay`] the positives hold the object, the negatives do not), the
    /// argmax may move them (they are free coordinates of S10), and once the flags fit, the
    /// positional weights get no gradient and the L1/L2 penalties shrink them. Measured in a
    /// `cwyc` run (seed 0, 3·10⁶ steps, `all`): `tool → heavy`'s strongest pair was
    /// `tool.held`–`heavy.held` (2.3), `tool.x`–`heavy.x` ≈ 0, its subgoal 7.8 from the heavy
    /// object, although 70 of its 76 positives had `agent = tool = heavy`; the same run with
    /// `goal_spaces` handed the heavy object over held (gap 0 in 32 of 33 chains). With the
    /// paper's 30 [`Self::iterations`] it learns more slowly on the crafted-chain tests (loco
    /// → tool after 46–54 positives instead of ≤ 40), hence the original's 100 with it.
    pub pairs: PairCoordinates,
    /// A surprise of the next task at transition `t` labels the state `s_{t+d}` (clamped to the
    /// rollout's last state). Paper and original 0: the state the surprising transition started
    /// from (the agent touching the tool, 1.1–1.2 from its centre). Ours 5: the arena pulls a
    /// touched object onto the agent over `physics.pull_steps` = 4 steps, so `s_{t+5}` is the
    /// state the event led to, the object held at the agent (the original teleported it there
    /// at once). Why: the agent approaches objects from the centre, where it starts, so touch
    /// states lie on the centre side of the object and Eq. S8's linear pairs fit them with a
    /// scale, `agent ≈ 0.8·tool` (measured at the 3·10⁶ checkpoint of a `cwyc` run: subgoal
    /// 1.1–1.2 short of the tool); locomotion then hands over before the pickup, and those
    /// hand-overs become switching positives that keep the scale. The held state has
    /// `agent = tool` whatever the direction of approach. The states between `t` and `t + d`
    /// are neither positives nor negatives. Measured in chains driven by G
    /// (`tests/goal_proposal.rs`, 80 episodes, 3 seeds): the paper's labels left the
    /// loco → tool subgoal 1.1–1.6 from the tool (hand-overs 1.8–2.3 from it) and the
    /// tool → heavy subgoal 5.8 from the heavy object; with this delay and
    /// [`SwitchingState::FirstResponse`] 0.13 and 0.08–0.13, hand-overs with the tool held.
    pub surprise_delay: usize,
    /// Which state a successful switch labels. Paper and original `hand_over`; ours
    /// `first_response`. Why: a hand-over short of the object that the next learner then
    /// completed by fetching the object itself is a positive where the switch should not have
    /// been, and it pulls G toward where it already proposes: in a chain driven by G
    /// (`tests/goal_proposal.rs`) hand-overs 1.3–1.5 from the tool that the tool learner
    /// completed kept the subgoal 0.7–0.8 short of the tool. The state where the next task's
    /// object first responded in its segment is where the switch would have let it start in
    /// control; a hand-over after which the object never had to be acquired (it was already
    /// held) keeps the paper's label.
    pub switching_state: SwitchingState,
    /// G ingests no rollout (neither positives nor negatives) while the forward model has had
    /// fewer than this many updates (training cycles); the selector and the planner still see
    /// its surprise. Default 10 (ours); paper 0; the original had no such rule for G but
    /// silenced all surprise for its first 49 rollouts per worker (about 10 cycles here). Why:
    /// an untrained forward model fires on noise (in `cwyc` seed 0 the first 3 cycles flagged
    /// the locked heavy object 5 times), and the positives those flags make stay in G's FIFO
    /// for the whole run; for `tool → heavy` they were 3 of its first 16 positives and kept
    /// the subgoal 2.19 from the object (0.04 without them, `docs/results.md`). Silencing the
    /// surprise itself ([`crate::forward_model::SurpriseConfig`]'s `burn_in_updates`) also
    /// fixed G but took the early surprise bonus from the selector and the planner and
    /// delayed the heavy object; this waits for G alone. With 10 (and the planner's defaults)
    /// tool → heavy was within δ from 4–6 positives in three seeds (`docs/results.md`).
    pub label_burn_in_updates: u64,
    /// Positive buffer per network (FIFO). Paper: silent; original 1000.
    pub positive_capacity: usize,
    /// Negative buffer per network. Paper: silent; original 10⁵; ours 10⁴ to keep
    /// checkpoints of 20 networks small.
    pub negative_capacity: usize,
    /// What a new negative replaces once the negative buffer is full. Original and default
    /// `random` (its `SimpleBuffer`: a uniformly drawn slot, from the caller's RNG); `fifo`
    /// the oldest. Paper: silent. Why not FIFO: a network can be fed up to ~8000 correlated
    /// negatives per training cycle (all states of the current task), so a FIFO of 10⁴ would
    /// hold about one cycle while the positives span hundreds; random replacement keeps an
    /// exponentially decaying sample of all cycles. (The positive buffer stays FIFO.)
    pub negative_replacement: Replacement,
}

/// Which stored row a new one replaces once a buffer is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Replacement {
    /// A uniformly drawn row (original `SimpleBuffer`).
    Random,
    /// The oldest row.
    Fifo,
}

impl Default for LearnedGoalConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            batch_size: 64,
            iterations: 100,
            l1: 0.0,
            l2: 1e-5,
            gamma: 1.0,
            train_gamma: false,
            half: false,
            init: GoalInit::ZeroNoise { sigma: 1e-5 },
            reset_below_positives: 0,
            pu_discard: 0.0,
            only_first_positive: false,
            negatives: NegativeSource::CurrentTask,
            free_coordinates: FreeCoordinates::Paper,
            pairs: PairCoordinates::GoalSpaces,
            surprise_delay: 5,
            switching_state: SwitchingState::FirstResponse,
            label_burn_in_updates: 10,
            positive_capacity: 1000,
            negative_capacity: 10_000,
            negative_replacement: Replacement::Random,
        }
    }
}

impl LearnedGoalConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Config {
                field: format!("goal_proposal.{field}"),
                reason: reason.into(),
            })
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if !pos(self.lr) {
            return bad("lr", "must be positive");
        }
        if self.batch_size < 2 {
            return bad("batch_size", "must be at least 2");
        }
        if !(nonneg(self.l1) && nonneg(self.l2)) {
            return bad("l1", "penalties must be non-negative");
        }
        if !pos(self.gamma) {
            return bad("gamma", "must be positive");
        }
        if !(0.0..1.0).contains(&self.pu_discard) {
            return bad("pu_discard", "must be in [0, 1)");
        }
        if self.positive_capacity == 0 || self.negative_capacity == 0 {
            return bad("positive_capacity", "capacities must be positive");
        }
        match self.init {
            GoalInit::Normal { std: v } | GoalInit::ZeroNoise { sigma: v } if !pos(v) => {
                bad("init", "scale must be positive")
            }
            _ => Ok(()),
        }
    }
}

/// A FIFO buffer of fixed-width rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowBuffer {
    width: usize,
    capacity: usize,
    data: Vec<f32>,
    next: usize,
}

impl RowBuffer {
    fn new(width: usize, capacity: usize) -> Self {
        Self {
            width,
            capacity,
            data: Vec::new(),
            next: 0,
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.data.len() / self.width.max(1)
    }

    /// Whether the buffer is empty.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    fn push(&mut self, row: &[f32]) {
        if self.len() < self.capacity {
            self.data.extend_from_slice(row);
        } else {
            let at = self.next * self.width;
            self.data[at..at + self.width].copy_from_slice(row);
            self.next = (self.next + 1) % self.capacity;
        }
    }

    /// Appends while not full, then overwrites a uniformly drawn row (draws only then).
    fn push_random(&mut self, row: &[f32], rng: &mut Rng) {
        if self.len() < self.capacity {
            self.data.extend_from_slice(row);
        } else {
            let at = rng.below(self.capacity) * self.width;
            self.data[at..at + self.width].copy_from_slice(row);
        }
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.width..(i + 1) * self.width]
    }

    /// Checks a deserialised buffer against the width and capacity it must have.
    fn validate(&self, width: usize, capacity: usize) -> std::result::Result<(), String> {
        if self.width != width || self.capacity != capacity {
            return Err(format!(
                "buffer of width {} and capacity {}, expected {width} and {capacity}",
                self.width, self.capacity
            ));
        }
        if !self.data.len().is_multiple_of(width.max(1))
            || self.data.len() > capacity.saturating_mul(width)
        {
            return Err(format!(
                "buffer holds {} values: not whole rows of {width} within capacity {capacity}",
                self.data.len()
            ));
        }
        if self.next >= capacity {
            return Err(format!("write position {} not below {capacity}", self.next));
        }
        if !self.data.iter().all(|x| x.is_finite()) {
            return Err("non-finite value in a buffer".into());
        }
        Ok(())
    }
}

/// The checkpoint state of one network `G_{current→next}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetState {
    /// `w¹` per pair.
    pub w1: Vec<f32>,
    /// `w²` per pair.
    pub w2: Vec<f32>,
    /// `w³` per pair.
    pub w3: Vec<f32>,
    /// `β = ln γ`.
    pub beta: f32,
    /// Adam moments (over `w¹, w², w³, β`).
    pub adam: AdamState,
    /// Positive states.
    pub positives: RowBuffer,
    /// Undetermined states.
    pub negatives: RowBuffer,
    /// Whether new positives arrived while below [`LearnedGoalConfig::reset_below_positives`].
    pub needs_reset: bool,
}

/// What [`RelationalGoals`] checkpoints ([`GoalProposer::state`], MessagePack): its learned
/// values only; the settings come from the config when it is built again.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnedGoalsState {
    /// Per network `current * K + next` (`None` on the diagonal).
    pub nets: Vec<Option<NetState>>,
}

struct Net {
    w1: Var,
    w2: Var,
    w3: Var,
    beta: Var,
    adam: Adam,
    positives: RowBuffer,
    negatives: RowBuffer,
    needs_reset: bool,
    /// Host copies of `w¹, w², w³`, refreshed whenever the parameters change (creation,
    /// `update`, `restore_learned`), so that `propose` does not copy tensors every call.
    host: [Vec<f32>; 3],
}

impl Net {
    fn refresh_host(&mut self) -> candle_core::Result<()> {
        let read = |v: &Var| v.as_tensor().flatten_all()?.to_vec1::<f32>();
        self.host = [read(&self.w1)?, read(&self.w2)?, read(&self.w3)?];
        Ok(())
    }
}

/// The learned networks for every ordered pair of distinct tasks.
pub struct RelationalGoals {
    config: LearnedGoalConfig,
    obs_dim: usize,
    goal_spaces: Vec<GoalSpace>,
    /// `(k, l)` per pair, `k < l`, lexicographic.
    pairs: Vec<(usize, usize)>,
    /// Selection matrices `(n, P)`: `S·e1` gathers `s_k`, `S·e2` gathers `s_l`.
    e1: Tensor,
    e2: Tensor,
    nets: Vec<Option<Net>>,
    dev: Device,
}

fn component(current: usize, next: usize) -> String {
    format!("goal_proposal[{current}->{next}]")
}

fn tensor_err(c: usize, n: usize) -> impl Fn(candle_core::Error) -> Error {
    move |source| Error::Tensor {
        component: component(c, n),
        source,
    }
}

impl RelationalGoals {
    /// One network per ordered pair of distinct tasks, initialised from `rng`
    /// ([`LearnedGoalConfig::init`]).
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or a goal space outside the observation.
    pub fn new(
        config: &LearnedGoalConfig,
        obs_dim: usize,
        goal_spaces: Vec<GoalSpace>,
        rng: &mut Rng,
    ) -> Result<Self> {
        config.validate()?;
        super::check_spaces(obs_dim, &goal_spaces)?;
        let dev = Device::Cpu;
        let mut coords: Vec<usize> = match config.pairs {
            PairCoordinates::All => (0..obs_dim).collect(),
            PairCoordinates::GoalSpaces => goal_spaces
                .iter()
                .flat_map(|g| g.indices.iter().copied())
                .collect(),
        };
        coords.sort_unstable();
        coords.dedup();
        let pairs: Vec<(usize, usize)> = coords
            .iter()
            .enumerate()
            .flat_map(|(i, &k)| coords[i + 1..].iter().map(move |&l| (k, l)))
            .collect();
        let p = pairs.len();
        let (mut e1, mut e2) = (vec![0.0f32; obs_dim * p], vec![0.0f32; obs_dim * p]);
        for (i, &(k, l)) in pairs.iter().enumerate() {
            e1[k * p + i] = 1.0;
            e2[l * p + i] = 1.0;
        }
        let terr = |source| Error::Tensor {
            component: "goal_proposal".into(),
            source,
        };
        let e1 = nn::matrix(&e1, obs_dim, p, &dev).map_err(terr)?;
        let e2 = nn::matrix(&e2, obs_dim, p, &dev).map_err(terr)?;
        let k = goal_spaces.len();
        let mut me = Self {
            config: config.clone(),
            obs_dim,
            goal_spaces,
            pairs,
            e1,
            e2,
            nets: Vec::with_capacity(k * k),
            dev,
        };
        for c in 0..k {
            for n in 0..k {
                me.nets.push(if c == n {
                    None
                } else {
                    Some(me.fresh_net(c, n, rng)?)
                });
            }
        }
        Ok(me)
    }

    fn fresh_params(&self, rng: &mut Rng) -> [Vec<f32>; 3] {
        let p = self.pairs.len();
        let mut draw = || -> Vec<f32> {
            match self.config.init {
                GoalInit::Normal { std } => (0..p).map(|_| rng.normal() * std as f32).collect(),
                GoalInit::ZeroNoise { .. } => vec![0.0; p],
            }
        };
        [draw(), draw(), draw()]
    }

    fn fresh_net(&self, c: usize, n: usize, rng: &mut Rng) -> Result<Net> {
        let p = self.pairs.len();
        let [w1, w2, w3] = self.fresh_params(rng);
        let host = [w1.clone(), w2.clone(), w3.clone()];
        let terr = tensor_err(c, n);
        let var = |v: Vec<f32>| Var::from_vec(v, (1, p), &self.dev).map_err(&terr);
        let (w1, w2, w3) = (var(w1)?, var(w2)?, var(w3)?);
        let beta =
            Var::from_vec(vec![self.config.gamma.ln() as f32], (1, 1), &self.dev).map_err(&terr)?;
        let mut vars = vec![w1.clone(), w2.clone(), w3.clone()];
        if self.config.train_gamma {
            vars.push(beta.clone());
        }
        let adam = Adam::new(
            vars,
            AdamConfig {
                lr: self.config.lr,
                ..AdamConfig::default()
            },
        );
        Ok(Net {
            w1,
            w2,
            w3,
            beta,
            adam,
            positives: RowBuffer::new(self.obs_dim, self.config.positive_capacity),
            negatives: RowBuffer::new(self.obs_dim, self.config.negative_capacity),
            needs_reset: false,
            host,
        })
    }

    fn noise(&self, rng: &mut Rng) -> Option<(Vec<f32>, Vec<f32>)> {
        match self.config.init {
            GoalInit::ZeroNoise { sigma } => {
                let p = self.pairs.len();
                let mut a = vec![0.0f32; p];
                let mut b = vec![0.0f32; p];
                rng.fill_normal(&mut a);
                rng.fill_normal(&mut b);
                let s = sigma as f32;
                a.iter_mut().chain(b.iter_mut()).for_each(|x| *x *= s);
                Some((a, b))
            }
            GoalInit::Normal { .. } => None,
        }
    }

    /// `G(s)` for a batch `s: (N, n)`, with optional additive noise on `w¹, w²`.
    fn forward(
        &self,
        net: &Net,
        s: &Tensor,
        noise: Option<&(Vec<f32>, Vec<f32>)>,
    ) -> candle_core::Result<Tensor> {
        let p = self.pairs.len();
        let (mut w1, mut w2) = (net.w1.as_tensor().clone(), net.w2.as_tensor().clone());
        if let Some((a, b)) = noise {
            w1 = w1.add(&Tensor::from_slice(a, (1, p), &self.dev)?)?;
            w2 = w2.add(&Tensor::from_slice(b, (1, p), &self.dev)?)?;
        }
        let h = s
            .matmul(&self.e1)?
            .broadcast_mul(&w1)?
            .add(&s.matmul(&self.e2)?.broadcast_mul(&w2)?)?
            .broadcast_add(net.w3.as_tensor())?;
        let c = if self.config.half { 0.5 } else { 1.0 };
        let gamma = net.beta.as_tensor().exp()?;
        let e = nn::row_sum(&h.sqr()?)?.broadcast_mul(&gamma)?;
        (e * (-c))?.exp()
    }

    fn net(&self, c: usize, n: usize) -> Option<&Net> {
        self.nets
            .get(c * self.goal_spaces.len() + n)
            .and_then(Option::as_ref)
    }

    /// Stores one rollout's states as positives and negatives (Eq. S9, Suppl. E).
    fn ingest(&mut self, r: &Rollout, rng: &mut Rng) {
        let k = self.goal_spaces.len();
        let cfg = self.config.clone();
        for c in 0..k {
            let steps: Vec<usize> = (0..r.len()).filter(|&t| r.active()[t] == c).collect();
            if steps.is_empty() && cfg.negatives == NegativeSource::CurrentTask {
                continue;
            }
            for n in (0..k).filter(|&n| n != c) {
                // Positives as (ordering key, state index): a surprise of `next` at transition
                // t labels s_{t+d} (d = `surprise_delay`); a successful switch c → n after
                // transition t labels s_{t+1} (or, `first_response`, s_{t'+d} for the first
                // surprise t' of `next` in its own segment). Negatives come before the first key.
                let mut pos: Vec<(f64, usize)> = steps
                    .iter()
                    .filter(|&&t| r.surprise().get(t, n))
                    .map(|&t| (t as f64, t.saturating_add(cfg.surprise_delay).min(r.len())))
                    .collect();
                for m in 0..r.chain().len().saturating_sub(1) {
                    if r.chain()[m] == c
                        && r.chain()[m + 1] == n
                        && r.solved_at()[m + 1].is_some()
                        && let Some(ts) = r.solved_at()[m]
                    {
                        let state = match cfg.switching_state {
                            SwitchingState::HandOver => ts + 1,
                            SwitchingState::FirstResponse => r
                                .segment(m + 1)
                                .find(|&t| r.surprise().get(t, n))
                                .map_or(ts + 1, |t| {
                                    t.saturating_add(cfg.surprise_delay).min(r.len())
                                }),
                        };
                        pos.push((ts as f64 + 0.5, state));
                    }
                }
                pos.sort_by(|a, b| a.0.total_cmp(&b.0));
                let first = pos.first().map_or(f64::INFINITY, |p| p.0);
                if cfg.only_first_positive {
                    pos.truncate(1);
                }
                let is_pos = |t: usize| pos.iter().any(|p| p.1 == t);
                let negatives: Vec<usize> = match cfg.negatives {
                    NegativeSource::CurrentTask => steps
                        .iter()
                        .copied()
                        .filter(|&t| (t as f64) < first && !is_pos(t))
                        .collect(),
                    NegativeSource::WholeRollout => (0..r.len())
                        .filter(|&t| (t as f64) < first && !is_pos(t))
                        .collect(),
                };
                let Some(net) = self.nets[c * k + n].as_mut() else {
                    continue;
                };
                for &t in &negatives {
                    match cfg.negative_replacement {
                        Replacement::Random => net.negatives.push_random(r.obs(t), rng),
                        Replacement::Fifo => net.negatives.push(r.obs(t)),
                    }
                }
                for &(_, t) in &pos {
                    net.positives.push(r.obs(t));
                }
                if !pos.is_empty() && net.positives.len() < cfg.reset_below_positives {
                    net.needs_reset = true;
                }
            }
        }
    }

    fn batch(&self, buf: &RowBuffer, idx: &[usize]) -> Vec<f32> {
        idx.iter().flat_map(|&i| buf.row(i).to_vec()).collect()
    }

    fn train_net(&mut self, c: usize, n: usize, rng: &mut Rng) -> Result<Option<f32>> {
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

    /// The full maximiser `s*` of Eq. S10 for the network `(current, next)`, with the
    /// exploration noise of [`GoalInit::ZeroNoise`] drawn from `rng` when one is given.
    fn argmax(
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

impl RelationalGoals {
    /// The learned values, typed ([`GoalProposer::state`] encodes them).
    ///
    /// # Errors
    /// [`Error::Tensor`] if parameters cannot be read.
    pub fn learned_state(&self) -> Result<LearnedGoalsState> {
        let k = self.goal_spaces.len();
        let mut nets = Vec::with_capacity(self.nets.len());
        for (i, net) in self.nets.iter().enumerate() {
            nets.push(match net {
                None => None,
                Some(net) => {
                    let v = nn::export_vars(&[
                        net.w1.clone(),
                        net.w2.clone(),
                        net.w3.clone(),
                        net.beta.clone(),
                    ])
                    .map_err(tensor_err(i / k, i % k))?;
                    Some(NetState {
                        w1: v[0].clone(),
                        w2: v[1].clone(),
                        w3: v[2].clone(),
                        beta: v[3][0],
                        adam: net.adam.state(),
                        positives: net.positives.clone(),
                        negatives: net.negatives.clone(),
                        needs_reset: net.needs_reset,
                    })
                }
            });
        }
        Ok(LearnedGoalsState { nets })
    }

    /// Puts learned values back into networks built from the same settings; every network
    /// continues exactly where it was. Nothing changes unless the whole state fits.
    ///
    /// # Errors
    /// [`Error::State`] naming the network if a saved network does not fit the settings.
    pub fn restore_learned(&mut self, state: LearnedGoalsState) -> Result<()> {
        if state.nets.len() != self.nets.len() {
            return Err(Error::State {
                component: "goal_proposal".into(),
                reason: format!(
                    "{} networks saved, {} expected",
                    state.nets.len(),
                    self.nets.len()
                ),
            });
        }
        let k = self.goal_spaces.len();
        let (obs_dim, pos_cap, neg_cap) = (
            self.obs_dim,
            self.config.positive_capacity,
            self.config.negative_capacity,
        );
        // Check everything first, so that a bad network leaves the others untouched.
        for (i, (net, saved)) in self.nets.iter().zip(&state.nets).enumerate() {
            let bad = |reason: String| Error::State {
                component: component(i / k, i % k),
                reason,
            };
            match (net, saved) {
                (None, None) => {}
                (Some(_), Some(s)) => {
                    if !s
                        .w1
                        .iter()
                        .chain(&s.w2)
                        .chain(&s.w3)
                        .chain(std::iter::once(&s.beta))
                        .all(|x| x.is_finite())
                    {
                        return Err(bad("non-finite weight".into()));
                    }
                    s.positives
                        .validate(obs_dim, pos_cap)
                        .map_err(|r| bad(format!("positives: {r}")))?;
                    s.negatives
                        .validate(obs_dim, neg_cap)
                        .map_err(|r| bad(format!("negatives: {r}")))?;
                }
                _ => {
                    return Err(bad(
                        "network present in only one of state and settings".into()
                    ));
                }
            }
        }
        let mut fresh = Vec::with_capacity(self.nets.len());
        for (i, (net, saved)) in self.nets.iter().zip(state.nets).enumerate() {
            let bad = |reason: String| Error::State {
                component: component(i / k, i % k),
                reason,
            };
            let s = match (net, saved) {
                (Some(_), Some(s)) => s,
                _ => {
                    fresh.push(None);
                    continue;
                }
            };
            // A network of the settings' shape (its drawn initial values are overwritten).
            let mut net = self.fresh_net(i / k, i % k, &mut Rng::seed_from_u64(0))?;
            nn::import_vars(
                &[
                    net.w1.clone(),
                    net.w2.clone(),
                    net.w3.clone(),
                    net.beta.clone(),
                ],
                &[s.w1, s.w2, s.w3, vec![s.beta]],
            )
            .map_err(|e| bad(e.to_string()))?;
            let vars = [&net.w1, &net.w2, &net.w3, &net.beta].map(|v| v.clone());
            if !nn::all_finite(&vars).map_err(|e| bad(e.to_string()))? {
                return Err(bad("non-finite weight".into()));
            }
            net.adam
                .load_state(s.adam)
                .map_err(|e| bad(e.to_string()))?;
            net.positives = s.positives;
            net.negatives = s.negatives;
            net.needs_reset = s.needs_reset;
            net.refresh_host().map_err(|e| bad(e.to_string()))?;
            fresh.push(Some(net));
        }
        self.nets = fresh;
        Ok(())
    }
}

impl RelationalGoals {
    fn check(&self, chain: &[usize], pos: usize, obs: &[f32]) -> Result<()> {
        super::check_request(self.obs_dim, self.goal_spaces.len(), chain, pos, obs)
    }
}

impl GoalProposer for RelationalGoals {
    fn name(&self) -> &str {
        "learned"
    }

    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn goal_spaces(&self) -> &[GoalSpace] {
        &self.goal_spaces
    }

    fn propose(&self, chain: &[usize], pos: usize, obs: &[f32], rng: &mut Rng) -> Result<Vec<f32>> {
        self.check(chain, pos, obs)?;
        let s = self.argmax(chain, pos, obs, Some(rng))?;
        Ok(self.goal_spaces[chain[pos]].achieved(&s))
    }

    fn propose_noiseless(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
    ) -> Result<Option<Vec<f32>>> {
        self.check(chain, pos, obs)?;
        let s = self.argmax(chain, pos, obs, None)?;
        Ok(Some(self.goal_spaces[chain[pos]].achieved(&s)))
    }

    fn argmax_state(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        rng: &mut Rng,
    ) -> Result<Option<Vec<f32>>> {
        self.check(chain, pos, obs)?;
        self.argmax(chain, pos, obs, Some(rng)).map(Some)
    }

    fn value(&self, current: usize, next: usize, obs: &[f32]) -> Result<Option<f32>> {
        self.check(&[current, next], 0, obs)?;
        let Some(net) = self.net(current, next) else {
            return Ok(None);
        };
        let terr = tensor_err(current, next);
        let s = nn::matrix(obs, 1, self.obs_dim, &self.dev).map_err(&terr)?;
        self.forward(net, &s, None)
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .map(|v| v.first().copied())
            .map_err(terr)
    }

    fn pairs(&self) -> Vec<(usize, usize)> {
        self.pairs.clone()
    }

    fn pair_weights(&self, current: usize, next: usize) -> Option<Vec<f32>> {
        let net = self.net(current, next)?;
        Some(
            net.host[0]
                .iter()
                .zip(&net.host[1])
                .map(|(a, b)| a.abs().min(b.abs()))
                .collect(),
        )
    }

    fn positives(&self, current: usize, next: usize) -> usize {
        self.net(current, next).map_or(0, |n| n.positives.len())
    }

    fn negatives(&self, current: usize, next: usize) -> usize {
        self.net(current, next).map_or(0, |n| n.negatives.len())
    }

    /// [`LearnedGoalConfig::label_burn_in_updates`].
    fn ingests_after(&self, model_updates: u64) -> bool {
        model_updates >= self.config.label_burn_in_updates
    }

    fn observe(&mut self, r: &Rollout, rng: &mut Rng) -> Result<()> {
        super::check_rollout(self.obs_dim, self.goal_spaces.len(), r)?;
        self.ingest(r, rng);
        Ok(())
    }

    /// Network `(c, n)` draws from its own stream `Rng::derive(base, &[c, n])` (ours; the
    /// original trained all on one stream), so the networks can be trained in parallel later
    /// with results independent of the thread count.
    fn update(&mut self, base: u64) -> Result<Vec<NetworkLoss>> {
        let k = self.goal_spaces.len();
        let mut out = Vec::new();
        for c in 0..k {
            for n in (0..k).filter(|&n| n != c) {
                let mut rng = Rng::derive(base, &[c as u64, n as u64]);
                if let Some(loss) = self.train_net(c, n, &mut rng)? {
                    out.push(NetworkLoss {
                        current: c,
                        next: n,
                        loss,
                    });
                }
            }
        }
        Ok(out)
    }

    fn state(&self) -> Result<Vec<u8>> {
        super::encode_state(&self.learned_state()?)
    }

    fn restore(&mut self, state: &[u8]) -> Result<()> {
        self.restore_learned(super::decode_state(state)?)
    }
}

/// The PU rule of Suppl. E: the indices of the `keep` candidates with the lowest `G` (the
/// least positive-like), ties by index; the others are discarded.
fn least_positive(scores: &[f32], keep: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
    order.truncate(keep);
    order
}
