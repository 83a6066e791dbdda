//! Rendered depth against the exact surface, pixel by pixel.
//!
//! Each pixel's ray is the renderer's own (image-plane point `origin + c·ps·right + r·ps·down`,
//! direction `view`), cast against the phantom's analytic [`Shape`]. Three kinds of disagreement
//! are kept apart, because mixing them would let one hide the other:
//! - depth error where both hit the same surface (RMS, max, 95th percentile),
//! - topology: truth hits and the render misses (`missed_vs_truth`) or the reverse
//!   (`false_hits`), or both hit but more than `wrong_surface_mm` apart (`wrong_surface`:
//!   a different surface, e.g. a thin wall stepped over),
//! - the *rim*: pixels within `rim_mm` (in the image plane) of a truth silhouette or of a
//!   truth depth jump. There the ray grazes the surface, partial volume smears the boundary
//!   over a voxel and depth errors explode as 1/cos of the incidence angle; those pixels are
//!   counted (`rim_excluded`) and left out of everything else.
//!
//! The truth is clipped to the sampled box (voxel centres ± half a voxel): material outside
//! the scanned field of view cannot be rendered, so a truth hit beyond the box counts as a
//! miss rather than as a render failure.

use glam::DVec3;
use rayon::prelude::*;

use crate::depthmap::DepthMap;
use crate::volume::phantom::Shape;
use crate::volume::Volume;

/// Where the comparison draws its lines, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthParams {
    /// Image-plane distance from a silhouette or depth jump inside which pixels are excluded.
    pub rim_mm: f64,
    /// Depth difference between neighbouring truth pixels that marks a jump (an occluding edge).
    pub jump_mm: f64,
    /// Depth difference beyond which a render hit counts as a different surface.
    pub wrong_surface_mm: f64,
    /// Truth hits outside this box (min, max corner, mm) are ignored; `None`: no clipping.
    pub clip: Option<(DVec3, DVec3)>,
}

impl TruthParams {
    /// The bench's choice for a volume of the given spacing: rim 1.5 voxels, jumps and wrong
    /// surfaces at 2 voxels (largest spacing, so anisotropic CT is judged by its coarse axis).
    pub fn for_spacing(spacing: [f64; 3]) -> Self {
        let v = spacing.iter().cloned().fold(0.0, f64::max);
        TruthParams {
            rim_mm: 1.5 * v,
            jump_mm: 2.0 * v,
            wrong_surface_mm: 2.0 * v,
            clip: None,
        }
    }

    /// [`Self::for_spacing`] of the volume, clipped to its sampled box.
    pub fn for_volume(volume: &Volume) -> Self {
        let (lo, hi) = volume.bounds();
        let half = 0.5 * DVec3::from_array(volume.spacing());
        TruthParams {
            clip: Some((lo - half, hi + half)),
            ..Self::for_spacing(volume.spacing())
        }
    }
}

/// The exact depth per pixel (`None`: the ray misses the solid).
#[derive(Debug, Clone, PartialEq)]
pub struct TruthMap {
    pub width: usize,
    pub height: usize,
    pub depth: Vec<Option<f64>>,
}

/// The world ray of pixel (c, r): start on the image plane, unit direction.
pub fn pixel_ray(dm: &DepthMap, c: usize, r: usize) -> (DVec3, DVec3) {
    let origin =
        dm.origin + dm.right * (c as f64 * dm.pixel_size) + dm.down * (r as f64 * dm.pixel_size);
    (origin, dm.view.normalize())
}

/// The exact depth of every pixel; with `clip`, hits outside the box count as misses.
pub fn truth_map(dm: &DepthMap, shape: &dyn Shape, clip: Option<(DVec3, DVec3)>) -> TruthMap {
    let inside = |p: DVec3| clip.is_none_or(|(lo, hi)| p.cmpge(lo).all() && p.cmple(hi).all());
    let depth = (0..dm.height)
        .into_par_iter()
        .flat_map_iter(|r| {
            (0..dm.width).map(move |c| {
                let (o, d) = pixel_ray(dm, c, r);
                shape.first_hit(o, d).filter(|&t| inside(o + d * t))
            })
        })
        .collect();
    TruthMap {
        width: dm.width,
        height: dm.height,
        depth,
    }
}

