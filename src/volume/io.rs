//! Loading and saving volumes by file name: the format follows the extension.
//! NRRD `.nrrd`/`.nhdr`, MetaImage `.mha`/`.mhd`, NIfTI `.nii`/`.nii.gz` (read only) and a
//! directory, read as a DICOM series (read only).

use std::path::{Path, PathBuf};
use thiserror::Error;

use super::limits::LoadOptions;
use super::Volume;

/// Every way reading or writing a volume file can fail. Each names the file, and the field or
/// line where there is one.
#[derive(Debug, Error)]
pub enum VolumeIoError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: line {line}: {message}")]
    Header {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: field `{field}`: {message}")]
    Field {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{path}: data: {message}")]
    Data { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Invalid {
        path: PathBuf,
        source: super::VolumeError,
    },
    #[error("{path}: unknown volume format (expected .nrrd, .nhdr, .mha, .mhd, .nii, .nii.gz or a DICOM folder)")]
    UnknownFormat { path: PathBuf },
    #[error("{path}: {format} files can be read but not written (write .nrrd or .mha)")]
    ReadOnlyFormat { path: PathBuf, format: &'static str },
    /// One DICOM file cannot be used: unreadable, corrupt, a missing or bad attribute.
    #[error("{path}: DICOM: {message}")]
    Dicom { path: PathBuf, message: String },
    /// The pixel data of a DICOM file use a transfer syntax no built-in decoder handles.
    #[error("{path}: DICOM transfer syntax {uid} ({name}) is not supported: {reason} (convert the series to an uncompressed transfer syntax first)")]
    UnsupportedTransferSyntax {
        path: PathBuf,
        uid: String,
        name: String,
        reason: String,
    },
    /// The folder holds more than one series and none (or an absent one) was chosen.
    #[error("{dir}: {}", series_message(.requested.as_deref(), .series))]
    SeriesChoice {
        dir: PathBuf,
        requested: Option<String>,
        series: Vec<super::dicom::SeriesSummary>,
    },
    /// The header declares more voxels than the load may build (refused before allocating).
    #[error("{path}: field `{field}`: {dims:?} is {voxels} voxels ({}), over the cap of {max} voxels (raise max_voxels / --max-voxels if the machine has the memory)", super::limits::human_bytes(.voxels.saturating_mul(4)))]
    TooLarge {
        path: PathBuf,
        field: String,
        dims: [usize; 3],
        voxels: u128,
        max: u64,
    },
    /// The slices of a series do not form a regular grid (gaps, duplicates, mixed geometry).
    #[error("{dir}: series {series_uid}: {message}")]
    SeriesGeometry {
        dir: PathBuf,
        series_uid: String,
        message: String,
    },
}

fn series_message(requested: Option<&str>, series: &[super::dicom::SeriesSummary]) -> String {
    let mut m = match requested {
        Some(uid) => format!("no series with UID {uid} here; the series found are:"),
        None if series.is_empty() => return "no DICOM image slices found".to_string(),
        None => format!(
            "{} series in one folder: choose one with --series UID:",
            series.len()
        ),
    };
    for s in series {
        m += &format!("\n  {s}");
    }
    m
}

/// The file formats we read and write, as named by the extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `.nrrd` (attached header) or `.nhdr` (detached header).
    Nrrd,
    /// `.mha` (one file) or `.mhd` (header naming a data file).
    MetaImage,
    /// `.nii` or `.nii.gz` (read only).
    Nifti,
}

impl Format {
    /// The format a file name's extension (case-insensitive) names, if any.
    pub fn from_path(path: &Path) -> Option<Format> {
        let name = path.file_name()?.to_str()?.to_ascii_lowercase();
        if name.ends_with(".nii.gz") {
            return Some(Format::Nifti);
        }
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "nrrd" | "nhdr" => Some(Format::Nrrd),
            "mha" | "mhd" => Some(Format::MetaImage),
            "nii" => Some(Format::Nifti),
            _ => None,
        }
    }
}

/// Reads a volume, choosing the reader from the file's extension; a directory is read as a
/// DICOM series (refused if it mixes series: see [`load_with`]).
pub fn load(path: &Path) -> Result<Volume, VolumeIoError> {
    load_with(path, None)
}

/// Like [`load`], with the Series Instance UID to pick from a DICOM folder holding several
/// series (ignored for other formats).
pub fn load_with(path: &Path, series: Option<&str>) -> Result<Volume, VolumeIoError> {
    load_opts(
        path,
        &LoadOptions {
            series,
            ..LoadOptions::default()
        },
    )
}

/// Like [`load`], with every option: the DICOM series, the voxel cap and how files are
/// opened.
pub fn load_opts(path: &Path, opts: &LoadOptions<'_>) -> Result<Volume, VolumeIoError> {
    if path.is_dir() {
        return super::dicom::read_series_opts(path, opts);
    }
    match Format::from_path(path) {
        Some(Format::Nrrd) => super::nrrd::read_opts(path, opts),
        Some(Format::MetaImage) => super::metaimage::read_opts(path, opts),
        Some(Format::Nifti) => super::nifti::read_opts(path, opts),
        None => Err(VolumeIoError::UnknownFormat {
            path: path.to_path_buf(),
        }),
    }
}

/// Writes a volume, choosing the writer from the file's extension. The samples are stored as
/// compressed float32 so nothing is lost; `.nhdr` / `.mhd` get a data file next to them. Use
/// [`super::nrrd::write`] or [`super::metaimage::write`] to choose the type or encoding.
pub fn save(path: &Path, volume: &Volume) -> Result<(), VolumeIoError> {
    match Format::from_path(path) {
        Some(Format::Nrrd) => super::nrrd::write(
            path,
            volume,
            super::nrrd::WriteOptions {
                sample: super::nrrd::SampleType::Float32,
                encoding: super::nrrd::Encoding::Gzip,
                big_endian: false,
            },
        ),
        Some(Format::MetaImage) => super::metaimage::write(
            path,
            volume,
            super::metaimage::WriteOptions {
                sample: super::nrrd::SampleType::Float32,
                compressed: true,
                big_endian: false,
            },
        ),
        Some(Format::Nifti) => Err(VolumeIoError::ReadOnlyFormat {
            path: path.to_path_buf(),
            format: "NIfTI",
        }),
        None => Err(VolumeIoError::UnknownFormat {
            path: path.to_path_buf(),
        }),
    }
}

/// Field error with an optional header line number in the message.
pub(crate) fn field_err(
    path: &Path,
    field: &str,
    line: Option<usize>,
    message: impl std::fmt::Display,
) -> VolumeIoError {
    let message = match line {
        Some(l) => format!("{message} (line {l})"),
        None => message.to_string(),
    };
    VolumeIoError::Field {
        path: path.to_path_buf(),
        field: field.to_string(),
        message,
    }
}

pub(crate) fn header_err(path: &Path, line: usize, message: impl Into<String>) -> VolumeIoError {
    VolumeIoError::Header {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}

/// Builds the volume, wrapping a refusal (NaN samples and the like) with the file's name.
pub(crate) fn build(
    path: &Path,
    dims: [usize; 3],
    spacing: [f64; 3],
    origin: [f64; 3],
    data: Vec<f32>,
) -> Result<Volume, VolumeIoError> {
    Volume::new(dims, spacing, origin, data).map_err(|source| VolumeIoError::Invalid {
        path: path.to_path_buf(),
        source,
    })
}

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> VolumeIoError + '_ {
    move |source| VolumeIoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extension_picks_the_format() {
        assert_eq!(Format::from_path(Path::new("a/b.NRRD")), Some(Format::Nrrd));
        assert_eq!(Format::from_path(Path::new("b.nhdr")), Some(Format::Nrrd));
        assert_eq!(
            Format::from_path(Path::new("b.mha")),
            Some(Format::MetaImage)
        );
        assert_eq!(
            Format::from_path(Path::new("b.Mhd")),
            Some(Format::MetaImage)
        );
        assert_eq!(Format::from_path(Path::new("b.nii")), Some(Format::Nifti));
        assert_eq!(
            Format::from_path(Path::new("a/b.NII.gz")),
            Some(Format::Nifti)
        );
        assert_eq!(Format::from_path(Path::new("b.gz")), None);
        assert!(matches!(
            load(Path::new("x.vtk")),
            Err(VolumeIoError::UnknownFormat { .. })
        ));
    }
}
