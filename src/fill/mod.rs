//! Filling a skull defect from its rim: the prosthesis step of Carr, Gee, Prager and Dalton,
//! "Quantitative visualisation of surfaces from volumetric data" (its Fig. 2 and application
//! section): the bone's depth-map, a defect region marked on it, a support region around the
//! defect, and a smooth surface fitted to the support and carried across the defect, whose
//! depth-map is then milled as the mould.
//!
//! - The **defect** ([`defect`]) is a mask or a circle/polygon in image-plane millimetres.
//!   Its pixels are unknown whatever their depth: through a hole the rays see the far side
//!   of the skull, or nothing.
//! - The **support ring** is every finite pixel outside the defect within `support_mm` of
//!   it (Euclidean, pixel centre to pixel centre).
//! - **`tps`** (default): the paper's own fit, the thin-plate spline of its reference
//!   \[Carr97\] ([`tps`]), on the ring averaged over square blocks of `s × s` pixels with `s`
//!   the smallest stride leaving at most `max_points` samples: a block mean has `1/s` of a
//!   pixel's noise and the dense solve stays small. The spline's own regularisation λ is
//!   given, or chosen by the discrepancy principle from the ring's noise ([`smoothing`]).
//!   The rim residual is measured on every ring pixel, not only on the block means.
//! - **`grid`**: the discrete thin-plate problem on the pixel grid ([`grid`]), which holds
//!   the pixels next to the defect fixed and uses no other part of the ring.
//!
//! Normals inside the defect come from the fit's analytic gradient (`tps`) or central
//! differences of the solved grid (`grid`). Outside the defect the output is the input,
//! bit for bit. Timing against accuracy for both methods is `isomill bench fill`.

pub mod defect;
pub mod grid;
pub mod mould;
pub mod picture;
pub mod smoothing;
pub mod tps;
pub mod vault;

use std::path::PathBuf;

use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;

use crate::depthmap::{DepthMap, Extras};
pub use defect::{DefectSpec, PixelSet};
pub use smoothing::Smoothing;

/// Attribute and channel names the fill adds to a depth-map file.
pub mod attr {
    pub const METHOD: &str = "isomill:fill.method";
    pub const DEFECT: &str = "isomill:fill.defect";
    pub const SUPPORT: &str = "isomill:fill.supportMm";
    pub const SMOOTHING: &str = "isomill:fill.smoothing";
    pub const POINTS: &str = "isomill:fill.points";
    pub const RIM_RMS: &str = "isomill:fill.rimRmsMm";
    pub const RIM_MAX: &str = "isomill:fill.rimMaxMm";
    pub const RIM_NOISE: &str = "isomill:fill.rimNoiseMm";
    /// Channel: 1 inside the filled defect, 0 elsewhere.
    pub const DEFECT_CHANNEL: &str = "fill.defect";
}

/// Fewest valid ring pixels a fit is attempted with.
pub const MIN_RING_PIXELS: usize = 30;

