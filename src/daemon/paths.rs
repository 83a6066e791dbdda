//! Input files may only come from the configured directories.
//!
//! The check is made on the canonical path, so `..` components and symlinks are followed to
//! where they really lead before the prefix is compared: a link inside an allowed directory
//! that points outside is refused like a plain path outside.
//!
//! A check by path alone leaves a window: the path can be swapped for a link between the
//! check and the open. [`Contained`] closes it for every file a loader reads: it opens
//! first, then checks where the opened descriptor really leads (`/proc/self/fd/N`) and that
//! it is a regular file, so what is read is what was checked.

use std::fs::File;
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum PathError {
    #[error("{path}: {message}")]
    Unreadable { path: PathBuf, message: String },
    #[error("{path} resolves to {real}, outside the allowed input directories")]
    Outside { path: PathBuf, real: PathBuf },
    #[error("{path} is not a regular file")]
    NotFile { path: PathBuf },
    #[error("{path} is not a regular file or a folder")]
    NotFileOrDir { path: PathBuf },
    #[error("no input directories are configured (storage.input_dirs)")]
    NoneAllowed,
}

/// What a checked path may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    File,
    /// A regular file or a folder (a DICOM series).
    FileOrDir,
}

/// Resolves `path` (relative to `base` when relative) and returns its canonical form if it is
/// a regular file inside one of `allowed` (which must be canonical already).
pub fn check_input(path: &Path, base: &Path, allowed: &[PathBuf]) -> Result<PathBuf, PathError> {
    check_input_kind(path, base, allowed, Kind::File)
}

