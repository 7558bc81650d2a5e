//! One writer per run directory: an advisory lock on `run_dir/.lock`.
//!
//! [`crate::experiment::train()`] holds it for the whole session, so a second `cwyc train --resume auto` on
//! the same directory (a requeued Slurm job, a second terminal, a second `cwyc.train`) fails at
//! once, naming the holder, instead of interleaving two runs' checkpoints and logs. The lock
//! is the operating system's, taken on the directory itself (`flock` on Unix): it is released
//! when the holder exits, however it exits, so a killed run never leaves a stale lock, and
//! taking it creates nothing, so a command rejected after taking it leaves the directory
//! unchanged. Once the holder has committed to the run it records its pid, host and start time
//! in `run_dir/.lock` for the message other processes print; the file stays (it is only
//! information, not the lock).

use std::fs::File;
use std::path::{Path, PathBuf};

use crate::experiment::failure::{Error, Result};

/// Name of the lock file in a run directory.
pub const LOCK_FILE: &str = ".lock";

/// A held run-directory lock; dropping it releases the lock.
#[derive(Debug)]
pub struct RunLock {
    _dir: File,
    path: PathBuf,
}

fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown host".into())
}

impl RunLock {
    /// Takes the lock of the existing directory `run_dir` without waiting.
    ///
    /// # Errors
    /// [`Error::RunDir`] naming the holder if another process holds it, or if `.lock` exists
    /// and is not a file; [`Error::Io`] if the directory cannot be opened.
    pub fn acquire(run_dir: &Path) -> Result<Self> {
        let path = run_dir.join(LOCK_FILE);
        // The holder's record is written once the session has committed to its run (after the
        // log may have been rewritten), so a `.lock` that cannot be written is refused now,
        // before anything is.
        if path.exists() && !path.is_file() {
            return Err(Error::RunDir {
                path: run_dir.to_path_buf(),
                reason: format!(
                    "{} is not a file (it records the lock's holder); remove it",
                    path.display()
                ),
            });
        }
        let dir = File::open(run_dir).map_err(Error::io(run_dir))?;
        match dir.try_lock() {
            Ok(()) => Ok(Self { _dir: dir, path }),
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(&path).unwrap_or_default();
                let holder = holder.trim();
                Err(Error::RunDir {
                    path: run_dir.to_path_buf(),
                    reason: format!(
                        "is in use by another cwyc process ({}); wait for it to finish or stop it",
                        if holder.is_empty() {
                            "holder not recorded yet"
                        } else {
                            holder
                        },
                    ),
                })
            }
            Err(std::fs::TryLockError::Error(e)) => Err(Error::io(run_dir)(e)),
        }
    }

    /// Records this process as the holder (pid, host, time) in the lock file.
    ///
    /// # Errors
    /// [`Error::Io`] if the lock file cannot be written.
    pub fn record_holder(&mut self) -> Result<()> {
        let since = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let text = format!(
            "pid {} on {}, since unix time {since}\n",
            std::process::id(),
            host()
        );
        crate::experiment::driver::write_atomic(&self.path, text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_with_the_first_ones_pid_until_it_lets_go() {
        let dir = tempfile::tempdir().unwrap();
        let mut first = RunLock::acquire(dir.path()).unwrap();
        let err = RunLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(err.contains("holder not recorded yet"), "{err}");
        first.record_holder().unwrap();
        let err = RunLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        drop(first);
        RunLock::acquire(dir.path()).unwrap();
        let err = RunLock::acquire(&dir.path().join("missing"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing"), "{err}");
    }
}
