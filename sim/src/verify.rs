//! Comparing a cut surface with a target surface: gouges, excess material, a deviation map.
//!
//! Deviation at a cell is `cut − target` (mm): negative is a gouge (cut below the target),
//! positive is material left. The PNG maps deviation to colour: blue for gouges, white at
//! zero, red for excess, saturating at ±`scale` (reported with the image, also stored as
//! its `isomill:scale` text chunk); cells without target are grey. A 24-pixel colour bar on
//! the right runs from +scale (top) to −scale (bottom), with black ticks at ±tolerance.

use std::path::Path;

use crate::stock::HeightField;

/// A surface to compare against, in machine coordinates.
pub trait Target {
    /// The target height (machine Z, mm) at machine XY, or None where nothing is asked.
    fn height_at(&self, x: f64, y: f64) -> Option<f64>;
}

impl Target for HeightField {
    /// The nearest cell (the same frame as the cut: exact when the grids coincide).
    fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        let (c, r) = self.cell_of(x, y)?;
        let h = self.at(c, r);
        h.is_finite().then_some(h as f64)
    }
}

/// A render's depth-map placed in machine space as the toolpath placed it: pixel (c, r) of
/// depth Z at `(x0 + s·c·ps, y0 − s·r·ps, z0 − s·Z)`, bilinear between pixel centres (the
/// planner's target surface), nothing asked outside them or next to a missed pixel.
#[derive(Debug, Clone)]
pub struct PlacedDepthMap {
    pub width: usize,
    pub height: usize,
    /// Pixel size × scale, mm.
    pub step: f64,
    pub x0: f64,
    pub y0: f64,
    pub z0: f64,
    pub scale: f64,
    /// Depths, row-major, +inf where the ray missed.
    pub z: Vec<f32>,
}

impl PlacedDepthMap {
    /// Whether `path` is an isomill depth-map (it carries `isomill:pixelSize`).
    pub fn is_depth_map(path: &Path) -> bool {
        read_depth(path).is_ok()
    }

    /// Reads the depth channel and pixel size of an isomill depth-map and places it.
    pub fn read(path: &Path, placement: [f64; 4]) -> Result<Self, VerifyError> {
        let (width, height, ps, z) = read_depth(path).map_err(|why| VerifyError::DepthMap {
            path: path.display().to_string(),
            why,
        })?;
        let [x0, y0, z0, scale] = placement;
        Ok(PlacedDepthMap {
            width,
            height,
            step: ps * scale,
            x0,
            y0,
            z0,
            scale,
            z,
        })
    }
}

fn read_depth(path: &Path) -> Result<(usize, usize, f64, Vec<f32>), String> {
    use exr::prelude::*;
    let image = crate::stock::read_first_layer(path).map_err(|e| e.to_string())?;
    let layer = &image.layer_data;
    let key = Text::from("isomill:pixelSize");
    let ps = match layer
        .attributes
        .other
        .get(&key)
        .or_else(|| image.attributes.other.get(&key))
    {
        Some(AttributeValue::F32(v)) if *v > 0.0 => *v as f64,
        _ => return Err("no isomill:pixelSize: not a depth-map of `isomill render`".into()),
    };
    let z = layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name == *"Z")
        .and_then(|c| match &c.sample_data {
            FlatSamples::F32(v) => Some(v.clone()),
            _ => None,
        })
        .ok_or("no 32-bit float channel Z")?;
    Ok((layer.size.width(), layer.size.height(), ps, z))
}

impl Target for PlacedDepthMap {
    fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        let u = (x - self.x0) / self.step;
        let v = (self.y0 - y) / self.step;
        let (wmax, hmax) = ((self.width - 1) as f64, (self.height - 1) as f64);
        if !(u >= 0.0 && v >= 0.0 && u <= wmax && v <= hmax) {
            return None;
        }
        let (c, r) = (
            (u.floor() as usize).min(self.width.saturating_sub(2)),
            (v.floor() as usize).min(self.height.saturating_sub(2)),
        );
        let (fu, fv) = (u - c as f64, v - r as f64);
        let at = |c: usize, r: usize| {
            let z = self.z[r * self.width + c.min(self.width - 1)];
            z.is_finite().then_some(self.z0 - self.scale * z as f64)
        };
        let r1 = (r + 1).min(self.height - 1);
        let c1 = (c + 1).min(self.width - 1);
        let (a, b, cc, d) = (at(c, r)?, at(c1, r)?, at(c, r1)?, at(c1, r1)?);
        Some((a * (1.0 - fu) + b * fu) * (1.0 - fv) + (cc * (1.0 - fu) + d * fu) * fv)
    }
}

