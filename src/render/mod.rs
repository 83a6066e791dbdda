//! Rendering: BC-spline interpolants, the ray caster and shading.
//!
//! The maths are pure functions (a ray in, an optional hit out); the scheduling of rays over
//! tiles with rayon lives apart, and output is bit-identical for any thread count.
//!
//! - [`kernel`]: the BC-spline weights in matrix form (and tri-linear), analytic derivative
//!   weights, the optional cubic-reproducing prefilter (`bspline-prefiltered`).
//! - [`field`]: the padded coefficient volume (built once per render) and the tensor-product
//!   evaluation: value, gradient, and the exact degree-9 polynomial along a ray in a cell.
//! - [`skip`]: rigorous per-cell upper bounds, gathered into bricks of 4³, 16³ and 64³
//!   cells.
//! - [`search`]: the first crossing of a polynomial segment (Bernstein subdivision, Illinois).
//! - [`camera`]: the orthographic frame, its defaults and the image geometry.
//! - [`caster`]: clipping, the hierarchical 3-D DDA (a column walk for axis-aligned rays)
//!   and the exact or fixed-step search; the unskipped fixed-step baseline for benchmarks.
//! - [`schedule`]: tiles of 16×16 rays over a local rayon pool, progress.
//!
//! Exactness: a ray's hit is the first point of the clipped ray where the interpolant is ≥
//! iso, to within `tolerance_mm / 2` along the ray, with [`Search::Exact`]. Skipped space is
//! proven below iso, and inside searched cells crossings are isolated on the exact polynomial;
//! only excursions above iso shorter than the tolerance can be lost. [`Search::Fixed`] samples
//! the lattice `entry + k·step` (skipping the same proven-empty space, which does not change
//! its result) and bisects; it misses features thinner than the step.
//!
//! Speed is measured, never asserted: `cargo run --release --example render_speed -- 2`
//! (see that file for its options).

pub mod camera;
pub mod caster;
pub mod field;
pub mod kernel;
pub mod schedule;
pub mod search;
pub mod shade;
pub mod skip;

pub use camera::parse_direction;

use std::fmt;
use std::str::FromStr;

use glam::DVec3;
use thiserror::Error;

use crate::depthmap::DepthMap;
use crate::volume::limits::{memory_budget, MemoryError, RenderFootprint};
use crate::volume::Volume;

/// The interpolants of the BC-spline family (plus the tri-linear baseline).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Interpolant {
    Trilinear,
    /// The cubic B-spline (B=1, C=0) with the voxel values as its control points, as in
    /// Carr, Gee, Prager and Dalton, "Quantitative visualisation of surfaces from volumetric
    /// data": the default. It keeps the convex-hull property on the data and smooths
    /// partial-volume ripples; it only reproduces linear functions.
    BSpline,
    /// The cubic B-spline over samples prefiltered per axis with `[−1/6, 4/3, −1/6]`: it
    /// reproduces cubics (sharper, 4th order) but its coefficients may leave the data's range.
    BSplinePrefiltered,
    /// B=0, C=0.5.
    CatmullRom,
    /// B=1/3, C=1/3.
    Mitchell,
    Bc {
        b: f64,
        c: f64,
    },
}

impl Interpolant {
    /// The (B, C) pair of a cubic; `None` for tri-linear.
    pub fn bc(self) -> Option<(f64, f64)> {
        match self {
            Interpolant::Trilinear => None,
            Interpolant::BSpline | Interpolant::BSplinePrefiltered => Some((1.0, 0.0)),
            Interpolant::CatmullRom => Some((0.0, 0.5)),
            Interpolant::Mitchell => Some((1.0 / 3.0, 1.0 / 3.0)),
            Interpolant::Bc { b, c } => Some((b, c)),
        }
    }
}