#[derive(Debug, thiserror::Error)]
pub enum FillError {
    #[error("--defect: {0}")]
    Spec(String),
    #[error("--defect {}: {message}", path.display())]
    Mask { path: PathBuf, message: String },
    #[error("--defect {spec}: the defect covers no pixel of the depth-map")]
    EmptyDefect { spec: String },
    #[error(
        "the defect touches the image edge, so it has no rim on that side and the fit would \
         extrapolate there; give a defect inside the image, or --allow-open to fill it anyway"
    )]
    Open,
    #[error(
        "the support ring ({support_mm} mm around the defect) has {valid} valid pixels; at \
         least {needed} are needed (widen --support, or the defect lies where the rays miss)"
    )]
    TooFewSupport {
        support_mm: f64,
        valid: usize,
        needed: usize,
    },
    #[error("setting: {0}")]
    Setting(String),
    #[error("fit: {0}")]
    Solve(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Tps,
    Grid,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Tps => "tps",
            Method::Grid => "grid",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "tps" => Ok(Method::Tps),
            "grid" => Ok(Method::Grid),
            _ => Err(format!("`{s}`: want tps or grid")),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct FillSettings {
    /// Width of the support ring, mm.
    pub support_mm: f64,
    pub method: Method,
    /// TPS regularisation λ, or the noise rule.
    pub smoothing: Smoothing,
    /// Most TPS samples: the ring is block-averaged down to this many.
    pub max_points: usize,
    /// Fill a defect that touches the image edge.
    pub allow_open: bool,
}

/// Default TPS sample budget, from `isomill bench fill` (README, "Filling a defect").
pub const DEFAULT_MAX_POINTS: usize = 500;

impl Default for FillSettings {
    fn default() -> Self {
        FillSettings {
            support_mm: 10.0,
            method: Method::Tps,
            smoothing: Smoothing::Auto,
            max_points: DEFAULT_MAX_POINTS,
            allow_open: false,
        }
    }
}

/// What was fitted, for the file's attributes, `--json` and the job report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FillReport {
    pub method: Method,
    pub support_mm: f64,
    /// λ used, mm².
    pub smoothing: f64,
    /// The ring's estimated pixel noise, mm.
    pub rim_noise_mm: f64,
    pub defect_pixels: usize,
    pub ring_pixels: usize,
    /// Samples the fit used (TPS: block means; grid: unknowns solved).
    pub fit_points: usize,
    /// Block side of the TPS samples, pixels.
    pub stride: usize,
    /// Fit minus data over the ring's pixels, mm.
    pub rim_rms_mm: f64,
    pub rim_max_mm: f64,
}

/// The ring of valid pixels within `support_mm` of the defect.
pub fn support_ring(dm: &DepthMap, defect: &PixelSet, support_mm: f64) -> PixelSet {
    let mut ring = defect.dilate(support_mm / dm.pixel_size);
    for (i, r) in ring.data.iter_mut().enumerate() {
        *r = *r && !defect.data[i] && dm.z[i].is_finite();
    }
    ring
}

fn validate(dm: &DepthMap, defect: &PixelSet, s: &FillSettings) -> Result<(), FillError> {
    if (defect.width, defect.height) != (dm.width, dm.height) || defect.data.len() != dm.z.len() {
        return Err(FillError::Spec(format!(
            "the defect mask is {}×{} but the depth-map is {}×{}",
            defect.width, defect.height, dm.width, dm.height
        )));
    }
    if !(s.support_mm.is_finite() && s.support_mm > 0.0) {
        return Err(FillError::Setting(format!(
            "support {} mm must be > 0",
            s.support_mm
        )));
    }
    let given = match s.smoothing {
        Smoothing::Given(l) => l,
        Smoothing::Auto => 0.0,
    };
    if !(given.is_finite() && given >= 0.0) {
        return Err(FillError::Setting(format!("smoothing {given} must be ≥ 0")));
    }
    if s.method == Method::Grid && given > 0.0 {
        return Err(FillError::Setting(
            "smoothing applies to the tps method only (grid holds the rim fixed)".into(),
        ));
    }
    if s.max_points < 10 {
        return Err(FillError::Setting(format!(
            "at most {} TPS samples: need at least 10",
            s.max_points
        )));
    }
    if defect.count() == 0 {
        return Err(FillError::EmptyDefect {
            spec: "mask".into(),
        });
    }
    if defect.touches_edge() && !s.allow_open {
        return Err(FillError::Open);
    }
    Ok(())
}

