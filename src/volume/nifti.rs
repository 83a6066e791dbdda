//! NIfTI-1 volumes (`.nii`, `.nii.gz`, single file) read with the `nifti` crate into f32.
//!
//! - Values: `scl_slope · stored + scl_inter`; a slope of 0 means no scaling (the standard's
//!   rule), a non-finite slope or intercept is refused.
//! - Geometry: the sform when `sform_code > 0`, else the qform when `qform_code > 0`, else
//!   the standard's fallback (pixdim spacing, origin 0). Axis-aligned affines only (flips and
//!   axis swaps are reordered, oblique ones refused). Spatial units are converted to mm.
//! - Frame: NIfTI's world is RAS; it is turned into LPS (x and y negated, a rotation, not a
//!   mirror) so a scan reads the same from NIfTI as from its DICOM series.

use std::io::{BufRead, Read};
use std::path::Path;

use flate2::read::GzDecoder;
use nifti::{InMemNiftiObject, IntoNdArray, NiftiHeader, NiftiObject};

use super::dicom::axes::{axis_map, place};
use super::io::{build, VolumeIoError};
use super::limits::LoadOptions;
use super::Volume;

fn field(path: &Path, field: &str, message: impl Into<String>) -> VolumeIoError {
    VolumeIoError::Field {
        path: path.to_path_buf(),
        field: field.to_string(),
        message: message.into(),
    }
}

/// Size of a NIfTI-1 header, and of the extender that follows it.
const HEADER_BYTES: usize = 348;
const EXTENDER_BYTES: usize = 4;

/// Reads a `.nii` or `.nii.gz` file.
pub fn read(path: &Path) -> Result<Volume, VolumeIoError> {
    read_opts(path, &LoadOptions::default())
}