impl fmt::Display for Interpolant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Interpolant::Trilinear => f.write_str("trilinear"),
            Interpolant::BSpline => f.write_str("bspline"),
            Interpolant::BSplinePrefiltered => f.write_str("bspline-prefiltered"),
            Interpolant::CatmullRom => f.write_str("catmull-rom"),
            Interpolant::Mitchell => f.write_str("mitchell"),
            Interpolant::Bc { b, c } => write!(f, "bc:{b},{c}"),
        }
    }
}

impl FromStr for Interpolant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "trilinear" => Ok(Interpolant::Trilinear),
            "bspline" => Ok(Interpolant::BSpline),
            "bspline-prefiltered" => Ok(Interpolant::BSplinePrefiltered),
            "catmull-rom" => Ok(Interpolant::CatmullRom),
            "mitchell" => Ok(Interpolant::Mitchell),
            _ => {
                let rest = s
                    .strip_prefix("bc:")
                    .ok_or_else(|| format!("unknown interpolant `{s}` ({})", INTERPOLANT_NAMES))?;
                let (b, c) = rest
                    .split_once(',')
                    .ok_or_else(|| format!("`{s}`: expected bc:B,C"))?;
                let num = |t: &str| {
                    t.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| format!("`{s}`: `{t}` is not a number"))
                };
                Ok(Interpolant::Bc {
                    b: num(b)?,
                    c: num(c)?,
                })
            }
        }
    }
}

/// The interpolant names the parser takes, for help and error texts.
pub const INTERPOLANT_NAMES: &str =
    "trilinear, bspline, bspline-prefiltered, catmull-rom, mitchell, bc:B,C";

/// How the first crossing is searched inside a candidate interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Search {
    /// Bracket every crossing with a bound, then refine to the tolerance.
    Exact,
    /// The paper's baseline: fixed steps of `step_mm`, then bisection to the tolerance.
    Fixed { step_mm: f64 },
}

impl fmt::Display for Search {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Search::Exact => f.write_str("exact"),
            Search::Fixed { step_mm } => write!(f, "fixed:{step_mm}"),
        }
    }
}

impl FromStr for Search {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "exact" {
            return Ok(Search::Exact);
        }
        let step = s
            .strip_prefix("fixed:")
            .ok_or_else(|| format!("unknown search `{s}` (exact or fixed:MM)"))?;
        match step.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(Search::Fixed { step_mm: v }),
            _ => Err(format!("`{s}`: the step must be a positive number of mm")),
        }
    }
}

/// Everything a render needs besides the volume.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSettings {
    pub iso: f32,
    /// Ray direction (normalised by the renderer).
    pub view: DVec3,
    /// Up vector; `None` takes the documented default for the view.
    pub up: Option<DVec3>,
    /// Pixel size in mm; `None`: the smallest voxel spacing.
    pub pixel_mm: Option<f64>,
    /// Image size (width, height); `None`: fits the volume's projected bounds.
    pub size: Option<[usize; 2]>,
    pub interpolant: Interpolant,
    /// Root refinement tolerance along the ray, mm.
    pub tolerance_mm: f64,
    pub search: Search,
    /// Worker threads; `None`: rayon's default.
    pub threads: Option<usize>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            iso: 300.0,
            view: DVec3::NEG_Z,
            up: None,
            pixel_mm: None,
            size: None,
            interpolant: Interpolant::BSpline,
            tolerance_mm: 0.001,
            search: Search::Exact,
            threads: None,
        }
    }
}

/// What a render measured about itself.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderStats {
    pub rays: u64,
    pub hits: u64,
    pub seconds: f64,
    /// The buffers the render was estimated to need, bytes (see [`RenderFootprint`]).
    pub estimated_bytes: u128,
}

#[derive(Debug, Error)]
pub enum RenderError {
    #[error("render setting `{field}`: {message}")]
    Setting {
        field: &'static str,
        message: String,
    },
    /// Boxed: the footprint's figures would make every render result large.
    #[error(transparent)]
    Memory(Box<MemoryError>),
}

