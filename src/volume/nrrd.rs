//! NRRD reader and writer (attached `.nrrd` and detached `.nhdr`, raw and gzip).
//!
//! Reading covers 3-D scalar volumes: every NRRD type but `block`, both byte orders,
//! `space directions` (axis-aligned, flips applied) or `spacings`, `space origin`, `line skip`
//! and `byte skip` (including -1 for raw data). A detached header names a single data file;
//! `data file: LIST` and numbered file patterns are refused.

use std::io::Write;
use std::path::{Path, PathBuf};

use flate2::write::GzEncoder;

use super::io::{build, field_err, io_err, VolumeIoError};
use super::limits::LoadOptions;
use super::nrrd_header::{geometry, read_header, shorten, Geometry, Header};
use super::orient;
use super::rawdata::{self, Compression, Payload, Start};
use super::Volume;
use crate::fsutil::write_atomic;

/// Sample type on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleType {
    Int8,
    Uint8,
    Int16,
    Uint16,
    Int32,
    Float32,
    Float64,
}

/// Payload encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    Raw,
    Gzip,
}

/// How to write a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    pub sample: SampleType,
    pub encoding: Encoding,
    pub big_endian: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            sample: SampleType::Int16,
            encoding: Encoding::Gzip,
            big_endian: false,
        }
    }
}

pub fn read(path: &Path) -> Result<Volume, VolumeIoError> {
    read_opts(path, &LoadOptions::default())
}

/// Reads with the voxel cap and file access of `opts`; every file is opened through it.
pub fn read_opts(path: &Path, opts: &LoadOptions<'_>) -> Result<Volume, VolumeIoError> {
    let header = read_header(path, opts)?;
    let Geometry {
        dims,
        scalar,
        compression,
        big_endian,
        spacing,
        flip,
        mut origin,
    } = geometry(path, &header)?;
    let get = |name: &str| header.fields.get(name);
    let count = opts.check_voxels(path, "sizes", dims)?;
    let (file, base) = data_location(path, &header)?;
    let line_skip = match get("line skip") {
        Some(f) => f.value.parse::<u64>().map_err(|_| {
            field_err(
                path,
                "line skip",
                Some(f.line),
                format!("`{}` is not a non-negative integer", shorten(&f.value)),
            )
        })?,
        None => 0,
    };
    let base = if line_skip > 0 {
        skip_lines(&file, base, line_skip, opts)?
    } else {
        base
    };
    let byte_skip = match get("byte skip") {
        Some(f) => match f.value.parse::<i64>() {
            Ok(n) if n >= 0 => n as u64,
            Ok(-1) if compression == Compression::None => u64::MAX,
            Ok(-1) => {
                return Err(field_err(
                    path,
                    "byte skip",
                    Some(f.line),
                    "byte skip -1 is only allowed with raw encoding",
                ))
            }
            _ => {
                return Err(field_err(
                    path,
                    "byte skip",
                    Some(f.line),
                    format!(
                        "`{}` is not -1 or a non-negative integer",
                        shorten(&f.value)
                    ),
                ))
            }
        },
        None => 0,
    };
    // The spec applies byte skip to the decompressed stream for compressed encodings.
    let (start, skip_decompressed) = match compression {
        _ if byte_skip == u64::MAX => (Start::AtEnd, 0),
        Compression::None => (Start::At(base.saturating_add(byte_skip)), 0),
        _ => (Start::At(base), byte_skip),
    };
    let payload = Payload {
        file,
        start,
        compression,
        skip_decompressed,
        compressed_len: None,
        scalar,
        big_endian,
        count,
    };
    let mut data = rawdata::read_samples(&payload, opts)?;
    orient::apply_flips(&mut data, dims, spacing, &mut origin, flip);
    build(path, dims, spacing, origin, data)
}

/// The data file and the byte offset where its payload region starts.
fn data_location(path: &Path, header: &Header) -> Result<(PathBuf, u64), VolumeIoError> {
    match header.fields.get("data file") {
        Some(f) => {
            let parts: Vec<&str> = f.value.split_whitespace().collect();
            let err = |m: &str| field_err(path, "data file", Some(f.line), m);
            if parts.first() == Some(&"LIST") {
                return Err(err(
                    "`LIST` (several data files) is not supported: one data file only",
                ));
            }
            let numbered = parts.len() >= 4 && parts[1..4].iter().all(|p| p.parse::<i64>().is_ok());
            if numbered && parts[0].contains('%') {
                return Err(err(
                    "numbered data file patterns are not supported: one data file only",
                ));
            }
            if f.value.is_empty() {
                return Err(err("empty file name"));
            }
            Ok((rawdata::sibling(path, &f.value), 0))
        }
        None => match header.data_offset {
            Some(off) => Ok((path.to_path_buf(), off)),
            None => Err(field_err(
                path,
                "data file",
                None,
                "no blank line ends the header and no `data file` is named: there are no data",
            )),
        },
    }
}

