//! Versioned binary checkpoints of a SAC learner, optionally with its replay buffer and RNG.
//!
//! The file is a [`crate::storage`] container (magic `CWYCSAC\0`, version [`VERSION`], length,
//! CRC-32); its payload (all integers little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | `m`: length of the metadata (`u64`) |
//! | m | metadata, JSON ([`Meta`]: dims, config, counters, `log α`, array names and lengths) |
//! | 8 | `k`: number of f32 values (`u64`) |
//! | 4k | the arrays, concatenated in metadata order, little-endian f32 |
//!
//! Version 1 framed the same payload differently (an FNV-1a checksum at the end); it is
//! refused with a clear error. The file is written with [`crate::storage::write_atomic`], so a
//! crash never leaves a half-written checkpoint under the real name. Reading checks the
//! container and every length before interpreting anything; a truncated, corrupt or foreign
//! file gives [`Error::Checkpoint`], never a panic.

use std::path::Path;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::{SacConfig, ScalarAdam};
use crate::error::{Error, Result};
use crate::nn::{export_vars, import_vars};
use crate::optim::AdamState;
use crate::replay::{FIELDS, ReplayBuffer, ReplayMeta};
use crate::rng::{Rng, RngState};
use crate::sac::Sac;

/// File magic.
pub const MAGIC: &[u8; 8] = b"CWYCSAC\0";
/// Current format version.
pub const VERSION: u32 = 2;

/// The JSON metadata block.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    /// The learner's name.
    pub name: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Goal width.
    pub goal_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Hyper-parameters.
    pub config: SacConfig,
    /// Gradient steps taken.
    pub updates: u64,
    /// `log α`.
    pub log_alpha: f32,
    /// Adam state of `log α`.
    pub alpha_opt: ScalarAdam,
    /// Adam step counter of the policy.
    pub actor_steps: u64,
    /// Adam step counter of the critics.
    pub critic_steps: u64,
    /// The replay buffer's bookkeeping, if the buffer is included.
    pub replay: Option<ReplayMeta>,
    /// The learner's sampling stream, if included.
    pub rng: Option<RngState>,
    /// `(name, number of f32 values)` of every array, in file order.
    pub arrays: Vec<(String, usize)>,
}

fn ckpt_err(path: &Path, reason: impl Into<String>) -> Error {
    Error::Checkpoint {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Writes `sac` (and optionally its replay buffer and RNG) to `path` atomically.
///
/// # Errors
/// [`Error::Io`] if the file cannot be written, [`Error::Tensor`] if a tensor cannot be
/// read.
pub fn save(
    path: &Path,
    sac: &Sac,
    replay: Option<&ReplayBuffer>,
    rng: Option<&Rng>,
) -> Result<()> {
    let ce = sac.candle();
    let mut arrays: Vec<(String, Vec<f32>)> = Vec::new();
    let mut add = |prefix: &str, vs: Vec<Vec<f32>>| {
        for (i, v) in vs.into_iter().enumerate() {
            arrays.push((format!("{prefix}.{i}"), v));
        }
    };
    add("actor", export_vars(&sac.actor.vars()).map_err(&ce)?);
    add("critic", export_vars(&sac.critic.vars()).map_err(&ce)?);
    add(
        "target",
        sac.target
            .params
            .iter()
            .map(|t| t.flatten_all()?.to_vec1::<f32>())
            .collect::<candle_core::Result<_>>()
            .map_err(&ce)?,
    );
    let (a, c) = (sac.actor_opt.state(), sac.critic_opt.state());
    add("actor_m", a.m);
    add("actor_v", a.v);
    add("critic_m", c.m);
    add("critic_v", c.v);
    if let Some(r) = replay {
        for (name, block) in FIELDS.iter().zip(r.export()) {
            arrays.push((format!("replay.{name}"), block));
        }
    }
    let meta = Meta {
        name: sac.name.clone(),
        obs_dim: sac.obs_dim,
        goal_dim: sac.goal_dim,
        action_dim: sac.action_dim,
        config: sac.config.clone(),
        updates: sac.updates,
        log_alpha: sac.log_alpha,
        alpha_opt: sac.alpha_opt,
        actor_steps: a.t,
        critic_steps: c.t,
        replay: replay.map(ReplayBuffer::meta),
        rng: rng.map(Rng::state),
        arrays: arrays.iter().map(|(n, v)| (n.clone(), v.len())).collect(),
    };
    let meta = serde_json::to_vec(&meta).map_err(|e| ckpt_err(path, e.to_string()))?;
    let total: usize = arrays.iter().map(|(_, v)| v.len()).sum();
    let mut payload = Vec::with_capacity(16 + meta.len() + 4 * total);
    payload.extend_from_slice(&(meta.len() as u64).to_le_bytes());
    payload.extend_from_slice(&meta);
    payload.extend_from_slice(&(total as u64).to_le_bytes());
    for (_, v) in &arrays {
        for x in v {
            payload.extend_from_slice(&x.to_le_bytes());
        }
    }
    crate::storage::write_atomic(path, &crate::storage::seal(MAGIC, VERSION, &payload))
}

/// A little-endian reader over the file that turns every short read into an error.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n)?;
        let s = self.bytes.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }

    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
}

/// What a checkpoint holds.
pub struct Loaded {
    /// The learner.
    pub sac: Sac,
    /// Its replay buffer, if it was saved with one.
    pub replay: Option<ReplayBuffer>,
    /// Its sampling stream, if it was saved with one.
    pub rng: Option<Rng>,
}

