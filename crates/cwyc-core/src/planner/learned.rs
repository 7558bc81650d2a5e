//! The learned task planner B of Suppl. A.4 (components \[4\] and \[5\] of Fig. 2): which task
//! to do before which, as a probabilistic task graph learned from the rollouts.
//!
//! - Eq. S7: `Q^B(i, j) = (T_T − ⟨T_{i,j}⟩) / T_T + β^B ⟨max_t surprise_i(t)⟩`, where `T_{i,j}`
//!   is the time to solve task `i` when task `j` (or the start `S`) came directly before, `T_T`
//!   if `i` was not solved, and `⟨·⟩` is a running average over the last `window` samples.
//! - Eq. S6: `B(i, ·) = normalize(Q^B(i, ·))` over the predecessors `j ∈ {S, 1…K} \ {i}`.
//! - The chain κ is built backwards from the final task by ε-greedy draws from `B(cur, ·)`
//!   until `S` is drawn.
//!
//! Choices (paper vs original, `docs/original.md` §10):
//! - `T_{i,j}`: paper, the time task `i` was active ([`TimeMeasure::Segment`]); the original
//!   stored the absolute finish step since the rollout start ([`TimeMeasure::Absolute`]),
//!   which is our default. **Why the original's:** with segment times a detour is as good as
//!   the direct edge whenever its last segment is as short. Measured in a `cwyc` run (seed 0,
//!   with the stale-edge retest below, `docs/results.md`): the 50 % object settled on
//!   `locomotion → tool → heavy → 50 % object` (B(50 % | heavy) 0.76 at 3·10⁶ steps), which
//!   spends most of the episode before its last segment starts; absolute times charge a chain
//!   for every step before it, and the direct edge won (B(50 % | locomotion) 0.92 at 5·10⁶).
//! - The start `S` is an explicit column (paper). It learns from every chain's first task; the
//!   original only learned it from single-task chains.
//! - `⟨max_t surprise_i(t)⟩` for the edge `j → i` averages, over rollouts in which `j` was
//!   active, whether `i`'s goal space was surprised while `j` was active (as the original:
//!   recorded for every pair, not only chain edges, so that bumping into the tool during
//!   locomotion makes `loco → tool` attractive before any success). The `S` column, which has
//!   no steps of its own, gets the surprise of task `i`'s own goal space during `i`'s segment
//!   when `i` started the chain (as the original's diagonal entry, recorded while `i` was
//!   active): a task whose own coordinates are surprised when attempted from the start (the
//!   agent bumping into things while moving) is attractive as a first task before it is ever
//!   solved. β^B: paper 0.1 (default), original 0.001.
//! - Which segments of `j` count ([`SurpriseCredit`]): the original credited `j → i` with
//!   `i`'s surprise from every segment of `j`. A predecessor that never reaches its goal runs
//!   until the time limit, so its long segments collect the most surprise (the agent bumps
//!   into the tool somewhere on the way), while the edge can never be tested: `i` never starts
//!   after it, no time sample ever lowers its value below the surprise term, and B locked onto
//!   such edges (measured in a `cwyc` run at 2·10⁶ steps: the chains for the tool were
//!   `locomotion → heavy → tool` in 36 of 86 rollouts and `heavy → tool` in 16, with the heavy
//!   object never solved). By default (`handed_over`, ours) a segment of `j` credits the edge
//!   only if `j` handed over, i.e. when `i` then starts where its coordinates were surprised
//!   (the paper's example: the agent bumps into the tool while moving and arrives there); a
//!   segment that failed counts as a sample of 0.
//! - The edges after a chain's first unsolved task (`AfterFailure`): the original recorded
//!   nothing for them, so an edge `j → i` whose predecessor stops handing over keeps the times
//!   it had and is never corrected. Measured in a `cwyc` run (seed 0, `pu_discard = 0`): one
//!   lucky rollout at 1.05·10⁶ steps (the random object "reached" its subgoal by drifting, then
//!   locomotion in 143 steps) gave `random → locomotion` a Q of 0.91 against 0.4–0.6 for
//!   `S → locomotion`; the random object never handed over again, and B kept 0.55–0.67 on that
//!   edge for the next 1.2·10⁶ steps, with locomotion falling from 0.40 to 0.02. By default
//!   (`time_limit`) every later edge records `T_T`, Eq. S7's "`T_T` if `i` was not solved" read
//!   literally: a chain whose predecessor fails did not solve `i`.
//! - No data yet: `⟨T⟩ = T_T` and no surprise, so `Q = 0` and `B` is uniform (the paper's
//!   "initially uniform"). Greedy ties are broken uniformly at random (paper-neutral default)
//!   or toward the lowest task index, which in the original made every early chain start with
//!   locomotion ([`TieBreak::LowestIndex`]).
//! - ε-greedy exploration. ε is not given in the paper; the original's 0.1 is the default. The
//!   ε branch draws (default, ours, [`Exploration::UntriedThenProportional`]) uniformly among the
//!   allowed predecessors whose edge has fewer than `explore_tries` recorded outcomes, and
//!   proportionally to `B` once every allowed edge has them; or uniformly always (the paper's
//!   plain ε-greedy, [`Exploration::Uniform`]); or proportionally to `B` always (original).
//!   **Why not uniform:** its cost never vanishes. Each link of a chain leaves the learned edge
//!   with probability ε·(n − 1)/n for n allowed predecessors (8 % for locomotion), and a chain
//!   through an unlearned edge almost never succeeds, so a task's training success rate is
//!   capped at ≈ 0.92 per link: 0.92 for locomotion, 0.85 for the tool, 0.79 for the heavy
//!   object, overall ≤ 0.60 of the arena's 0.70. In a `cwyc` run (seed 1, `held_mass_fraction`
//!   0.01, 3.5–5·10⁶ steps) the greedy chains succeeded in 0.95 / 0.93 / 0.90 (locomotion /
//!   tool / heavy) and the others in 0–2 % of their attempts, and overall stayed at 0.57–0.61.
//!   The proportional branch leaves the learned edge with probability ε·(1 − B), which falls
//!   as B sharpens. **Why not proportional alone:** an edge whose Q is exactly 0 is never drawn
//!   once a sibling has Q > 0 (the original missed a true edge in 4 of 5 seeds of the synthetic
//!   test below, and plain proportional with our other defaults in 1 of 5). Trying every edge
//!   `explore_tries` times first gives each one its evidence.
//! - Stale edges (`retest_after`, ours, default 100): an edge's outcomes are never replaced
//!   unless it is drawn, and after the untried phase the ε branch draws an edge with `Q = 0`
//!   never. An edge tried only while the task after it could not yet use the hand-over keeps
//!   those failures for good. Measured in a `cwyc` run (seed 1, G label burn-in 10,
//!   `docs/results.md`): loco → tool had its 10 failures early, B then moved to a detour
//!   through the 50 % object (tool ← 50 % object 0.98 from 2.5·10⁶ steps), which works in
//!   half of the episodes, and loco → tool was not drawn again; the tool stayed at 0.46. With
//!   `retest_after = n > 0` an edge whose last outcome is `n` or more recorded attempts of its
//!   task old counts as untried again, so the ε branch retests it. A retest that fails
//!   multiplies the age at which the edge counts as stale again by `retest_growth` (default
//!   2; 1 = every `n` attempts, as first built, binary `434246c`); a success resets it. Measured with growth 1
//!   (four `cwyc` runs, `docs/results.md`): every task's edges from every other task were
//!   retested for good, 5–9 % of all late attempts went to such chains, and they succeeded in
//!   0–4 % of them, which cost about 0.05 of every task's success rate. With growth 2,
//!   absolute times and G's label burn-in (the defaults) three `cwyc` seeds reached overall
//!   ≥ 0.65 by 3.2–3.4·10⁶ steps and spent 0.4–4.6 % of their late attempts off the greedy
//!   chains. `retest_after = 0` switches the rule off (paper and original).
//! - Termination (paper silent): at most `max_chain_len` tasks (original 10), and no task twice
//!   in a chain (default; the original only forbade a repeated transition,
//!   [`Repeats::ForbidTransitions`]).
//!

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::{TaskPlanner, bad_state, candidates, col};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::rollout_record::Rollout;