/// Pixels within `rim_px` pixels of a silhouette or a depth jump larger than `jump_mm`. Both
/// sides of an edge are marked, so near-silhouette false hits are excluded too.
pub fn rim_mask(truth: &TruthMap, rim_px: f64, jump_mm: f64) -> Vec<bool> {
    let (w, h) = (truth.width, truth.height);
    let at = |c: usize, r: usize| truth.depth[r * w + c];
    let differs = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(x), Some(y)) => (x - y).abs() > jump_mm,
        (None, None) => false,
        _ => true,
    };
    let mut edge = vec![false; w * h];
    for r in 0..h {
        for c in 0..w {
            let here = at(c, r);
            if (c + 1 < w && differs(here, at(c + 1, r)))
                || (r + 1 < h && differs(here, at(c, r + 1)))
            {
                edge[r * w + c] = true;
                // The neighbour is on the edge as much as this pixel is.
                if c + 1 < w && differs(here, at(c + 1, r)) {
                    edge[r * w + c + 1] = true;
                }
                if r + 1 < h && differs(here, at(c, r + 1)) {
                    edge[(r + 1) * w + c] = true;
                }
            }
        }
    }
    let rad = rim_px.max(0.0);
    let reach = rad.floor() as isize;
    let mut rim = edge.clone();
    for r in 0..h as isize {
        for c in 0..w as isize {
            if !edge[r as usize * w + c as usize] {
                continue;
            }
            for dr in -reach..=reach {
                for dc in -reach..=reach {
                    let (rr, cc) = (r + dr, c + dc);
                    let inside = rr >= 0 && cc >= 0 && (rr as usize) < h && (cc as usize) < w;
                    if inside && ((dr * dr + dc * dc) as f64) <= rad * rad {
                        rim[rr as usize * w + cc as usize] = true;
                    }
                }
            }
        }
    }
    rim
}

/// How one depth-map compares to the truth.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ErrorStats {
    pub pixels: usize,
    pub truth_hits: usize,
    pub render_hits: usize,
    pub rim_excluded: usize,
    /// Pixels that entered the depth statistics.
    pub compared: usize,
    /// NaN when `compared` is 0.
    pub rms_mm: f64,
    pub max_mm: f64,
    pub p95_mm: f64,
    /// Signed mean (render − truth): a bias, e.g. a surface shifted by blur or the kernel.
    pub mean_mm: f64,
    pub missed_vs_truth: usize,
    pub false_hits: usize,
    pub wrong_surface: usize,
}

/// Compares `dm` to `truth`, skipping pixels marked in `rim`.
pub fn compare(dm: &DepthMap, truth: &TruthMap, rim: &[bool], wrong_surface_mm: f64) -> ErrorStats {
    assert_eq!(
        (dm.width, dm.height),
        (truth.width, truth.height),
        "truth map built from another depth-map"
    );
    let mut s = ErrorStats {
        pixels: dm.z.len(),
        ..ErrorStats::default()
    };
    let mut errs = Vec::new();
    let mut sum = 0.0;
    for (i, (&z, &t)) in dm.z.iter().zip(&truth.depth).enumerate() {
        let hit = z.is_finite();
        s.truth_hits += t.is_some() as usize;
        s.render_hits += hit as usize;
        if rim[i] {
            s.rim_excluded += 1;
            continue;
        }
        match (t, hit) {
            (Some(_), false) => s.missed_vs_truth += 1,
            (None, true) => s.false_hits += 1,
            (None, false) => {}
            (Some(t), true) => {
                let e = z as f64 - t;
                if e.abs() > wrong_surface_mm {
                    s.wrong_surface += 1;
                } else {
                    sum += e;
                    errs.push(e.abs());
                }
            }
        }
    }
    s.compared = errs.len();
    if errs.is_empty() {
        s.rms_mm = f64::NAN;
        s.max_mm = f64::NAN;
        s.p95_mm = f64::NAN;
        s.mean_mm = f64::NAN;
        return s;
    }
    let n = errs.len() as f64;
    s.rms_mm = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    s.mean_mm = sum / n;
    errs.sort_by(f64::total_cmp);
    s.max_mm = errs[errs.len() - 1];
    s.p95_mm = percentile_sorted(&errs, 0.95);
    s
}

