//! A job's inputs, copied at submit so a queued job cannot be changed from outside.
//!
//! The copy is made from files opened through [`Contained`]: each file the loader reads (a
//! volume's header, its detached data file, every slice of a DICOM series, a G-code file)
//! is checked after it is opened, so neither a data file named outside `input_dirs` nor a
//! path swapped for a link between check and open gets in. A volume is loaded (under the
//! voxel cap) and its copy written as float32 NRRD, which keeps every sample exactly; the
//! job later renders from that copy only. The copy is staged under a hidden name in the
//! jobs directory (the store removes such leftovers when it opens) and handed to the store,
//! which moves it into the job directory.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::job::JobSource;
use super::paths::{open_contained, Contained};
use super::store::JOB_NC;
use crate::fsutil::write_atomic;
use crate::volume::limits::LoadOptions;
use crate::volume::nrrd::{Encoding, SampleType, WriteOptions};

/// The copy of a render job's volume in its job directory.
pub const VOLUME_COPY: &str = "volume.nrrd";

/// Files made for one submission, removed unless the store took them.
#[derive(Debug)]
pub struct Staged {
    dir: PathBuf,
}

impl Staged {
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Copies what `source` will read into a new staging folder under `jobs_dir`; returns the
/// source as the job will run it (a render job marked as reading its copy) and the folder.
pub fn stage(
    source: JobSource,
    jobs_dir: &Path,
    allowed: &[PathBuf],
    max_voxels: u64,
) -> Result<(JobSource, Staged), String> {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let dir = jobs_dir.join(format!(
        ".stage-{}-{}",
        std::process::id(),
        SEQ.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let staged = Staged { dir };
    match &source {
        JobSource::Render { volume, .. } => {
            let access = Contained { allowed };
            let opts = LoadOptions {
                series: None,
                max_voxels,
                access: &access,
            };
            let vol =
                crate::volume::io::load_opts(volume, &opts).map_err(|e| format!("volume: {e}"))?;
            let options = WriteOptions {
                sample: SampleType::Float32,
                encoding: Encoding::Gzip,
                big_endian: false,
            };
            crate::volume::nrrd::write(&staged.dir.join(VOLUME_COPY), &vol, options)
                .map_err(|e| e.to_string())?;
        }
        JobSource::Gcode { path } | JobSource::Resume { path, .. } => {
            let (mut file, _) = open_contained(path, allowed).map_err(|e| format!("gcode: {e}"))?;
            let dst = staged.dir.join(JOB_NC);
            write_atomic(&dst, |w| {
                std::io::copy(&mut file, w)?;
                w.flush()
            })
            .map_err(|e| format!("{}: {e}", dst.display()))?;
        }
    }
    let source = match source {
        JobSource::Render {
            volume,
            tool,
            render,
            placement,
            toolpath,
            fill,
            ..
        } => JobSource::Render {
            volume,
            copied: true,
            tool,
            render,
            placement,
            toolpath,
            fill,
        },
        other => other,
    };
    Ok((source, staged))
}