/// Reads with the voxel cap and file access of `opts`.
///
/// The file is decoded here rather than by the crate's file reader, which trusts what it is
/// given: `sizeof_hdr` must be 348, the samples start at `vox_offset` (the crate reads them
/// right after the extender when there are no extensions, shifting the volume by the
/// padding), the declared size is checked against the cap before the samples are read, and
/// a gzip stream must end with its CRC trailer.
pub fn read_opts(path: &Path, opts: &LoadOptions<'_>) -> Result<Volume, VolumeIoError> {
    let io = super::io::io_err;
    let mut file = std::io::BufReader::new(opts.open(path)?);
    let gzip = file
        .fill_buf()
        .map_err(io(path))?
        .starts_with(&[0x1f, 0x8b]);
    let mut stream: Box<dyn Read + '_> = if gzip {
        Box::new(GzDecoder::new(file))
    } else {
        Box::new(file)
    };
    let data_err = |what: &str, e: std::io::Error| VolumeIoError::Data {
        path: path.to_path_buf(),
        message: format!("{what}: {e}"),
    };
    let mut head = Vec::with_capacity(HEADER_BYTES + EXTENDER_BYTES);
    (&mut stream)
        .take((HEADER_BYTES + EXTENDER_BYTES) as u64)
        .read_to_end(&mut head)
        .map_err(|e| data_err("cannot read as NIfTI", e))?;
    if head.len() < HEADER_BYTES {
        return Err(VolumeIoError::Data {
            path: path.to_path_buf(),
            message: format!(
                "cannot read as NIfTI: {} bytes, shorter than a header",
                head.len()
            ),
        });
    }
    let sizeof_hdr = [head[0], head[1], head[2], head[3]];
    let (le, be) = (
        i32::from_le_bytes(sizeof_hdr),
        i32::from_be_bytes(sizeof_hdr),
    );
    if le != HEADER_BYTES as i32 && be != HEADER_BYTES as i32 {
        return Err(field(
            path,
            "sizeof_hdr",
            format!("{le}: a NIfTI-1 header is {HEADER_BYTES} bytes (NIfTI-2 is not supported)"),
        ));
    }
    let header =
        NiftiHeader::from_reader(&head[..HEADER_BYTES]).map_err(|e| VolumeIoError::Data {
            path: path.to_path_buf(),
            message: format!("cannot read as NIfTI: {}", super::dicom::error_chain(&e)),
        })?;
    if &header.magic != b"n+1\0" {
        return Err(field(
            path,
            "magic",
            format!(
                "{:?}: only single-file NIfTI-1 (`n+1`) is supported",
                String::from_utf8_lossy(&header.magic)
            ),
        ));
    }
    let dims = dims(path, &header)?;
    let voxels = opts.check_voxels(path, "dim", dims)?;
    let vox = header.vox_offset;
    let min_offset = (HEADER_BYTES + EXTENDER_BYTES) as f32;
    if !(vox.is_finite() && vox >= min_offset && vox.fract() == 0.0 && vox < 1e12) {
        return Err(field(
            path,
            "vox_offset",
            format!("{vox}: must be a whole number of bytes ≥ {min_offset}"),
        ));
    }
    let bytes_per = usize::try_from(header.bitpix / 8)
        .ok()
        .filter(|&b| b > 0 && header.bitpix % 8 == 0)
        .ok_or_else(|| {
            field(
                path,
                "bitpix",
                format!("{} is not a whole number of bytes", header.bitpix),
            )
        })?;
    let sample_bytes = voxels
        .checked_mul(bytes_per)
        .ok_or_else(|| field(path, "dim", format!("{dims:?} overflows the sample size")))?;
    // Padding (and any extensions) up to vox_offset are skipped; the crate gets the header,
    // an empty extender and the samples.
    let skip = vox as u64 - (HEADER_BYTES + EXTENDER_BYTES) as u64;
    let skipped = std::io::copy(&mut (&mut stream).take(skip), &mut std::io::sink())
        .map_err(|e| data_err("corrupt data", e))?;
    if head.len() < HEADER_BYTES + EXTENDER_BYTES || skipped < skip {
        return Err(VolumeIoError::Data {
            path: path.to_path_buf(),
            message: format!("truncated: the file ends before vox_offset {vox}"),
        });
    }
    let mut bytes = Vec::new();
    bytes
        .try_reserve_exact(HEADER_BYTES + EXTENDER_BYTES + sample_bytes)
        .map_err(|e| field(path, "dim", format!("{dims:?}: cannot allocate: {e}")))?;
    bytes.extend_from_slice(&head[..HEADER_BYTES]);
    bytes.extend_from_slice(&[0; EXTENDER_BYTES]);
    let got = (&mut stream)
        .take(sample_bytes as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| data_err("corrupt data", e))?;
    if got < sample_bytes {
        return Err(VolumeIoError::Data {
            path: path.to_path_buf(),
            message: format!(
                "truncated: {got} bytes of samples after vox_offset {vox}, {sample_bytes} declared ({dims:?} × {bytes_per} bytes)"
            ),
        });
    }
    if gzip {
        // Reading to the end makes the decoder check the CRC and length trailer.
        std::io::copy(&mut stream, &mut std::io::sink())
            .map_err(|e| data_err("gzip stream (its CRC trailer is checked)", e))?;
    }
    let obj = InMemNiftiObject::from_reader(&bytes[..]).map_err(|e| VolumeIoError::Data {
        path: path.to_path_buf(),
        message: format!("cannot read as NIfTI: {}", super::dicom::error_chain(&e)),
    })?;
    let header = obj.header().clone();
    let (vectors, first) = affine(path, &header)?;
    let map = axis_map(vectors).map_err(|m| field(path, affine_field(&header), m))?;
    for (name, v) in [
        ("scl_slope", header.scl_slope),
        ("scl_inter", header.scl_inter),
    ] {
        if !v.is_finite() {
            return Err(field(path, name, format!("{v} is not finite")));
        }
    }
    let array = obj
        .into_volume()
        .into_ndarray::<f32>()
        .map_err(|e| VolumeIoError::Data {
            path: path.to_path_buf(),
            message: super::dicom::error_chain(&e),
        })?;
    // The crate builds the array in Fortran order: the raw buffer is x fastest, as ours.
    let (data, offset) = array.into_raw_vec_and_offset();
    if offset.unwrap_or(0) != 0 || data.len() != voxels {
        return Err(VolumeIoError::Data {
            path: path.to_path_buf(),
            message: format!("{} samples for dimensions {dims:?}", data.len()),
        });
    }
    let placed = place(data, dims, &map, first);
    build(
        path,
        placed.dims,
        placed.spacing,
        placed.origin,
        placed.data,
    )
}