/// Nearest-rank percentile of an ascending, non-empty slice.
pub fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Truth map, rim and comparison in one go.
pub fn measure(dm: &DepthMap, shape: &dyn Shape, params: &TruthParams) -> ErrorStats {
    let truth = truth_map(dm, shape, params.clip);
    let rim = rim_mask(&truth, params.rim_mm / dm.pixel_size, params.jump_mm);
    compare(dm, &truth, &rim, params.wrong_surface_mm)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ball of radius 10 mm at the origin.
    struct Ball;
    impl Shape for Ball {
        fn inside(&self, p: DVec3) -> bool {
            p.length() <= 10.0
        }
        fn first_hit(&self, o: DVec3, d: DVec3) -> Option<f64> {
            if self.inside(o) {
                return Some(0.0);
            }
            let b = o.dot(d);
            let disc = b * b - (o.length_squared() - 100.0);
            if disc < 0.0 {
                return None;
            }
            let t = -b - disc.sqrt();
            (t >= 0.0).then_some(t)
        }
    }

    /// A 61×61 view down −z at 0.5 mm pixels, centred on the ball, with the exact depths.
    fn exact_map() -> DepthMap {
        let (w, h) = (61, 61);
        let mut dm = DepthMap {
            width: w,
            height: h,
            z: vec![f32::INFINITY; w * h],
            normal: vec![[0.0; 3]; w * h],
            cap: Vec::new(),
            pixel_size: 0.5,
            origin: DVec3::new(-15.0, 15.0, 20.0),
            right: DVec3::X,
            down: DVec3::NEG_Y,
            view: DVec3::NEG_Z,
            iso: 0.0,
            interpolant: "test".into(),
            tolerance: 0.001,
        };
        for r in 0..h {
            for c in 0..w {
                let (o, d) = pixel_ray(&dm, c, r);
                if let Some(t) = Ball.first_hit(o, d) {
                    let i = dm.index(c, r);
                    dm.z[i] = t as f32;
                }
            }
        }
        dm
    }

    const P: TruthParams = TruthParams {
        rim_mm: 1.5,
        jump_mm: 2.0,
        wrong_surface_mm: 2.0,
        clip: None,
    };

    #[test]
    fn exact_render_has_no_error() {
        let dm = exact_map();
        let s = measure(&dm, &Ball, &P);
        assert_eq!(s.truth_hits, s.render_hits);
        assert!(s.compared > 800, "compared {}", s.compared);
        assert!(s.rim_excluded > 100, "rim {}", s.rim_excluded);
        // Only f32 rounding of depths ≤ 20 mm.
        assert!(s.rms_mm < 1e-5 && s.max_mm < 1e-5, "{s:?}");
        assert_eq!(
            (s.missed_vs_truth, s.false_hits, s.wrong_surface),
            (0, 0, 0)
        );
    }

    #[test]
    fn constant_offset_is_measured() {
        let mut dm = exact_map();
        for z in dm.z.iter_mut().filter(|z| z.is_finite()) {
            *z += 0.01;
        }
        let s = measure(&dm, &Ball, &P);
        for v in [s.rms_mm, s.max_mm, s.p95_mm, s.mean_mm] {
            assert!((v - 0.01).abs() < 2e-5, "{s:?}");
        }
    }

    #[test]
    fn topology_errors_are_counted_apart() {
        let mut dm = exact_map();
        let base = measure(&dm, &Ball, &P);
        let centre = dm.index(30, 30);
        dm.z[centre] = f32::INFINITY; // truth hits, render misses
        let corner = dm.index(1, 1);
        dm.z[corner] = 3.0; // render hits air
        let near = dm.index(31, 30);
        dm.z[near] += 5.0; // a surface 5 mm behind
        let off = dm.index(29, 30);
        dm.z[off] += 0.5; // a plain depth error
        let s = measure(&dm, &Ball, &P);
        assert_eq!(s.missed_vs_truth, 1);
        assert_eq!(s.false_hits, 1);
        assert_eq!(s.wrong_surface, 1);
        assert_eq!(s.compared, base.compared - 2);
        assert!((s.max_mm - 0.5).abs() < 1e-5);
        assert!(s.p95_mm < 0.01);
    }

    #[test]
    fn silhouette_rim_is_excluded() {
        let dm = exact_map();
        let truth = truth_map(&dm, &Ball, None);
        // Silhouettes only (no depth jump is that large).
        let rim = rim_mask(&truth, 3.0, 100.0);
        // Column 30 is x = 0; the silhouette crosses row r where |15 − 0.5 r| = 10: r = 10, 50.
        assert!(rim[dm.index(30, 10)] && rim[dm.index(30, 9)]);
        assert!(rim[dm.index(30, 13)], "3 px inside the silhouette");
        assert!(!rim[dm.index(30, 14)], "4 px inside is outside the rim");
        assert!(!rim[dm.index(30, 30)] && !rim[dm.index(0, 0)]);
        // Rows 10 → 11 drop 3.1 mm (grazing slope): a jump edge, so the rim reaches row 14.
        let rim = rim_mask(&truth, 3.0, 2.0);
        assert!(rim[dm.index(30, 14)] && !rim[dm.index(30, 15)]);
        let none = rim_mask(&truth, 0.0, 2.0);
        assert!(none[dm.index(30, 10)] && !none[dm.index(30, 12)]);
    }

    #[test]
    fn truth_outside_the_sampled_box_is_a_miss() {
        let dm = exact_map();
        let clip = Some((DVec3::new(-20.0, -20.0, -20.0), DVec3::new(0.0, 20.0, 20.0)));
        let t = truth_map(&dm, &Ball, clip);
        // Column 40 is x = 5: the ball is there, but outside the box.
        assert!(t.depth[dm.index(40, 30)].is_none());
        assert!(t.depth[dm.index(20, 30)].is_some());
        let params = TruthParams { clip, ..P };
        let s = measure(&dm, &Ball, &params);
        assert_eq!(s.missed_vs_truth, 0);
        assert!(
            s.false_hits > 100,
            "the render's hits at x > 0 are now false: {s:?}"
        );
    }

    #[test]
    fn volume_params_clip_half_a_voxel_out() {
        let v = Volume::filled([3, 4, 5], [1.0, 1.0, 2.0], [0.0; 3], 0.0).unwrap();
        let p = TruthParams::for_volume(&v);
        assert_eq!(p.rim_mm, 3.0);
        let (lo, hi) = p.clip.unwrap();
        assert_eq!(lo, DVec3::new(-0.5, -0.5, -1.0));
        assert_eq!(hi, DVec3::new(2.5, 3.5, 9.0));
    }

    #[test]
    fn empty_comparison_is_nan_not_zero() {
        let mut dm = exact_map();
        dm.z.iter_mut().for_each(|z| *z = f32::INFINITY);
        let s = measure(&dm, &Ball, &P);
        assert_eq!(s.compared, 0);
        assert!(s.rms_mm.is_nan());
        assert!(s.missed_vs_truth > 800);
    }

    #[test]
    fn percentile_is_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile_sorted(&v, 0.95), 95.0);
        assert_eq!(percentile_sorted(&[7.0], 0.95), 7.0);
    }
}
