//! DICOM series: a folder of single-frame slices (any file names; `DICOMDIR` and hidden files
//! are skipped) read with the dicom-rs crates into one [`Volume`] in patient coordinates (LPS,
//! mm).
//!
//! Two passes: every header first (stopping before the pixel data), then, once the chosen
//! series is grouped, checked and ordered along the slice normal, each file's pixels are
//! decoded straight into its slab of the final buffer. Peak memory is the f32 volume plus one
//! file per worker thread (plus one more volume only for stacks whose axes must be swapped).

pub(crate) mod axes;
mod decode;
mod geometry;
mod scan;

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use rayon::prelude::*;

use super::io::{build, VolumeIoError};
use super::limits::LoadOptions;
use super::Volume;
pub(crate) use scan::chain as error_chain;
use scan::SliceHeader;

/// One series found in a folder, as listed when the choice is ambiguous.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeriesSummary {
    /// Series Instance UID (0020,000E).
    pub uid: String,
    /// Series Description (0008,103E), empty when absent.
    pub description: String,
    /// Number of files of the series in the folder.
    pub slices: usize,
}

impl fmt::Display for SeriesSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let desc = if self.description.is_empty() {
            "(no description)".to_string()
        } else {
            format!("\"{}\"", self.description)
        };
        write!(f, "{}  {desc}  {} slices", self.uid, self.slices)
    }
}

fn group(headers: Vec<SliceHeader>) -> BTreeMap<String, Vec<SliceHeader>> {
    let mut groups: BTreeMap<String, Vec<SliceHeader>> = BTreeMap::new();
    for h in headers {
        groups.entry(h.series_uid.clone()).or_default().push(h);
    }
    groups
}

fn summaries(groups: &BTreeMap<String, Vec<SliceHeader>>) -> Vec<SeriesSummary> {
    groups
        .iter()
        .map(|(uid, hs)| SeriesSummary {
            uid: uid.clone(),
            description: hs
                .iter()
                .map(|h| h.series_description.as_str())
                .find(|d| !d.is_empty())
                .unwrap_or("")
                .to_string(),
            slices: hs.len(),
        })
        .collect()
}

/// The series in a DICOM folder, ordered by UID.
pub fn list_series(dir: &Path) -> Result<Vec<SeriesSummary>, VolumeIoError> {
    let headers = scan::read_headers(&scan::slice_files(dir)?, &LoadOptions::default())?;
    Ok(summaries(&group(headers)))
}

/// Reads the series in `dir` into a volume. With several series in the folder, `series`
/// must name one (its Series Instance UID); otherwise the error lists them all.
///
/// The volume's axes are the patient axes; flipped and swapped (coronal, sagittal) stacks
/// are reordered to fit, oblique ones refused. Values are Rescale Slope × stored value +
/// Rescale Intercept (HU for CT), slice by slice. The origin is the patient position of the
/// voxel that ends up first.
pub fn read_series(dir: &Path, series: Option<&str>) -> Result<Volume, VolumeIoError> {
    read_series_opts(
        dir,
        &LoadOptions {
            series,
            ..LoadOptions::default()
        },
    )
}

/// Like [`read_series`] with the series, voxel cap and file access of `opts`: every slice is
/// opened through it, and the stack's size is checked before the volume is allocated.
pub fn read_series_opts(dir: &Path, opts: &LoadOptions<'_>) -> Result<Volume, VolumeIoError> {
    let series = opts.series;
    let headers = scan::read_headers(&scan::slice_files(dir)?, opts)?;
    let mut groups = group(headers);
    let chosen = match series {
        Some(uid) => groups.remove(uid.trim()),
        None if groups.len() == 1 => groups.pop_first().map(|(_, v)| v),
        None => None,
    };
    let Some(slices) = chosen else {
        return Err(VolumeIoError::SeriesChoice {
            dir: dir.to_path_buf(),
            requested: series.map(str::to_string),
            series: summaries(&group(groups.into_values().flatten().collect())),
        });
    };
    let stack = geometry::stack(dir, slices)?;
    let (rows, columns) = (stack.rows, stack.columns);
    let n = stack.slices.len();
    let slab = rows * columns;
    let len = opts.check_voxels(dir, "Rows × Columns × slices", [columns, rows, n])?;
    let mut data = vec![0.0f32; len];
    // Every slice is tried; the first failure in stacking order is reported, whatever the
    // thread count.
    let results: Vec<Result<(), VolumeIoError>> = data
        .par_chunks_mut(slab)
        .zip(stack.slices.par_iter())
        .map(|(out, slice)| decode::decode_into(slice, rows, columns, out, opts))
        .collect();
    results.into_iter().collect::<Result<(), _>>()?;
    let placed = axes::place(data, [columns, rows, n], &stack.map, stack.first);
    build(dir, placed.dims, placed.spacing, placed.origin, placed.data)
}