fn affine_field(h: &NiftiHeader) -> &'static str {
    if h.sform_code > 0 {
        "srow_x/srow_y/srow_z (sform)"
    } else if h.qform_code > 0 {
        "quatern_b/c/d (qform)"
    } else {
        "pixdim"
    }
}

/// The three spatial dimensions; a 4-D file is accepted only with one time point.
fn dims(path: &Path, h: &NiftiHeader) -> Result<[usize; 3], VolumeIoError> {
    let rank = h.dim[0] as usize;
    if !(1..=7).contains(&rank) {
        return Err(field(
            path,
            "dim",
            format!("dim[0] = {rank} is not a rank 1 to 7"),
        ));
    }
    let mut d = [1usize; 3];
    for (a, v) in d.iter_mut().enumerate().take(rank.min(3)) {
        *v = h.dim[a + 1] as usize;
        if *v == 0 {
            return Err(field(path, "dim", format!("dim[{}] is 0", a + 1)));
        }
    }
    if let Some(extra) = (4..=rank).find(|&i| h.dim[i] > 1) {
        return Err(field(
            path,
            "dim",
            format!(
                "dim[{extra}] = {}: only one 3-D volume per file is supported (dim {:?})",
                h.dim[extra],
                &h.dim[1..=rank]
            ),
        ));
    }
    Ok(d)
}

/// Millimetres per spatial unit of `xyzt_units` (unknown is taken as mm, as readers do).
fn unit_mm(h: &NiftiHeader) -> f64 {
    match h.xyzt_units & 0x07 {
        1 => 1000.0,
        3 => 0.001,
        _ => 1.0,
    }
}

/// World vector of each voxel axis and position of voxel 0, in LPS mm.
fn affine(path: &Path, h: &NiftiHeader) -> Result<([[f64; 3]; 3], [f64; 3]), VolumeIoError> {
    let (mut m, mut t) = if h.sform_code > 0 {
        let rows = [h.srow_x, h.srow_y, h.srow_z].map(|r| r.map(f64::from));
        let m: [[f64; 3]; 3] = std::array::from_fn(|a| std::array::from_fn(|r| rows[r][a]));
        (m, [rows[0][3], rows[1][3], rows[2][3]])
    } else {
        let pix = |i: usize| -> Result<f64, VolumeIoError> {
            let p = f64::from(h.pixdim[i]);
            if p.is_finite() && p > 0.0 {
                Ok(p)
            } else {
                Err(field(
                    path,
                    "pixdim",
                    format!("pixdim[{i}] = {p} must be positive"),
                ))
            }
        };
        let s = [pix(1)?, pix(2)?, pix(3)?];
        if h.qform_code > 0 {
            let (b, c, d) = (
                f64::from(h.quatern_b),
                f64::from(h.quatern_c),
                f64::from(h.quatern_d),
            );
            let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
            let r = [
                [
                    a * a + b * b - c * c - d * d,
                    2.0 * (b * c - a * d),
                    2.0 * (b * d + a * c),
                ],
                [
                    2.0 * (b * c + a * d),
                    a * a + c * c - b * b - d * d,
                    2.0 * (c * d - a * b),
                ],
                [
                    2.0 * (b * d - a * c),
                    2.0 * (c * d + a * b),
                    a * a + d * d - c * c - b * b,
                ],
            ];
            let qfac = if h.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
            let scale = [s[0], s[1], qfac * s[2]];
            let m = std::array::from_fn(|a| std::array::from_fn(|row| r[row][a] * scale[a]));
            let t = [h.quatern_x, h.quatern_y, h.quatern_z].map(f64::from);
            (m, t)
        } else {
            tracing::warn!(path = %path.display(), "no sform or qform: using pixdim spacing and origin 0");
            let m =
                std::array::from_fn(|a| std::array::from_fn(|r| if r == a { s[a] } else { 0.0 }));
            (m, [0.0; 3])
        }
    };
    let unit = unit_mm(h);
    for v in m.iter_mut() {
        *v = [-v[0] * unit, -v[1] * unit, v[2] * unit];
    }
    t = [-t[0] * unit, -t[1] * unit, t[2] * unit];
    if t.iter().any(|c| !c.is_finite()) {
        return Err(field(
            path,
            affine_field(h),
            format!("offset {t:?} is not finite"),
        ));
    }
    Ok((m, t))
}
