//! The pictures of the prosthesis step, after Fig. 2 of Carr, Gee, Prager and Dalton,
//! "Quantitative visualisation of surfaces from volumetric data": (b) the bone with the
//! defect and its support region marked in colour, (c) a z-buffer shading of the filled
//! surface.

use std::path::{Path, PathBuf};

use crate::depthmap::DepthMap;
use crate::render::shade::{self, ShadeError, ShadeOptions, Shading};

use super::defect::PixelSet;

/// Defect red, support ring green, each mixed half and half with the bone's grey.
const DEFECT_RGB: [f32; 3] = [1.0, 0.25, 0.2];
const RING_RGB: [f32; 3] = [0.3, 0.9, 0.35];

/// The Fig. 2(b) overlay: `bone` shaded by its normals, tinted over `defect` and `ring`.
pub fn overlay(bone: &DepthMap, defect: &PixelSet, ring: &PixelSet) -> Result<Vec<u8>, ShadeError> {
    let grey = shade::shade(bone, &ShadeOptions::default())?;
    let mut rgb = Vec::with_capacity(grey.len() * 3);
    for (i, &g) in grey.iter().enumerate() {
        let tint = if defect.data[i] {
            Some(DEFECT_RGB)
        } else if ring.data[i] {
            Some(RING_RGB)
        } else {
            None
        };
        for k in 0..3 {
            let v = match tint {
                Some(t) => 0.5 * g + 0.5 * t[k] * g.max(0.35),
                None => g,
            };
            rgb.push((v.clamp(0.0, 1.0) * 255.0).round() as u8);
        }
    }
    Ok(rgb)
}

/// Where the second picture goes: `NAME.filled.png` beside `NAME.png`.
pub fn filled_path(overlay: &Path) -> PathBuf {
    overlay.with_extension("filled.png")
}

/// Writes the overlay to `path` and the z-buffer shading of `filled` beside it; returns
/// both paths.
pub fn write(
    bone: &DepthMap,
    filled: &DepthMap,
    defect: &PixelSet,
    ring: &PixelSet,
    path: &Path,
) -> Result<[PathBuf; 2], ShadeError> {
    let rgb = overlay(bone, defect, ring)?;
    crate::image::write_png_rgb8(path, bone.width, bone.height, &rgb)?;
    let second = filled_path(path);
    let opts = ShadeOptions {
        shading: Shading::ZBuffer,
        ..ShadeOptions::default()
    };
    shade::write_shaded_png(filled, &opts, &second)?;
    Ok([path.to_path_buf(), second])
}