/// What `T_{i,j}` measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeMeasure {
    /// Steps during which task `i` was active (paper).
    Segment,
    /// The step at which `i` finished, counted from the rollout start (original).
    Absolute,
}

/// How greedy ties are broken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TieBreak {
    /// Uniformly among the maximisers (default).
    Random,
    /// The lowest task index, with `S` at the current task's own index (original).
    LowestIndex,
}

/// How the ε branch draws a predecessor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Exploration {
    /// Uniformly among the allowed predecessors (paper's plain ε-greedy).
    Uniform,
    /// Proportionally to `B` (original).
    Proportional,
    /// Uniformly among the allowed predecessors whose edge has fewer than
    /// `explore_tries` recorded outcomes; proportionally to `B` once all have them (ours,
    /// default; module doc: why).
    UntriedThenProportional,
}

/// Which segments of a predecessor `j` credit the edge `j → i` with `i`'s surprise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SurpriseCredit {
    /// Every segment of `j`, handed over or not (original).
    AnySegment,
    /// Only segments in which `j` handed over (reached its goal), so that `i` really starts
    /// where the surprise happened (ours, default; module docs).
    HandedOver,
}

/// What the edges after a chain's first unsolved task record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AfterFailure {
    /// `T_T`: task `i` was not solved (Eq. S7 read literally, default; module docs).
    TimeLimit,
    /// Nothing (original).
    Skip,
}

/// What a chain may not repeat.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Repeats {
    /// No task occurs twice (default).
    ForbidTasks,
    /// No transition `j → i` occurs twice (original).
    ForbidTransitions,
}

/// Settings of the learned planner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnedPlannerConfig {
    /// β^B of Eq. S7. Paper 0.1 (Suppl. D); original 0.001.
    pub surprise_weight: f64,
    /// Running-average window of `T_{i,j}` and of the surprise. Paper and original: 100.
    pub window: usize,
    /// ε of the ε-greedy chain construction. Paper: not given; original 0.1.
    pub epsilon: f64,
    /// The ε branch. Paper (implied): `uniform`; original `proportional`; ours
    /// `untried_then_proportional` (module doc: why).
    pub exploration: Exploration,
    /// With `untried_then_proportional`: the recorded outcomes an edge needs before the ε
    /// branch draws it only in proportion to `B`. Ours (paper and original: no such phase).
    pub explore_tries: usize,
    /// With `untried_then_proportional`: an edge whose last recorded outcome is at least this
    /// many recorded attempts of its task old counts as untried again (module doc: stale
    /// edges). Default 100 (ours); 0: never (paper and original: no such rule).
    pub retest_after: u64,
    /// With `retest_after > 0`: after each retest of a stale edge that fails, the age at which
    /// it counts as stale again is multiplied by this (≥ 1; ours). A success resets it to
    /// `retest_after`.
    pub retest_growth: f64,
    /// Greedy ties. Paper: silent, we use `random`; original `lowest_index`.
    pub tie_break: TieBreak,
    /// What `T_{i,j}` measures. Paper `segment`; original and default `absolute` (module doc:
    /// why).
    pub time: TimeMeasure,
    /// Longest chain, final task included. Paper: silent; original 10.
    pub max_chain_len: usize,
    /// What a chain may not repeat. Paper: silent; ours `forbid_tasks`; original
    /// `forbid_transitions`.
    pub repeats: Repeats,
    /// Which segments of `j` credit `j → i` with `i`'s surprise. Paper: silent; original
    /// `any_segment`; ours `handed_over`.
    pub surprise_credit: SurpriseCredit,
    /// What the edges after the first unsolved task of a chain record. Paper: `T_T` "if `i`
    /// was not solved", default `time_limit`; original `skip`.
    pub after_failure: AfterFailure,
}