/// A target given by a closure (the root crate can place a depth-map this way).
pub struct FnTarget<F: Fn(f64, f64) -> Option<f64>>(pub F);

impl<F: Fn(f64, f64) -> Option<f64>> Target for FnTarget<F> {
    fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        (self.0)(x, y)
    }
}

/// The comparison's figures (mm, mm²).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VerifyReport {
    pub tolerance: f64,
    /// Cells that have a target.
    pub cells_compared: usize,
    /// Largest depth cut below the target (0 if none).
    pub max_gouge: f64,
    /// Where the largest gouge is (machine XY).
    pub max_gouge_at: Option<[f64; 2]>,
    /// Material left above the target, over compared cells (gouges count as 0).
    pub excess_mean: f64,
    pub excess_p95: f64,
    pub excess_max: f64,
    /// Area where |deviation| exceeds the tolerance.
    pub area_out_of_tolerance: f64,
    /// Area that is gouged beyond the tolerance.
    pub area_gouged: f64,
    /// The colour scale's saturation, ±mm.
    pub scale: f64,
}

/// Errors writing the deviation map.
#[derive(Debug, thiserror::Error)]
pub enum VerifyError {
    #[error("{path}: {why}")]
    DepthMap { path: String, why: String },
    #[error(
        "{path} is a depth-map of `isomill render`: pass --placement X0,Y0,Z0,SCALE as \
         `isomill toolpath` prints it (its `placement:` line), so it can be placed in machine space"
    )]
    NeedsPlacement { path: String },
    #[error("{path}: encoding PNG: {source}")]
    Png {
        path: String,
        #[source]
        source: png::EncodingError,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Deviations of every cut cell (NaN where no target).
pub fn deviations(cut: &HeightField, target: &dyn Target) -> Vec<f64> {
    let mut dev = Vec::with_capacity(cut.nx * cut.ny);
    for row in 0..cut.ny {
        for col in 0..cut.nx {
            let (x, y) = cut.cell_center(col, row);
            dev.push(match target.height_at(x, y) {
                Some(t) => cut.at(col, row) as f64 - t,
                None => f64::NAN,
            });
        }
    }
    dev
}

/// Compare `cut` with `target`.
pub fn compare(cut: &HeightField, target: &dyn Target, tolerance: f64) -> (VerifyReport, Vec<f64>) {
    let dev = deviations(cut, target);
    let area = cut.cell * cut.cell;
    let mut excess: Vec<f64> = Vec::new();
    let (mut max_gouge, mut at) = (0.0f64, None);
    let (mut out, mut gouged) = (0usize, 0usize);
    for (i, &d) in dev.iter().enumerate() {
        if d.is_nan() {
            continue;
        }
        excess.push(d.max(0.0));
        if -d > max_gouge {
            max_gouge = -d;
            let (x, y) = cut.cell_center(i % cut.nx, i / cut.nx);
            at = Some([x, y]);
        }
        if d.abs() > tolerance {
            out += 1;
        }
        if -d > tolerance {
            gouged += 1;
        }
    }
    let n = excess.len();
    let mean = if n > 0 {
        excess.iter().sum::<f64>() / n as f64
    } else {
        0.0
    };
    excess.sort_by(f64::total_cmp);
    let p95 = if n > 0 {
        excess[((n - 1) as f64 * 0.95).round() as usize]
    } else {
        0.0
    };
    let emax = excess.last().copied().unwrap_or(0.0);
    let scale = tolerance.max(max_gouge).max(p95).max(1e-6);
    (
        VerifyReport {
            tolerance,
            cells_compared: n,
            max_gouge,
            max_gouge_at: at,
            excess_mean: mean,
            excess_p95: p95,
            excess_max: emax,
            area_out_of_tolerance: out as f64 * area,
            area_gouged: gouged as f64 * area,
            scale,
        },
        dev,
    )
}

/// The colour of a deviation on the ±scale map.
pub fn colour(d: f64, scale: f64) -> [u8; 3] {
    if d.is_nan() {
        return [128, 128, 128];
    }
    let u = (d / scale).clamp(-1.0, 1.0);
    let fade = (255.0 * (1.0 - u.abs())).round() as u8;
    if u >= 0.0 {
        [255, fade, fade]
    } else {
        [fade, fade, 255]
    }
}

const BAR: usize = 24;

/// Encode the deviation map (rows as in the height field: row 0 = largest Y) as RGB PNG.
pub fn deviation_png(
    dev: &[f64],
    nx: usize,
    ny: usize,
    report: &VerifyReport,
) -> Result<Vec<u8>, png::EncodingError> {
    let w = nx + BAR;
    let mut px = vec![0u8; w * ny * 3];
    for row in 0..ny {
        for col in 0..nx {
            let c = colour(dev[row * nx + col], report.scale);
            px[(row * w + col) * 3..][..3].copy_from_slice(&c);
        }
        // Colour bar: +scale at the top row, −scale at the bottom.
        let v = if ny > 1 {
            report.scale * (1.0 - 2.0 * row as f64 / (ny - 1) as f64)
        } else {
            0.0
        };
        let half_step = report.scale / ny.max(1) as f64;
        let tick = (v.abs() - report.tolerance).abs() <= half_step;
        for k in 0..BAR {
            let c = if k < 4 {
                [255, 255, 255]
            } else if tick {
                [0, 0, 0]
            } else {
                colour(v, report.scale)
            };
            px[(row * w + nx + k) * 3..][..3].copy_from_slice(&c);
        }
    }
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, w as u32, ny as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.add_text_chunk(
            "isomill:scale".to_string(),
            format!(
                "deviation cut-target, red=+{s:.4} mm (excess), blue=-{s:.4} mm (gouge), ticks at +-{t:.4} mm",
                s = report.scale,
                t = report.tolerance
            ),
        )?;
        let mut wr = enc.write_header()?;
        wr.write_image_data(&px)?;
        wr.finish()?;
    }
    Ok(buf)
}

