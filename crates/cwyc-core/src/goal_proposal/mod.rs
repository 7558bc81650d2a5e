//! Goal proposal G (component \[6\] of Fig. 2; paper Suppl. A.5, A.6, E): the subgoal that
//! a chain's current task must reach so that the next task becomes solvable.
//!
//! Naming: the paper's `G_{i,j}` proposes the goal of task `j` (the *current* task) so that
//! task `i` (the *next* one) becomes solvable; the original code called it `G[j][i]`. Here a
//! proposal is addressed by `(current, next)` to avoid both conventions.
//!
//! The seam is the trait [`GoalProposer`]; its implementations live in their own files:
//! - [`RelationalGoals`] (`relational/`, kind `learned`): the relational networks of
//!   Eq. S8 trained from Eq. S9's labels with the rules of Suppl. E, and the analytic argmax of
//!   Eq. S10 (CWYC);
//! - [`CraftedGoals`] (`crafted.rs`): the next task's current coordinates (the upper
//!   baseline of Suppl. F);
//! - [`RandomGoals`] (`random.rs`): a uniform point in a box (the `random-goals` ablation).
//!
//! [`GoalProposalConfig`]'s `kind` picks the implementation in one place, [`build`]. The loop
//! talks to [`GoalProposal`], which holds a `Box<dyn GoalProposer>` and does what every
//! implementation needs: it checks chains and observations at the boundary (so an
//! implementation only sees valid input), and clamps subgoals to [`GoalBounds`]
//! ([`GoalProposal::propose_within`]; ours: Eq. S10 is unconstrained, and the original had
//! the same gap, `docs/original.md` §15 item 12). A program that wants its own G implements
//! the trait and wraps it with [`GoalProposal::from_impl`].
//!
//! Checkpoints hold what [`GoalProposer::state`] returns: learned values only, as bytes
//! (MessagePack by convention, [`encode_state`]), never the settings; resuming builds G from
//! the config again and hands it the state ([`GoalProposal::restore`]).

mod crafted;
mod random;
mod relational;
#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};

pub use crafted::{CraftedGoalConfig, CraftedGoals};
pub use random::{RandomGoalConfig, RandomGoals};
pub use relational::{
    FreeCoordinates, GoalInit, LearnedGoalConfig, LearnedGoalsState, NegativeSource, NetState,
    PairCoordinates, RelationalGoals, Replacement, RowBuffer, SwitchingState,
};

use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::Rollout;
use crate::task::GoalSpace;

/// Which goal proposal to use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum GoalProposalConfig {
    /// Learned relational networks (CWYC), [`RelationalGoals`].
    Learned(LearnedGoalConfig),
    /// The next task's current coordinates (upper baseline), [`CraftedGoals`].
    Crafted(CraftedGoalConfig),
    /// Uniform random points (ablation), [`RandomGoals`].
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
        match self {
            Self::Learned(c) => c.validate(),
            Self::Crafted(_) => Ok(()),
            Self::Random(c) => c.validate(),
        }
    }
}

/// The implementation `config` names, for observations of `obs_dim` and the tasks' goal
/// spaces, in its initial state (`rng` draws the networks' initial weights). The one place
/// where the `kind` is matched.
///
/// # Errors
/// [`Error::Config`] for invalid settings or a goal space outside the observation.
pub fn build(
    config: &GoalProposalConfig,
    obs_dim: usize,
    goal_spaces: Vec<GoalSpace>,
    rng: &mut Rng,
) -> Result<Box<dyn GoalProposer>> {
    Ok(match config {
        GoalProposalConfig::Learned(c) => {
            Box::new(RelationalGoals::new(c, obs_dim, goal_spaces, rng)?)
        }
        GoalProposalConfig::Crafted(_) => Box::new(CraftedGoals::new(obs_dim, goal_spaces)?),
        GoalProposalConfig::Random(c) => Box::new(RandomGoals::new(c, obs_dim, goal_spaces)?),
    })
}

/// The mean loss of one trained network `G(current → next)` in a [`GoalProposer::update`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NetworkLoss {
    /// Index of the current task.
    pub current: usize,
    /// Index of the next task.
    pub next: usize,
    /// Mean loss over the update's iterations.
    pub loss: f32,
}

