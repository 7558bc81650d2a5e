//! Goal proposal networks `G_{i,j}` (component \[6\] of Fig. 2; paper Suppl. A.5, A.6, E).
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
//! Subgoals are **not clipped** by [`GoalProposal::propose`] (paper: Eq. S10 is unconstrained;
//! the original had the same gap, `docs/original.md` §15 item 12): trained offsets `w³` can put
//! `s*` outside the arena, where the current task cannot reach it.
//! [`GoalProposal::propose_within`] clamps every goal coordinate to [`GoalBounds`] (ours; e.g.
//! the arena's half size minus the object's half size), so the training loop can keep subgoals
//! inside the walls.
//!
//! Choices (paper vs original, `docs/original.md` §11), see the field docs of
//! [`LearnedGoalConfig`]; the defaults marked "measured" were chosen by the tests below
//! (numbers in `docs/components.md`).
//!
//! Alternatives (`kind`): `learned` (CWYC), `crafted` (the upper baseline, Suppl. F: the goal
//! is the next task's current coordinates `s_{m_next}`), `random` (ablation: a uniform point
//! in a box). An enum, not a trait: the alternatives have no state and no training, and one
//! serde type keeps the checkpoint simple.

use candle_core::{Device, Tensor, Var};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::episode::Rollout;
use crate::error::{Error, Result};
use crate::nn;
use crate::optim::{Adam, AdamConfig, AdamState};
use crate::rng::Rng;
use crate::task::GoalSpace;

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

impl PairCoordinates {
    /// The value of a stored config that predates the field: the behaviour it was trained
    /// with (checkpoints keep loading and continue as they were).
    fn before_field() -> Self {
        Self::All
    }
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

impl SwitchingState {
    /// The value of a stored config that predates the field (as [`PairCoordinates`]).
    fn before_field() -> Self {
        Self::HandOver
    }
}

/// The mean loss of one trained network `G(current → next)` in a [`GoalProposal::update`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NetworkLoss {
    /// Index of the current task.
    pub current: usize,
    /// Index of the next task.
    pub next: usize,
    /// Mean loss over the update's iterations.
    pub loss: f32,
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
    /// Gradient steps per [`GoalProposal::update`]. Paper 30; original and default 100.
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
    #[serde(default = "PairCoordinates::before_field")]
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
    #[serde(default)]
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
    #[serde(default = "SwitchingState::before_field")]
    pub switching_state: SwitchingState,
    /// G ingests no rollout (neither positives nor negatives) while the forward model has had
    /// fewer than this many updates (training cycles); the selector and the planner still see
    /// its surprise. Paper and default 0; the original had no such rule for G but silenced all
    /// surprise for its first 49 rollouts per worker (about 10 cycles here). Why the option:
    /// an untrained forward model fires on noise (in `cwyc` seed 0 the first 3 cycles flagged
    /// the locked heavy object 5 times), and the positives those flags make stay in G's FIFO
    /// for the whole run; for `tool → heavy` they were 3 of its first 16 positives and kept
    /// the subgoal 2.19 from the object (0.04 without them, `docs/results.md`). Silencing the
    /// surprise itself ([`crate::forward_model::SurpriseConfig`]'s `burn_in_updates`) also
    /// fixed G but took the early surprise bonus from the selector and the planner and
    /// delayed the heavy object; this waits for G alone.
    #[serde(default)]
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
            label_burn_in_updates: 0,
            positive_capacity: 1000,
            negative_capacity: 10_000,
            negative_replacement: Replacement::Random,
        }
    }
}

/// Settings of the random goal proposal (ablation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomGoalConfig {
    /// Lower bound of every goal coordinate. Ours: −10 (the arena interior); the original drew
    /// from an annulus of radius 5–10 in its 30 × 30 arena.
    pub low: f32,
    /// Upper bound of every goal coordinate. Ours: 10.
    pub high: f32,
}

impl Default for RandomGoalConfig {
    fn default() -> Self {
        Self {
            low: -10.0,
            high: 10.0,
        }
    }
}

/// The crafted proposal has no settings; the empty struct rejects stray keys.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CraftedGoalConfig {}

/// Which goal proposal to use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum GoalProposalConfig {
    /// Learned networks (CWYC).
    Learned(LearnedGoalConfig),
    /// The next task's current coordinates (upper baseline).
    Crafted(CraftedGoalConfig),
    /// Uniform random points (ablation).
    Random(RandomGoalConfig),
}

impl Default for GoalProposalConfig {
    fn default() -> Self {
        Self::Learned(LearnedGoalConfig::default())
    }
}

