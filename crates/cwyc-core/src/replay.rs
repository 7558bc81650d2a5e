//! The replay buffer of one SAC learner: column-major storage, seeded uniform sampling.
//!
//! Each field is one `capacity × dim` matrix stored column-major (coordinate `j` of transition
//! `i` at `j·capacity + i`), so every coordinate is one contiguous column. Sampling draws
//! `n` indices uniformly *with replacement* from our own [`Rng`] (as the original,
//! `docs/original.md` §13) and gathers them into a row-major [`Batch`].
//!
//! The buffer is a FIFO ring: once full, the oldest transition is overwritten (current
//! practice; the original overwrote a random slot once full, which only matters beyond its
//! 10⁶ capacity).
//!
//! Terminal and time-limit transitions are kept apart: `terminal` means the episode really ended
//! (e.g. the goal was reached and the task switched), so the target does not bootstrap;
//! `truncated` means the time limit cut the episode, so the target still bootstraps through
//! `V(s')` (Pardo et al. 2018, "Time limits in RL"). The original stored `d = 1` at the time limit
//! (`docs/original.md` §13, §15 item 7); [`crate::sac::SacConfig::time_limit_as_terminal`]
//! reproduces that.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::rng::Rng;

/// One transition `(s, g, a, r, s', terminal, truncated)`; the goal is the same for `s` and `s'`.
#[derive(Clone, Copy, Debug)]
pub struct Transition<'a> {
    /// Observation `s`.
    pub obs: &'a [f32],
    /// Goal `g` of the learner's task (UVFA input, Schaul et al. 2015).
    pub goal: &'a [f32],
    /// Action `a`, in `[-1, 1]^act_dim`.
    pub action: &'a [f32],
    /// Reward `r` (before SAC's reward scale).
    pub reward: f32,
    /// Next observation `s'`.
    pub next_obs: &'a [f32],
    /// The episode ended at `s'` for a reason inside the MDP: no bootstrapping.
    pub terminal: bool,
    /// The episode was cut at `s'` by a time limit: bootstrapping continues.
    pub truncated: bool,
}

/// A sampled mini-batch, row-major: row `r` of `obs` is `obs[r·obs_dim..(r+1)·obs_dim]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// Number of transitions.
    pub size: usize,
    /// `(size, obs_dim)`.
    pub obs: Vec<f32>,
    /// `(size, goal_dim)`.
    pub goal: Vec<f32>,
    /// `(size, act_dim)`.
    pub action: Vec<f32>,
    /// `(size,)`.
    pub reward: Vec<f32>,
    /// `(size, obs_dim)`.
    pub next_obs: Vec<f32>,
    /// `(size,)`, 1.0 where the transition is terminal.
    pub terminal: Vec<f32>,
    /// `(size,)`, 1.0 where the transition was cut by a time limit.
    pub truncated: Vec<f32>,
}

/// The buffer's bookkeeping (the columns themselves travel separately in checkpoints).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayMeta {
    /// Maximum number of transitions.
    pub capacity: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Goal width.
    pub goal_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Transitions stored.
    pub len: usize,
    /// Slot the next push writes.
    pub next: usize,
}

/// A FIFO replay buffer with column-major storage.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    meta: ReplayMeta,
    obs: Vec<f32>,
    goal: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminal: Vec<f32>,
    truncated: Vec<f32>,
}

/// Names of the columns blocks, in checkpoint order.
pub(crate) const FIELDS: [&str; 7] = [
    "obs",
    "goal",
    "action",
    "reward",
    "next_obs",
    "terminal",
    "truncated",
];

impl ReplayBuffer {
    /// An empty buffer. Memory grows with use up to `capacity` (the default SAC capacity of 10⁶
    /// transitions would otherwise reserve hundreds of MB per learner up front).
    ///
    /// # Errors
    /// [`Error::Config`] if `capacity` or `obs_dim` or `act_dim` is zero.
    pub fn new(capacity: usize, obs_dim: usize, goal_dim: usize, act_dim: usize) -> Result<Self> {
        for (field, v) in [
            ("capacity", capacity),
            ("obs_dim", obs_dim),
            ("act_dim", act_dim),
        ] {
            if v == 0 {
                return Err(Error::Config {
                    field: format!("replay.{field}"),
                    reason: "must be positive".into(),
                });
            }
        }
        Ok(Self {
            meta: ReplayMeta {
                capacity,
                obs_dim,
                goal_dim,
                act_dim,
                len: 0,
                next: 0,
            },
            obs: Vec::new(),
            goal: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            terminal: Vec::new(),
            truncated: Vec::new(),
        })
    }

    /// The bookkeeping (dimensions, length, write position).
    pub fn meta(&self) -> ReplayMeta {
        self.meta
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.meta.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.meta.len == 0
    }

    /// Maximum number of transitions.
    pub fn capacity(&self) -> usize {
        self.meta.capacity
    }

    /// The allocated rows per column (grows by doubling up to `capacity`).
    fn rows(&self) -> usize {
        self.reward.len()
    }