impl Default for LearnedPlannerConfig {
    fn default() -> Self {
        Self {
            surprise_weight: 0.1,
            window: 100,
            epsilon: 0.1,
            exploration: Exploration::UntriedThenProportional,
            explore_tries: 10,
            retest_after: 100,
            retest_growth: 2.0,
            tie_break: TieBreak::Random,
            time: TimeMeasure::Absolute,
            max_chain_len: 10,
            repeats: Repeats::ForbidTasks,
            surprise_credit: SurpriseCredit::HandedOver,
            after_failure: AfterFailure::TimeLimit,
        }
    }
}

impl LearnedPlannerConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Config {
                field: format!("planner.{field}"),
                reason: reason.into(),
            })
        };
        if !(self.surprise_weight.is_finite() && self.surprise_weight >= 0.0) {
            return bad("surprise_weight", "must be a non-negative number");
        }
        if self.window == 0 {
            return bad("window", "must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            return bad("epsilon", "must be in [0, 1]");
        }
        if self.explore_tries > self.window {
            // An edge never records more than `window` outcomes.
            return bad("explore_tries", "must be at most window");
        }
        if self.max_chain_len == 0 {
            return bad("max_chain_len", "must be at least 1");
        }
        if !(self.retest_growth.is_finite() && self.retest_growth >= 1.0) {
            return bad("retest_growth", "must be a number ≥ 1");
        }
        Ok(())
    }
}

/// The learned statistics of the planner, its checkpoint state: per cell of the
/// `K × (K + 1)` table (row = task, column 0 = `S`), the last `window` times and surprise
/// flags.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LearnedState {
    times: Vec<VecDeque<f64>>,
    surprise: Vec<VecDeque<bool>>,
    /// Per task: recorded attempts (rollouts that recorded a time in its row).
    attempts: Vec<u64>,
    /// Per cell: the task's `attempts` when the cell last recorded a time.
    last_recorded: Vec<u64>,
    /// Per cell: failed retests since the edge last succeeded.
    retests: Vec<u32>,
}

/// The learned planner: running statistics of Eq. S7 over the `K × (K + 1)` table (column 0
/// is `S`).
#[derive(Clone, Debug, PartialEq)]
pub struct LearnedPlanner {
    config: LearnedPlannerConfig,
    n_tasks: usize,
    max_steps: usize,
    times: Vec<VecDeque<f64>>,
    surprise: Vec<VecDeque<bool>>,
    attempts: Vec<u64>,
    last_recorded: Vec<u64>,
    retests: Vec<u32>,
}

impl LearnedPlanner {
    /// A planner over `n_tasks` tasks with rollouts of at most `max_steps` steps (`T_T`), no
    /// data yet (B uniform).
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings, `n_tasks == 0` or `max_steps == 0`.
    pub fn new(config: &LearnedPlannerConfig, n_tasks: usize, max_steps: usize) -> Result<Self> {
        config.validate()?;
        if n_tasks == 0 || max_steps == 0 {
            return Err(Error::Config {
                field: "planner".into(),
                reason: "needs at least one task and T_T ≥ 1".into(),
            });
        }
        let cells = n_tasks * (n_tasks + 1);
        Ok(Self {
            config: config.clone(),
            n_tasks,
            max_steps,
            times: vec![VecDeque::new(); cells],
            surprise: vec![VecDeque::new(); cells],
            attempts: vec![0; n_tasks],
            last_recorded: vec![0; cells],
            retests: vec![0; cells],
        })
    }

    /// Its settings.
    pub fn config(&self) -> &LearnedPlannerConfig {
        &self.config
    }

    fn cell(&self, task: usize, pred: Option<usize>) -> usize {
        task * (self.n_tasks + 1) + col(pred)
    }

    /// Whether the ε branch should (re)try the edge `pred → task`: fewer than `explore_tries`
    /// outcomes, or (with `retest_after > 0`) its last outcome `retest_after` or more recorded
    /// attempts of `task` old.
    fn untried(&self, task: usize, pred: Option<usize>) -> bool {
        let c = self.cell(task, pred);
        self.times[c].len() < self.config.explore_tries || self.stale(task, c)
    }

    /// Whether cell `c` of `task` is stale: with `retest_after = n > 0`, its last outcome at
    /// least `n · retest_growth^(failed retests)` recorded attempts of `task` old.
    fn stale(&self, task: usize, c: usize) -> bool {
        let n = self.config.retest_after;
        if n == 0 {
            return false;
        }
        let age = self.attempts[task] - self.last_recorded[c];
        let growth = self.config.retest_growth;
        if growth == 1.0 {
            return age >= n;
        }
        age as f64 >= n as f64 * growth.powi(self.retests[c].min(64) as i32)
    }

    fn push<T>(window: usize, q: &mut VecDeque<T>, v: T) {
        if q.len() == window {
            q.pop_front();
        }
        q.push_back(v);
    }

    /// `Q^B(task, pred)` of Eq. S7 (`pred = None` is the start `S`).
    pub fn q(&self, task: usize, pred: Option<usize>) -> f64 {
        let c = self.cell(task, pred);
        let t_max = self.max_steps as f64;
        let times = &self.times[c];
        let mean_t = if times.is_empty() {
            t_max
        } else {
            times.iter().sum::<f64>() / times.len() as f64
        };
        let s = &self.surprise[c];
        let mean_s = if s.is_empty() {
            0.0
        } else {
            s.iter().filter(|&&x| x).count() as f64 / s.len() as f64
        };
        (t_max - mean_t) / t_max + self.config.surprise_weight * mean_s
    }

    /// Mean recorded `T_{task,pred}` (`T_T` without data).
    pub fn mean_time(&self, task: usize, pred: Option<usize>) -> f64 {
        let t = &self.times[self.cell(task, pred)];
        if t.is_empty() {
            self.max_steps as f64
        } else {
            t.iter().sum::<f64>() / t.len() as f64
        }
    }