/// Block means of the ring's pixels over `stride × stride` blocks: (x, y) mm and depth.
fn block_means(dm: &DepthMap, ring: &PixelSet, stride: usize) -> (Vec<[f64; 2]>, Vec<f64>) {
    let bw = dm.width.div_ceil(stride);
    let bh = dm.height.div_ceil(stride);
    let mut acc = vec![[0.0f64; 4]; bw * bh];
    for (i, _) in ring.data.iter().enumerate().filter(|(_, &r)| r) {
        let (c, r) = (i % dm.width, i / dm.width);
        let a = &mut acc[(r / stride) * bw + c / stride];
        a[0] += c as f64 * dm.pixel_size;
        a[1] += r as f64 * dm.pixel_size;
        a[2] += dm.z[i] as f64;
        a[3] += 1.0;
    }
    acc.iter()
        .filter(|a| a[3] > 0.0)
        .map(|a| ([a[0] / a[3], a[1] / a[3]], a[2] / a[3]))
        .unzip()
}

/// The unit normal out of the material for surface slopes `(∂Z/∂x, ∂Z/∂y)` along `right`
/// and `down`: the surface `x·right + y·down + Z·view` has tangents `right + Z_x·view` and
/// `down + Z_y·view`, and the viewer sees the side facing `−view`.
pub fn normal_from_gradient(dm: &DepthMap, g: [f64; 2]) -> [f32; 3] {
    let n: DVec3 = (dm.right * g[0] + dm.down * g[1] - dm.view).normalize();
    [n.x as f32, n.y as f32, n.z as f32]
}

/// Fills `defect` in `dm`: the filled map and what was fitted.
pub fn fill(
    dm: &DepthMap,
    defect: &PixelSet,
    s: &FillSettings,
) -> Result<(DepthMap, FillReport), FillError> {
    validate(dm, defect, s)?;
    let ring = support_ring(dm, defect, s.support_mm);
    let ring_pixels = ring.count();
    if ring_pixels < MIN_RING_PIXELS {
        return Err(FillError::TooFewSupport {
            support_mm: s.support_mm,
            valid: ring_pixels,
            needed: MIN_RING_PIXELS,
        });
    }
    let cells: Vec<usize> = (0..dm.z.len()).filter(|&i| defect.data[i]).collect();
    let ps = dm.pixel_size;
    let mut out = dm.clone();
    let report = match s.method {
        Method::Tps => {
            let stride = ((ring_pixels as f64 / s.max_points as f64).sqrt().ceil() as usize).max(1);
            let (xy, z) = block_means(dm, &ring, stride);
            let noise = smoothing::rim_noise(dm, &ring, defect);
            let per_sample = noise * (xy.len() as f64 / ring_pixels as f64).sqrt();
            let (lambda, spline) = smoothing::fit(&xy, &z, s.smoothing, per_sample)?;
            let at = |i: usize| {
                spline.value_grad((i % dm.width) as f64 * ps, (i / dm.width) as f64 * ps)
            };
            let filled: Vec<(f64, [f64; 2])> = cells.par_iter().map(|&i| at(i)).collect();
            for (&i, (v, g)) in cells.iter().zip(&filled) {
                out.z[i] = *v as f32;
                out.normal[i] = normal_from_gradient(dm, *g);
            }
            let ring_idx: Vec<usize> = (0..dm.z.len()).filter(|&i| ring.data[i]).collect();
            let res: Vec<f64> = ring_idx
                .par_iter()
                .map(|&i| at(i).0 - dm.z[i] as f64)
                .collect();
            let (rms, max) = rms_max(&res);
            FillReport {
                method: Method::Tps,
                support_mm: s.support_mm,
                smoothing: lambda,
                rim_noise_mm: noise,
                defect_pixels: cells.len(),
                ring_pixels,
                fit_points: xy.len(),
                stride,
                rim_rms_mm: rms,
                rim_max_mm: max,
            }
        }
        Method::Grid => {
            let u = grid::solve(&dm.z, defect)?;
            for (&i, v) in cells.iter().zip(&u) {
                out.z[i] = *v as f32;
            }
            for &i in &cells {
                out.normal[i] = normal_from_gradient(dm, grid_slope(&out, i));
            }
            FillReport {
                method: Method::Grid,
                support_mm: s.support_mm,
                smoothing: 0.0,
                rim_noise_mm: smoothing::rim_noise(dm, &ring, defect),
                defect_pixels: cells.len(),
                ring_pixels,
                fit_points: u.len(),
                stride: 1,
                rim_rms_mm: 0.0,
                rim_max_mm: 0.0,
            }
        }
    };
    Ok((out, report))
}

