//! Decoding one slice's pixel data into f32 modality values (HU for CT). The samples are
//! unpacked here rather than through the crate's modality LUT: that LUT is built over every
//! stored value and fails on CT's signed 16-bit range, and doing it ourselves lets each slice
//! carry its own Rescale Slope/Intercept.

use std::path::Path;

use dicom_object::file::ReadPreamble;
use dicom_object::OpenFileOptions;

use crate::volume::limits::LoadOptions;
use dicom_pixeldata::{PixelDecoder, PixelRepresentation};

use super::scan::{chain, dicom_err, SliceHeader};
use crate::volume::io::VolumeIoError;

/// Names of the transfer syntaxes CT files commonly use, for error messages.
fn transfer_syntax_name(uid: &str) -> &'static str {
    match uid {
        "1.2.840.10008.1.2" => "Implicit VR Little Endian",
        "1.2.840.10008.1.2.1" => "Explicit VR Little Endian",
        "1.2.840.10008.1.2.1.99" => "Deflated Explicit VR Little Endian",
        "1.2.840.10008.1.2.2" => "Explicit VR Big Endian",
        "1.2.840.10008.1.2.4.50" => "JPEG Baseline, 8-bit",
        "1.2.840.10008.1.2.4.51" => "JPEG Extended, 12-bit",
        "1.2.840.10008.1.2.4.57" => "JPEG Lossless",
        "1.2.840.10008.1.2.4.70" => "JPEG Lossless SV1",
        "1.2.840.10008.1.2.4.80" => "JPEG-LS Lossless",
        "1.2.840.10008.1.2.4.81" => "JPEG-LS Near-Lossless",
        "1.2.840.10008.1.2.4.90" => "JPEG 2000 Lossless",
        "1.2.840.10008.1.2.4.91" => "JPEG 2000",
        "1.2.840.10008.1.2.4.201" => "HTJ2K Lossless",
        "1.2.840.10008.1.2.4.203" => "HTJ2K",
        "1.2.840.10008.1.2.5" => "RLE Lossless",
        _ => "unknown",
    }
}

fn is_native(uid: &str) -> bool {
    matches!(
        uid,
        "1.2.840.10008.1.2"
            | "1.2.840.10008.1.2.1"
            | "1.2.840.10008.1.2.1.99"
            | "1.2.840.10008.1.2.2"
    )
}

/// Reads `slice`'s file again in full, decodes its pixels and writes `rows × columns` values,
/// row by row, into `out`.
pub(crate) fn decode_into(
    slice: &SliceHeader,
    rows: usize,
    columns: usize,
    out: &mut [f32],
    opts: &LoadOptions<'_>,
) -> Result<(), VolumeIoError> {
    let path: &Path = &slice.path;
    let file = std::io::BufReader::new(opts.open(path)?);
    let obj = OpenFileOptions::new()
        .read_preamble(ReadPreamble::Always)
        .from_reader(file)
        .map_err(|e| dicom_err(path, format!("cannot read the pixel data: {}", chain(&e))))?;
    let ts = slice.transfer_syntax.as_str();
    let px = obj.decode_pixel_data().map_err(|e| {
        let reason = chain(&e);
        if !is_native(ts) && reason.to_ascii_lowercase().contains("unsupported") {
            VolumeIoError::UnsupportedTransferSyntax {
                path: path.to_path_buf(),
                uid: ts.to_string(),
                name: transfer_syntax_name(ts).to_string(),
                reason,
            }
        } else {
            dicom_err(
                path,
                format!(
                    "cannot decode the pixel data (transfer syntax {ts}, {}): {reason}",
                    transfer_syntax_name(ts)
                ),
            )
        }
    })?;
    if px.samples_per_pixel() != 1 {
        return Err(dicom_err(
            path,
            format!(
                "{} samples per pixel ({}): only grey-scale images are volumes",
                px.samples_per_pixel(),
                px.photometric_interpretation()
            ),
        ));
    }
    if px.rows() as usize != rows || px.columns() as usize != columns {
        return Err(dicom_err(
            path,
            format!(
                "decoded image is {}×{}, the header says {columns}×{rows}",
                px.columns(),
                px.rows()
            ),
        ));
    }
    let signed = px.pixel_representation() == PixelRepresentation::Signed;
    let unpack = Unpack::new(px.bits_allocated(), px.bits_stored(), px.high_bit(), signed)
        .map_err(|m| dicom_err(path, m))?;
    let bytes = px.data();
    let n = rows * columns;
    let need = n * unpack.bytes;
    if bytes.len() < need {
        return Err(dicom_err(
            path,
            format!(
                "pixel data hold {} bytes, {need} expected for {columns}×{rows} samples of {} bits (truncated file?)",
                bytes.len(),
                px.bits_allocated()
            ),
        ));
    }
    let (slope, intercept) = (slice.slope, slice.intercept);
    for (o, raw) in out[..n].iter_mut().zip(bytes.chunks_exact(unpack.bytes)) {
        *o = (unpack.value(raw) as f64 * slope + intercept) as f32;
    }
    Ok(())
}

/// How stored values sit in their allocated bits (PS3.5 8.1.1: Bits Stored bits ending at
/// High Bit, two's complement when signed).
#[derive(Debug, Clone, Copy)]
struct Unpack {
    bytes: usize,
    shift: u32,
    stored: u32,
    signed: bool,
}

impl Unpack {
    fn new(allocated: u16, stored: u16, high_bit: u16, signed: bool) -> Result<Self, String> {
        let bytes = match allocated {
            8 => 1,
            16 => 2,
            32 => 4,
            other => {
                return Err(format!(
                    "Bits Allocated {other} is not supported (8, 16 or 32)"
                ))
            }
        };
        let (stored, high) = (u32::from(stored), u32::from(high_bit));
        if stored == 0
            || stored > u32::from(allocated)
            || high + 1 < stored
            || high >= u32::from(allocated)
        {
            return Err(format!(
                "Bits Stored {stored} / High Bit {high} do not fit in Bits Allocated {allocated}"
            ));
        }
        Ok(Unpack {
            bytes,
            shift: high + 1 - stored,
            stored,
            signed,
        })
    }

    #[inline]
    fn value(&self, raw: &[u8]) -> i64 {
        let word: u32 = match self.bytes {
            1 => u32::from(raw[0]),
            2 => u32::from(u16::from_le_bytes([raw[0], raw[1]])),
            _ => u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]),
        };
        let mask = if self.stored == 32 {
            u32::MAX
        } else {
            (1u32 << self.stored) - 1
        };
        let v = i64::from((word >> self.shift) & mask);
        if self.signed && ((v >> (self.stored - 1)) & 1) == 1 {
            v - (1i64 << self.stored)
        } else {
            v
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpacks_signed_and_packed_samples() {
        let u = Unpack::new(16, 16, 15, true).unwrap();
        assert_eq!(u.value(&(-1024i16).to_le_bytes()), -1024);
        assert_eq!(u.value(&3000i16.to_le_bytes()), 3000);
        // 12 bits stored, signed: 0x0FFF is -1, the top nibble is ignored.
        let u = Unpack::new(16, 12, 11, true).unwrap();
        assert_eq!(u.value(&0xFFFFu16.to_le_bytes()), -1);
        assert_eq!(u.value(&0xF7FFu16.to_le_bytes()), 2047);
        let u = Unpack::new(16, 12, 11, false).unwrap();
        assert_eq!(u.value(&0xFFFFu16.to_le_bytes()), 4095);
        assert!(Unpack::new(12, 12, 11, false).is_err());
        assert!(Unpack::new(16, 12, 16, false).is_err());
    }
}