    fn record(&mut self, r: &Rollout) {
        let w = self.config.window;
        // Times of the chain's edges: up to and including the first unsolved task, and `T_T`
        // for the edges after it unless `after_failure = "skip"`.
        let mut start = 0usize;
        let mut failed = false;
        for (m, &task) in r.chain().iter().enumerate() {
            let pred = if m == 0 { None } else { Some(r.chain()[m - 1]) };
            let t = match (failed, r.solved_at()[m], self.config.time) {
                (false, Some(s), TimeMeasure::Segment) => (s + 1 - start) as f64,
                (false, Some(s), TimeMeasure::Absolute) => (s + 1) as f64,
                _ => self.max_steps as f64,
            };
            let c = self.cell(task, pred);
            let stale = self.stale(task, c);
            Self::push(w, &mut self.times[c], t);
            self.attempts[task] += 1;
            self.last_recorded[c] = self.attempts[task];
            if !failed && r.solved_at()[m].is_some() {
                self.retests[c] = 0;
            } else if stale {
                self.retests[c] = self.retests[c].saturating_add(1);
            }
            match r.solved_at()[m] {
                Some(s) if !failed => start = s + 1,
                _ if self.config.after_failure == AfterFailure::Skip => break,
                _ => failed = true,
            }
        }
        // The start column: the first task's own surprise during its segment (S7 for `S → i`).
        let first = r.chain()[0];
        let seg = r.segment(0);
        if !seg.is_empty() {
            let s = r.surprise().any_in(first, seg);
            let c = self.cell(first, None);
            Self::push(w, &mut self.surprise[c], s);
        }
        // Surprise of every task i while task j was active, for every active j (with
        // `HandedOver`, a sample of 0 unless j reached its goal).
        for (m, &j) in r.chain().iter().enumerate() {
            let seg = r.segment(m);
            if seg.is_empty() {
                continue;
            }
            let credit = match self.config.surprise_credit {
                SurpriseCredit::AnySegment => true,
                SurpriseCredit::HandedOver => r.solved_at()[m].is_some(),
            };
            for i in (0..self.n_tasks).filter(|&i| i != j) {
                let s = credit && r.surprise().any_in(i, seg.clone());
                let c = self.cell(i, Some(j));
                Self::push(w, &mut self.surprise[c], s);
            }
        }
    }

    fn chain(&self, final_task: usize, rng: &mut Rng) -> Vec<usize> {
        let cfg = &self.config;
        let mut chain = vec![final_task];
        loop {
            let cur = chain[0];
            let cands = candidates(self.n_tasks, &chain, cfg.max_chain_len, cfg.repeats);
            let pred = if rng.bernoulli(cfg.epsilon) {
                let untried: Vec<Option<usize>> = match cfg.exploration {
                    Exploration::UntriedThenProportional => cands
                        .iter()
                        .copied()
                        .filter(|&p| self.untried(cur, p))
                        .collect(),
                    _ => Vec::new(),
                };
                match cfg.exploration {
                    Exploration::Uniform => cands[rng.below(cands.len())],
                    Exploration::UntriedThenProportional if !untried.is_empty() => {
                        untried[rng.below(untried.len())]
                    }
                    Exploration::Proportional | Exploration::UntriedThenProportional => {
                        let w: Vec<f64> = cands.iter().map(|&p| self.q(cur, p)).collect();
                        cands[rng.categorical(&w)]
                    }
                }
            } else {
                let qs: Vec<f64> = cands.iter().map(|&p| self.q(cur, p)).collect();
                let best = qs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let ties: Vec<Option<usize>> = cands
                    .iter()
                    .zip(&qs)
                    .filter(|(_, q)| **q == best)
                    .map(|(p, _)| *p)
                    .collect();
                match cfg.tie_break {
                    TieBreak::Random => ties[rng.below(ties.len())],
                    TieBreak::LowestIndex => ties
                        .iter()
                        .copied()
                        .min_by_key(|p| p.unwrap_or(cur))
                        .unwrap_or(None),
                }
            };
            match pred {
                None => return chain,
                Some(p) => chain.insert(0, p),
            }
        }
    }
}

impl TaskPlanner for LearnedPlanner {
    fn name(&self) -> &str {
        "learned"
    }

    fn n_tasks(&self) -> usize {
        self.n_tasks
    }

    /// Built backwards from the final task by ε-greedy draws from `B(cur, ·)` until `S` is
    /// drawn (module docs).
    fn plan(&self, final_task: usize, rng: &mut Rng) -> Vec<usize> {
        assert!(final_task < self.n_tasks, "task {final_task} out of range");
        self.chain(final_task, rng)
    }

    /// Eq. S6: `B(task, ·) = normalize(Q^B(task, ·))`, uniform while every `Q` is 0.
    fn b_row(&self, task: usize) -> Vec<f64> {
        let k = self.n_tasks;
        let mut row = vec![0.0; k + 1];
        let preds: Vec<Option<usize>> = std::iter::once(None)
            .chain((0..k).filter(|&j| j != task).map(Some))
            .collect();
        let qs: Vec<f64> = preds.iter().map(|&p| self.q(task, p)).collect();
        let total: f64 = qs.iter().sum();
        for (p, q) in preds.iter().zip(&qs) {
            row[col(*p)] = if total > 0.0 {
                q / total
            } else {
                1.0 / preds.len() as f64
            };
        }
        row
    }

    /// Learns the running averages of Eq. S7 from one rollout.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a rollout of another task count, and [`Error::Config`]
    /// (naming `planner`) if the rollout's `T_T` differs from the planner's.
    fn observe(&mut self, rollout: &Rollout) -> Result<()> {
        rollout.check_tasks("planner", self.n_tasks)?;
        if rollout.max_steps() != self.max_steps {
            return Err(Error::Config {
                field: "planner.max_steps".into(),
                reason: format!(
                    "rollout has T_T = {}, the planner {}",
                    rollout.max_steps(),
                    self.max_steps
                ),
            });
        }
        self.record(rollout);
        Ok(())
    }

    fn state(&self) -> Result<serde_json::Value> {
        serde_json::to_value(LearnedState {
            times: self.times.clone(),
            surprise: self.surprise.clone(),
            attempts: self.attempts.clone(),
            last_recorded: self.last_recorded.clone(),
            retests: self.retests.clone(),
        })
        .map_err(|e| bad_state(format!("cannot write the statistics: {e}")))
    }

