//! The settings of the relational goal-proposal networks, [`LearnedGoalConfig`], with their
//! defaults and checks, and the choices it names: the initialisation of Eq. S8's weights
//! ([`GoalInit`]), which coordinates Eq. S8 relates ([`PairCoordinates`]), which state a switch
//! labels in Eq. S9 ([`SwitchingState`]), where Suppl. E's undetermined states come from
//! ([`NegativeSource`]), what a full buffer replaces ([`Replacement`]) and which coordinates
//! the argmax of Eq. S10 may move ([`FreeCoordinates`]). Paper vs original per field.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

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
    ///
    /// [`GoalProposer::update`]: crate::goal_proposal::GoalProposer::update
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
    /// Which coordinates are related pairwise. Paper and original `all` (S8 sums over every
    /// pair of the observation); ours and default `goal_spaces` relates only the tasks'
    /// coordinates (the entities' positions: the "positional relations between entities" of
    /// Suppl. E). Why not the paper's: the held flags separate positives from negatives on
    /// their own (with [`Self::surprise_delay`] the positives hold the object, the negatives
    /// do not), the argmax may move them (they are free coordinates of S10), and once the
    /// flags fit, the positional weights get no gradient and the L1/L2 penalties shrink them.
    /// Measured in a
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
