//! 8-bit PNG output (grey and RGB), written atomically.
//!
//! The image is encoded in memory first, so an encoder error is reported before any file is
//! touched; the bytes then go through [`crate::fsutil::write_atomic`].

use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ImageError {
    /// Wrong buffer length, an empty image, or a side beyond PNG's 2³² − 1.
    #[error("{path}: {width} x {height} image needs {expected} bytes, got {got}")]
    Size {
        path: PathBuf,
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    #[error("{path}: PNG encoding: {source}")]
    Encode {
        path: PathBuf,
        source: png::EncodingError,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Writes an 8-bit greyscale PNG; `pixels` is row-major, one byte per pixel, row 0 on top.
pub fn write_png_gray8(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[u8],
) -> Result<(), ImageError> {
    write_png(path, width, height, pixels, png::ColorType::Grayscale, 1)
}

/// Writes an 8-bit RGB PNG; `pixels` is row-major, three bytes (r, g, b) per pixel.
pub fn write_png_rgb8(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[u8],
) -> Result<(), ImageError> {
    write_png(path, width, height, pixels, png::ColorType::Rgb, 3)
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[u8],
    color: png::ColorType,
    channels: usize,
) -> Result<(), ImageError> {
    let expected = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels));
    let dims = u32::try_from(width).ok().zip(u32::try_from(height).ok());
    let (w, h) = match dims {
        Some((w, h)) if w > 0 && h > 0 && expected == Some(pixels.len()) => (w, h),
        _ => {
            return Err(ImageError::Size {
                path: path.to_path_buf(),
                width,
                height,
                expected: expected.unwrap_or(usize::MAX),
                got: pixels.len(),
            })
        }
    };
    let encode = |source| ImageError::Encode {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, w, h);
        encoder.set_color(color);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(encode)?;
        writer.write_image_data(pixels).map_err(encode)?;
        writer.finish().map_err(encode)?;
    }
    crate::fsutil::write_atomic(path, |w| w.write_all(&bytes)).map_err(|source| ImageError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a mask PNG of `width`×`height` pixels (8-bit grey or RGB, with or without alpha):
/// a pixel is set where a colour channel is non-zero; alpha does not set a pixel. The error
/// says what is wrong with the file, for the caller to put beside the file's name.
pub fn read_mask_png(path: &Path, width: usize, height: usize) -> Result<Vec<bool>, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .map_err(|e| format!("not a readable PNG: {e}"))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| "image too large".to_string())?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("decoding: {e}"))?;
    if info.bit_depth != png::BitDepth::Eight {
        return Err(format!(
            "{:?}-bit samples; want an 8-bit grey or RGB PNG",
            info.bit_depth
        ));
    }
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return Err("palette PNG; want an 8-bit grey or RGB PNG".into()),
    };
    let (w, h) = (info.width as usize, info.height as usize);
    if (w, h) != (width, height) {
        return Err(format!(
            "the mask is {w}×{h} pixels but the depth-map is {width}×{height}"
        ));
    }
    let colour = if channels >= 3 { 3 } else { 1 };
    Ok(buf[..info.buffer_size()]
        .chunks(channels)
        .map(|px| px[..colour].iter().any(|&v| v != 0))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(path: &Path) -> (png::OutputInfo, Vec<u8>) {
        let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
        let mut reader = png::Decoder::new(file).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info, buf)
    }

    #[test]
    fn gray_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.png");
        let px: Vec<u8> = (0..12u8).map(|v| v * 21).collect();
        write_png_gray8(&p, 4, 3, &px).unwrap();
        let (info, back) = decode(&p);
        assert_eq!((info.width, info.height), (4, 3));
        assert_eq!(info.color_type, png::ColorType::Grayscale);
        assert_eq!(back, px);
    }

    #[test]
    fn rgb_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        let px: Vec<u8> = (0..18u8).map(|v| 250 - v * 13).collect();
        write_png_rgb8(&p, 3, 2, &px).unwrap();
        let (info, back) = decode(&p);
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(back, px);
    }

    #[test]
    fn wrong_size_is_refused_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.png");
        let err = write_png_gray8(&p, 4, 3, &[0; 11]).unwrap_err();
        assert!(err.to_string().contains("bad.png") && err.to_string().contains("11"));
        assert!(write_png_rgb8(&p, 0, 3, &[]).is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
