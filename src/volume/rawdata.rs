//! The binary payload shared by NRRD and MetaImage: scalar types, byte order, raw or
//! compressed streams, decoded chunk by chunk straight into f32; and the reverse for writing.
//!
//! Every size the header claims is checked against the bytes actually present before any
//! buffer of that size is allocated, so a corrupted header cannot make us allocate absurd
//! amounts of memory.

use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::read::{MultiGzDecoder, ZlibDecoder};

use super::io::VolumeIoError;
use super::limits::LoadOptions;
use super::nrrd::SampleType;

/// A scalar type as it can appear on disk (reading accepts more types than writing).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }
}

impl From<SampleType> for Scalar {
    fn from(s: SampleType) -> Self {
        match s {
            SampleType::Int8 => Scalar::I8,
            SampleType::Uint8 => Scalar::U8,
            SampleType::Int16 => Scalar::I16,
            SampleType::Uint16 => Scalar::U16,
            SampleType::Int32 => Scalar::I32,
            SampleType::Float32 => Scalar::F32,
            SampleType::Float64 => Scalar::F64,
        }
    }
}

/// How the payload bytes are wrapped in the data file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Compression {
    None,
    /// gzip members (NRRD `encoding: gzip`).
    Gzip,
    /// a zlib stream (MetaImage `CompressedData = True`).
    Zlib,
}

/// Where the payload starts in its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Start {
    /// This many bytes from the start of the file.
    At(u64),
    /// The payload is the last bytes of the file (NRRD `byte skip: -1`, MetaImage
    /// `HeaderSize = -1`); raw data only.
    AtEnd,
}

/// Everything needed to read one payload.
#[derive(Debug, Clone)]
pub(crate) struct Payload {
    pub file: PathBuf,
    pub start: Start,
    pub compression: Compression,
    /// Bytes of decompressed data to drop before the samples (NRRD byte skip with gzip).
    pub skip_decompressed: u64,
    /// Length of the compressed stream when the header gives it.
    pub compressed_len: Option<u64>,
    pub scalar: Scalar,
    pub big_endian: bool,
    pub count: usize,
}

/// Deflate cannot expand data by more than about 1032:1; a header claiming more than this
/// from the compressed length at hand is corrupt and refused before decompressing.
const MAX_DEFLATE_RATIO: u64 = 1100;
const CHUNK_BYTES: usize = 1 << 16;