/// Reads a checkpoint written by [`save`].
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; [`Error::Checkpoint`] if it is not a cwyc SAC
/// checkpoint, has another version, is truncated or corrupt, or its contents are inconsistent.
pub fn load(path: &Path) -> Result<Loaded> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.display().to_string(),
        source,
    })?;
    let err = |r: &str| ckpt_err(path, r);
    let payload =
        crate::storage::open(&bytes, MAGIC, VERSION, "cwyc SAC checkpoint").map_err(|r| err(&r))?;
    let mut rd = Reader {
        bytes: payload,
        pos: 0,
    };
    let truncated = || err("inconsistent lengths in the payload");
    let meta_len = usize::try_from(rd.u64().ok_or_else(truncated)?).map_err(|_| truncated())?;
    let meta_bytes = rd.take(meta_len).ok_or_else(truncated)?;
    let total = usize::try_from(rd.u64().ok_or_else(truncated)?).map_err(|_| truncated())?;
    let data = rd
        .take(total.checked_mul(4).ok_or_else(truncated)?)
        .ok_or_else(truncated)?;
    if rd.pos != payload.len() {
        return Err(err("trailing bytes after the arrays"));
    }
    let meta: Meta =
        serde_json::from_slice(meta_bytes).map_err(|e| err(&format!("bad metadata: {e}")))?;
    if meta.arrays.iter().map(|(_, n)| n).sum::<usize>() != total {
        return Err(err("array lengths do not add up to the data block"));
    }
    let mut values = data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
    let mut arrays: std::collections::BTreeMap<String, Vec<f32>> = Default::default();
    for (name, n) in &meta.arrays {
        arrays.insert(name.clone(), values.by_ref().take(*n).collect());
    }
    restore(meta, arrays).map_err(|r| err(&r))
}

fn restore(
    meta: Meta,
    mut arrays: std::collections::BTreeMap<String, Vec<f32>>,
) -> Result<Loaded, String> {
    let mut dummy = Rng::seed_from_u64(0);
    let mut sac = Sac::new(
        meta.obs_dim,
        meta.goal_dim,
        meta.action_dim,
        &meta.config,
        &mut dummy,
        meta.name.clone(),
    )
    .map_err(|e| e.to_string())?;
    let mut group = |prefix: &str, count: usize| -> Result<Vec<Vec<f32>>, String> {
        (0..count)
            .map(|i| {
                arrays
                    .remove(&format!("{prefix}.{i}"))
                    .ok_or_else(|| format!("missing array {prefix}.{i}"))
            })
            .collect()
    };
    let (na, nc) = (sac.actor.vars().len(), sac.critic.vars().len());
    let actor = group("actor", na)?;
    let critic = group("critic", nc)?;
    let target = group("target", nc)?;
    let (am, av) = (group("actor_m", na)?, group("actor_v", na)?);
    let (cm, cv) = (group("critic_m", nc)?, group("critic_v", nc)?);
    let replay_blocks = match meta.replay {
        Some(_) => Some(
            FIELDS
                .iter()
                .map(|f| {
                    arrays
                        .remove(&format!("replay.{f}"))
                        .ok_or_else(|| format!("missing array replay.{f}"))
                })
                .collect::<Result<Vec<_>, String>>()?,
        ),
        None => None,
    };
    if let Some(extra) = arrays.keys().next() {
        return Err(format!("unexpected array {extra}"));
    }
    import_vars(&sac.actor.vars(), &actor).map_err(|e| e.to_string())?;
    import_vars(&sac.critic.vars(), &critic).map_err(|e| e.to_string())?;
    let mut params = Vec::with_capacity(nc);
    for (t, v) in sac.target.params.iter().zip(&target) {
        if t.elem_count() != v.len() {
            return Err(format!(
                "target tensor of shape {:?} cannot take {} values",
                t.dims(),
                v.len()
            ));
        }
        params.push(Tensor::from_slice(v, t.shape(), t.device()).map_err(|e| e.to_string())?);
    }
    sac.target.params = params;
    sac.actor_opt
        .load_state(AdamState {
            t: meta.actor_steps,
            m: am,
            v: av,
        })
        .map_err(|e| e.to_string())?;
    sac.critic_opt
        .load_state(AdamState {
            t: meta.critic_steps,
            m: cm,
            v: cv,
        })
        .map_err(|e| e.to_string())?;
    sac.log_alpha = meta.log_alpha;
    sac.alpha_opt = meta.alpha_opt;
    sac.updates = meta.updates;
    sac.check_weights().map_err(|e| e.to_string())?;
    let replay = match (meta.replay, replay_blocks) {
        (Some(m), Some(blocks)) => {
            if (m.obs_dim, m.goal_dim, m.act_dim) != (meta.obs_dim, meta.goal_dim, meta.action_dim)
            {
                return Err("replay dimensions differ from the learner's".into());
            }
            Some(ReplayBuffer::import(m, &blocks)?)
        }
        _ => None,
    };
    Ok(Loaded {
        sac,
        replay,
        rng: meta.rng.as_ref().map(Rng::from_state),
    })
}

impl Sac {
    /// Saves the learner alone (networks, targets, optimizer moments, counters, `log α`); see
    /// [`crate::task_learner::TaskLearner::save`] to include the replay buffer and RNG.
    ///
    /// # Errors
    /// As [`save`].
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        save(path.as_ref(), self, None, None)
    }

    /// Loads a learner saved by [`Sac::save`] (or the learner part of a task-learner checkpoint).
    ///
    /// # Errors
    /// As [`load`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Ok(load(path.as_ref())?.sac)
    }
}