    /// Accepts `K (K + 1)` time and surprise windows, none longer than `window`, every time
    /// finite in `[0, T_T]`.
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        let s = LearnedState::deserialize(state)
            .map_err(|e| bad_state(format!("not a learned planner state: {e}")))?;
        let cells = self.n_tasks * (self.n_tasks + 1);
        if s.times.len() != cells || s.surprise.len() != cells {
            return Err(bad_state(format!(
                "{} time and {} surprise windows, expected K (K + 1) = {cells}",
                s.times.len(),
                s.surprise.len()
            )));
        }
        let w = self.config.window;
        if s.times.iter().any(|q| q.len() > w) || s.surprise.iter().any(|q| q.len() > w) {
            return Err(bad_state(format!("a window holds more than {w} entries")));
        }
        let t_max = self.max_steps as f64;
        if s.times
            .iter()
            .flatten()
            .any(|t| !(t.is_finite() && (0.0..=t_max).contains(t)))
        {
            return Err(bad_state(format!("a recorded time is not in [0, {t_max}]")));
        }
        let k = self.n_tasks + 1;
        if s.attempts.len() != self.n_tasks
            || s.last_recorded.len() != cells
            || s.last_recorded
                .iter()
                .enumerate()
                .any(|(c, &l)| l > s.attempts[c / k])
        {
            return Err(bad_state(
                "attempt counters: one per task, one per cell, none past its task's",
            ));
        }
        if s.retests.len() != cells {
            return Err(bad_state(format!(
                "{} retest counters, expected K (K + 1) = {cells}",
                s.retests.len()
            )));
        }
        self.times = s.times;
        self.surprise = s.surprise;
        self.attempts = s.attempts;
        self.last_recorded = s.last_recorded;
        self.retests = s.retests;
        Ok(())
    }

    fn box_clone(&self) -> Box<dyn TaskPlanner> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout_record::RolloutParts;
    use crate::test_support::{chain_parts, with_surprise};

    const NAMES: [&str; 5] = ["locomotion", "tool", "heavy", "unreliable", "random"];

    /// Simulates a chain on the synthetic dependency 2 ← 1 ← 0 ← S: task 0 is solvable only
    /// first in the chain, task k > 0 only right after task k − 1 was solved (except by luck).
    fn simulate(chain: &[usize], rng: &mut Rng, t_max: usize) -> Rollout {
        let mut solved_at = Vec::new();
        let mut t = 0usize;
        let mut ok = true;
        for (m, &task) in chain.iter().enumerate() {
            let solvable = ok
                && if m == 0 {
                    task == 0
                } else {
                    chain[m - 1] + 1 == task
                };
            // The true edge takes 50–250 steps; any other edge succeeds by luck in 10 % of
            // the attempts and slowly (400–1000 steps), so wrong edges keep a non-zero Q.
            let lucky = ok && !solvable && rng.bernoulli(0.1);
            let dur = if lucky {
                400 + rng.below(600)
            } else {
                50 + rng.below(200)
            };
            if (solvable || lucky) && t + dur <= t_max {
                t += dur;
                solved_at.push(Some(t - 1));
            } else {
                ok = false;
                solved_at.push(None);
            }
        }
        let steps = if ok { t } else { t_max };
        rollout(chain, solved_at, steps, t_max)
    }

    /// A rollout of `steps` steps of `chain` with these solve steps, each step marked with
    /// the task of its segment, 3 tasks.
    fn rollout(
        chain: &[usize],
        solved_at: Vec<Option<usize>>,
        steps: usize,
        t_max: usize,
    ) -> Rollout {
        with_surprise(parts(chain, solved_at, steps, t_max), &[])
    }

    /// The parts of [`rollout`].
    fn parts(
        chain: &[usize],
        solved_at: Vec<Option<usize>>,
        steps: usize,
        t_max: usize,
    ) -> RolloutParts {
        chain_parts(chain, solved_at, 1, vec![0.0; steps + 1], t_max, 3)
    }

    /// A chain that solves every task in 100 steps (`ok`) or none.
    fn simulate_fixed(chain: &[usize], ok: bool) -> Rollout {
        let steps = if ok { 100 * chain.len() } else { 1600 };
        let solved_at = (0..chain.len())
            .map(|m| ok.then_some(100 * (m + 1) - 1))
            .collect();
        rollout(chain, solved_at, steps, 1600)
    }

    fn train(cfg: LearnedPlannerConfig, seed: u64, rollouts: usize) -> LearnedPlanner {
        let mut p = LearnedPlanner::new(&cfg, 3, 1600).unwrap();
        let mut rng = Rng::seed_from_u64(seed);
        for _ in 0..rollouts {
            let final_task = rng.below(3);
            let chain = p.plan(final_task, &mut rng);
            let r = simulate(&chain, &mut rng, 1600);
            p.observe(&r).unwrap();
        }
        p
    }

    #[test]
    fn learned_b_converges_to_the_true_dependency_chain() {
        let original = LearnedPlannerConfig {
            surprise_weight: 0.001,
            exploration: Exploration::Proportional,
            tie_break: TieBreak::LowestIndex,
            time: TimeMeasure::Absolute,
            repeats: Repeats::ForbidTransitions,
            after_failure: AfterFailure::Skip,
            ..LearnedPlannerConfig::default()
        };
        // The original's proportional ε branch never draws an edge whose Q is exactly 0 once
        // a sibling has Q > 0 (here: after a lucky `0 → 2`, `1 → 2` is never tried): it is
        // measured and reported, not asserted; so is the original with a uniform ε branch
        // (its absolute times blur the contrast between edges).
        let mut stuck = 0;
        for seed in 0..5 {
            let p = train(original.clone(), seed, 300);
            let (b0, b1, b2) = (p.b_row(0)[0], p.b_row(1)[1], p.b_row(2)[2]);
            eprintln!("original seed {seed}: B(0|S) {b0:.3}, B(1|0) {b1:.3}, B(2|1) {b2:.3}");
            stuck += usize::from(b0 < 0.8 || b1 < 0.8 || b2 < 0.8);
        }
        eprintln!("original: {stuck} of 5 seeds missed an edge");
        let original_uniform = LearnedPlannerConfig {
            exploration: Exploration::Uniform,
            ..original
        };
        for seed in 0..5 {
            let p = train(original_uniform.clone(), seed, 300);
            let (b0, b1, b2) = (p.b_row(0)[0], p.b_row(1)[1], p.b_row(2)[2]);
            eprintln!(
                "original, uniform ε seed {seed}: B(0|S) {b0:.3}, B(1|0) {b1:.3}, B(2|1) {b2:.3}"
            );
        }
        for seed in 0..5 {
            let cfg = LearnedPlannerConfig {
                exploration: Exploration::Proportional,
                ..LearnedPlannerConfig::default()
            };
            let p = train(cfg, seed, 300);
            let (b0, b1, b2) = (p.b_row(0)[0], p.b_row(1)[1], p.b_row(2)[2]);
            eprintln!("proportional seed {seed}: B(0|S) {b0:.3}, B(1|0) {b1:.3}, B(2|1) {b2:.3}");
        }
        let uniform = LearnedPlannerConfig {
            exploration: Exploration::Uniform,
            ..LearnedPlannerConfig::default()
        };
        for (name, cfg) in [
            ("default", LearnedPlannerConfig::default()),
            ("uniform", uniform),
        ] {
            for seed in 0..5 {
                let p = train(cfg.clone(), seed, 300);
                let (b0, b1, b2) = (p.b_row(0)[0], p.b_row(1)[1], p.b_row(2)[2]);
                eprintln!("{name} seed {seed}: B(0|S) {b0:.3}, B(1|0) {b1:.3}, B(2|1) {b2:.3}");
                assert!(b0 >= 0.8 && b1 >= 0.8 && b2 >= 0.8, "{name} seed {seed}");
                let mut rng = Rng::seed_from_u64(99);
                let greedy = LearnedPlanner {
                    config: LearnedPlannerConfig {
                        epsilon: 0.0,
                        ..cfg.clone()
                    },
                    ..p.clone()
                };
                assert_eq!(greedy.plan(2, &mut rng), vec![0, 1, 2]);
                assert_eq!(greedy.plan(1, &mut rng), vec![0, 1]);
                assert_eq!(greedy.plan(0, &mut rng), vec![0]);
            }
        }
    }

    /// Once B is learned, the default ε branch rarely leaves the learned chain; the uniform
    /// one leaves it ε·(n − 1)/n per link forever (module doc: why the default is not uniform).
    #[test]
    fn the_default_exploration_costs_little_once_b_is_learned() {
        let uniform = LearnedPlannerConfig {
            exploration: Exploration::Uniform,
            ..LearnedPlannerConfig::default()
        };
        for seed in 0..5 {
            let mut share = Vec::new();
            for cfg in [LearnedPlannerConfig::default(), uniform.clone()] {
                // 1000 rollouts: every edge has its `explore_tries` outcomes (the arena's
                // runs have thousands of rollouts).
                let p = train(cfg, seed, 1000);
                let mut rng = Rng::seed_from_u64(1000 + seed);
                let n = 2000;
                let greedy = (0..n).filter(|_| p.plan(2, &mut rng) == [0, 1, 2]).count();
                share.push(greedy as f64 / n as f64);
            }
            eprintln!(
                "seed {seed}: learned chain for task 2: default {:.3}, uniform {:.3}",
                share[0], share[1]
            );
            // Uniform: 1 − 0.1·2/3 for task 2's predecessor times 1 − 0.1·1/2 for task 1's.
            assert!(
                (share[1] - 0.933 * 0.95).abs() < 0.03,
                "seed {seed}: {share:?}"
            );
            assert!(share[0] > 0.96, "seed {seed}: {share:?}");
        }
    }

    /// The default ε branch draws every allowed edge until it has `explore_tries` outcomes,
    /// whatever B says.
    #[test]
    fn every_edge_is_tried_before_exploration_turns_proportional() {
        let cfg = LearnedPlannerConfig {
            epsilon: 1.0,
            explore_tries: 3,
            ..LearnedPlannerConfig::default()
        };
        let mut p = LearnedPlanner::new(&cfg, 3, 1600).unwrap();
        let mut rng = Rng::seed_from_u64(5);
        // Task 1 straight from the start always succeeds, fast: B(1|S) → 1.
        for _ in 0..3 {
            p.observe(&simulate_fixed(&[1], true)).unwrap();
        }
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..40 {
            let chain = p.plan(1, &mut rng);
            seen.insert(chain.first().copied().filter(|_| chain.len() > 1));
            p.observe(&simulate_fixed(&chain, false)).unwrap();
        }
        // S, 0 and 2 were all drawn as task 1's predecessor although B(1|S) was the only
        // edge with Q > 0 (proportional alone would draw only S).
        assert_eq!(seen.len(), 3, "{seen:?}");
        let learned = &p;
        for pred in [None, Some(0), Some(2)] {
            assert!(learned.times[learned.cell(1, pred)].len() >= 3, "{pred:?}");
        }
    }

    #[test]
    fn the_start_column_gets_the_first_tasks_own_surprise() {
        let mut p = LearnedPlanner::new(&LearnedPlannerConfig::default(), 3, 100).unwrap();
        // Chain [1] fails, but task 1's own coordinates were surprised during its segment.
        let r = with_surprise(parts(&[1], vec![None], 100, 100), &[(10, 1)]);
        p.observe(&r).unwrap();
        let l = &p;
        assert!((l.q(1, None) - 0.1).abs() < 1e-12, "{}", l.q(1, None));
        assert_eq!(l.q(2, None), 0.0);
        // A surprise of another task while 1 was active never goes to the start column (and,
        // 1 having failed, not to the edge 1 → 2 either).
        let r2 = with_surprise(r.into_parts(), &[(10, 2)]);
        p.observe(&r2).unwrap();
        let l = &p;
        assert!((l.q(1, None) - 0.05).abs() < 1e-12, "{}", l.q(1, None));
        assert_eq!(l.q(2, Some(1)), 0.0);
        assert_eq!(l.q(2, None), 0.0);
    }

    #[test]
    fn surprise_credits_an_edge_only_when_the_predecessor_hands_over() {
        // Chain [0, 2]: task 0 fails (its segment runs to the time limit), but task 1's
        // coordinates were surprised while 0 was active.
        let failed = with_surprise(parts(&[0, 2], vec![None, None], 100, 100), &[(10, 1)]);
        // The default: the edge 0 → 1 cannot be tested after a failed 0, so no credit.
        let mut p = LearnedPlanner::new(&LearnedPlannerConfig::default(), 3, 100).unwrap();
        p.observe(&failed).unwrap();
        assert_eq!(p.q(1, Some(0)), 0.0);
        // The original credits it anyway: B(1, ·) then prefers 0 without any hand-over.
        let original = LearnedPlannerConfig {
            surprise_credit: SurpriseCredit::AnySegment,
            ..LearnedPlannerConfig::default()
        };
        let mut o = LearnedPlanner::new(&original, 3, 100).unwrap();
        o.observe(&failed).unwrap();
        assert!((o.q(1, Some(0)) - 0.1).abs() < 1e-12);
        let row = o.b_row(1);
        assert!((row[1] - 1.0).abs() < 1e-12, "{row:?}");
        // Task 0 handed over at step 20 with task 1 surprised during its segment: credited,
        // before task 1 (or anything after 0) ever succeeded.
        let handed = parts(&[0, 2], vec![Some(20), None], 100, 100);
        p.observe(&with_surprise(handed.clone(), &[(10, 1)]))
            .unwrap();
        let l = &p;
        assert!(
            (l.q(1, Some(0)) - 0.05).abs() < 1e-12,
            "{}",
            l.q(1, Some(0))
        );
        assert_eq!(l.mean_time(0, None), 60.5);
        // A surprise after the hand-over (while 2 was active) is not 0's.
        p.observe(&with_surprise(handed, &[(50, 1)])).unwrap();
        assert!((p.q(1, Some(0)) - 1.0 / 30.0).abs() < 1e-12);
    }

    #[test]
    fn a_lucky_edge_is_corrected_once_its_predecessor_stops_handing_over() {
        // Task 0 is solvable from the start in half of the attempts (800 steps); task 4 (a
        // random object) hands over to it once, by luck and fast, then never again: the
        // situation of a `cwyc` run at 1.05·10⁶ steps (module docs).
        let rollout = |chain: Vec<usize>, solved_at: Vec<Option<usize>>| {
            let steps = solved_at.last().copied().flatten().map_or(1600, |s| s + 1);
            let obs = vec![0.0; steps + 1];
            with_surprise(
                chain_parts(&chain, solved_at, 1, obs, 1600, NAMES.len()),
                &[],
            )
        };
        let run = |after_failure: AfterFailure| {
            // The run's measure (segment times), so the numbers are the situation's.
            let cfg = LearnedPlannerConfig {
                after_failure,
                time: TimeMeasure::Segment,
                ..LearnedPlannerConfig::default()
            };
            let mut p = LearnedPlanner::new(&cfg, NAMES.len(), 1600).unwrap();
            for k in 0..40 {
                let solved = (k % 2 == 0).then_some(799);
                p.observe(&rollout(vec![0], vec![solved])).unwrap();
            }
            p.observe(&rollout(vec![4, 0], vec![Some(100), Some(243)]))
                .unwrap();
            let lucky = p.q(0, Some(4));
            for _ in 0..30 {
                p.observe(&rollout(vec![4, 0], vec![None, None])).unwrap();
            }
            let l = &p;
            (lucky, l.q(0, Some(4)), l.q(0, None))
        };
        // Right after the lucky rollout the edge beats the start (0.91 against 0.25).
        let (lucky, after, start) = run(AfterFailure::TimeLimit);
        assert!(lucky > 0.9 && start < 0.3, "{lucky} {start}");
        // Each failed chain through it counts as "task 0 not solved": 1 success in 31.
        assert!(
            (after - (1600.0 - 143.0) / 1600.0 / 31.0).abs() < 1e-12,
            "{after}"
        );
        assert!(after < start);
        // The original records nothing after the failed predecessor: the edge keeps its luck.
        let (_, after, start) = run(AfterFailure::Skip);
        assert!(after > 0.9 && after > start, "{after} {start}");
        // A config that leaves the setting out gets the default, like every other field.
        let partial: LearnedPlannerConfig = serde_json::from_str(r#"{"window": 100}"#).unwrap();
        assert_eq!(partial.after_failure, AfterFailure::TimeLimit);
    }

    /// The lock-in of a `cwyc` run (module doc: stale edges), on a synthetic arena: task 1
    /// ("tool") cannot use a hand-over from task 0 ("locomotion") for the first 400 rollouts,
    /// so 0 → 1 collects only failures, while the detour 0 → 2 → 1 works in 40 % of the
    /// chains where 2 (the 50 % object) responds. Then 1 after 0 always works. Without
    /// retests B(1|0) stays 0; with them it takes over.
    #[test]
    fn a_stale_edge_is_retested_only_when_told() {
        let run = |retest_after: u64, retest_growth: f64| {
            let cfg = LearnedPlannerConfig {
                retest_after,
                retest_growth,
                ..LearnedPlannerConfig::default()
            };
            let mut p = LearnedPlanner::new(&cfg, 3, 1600).unwrap();
            let mut rng = Rng::seed_from_u64(11);
            for k in 0..2400 {
                let ready = k >= 400;
                let chain = p.plan(1, &mut rng);
                let mut solved_at = Vec::new();
                let (mut t, mut ok) = (0usize, true);
                for (m, &task) in chain.iter().enumerate() {
                    let pred = (m > 0).then(|| chain[m - 1]);
                    let works = ok
                        && match (task, pred) {
                            (0, None) => true,
                            (2, Some(0)) => rng.bernoulli(0.5),
                            (1, Some(2)) => rng.bernoulli(0.4),
                            (1, Some(0)) => ready,
                            _ => false,
                        };
                    if works {
                        t += 100 + rng.below(200);
                        solved_at.push(Some(t - 1));
                    } else {
                        ok = false;
                        solved_at.push(None);
                    }
                }
                let steps = if ok { t } else { 1600 };
                p.observe(&rollout(&chain, solved_at, steps, 1600)).unwrap();
            }
            p.b_row(1)[1]
        };
        let locked = run(0, 2.0);
        let retested = run(100, 1.0);
        let backed_off = run(100, 2.0);
        eprintln!(
            "B(1|0) after 2400 rollouts: no retest {locked:.3}, retest after 100 {retested:.3}, \
             growing by 2 {backed_off:.3}"
        );
        assert!(locked < 0.05, "{locked}");
        assert!(retested > 0.7, "{retested}");
        assert!(backed_off > 0.7, "{backed_off}");
    }

    /// Edges that never work (every predecessor of task 0 but the start) are retested every
    /// `retest_after` attempts with growth 1, ever more rarely with growth 2; the working edge
    /// `S → 0` keeps the chains.
    #[test]
    fn failed_retests_back_off() {
        let run = |retest_growth: f64| {
            let cfg = LearnedPlannerConfig {
                retest_after: 100,
                retest_growth,
                ..LearnedPlannerConfig::default()
            };
            let mut p = LearnedPlanner::new(&cfg, 3, 1600).unwrap();
            let mut rng = Rng::seed_from_u64(5);
            let mut detours = 0;
            for _ in 0..3000 {
                let chain = p.plan(0, &mut rng);
                let direct = chain == [0];
                detours += usize::from(!direct);
                let solved_at = if direct {
                    vec![Some(99)]
                } else {
                    vec![None; chain.len()]
                };
                let steps = if direct { 100 } else { 1600 };
                p.observe(&rollout(&chain, solved_at, steps, 1600)).unwrap();
            }
            detours
        };
        let fixed = run(1.0);
        let growing = run(2.0);
        eprintln!("chains through a dead edge in 3000: growth 1 {fixed}, growth 2 {growing}");
        assert!(growing * 2 < fixed, "growth 1 {fixed}, growth 2 {growing}");
        // A state without the counters, or with counters of the wrong size, is refused and
        // changes nothing.
        let cfg = LearnedPlannerConfig {
            retest_after: 100,
            ..LearnedPlannerConfig::default()
        };
        let p = LearnedPlanner::new(&cfg, 3, 1600).unwrap();
        let mut state = p.state().unwrap();
        let mut q = LearnedPlanner::new(&cfg, 3, 1600).unwrap();
        q.restore(&state).unwrap();
        assert_eq!(q, p);
        state["retests"] = serde_json::json!([1]);
        assert!(q.restore(&state).is_err());
        state.as_object_mut().unwrap().remove("retests");
        assert!(q.restore(&state).is_err());
        assert_eq!(q, p);
    }

    #[test]
    fn state_round_trips_and_continues_identically() {
        let a = train(LearnedPlannerConfig::default(), 5, 60);
        let text = serde_json::to_string(&a.state().unwrap()).unwrap();
        let mut b = LearnedPlanner::new(&LearnedPlannerConfig::default(), 3, 1600).unwrap();
        b.restore(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(a, b);
        let (mut a, mut b) = (a, b);
        let (mut ra, mut rb) = (Rng::seed_from_u64(8), Rng::seed_from_u64(8));
        for _ in 0..40 {
            let (ca, cb) = (a.plan(2, &mut ra), b.plan(2, &mut rb));
            assert_eq!(ca, cb);
            let r = simulate(&ca, &mut ra, 1600);
            let _ = simulate(&cb, &mut rb, 1600);
            a.observe(&r).unwrap();
            b.observe(&r).unwrap();
        }
        assert_eq!(a, b);
    }

    /// Corrupt states are rejected by `restore`, which then leaves the planner as it was.
    #[test]
    fn corrupt_state_is_an_error_and_changes_nothing() {
        let good = train(LearnedPlannerConfig::default(), 5, 20);
        let json = good.state().unwrap();
        let mut short = json.clone();
        short["times"].as_array_mut().unwrap().pop();
        let mut short_s = json.clone();
        short_s["surprise"].as_array_mut().unwrap().pop();
        let mut long_window = json.clone();
        long_window["times"][0] = serde_json::Value::Array(vec![1.0.into(); 101]);
        let mut bad_time = json.clone();
        bad_time["times"][0] = serde_json::json!([1e9]);
        let mut stray = json.clone();
        stray["max_steps"] = 0.into();
        let mut not_a_time = json.clone();
        not_a_time["times"][0] = serde_json::json!([null]);
        let mut ahead = json.clone();
        ahead["last_recorded"][0] = serde_json::json!(1_000_000);
        let mut no_counters = json;
        no_counters.as_object_mut().unwrap().remove("attempts");
        for bad in [
            short,
            short_s,
            long_window,
            bad_time,
            stray,
            not_a_time,
            ahead,
            no_counters,
        ] {
            let mut p = good.clone();
            assert!(
                matches!(p.restore(&bad), Err(Error::State { .. })),
                "corrupt state accepted"
            );
            assert_eq!(p, good);
        }
        // A state for another task count does not fit.
        let four = LearnedPlanner::new(&LearnedPlannerConfig::default(), 4, 1600).unwrap();
        let mut p = good.clone();
        assert!(p.restore(&four.state().unwrap()).is_err());
        // A rollout of another `T_T` is refused.
        let mut short_t = LearnedPlanner::new(&LearnedPlannerConfig::default(), 3, 100).unwrap();
        let err = short_t
            .observe(&simulate(&[0], &mut Rng::seed_from_u64(1), 1600))
            .unwrap_err()
            .to_string();
        assert!(err.contains("T_T"), "{err}");
    }
}
