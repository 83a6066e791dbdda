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
//!
//! A render checks its whole footprint ([`RenderFootprint`]: samples, coefficients, skip
//! bounds, output) against the same machine memory ([`memory_budget`]) before it allocates
//! any of it, and a refusal says how much it would need.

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
    cap_for(memory_budget())
}

/// `MemTotal` of a /proc/meminfo text, in bytes.
fn meminfo_total(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// The rule of the module docs, for a memory budget in bytes.
fn cap_for(budget: Option<u64>) -> u64 {
    budget.map_or(FALLBACK_MAX_VOXELS, |b| (b / 4 / 4).max(1))
}

/// The memory this process may use, in bytes: the smaller of `MemTotal` and a cgroup v2
/// `memory.max`; `None` where neither can be read.
pub fn memory_budget() -> Option<u64> {
    static BUDGET: OnceLock<Option<u64>> = OnceLock::new();
    *BUDGET.get_or_init(|| {
        let total = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|t| meminfo_total(&t));
        let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max")
            .ok()
            .and_then(|t| t.trim().parse::<u64>().ok());
        budget_of(total, cgroup)
    })
}

fn budget_of(total: Option<u64>, cgroup: Option<u64>) -> Option<u64> {
    match (total, cgroup) {
        (Some(t), Some(c)) => Some(t.min(c)),
        (b, None) | (None, b) => b,
    }
}

/// Peak resident memory of this process so far (`VmHWM` of /proc/self/status), in bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    status_kb(&text, "VmHWM:").and_then(|kb| kb.checked_mul(1024))
}

fn status_kb(text: &str, key: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with(key))?;
    line[key.len()..].split_whitespace().next()?.parse().ok()
}

/// Bytes per output pixel a render holds at its peak: depth (f32) and normal (3 × f32) in the
/// tiles and again in the gathered image, the shaded intensity (f32) and grey PNG row (u8),
/// and one copy of the depth and normal channels while the EXR is encoded.
pub const OUTPUT_BYTES_PER_PIXEL: u128 = 16 * 2 + 5 + 16;

/// What a render of a volume into an image allocates, in bytes, by buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderFootprint {
    /// The f32 samples of the volume.
    pub samples: u128,
    /// The padded f32 coefficient volume (`dims + 3` per axis).
    pub coefficients: u128,
    /// The per-cell flags (built in z-chunks, then joined: twice the cells) and the coarser
    /// brick levels.
    pub skip: u128,
    /// The depth-map, its normals and the shaded image ([`OUTPUT_BYTES_PER_PIXEL`]).
    pub output: u128,
}

impl RenderFootprint {
    pub fn new(dims: [usize; 3], pixels: [usize; 2]) -> RenderFootprint {
        let prod = |v: [usize; 3]| v.iter().fold(1u128, |a, &n| a.saturating_mul(n as u128));
        let cells = prod(dims.map(|n| n.saturating_sub(1).max(1)));
        RenderFootprint {
            samples: prod(dims).saturating_mul(4),
            coefficients: prod(dims.map(|n| n.saturating_add(3))).saturating_mul(4),
            skip: cells.saturating_mul(2).saturating_add(cells / 32),
            output: (pixels[0] as u128)
                .saturating_mul(pixels[1] as u128)
                .saturating_mul(OUTPUT_BYTES_PER_PIXEL),
        }
    }

    pub fn total(&self) -> u128 {
        self.samples
            .saturating_add(self.coefficients)
            .saturating_add(self.skip)
            .saturating_add(self.output)
    }

    /// The footprint, or why it does not fit in `budget` bytes (no budget: it fits).
    pub fn check(
        self,
        dims: [usize; 3],
        pixels: [usize; 2],
        budget: Option<u64>,
    ) -> Result<RenderFootprint, MemoryError> {
        match budget {
            Some(b) if self.total() > u128::from(b) => Err(MemoryError {
                dims,
                pixels,
                footprint: self,
                budget: b,
            }),
            _ => Ok(self),
        }
    }
}

/// A render that would need more memory than the process may use.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "a render of {}x{}x{} voxels into {}x{} pixels would need {} (samples {}, coefficients {}, \
     skip bounds {}, output {}), more than the {} this process may use",
    dims[0], dims[1], dims[2], pixels[0], pixels[1], human_bytes(footprint.total()),
    human_bytes(footprint.samples), human_bytes(footprint.coefficients),
    human_bytes(footprint.skip), human_bytes(footprint.output), human_bytes(u128::from(*budget))
)]
pub struct MemoryError {
    pub dims: [usize; 3],
    pub pixels: [usize; 2],
    pub footprint: RenderFootprint,
    pub budget: u64,
}

/// Bytes as a short human figure for error messages.
pub fn human_bytes(bytes: u128) -> String {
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
        assert_eq!(cap_for(budget_of(Some(16 * gib), None)), gib);
        assert_eq!(cap_for(budget_of(Some(16 * gib), Some(4 * gib))), gib / 4);
        assert_eq!(cap_for(None), FALLBACK_MAX_VOXELS);
        assert_eq!(
            meminfo_total("MemTotal:       24683768 kB\nMemFree: 1 kB\n"),
            Some(24683768 * 1024)
        );
        assert_eq!(meminfo_total("nothing"), None);
        assert!(default_max_voxels() > 0);
    }

    #[test]
    fn budget_and_peak_rss_are_read() {
        assert_eq!(budget_of(Some(8), Some(3)), Some(3));
        assert_eq!(budget_of(None, Some(3)), Some(3));
        assert_eq!(budget_of(None, None), None);
        let status = "Name:\tx\nVmPeak:\t  9000 kB\nVmHWM:\t    1234 kB\n";
        assert_eq!(status_kb(status, "VmHWM:"), Some(1234));
        assert_eq!(status_kb("VmRSS: 1 kB", "VmHWM:"), None);
        #[cfg(target_os = "linux")]
        assert!(peak_rss_bytes().unwrap() > 0);
    }

    #[test]
    fn footprint_counts_every_buffer() {
        let f = RenderFootprint::new([10, 20, 30], [100, 50]);
        assert_eq!(f.samples, 4 * 6000);
        assert_eq!(f.coefficients, 4 * 13 * 23 * 33);
        assert_eq!(f.skip, 2 * 9 * 19 * 29 + (9 * 19 * 29) / 32);
        assert_eq!(f.output, 5000 * OUTPUT_BYTES_PER_PIXEL);
        assert_eq!(f.total(), f.samples + f.coefficients + f.skip + f.output);
        // Degenerate axes keep one cell; nothing overflows.
        assert_eq!(RenderFootprint::new([1, 1, 1], [1, 1]).skip, 2);
        let huge = RenderFootprint::new([usize::MAX; 3], [usize::MAX; 2]);
        assert_eq!(huge.total(), u128::MAX);
        assert!(f.check([10, 20, 30], [100, 50], None).is_ok());
        assert!(f.check([10, 20, 30], [100, 50], Some(1 << 30)).is_ok());
        let e = f.check([10, 20, 30], [100, 50], Some(1000)).unwrap_err();
        assert_eq!(e.budget, 1000);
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