/// Renders the depth-map of the iso-surface. `progress` is called with the number of rays
/// finished so far (from worker threads).
///
/// The coefficient volume and the skipping structure are rebuilt on each call (their cost is
/// included in `RenderStats::seconds`). The result is bit-identical for any `threads`. A
/// render whose buffers would not fit in the machine's memory is refused before any of them
/// is allocated ([`render_within`]).
pub fn render(
    volume: &Volume,
    settings: &RenderSettings,
    progress: Option<&(dyn Fn(u64) + Sync)>,
) -> Result<(DepthMap, RenderStats), RenderError> {
    render_within(volume, settings, progress, memory_budget())
}

/// [`render`] refusing, before it allocates, a render whose [`RenderFootprint`] exceeds
/// `budget` bytes (`None`: no limit).
pub fn render_within(
    volume: &Volume,
    settings: &RenderSettings,
    progress: Option<&(dyn Fn(u64) + Sync)>,
    budget: Option<u64>,
) -> Result<(DepthMap, RenderStats), RenderError> {
    let start = std::time::Instant::now();
    validate(settings)?;
    let cam = camera::Camera::new(volume, settings)?;
    let (dims, pixels) = (volume.dims(), [cam.width, cam.height]);
    let footprint = RenderFootprint::new(dims, pixels)
        .check(dims, pixels, budget)
        .map_err(|e| RenderError::Memory(Box::new(e)))?;
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = settings.threads {
        pool = pool.num_threads(n);
    }
    let pool = pool.build().map_err(|e| RenderError::Setting {
        field: "threads",
        message: format!("cannot start the worker threads: {e}"),
    })?;
    let image = pool.install(|| {
        let scene = caster::Scene::new(
            volume,
            settings.interpolant,
            settings.iso as f64,
            settings.search,
            settings.tolerance_mm,
        );
        schedule::render_tiles(&scene, &cam, progress)
    });
    let rays = (cam.width * cam.height) as u64;
    let map = DepthMap {
        width: cam.width,
        height: cam.height,
        z: image.z,
        normal: image.normal,
        cap: image.cap,
        pixel_size: cam.pixel,
        origin: cam.origin,
        right: cam.right,
        down: cam.down,
        view: cam.view,
        iso: settings.iso,
        interpolant: settings.interpolant.to_string(),
        tolerance: settings.tolerance_mm as f32,
    };
    let stats = RenderStats {
        rays,
        hits: image.hits,
        seconds: start.elapsed().as_secs_f64(),
        estimated_bytes: footprint.total(),
    };
    Ok((map, stats))
}

/// More worker threads than this is certainly a mistake (and would exhaust the process).
pub const MAX_THREADS: usize = 1024;

/// Checks the settings that the camera does not (view, up, pixel size and image size are
/// checked where the frame is built).
fn validate(s: &RenderSettings) -> Result<(), RenderError> {
    let bad = |field: &'static str, message: String| Err(RenderError::Setting { field, message });
    if !s.iso.is_finite() {
        return bad("iso", format!("{}: the iso-value must be finite", s.iso));
    }
    if !(s.tolerance_mm.is_finite() && s.tolerance_mm > 0.0) {
        return bad(
            "tolerance_mm",
            format!(
                "{} mm: the tolerance must be finite and positive",
                s.tolerance_mm
            ),
        );
    }
    if let Search::Fixed { step_mm } = s.search {
        if !(step_mm.is_finite() && step_mm > 0.0) {
            return bad(
                "search",
                format!("fixed step {step_mm} mm: it must be finite and positive"),
            );
        }
    }
    if let Interpolant::Bc { b, c } = s.interpolant {
        if !(b.is_finite() && c.is_finite()) {
            return bad("interpolant", format!("bc:{b},{c}: B and C must be finite"));
        }
    }
    match s.threads {
        Some(0) => return bad("threads", "0: at least one worker thread is needed".into()),
        Some(n) if n > MAX_THREADS => {
            return bad(
                "threads",
                format!("{n}: at most {MAX_THREADS} worker threads"),
            )
        }
        _ => {}
    }
    Ok(())
}