/// Like [`check_input`], for a path that may also be a folder when `kind` says so.
pub fn check_input_kind(
    path: &Path,
    base: &Path,
    allowed: &[PathBuf],
    kind: Kind,
) -> Result<PathBuf, PathError> {
    if allowed.is_empty() {
        return Err(PathError::NoneAllowed);
    }
    let joined = if path.is_absolute() {
        path.to_path_buf()
    } else {
        base.join(path)
    };
    let real = std::fs::canonicalize(&joined).map_err(|e| PathError::Unreadable {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    if !allowed.iter().any(|dir| real.starts_with(dir)) {
        return Err(PathError::Outside {
            path: path.to_path_buf(),
            real,
        });
    }
    match kind {
        Kind::File if !real.is_file() => Err(PathError::NotFile {
            path: path.to_path_buf(),
        }),
        Kind::FileOrDir if !real.is_file() && !real.is_dir() => Err(PathError::NotFileOrDir {
            path: path.to_path_buf(),
        }),
        _ => Ok(real),
    }
}

/// Opens `path` and checks the opened file: a regular file whose real path lies inside one
/// of `allowed` (canonical). Returns the file with that real path.
pub fn open_contained(path: &Path, allowed: &[PathBuf]) -> Result<(File, PathBuf), PathError> {
    if allowed.is_empty() {
        return Err(PathError::NoneAllowed);
    }
    let unreadable = |e: std::io::Error| PathError::Unreadable {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    // Non-blocking, so a FIFO put in place of a file cannot hang the open; it changes
    // nothing for the regular files that pass the check.
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(rustix::fs::OFlags::NONBLOCK.bits() as i32)
        .open(path)
        .map_err(unreadable)?;
    let real = opened_path(&file, path).map_err(unreadable)?;
    if !allowed.iter().any(|dir| real.starts_with(dir)) {
        return Err(PathError::Outside {
            path: path.to_path_buf(),
            real,
        });
    }
    if !file.metadata().map_err(unreadable)?.is_file() {
        return Err(PathError::NotFile {
            path: path.to_path_buf(),
        });
    }
    Ok((file, real))
}

/// The real path of the opened `file`: from `/proc/self/fd`, or without /proc the
/// canonical path of `path`, accepted only if it is the same file (device and inode) as the
/// one opened, so a swap after the open is still caught.
fn opened_path(file: &File, path: &Path) -> std::io::Result<PathBuf> {
    if let Ok(p) = std::fs::read_link(format!("/proc/self/fd/{}", file.as_raw_fd())) {
        return Ok(p);
    }
    use std::os::unix::fs::MetadataExt;
    let real = std::fs::canonicalize(path)?;
    let (opened, named) = (file.metadata()?, std::fs::metadata(&real)?);
    if (opened.dev(), opened.ino()) != (named.dev(), named.ino()) {
        return Err(std::io::Error::other(format!(
            "changed while being opened (now {})",
            real.display()
        )));
    }
    Ok(real)
}

/// File access for volume loaders that only opens files inside the allowed directories.
pub struct Contained<'a> {
    pub allowed: &'a [PathBuf],
}

impl crate::volume::limits::FileAccess for Contained<'_> {
    fn open(&self, path: &Path) -> std::io::Result<File> {
        match open_contained(path, self.allowed) {
            Ok((f, _)) => Ok(f),
            // The loader names the path; the reason follows it.
            Err(PathError::Outside { real, .. }) => Err(std::io::Error::new(
                std::io::ErrorKind::PermissionDenied,
                format!(
                    "resolves to {}, outside the allowed input directories",
                    real.display()
                ),
            )),
            Err(PathError::Unreadable { message, .. }) => Err(std::io::Error::other(message)),
            Err(e) => Err(std::io::Error::other(e.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_outside_dotdot_symlink() {
        let root = tempfile::tempdir().unwrap();
        let ok = root.path().join("ok");
        let other = root.path().join("other");
        std::fs::create_dir_all(&ok).unwrap();
        std::fs::create_dir_all(&other).unwrap();
        std::fs::write(ok.join("a.nrrd"), b"x").unwrap();
        std::fs::write(other.join("b.nrrd"), b"x").unwrap();
        std::os::unix::fs::symlink(other.join("b.nrrd"), ok.join("link.nrrd")).unwrap();
        let allowed = vec![std::fs::canonicalize(&ok).unwrap()];

        let got = check_input(Path::new("a.nrrd"), &ok, &allowed).unwrap();
        assert_eq!(got, allowed[0].join("a.nrrd"));
        assert!(matches!(
            check_input(Path::new("../other/b.nrrd"), &ok, &allowed),
            Err(PathError::Outside { .. })
        ));
        assert!(matches!(
            check_input(&ok.join("link.nrrd"), &ok, &allowed),
            Err(PathError::Outside { .. })
        ));
        assert!(matches!(
            check_input(Path::new("."), &ok, &allowed),
            Err(PathError::NotFile { .. })
        ));
        assert!(matches!(
            check_input(Path::new("missing.nrrd"), &ok, &allowed),
            Err(PathError::Unreadable { .. })
        ));
        assert_eq!(
            check_input(Path::new("a.nrrd"), &ok, &[]),
            Err(PathError::NoneAllowed)
        );
        assert_eq!(
            check_input_kind(Path::new("."), &ok, &allowed, Kind::FileOrDir).unwrap(),
            allowed[0]
        );
    }

    #[test]
    fn the_opened_file_is_what_is_checked() {
        let root = tempfile::tempdir().unwrap();
        let ok = root.path().join("ok");
        let other = root.path().join("other");
        std::fs::create_dir_all(&ok).unwrap();
        std::fs::create_dir_all(&other).unwrap();
        std::fs::write(ok.join("a"), b"inside").unwrap();
        std::fs::write(other.join("b"), b"outside").unwrap();
        std::os::unix::fs::symlink(other.join("b"), ok.join("link")).unwrap();
        let allowed = vec![std::fs::canonicalize(&ok).unwrap()];
        let (_, real) = open_contained(&ok.join("a"), &allowed).unwrap();
        assert_eq!(real, allowed[0].join("a"));
        let e = open_contained(&ok.join("link"), &allowed).unwrap_err();
        assert!(matches!(e, PathError::Outside { .. }), "{e}");
        assert!(matches!(
            open_contained(&ok, &allowed),
            Err(PathError::NotFile { .. })
        ));
        use crate::volume::limits::FileAccess;
        let e = Contained { allowed: &allowed }
            .open(&ok.join("../other/b"))
            .unwrap_err();
        assert!(e.to_string().contains("outside the allowed"), "{e}");
    }
}