/// A goal proposal G: subgoals for a chain's current task, learned (or not) from rollouts.
///
/// [`GoalProposal`] checks the input of the proposing methods before it calls them: `obs` has
/// [`GoalProposer::obs_dim`] values, `pos + 1 < chain.len()` (the final task's goal comes from
/// the environment) and every task index is below the number of goal spaces. It also checks
/// every rollout before [`GoalProposer::observe`].
pub trait GoalProposer: Send + Sync {
    /// The implementation's name, recorded in checkpoints so that a state is restored only
    /// into the implementation that wrote it (the built-in ones give their config `kind`; by
    /// default the type's path).
    fn name(&self) -> &str {
        std::any::type_name::<Self>()
    }

    /// Observation width.
    fn obs_dim(&self) -> usize;

    /// The tasks' goal spaces, in task order.
    fn goal_spaces(&self) -> &[GoalSpace];

    /// The subgoal for chain position `pos` (the current task `chain[pos]`, whose successor
    /// `chain[pos + 1]` is to be enabled) in state `obs`, in the current task's goal space,
    /// with the exploration noise drawn from `rng`. Not clipped.
    ///
    /// # Errors
    /// Whatever keeps the implementation from proposing (a diverged network, goal spaces of
    /// different widths).
    fn propose(&self, chain: &[usize], pos: usize, obs: &[f32], rng: &mut Rng) -> Result<Vec<f32>>;

    /// The same subgoal without exploration noise, for diagnostics (the distance to the ideal
    /// subgoal as positives accumulate, the poster's plot); `None` for a proposal that is
    /// noise only. Draws nothing.
    ///
    /// # Errors
    /// As [`GoalProposer::propose`].
    fn propose_noiseless(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
    ) -> Result<Option<Vec<f32>>>;

    /// The whole state behind the subgoal (Eq. S10's maximiser `s*`), for inspection: which
    /// coordinates G wants where. `None` for a proposal that has none.
    ///
    /// # Errors
    /// As [`GoalProposer::propose`].
    fn argmax_state(
        &self,
        _chain: &[usize],
        _pos: usize,
        _obs: &[f32],
        _rng: &mut Rng,
    ) -> Result<Option<Vec<f32>>> {
        Ok(None)
    }

    /// `G_{current→next}(s)` for one state without noise; `None` without such a function.
    ///
    /// # Errors
    /// [`Error::Tensor`] if candle fails.
    fn value(&self, _current: usize, _next: usize, _obs: &[f32]) -> Result<Option<f32>> {
        Ok(None)
    }

    /// The coordinate pairs `(k, l)`, `k < l`, that Eq. S8 relates, in the order of
    /// [`GoalProposer::pair_weights`]; empty without such pairs.
    fn pairs(&self) -> Vec<(usize, usize)> {
        Vec::new()
    }

    /// `min(|w¹_kl|, |w²_kl|)` of network `(current, next)` for every pair of
    /// [`GoalProposer::pairs`], the quantity drawn in the paper's Fig. 4a / S1: a pair matters
    /// only if both of its coordinates do. `None` without such weights.
    fn pair_weights(&self, _current: usize, _next: usize) -> Option<Vec<f32>> {
        None
    }

    /// Number of stored positive states of `(current, next)`.
    fn positives(&self, _current: usize, _next: usize) -> usize {
        0
    }

    /// Number of stored undetermined (negative) states of `(current, next)`.
    fn negatives(&self, _current: usize, _next: usize) -> usize {
        0
    }

    /// Whether [`GoalProposer::observe`] should be given rollouts whose surprise came from a
    /// forward model with `model_updates` updates.
    fn ingests_after(&self, _model_updates: u64) -> bool {
        true
    }

    /// Learns from one rollout; `rng` is the learning stream.
    ///
    /// # Errors
    /// What keeps the implementation from storing it.
    fn observe(&mut self, rollout: &Rollout, rng: &mut Rng) -> Result<()>;

    /// One training step per training cycle; returns the mean loss of every trained network.
    /// `base` is fresh seed material of the learning stream (derive streams from it, so that
    /// results do not depend on the order of work).
    ///
    /// # Errors
    /// [`Error::NonFiniteLoss`] naming the network, [`Error::Optim`], [`Error::Tensor`].
    fn update(&mut self, base: u64) -> Result<Vec<NetworkLoss>>;

    /// The learned values (never the settings), for a checkpoint; empty for a proposal that
    /// learns nothing.
    ///
    /// # Errors
    /// [`Error::Tensor`] if parameters cannot be read.
    fn state(&self) -> Result<Vec<u8>>;

