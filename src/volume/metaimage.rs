//! MetaImage reader and writer (`.mha`, and `.mhd` with `ElementDataFile`).
//!
//! Reading covers 3-D single-channel volumes of every `MET_*` scalar type (MET_LONG and
//! MET_ULONG are 4 bytes, as in MetaIO), either byte order, raw or zlib-compressed data,
//! axis-aligned `TransformMatrix` with flips applied. `HeaderSize` skips bytes at the start
//! of an external data file (-1: the data are the file's last bytes); it is ignored for
//! `LOCAL` data, which start right after the `ElementDataFile` line. `LIST` and numbered
//! file patterns are refused.

use std::io::Write;
use std::path::Path;

use flate2::write::ZlibEncoder;

use super::io::{build, field_err, io_err, VolumeIoError};
use super::limits::LoadOptions;
use super::metaimage_header::{parse_header, parse_type, Fields, HEADER_LIMIT};
use super::nrrd::SampleType;
use super::orient;
use super::rawdata::{self, Compression, Payload, Start};
use super::Volume;
use crate::fsutil::write_atomic;

/// How to write a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    pub sample: SampleType,
    /// zlib-compress the data (`CompressedData = True`).
    pub compressed: bool,
    /// Most significant byte first (`BinaryDataByteOrderMSB = True`).
    pub big_endian: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            sample: SampleType::Int16,
            compressed: true,
            big_endian: false,
        }
    }
}

pub fn read(path: &Path) -> Result<Volume, VolumeIoError> {
    read_opts(path, &LoadOptions::default())
}

/// Reads with the voxel cap and file access of `opts`; every file is opened through it.
pub fn read_opts(path: &Path, opts: &LoadOptions<'_>) -> Result<Volume, VolumeIoError> {
    let prefix = rawdata::read_prefix(path, HEADER_LIMIT + 1, opts)?;
    let eof = prefix.len() as u64 <= HEADER_LIMIT;
    let header = parse_header(path, &prefix, eof)?;
    let fs = Fields { path, h: &header };

    if let Some(f) = fs.get(&["ObjectType"]) {
        if !f.value.eq_ignore_ascii_case("image") {
            return Err(fs.err(f, format!("object type `{}` is not an image", f.value)));
        }
    }
    match fs.integer("NDims")? {
        Some((3, _)) => {}
        Some((n, f)) => {
            return Err(fs.err(
                f,
                format!("only 3-D volumes are supported, this file has NDims = {n}"),
            ))
        }
        None => return Err(field_err(path, "NDims", None, "required field is missing")),
    }
    if let Some((c, f)) = fs.integer("ElementNumberOfChannels")? {
        if c != 1 {
            return Err(fs.err(
                f,
                format!("{c} channels: only scalar volumes (1 channel) are supported"),
            ));
        }
    }
    if fs.boolean(&["BinaryData"])? == Some(false) {
        let f = fs.need("BinaryData")?;
        return Err(fs.err(f, "ASCII (non-binary) data are not supported"));
    }

    let f = fs.need("DimSize")?;
    let mut dims = [0usize; 3];
    let parts: Vec<&str> = f.value.split_whitespace().collect();
    if parts.len() != 3 {
        return Err(fs.err(f, format!("{} sizes, 3 expected", parts.len())));
    }
    for (axis, (d, p)) in dims.iter_mut().zip(&parts).enumerate() {
        *d = p.parse::<usize>().ok().filter(|&n| n > 0).ok_or_else(|| {
            fs.err(
                f,
                format!("size `{p}` of axis {axis} is not a positive integer"),
            )
        })?;
    }

    let f = fs.need("ElementType")?;
    let scalar = parse_type(&f.value).ok_or_else(|| {
        fs.err(
            f,
            format!("unknown or unsupported element type `{}`", f.value),
        )
    })?;

    let spacing_field = fs.get(&["ElementSpacing", "ElementSize"]);
    let spacing = match spacing_field {
        Some(f) => {
            let v = fs.numbers(f, 3)?;
            for (axis, &s) in v.iter().enumerate() {
                if s <= 0.0 {
                    return Err(fs.err(f, format!("spacing {s} of axis {axis} must be positive")));
                }
            }
            [v[0], v[1], v[2]]
        }
        None => {
            tracing::warn!(path = %path.display(), "no ElementSpacing: assuming 1 mm voxels");
            [1.0; 3]
        }
    };
    let mut origin = match fs.get(&["Offset", "Origin", "Position"]) {
        Some(f) => {
            let v = fs.numbers(f, 3)?;
            [v[0], v[1], v[2]]
        }
        None => [0.0; 3],
    };
    let flip = match fs.get(&["TransformMatrix", "Rotation", "Orientation"]) {
        Some(f) => {
            let m = fs.numbers(f, 9)?;
            let mut vectors = [[0.0; 3]; 3];
            for axis in 0..3 {
                let d = &m[3 * axis..3 * axis + 3];
                let norm = d.iter().map(|x| x * x).sum::<f64>().sqrt();
                if (norm - 1.0).abs() > 1e-4 {
                    return Err(fs.err(
                        f,
                        format!("direction {d:?} of axis {axis} is not a unit vector"),
                    ));
                }
                for c in 0..3 {
                    vectors[axis][c] = d[c] * spacing[axis];
                }
            }
            orient::axis_aligned(vectors).map_err(|m| fs.err(f, m))?.1
        }
        None => [false; 3],
    };

    let big_endian = fs
        .boolean(&["BinaryDataByteOrderMSB", "ElementByteOrderMSB"])?
        .unwrap_or(false);
    let compressed = fs.boolean(&["CompressedData"])?.unwrap_or(false);
    let compressed_len = match fs.integer("CompressedDataSize")? {
        Some((n, _)) if n >= 0 && compressed => Some(n as u64),
        Some((_, _)) if !compressed => None,
        Some((n, f)) => return Err(fs.err(f, format!("{n} is negative"))),
        None => None,
    };

    let f = fs.need("ElementDataFile")?;
    let (file, start) = if f.value.eq_ignore_ascii_case("LOCAL") {
        (path.to_path_buf(), Start::At(header.data_offset))
    } else {
        let parts: Vec<&str> = f.value.split_whitespace().collect();
        if parts.first() == Some(&"LIST") {
            return Err(fs.err(
                f,
                "`LIST` (several data files) is not supported: one data file only",
            ));
        }
        if parts.len() >= 4 && parts[0].contains('%') {
            return Err(fs.err(
                f,
                "numbered data file patterns are not supported: one data file only",
            ));
        }
        if f.value.is_empty() {
            return Err(fs.err(f, "empty file name"));
        }
        let start = match fs.integer("HeaderSize")? {
            None => Start::At(0),
            Some((n, _)) if n >= 0 => Start::At(n as u64),
            Some((-1, _)) if !compressed => Start::AtEnd,
            Some((n, hf)) => {
                return Err(fs.err(
                    hf,
                    format!("{n} is not allowed (-1 works with uncompressed data only)"),
                ))
            }
        };
        (rawdata::sibling(path, &f.value), start)
    };

    let count = opts.check_voxels(path, "DimSize", dims)?;
    let payload = Payload {
        file,
        start,
        compression: if compressed {
            Compression::Zlib
        } else {
            Compression::None
        },
        skip_decompressed: 0,
        compressed_len,
        scalar,
        big_endian,
        count,
    };
    let mut data = rawdata::read_samples(&payload, opts)?;
    orient::apply_flips(&mut data, dims, spacing, &mut origin, flip);
    build(path, dims, spacing, origin, data)
}

