//! Versioned binary checkpoints of a SAC learner, optionally with its replay buffer and RNG.
//!
//! Layout (all integers little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `CWYCSAC\0` |
//! | 4 | format version (`u32`, currently [`VERSION`]) |
//! | 8 | `m`: length of the metadata (`u64`) |
//! | m | metadata, JSON ([`Meta`]: dims, config, counters, `log α`, array names and lengths) |
//! | 8 | `k`: number of f32 values (`u64`) |
//! | 4k | the arrays, concatenated in metadata order, little-endian f32 |
//! | 8 | FNV-1a 64 checksum of everything above |
//!
//! The file is written to a temporary sibling, flushed and renamed over the target, so a crash
//! never leaves a half-written checkpoint under the real name. Reading checks magic, version,
//! every length and the checksum before interpreting anything; a truncated, corrupt or foreign
//! file gives [`Error::Checkpoint`], never a panic.

use std::io::Write;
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
pub const VERSION: u32 = 1;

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

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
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
    let mut bytes = Vec::with_capacity(36 + meta.len() + 4 * total);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&VERSION.to_le_bytes());
    bytes.extend_from_slice(&(meta.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&meta);
    bytes.extend_from_slice(&(total as u64).to_le_bytes());
    for (_, v) in &arrays {
        for x in v {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
    }
    let sum = fnv1a(&bytes);
    bytes.extend_from_slice(&sum.to_le_bytes());

    let io = |source| Error::Io {
        path: path.display().to_string(),
        source,
    };
    let mut tmp_name = path.as_os_str().to_owned();
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = std::path::PathBuf::from(tmp_name);
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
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
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(err("not a cwyc SAC checkpoint (bad magic)"));
    }
    let mut rd = Reader {
        bytes: &bytes,
        pos: MAGIC.len(),
    };
    let truncated = || err("truncated file");
    let version = u32::from_le_bytes(
        rd.take(4)
            .and_then(|b| b.try_into().ok())
            .ok_or_else(truncated)?,
    );
    if version != VERSION {
        return Err(err(&format!(
            "format version {version}, this build reads version {VERSION}"
        )));
    }
    let meta_len = usize::try_from(rd.u64().ok_or_else(truncated)?).map_err(|_| truncated())?;
    let meta_bytes = rd.take(meta_len).ok_or_else(truncated)?;
    let total = usize::try_from(rd.u64().ok_or_else(truncated)?).map_err(|_| truncated())?;
    let data = rd
        .take(total.checked_mul(4).ok_or_else(truncated)?)
        .ok_or_else(truncated)?;
    let body_end = rd.pos;
    let sum = rd.u64().ok_or_else(truncated)?;
    if rd.pos != bytes.len() {
        return Err(err("trailing bytes after the checksum"));
    }
    if fnv1a(&bytes[..body_end]) != sum {
        return Err(err("checksum mismatch (corrupt file)"));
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
    /// [`crate::learners::TaskLearner::save`] to include the replay buffer and RNG.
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
