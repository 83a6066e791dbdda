//! What a load may open and how large a volume it may build.
//!
//! Every reader opens its files through a [`FileAccess`], so a caller that must keep loads
//! inside some directories (the daemon) checks each file the reader really opened, detached
//! data files and DICOM slices included. Every reader also checks the voxel count its header
//! declares against [`LoadOptions::max_voxels`] before allocating anything: a 7 MB gzip of
//! zeros can declare gigabytes, and a failed allocation aborts the whole process.
//!
//! The default cap is sized to the machine: a quarter of the memory this process may use
//! (the smaller of `MemTotal` in /proc/meminfo and a cgroup v2 `memory.max`), divided by the
//! 4 bytes of an f32 sample. The quarter leaves room for the copies loading makes (decoded
//! samples, the reordered volume) and for the renderer's own arrays. Without /proc the cap is
//! [`FALLBACK_MAX_VOXELS`].

use std::fs::File;
use std::io;
use std::path::Path;
use std::sync::OnceLock;

use super::io::VolumeIoError;

/// The cap used when the machine's memory cannot be read: 512³ voxels (512 MiB of f32).
pub const FALLBACK_MAX_VOXELS: u64 = 512 * 512 * 512;

/// How a reader reaches the files of a volume.
pub trait FileAccess: Send + Sync {
    /// Opens `path` for reading. A restricting implementation refuses with an error that
    /// says why; the reader adds the path.
    fn open(&self, path: &Path) -> io::Result<File>;
}

/// Any file the process can read.
#[derive(Debug, Clone, Copy, Default)]
pub struct AnyFile;

impl FileAccess for AnyFile {
    fn open(&self, path: &Path) -> io::Result<File> {
        File::open(path)
    }
}

/// How to load a volume.
#[derive(Clone, Copy)]
pub struct LoadOptions<'a> {
    /// The Series Instance UID to pick from a DICOM folder holding several series.
    pub series: Option<&'a str>,
    /// Largest voxel count accepted; see the module docs for the default.
    pub max_voxels: u64,
    pub access: &'a dyn FileAccess,
}

impl Default for LoadOptions<'_> {
    fn default() -> Self {
        LoadOptions {
            series: None,
            max_voxels: default_max_voxels(),
            access: &AnyFile,
        }
    }
}

impl LoadOptions<'_> {
    pub(crate) fn open(&self, path: &Path) -> Result<File, VolumeIoError> {
        self.access.open(path).map_err(super::io::io_err(path))
    }

    /// The sample count of `dims`, or why it is refused: an overflow, or more voxels than
    /// the cap. `field` names the header field the dimensions come from.
    pub(crate) fn check_voxels(
        &self,
        path: &Path,
        field: &str,
        dims: [usize; 3],
    ) -> Result<usize, VolumeIoError> {
        // Three usize factors can overflow even u128: saturate, the refusal is the same.
        let voxels = (dims[0] as u128)
            .checked_mul(dims[1] as u128)
            .and_then(|v| v.checked_mul(dims[2] as u128))
            .unwrap_or(u128::MAX);
        if voxels > u128::from(self.max_voxels) || usize::try_from(voxels).is_err() {
            return Err(VolumeIoError::TooLarge {
                path: path.to_path_buf(),
                field: field.to_string(),
                dims,
                voxels,
                max: self.max_voxels,
            });
        }
        Ok(voxels as usize)
    }
}

/// The machine's default cap (computed once; see the module docs).
pub fn default_max_voxels() -> u64 {
    static CAP: OnceLock<u64> = OnceLock::new();
    *CAP.get_or_init(|| {
        let total = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|t| meminfo_total(&t));
        let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max")
            .ok()
            .and_then(|t| t.trim().parse::<u64>().ok());
        cap_for(total, cgroup)
    })
}

/// `MemTotal` of a /proc/meminfo text, in bytes.
fn meminfo_total(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// The rule of the module docs, for memory limits in bytes.
fn cap_for(total: Option<u64>, cgroup: Option<u64>) -> u64 {
    let budget = match (total, cgroup) {
        (Some(t), Some(c)) => t.min(c),
        (Some(b), None) | (None, Some(b)) => b,
        (None, None) => return FALLBACK_MAX_VOXELS,
    };
    (budget / 4 / 4).max(1)
}

/// Bytes as a short human figure for error messages.
pub(crate) fn human_bytes(bytes: u128) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    format!("{v:.1} {}", UNITS[u])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cap_follows_the_smaller_memory_limit() {
        let gib = 1u64 << 30;
        assert_eq!(cap_for(Some(16 * gib), None), gib);
        assert_eq!(cap_for(Some(16 * gib), Some(4 * gib)), gib / 4);
        assert_eq!(cap_for(None, None), FALLBACK_MAX_VOXELS);
        assert_eq!(
            meminfo_total("MemTotal:       24683768 kB\nMemFree: 1 kB\n"),
            Some(24683768 * 1024)
        );
        assert_eq!(meminfo_total("nothing"), None);
        assert!(default_max_voxels() > 0);
    }

    #[test]
    fn voxel_check_names_the_size_and_the_cap() {
        let opts = LoadOptions {
            max_voxels: 1000,
            ..LoadOptions::default()
        };
        assert_eq!(
            opts.check_voxels(Path::new("a.nrrd"), "sizes", [10, 10, 10])
                .unwrap(),
            1000
        );
        let e = opts
            .check_voxels(Path::new("a.nrrd"), "sizes", [10, 10, 11])
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.nrrd") && e.contains("sizes"), "{e}");
        assert!(e.contains("1100 voxels") && e.contains("1000"), "{e}");
        let e = opts
            .check_voxels(Path::new("a.nrrd"), "sizes", [usize::MAX; 3])
            .unwrap_err();
        assert!(matches!(e, VolumeIoError::TooLarge { .. }));
        assert_eq!(human_bytes(6_912_000_000), "6.4 GiB");
    }
}