    /// Puts back what [`GoalProposer::state`] returned, into a proposal built from the same
    /// settings; it then continues exactly where the saved one was.
    ///
    /// # Errors
    /// [`Error::State`] if the state does not fit the settings.
    fn restore(&mut self, state: &[u8]) -> Result<()>;
}

/// Encodes a learned state as MessagePack (named fields), the convention of
/// [`GoalProposer::state`].
///
/// # Errors
/// [`Error::State`] naming `goal_proposal` if it cannot be encoded.
pub fn encode_state<T: Serialize>(state: &T) -> Result<Vec<u8>> {
    rmp_serde::to_vec_named(state).map_err(|e| Error::State {
        component: "goal_proposal".into(),
        reason: format!("cannot encode: {e}"),
    })
}

/// Decodes what [`encode_state`] wrote, all of it (trailing bytes are an error).
///
/// # Errors
/// [`Error::State`] naming `goal_proposal` for bytes that are not such a state.
pub fn decode_state<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T> {
    let bad = |reason: String| Error::State {
        component: "goal_proposal".into(),
        reason,
    };
    let mut rest = bytes;
    let value = {
        let mut de = rmp_serde::Deserializer::new(&mut rest);
        T::deserialize(&mut de).map_err(|e| bad(format!("cannot decode: {e}")))?
    };
    if !rest.is_empty() {
        return Err(bad(format!("{} bytes after the state", rest.len())));
    }
    Ok(value)
}

/// [`GoalProposer::restore`] of a proposal that learns nothing: only the empty state fits.
fn restore_nothing(kind: &str, state: &[u8]) -> Result<()> {
    if state.is_empty() {
        Ok(())
    } else {
        Err(Error::State {
            component: "goal_proposal".into(),
            reason: format!(
                "the {kind} goal proposal learns nothing, the state holds {} bytes",
                state.len()
            ),
        })
    }
}

/// The checks every proposing method needs: `obs` has `obs_dim` values, `pos` has a next
/// task in `chain`, every task index is below `n_tasks`. [`GoalProposal`] runs them for any
/// implementation; the built-in ones run them too, so that calling them directly cannot
/// panic.
///
/// # Errors
/// [`Error::Dimension`] for a wrong observation, [`Error::Config`] for a bad position or task.
pub fn check_request(
    obs_dim: usize,
    n_tasks: usize,
    chain: &[usize],
    pos: usize,
    obs: &[f32],
) -> Result<()> {
    if obs.len() != obs_dim {
        return Err(Error::Dimension {
            what: "goal_proposal: observation".into(),
            expected: obs_dim,
            got: obs.len(),
        });
    }
    if pos + 1 >= chain.len() || chain.iter().any(|&t| t >= n_tasks) {
        return Err(Error::Config {
            field: "goal_proposal.chain".into(),
            reason: format!(
                "position {pos} of chain {chain:?} has no next task (the final task's goal \
                 comes from the environment) or names a task beyond the {n_tasks} tasks"
            ),
        });
    }
    Ok(())
}

/// The checks of a rollout to learn from (constant time; the rollout is consistent by
/// construction): `n_tasks` tasks and observation width `obs_dim`.
///
/// # Errors
/// [`Error::Dimension`] for another task count or width.
pub fn check_rollout(obs_dim: usize, n_tasks: usize, r: &Rollout) -> Result<()> {
    r.check_tasks("goal_proposal", n_tasks)?;
    r.check_obs_dim("goal_proposal", obs_dim)
}

/// Every goal space must lie inside the observation.
fn check_spaces(obs_dim: usize, goal_spaces: &[GoalSpace]) -> Result<()> {
    if goal_spaces
        .iter()
        .any(|g| g.indices.iter().any(|&i| i >= obs_dim))
    {
        return Err(Error::Config {
            field: "goal_proposal.goal_spaces".into(),
            reason: format!("a coordinate lies outside the observation of {obs_dim}"),
        });
    }
    Ok(())
}

/// The goal proposal component the loop uses: one [`GoalProposer`] behind the checks and the
/// clamping that every implementation shares.
pub struct GoalProposal {
    inner: Box<dyn GoalProposer>,
}

impl std::fmt::Debug for GoalProposal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GoalProposal")
            .field("obs_dim", &self.inner.obs_dim())
            .field("tasks", &self.inner.goal_spaces().len())
            .finish_non_exhaustive()
    }
}

