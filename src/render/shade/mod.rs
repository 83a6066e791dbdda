//! Shading a depth-map into a grey image.
//!
//! Three ways to get a normal per pixel, then one lighting model:
//! - `gradient`: the analytic normals stored in the depth-map (from the interpolant's
//!   gradient at the hit);
//! - `zbuffer`: normals rebuilt from the depths alone, with the discontinuity handling of the
//!   paper's Fig. 10 and Appendix A ([`zbuffer`] documents the nine cases);
//! - `zbuffer-isomill`: the same from depths, by isomill's variant of the nine cases, for
//!   comparison;
//! - `zbuffer-central`: normals from plain central differences (the paper's Fig. 9(a)), for
//!   comparison.
//!
//! Lighting is Lambert plus ambient, `I = a + (1 − a)·max(0, n·l)`, with `l` the unit
//! direction towards a distant light, by default the viewer (`l = −view`), so `I` lies in
//! [0, 1]. Misses are 0 (black).
//!
//! A depth-derived normal follows from the two slopes `sx = dZ/du` (along `right`) and
//! `sy = dZ/dv` (along `down`): the surface `origin + u·right + v·down + Z(u, v)·view` has
//! tangents `right + sx·view` and `down + sy·view`, whose cross product, turned to face the
//! viewer, is `n ∝ sx·right + sy·down − view`.

pub mod zbuffer;

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use glam::DVec3;
use rayon::prelude::*;
use thiserror::Error;

use crate::depthmap::DepthMap;
use crate::image::ImageError;
pub use zbuffer::{AxisSlope, Case, IsomillCase, IsomillSlope, ZBufferParams};

/// Where the normals come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Shading {
    /// The depth-map's analytic normals.
    #[default]
    Gradient,
    /// Normals from depths with the paper's nine-case discontinuity handling.
    ZBuffer,
    /// Normals from depths with isomill's variant of the nine cases.
    ZBufferIsomill,
    /// Normals from plain central differences of depths.
    ZBufferCentral,
}

impl fmt::Display for Shading {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Shading::Gradient => "gradient",
            Shading::ZBuffer => "zbuffer",
            Shading::ZBufferIsomill => "zbuffer-isomill",
            Shading::ZBufferCentral => "zbuffer-central",
        })
    }
}

