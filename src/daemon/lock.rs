//! One daemon per data directory: an exclusive advisory lock on `DATA/daemon.lock`, held for
//! as long as the daemon lives.
//!
//! Two daemons on one store would both append to the journals and both stream the queue to
//! the mill. `flock` is released by the kernel when the holder dies, so a crash never leaves a
//! stale lock behind; the pid written into the file only names the holder in the error.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use rustix::fs::{flock, FlockOperation};
use rustix::io::Errno;
use thiserror::Error;

pub const LOCK_FILE: &str = "daemon.lock";

#[derive(Debug, Error)]
pub enum LockError {
    #[error(
        "{dir}: the data directory is in use by another daemon ({}); \
         stop it or give this one its own storage.data_dir",
        holder_text(*.pid)
    )]
    Held { dir: PathBuf, pid: Option<u32> },
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
}

fn holder_text(pid: Option<u32>) -> String {
    match pid {
        Some(p) => format!("pid {p}"),
        None => "pid unknown".into(),
    }
}

/// The held lock; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct DataDirLock {
    _file: File,
    pub path: PathBuf,
}

/// Takes the lock of `data_dir` (creating the directory if needed) or says who holds it.
pub fn lock(data_dir: &Path) -> Result<DataDirLock, LockError> {
    let path = data_dir.join(LOCK_FILE);
    let io = |error| LockError::Io {
        path: path.clone(),
        error,
    };
    std::fs::create_dir_all(data_dir).map_err(|error| LockError::Io {
        path: data_dir.to_path_buf(),
        error,
    })?;
    // Not truncated on open: the holder's pid must survive a second daemon's attempt.
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io)?;
    match flock(&file, FlockOperation::NonBlockingLockExclusive) {
        Ok(()) => {}
        Err(e) if e == Errno::WOULDBLOCK || e == Errno::AGAIN => {
            let mut text = String::new();
            // The holder may not have written its pid yet: then it is unknown, not an error.
            let _ = file.read_to_string(&mut text);
            return Err(LockError::Held {
                dir: data_dir.to_path_buf(),
                pid: text.trim().parse().ok(),
            });
        }
        Err(e) => return Err(io(e.into())),
    }
    file.set_len(0).map_err(io)?;
    file.seek(SeekFrom::Start(0)).map_err(io)?;
    writeln!(file, "{}", std::process::id()).map_err(io)?;
    file.sync_all().map_err(io)?;
    Ok(DataDirLock { _file: file, path })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_lock_names_the_directory_and_holder() {
        let dir = tempfile::tempdir().unwrap();
        let held = lock(dir.path()).unwrap();
        let e = lock(dir.path()).unwrap_err();
        match &e {
            LockError::Held { dir: d, pid } => {
                assert_eq!(d, dir.path());
                assert_eq!(*pid, Some(std::process::id()));
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert!(msg.contains(&dir.path().display().to_string()), "{msg}");
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        drop(held);
        // Released with the file: the next daemon may take it, and rewrites the pid.
        let again = lock(dir.path()).unwrap();
        let text = std::fs::read_to_string(&again.path).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
    }
}