fn rms_max(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let ss: f64 = v.iter().map(|r| r * r).sum();
    let max = v.iter().fold(0.0f64, |m, r| m.max(r.abs()));
    ((ss / v.len() as f64).sqrt(), max)
}

/// Slopes at pixel `i` of a filled map by central differences, one-sided beside a miss or
/// the image edge.
pub(crate) fn grid_slope(m: &DepthMap, i: usize) -> [f64; 2] {
    let (c, r) = (i % m.width, i / m.width);
    let z = |c: usize, r: usize| m.z[r * m.width + c] as f64;
    let along = |lo: Option<(usize, usize)>, hi: Option<(usize, usize)>| {
        let f = |p: Option<(usize, usize)>| p.map(|(c, r)| z(c, r)).filter(|v| v.is_finite());
        match (f(lo), f(hi)) {
            (Some(a), Some(b)) => (b - a) / (2.0 * m.pixel_size),
            (None, Some(b)) => (b - z(c, r)) / m.pixel_size,
            (Some(a), None) => (z(c, r) - a) / m.pixel_size,
            (None, None) => 0.0,
        }
    };
    let left = (c > 0).then(|| (c - 1, r));
    let right = (c + 1 < m.width).then_some((c + 1, r));
    let up = (r > 0).then(|| (c, r - 1));
    let down = (r + 1 < m.height).then_some((c, r + 1));
    [along(left, right), along(up, down)]
}

/// The attributes and defect channel a filled depth-map file carries.
pub fn extras(report: &FillReport, defect: &PixelSet, spec: Option<&DefectSpec>) -> Extras {
    let mut e = Extras::default();
    e.texts
        .push((attr::METHOD.into(), report.method.name().into()));
    if let Some(spec) = spec {
        e.texts.push((attr::DEFECT.into(), spec.to_string()));
    }
    e.floats.extend([
        (attr::SUPPORT.to_string(), report.support_mm as f32),
        (attr::SMOOTHING.to_string(), report.smoothing as f32),
        (attr::POINTS.to_string(), report.fit_points as f32),
        (attr::RIM_RMS.to_string(), report.rim_rms_mm as f32),
        (attr::RIM_MAX.to_string(), report.rim_max_mm as f32),
        (attr::RIM_NOISE.to_string(), report.rim_noise_mm as f32),
    ]);
    e.channels.push((
        attr::DEFECT_CHANNEL.into(),
        defect
            .data
            .iter()
            .map(|&d| if d { 1.0 } else { 0.0 })
            .collect(),
    ));
    e
}

