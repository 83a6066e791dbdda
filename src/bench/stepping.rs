//! The search alone, timed apart from the render around it: the exact search against fixed
//! steps of 0.05 mm (both to 1 µm), in the two readings of the speed target.
//!
//! - *Same skipping*: [`Search::Fixed`] as the renderer runs it, sampling only inside cells
//!   the rigorous bounds could not rule out. This is the fair comparison of the two searches.
//! - *Paper's stepping*: the baseline as the paper describes it, fixed steps along the
//!   whole clipped ray with no empty-space skipping ([`cast_fixed_unskipped`]). It is too slow
//!   to run on every pixel, so both it and the exact search are timed on every 8th pixel in
//!   each direction.
//!
//! Both use the same precomputed scene (coefficients and bounds), which is left out of the
//! times; [`super::targets`] also reports the whole-render ratio, which includes it. The
//! times are CPU time of the calling thread (single-threaded casting), so a busy machine
//! slows the figures less than it does wall time.

use std::time::Instant;

use crate::render::camera::Camera;
use crate::render::caster::{cast, cast_fixed_unskipped, Ray, Scene};
use crate::render::{Interpolant, Search};
use crate::volume::phantom::Phantom;

use super::plan::{settings, SearchCase, FINE_TOL_MM};
use super::render::median;
use super::BenchError;

/// The fixed step of the target, mm.
pub const TARGET_STEP_MM: f64 = 0.05;
/// Every how many pixels (each direction) the unskipped baseline is timed.
pub const SUBSET_STRIDE: usize = 8;

/// Search-only timings of one phantom (B-spline, 1 µm).
#[derive(Debug, Clone, PartialEq)]
pub struct SearchTiming {
    pub phantom: String,
    pub rays: usize,
    /// Seconds to cast every pixel, one thread, median of repeats: (CPU, wall).
    pub exact: (f64, f64),
    pub fixed_skipped: (f64, f64),
    pub subset_rays: usize,
    pub exact_subset: (f64, f64),
    pub fixed_unskipped_subset: (f64, f64),
    /// Hits of the exact and the unskipped search on the subset (they should agree closely).
    pub subset_hits: (usize, usize),
}

impl SearchTiming {
    /// Fixed over exact with the same skipping, CPU time.
    pub fn same_skipping_ratio(&self) -> f64 {
        self.fixed_skipped.0 / self.exact.0
    }
    /// Unskipped fixed over exact on the subset, CPU time.
    pub fn paper_ratio(&self) -> f64 {
        self.fixed_unskipped_subset.0 / self.exact_subset.0
    }
}

/// CPU time of the calling thread, seconds (Linux `schedstat`, nanoseconds), if available.
fn thread_cpu() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_ascii_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

/// (CPU, wall) seconds of one call of `f`, median of `repeats` measurements of `inner` calls
/// each (short searches are repeated so that the clock's granularity does not matter); CPU
/// falls back to wall without a clock.
fn timed(repeats: usize, inner: usize, mut f: impl FnMut() -> usize) -> ((f64, f64), usize) {
    let (mut cpu, mut wall, mut out) = (Vec::new(), Vec::new(), 0);
    let inner = inner.max(1);
    for _ in 0..repeats.max(1) {
        let (c0, t0) = (thread_cpu(), Instant::now());
        for _ in 0..inner {
            out = f();
        }
        let w = t0.elapsed().as_secs_f64() / inner as f64;
        wall.push(w);
        cpu.push(match (c0, thread_cpu()) {
            (Some(a), Some(b)) => (b - a) / inner as f64,
            _ => w,
        });
    }
    ((median(cpu), median(wall)), out)
}

/// Times the searches on `phantom` with the bench's B-spline settings.
pub fn time_searches(
    label: &str,
    phantom: &Phantom,
    pixel_mm: Option<f64>,
    repeats: usize,
) -> Result<SearchTiming, BenchError> {
    let s = settings(
        phantom.iso,
        Interpolant::BSpline,
        SearchCase::exact(FINE_TOL_MM),
        pixel_mm,
    );
    let err = |source| BenchError::Render {
        what: format!("{label} search timing"),
        source,
    };
    let cam = Camera::new(&phantom.volume, &s).map_err(err)?;
    let mut scene = Scene::new(
        &phantom.volume,
        s.interpolant,
        s.iso as f64,
        Search::Exact,
        s.tolerance_mm,
    );
    let ray = |c: usize, r: usize| Ray {
        origin: cam.pixel_centre(c, r),
        dir: cam.view,
    };
    let all: Vec<Ray> = (0..cam.height)
        .flat_map(|r| (0..cam.width).map(move |c| (c, r)))
        .map(|(c, r)| ray(c, r))
        .collect();
    let subset: Vec<Ray> = (0..cam.height)
        .step_by(SUBSET_STRIDE)
        .flat_map(|r| (0..cam.width).step_by(SUBSET_STRIDE).map(move |c| (c, r)))
        .map(|(c, r)| ray(c, r))
        .collect();
    let hits =
        |scene: &Scene, rays: &[Ray]| rays.iter().filter(|r| cast(scene, r).is_some()).count();
    let (exact, _) = timed(repeats, 10, || hits(&scene, &all));
    let (exact_subset, exact_hits) = timed(repeats, 50, || hits(&scene, &subset));
    let (fixed_unskipped_subset, fixed_hits) = timed(1, 1, || {
        subset
            .iter()
            .filter(|r| cast_fixed_unskipped(&scene, r, TARGET_STEP_MM).is_some())
            .count()
    });
    scene.search = Search::Fixed {
        step_mm: TARGET_STEP_MM,
    };
    let (fixed_skipped, _) = timed(repeats, 1, || hits(&scene, &all));
    Ok(SearchTiming {
        phantom: label.to_string(),
        rays: all.len(),
        exact,
        fixed_skipped,
        subset_rays: subset.len(),
        exact_subset,
        fixed_unskipped_subset,
        subset_hits: (exact_hits, fixed_hits),
    })
}