impl GoalProposal {
    /// The proposal `config` names ([`build`]) for observations of `obs_dim` and the tasks'
    /// goal spaces.
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or a goal space outside the observation.
    pub fn new(
        config: &GoalProposalConfig,
        obs_dim: usize,
        goal_spaces: Vec<GoalSpace>,
        rng: &mut Rng,
    ) -> Result<Self> {
        Self::from_impl(build(config, obs_dim, goal_spaces, rng)?)
    }

    /// Your own implementation behind the same checks.
    ///
    /// # Errors
    /// [`Error::Config`] if one of its goal spaces lies outside its observation.
    pub fn from_impl(inner: Box<dyn GoalProposer>) -> Result<Self> {
        check_spaces(inner.obs_dim(), inner.goal_spaces())?;
        Ok(Self { inner })
    }

    /// The implementation.
    pub fn inner(&self) -> &dyn GoalProposer {
        self.inner.as_ref()
    }

    /// The implementation's name ([`GoalProposer::name`]).
    pub fn name(&self) -> &str {
        self.inner.name()
    }

    fn check(&self, chain: &[usize], pos: usize, obs: &[f32]) -> Result<()> {
        check_request(
            self.inner.obs_dim(),
            self.inner.goal_spaces().len(),
            chain,
            pos,
            obs,
        )
    }

    /// Checks that `bounds` (valid by construction) cover the observation.
    fn check_bounds(&self, bounds: &GoalBounds) -> Result<()> {
        let obs_dim = self.inner.obs_dim();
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
        bounds.clamp(goal, &self.inner.goal_spaces()[task].indices);
    }

    /// The subgoal for chain position `pos` (the current task `chain[pos]`, whose successor
    /// `chain[pos + 1]` is to be enabled) in state `obs`, in the current task's goal space
    /// ([`GoalProposer::propose`]). **Not clipped**: Eq. S10 is unconstrained and a trained
    /// network can put it outside the arena; use [`GoalProposal::propose_within`] to clamp it.
    ///
    /// # Errors
    /// [`Error::Config`] if `pos` is the last chain position or a task index is out of range;
    /// [`Error::Dimension`] for a wrong observation; the implementation's errors (for the
    /// learned kind [`Error::NonFinite`] for a non-finite solution, for the crafted kind
    /// [`Error::Dimension`] for goal spaces of different widths).
    pub fn propose(
        &self,
        chain: &[usize],
        pos: usize,
        obs: &[f32],
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        self.check(chain, pos, obs)?;
        self.inner.propose(chain, pos, obs, rng)
    }

    /// [`GoalProposal::propose`], then every goal coordinate clamped to `bounds` (ours; the
    /// paper and the original leave subgoals unclipped). Applies to every kind.
    ///
    /// # Errors
    /// As [`GoalProposal::propose`]; [`Error::Dimension`] if `bounds` does not cover the
    /// observation.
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