fn type_name(s: SampleType) -> &'static str {
    match s {
        SampleType::Int8 => "MET_CHAR",
        SampleType::Uint8 => "MET_UCHAR",
        SampleType::Int16 => "MET_SHORT",
        SampleType::Uint16 => "MET_USHORT",
        SampleType::Int32 => "MET_INT",
        SampleType::Float32 => "MET_FLOAT",
        SampleType::Float64 => "MET_DOUBLE",
    }
}

fn header_text(
    v: &Volume,
    o: WriteOptions,
    compressed_len: Option<usize>,
    data_file: &str,
) -> String {
    let [nx, ny, nz] = v.dims();
    let [sx, sy, sz] = v.spacing();
    let [ox, oy, oz] = v.origin();
    let tf = |b: bool| if b { "True" } else { "False" };
    let mut h = String::from("ObjectType = Image\nNDims = 3\nBinaryData = True\n");
    h += &format!("BinaryDataByteOrderMSB = {}\n", tf(o.big_endian));
    h += &format!("CompressedData = {}\n", tf(o.compressed));
    if let Some(n) = compressed_len {
        h += &format!("CompressedDataSize = {n}\n");
    }
    h += "TransformMatrix = 1 0 0 0 1 0 0 0 1\n";
    h += &format!("Offset = {ox:?} {oy:?} {oz:?}\n");
    h += &format!("ElementSpacing = {sx:?} {sy:?} {sz:?}\n");
    h += &format!("DimSize = {nx} {ny} {nz}\n");
    h += &format!("ElementType = {}\n", type_name(o.sample));
    h += &format!("ElementDataFile = {data_file}\n");
    h
}

/// Writes atomically (temp file + rename). Samples are rounded and saturated to the type.
/// A `.mhd` path gets its data in `<stem>.raw` (or `.zraw` compressed) beside it, written
/// first. Compressed data are built in memory first because the header records their size.
pub fn write(path: &Path, volume: &Volume, options: WriteOptions) -> Result<(), VolumeIoError> {
    let compressed = if options.compressed {
        let mut z = ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        rawdata::write_samples(&mut z, volume.data(), options.sample, options.big_endian)
            .and_then(|()| z.finish())
            .map(Some)
            .map_err(io_err(path))?
    } else {
        None
    };
    let payload = |w: &mut dyn Write| match &compressed {
        Some(bytes) => w.write_all(bytes),
        None => rawdata::write_samples(w, volume.data(), options.sample, options.big_endian),
    };
    let clen = compressed.as_ref().map(Vec::len);
    let detached = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mhd"));
    if detached {
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "volume".into());
        let name = format!("{stem}.{}", if options.compressed { "zraw" } else { "raw" });
        let data_path = rawdata::sibling(path, &name);
        write_atomic(&data_path, |w| payload(w)).map_err(io_err(&data_path))?;
        let header = header_text(volume, options, clen, &name);
        write_atomic(path, |w| w.write_all(header.as_bytes())).map_err(io_err(path))
    } else {
        let header = header_text(volume, options, clen, "LOCAL");
        write_atomic(path, |w| {
            w.write_all(header.as_bytes())?;
            payload(w)
        })
        .map_err(io_err(path))
    }
}