/// The defect a filled file records, grown by `margin_mm` (the plate's overlap on the bone):
/// the region a mould is milled over. `None` when the file has no defect channel.
pub fn region(dm: &DepthMap, extras: &Extras, margin_mm: f64) -> Option<PixelSet> {
    let ch = extras.channel(attr::DEFECT_CHANNEL)?;
    let set = PixelSet {
        width: dm.width,
        height: dm.height,
        data: ch.iter().map(|&v| v > 0.5).collect(),
    };
    Some(set.dilate(margin_mm.max(0.0) / dm.pixel_size))
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn plane_map(w: usize, h: usize) -> DepthMap {
        let mut dm = DepthMap::looking_down(w, h, 0.5, |c, r| {
            (20.0 + 0.05 * c as f64 + 0.02 * r as f64) as f32
        });
        dm.iso = 0.0;
        dm.interpolant = "bspline".into();
        dm.tolerance = 0.05;
        dm
    }

    fn disc(dm: &DepthMap, cx: f64, cy: f64, r: f64) -> PixelSet {
        defect::rasterise(
            &DefectSpec::Circle {
                centre: [cx, cy],
                radius: r,
            },
            dm.width,
            dm.height,
            dm.pixel_size,
        )
        .unwrap()
    }

    #[test]
    fn both_methods_fill_a_plane_exactly_and_leave_the_rest_alone() {
        let dm = plane_map(60, 50);
        let d = disc(&dm, 15.0, 12.0, 5.0);
        let mut hidden = dm.clone();
        for (i, &m) in d.data.iter().enumerate() {
            if m {
                hidden.z[i] = if i % 3 == 0 { f32::INFINITY } else { 99.0 };
            }
        }
        for method in [Method::Tps, Method::Grid] {
            let s = FillSettings {
                method,
                ..FillSettings::default()
            };
            let (out, rep) = fill(&hidden, &d, &s).unwrap();
            for (i, &inside) in d.data.iter().enumerate() {
                if inside {
                    assert!((out.z[i] - dm.z[i]).abs() < 1e-4, "{method:?} pixel {i}");
                    let n = out.normal[i];
                    let expect = DVec3::new(0.1, -0.04, 1.0).normalize();
                    assert!(
                        (n[0] as f64 - expect.x).abs() < 1e-4
                            && (n[1] as f64 - expect.y).abs() < 1e-4,
                        "{method:?} normal {n:?} vs {expect}"
                    );
                } else {
                    assert_eq!(out.z[i].to_bits(), hidden.z[i].to_bits());
                    assert_eq!(out.normal[i], hidden.normal[i]);
                }
            }
            assert!(rep.rim_max_mm < 1e-4, "{rep:?}");
        }
    }

    #[test]
    fn bad_inputs_say_what_is_wrong() {
        let dm = plane_map(40, 40);
        let s = FillSettings::default();
        let edge = disc(&dm, 0.0, 10.0, 3.0);
        assert!(matches!(fill(&dm, &edge, &s), Err(FillError::Open)));
        let open = FillSettings {
            allow_open: true,
            ..s.clone()
        };
        assert!(fill(&dm, &edge, &open).is_ok());
        let mut missing = dm.clone();
        missing.z.iter_mut().for_each(|z| *z = f32::INFINITY);
        let d = disc(&dm, 10.0, 10.0, 3.0);
        let e = fill(&missing, &d, &s).unwrap_err();
        assert!(
            matches!(e, FillError::TooFewSupport { valid: 0, .. }),
            "{e}"
        );
        let wrong = PixelSet {
            width: 3,
            height: 3,
            data: vec![true; 9],
        };
        assert!(fill(&dm, &wrong, &s)
            .unwrap_err()
            .to_string()
            .contains("3×3"));
        let grid_smooth = FillSettings {
            method: Method::Grid,
            smoothing: Smoothing::Given(1.0),
            ..s
        };
        assert!(matches!(
            fill(&dm, &d, &grid_smooth),
            Err(FillError::Setting(_))
        ));
    }

    #[test]
    fn extras_carry_the_defect_and_the_region_grows_by_the_margin() {
        let dm = plane_map(40, 40);
        let d = disc(&dm, 10.0, 10.0, 3.0);
        let (_, rep) = fill(&dm, &d, &FillSettings::default()).unwrap();
        let e = extras(&rep, &d, None);
        assert_eq!(e.text(attr::METHOD), Some("tps"));
        let r0 = region(&dm, &e, 0.0).unwrap();
        assert_eq!(r0, d);
        let r = region(&dm, &e, 2.0).unwrap();
        assert_eq!(r, d.dilate(4.0));
        assert!(region(&dm, &Extras::default(), 1.0).is_none());
    }
}