impl GoalProposalConfig {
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
        match self {
            Self::Learned(c) => {
                if !pos(c.lr) {
                    return bad("lr", "must be positive");
                }
                if c.batch_size < 2 {
                    return bad("batch_size", "must be at least 2");
                }
                if !(nonneg(c.l1) && nonneg(c.l2)) {
                    return bad("l1", "penalties must be non-negative");
                }
                if !pos(c.gamma) {
                    return bad("gamma", "must be positive");
                }
                if !(0.0..1.0).contains(&c.pu_discard) {
                    return bad("pu_discard", "must be in [0, 1)");
                }
                if c.positive_capacity == 0 || c.negative_capacity == 0 {
                    return bad("positive_capacity", "capacities must be positive");
                }
                match c.init {
                    GoalInit::Normal { std: v } | GoalInit::ZeroNoise { sigma: v } if !pos(v) => {
                        bad("init", "scale must be positive")
                    }
                    _ => Ok(()),
                }
            }
            Self::Random(c) if !(c.low.is_finite() && c.high.is_finite() && c.low < c.high) => {
                bad("low", "needs finite low < high")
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
    /// `update`, `from_state`), so that `propose` does not copy tensors every call.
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
pub struct LearnedGoals {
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

impl LearnedGoals {
    fn new(
        config: &LearnedGoalConfig,
        obs_dim: usize,
        goal_spaces: Vec<GoalSpace>,
        rng: &mut Rng,
    ) -> Result<Self> {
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

    fn observe(&mut self, r: &Rollout, rng: &mut Rng) {
        let k = self.goal_spaces.len();
        let cfg = self.config.clone();
        for c in 0..k {
            let steps: Vec<usize> = (0..r.len()).filter(|&t| r.active[t] == c).collect();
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
                    .filter(|&&t| r.surprise.get(t, n))
                    .map(|&t| (t as f64, t.saturating_add(cfg.surprise_delay).min(r.len())))
                    .collect();
                for m in 0..r.chain.len().saturating_sub(1) {
                    if r.chain[m] == c
                        && r.chain[m + 1] == n
                        && r.solved_at[m + 1].is_some()
                        && let Some(ts) = r.solved_at[m]
                    {
                        let state = match cfg.switching_state {
                            SwitchingState::HandOver => ts + 1,
                            SwitchingState::FirstResponse => r
                                .segment(m + 1)
                                .find(|&t| r.surprise.get(t, n))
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

/// Per observation coordinate box `[lower_d, upper_d]` that subgoals are clamped to by
/// [`GoalProposal::propose_within`] (ours; Eq. S10 is unconstrained).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalBounds {
    lower: Vec<f32>,
    upper: Vec<f32>,
}

impl GoalBounds {
    /// Bounds for every observation coordinate (`±∞` leaves a coordinate free).
    ///
    /// # Errors
    /// [`Error::Config`] naming `goal_bounds` for different lengths, a NaN or `lower > upper`.
    pub fn new(lower: Vec<f32>, upper: Vec<f32>) -> Result<Self> {
        let me = Self { lower, upper };
        me.validate()?;
        Ok(me)
    }

    /// Checks the values (also for a deserialised one).
    ///
    /// # Errors
    /// As [`GoalBounds::new`].
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| {
            Err(Error::Config {
                field: "goal_bounds".into(),
                reason,
            })
        };
        if self.lower.len() != self.upper.len() {
            return bad(format!(
                "{} lower and {} upper bounds",
                self.lower.len(),
                self.upper.len()
            ));
        }
        let ordered = |d: usize| {
            matches!(
                self.lower[d].partial_cmp(&self.upper[d]),
                Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)
            )
        };
        if let Some(d) = (0..self.lower.len()).find(|&d| !ordered(d)) {
            return bad(format!("coordinate {d}: needs lower <= upper, no NaN"));
        }
        Ok(())
    }

    /// Number of observation coordinates covered.
    pub fn dim(&self) -> usize {
        self.lower.len()
    }

    /// Clamps `goal`, whose entry `j` is observation coordinate `indices[j]`.
    fn clamp(&self, goal: &mut [f32], indices: &[usize]) {
        for (g, &d) in goal.iter_mut().zip(indices) {
            if let (Some(&lo), Some(&hi)) = (self.lower.get(d), self.upper.get(d)) {
                *g = g.clamp(lo, hi);
            }
        }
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

/// The checkpoint state of a [`GoalProposal`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalProposalState {
    /// The settings.
    pub config: GoalProposalConfig,
    /// Observation width.
    pub obs_dim: usize,
    /// The tasks' goal spaces.
    pub goal_spaces: Vec<GoalSpace>,
    /// Per network `current * K + next` (`None` on the diagonal and for the fixed kinds).
    pub nets: Vec<Option<NetState>>,
}

/// The goal proposal component.
pub enum GoalProposal {
    /// Learned networks.
    Learned(LearnedGoals),
    /// The next task's current coordinates.
    Crafted {
        /// Observation width.
        obs_dim: usize,
        /// The tasks' goal spaces.
        goal_spaces: Vec<GoalSpace>,
    },
    /// Uniform random goals.
    Random {
        /// The box.
        config: RandomGoalConfig,
        /// Observation width.
        obs_dim: usize,
        /// The tasks' goal spaces.
        goal_spaces: Vec<GoalSpace>,
    },
}

impl GoalProposal {
    /// Builds the component for observations of `obs_dim` and the tasks' goal spaces.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or a goal space outside the observation.
    pub fn new(
        config: &GoalProposalConfig,
        obs_dim: usize,
        goal_spaces: Vec<GoalSpace>,
        rng: &mut Rng,
    ) -> Result<Self> {
        config.validate()?;
        if goal_spaces
            .iter()
            .any(|g| g.indices.iter().any(|&i| i >= obs_dim))
        {
            return Err(Error::Config {
                field: "goal_proposal.goal_spaces".into(),
                reason: format!("a coordinate lies outside the observation of {obs_dim}"),
            });
        }
        Ok(match config {
            GoalProposalConfig::Learned(c) => {
                Self::Learned(LearnedGoals::new(c, obs_dim, goal_spaces, rng)?)
            }
            GoalProposalConfig::Crafted(_) => Self::Crafted {
                obs_dim,
                goal_spaces,
            },
            GoalProposalConfig::Random(c) => Self::Random {
                config: c.clone(),
                obs_dim,
                goal_spaces,
            },
        })
    }

    fn spaces(&self) -> (&[GoalSpace], usize) {
        match self {
            Self::Learned(l) => (&l.goal_spaces, l.obs_dim),
            Self::Crafted {
                goal_spaces,
                obs_dim,
            }
            | Self::Random {
                goal_spaces,
                obs_dim,
                ..
            } => (goal_spaces, *obs_dim),
        }
    }

    fn check(&self, chain: &[usize], pos: usize, obs: &[f32]) -> Result<()> {
        let (gs, obs_dim) = self.spaces();
        if obs.len() != obs_dim {
            return Err(Error::Dimension {
                what: "goal_proposal: observation".into(),
                expected: obs_dim,
                got: obs.len(),
            });
        }
        if pos + 1 >= chain.len() || chain.iter().any(|&t| t >= gs.len()) {
            return Err(Error::Config {
                field: "goal_proposal.chain".into(),
                reason: format!(
                    "position {pos} of chain {chain:?} has no next task (the final task's goal \
                     comes from the environment)"
                ),
            });
        }
        Ok(())
    }

    /// The subgoal for chain position `pos` (the current task `chain[pos]`, whose successor
    /// `chain[pos + 1]` is to be enabled) in state `obs`, in the current task's goal space.
    /// **Not clipped**: Eq. S10 is unconstrained and a trained network can put it outside the
    /// arena; use [`GoalProposal::propose_within`] to clamp it.
    ///
    /// # Errors
    /// [`Error::Config`] if `pos` is the last chain position; [`Error::Dimension`] for a wrong
    /// observation or a crafted goal of another width; [`Error::NonFinite`] for a non-finite
    /// solution.
    pub fn propose(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        self.check(chain, pos, obs)?;
        let (c, n) = (chain[pos], chain[pos + 1]);
        match self {
            Self::Learned(l) => {
                let s = l.argmax(chain, pos, obs, Some(rng))?;
                Ok(l.goal_spaces[c].achieved(&s))
            }
            Self::Crafted { goal_spaces, .. } => {
                let (gc, gn) = (&goal_spaces[c], &goal_spaces[n]);
                if gc.dim() != gn.dim() {
                    return Err(Error::Dimension {
                        what: "goal_proposal: crafted goal (next task's coordinates)".into(),
                        expected: gc.dim(),
                        got: gn.dim(),
                    });
                }
                Ok(gn.achieved(obs))
            }
            Self::Random {
                config,
                goal_spaces,
                ..
            } => Ok((0..goal_spaces[c].dim())
                .map(|_| rng.uniform_range(config.low, config.high))
                .collect()),
        }
    }

    /// [`GoalProposal::propose`], then every goal coordinate clamped to `bounds` (ours; the
    /// paper and the original leave subgoals unclipped). Applies to every kind.
    ///
    /// # Errors
    /// As [`GoalProposal::propose`]; [`Error::Config`] from [`GoalBounds::validate`] and
    /// [`Error::Dimension`] if `bounds` does not cover the observation.
    pub fn propose_within(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        bounds: &GoalBounds,
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        self.check_bounds(bounds)?;
        let mut goal = self.propose(chain, pos, obs, rng)?;
        self.clamp_goal(&mut goal, chain[pos], bounds);
        Ok(goal)
    }

    /// Checks that `bounds` are valid and cover the observation.
    fn check_bounds(&self, bounds: &GoalBounds) -> Result<()> {
        bounds.validate()?;
        let obs_dim = self.spaces().1;
        if bounds.dim() != obs_dim {
            return Err(Error::Dimension {
                what: "goal_proposal: goal bounds (one per observation coordinate)".into(),
                expected: obs_dim,
                got: bounds.dim(),
            });
        }
        Ok(())
    }

    /// Clamps a goal of `task`'s goal space to `bounds` (checked by [`Self::check_bounds`]).
    fn clamp_goal(&self, goal: &mut [f32], task: usize, bounds: &GoalBounds) {
        bounds.clamp(goal, &self.spaces().0[task].indices);
    }

    /// The subgoal of [`GoalProposal::propose_within`] without exploration noise: Eq. S10's
    /// maximiser of the network's current weights (learned kind), the next task's coordinates
    /// (crafted kind); `None` for the random kind, whose goals are noise only. For diagnostics
    /// (how far G's proposals are from the ideal subgoal as positives accumulate, the
    /// poster's plot); draws nothing.
    ///
    /// # Errors
    /// As [`GoalProposal::propose_within`].
    pub fn propose_noiseless_within(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        bounds: &GoalBounds,
    ) -> Result<Option<Vec<f32>>> {
        self.check_bounds(bounds)?;
        let mut unused = Rng::seed_from_u64(0);
        let mut goal = match self {
            Self::Learned(l) => {
                self.check(chain, pos, obs)?;
                let s = l.argmax(chain, pos, obs, None)?;
                l.goal_spaces[chain[pos]].achieved(&s)
            }
            Self::Crafted { .. } => self.propose(chain, pos, obs, &mut unused)?,
            Self::Random { .. } => return Ok(None),
        };
        self.clamp_goal(&mut goal, chain[pos], bounds);
        Ok(Some(goal))
    }

    /// The whole maximiser `s*` of Eq. S10 (learned kind only; `None` otherwise), for
    /// inspection: which coordinates the network wants where.
    ///
    /// # Errors
    /// As [`GoalProposal::propose`].
    pub fn argmax_state(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        rng: &mut Rng,
    ) -> Result<Option<Vec<f32>>> {
        self.check(chain, pos, obs)?;
        match self {
            Self::Learned(l) => l.argmax(chain, pos, obs, Some(rng)).map(Some),
            _ => Ok(None),
        }
    }

    /// `G_{current→next}(s)` for one state without noise (learned kind only).
    ///
    /// # Errors
    /// [`Error::Tensor`] if candle fails.
    pub fn value(&self, current: usize, next: usize, obs: &[f32]) -> Result<Option<f32>> {
        let Self::Learned(l) = self else {
            return Ok(None);
        };
        let Some(net) = l.net(current, next) else {
            return Ok(None);
        };
        let terr = tensor_err(current, next);
        let s = nn::matrix(obs, 1, l.obs_dim, &l.dev).map_err(&terr)?;
        l.forward(net, &s, None)
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .map(|v| v.first().copied())
            .map_err(terr)
    }

    /// The coordinate pairs `(k, l)`, `k < l`, that Eq. S8 relates, in the order of
    /// [`Self::pair_weights`] (row-major over the related coordinates,
    /// [`LearnedGoalConfig::pairs`]). Empty for the fixed kinds.
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        match self {
            Self::Learned(l) => l.pairs.clone(),
            _ => Vec::new(),
        }
    }

    /// `min(|w¹_kl|, |w²_kl|)` of network `(current, next)` for every coordinate pair of
    /// [`Self::pairs`], the quantity drawn in the paper's Fig. 4a / S1: a pair matters to `G`
    /// only if both of its coordinates do. `None` for the fixed kinds and for
    /// `current == next`.
    pub fn pair_weights(&self, current: usize, next: usize) -> Option<Vec<f32>> {
        let Self::Learned(l) = self else {
            return None;
        };
        let net = l.net(current, next)?;
        Some(
            net.host[0]
                .iter()
                .zip(&net.host[1])
                .map(|(a, b)| a.abs().min(b.abs()))
                .collect(),
        )
    }

    /// Whether [`GoalProposal::observe`] should be given rollouts whose surprise came from a
    /// forward model with `model_updates` updates
    /// ([`LearnedGoalConfig::label_burn_in_updates`]; always true for the fixed kinds).
    pub fn ingests_after(&self, model_updates: u64) -> bool {
        match self {
            Self::Learned(l) => model_updates >= l.config.label_burn_in_updates,
            _ => true,
        }
    }

    /// Number of stored positives of `(current, next)` (0 for the fixed kinds).
    pub fn positives(&self, current: usize, next: usize) -> usize {
        match self {
            Self::Learned(l) => l.net(current, next).map_or(0, |n| n.positives.len()),
            _ => 0,
        }
    }

    /// Number of stored undetermined (negative) states of `(current, next)` (0 for the fixed
    /// kinds).
    pub fn negatives(&self, current: usize, next: usize) -> usize {
        match self {
            Self::Learned(l) => l.net(current, next).map_or(0, |n| n.negatives.len()),
            _ => 0,
        }
    }

    /// Ingests one rollout's training data (Eq. S9 and the rules of Suppl. E). `rng` picks
    /// the slot a negative replaces once its buffer is full
    /// ([`LearnedGoalConfig::negative_replacement`]); nothing is drawn before.
    ///
    /// # Errors
    /// What [`Rollout::validate`] reports, and [`Error::Dimension`] for another width.
    pub fn observe(&mut self, r: &Rollout, rng: &mut Rng) -> Result<()> {
        let (gs, obs_dim) = self.spaces();
        r.validate(gs.len())?;
        if r.obs_dim != obs_dim {
            return Err(Error::Dimension {
                what: "goal_proposal: rollout observation width".into(),
                expected: obs_dim,
                got: r.obs_dim,
            });
        }
        if let Self::Learned(l) = self {
            l.observe(r, rng);
        }
        Ok(())
    }

    /// Trains every network that has positives and negatives; returns the mean loss of every
    /// trained network. Network `(c, n)` draws from its own stream
    /// `Rng::derive(base, &[c, n])` (ours; the original trained all on one stream), so the
    /// networks can be trained in parallel later with results independent of the thread
    /// count; pass fresh seed material per call (e.g. `rng.next_u64()`).
    ///
    /// # Errors
    /// [`Error::NonFiniteLoss`] naming the network (`goal_proposal[c->n]`), [`Error::Optim`],
    /// [`Error::Tensor`].
    pub fn update(&mut self, base: u64) -> Result<Vec<NetworkLoss>> {
        let Self::Learned(l) = self else {
            return Ok(Vec::new());
        };
        let k = l.goal_spaces.len();
        let mut out = Vec::new();
        for c in 0..k {
            for n in (0..k).filter(|&n| n != c) {
                let mut rng = Rng::derive(base, &[c as u64, n as u64]);
                if let Some(loss) = l.train_net(c, n, &mut rng)? {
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

    /// The checkpoint state.
    ///
    /// # Errors
    /// [`Error::Tensor`] if parameters cannot be read.
    pub fn state(&self) -> Result<GoalProposalState> {
        let (gs, obs_dim) = self.spaces();
        let (config, nets) = match self {
            Self::Learned(l) => {
                let mut nets = Vec::new();
                for (i, net) in l.nets.iter().enumerate() {
                    nets.push(match net {
                        None => None,
                        Some(net) => {
                            let terr = tensor_err(i / gs.len(), i % gs.len());
                            let v = nn::export_vars(&[
                                net.w1.clone(),
                                net.w2.clone(),
                                net.w3.clone(),
                                net.beta.clone(),
                            ])
                            .map_err(terr)?;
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
                (GoalProposalConfig::Learned(l.config.clone()), nets)
            }
            Self::Crafted { .. } => (GoalProposalConfig::Crafted(CraftedGoalConfig {}), vec![]),
            Self::Random { config, .. } => (GoalProposalConfig::Random(config.clone()), vec![]),
        };
        Ok(GoalProposalState {
            config,
            obs_dim,
            goal_spaces: gs.to_vec(),
            nets,
        })
    }

    /// Rebuilds the component from a checkpoint state; it continues exactly where it was.
    ///
    /// # Errors
    /// [`Error::State`] naming the network if a saved network does not fit.
    pub fn from_state(state: GoalProposalState) -> Result<Self> {
        let mut me = Self::new(
            &state.config,
            state.obs_dim,
            state.goal_spaces,
            &mut Rng::seed_from_u64(0),
        )?;
        if let Self::Learned(l) = &mut me {
            if state.nets.len() != l.nets.len() {
                return Err(Error::State {
                    component: "goal_proposal".into(),
                    reason: format!(
                        "{} networks saved, {} expected",
                        state.nets.len(),
                        l.nets.len()
                    ),
                });
            }
            let k = l.goal_spaces.len();
            for (i, (net, saved)) in l.nets.iter_mut().zip(state.nets).enumerate() {
                let bad = |reason: String| Error::State {
                    component: component(i / k, i % k),
                    reason,
                };
                match (net.as_mut(), saved) {
                    (None, None) => {}
                    (Some(net), Some(s)) => {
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
                        s.positives
                            .validate(l.obs_dim, l.config.positive_capacity)
                            .map_err(|r| bad(format!("positives: {r}")))?;
                        s.negatives
                            .validate(l.obs_dim, l.config.negative_capacity)
                            .map_err(|r| bad(format!("negatives: {r}")))?;
                        net.positives = s.positives;
                        net.negatives = s.negatives;
                        net.needs_reset = s.needs_reset;
                        net.refresh_host().map_err(|e| bad(e.to_string()))?;
                    }
                    _ => {
                        return Err(bad(
                            "network present in only one of state and settings".into()
                        ));
                    }
                }
            }
        }
        Ok(me)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::Surprise;
    use crate::test_support::goal_spaces;

    const DELTA: f32 = 1.0;

    /// A state the tool-use arena produces (`docs/arena.md`): the agent anywhere in the
    /// interior (walls at ±10, radius 0.5), the four objects on the spawn ring of radius
    /// 3.5–8 at least 2 apart, small velocities, no possession flags.
    fn random_state(rng: &mut Rng) -> Vec<f32> {
        let mut s = vec![0.0f32; 16];
        s[0] = rng.uniform_range(-9.5, 9.5);
        s[1] = rng.uniform_range(-9.5, 9.5);
        let mut placed: Vec<(f32, f32)> = Vec::new();
        while placed.len() < 4 {
            let r = rng.uniform_range(3.5, 8.0);
            let phi = rng.uniform_range(0.0, std::f32::consts::TAU);
            let p = (r * phi.cos(), r * phi.sin());
            if placed
                .iter()
                .all(|q| ((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt() >= 2.0)
            {
                placed.push(p);
            }
        }
        for (i, p) in placed.iter().enumerate() {
            s[2 + 2 * i] = p.0;
            s[3 + 2 * i] = p.1;
        }
        s[10] = 0.3 * rng.normal();
        s[11] = 0.3 * rng.normal();
        s
    }

    fn near(rng: &mut Rng, x: f32, r: f32) -> f32 {
        x + rng.uniform_range(-r, r)
    }

    /// A point at the contact distance from a box's centre: the agent ball (radius 0.5)
    /// touching a square of half side 0.6 from a random side (1.1 face on, up to ≈ 1.2 near a
    /// corner), which is where the arena's agent is when it picks an object up.
    fn touching(rng: &mut Rng, x: f32, y: f32) -> (f32, f32) {
        let phi = rng.uniform_range(0.0, std::f32::consts::TAU);
        let d = rng.uniform_range(1.1, 1.2);
        (x + d * phi.cos(), y + d * phi.sin())
    }

    /// The stage of the synthetic problem.
    #[derive(Clone, Copy)]
    enum Stage {
        /// Locomotion; a contact with the tool (surprise in `tool`) ends the useful part.
        LocoTool,
        /// The agent carries the tool; a contact of the agent with the heavy object.
        ToolHeavy,
    }

    /// One rollout of 60 steps with static objects, in the arena's geometry. `LocoTool`:
    /// chain [0], the agent wanders, and at step 40 it touches the tool (contact distance
    /// 1.1–1.2 from the tool's centre, flag not yet set) and the tool is surprised; from then
    /// on the tool is held at the agent. `ToolHeavy`: chain [1, 2], the agent holds the tool
    /// (pulled onto the agent, so within a few cm of it, flag 1), and at step 40 agent and
    /// tool touch the heavy object and the heavy object is surprised; from then on it is held
    /// at the agent too.
    fn rollout(stage: Stage, rng: &mut Rng) -> Rollout {
        let steps = 60;
        let base = random_state(rng);
        let mut obs = Vec::new();
        for t in 0..=steps {
            let mut s = base.clone();
            s[0] = rng.uniform_range(-9.5, 9.5);
            s[1] = rng.uniform_range(-9.5, 9.5);
            s[10] = 0.3 * rng.normal();
            s[11] = 0.3 * rng.normal();
            if t == 40 {
                let (tx, ty) = match stage {
                    Stage::LocoTool => (s[2], s[3]),
                    Stage::ToolHeavy => (s[4], s[5]),
                };
                (s[0], s[1]) = touching(rng, tx, ty);
            }
            if let Stage::ToolHeavy = stage {
                s[2] = near(rng, s[0], 0.02);
                s[3] = near(rng, s[1], 0.02);
                s[12] = 1.0;
            }
            // After the touch the object is held at the agent (the arena pulls it in within 5
            // steps), flag set.
            if t > 40 {
                let (ix, flag) = match stage {
                    Stage::LocoTool => (2, 12),
                    Stage::ToolHeavy => (4, 13),
                };
                s[ix] = near(rng, s[0], 0.02);
                s[ix + 1] = near(rng, s[1], 0.02);
                s[flag] = 1.0;
            }
            obs.extend_from_slice(&s);
        }
        let (chain, task, other) = match stage {
            Stage::LocoTool => (vec![0], 0, 1),
            Stage::ToolHeavy => (vec![1, 2], 1, 2),
        };
        let mut surprise = Surprise::none(steps, 5);
        surprise.set(40, other, true);
        Rollout {
            obs_dim: 16,
            action_dim: 2,
            observations: obs,
            actions: vec![0.0; 2 * steps],
            active: vec![task; steps],
            solved_at: vec![None; chain.len()],
            chain,
            final_success: false,
            max_steps: steps,
            surprise,
        }
    }

    /// Fraction of fresh random states whose subgoal is within δ of the target; for
    /// `ToolHeavy` also the argmax's agent must be there.
    fn accuracy(g: &GoalProposal, stage: Stage, rng: &mut Rng) -> f64 {
        let mut ok = 0;
        for _ in 0..100 {
            let mut s = random_state(rng);
            let (chain, pos, target, check_agent) = match stage {
                Stage::LocoTool => (vec![0, 1], 0, [s[2], s[3]], false),
                Stage::ToolHeavy => {
                    s[2] = s[0];
                    s[3] = s[1];
                    s[12] = 1.0;
                    (vec![0, 1, 2], 1, [s[4], s[5]], true)
                }
            };
            let goal = g.propose(&chain, pos, &s, rng).unwrap();
            let d = |x: f32, y: f32| ((x - target[0]).powi(2) + (y - target[1]).powi(2)).sqrt();
            let mut good = d(goal[0], goal[1]) <= DELTA;
            if check_agent {
                let full = g.argmax_state(&chain, pos, &s, rng).unwrap().unwrap();
                good &= d(full[0], full[1]) <= DELTA;
            }
            ok += usize::from(good);
        }
        ok as f64 / 100.0
    }

    /// Feeds rollouts one by one (one positive each), trains after each, and returns the
    /// number of positives after which ≥ 95 % of fresh states got a subgoal within δ (and the
    /// accuracy then), or `None` within `max` positives.
    fn positives_needed(
        cfg: &LearnedGoalConfig,
        stage: Stage,
        seed: u64,
        max: usize,
    ) -> (Option<usize>, f64) {
        let mut rng = Rng::seed_from_u64(seed);
        let mut g = GoalProposal::new(
            &GoalProposalConfig::Learned(cfg.clone()),
            16,
            goal_spaces(),
            &mut rng,
        )
        .unwrap();
        let (c, n) = match stage {
            Stage::LocoTool => (0, 1),
            Stage::ToolHeavy => (1, 2),
        };
        let mut last = 0.0;
        for _ in 0..max {
            let r = rollout(stage, &mut rng);
            g.observe(&r, &mut rng).unwrap();
            g.update(rng.next_u64()).unwrap();
            last = accuracy(&g, stage, &mut rng);
            if last >= 0.95 {
                return (Some(g.positives(c, n)), last);
            }
        }
        (None, last)
    }

    #[test]
    fn loco_to_tool_subgoal_is_the_tool_after_few_positives() {
        let cfg = LearnedGoalConfig::default();
        let mut needed = Vec::new();
        for seed in 0..3 {
            let (n, acc) = positives_needed(&cfg, Stage::LocoTool, seed, 30);
            eprintln!("loco→tool default seed {seed}: positives needed {n:?} (accuracy {acc})");
            needed.push(n.expect("not learned within 30 positives"));
        }
        assert!(needed.iter().all(|&n| n <= 30), "{needed:?}");
    }

    #[test]
    fn tool_to_heavy_puts_agent_and_tool_at_the_heavy_object() {
        let cfg = LearnedGoalConfig::default();
        for seed in 0..2 {
            let (n, acc) = positives_needed(&cfg, Stage::ToolHeavy, seed, 30);
            eprintln!("tool→heavy default seed {seed}: positives needed {n:?} (accuracy {acc})");
            assert!(
                n.is_some_and(|n| n <= 30),
                "seed {seed}: {n:?}, accuracy {acc}"
            );
        }
    }

    /// The alternatives measured in `docs/components.md` also learn both relations.
    #[test]
    fn variants_learn_too() {
        let variants: Vec<(&str, LearnedGoalConfig)> = vec![
            (
                "normal init σ=0.01",
                LearnedGoalConfig {
                    init: GoalInit::Normal { std: 0.01 },
                    ..LearnedGoalConfig::default()
                },
            ),
            (
                "original (γ trainable, ½, lr 1e-4, 100 iters, reset < 20, no PU, first \
                 positive, whole rollout, original free coordinates, no L1/L2, touch-state and \
                 hand-over labels, all pairs)",
                LearnedGoalConfig {
                    pairs: PairCoordinates::All,
                    lr: 1e-4,
                    iterations: 100,
                    l1: 0.0,
                    l2: 0.0,
                    train_gamma: true,
                    half: true,
                    reset_below_positives: 20,
                    pu_discard: 0.0,
                    only_first_positive: true,
                    negatives: NegativeSource::WholeRollout,
                    free_coordinates: FreeCoordinates::Original,
                    surprise_delay: 0,
                    switching_state: SwitchingState::HandOver,
                    ..LearnedGoalConfig::default()
                },
            ),
        ];
        for (name, cfg) in variants {
            // The original's small steps and its reset below 20 positives need more than 30
            // (one update per positive here; the original also trained in cycles without
            // new positives).
            let max = if cfg.reset_below_positives > 0 {
                80
            } else {
                30
            };
            for (st, stage) in [
                ("loco→tool", Stage::LocoTool),
                ("tool→heavy", Stage::ToolHeavy),
            ] {
                let (n, acc) = positives_needed(&cfg, stage, 10, max);
                eprintln!("variant {name}: {st}: positives needed {n:?} (accuracy {acc})");
                assert!(n.is_some(), "{name} {st}: accuracy {acc}");
            }
        }
    }

    fn rule_rollout() -> Rollout {
        // Chain [0, 1] over 20 steps: task 0 solved in step 9, task 1 in step 19; task 1's
        // coordinates are surprised in step 5 (while task 0 is active) and in step 13 (in its
        // own segment: task 1's learner getting hold of its object).
        let steps = 20;
        let mut surprise = Surprise::none(steps, 5);
        surprise.set(5, 1, true);
        surprise.set(13, 1, true);
        let mut active = vec![0; 10];
        active.extend(vec![1; 10]);
        Rollout {
            obs_dim: 16,
            action_dim: 2,
            observations: (0..=steps)
                .flat_map(|t| {
                    let mut s = vec![0.0f32; 16];
                    s[0] = t as f32;
                    s
                })
                .collect(),
            actions: vec![0.0; 2 * steps],
            active,
            chain: vec![0, 1],
            solved_at: vec![Some(9), Some(19)],
            final_success: true,
            max_steps: 100,
            surprise,
        }
    }

    fn stored(g: &GoalProposal, c: usize, n: usize) -> (Vec<f32>, Vec<f32>) {
        let GoalProposal::Learned(l) = g else {
            unreachable!()
        };
        let net = l.net(c, n).unwrap();
        let col0 = |b: &RowBuffer| (0..b.len()).map(|i| b.row(i)[0]).collect();
        (col0(&net.positives), col0(&net.negatives))
    }

    #[test]
    fn training_data_follows_suppl_e() {
        let mut rng = Rng::seed_from_u64(0);
        let mk = |cfg: LearnedGoalConfig, rng: &mut Rng| {
            let mut g =
                GoalProposal::new(&GoalProposalConfig::Learned(cfg), 16, goal_spaces(), rng)
                    .unwrap();
            g.observe(&rule_rollout(), rng).unwrap();
            g
        };
        let paper = LearnedGoalConfig {
            surprise_delay: 0,
            switching_state: SwitchingState::HandOver,
            ..LearnedGoalConfig::default()
        };
        let g = mk(paper.clone(), &mut rng);
        // 0 → 1, paper: the surprise state s_5 and the switching state s_10 are positives; the
        // undetermined states after the first positive (s_6 … s_9) are discarded.
        let (pos, neg) = stored(&g, 0, 1);
        assert_eq!(pos, vec![5.0, 10.0]);
        assert_eq!(neg, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        // Default: the surprise labels the state 5 steps on (s_10), the switch the state 5
        // steps after task 1's first surprise in its own segment (s_18); same negatives.
        let g = mk(LearnedGoalConfig::default(), &mut rng);
        let (pos, neg) = stored(&g, 0, 1);
        assert_eq!(pos, vec![10.0, 18.0]);
        assert_eq!(neg, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        // 0 → 2: no positive, so every state of task 0 is undetermined.
        let (pos, neg) = stored(&g, 0, 2);
        assert!(pos.is_empty());
        assert_eq!(neg, (0..10).map(|t| t as f32).collect::<Vec<_>>());
        // 1 → 0: the states of task 1; 2 → 0: task 2 never ran.
        assert_eq!(stored(&g, 1, 0).1.len(), 10);
        assert_eq!(stored(&g, 2, 0).1.len(), 0);
        // The original's rules: first positive only, negatives from the whole rollout.
        let g = mk(
            LearnedGoalConfig {
                only_first_positive: true,
                negatives: NegativeSource::WholeRollout,
                ..paper
            },
            &mut rng,
        );
        let (pos, neg) = stored(&g, 0, 1);
        assert_eq!(pos, vec![5.0]);
        assert_eq!(neg.len(), 5);
        assert_eq!(stored(&g, 2, 0).1.len(), 20);
    }

    #[test]
    fn pairs_relate_the_goal_spaces_and_old_configs_keep_their_behaviour() {
        let mut rng = Rng::seed_from_u64(0);
        let g =
            GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
        // The 5 tasks' coordinates are the first 10 (positions); velocities and flags are in
        // no pair.
        let pairs = g.pairs();
        assert_eq!(pairs.len(), 45);
        assert!(pairs.iter().all(|&(k, l)| k < l && l < 10));
        assert_eq!(g.pair_weights(1, 2).unwrap().len(), 45);
        // The paper's S8: every pair of the 16 coordinates.
        let all = LearnedGoalConfig {
            pairs: PairCoordinates::All,
            ..LearnedGoalConfig::default()
        };
        let g = GoalProposal::new(
            &GoalProposalConfig::Learned(all),
            16,
            goal_spaces(),
            &mut rng,
        )
        .unwrap();
        assert_eq!(g.pairs().len(), 120);
        // A stored config without the fields (runs before they existed) loads with the
        // behaviour it was trained with, not the new defaults.
        let old: LearnedGoalConfig = serde_json::from_str(r#"{"lr": 0.001}"#).unwrap();
        assert_eq!(old.pairs, PairCoordinates::All);
        assert_eq!(old.surprise_delay, 0);
        assert_eq!(old.switching_state, SwitchingState::HandOver);
        let new = LearnedGoalConfig::default();
        assert_eq!(
            (new.pairs, new.surprise_delay, new.switching_state),
            (
                PairCoordinates::GoalSpaces,
                5,
                SwitchingState::FirstResponse
            )
        );
    }

    #[test]
    fn pu_rule_drops_the_most_positive_like_candidates() {
        // 10 candidates, keep 8 (20 % discarded): the two highest G go.
        let scores = [0.1, 0.9, 0.2, 0.0, 0.95, 0.3, 0.1, 0.05, 0.4, 0.2];
        let mut kept = least_positive(&scores, 8);
        kept.sort_unstable();
        assert_eq!(kept, vec![0, 2, 3, 5, 6, 7, 8, 9]);
    }

    #[test]
    fn reset_below_positives_reinitialises() {
        let mut rng = Rng::seed_from_u64(1);
        let cfg = LearnedGoalConfig {
            reset_below_positives: 20,
            init: GoalInit::Normal { std: 0.01 },
            ..LearnedGoalConfig::default()
        };
        let mut g = GoalProposal::new(
            &GoalProposalConfig::Learned(cfg),
            16,
            goal_spaces(),
            &mut rng,
        )
        .unwrap();
        let r = rollout(Stage::LocoTool, &mut rng);
        g.observe(&r, &mut rng).unwrap();
        let before = g.state().unwrap().nets[1].clone().unwrap();
        assert!(before.needs_reset);
        g.update(rng.next_u64()).unwrap();
        let after = g.state().unwrap().nets[1].clone().unwrap();
        assert!(!after.needs_reset);
        assert_eq!(after.positives, before.positives);
        // A fresh init plus one update's steps: the Adam step count restarted.
        let it = LearnedGoalConfig::default().iterations as u64;
        assert_eq!(after.adam.t, it);
        g.update(rng.next_u64()).unwrap();
        assert_eq!(g.state().unwrap().nets[1].as_ref().unwrap().adam.t, 2 * it);
    }

    #[test]
    fn state_round_trips_and_continues_identically() {
        let mut rng = Rng::seed_from_u64(2);
        let mut a =
            GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
        for _ in 0..3 {
            let r = rollout(Stage::LocoTool, &mut rng);
            a.observe(&r, &mut rng).unwrap();
            a.update(rng.next_u64()).unwrap();
        }
        let json = serde_json::to_string(&a.state().unwrap()).unwrap();
        let mut b = GoalProposal::from_state(serde_json::from_str(&json).unwrap()).unwrap();
        assert_eq!(a.state().unwrap(), b.state().unwrap());
        let r = rollout(Stage::LocoTool, &mut rng);
        let mut rb = Rng::from_state(&rng.state());
        a.observe(&r, &mut rng).unwrap();
        b.observe(&r, &mut rb).unwrap();
        assert_eq!(
            a.update(rng.next_u64()).unwrap(),
            b.update(rb.next_u64()).unwrap()
        );
        assert_eq!(a.state().unwrap(), b.state().unwrap());
        let s = random_state(&mut rng);
        let mut rb = Rng::from_state(&rng.state());
        assert_eq!(
            a.propose(&[0, 1], 0, &s, &mut rng).unwrap(),
            b.propose(&[0, 1], 0, &s, &mut rb).unwrap()
        );
    }

    #[test]
    fn nan_loss_is_an_error_naming_the_network() {
        let mut rng = Rng::seed_from_u64(3);
        let mut g =
            GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
        let r = rollout(Stage::LocoTool, &mut rng);
        g.observe(&r, &mut rng).unwrap();
        let before = g.state().unwrap();
        if let GoalProposal::Learned(l) = &mut g {
            l.nets[1].as_mut().unwrap().positives.data[0] = f32::NAN;
        }
        let err = g.update(rng.next_u64()).unwrap_err();
        assert!(matches!(err, Error::NonFiniteLoss { .. }), "{err}");
        assert!(err.to_string().contains("goal_proposal[0->1]"), "{err}");
        let after = g.state().unwrap();
        assert_eq!(
            after.nets[1].as_ref().unwrap().w1,
            before.nets[1].as_ref().unwrap().w1
        );
    }

    #[test]
    fn crafted_and_random_alternatives() {
        let mut rng = Rng::seed_from_u64(4);
        let cfg: GoalProposalConfig = serde_json::from_str(r#"{"kind":"crafted"}"#).unwrap();
        let g = GoalProposal::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
        let s = random_state(&mut rng);
        assert_eq!(
            g.propose(&[0, 1, 2], 0, &s, &mut rng).unwrap(),
            vec![s[2], s[3]]
        );
        assert_eq!(
            g.propose(&[0, 1, 2], 1, &s, &mut rng).unwrap(),
            vec![s[4], s[5]]
        );
        assert!(g.propose(&[0, 1, 2], 2, &s, &mut rng).is_err());
        let cfg: GoalProposalConfig =
            serde_json::from_str(r#"{"kind":"random","low":-2,"high":3}"#).unwrap();
        let g = GoalProposal::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
        for _ in 0..100 {
            let p = g.propose(&[0, 1], 0, &s, &mut rng).unwrap();
            assert!(p.iter().all(|x| (-2.0..3.0).contains(x)), "{p:?}");
        }
        assert!(serde_json::from_str::<GoalProposalConfig>(r#"{"kind":"crafted","a":1}"#).is_err());
        assert!(
            serde_json::from_str::<GoalProposalConfig>(r#"{"kind":"learned","gama":1}"#).is_err()
        );
        let l: GoalProposalConfig =
            serde_json::from_str(r#"{"kind":"learned","init":{"kind":"normal","std":0.1}}"#)
                .unwrap();
        assert!(matches!(
            l,
            GoalProposalConfig::Learned(LearnedGoalConfig {
                init: GoalInit::Normal { .. },
                ..
            })
        ));
    }

    #[test]
    fn untrained_zero_noise_network_proposes_finite_points() {
        let mut rng = Rng::seed_from_u64(5);
        let g =
            GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
        let s = random_state(&mut rng);
        let p = g.propose(&[0, 1], 0, &s, &mut rng).unwrap();
        assert!(p.iter().all(|x| x.is_finite()), "{p:?}");
        assert_eq!(g.value(0, 1, &s).unwrap(), Some(1.0));
    }

    /// A non-finite weight must be an error, not an endless SVD (nalgebra's `svd()` has no
    /// iteration limit); corrupt buffers are errors, not panics. The test terminates because
    /// the code rejects the input.
    #[test]
    fn corrupt_state_is_an_error_not_a_hang() {
        let mut rng = Rng::seed_from_u64(4);
        let mut g =
            GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
        let r = rollout(Stage::LocoTool, &mut rng);
        g.observe(&r, &mut rng).unwrap();
        g.update(rng.next_u64()).unwrap();
        let good = g.state().unwrap();
        GoalProposal::from_state(good.clone()).unwrap();
        let net = |s: &mut GoalProposalState| s.nets[1].as_mut().unwrap().clone();
        let mut corrupt = Vec::new();
        for v in [f32::NAN, f32::INFINITY] {
            let mut s = good.clone();
            s.nets[1].as_mut().unwrap().w1[0] = v;
            corrupt.push(s);
        }
        let mut s = good.clone();
        s.nets[1].as_mut().unwrap().beta = f32::NAN;
        corrupt.push(s);
        let mut s = good.clone();
        let mut n = net(&mut s);
        n.positives.width = 15;
        s.nets[1] = Some(n);
        corrupt.push(s);
        let mut s = good.clone();
        let mut n = net(&mut s);
        n.negatives.next = n.negatives.capacity;
        s.nets[1] = Some(n);
        corrupt.push(s);
        let mut s = good.clone();
        let mut n = net(&mut s);
        n.positives.data.push(0.0);
        s.nets[1] = Some(n);
        corrupt.push(s);
        let mut s = good.clone();
        let mut n = net(&mut s);
        n.negatives.capacity = 1;
        s.nets[1] = Some(n);
        corrupt.push(s);
        for s in corrupt {
            let err = GoalProposal::from_state(s).err();
            match err {
                Some(Error::State { component, .. }) => {
                    assert_eq!(component, "goal_proposal[0->1]")
                }
                other => panic!("corrupt state gave {other:?}"),
            }
        }
        // A network that diverged in memory: propose reports it instead of looping.
        if let GoalProposal::Learned(l) = &mut g {
            let net = l.nets[1].as_mut().unwrap();
            let bad = net.w1.as_tensor().affine(0.0, f64::NAN).unwrap();
            net.w1.set(&bad).unwrap();
            net.refresh_host().unwrap();
        }
        let err = g
            .propose(&[0, 1], 0, &random_state(&mut rng), &mut rng)
            .unwrap_err()
            .to_string();
        assert!(err.contains("goal_proposal[0->1]"), "{err}");
    }

    /// `propose` leaves a subgoal outside the arena when the network's offsets say so;
    /// `propose_within` clamps it, for every kind.
    #[test]
    fn goal_bounds_clamp_subgoals() {
        let mut rng = Rng::seed_from_u64(6);
        let (lo, hi) = (vec![-9.0f32; 16], vec![9.0f32; 16]);
        let bounds = GoalBounds::new(lo.clone(), hi.clone()).unwrap();
        // Learned: only the pair (agent.x, tool.x) with agent.x − 20 = 0, i.e. s*_agent.x = 20.
        let mut g =
            GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng).unwrap();
        if let GoalProposal::Learned(l) = &mut g {
            let p = l.pairs.iter().position(|&pr| pr == (0, 2)).unwrap();
            let net = l.nets[1].as_mut().unwrap();
            for (var, value) in [(&net.w1, 1.0f32), (&net.w3, -20.0)] {
                let mut v = vec![0.0f32; var.elem_count()];
                v[p] = value;
                var.set(&Tensor::from_vec(v, var.shape(), var.device()).unwrap())
                    .unwrap();
            }
            net.refresh_host().unwrap();
        }
        let s = random_state(&mut rng);
        let free = g
            .propose(&[0, 1], 0, &s, &mut Rng::seed_from_u64(1))
            .unwrap();
        assert!((free[0] - 20.0).abs() < 1e-3, "{free:?}");
        let held = g
            .propose_within(&[0, 1], 0, &s, &bounds, &mut Rng::seed_from_u64(1))
            .unwrap();
        assert_eq!(held[0], 9.0);
        assert_eq!(held[1], free[1].clamp(-9.0, 9.0));

        // Random kind: every coordinate inside a narrower box.
        let cfg = GoalProposalConfig::Random(RandomGoalConfig::default());
        let r = GoalProposal::new(&cfg, 16, goal_spaces(), &mut rng).unwrap();
        let narrow = GoalBounds::new(vec![-3.0; 16], vec![3.0; 16]).unwrap();
        let mut at_edge = 0;
        for _ in 0..50 {
            let goal = r.propose_within(&[0, 1], 0, &s, &narrow, &mut rng).unwrap();
            assert!(goal.iter().all(|v| (-3.0..=3.0).contains(v)), "{goal:?}");
            at_edge += goal.iter().filter(|v| v.abs() == 3.0).count();
        }
        assert!(at_edge > 0);

        // Crafted kind: the tool at x = 15 (outside) gives the agent the goal x = 15. The goal
        // lives in the current task's space (agent.x), so only that coordinate's bound applies.
        let mut s2 = s.clone();
        s2[2] = 15.0;
        let c = GoalProposal::new(
            &GoalProposalConfig::Crafted(CraftedGoalConfig {}),
            16,
            goal_spaces(),
            &mut rng,
        )
        .unwrap();
        let mut b = GoalBounds::new(vec![f32::NEG_INFINITY; 16], vec![f32::INFINITY; 16]).unwrap();
        let mut x = |b: &GoalBounds| c.propose_within(&[0, 1], 0, &s2, b, &mut rng).unwrap()[0];
        assert_eq!(x(&b), 15.0);
        b.upper[2] = 9.0;
        assert_eq!(x(&b), 15.0);
        b.upper[0] = 9.0;
        assert_eq!(x(&b), 9.0);

        assert!(GoalBounds::new(vec![1.0], vec![0.0]).is_err());
        assert!(GoalBounds::new(vec![f32::NAN], vec![0.0]).is_err());
        assert!(GoalBounds::new(vec![0.0; 2], vec![1.0; 3]).is_err());
        let short = GoalBounds::new(vec![0.0; 15], vec![1.0; 15]).unwrap();
        assert!(g.propose_within(&[0, 1], 0, &s, &short, &mut rng).is_err());
    }

    /// Once the negative buffer is full, random replacement keeps negatives of old rollouts
    /// (original `SimpleBuffer`); FIFO keeps only the latest.
    #[test]
    fn full_negative_buffer_replaces_at_random() {
        let survivors = |replacement: Replacement| {
            let cfg = LearnedGoalConfig {
                negative_capacity: 100,
                negative_replacement: replacement,
                ..LearnedGoalConfig::default()
            };
            let mut rng = Rng::seed_from_u64(9);
            let mut g = GoalProposal::new(
                &GoalProposalConfig::Learned(cfg),
                16,
                goal_spaces(),
                &mut rng,
            )
            .unwrap();
            let first = rollout(Stage::LocoTool, &mut rng);
            g.observe(&first, &mut rng).unwrap();
            for _ in 0..4 {
                let r = rollout(Stage::LocoTool, &mut rng);
                g.observe(&r, &mut rng).unwrap();
            }
            let GoalProposal::Learned(l) = &g else {
                unreachable!()
            };
            let neg = &l.net(0, 1).unwrap().negatives;
            assert_eq!(neg.len(), 100);
            neg.validate(16, 100).unwrap();
            let old = (0..first.len() + 1)
                .map(|t| first.obs(t))
                .collect::<Vec<_>>();
            (0..neg.len())
                .filter(|&i| old.contains(&neg.row(i)))
                .count()
        };
        let (random, fifo) = (survivors(Replacement::Random), survivors(Replacement::Fifo));
        eprintln!("negatives of the first of 5 rollouts kept: random {random}, fifo {fifo}");
        assert_eq!(fifo, 0);
        assert!(random >= 5, "random replacement kept {random}");
    }

    /// Each network trains on its own stream `Rng::derive(base, &[c, n])`: training
    /// `(1, 2)` alone gives exactly what the full `update` gave it, although `(0, 1)` was
    /// trained before it there (with one shared stream it would see other batches).
    #[test]
    fn each_network_trains_on_its_own_stream() {
        let build = || {
            let mut rng = Rng::seed_from_u64(7);
            let mut g =
                GoalProposal::new(&GoalProposalConfig::default(), 16, goal_spaces(), &mut rng)
                    .unwrap();
            for stage in [Stage::LocoTool, Stage::ToolHeavy] {
                let r = rollout(stage, &mut rng);
                g.observe(&r, &mut rng).unwrap();
            }
            g
        };
        let mut all = build();
        let trained = all.update(123).unwrap();
        let nets: Vec<(usize, usize)> = trained.iter().map(|l| (l.current, l.next)).collect();
        assert!(nets.contains(&(0, 1)) && nets.contains(&(1, 2)), "{nets:?}");
        let mut alone = build();
        if let GoalProposal::Learned(l) = &mut alone {
            l.train_net(1, 2, &mut Rng::derive(123, &[1, 2])).unwrap();
        }
        let w = |g: &GoalProposal| {
            let n = g.state().unwrap().nets[7].clone().unwrap();
            (n.w1, n.w2, n.w3)
        };
        assert_eq!(w(&all), w(&alone));
        // The host cache used by `propose` follows the trained weights.
        let GoalProposal::Learned(l) = &all else {
            unreachable!()
        };
        let net = l.net(1, 2).unwrap();
        assert_eq!(net.host[0], w(&all).0);
    }
}