    /// The subgoal of [`GoalProposal::propose_within`] without exploration noise
    /// ([`GoalProposer::propose_noiseless`]): Eq. S10's maximiser of the network's current
    /// weights (learned kind), the next task's coordinates (crafted kind); `None` for the
    /// random kind, whose goals are noise only. Draws nothing.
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
        self.check(chain, pos, obs)?;
        let Some(mut goal) = self.inner.propose_noiseless(chain, pos, obs)? else {
            return Ok(None);
        };
        self.clamp_goal(&mut goal, chain[pos], bounds);
        Ok(Some(goal))
    }

    /// The whole maximiser `s*` of Eq. S10 ([`GoalProposer::argmax_state`]; `None` for the
    /// fixed kinds), for inspection.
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
        self.inner.argmax_state(chain, pos, obs, rng)
    }

    /// `G_{current→next}(s)` for one state without noise ([`GoalProposer::value`]; `None` for
    /// the fixed kinds and for `current == next`).
    ///
    /// # Errors
    /// [`Error::Dimension`] for a wrong observation, [`Error::Config`] for a task index out of
    /// range, [`Error::Tensor`] if candle fails.
    pub fn value(&self, current: usize, next: usize, obs: &[f32]) -> Result<Option<f32>> {
        self.check(&[current, next], 0, obs)?;
        self.inner.value(current, next, obs)
    }

    /// The coordinate pairs that Eq. S8 relates ([`GoalProposer::pairs`]; empty for the fixed
    /// kinds).
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        self.inner.pairs()
    }

    /// [`GoalProposer::pair_weights`] (the quantity of Fig. 4a / S1); `None` for the fixed
    /// kinds and for `current == next`.
    pub fn pair_weights(&self, current: usize, next: usize) -> Option<Vec<f32>> {
        self.inner.pair_weights(current, next)
    }

    /// Whether [`GoalProposal::observe`] should be given rollouts whose surprise came from a
    /// forward model with `model_updates` updates
    /// ([`LearnedGoalConfig::label_burn_in_updates`]; always true for the fixed kinds).
    pub fn ingests_after(&self, model_updates: u64) -> bool {
        self.inner.ingests_after(model_updates)
    }

    /// Number of stored positives of `(current, next)` (0 for the fixed kinds).
    pub fn positives(&self, current: usize, next: usize) -> usize {
        self.inner.positives(current, next)
    }

    /// Number of stored undetermined (negative) states of `(current, next)` (0 for the fixed
    /// kinds).
    pub fn negatives(&self, current: usize, next: usize) -> usize {
        self.inner.negatives(current, next)
    }

    /// Ingests one rollout's training data (for the learned kind Eq. S9 and the rules of
    /// Suppl. E). `rng` picks the slot a negative replaces once its buffer is full
    /// ([`LearnedGoalConfig::negative_replacement`]); nothing is drawn before.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a rollout of another task count or width ([`check_rollout`]).
    pub fn observe(&mut self, r: &Rollout, rng: &mut Rng) -> Result<()> {
        check_rollout(self.inner.obs_dim(), self.inner.goal_spaces().len(), r)?;
        self.inner.observe(r, rng)
    }

    /// Trains ([`GoalProposer::update`]; for the learned kind every network that has
    /// positives and negatives, network `(c, n)` on its own stream
    /// `Rng::derive(base, &[c, n])`); returns the mean loss of every trained network. Pass
    /// fresh seed material per call (e.g. `rng.next_u64()`).
    ///
    /// # Errors
    /// [`Error::NonFiniteLoss`] naming the network (`goal_proposal[c->n]`), [`Error::Optim`],
    /// [`Error::Tensor`].
    pub fn update(&mut self, base: u64) -> Result<Vec<NetworkLoss>> {
        self.inner.update(base)
    }

    /// The checkpoint state: the learned values only ([`GoalProposer::state`]).
    ///
    /// # Errors
    /// [`Error::Tensor`] if parameters cannot be read.
    pub fn state(&self) -> Result<Vec<u8>> {
        self.inner.state()
    }

    /// Puts back a checkpoint state into a proposal built from the same config; it continues
    /// exactly where it was.
    ///
    /// # Errors
    /// [`Error::State`] naming the network if the state does not fit the settings.
    pub fn restore(&mut self, state: &[u8]) -> Result<()> {
        self.inner.restore(state)
    }
}

/// Per observation coordinate box `[lower_d, upper_d]` that subgoals are clamped to by
/// [`GoalProposal::propose_within`] (ours; Eq. S10 is unconstrained). Valid by construction:
/// [`GoalBounds::new`] and deserialisation both check the values, so proposing checks only
/// that the bounds cover the observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, try_from = "RawBounds")]
pub struct GoalBounds {
    lower: Vec<f32>,
    upper: Vec<f32>,
}

/// [`GoalBounds`] as stored, before its check.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBounds {
    lower: Vec<f32>,
    upper: Vec<f32>,
}

impl TryFrom<RawBounds> for GoalBounds {
    type Error = Error;

    fn try_from(raw: RawBounds) -> Result<Self> {
        Self::new(raw.lower, raw.upper)
    }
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

    /// The check of [`GoalBounds::new`] (and of deserialisation).
    fn validate(&self) -> Result<()> {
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

    /// The box `[lower, upper]` of observation coordinate `d` (`None` past the end).
    pub fn range(&self, d: usize) -> Option<[f32; 2]> {
        Some([*self.lower.get(d)?, *self.upper.get(d)?])
    }

    /// Clamps `goal`, whose entry `j` is observation coordinate `indices[j]`.
    pub(crate) fn clamp(&self, goal: &mut [f32], indices: &[usize]) {
        for (g, &d) in goal.iter_mut().zip(indices) {
            if let (Some(&lo), Some(&hi)) = (self.lower.get(d), self.upper.get(d)) {
                *g = g.clamp(lo, hi);
            }
        }
    }
}
