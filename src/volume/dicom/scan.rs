//! The first pass over a DICOM folder: read every file's header (stopping before the pixel
//! data, so this pass costs little I/O) and keep what grouping, sorting and decoding need.

use std::path::{Path, PathBuf};

use dicom_dictionary_std::{tags, uids};
use dicom_object::file::ReadPreamble;
use dicom_object::{DefaultDicomObject, OpenFileOptions, Tag};

use crate::volume::limits::LoadOptions;
use rayon::prelude::*;

use crate::volume::io::VolumeIoError;

/// What one slice file says about itself. Attributes only the chosen series needs are
/// optional here and checked by [`SliceHeader::geometry`], so a stray non-image object in
/// another series does not stop the folder from loading.
#[derive(Debug, Clone)]
pub(crate) struct SliceHeader {
    pub path: PathBuf,
    pub series_uid: String,
    pub series_description: String,
    pub transfer_syntax: String,
    pub position: Option<[f64; 3]>,
    pub orientation: Option<[f64; 6]>,
    /// (row spacing, column spacing): the distance between rows first, as DICOM orders it.
    pub pixel_spacing: Option<[f64; 2]>,
    pub rows: Option<u16>,
    pub columns: Option<u16>,
    pub frames: u32,
    pub slope: f64,
    pub intercept: f64,
}

/// The geometry attributes of a slice, all present.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Geometry {
    pub position: [f64; 3],
    pub orientation: [f64; 6],
    pub pixel_spacing: [f64; 2],
    pub rows: usize,
    pub columns: usize,
}

impl SliceHeader {
    /// The geometry, or an error naming the file and the first missing attribute.
    pub fn geometry(&self) -> Result<Geometry, VolumeIoError> {
        let missing = |name: &str| dicom_err(&self.path, format!("no {name}: not an image slice"));
        if self.frames != 1 {
            return Err(dicom_err(
                &self.path,
                format!(
                    "{} frames in one file: multi-frame (enhanced) objects are not supported",
                    self.frames
                ),
            ));
        }
        Ok(Geometry {
            position: self
                .position
                .ok_or_else(|| missing("Image Position (Patient) (0020,0032)"))?,
            orientation: self
                .orientation
                .ok_or_else(|| missing("Image Orientation (Patient) (0020,0037)"))?,
            pixel_spacing: self
                .pixel_spacing
                .ok_or_else(|| missing("Pixel Spacing (0028,0030)"))?,
            rows: self.rows.ok_or_else(|| missing("Rows (0028,0010)"))? as usize,
            columns: self.columns.ok_or_else(|| missing("Columns (0028,0011)"))? as usize,
        })
    }
}

pub(crate) fn dicom_err(path: &Path, message: impl Into<String>) -> VolumeIoError {
    VolumeIoError::Dicom {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// An error and the errors that caused it, on one line: the DICOM crates put the useful part
/// (which element, which byte) in the sources.
pub(crate) fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let m = c.to_string();
        if !s.contains(&m) {
            s += ": ";
            s += &m;
        }
        cur = c.source();
    }
    s
}

/// The files of a folder that should be slices: every regular file except hidden ones and
/// `DICOMDIR` (a directory index, never a slice). Sorted by name only to make error reports
/// repeatable; slice order comes from positions.
pub(crate) fn slice_files(dir: &Path) -> Result<Vec<PathBuf>, VolumeIoError> {
    let io = crate::volume::io::io_err;
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') || name.eq_ignore_ascii_case("DICOMDIR") {
            continue;
        }
        let path = entry.path();
        let kind = entry.file_type().map_err(io(&path))?;
        if kind.is_dir() {
            tracing::warn!(path = %path.display(), "sub-folder ignored: a series is read from one folder");
            continue;
        }
        files.push(path);
    }
    files.sort();
    Ok(files)
}

/// Reads the headers of all `files` in parallel; the first failure (in file-name order) is
/// reported. Directory objects met under another name are dropped.
pub(crate) fn read_headers(
    files: &[PathBuf],
    opts: &LoadOptions<'_>,
) -> Result<Vec<SliceHeader>, VolumeIoError> {
    let read: Vec<Result<Option<SliceHeader>, VolumeIoError>> =
        files.par_iter().map(|p| read_header(p, opts)).collect();
    let mut out = Vec::with_capacity(read.len());
    for r in read {
        if let Some(h) = r? {
            out.push(h);
        }
    }
    Ok(out)
}

