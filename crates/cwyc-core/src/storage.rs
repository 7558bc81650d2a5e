//! The one container format and the one atomic write of every file cwyc stores (run
//! checkpoints, learner checkpoints, summaries).
//!
//! Container layout (all integers little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic, one per kind of file (`CWYC-RUN`, `CWYCSAC\0`) |
//! | 4 | that kind's format version (`u32`) |
//! | 8 | `n`: payload length (`u64`) |
//! | 4 | CRC-32 (IEEE) of the payload |
//! | n | payload |
//!
//! [`open`] checks magic, version, length and checksum before the payload is interpreted, so a
//! truncated, corrupt, foreign or older file is reported, never half-read.
//!
//! [`write_atomic`] writes a synced temporary sibling and renames it over the target, then
//! syncs the directory: the target is always either the old or the new file, never a mix.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Header length of a container: magic, version, length, CRC-32.
pub const HEADER_LEN: usize = 8 + 4 + 8 + 4;

/// `magic | version | len | crc32 | payload`.
pub fn seal(magic: &[u8; 8], version: u32, payload: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(HEADER_LEN + payload.len());
    bytes.extend_from_slice(magic);
    bytes.extend_from_slice(&version.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    bytes.extend_from_slice(payload);
    bytes
}

/// The payload of a container written by [`seal`] with `magic` and `version`; `what` names the
/// kind of file in the reason (e.g. "cwyc SAC checkpoint").
///
/// # Errors
/// A reason for the caller's checkpoint error: bad magic, another version (an older one says
/// so), truncated, trailing bytes, checksum mismatch.
pub fn open<'a>(
    bytes: &'a [u8],
    magic: &[u8; 8],
    version: u32,
    what: &str,
) -> std::result::Result<&'a [u8], String> {
    if bytes.len() < magic.len() || &bytes[..magic.len()] != magic {
        return Err(format!("not a {what} (bad magic)"));
    }
    if bytes.len() < HEADER_LEN {
        return Err(format!(
            "truncated: {} bytes, shorter than the {HEADER_LEN}-byte header",
            bytes.len()
        ));
    }
    let word = |at: usize, n: usize| {
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(&bytes[at..at + n]);
        u64::from_le_bytes(b)
    };
    let found = word(8, 4);
    if found != u64::from(version) {
        let hint = if found < u64::from(version) {
            " (written by an older build: continue it with the binary that wrote it)"
        } else {
            " (written by a newer build)"
        };
        return Err(format!(
            "format version {found}, this build reads version {version}{hint}"
        ));
    }
    let len = word(12, 8);
    let crc = word(20, 4);
    let payload = &bytes[HEADER_LEN..];
    match (payload.len() as u64).cmp(&len) {
        std::cmp::Ordering::Less => {
            return Err(format!(
                "truncated: {} of {len} payload bytes",
                payload.len()
            ));
        }
        std::cmp::Ordering::Greater => {
            return Err(format!(
                "{} trailing bytes after the payload",
                payload.len() as u64 - len
            ));
        }
        std::cmp::Ordering::Equal => {}
    }
    if u64::from(crc32fast::hash(payload)) != crc {
        return Err("corrupt: checksum mismatch".into());
    }
    Ok(payload)
}

/// Writes `bytes` to `path` atomically: a synced temporary sibling (`.<name>.tmp<pid>`) renamed
/// over `path`, then the directory synced.
///
/// # Errors
/// [`Error::Io`] naming `path`; the temporary file is removed and `path` is left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(source) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::Io {
            path: path.display().to_string(),
            source,
        });
    }
    sync_dir(&parent(path));
    Ok(())
}

/// Writes `bytes` to a new file `path` and syncs it (for files inside a directory that is
/// itself renamed into place afterwards).
///
/// # Errors
/// [`Error::Io`] naming `path`.
pub fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    (|| {
        let mut f = std::fs::File::create(path)?;
        f.write_all(bytes)?;
        f.sync_all()
    })()
    .map_err(|source| Error::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Syncs directory `dir` so that renames in it are durable. Failure only weakens crash safety
/// (some file systems cannot sync a directory), so it is not an error.
pub fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

fn parent(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: &[u8; 8] = b"TESTMAGI";

    #[test]
    fn a_sealed_payload_opens_and_every_damage_is_named() {
        let payload = b"some payload bytes".to_vec();
        let good = seal(M, 3, &payload);
        assert_eq!(open(&good, M, 3, "test file").unwrap(), &payload[..]);
        assert!(
            open(&good, b"OTHERMAG", 3, "test file")
                .unwrap_err()
                .contains("bad magic")
        );
        let older = open(&good, M, 4, "test file").unwrap_err();
        assert!(
            older.contains("version 3") && older.contains("older build"),
            "{older}"
        );
        assert!(open(&good, M, 2, "t").unwrap_err().contains("newer build"));
        for cut in [4, HEADER_LEN - 1, HEADER_LEN, good.len() - 1] {
            let e = open(&good[..cut], M, 3, "t").unwrap_err();
            assert!(
                e.contains("truncated") || e.contains("bad magic"),
                "{cut}: {e}"
            );
        }
        let mut long = good.clone();
        long.push(0);
        assert!(open(&long, M, 3, "t").unwrap_err().contains("trailing"));
        for at in [HEADER_LEN, good.len() - 1] {
            let mut flipped = good.clone();
            flipped[at] ^= 1;
            assert!(open(&flipped, M, 3, "t").unwrap_err().contains("checksum"));
        }
        let mut crc = good.clone();
        crc[20] ^= 1;
        assert!(open(&crc, M, 3, "t").unwrap_err().contains("checksum"));
    }

    #[test]
    fn an_atomic_write_replaces_the_file_or_leaves_it() {
        let dir = std::env::temp_dir().join(format!("cwyc-storage-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.bin");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["f.bin"], "no temporary file is left");
        // A target that is a directory cannot be replaced: an error, the directory and the
        // old file untouched, no temporary left.
        let blocked = dir.join("sub");
        std::fs::create_dir(&blocked).unwrap();
        std::fs::write(blocked.join("keep"), b"k").unwrap();
        assert!(matches!(
            write_atomic(&blocked, b"x"),
            Err(Error::Io { .. })
        ));
        assert_eq!(std::fs::read(blocked.join("keep")).unwrap(), b"k");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
        assert!(write_atomic(&dir.join("missing/f.bin"), b"x").is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