/// Write the deviation map atomically.
pub fn write_deviation_png(
    path: &Path,
    dev: &[f64],
    nx: usize,
    ny: usize,
    report: &VerifyReport,
) -> Result<(), VerifyError> {
    let p = path.display().to_string();
    let bytes = deviation_png(dev, nx, ny, report).map_err(|source| VerifyError::Png {
        path: p.clone(),
        source,
    })?;
    crate::fsutil::write_atomic(path, &bytes).map_err(|source| VerifyError::Io { path: p, source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stock::StockBox;

    #[test]
    fn a_placed_depth_map_is_bilinear_between_pixel_centres() {
        let mut t = PlacedDepthMap {
            width: 2,
            height: 2,
            step: 0.5,
            x0: 10.0,
            y0: 20.0,
            z0: -1.0,
            scale: 1.0,
            z: vec![0.0, 1.0, 2.0, 3.0],
        };
        assert_eq!(t.height_at(10.0, 20.0), Some(-1.0));
        assert_eq!(t.height_at(10.5, 19.5), Some(-4.0));
        assert_eq!(t.height_at(10.25, 19.75), Some(-2.5));
        assert_eq!(t.height_at(9.9, 20.0), None);
        assert_eq!(t.height_at(10.0, 20.1), None);
        t.z[3] = f32::INFINITY;
        assert_eq!(t.height_at(10.25, 19.75), None);
    }

    #[test]
    fn finds_gouge_and_excess() {
        let b: StockBox = "0,0,-5:10,10,0".parse().unwrap();
        let target = HeightField::from_stock(&b, 1.0);
        let mut cut = target.clone();
        // 10×10 cells: one gouge of 0.3, ten cells 0.2 above, the rest exact.
        cut.heights[0] -= 0.3;
        for i in 10..20 {
            cut.heights[i] += 0.2;
        }
        let (r, dev) = compare(&cut, &target, 0.1);
        assert_eq!(r.cells_compared, 100);
        assert!((r.max_gouge - 0.3).abs() < 1e-6);
        assert_eq!(r.max_gouge_at, Some([0.5, 9.5]));
        assert!((r.excess_max - 0.2).abs() < 1e-6);
        assert!((r.excess_mean - 0.02).abs() < 1e-6);
        assert!((r.area_out_of_tolerance - 11.0).abs() < 1e-9);
        assert!((r.area_gouged - 1.0).abs() < 1e-9);
        let png = deviation_png(&dev, 10, 10, &r).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert_eq!(colour(0.0, 1.0), [255, 255, 255]);
        assert_eq!(colour(-1.0, 1.0), [0, 0, 255]);
    }
}