/// The offset just past `n` newlines from `base` in `file`, scanning without keeping lines.
fn skip_lines(
    file: &Path,
    base: u64,
    n: u64,
    opts: &LoadOptions<'_>,
) -> Result<u64, VolumeIoError> {
    use std::io::{BufRead, Seek, SeekFrom};
    let f = opts.open(file)?;
    let mut r = std::io::BufReader::new(f);
    r.seek(SeekFrom::Start(base)).map_err(io_err(file))?;
    let mut pos = base;
    let mut done = 0;
    while done < n {
        let buf = r.fill_buf().map_err(io_err(file))?;
        if buf.is_empty() {
            return Err(VolumeIoError::Data {
                path: file.to_path_buf(),
                message: format!("truncated: the file ends after {done} of the {n} lines to skip"),
            });
        }
        let used = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => {
                done += 1;
                i + 1
            }
            None => buf.len(),
        };
        r.consume(used);
        pos += used as u64;
    }
    Ok(pos)
}

fn type_name(s: SampleType) -> &'static str {
    match s {
        SampleType::Int8 => "int8",
        SampleType::Uint8 => "uint8",
        SampleType::Int16 => "int16",
        SampleType::Uint16 => "uint16",
        SampleType::Int32 => "int32",
        SampleType::Float32 => "float",
        SampleType::Float64 => "double",
    }
}

fn header_text(volume: &Volume, o: WriteOptions, data_file: Option<&str>) -> String {
    let [nx, ny, nz] = volume.dims();
    let [sx, sy, sz] = volume.spacing();
    let [ox, oy, oz] = volume.origin();
    let mut h = String::from("NRRD0004\n# written by isomill\n");
    h += &format!(
        "type: {}\ndimension: 3\nspace dimension: 3\n",
        type_name(o.sample)
    );
    h += &format!("sizes: {nx} {ny} {nz}\n");
    h += &format!("space directions: ({sx:?},0,0) (0,{sy:?},0) (0,0,{sz:?})\n");
    h += "kinds: domain domain domain\n";
    h += &format!("endian: {}\n", if o.big_endian { "big" } else { "little" });
    h += &format!(
        "encoding: {}\n",
        match o.encoding {
            Encoding::Raw => "raw",
            Encoding::Gzip => "gzip",
        }
    );
    h += &format!("space origin: ({ox:?},{oy:?},{oz:?})\n");
    match data_file {
        Some(name) => h += &format!("data file: {name}\n"),
        None => h += "\n",
    }
    h
}

fn write_payload(w: &mut dyn Write, volume: &Volume, o: WriteOptions) -> std::io::Result<()> {
    match o.encoding {
        Encoding::Raw => rawdata::write_samples(w, volume.data(), o.sample, o.big_endian),
        Encoding::Gzip => {
            let mut gz = GzEncoder::new(w, flate2::Compression::default());
            rawdata::write_samples(&mut gz, volume.data(), o.sample, o.big_endian)?;
            gz.finish()?;
            Ok(())
        }
    }
}

/// Writes atomically (temp file + rename). Samples are rounded and clamped to the type.
/// A `.nhdr` path gets a detached header and its data in `<stem>.raw` (or `.raw.gz`) beside
/// it; the data file is written first so the header never names a missing file.
pub fn write(path: &Path, volume: &Volume, options: WriteOptions) -> Result<(), VolumeIoError> {
    let detached = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("nhdr"));
    if detached {
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "volume".into());
        let name = match options.encoding {
            Encoding::Raw => format!("{stem}.raw"),
            Encoding::Gzip => format!("{stem}.raw.gz"),
        };
        let data_path = rawdata::sibling(path, &name);
        write_atomic(&data_path, |w| write_payload(w, volume, options))
            .map_err(io_err(&data_path))?;
        let header = header_text(volume, options, Some(&name));
        write_atomic(path, |w| w.write_all(header.as_bytes())).map_err(io_err(path))
    } else {
        let header = header_text(volume, options, None);
        write_atomic(path, |w| {
            w.write_all(header.as_bytes())?;
            write_payload(w, volume, options)
        })
        .map_err(io_err(path))
    }
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_file_forms() {
        let h = read_header_text(b"NRRD0004\ndata file: LIST\n");
        assert!(matches!(data_location(Path::new("a/x.nhdr"), &h),
            Err(VolumeIoError::Field { ref field, .. }) if field == "data file"));
        let h = read_header_text(b"NRRD0004\ndata file: im%03d.raw 1 10 1\n");
        assert!(data_location(Path::new("a/x.nhdr"), &h).is_err());
        let h = read_header_text(b"NRRD0004\ndata file: sub/im 1.raw\n");
        let (file, base) = data_location(Path::new("a/x.nhdr"), &h).unwrap();
        assert_eq!((file, base), (PathBuf::from("a/sub/im 1.raw"), 0));
        let h = read_header_text(b"NRRD0004\ntype: uchar\n\nDATA");
        let (file, base) = data_location(Path::new("x.nrrd"), &h).unwrap();
        assert_eq!((file, base), (PathBuf::from("x.nrrd"), 22));
    }

    fn read_header_text(text: &[u8]) -> Header {
        super::super::nrrd_header::parse_header(Path::new("x.nhdr"), text, true).unwrap()
    }
}