impl FromStr for Shading {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "gradient" => Ok(Shading::Gradient),
            "zbuffer" => Ok(Shading::ZBuffer),
            "zbuffer-isomill" => Ok(Shading::ZBufferIsomill),
            "zbuffer-central" => Ok(Shading::ZBufferCentral),
            _ => Err(format!(
                "unknown shading `{s}` (gradient, zbuffer, zbuffer-isomill, zbuffer-central)"
            )),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ShadeOptions {
    pub shading: Shading,
    /// Direction towards the light; `None`: towards the viewer (−view).
    pub light: Option<DVec3>,
    /// Ambient term in [0, 1].
    pub ambient: f64,
    pub zbuffer: ZBufferParams,
}

impl Default for ShadeOptions {
    fn default() -> Self {
        ShadeOptions {
            shading: Shading::Gradient,
            light: None,
            ambient: 0.1,
            zbuffer: ZBufferParams::default(),
        }
    }
}

#[derive(Debug, Error)]
pub enum ShadeError {
    #[error("shading option `{field}`: {message}")]
    Option {
        field: &'static str,
        message: String,
    },
    #[error("depth-map: {0}")]
    Map(String),
    #[error(transparent)]
    Image(#[from] ImageError),
}

/// `a + (1 − a)·max(0, n·l)` for unit `n` and `l`.
pub fn lambert(normal: DVec3, light: DVec3, ambient: f64) -> f64 {
    ambient + (1.0 - ambient) * normal.dot(light).max(0.0)
}

/// The unit normal facing the viewer for slopes `sx`, `sy` (mm of depth per mm).
pub fn normal_from_slopes(map: &DepthMap, sx: f64, sy: f64) -> DVec3 {
    (map.right * sx + map.down * sy - map.view).normalize()
}

/// How [`zbuffer_normal`] turns depths into slopes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthSlopes {
    /// The paper's nine cases ([`zbuffer::axis_slope`]).
    Paper,
    /// Isomill's variant of them ([`zbuffer::axis_slope_isomill`]).
    Isomill,
    /// Plain central differences ([`zbuffer::central_slope`]).
    Central,
}

/// The depth-derived normal of pixel (c, r), or `None` for a miss.
pub fn zbuffer_normal(
    map: &DepthMap,
    c: usize,
    r: usize,
    slopes: DepthSlopes,
    params: &ZBufferParams,
) -> Option<DVec3> {
    let z = |c: Option<usize>, r: Option<usize>| match (c, r) {
        (Some(c), Some(r)) if c < map.width && r < map.height => map.z[map.index(c, r)],
        _ => f32::INFINITY,
    };
    let zc = z(Some(c), Some(r));
    if !zc.is_finite() {
        return None;
    }
    let (left, right) = (z(c.checked_sub(1), Some(r)), z(Some(c + 1), Some(r)));
    let (up, down) = (z(Some(c), r.checked_sub(1)), z(Some(c), Some(r + 1)));
    let ps = map.pixel_size;
    let slope = |b: f32, f: f32| match slopes {
        DepthSlopes::Paper => zbuffer::axis_slope(b, zc, f, ps, params).slope,
        DepthSlopes::Isomill => zbuffer::axis_slope_isomill(b, zc, f, ps, params).slope,
        DepthSlopes::Central => zbuffer::central_slope(b, zc, f, ps),
    };
    let (sx, sy) = (slope(left, right), slope(up, down));
    Some(normal_from_slopes(map, sx, sy))
}

fn check(map: &DepthMap, opts: &ShadeOptions) -> Result<DVec3, ShadeError> {
    let n = map.width * map.height;
    if map.z.len() != n || map.normal.len() != n {
        return Err(ShadeError::Map(format!(
            "{} depths and {} normals for {} x {} pixels",
            map.z.len(),
            map.normal.len(),
            map.width,
            map.height
        )));
    }
    if !(map.pixel_size.is_finite() && map.pixel_size > 0.0) {
        return Err(ShadeError::Map(format!(
            "pixel size {} is not positive",
            map.pixel_size
        )));
    }
    if !(opts.ambient.is_finite() && (0.0..=1.0).contains(&opts.ambient)) {
        return Err(ShadeError::Option {
            field: "ambient",
            message: format!("{} is not in [0, 1]", opts.ambient),
        });
    }
    opts.zbuffer.validate()?;
    let light = opts.light.unwrap_or(-map.view);
    if !light.is_finite() || light.length() < 1e-12 {
        return Err(ShadeError::Option {
            field: "light",
            message: format!("{light} is not a direction"),
        });
    }
    Ok(light.normalize())
}

/// The intensity of every pixel in [0, 1], row-major; misses are 0. Rows are shaded in
/// parallel; each pixel depends only on the map, so the result is the same for any number
/// of threads.
pub fn shade(map: &DepthMap, opts: &ShadeOptions) -> Result<Vec<f32>, ShadeError> {
    let light = check(map, opts)?;
    let mut out = vec![0.0f32; map.width * map.height];
    out.par_chunks_mut(map.width.max(1))
        .enumerate()
        .for_each(|(r, row)| {
            for (c, px) in row.iter_mut().enumerate() {
                let i = map.index(c, r);
                if !map.z[i].is_finite() {
                    continue;
                }
                let normal = match opts.shading {
                    Shading::Gradient => {
                        let [x, y, z] = map.normal[i];
                        let n = DVec3::new(x as f64, y as f64, z as f64);
                        // A zero normal means the renderer had no gradient: ambient only.
                        (n.length() > 0.0).then(|| n.normalize())
                    }
                    Shading::ZBuffer => {
                        zbuffer_normal(map, c, r, DepthSlopes::Paper, &opts.zbuffer)
                    }
                    Shading::ZBufferIsomill => {
                        zbuffer_normal(map, c, r, DepthSlopes::Isomill, &opts.zbuffer)
                    }
                    Shading::ZBufferCentral => {
                        zbuffer_normal(map, c, r, DepthSlopes::Central, &opts.zbuffer)
                    }
                };
                let i = normal.map_or(opts.ambient, |n| lambert(n, light, opts.ambient));
                *px = i.clamp(0.0, 1.0) as f32;
            }
        });
    Ok(out)
}

/// Intensities in [0, 1] to 8-bit grey (rounded; out-of-range values clamp, NaN is black).
pub fn to_gray8(intensity: &[f32]) -> Vec<u8> {
    intensity
        .iter()
        .map(|&v| {
            if v.is_nan() {
                0
            } else {
                (v.clamp(0.0, 1.0) * 255.0).round() as u8
            }
        })
        .collect()
}

/// Shades `map` and writes an 8-bit grey PNG, atomically.
pub fn write_shaded_png(
    map: &DepthMap,
    opts: &ShadeOptions,
    path: &Path,
) -> Result<(), ShadeError> {
    let intensity = shade(map, opts)?;
    crate::image::write_png_gray8(path, map.width, map.height, &to_gray8(&intensity))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shading_names_round_trip() {
        for s in [
            Shading::Gradient,
            Shading::ZBuffer,
            Shading::ZBufferIsomill,
            Shading::ZBufferCentral,
        ] {
            assert_eq!(s.to_string().parse::<Shading>(), Ok(s));
        }
        assert_eq!("zbuffer-isomill".parse(), Ok(Shading::ZBufferIsomill));
        let e = "zbuffer-paper".parse::<Shading>().unwrap_err();
        assert!(e.contains("zbuffer-isomill"), "{e}");
    }
}