    fn columns(&self) -> [(&Vec<f32>, usize); 7] {
        let m = &self.meta;
        [
            (&self.obs, m.obs_dim),
            (&self.goal, m.goal_dim),
            (&self.action, m.act_dim),
            (&self.reward, 1),
            (&self.next_obs, m.obs_dim),
            (&self.terminal, 1),
            (&self.truncated, 1),
        ]
    }

    fn columns_mut(&mut self) -> [(&mut Vec<f32>, usize); 7] {
        let m = self.meta;
        [
            (&mut self.obs, m.obs_dim),
            (&mut self.goal, m.goal_dim),
            (&mut self.action, m.act_dim),
            (&mut self.reward, 1),
            (&mut self.next_obs, m.obs_dim),
            (&mut self.terminal, 1),
            (&mut self.truncated, 1),
        ]
    }

    /// Re-lays the columns out for `rows` rows per column.
    fn grow_to(&mut self, rows: usize) {
        let old = self.rows();
        let len = self.meta.len;
        for (col, dim) in self.columns_mut() {
            let mut new = vec![0.0; rows * dim];
            for j in 0..dim {
                new[j * rows..j * rows + len].copy_from_slice(&col[j * old..j * old + len]);
            }
            *col = new;
        }
    }

    /// Appends a transition, overwriting the oldest one once full.
    ///
    /// # Errors
    /// [`Error::Dimension`] for a wrong length, [`Error::NonFinite`] for NaN/∞ anywhere
    /// (nothing is stored then).
    pub fn push(&mut self, t: &Transition<'_>) -> Result<()> {
        let m = self.meta;
        for (what, v, n) in [
            ("obs", t.obs, m.obs_dim),
            ("goal", t.goal, m.goal_dim),
            ("action", t.action, m.act_dim),
            ("next_obs", t.next_obs, m.obs_dim),
        ] {
            if v.len() != n {
                return Err(Error::Dimension {
                    what: format!("replay: transition {what}"),
                    expected: n,
                    got: v.len(),
                });
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    what: format!("replay: transition {what}"),
                });
            }
        }
        if !t.reward.is_finite() {
            return Err(Error::NonFinite {
                what: "replay: transition reward".into(),
            });
        }
        if m.next >= self.rows() {
            let rows = (self.rows() * 2).max(1024).min(m.capacity);
            self.grow_to(rows);
        }
        let (i, rows) = (m.next, self.rows());
        let scalars = [
            t.reward,
            if t.terminal { 1.0 } else { 0.0 },
            if t.truncated { 1.0 } else { 0.0 },
        ];
        let values: [&[f32]; 7] = [
            t.obs,
            t.goal,
            t.action,
            &scalars[0..1],
            t.next_obs,
            &scalars[1..2],
            &scalars[2..3],
        ];
        for ((col, _), v) in self.columns_mut().into_iter().zip(values) {
            for (j, &x) in v.iter().enumerate() {
                col[j * rows + i] = x;
            }
        }
        self.meta.next = (m.next + 1) % m.capacity;
        self.meta.len = (m.len + 1).min(m.capacity);
        Ok(())
    }

    /// `n` transitions drawn uniformly with replacement.
    ///
    /// # Errors
    /// [`Error::EmptyReplay`] if the buffer is empty.
    pub fn sample(&self, n: usize, rng: &mut Rng) -> Result<Batch> {
        let mut b = Batch::default();
        self.sample_into(n, rng, &mut b)?;
        Ok(b)
    }

    /// As [`ReplayBuffer::sample`], reusing `out`'s allocations.
    ///
    /// # Errors
    /// [`Error::EmptyReplay`] if the buffer is empty.
    pub fn sample_into(&self, n: usize, rng: &mut Rng, out: &mut Batch) -> Result<()> {
        if self.is_empty() {
            return Err(Error::EmptyReplay);
        }
        let idx: Vec<usize> = (0..n).map(|_| rng.below(self.meta.len)).collect();
        let rows = self.rows();
        out.size = n;
        let outs: [&mut Vec<f32>; 7] = [
            &mut out.obs,
            &mut out.goal,
            &mut out.action,
            &mut out.reward,
            &mut out.next_obs,
            &mut out.terminal,
            &mut out.truncated,
        ];
        for ((col, dim), o) in self.columns().into_iter().zip(outs) {
            o.clear();
            o.resize(n * dim, 0.0);
            for j in 0..dim {
                let c = &col[j * rows..(j + 1) * rows];
                for (r, &i) in idx.iter().enumerate() {
                    o[r * dim + j] = c[i];
                }
            }
        }
        Ok(())
    }

    /// The stored prefix of every column block (`len` rows per coordinate), in [`FIELDS`] order,
    /// for checkpoints.
    pub(crate) fn export(&self) -> Vec<Vec<f32>> {
        let (rows, len) = (self.rows(), self.meta.len);
        self.columns()
            .iter()
            .map(|(col, dim)| {
                (0..*dim)
                    .flat_map(|j| col[j * rows..j * rows + len].iter().copied())
                    .collect()
            })
            .collect()
    }

    /// Rebuilds a buffer from [`ReplayBuffer::meta`] and [`ReplayBuffer::export`].
    pub(crate) fn import(meta: ReplayMeta, blocks: &[Vec<f32>]) -> Result<Self, String> {
        if meta.capacity == 0 || meta.len > meta.capacity || meta.next >= meta.capacity {
            return Err(format!("inconsistent replay bookkeeping {meta:?}"));
        }
        if meta.len < meta.capacity && meta.next != meta.len {
            return Err(format!("inconsistent replay bookkeeping {meta:?}"));
        }
        let mut buf = Self::new(meta.capacity, meta.obs_dim, meta.goal_dim, meta.act_dim)
            .map_err(|e| e.to_string())?;
        if blocks.len() != FIELDS.len() {
            return Err(format!(
                "{} replay blocks, expected {}",
                blocks.len(),
                FIELDS.len()
            ));
        }
        let len = meta.len;
        // Growth never changes stored values or sampling, so any row count ≥ len restores the
        // same behaviour; the next push grows the columns again if needed.
        let rows = len.max(1);
        buf.meta = meta;
        for ((col, dim), (block, name)) in
            buf.columns_mut().into_iter().zip(blocks.iter().zip(FIELDS))
        {
            if block.len() != dim * len {
                return Err(format!(
                    "replay column block `{name}` has {} values, expected {}",
                    block.len(),
                    dim * len
                ));
            }
            *col = vec![0.0; rows * dim];
            for j in 0..dim {
                col[j * rows..j * rows + len].copy_from_slice(&block[j * len..(j + 1) * len]);
            }
        }
        Ok(buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn push(buf: &mut ReplayBuffer, k: f32, terminal: bool) {
        buf.push(&Transition {
            obs: &[k, k + 0.5],
            goal: &[-k],
            action: &[k * 0.1],
            reward: -k,
            next_obs: &[k + 1.0, k + 1.5],
            terminal,
            truncated: !terminal,
        })
        .unwrap();
    }

    #[test]
    fn fifo_and_rows_stay_consistent() {
        let mut buf = ReplayBuffer::new(3, 2, 1, 1).unwrap();
        for k in 0..5 {
            push(&mut buf, k as f32, k % 2 == 0);
        }
        assert_eq!(buf.len(), 3);
        let mut rng = Rng::seed_from_u64(1);
        let b = buf.sample(200, &mut rng).unwrap();
        let mut seen = std::collections::BTreeSet::new();
        for r in 0..b.size {
            let k = b.obs[2 * r];
            seen.insert(k as i32);
            assert_eq!(b.obs[2 * r + 1], k + 0.5);
            assert_eq!(b.goal[r], -k);
            assert_eq!(b.action[r], k * 0.1);
            assert_eq!(b.reward[r], -k);
            assert_eq!(b.next_obs[2 * r], k + 1.0);
            assert_eq!(b.terminal[r], if k as i32 % 2 == 0 { 1.0 } else { 0.0 });
            assert_eq!(b.truncated[r], 1.0 - b.terminal[r]);
        }
        // Transitions 0 and 1 were overwritten; 2, 3, 4 are all drawn.
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![2, 3, 4]);
    }

    #[test]
    fn sampling_is_seeded_and_export_round_trips() {
        let mut buf = ReplayBuffer::new(5000, 2, 1, 1).unwrap();
        for k in 0..1500 {
            push(&mut buf, k as f32, false);
        }
        let a = buf.sample(64, &mut Rng::seed_from_u64(9)).unwrap();
        let b = buf.sample(64, &mut Rng::seed_from_u64(9)).unwrap();
        assert_eq!(a, b);
        let c = ReplayBuffer::import(buf.meta(), &buf.export()).unwrap();
        assert_eq!(c.sample(64, &mut Rng::seed_from_u64(9)).unwrap(), a);
        let mut c = c;
        push(&mut c, 7.0, true);
        push(&mut buf, 7.0, true);
        assert_eq!(c.export(), buf.export());
        assert!(ReplayBuffer::import(buf.meta(), &buf.export()[1..]).is_err());
    }

    #[test]
    fn rejects_bad_transitions() {
        let mut buf = ReplayBuffer::new(4, 2, 1, 1).unwrap();
        let bad = Transition {
            obs: &[0.0],
            goal: &[0.0],
            action: &[0.0],
            reward: 0.0,
            next_obs: &[0.0, 0.0],
            terminal: false,
            truncated: false,
        };
        assert!(matches!(buf.push(&bad), Err(Error::Dimension { .. })));
        let nan = Transition {
            obs: &[0.0, f32::NAN],
            ..bad
        };
        assert!(matches!(buf.push(&nan), Err(Error::NonFinite { .. })));
        assert!(buf.is_empty());
        assert!(matches!(
            buf.sample(1, &mut Rng::seed_from_u64(0)),
            Err(Error::EmptyReplay)
        ));
        assert!(ReplayBuffer::new(0, 1, 1, 1).is_err());
    }
}