fn data_err(path: &Path, message: impl Into<String>) -> VolumeIoError {
    VolumeIoError::Data {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn io_err(path: &Path, source: io::Error) -> VolumeIoError {
    VolumeIoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The number of payload bytes `count` samples of `scalar` take, or an error if that does not
/// even fit in a u64.
pub(crate) fn payload_bytes(
    path: &Path,
    count: usize,
    scalar: Scalar,
) -> Result<u64, VolumeIoError> {
    (count as u64)
        .checked_mul(scalar.size() as u64)
        .ok_or_else(|| {
            data_err(
                path,
                format!("{count} samples overflow the addressable size"),
            )
        })
}

/// Reads and decodes the payload into `count` f32 samples, in file order.
pub(crate) fn read_samples(p: &Payload, opts: &LoadOptions<'_>) -> Result<Vec<f32>, VolumeIoError> {
    let path = p.file.as_path();
    let expected = payload_bytes(path, p.count, p.scalar)?;
    let mut file = opts.open(path)?;
    let file_len = file.metadata().map_err(|e| io_err(path, e))?.len();
    let start = match p.start {
        Start::At(s) => s,
        Start::AtEnd => file_len.checked_sub(expected).ok_or_else(|| {
            data_err(
                path,
                format!("truncated: the header declares {expected} bytes of samples but the file has only {file_len}"),
            )
        })?,
    };
    if start > file_len {
        return Err(data_err(
            path,
            format!(
                "the samples should start at byte {start} but the file has only {file_len} bytes"
            ),
        ));
    }
    let available = file_len - start;
    file.seek(SeekFrom::Start(start))
        .map_err(|e| io_err(path, e))?;
    match p.compression {
        Compression::None => {
            if available < expected {
                return Err(data_err(
                    path,
                    format!("truncated: the header declares {expected} bytes of samples ({} × {} bytes) but only {available} follow byte {start}", p.count, p.scalar.size()),
                ));
            }
            if available > expected {
                return Err(data_err(
                    path,
                    format!("size mismatch: {available} bytes follow byte {start} but the header declares {expected} ({} × {} bytes)", p.count, p.scalar.size()),
                ));
            }
            let mut out = Vec::with_capacity(p.count);
            decode_stream(&mut file, p, expected, &mut out, path)?;
            Ok(out)
        }
        Compression::Gzip | Compression::Zlib => {
            let stream_len = match p.compressed_len {
                Some(n) if n > available => {
                    return Err(data_err(
                        path,
                        format!("truncated: the header declares {n} compressed bytes but only {available} follow byte {start}"),
                    ))
                }
                Some(n) => n,
                None => available,
            };
            let wanted = expected.saturating_add(p.skip_decompressed);
            if wanted / MAX_DEFLATE_RATIO > stream_len.saturating_add(1024) {
                return Err(data_err(
                    path,
                    format!("truncated: {stream_len} compressed bytes cannot hold the {expected} bytes of samples the header declares"),
                ));
            }
            let limited = (&mut file).take(stream_len);
            let mut reader: Box<dyn Read + '_> = if p.compression == Compression::Gzip {
                Box::new(MultiGzDecoder::new(io::BufReader::new(limited)))
            } else {
                Box::new(ZlibDecoder::new(io::BufReader::new(limited)))
            };
            if p.skip_decompressed > 0 {
                let skipped = io::copy(
                    &mut (&mut reader).take(p.skip_decompressed),
                    &mut io::sink(),
                )
                .map_err(|e| corrupt(path, e))?;
                if skipped < p.skip_decompressed {
                    return Err(data_err(
                        path,
                        format!("truncated: the decompressed data end after {skipped} bytes, before the byte skip of {}", p.skip_decompressed),
                    ));
                }
            }
            // A plausible claim can still be a lie: reserve for a modest expansion only and
            // let the buffer grow as real samples arrive (see `decode_stream`).
            let guess = stream_len.saturating_mul(4).max(1 << 20) / p.scalar.size() as u64;
            let mut out =
                Vec::with_capacity(p.count.min(usize::try_from(guess).unwrap_or(usize::MAX)));
            decode_stream(&mut reader, p, expected, &mut out, path)?;
            // One byte more than declared means the header and the data disagree.
            let mut extra = [0u8; 1];
            let more = loop {
                match reader.read(&mut extra) {
                    Ok(n) => break n,
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                    Err(e) => return Err(corrupt(path, e)),
                }
            };
            if more > 0 {
                return Err(data_err(
                    path,
                    format!("size mismatch: the decompressed data are longer than the {expected} bytes the header declares"),
                ));
            }
            Ok(out)
        }
    }
}

fn corrupt(path: &Path, e: io::Error) -> VolumeIoError {
    data_err(path, format!("corrupt compressed stream: {e}"))
}

/// Fills as much of `buf` as the reader gives; returns the number of bytes read.
fn fill(r: &mut dyn Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// Decodes exactly `expected` bytes from `r` into `out`, one chunk at a time.
fn decode_stream(
    r: &mut dyn Read,
    p: &Payload,
    expected: u64,
    out: &mut Vec<f32>,
    path: &Path,
) -> Result<(), VolumeIoError> {
    let size = p.scalar.size();
    let chunk = CHUNK_BYTES - CHUNK_BYTES % size;
    let mut buf = vec![0u8; chunk];
    let mut left = expected;
    while left > 0 {
        let want = (left.min(chunk as u64)) as usize;
        let got = fill(r, &mut buf[..want]).map_err(|e| match p.compression {
            Compression::None => io_err(path, e),
            _ => corrupt(path, e),
        })?;
        if got < want {
            let have = expected - left + got as u64;
            return Err(data_err(
                path,
                format!("truncated: the header declares {expected} bytes of samples but the data end after {have}"),
            ));
        }
        let samples = want / size;
        if out.capacity() - out.len() < samples {
            // Double, but never beyond the declared count (Vec's own growth could overshoot).
            let room = (p.count - out.len()).min(out.len().max(samples));
            out.reserve_exact(room);
        }
        decode_chunk(&buf[..want], p.scalar, p.big_endian, out);
        left -= want as u64;
    }
    Ok(())
}

macro_rules! decode_as {
    ($bytes:expr, $out:expr, $big:expr, $t:ty, $n:expr) => {{
        let it = $bytes.chunks_exact($n).map(|c| {
            let a: [u8; $n] = c.try_into().unwrap_or([0; $n]);
            if $big {
                <$t>::from_be_bytes(a)
            } else {
                <$t>::from_le_bytes(a)
            }
        });
        $out.extend(it.map(|v| v as f32));
    }};
}

fn decode_chunk(bytes: &[u8], scalar: Scalar, big: bool, out: &mut Vec<f32>) {
    match scalar {
        Scalar::I8 => out.extend(bytes.iter().map(|&b| b as i8 as f32)),
        Scalar::U8 => out.extend(bytes.iter().map(|&b| b as f32)),
        Scalar::I16 => decode_as!(bytes, out, big, i16, 2),
        Scalar::U16 => decode_as!(bytes, out, big, u16, 2),
        Scalar::I32 => decode_as!(bytes, out, big, i32, 4),
        Scalar::U32 => decode_as!(bytes, out, big, u32, 4),
        Scalar::I64 => decode_as!(bytes, out, big, i64, 8),
        Scalar::U64 => decode_as!(bytes, out, big, u64, 8),
        Scalar::F32 => decode_as!(bytes, out, big, f32, 4),
        Scalar::F64 => decode_as!(bytes, out, big, f64, 8),
    }
}

macro_rules! encode_as {
    ($src:expr, $buf:expr, $big:expr, $conv:expr) => {{
        for &v in $src {
            let x = $conv(v);
            if $big {
                $buf.extend_from_slice(&x.to_be_bytes());
            } else {
                $buf.extend_from_slice(&x.to_le_bytes());
            }
        }
    }};
}

/// Encodes samples in the given type and byte order. Integer types get the sample rounded
/// half away from zero and saturated to the type's range (Rust's float-to-int `as`).
pub(crate) fn write_samples(
    w: &mut dyn Write,
    data: &[f32],
    sample: SampleType,
    big_endian: bool,
) -> io::Result<()> {
    let scalar = Scalar::from(sample);
    let per_chunk = CHUNK_BYTES / scalar.size();
    let mut buf = Vec::with_capacity(CHUNK_BYTES);
    for src in data.chunks(per_chunk) {
        buf.clear();
        match sample {
            SampleType::Int8 => encode_as!(src, buf, big_endian, |v: f32| v.round() as i8),
            SampleType::Uint8 => encode_as!(src, buf, big_endian, |v: f32| v.round() as u8),
            SampleType::Int16 => encode_as!(src, buf, big_endian, |v: f32| v.round() as i16),
            SampleType::Uint16 => encode_as!(src, buf, big_endian, |v: f32| v.round() as u16),
            SampleType::Int32 => encode_as!(src, buf, big_endian, |v: f32| v.round() as i32),
            SampleType::Float32 => encode_as!(src, buf, big_endian, |v: f32| v),
            SampleType::Float64 => encode_as!(src, buf, big_endian, |v: f32| v as f64),
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Resolves a data file named in a header, relative to the header's directory.
pub(crate) fn sibling(header: &Path, name: &str) -> PathBuf {
    let p = Path::new(name);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        header.parent().unwrap_or(Path::new("")).join(p)
    }
}

/// Reads the start of a header file (at most `limit` bytes) for the text parsers.
pub(crate) fn read_prefix(
    path: &Path,
    limit: u64,
    opts: &LoadOptions<'_>,
) -> Result<Vec<u8>, VolumeIoError> {
    let file = opts.open(path)?;
    let mut buf = Vec::new();
    file.take(limit)
        .read_to_end(&mut buf)
        .map_err(|e| io_err(path, e))?;
    Ok(buf)
}

/// Splits a header prefix into lines, returning each line (without `\n` / `\r\n`) with the
/// byte offset just past its terminator. A final line without terminator is included only if
/// `eof` says the prefix is the whole file.
pub(crate) fn lines(buf: &[u8], eof: bool) -> impl Iterator<Item = (&[u8], usize)> {
    let mut pos = 0;
    std::iter::from_fn(move || {
        if pos >= buf.len() {
            return None;
        }
        match buf[pos..].iter().position(|&b| b == b'\n') {
            Some(n) => {
                let mut line = &buf[pos..pos + n];
                if line.last() == Some(&b'\r') {
                    line = &line[..line.len() - 1];
                }
                pos += n + 1;
                Some((line, pos))
            }
            None if eof => {
                let line = &buf[pos..];
                pos = buf.len();
                Some((line, pos))
            }
            None => None,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturates_and_rounds() {
        let mut out = Vec::new();
        write_samples(
            &mut out,
            &[1.5, -1.5, 40000.0, -40000.0, 2.4],
            SampleType::Int16,
            true,
        )
        .unwrap();
        let mut back = Vec::new();
        decode_chunk(&out, Scalar::I16, true, &mut back);
        assert_eq!(back, vec![2.0, -2.0, 32767.0, -32768.0, 2.0]);
        out.clear();
        write_samples(&mut out, &[-3.0, 300.0], SampleType::Uint8, false).unwrap();
        assert_eq!(out, vec![0, 255]);
    }

    #[test]
    fn lines_handle_crlf_and_unterminated_tail() {
        let text = b"a\r\nb\n\ncd";
        let l: Vec<_> = lines(text, false).collect();
        assert_eq!(l, vec![(&b"a"[..], 3), (&b"b"[..], 5), (&b""[..], 6)]);
        let l: Vec<_> = lines(text, true).collect();
        assert_eq!(l.last(), Some(&(&b"cd"[..], 8)));
    }
}