fn read_header(path: &Path, opts: &LoadOptions<'_>) -> Result<Option<SliceHeader>, VolumeIoError> {
    let file = std::io::BufReader::new(opts.open(path)?);
    let obj = OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .read_preamble(ReadPreamble::Always)
        .from_reader(file)
        .map_err(|e| {
            dicom_err(
                path,
                format!(
                    "cannot read as a DICOM file (Part 10, with the DICM preamble): {}",
                    chain(&e)
                ),
            )
        })?;
    if obj
        .meta()
        .media_storage_sop_class_uid()
        .trim_end_matches('\0')
        == uids::MEDIA_STORAGE_DIRECTORY_STORAGE
    {
        return Ok(None);
    }
    let series_uid = text(&obj, tags::SERIES_INSTANCE_UID)
        .ok_or_else(|| dicom_err(path, "no Series Instance UID (0020,000E)"))?;
    let floats = |tag: Tag, name: &str, n: usize| -> Result<Option<Vec<f64>>, VolumeIoError> {
        let Some(e) = obj.get(tag) else {
            return Ok(None);
        };
        let v = e
            .to_multi_float64()
            .map_err(|err| dicom_err(path, format!("{name}: {}", chain(&err))))?;
        if v.len() != n || v.iter().any(|x| !x.is_finite()) {
            return Err(dicom_err(
                path,
                format!("{name}: expected {n} finite numbers, found {v:?}"),
            ));
        }
        Ok(Some(v))
    };
    let uint = |tag: Tag, name: &str| -> Result<Option<u32>, VolumeIoError> {
        match obj.get(tag) {
            None => Ok(None),
            Some(e) => e
                .to_int::<u32>()
                .map(Some)
                .map_err(|err| dicom_err(path, format!("{name}: {}", chain(&err)))),
        }
    };
    let small = |v: Option<u32>, name: &str| -> Result<Option<u16>, VolumeIoError> {
        v.map(|x| {
            u16::try_from(x).map_err(|_| dicom_err(path, format!("{name} {x} is out of range")))
        })
        .transpose()
    };
    let position = floats(tags::IMAGE_POSITION_PATIENT, "Image Position (Patient)", 3)?
        .map(|v| [v[0], v[1], v[2]]);
    let orientation = floats(
        tags::IMAGE_ORIENTATION_PATIENT,
        "Image Orientation (Patient)",
        6,
    )?
    .map(|v| [v[0], v[1], v[2], v[3], v[4], v[5]]);
    let pixel_spacing = floats(tags::PIXEL_SPACING, "Pixel Spacing", 2)?.map(|v| [v[0], v[1]]);
    if let Some(s) = pixel_spacing {
        if s.iter().any(|&x| x <= 0.0) {
            return Err(dicom_err(
                path,
                format!("Pixel Spacing {s:?} must be positive"),
            ));
        }
    }
    let slope = floats(tags::RESCALE_SLOPE, "Rescale Slope", 1)?.map_or(1.0, |v| v[0]);
    let intercept = floats(tags::RESCALE_INTERCEPT, "Rescale Intercept", 1)?.map_or(0.0, |v| v[0]);
    if slope == 0.0 {
        return Err(dicom_err(path, "Rescale Slope is 0"));
    }
    Ok(Some(SliceHeader {
        path: path.to_path_buf(),
        series_uid,
        series_description: text(&obj, tags::SERIES_DESCRIPTION).unwrap_or_default(),
        transfer_syntax: obj
            .meta()
            .transfer_syntax()
            .trim_end_matches('\0')
            .to_string(),
        position,
        orientation,
        pixel_spacing,
        rows: small(uint(tags::ROWS, "Rows")?, "Rows")?,
        columns: small(uint(tags::COLUMNS, "Columns")?, "Columns")?,
        frames: uint(tags::NUMBER_OF_FRAMES, "Number of Frames")?.unwrap_or(1),
        slope,
        intercept,
    }))
}

/// A text attribute without DICOM's padding, if present and not empty.
fn text(obj: &DefaultDicomObject, tag: Tag) -> Option<String> {
    let v = obj.get(tag)?.to_str().ok()?;
    let v = v.trim_matches(|c: char| c == '\0' || c.is_whitespace());
    (!v.is_empty()).then(|| v.to_string())
}
