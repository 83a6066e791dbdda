//! The ray caster: one ray in, at most one hit out, as a pure function of the scene.
//!
//! A ray is clipped to the box spanned by the voxel centres and walked in voxel coordinates
//! with a hierarchical 3-D DDA (Amanatides–Woo): bricks of 64³, 16³ and 4³ cells, then the
//! cells that [`Skip`] could not rule out. A ray along an axis (the usual views) walks one
//! column of cells instead, testing the brick levels at each cell, and reduces the
//! coefficients over its two fixed axes once per plane for the whole ray. The surface is the first point where the interpolant goes
//! from below the iso-value to at-or-above it; a ray whose clipped entry is already at or
//! above reports the entry point.
//!
//! Why nothing is missed by the exact search: a skipped brick or cell has a rigorous upper
//! bound below iso (see [`super::skip`]), and inside each remaining cell the restriction of
//! the interpolant to the ray segment is an exact degree-9 polynomial whose first crossing is
//! isolated by Bernstein subdivision (see [`super::search`]). Cells are visited in ray order
//! and each is searched from its start, so the first crossing found is the first overall.

use glam::DVec3;

use super::field::Field;
use super::kernel::Kernel;
use super::search::first_crossing;
use super::skip::{Skip, LEVEL_SHIFT, LEVEL_SIZE};
use super::{Interpolant, Search};
use crate::volume::Volume;

/// Slack (voxels) of the clipping box, so that rays lying exactly on a face of the box (the
/// edge pixels of an axis view) are not lost to rounding.
const CLIP_EPS: f64 = 1e-7;

/// What every ray of a render shares.
pub struct Scene {
    pub field: Field,
    pub skip: Skip,
    pub iso: f64,
    pub search: Search,
    /// Refinement tolerance along the ray, mm: hits are within half of it.
    pub tolerance: f64,
    /// Whether oblique segments are first checked against
    /// [`Field::segment_upper_bound`] (monotone kernels only). On by default; it changes no
    /// result, only the time (turned off to measure it).
    pub segment_bound: bool,
    origin: DVec3,
    spacing: DVec3,
    hi: DVec3,
}

/// A ray in world coordinates; `dir` is a unit vector and the ray parameter is in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: DVec3,
    pub dir: DVec3,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin, mm.
    pub t: f64,
    /// Unit normal out of the material, world axes: along −∇f (analytic gradient). For an
    /// entry hit, the outward normal of the box face the ray entered through (−dir if it
    /// started inside the box); −dir too where the gradient vanishes.
    pub normal: DVec3,
    /// Whether the ray was already in material where it entered the box.
    pub entry: bool,
}

impl Scene {
    /// Precomputes the coefficient volume and the skipping structure (parallel: call it inside
    /// the render's thread pool; the result does not depend on the thread count).
    pub fn new(
        volume: &Volume,
        interpolant: Interpolant,
        iso: f64,
        search: Search,
        tolerance: f64,
    ) -> Scene {
        let field = Field::new(volume, Kernel::new(interpolant));
        let skip = Skip::new(&field, iso);
        let dims = volume.dims();
        Scene {
            field,
            skip,
            iso,
            search,
            tolerance,
            segment_bound: true,
            origin: DVec3::from_array(volume.origin()),
            spacing: DVec3::from_array(volume.spacing()),
            hi: DVec3::new(
                (dims[0] - 1) as f64,
                (dims[1] - 1) as f64,
                (dims[2] - 1) as f64,
            ),
        }
    }

    /// Voxel coordinates of a world point.
    #[inline]
    pub fn to_voxel(&self, p: DVec3) -> DVec3 {
        (p - self.origin) / self.spacing
    }

    /// The interpolated value at a world point (clamped to the box like the taps).
    pub fn value_at(&self, p: DVec3) -> f64 {
        self.field.value(self.to_voxel(p))
    }

    /// The clipped parameter interval `[t_in, t_out]` of a ray in the box (t ≥ 0), and the
    /// axis of the face it enters through (`None` when it starts inside).
    pub fn clip(&self, ray: &Ray) -> Option<(f64, f64, Option<usize>)> {
        let o = self.to_voxel(ray.origin);
        let d = ray.dir / self.spacing;
        let (mut tn, mut tf, mut axis) = (0.0f64, f64::INFINITY, None);
        for a in 0..3 {
            let (lo, hi) = (-CLIP_EPS, self.hi[a] + CLIP_EPS);
            if d[a] == 0.0 {
                if o[a] < lo || o[a] > hi {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d[a];
            let (t1, t2) = ((lo - o[a]) * inv, (hi - o[a]) * inv);
            let (t1, t2) = if t1 <= t2 { (t1, t2) } else { (t2, t1) };
            if t1 > tn {
                tn = t1;
                axis = Some(a);
            }
            tf = tf.min(t2);
        }
        (tn <= tf).then_some((tn, tf, axis))
    }
}

/// Casts one ray: the first crossing of the iso-surface inside the volume's box.
pub fn cast(scene: &Scene, ray: &Ray) -> Option<Hit> {
    if !(ray.origin.is_finite() && ray.dir.is_finite()) || ray.dir == DVec3::ZERO {
        return None;
    }
    let (tn, tf, axis) = scene.clip(ray)?;
    let o = scene.to_voxel(ray.origin);
    let d = ray.dir / scene.spacing;
    let iso = scene.iso;
    let field = &scene.field;
    let tol = scene.tolerance;
    let monotone = field.kernel.monotone && scene.segment_bound;
    // A ray along one axis (the usual views) walks a single column of cells.
    let along = match [d.x != 0.0, d.y != 0.0, d.z != 0.0] {
        [true, false, false] => Some(0),
        [false, true, false] => Some(1),
        [false, false, true] => Some(2),
        _ => None,
    };
    let t = match (scene.search, along) {
        (Search::Exact, Some(m)) => {
            // The fixed-axis reduction of the column is shared by all its cells.
            let mut col = None;
            let forward = d[m] > 0.0;
            walk_column(scene, o, d, m, tn, tf, |cell, ta, tb, whole| {
                let seg = tb - ta;
                let col = col.get_or_insert_with(|| {
                    let c = DVec3::new(cell[0] as f64, cell[1] as f64, cell[2] as f64);
                    field.column(cell, o - c, m)
                });
                let poly = if whole {
                    // The segment is the cell from face to face: the local coordinate runs
                    // over [0, 1] exactly (up to the rounding of `ta` and `tb`).
                    field.column_whole(col, cell[m], forward, iso)?
                } else {
                    let am = o[m] + d[m] * ta - cell[m] as f64;
                    let mut poly = field.column_poly(col, cell[m], am, d[m] * seg);
                    poly[0] -= iso;
                    poly
                };
                let tol_s = if seg > 0.0 { tol / seg } else { 1.0 };
                first_crossing(&poly, tol_s).map(|s| ta + s * seg)
            })
        }
        (Search::Exact, None) => walk(scene, o, d, tn, tf, |cell, ta, tb| {
            let seg = tb - ta;
            let c = DVec3::new(cell[0] as f64, cell[1] as f64, cell[2] as f64);
            let (a, b) = (o + d * ta - c, d * seg);
            // Oblique segments: a cheap rigorous bound first, the polynomial only if needed.
            let axis_aligned = (b.x == 0.0) as u8 + (b.y == 0.0) as u8 + (b.z == 0.0) as u8 >= 2;
            if monotone && !axis_aligned && field.segment_upper_bound(cell, a, b) < iso {
                return None;
            }
            let mut poly = field.line_poly(cell, a, b);
            poly[0] -= iso;
            let tol_s = if seg > 0.0 { tol / seg } else { 1.0 };
            first_crossing(&poly, tol_s).map(|s| ta + s * seg)
        }),
        (Search::Fixed { step_mm }, _) => {
            // Samples on the lattice tn + k·step; only those in candidate cells are evaluated,
            // which gives the same result as evaluating all of them (the others are < iso).
            let mut last_k: i64 = -1;
            let mut visit = |_: [usize; 3], ta: f64, tb: f64| {
                let k0 = (((ta - tn) / step_mm).ceil() as i64).max(last_k + 1);
                let mut k = k0;
                loop {
                    let t = tn + k as f64 * step_mm;
                    if t > tb || t > tf {
                        break;
                    }
                    last_k = k;
                    if field.value(o + d * t) >= iso {
                        if k == 0 {
                            return Some(tn);
                        }
                        let (mut lo, mut hi) = (t - step_mm, t);
                        while hi - lo > tol {
                            let mid = 0.5 * (lo + hi);
                            if field.value(o + d * mid) >= iso {
                                hi = mid;
                            } else {
                                lo = mid;
                            }
                        }
                        return Some(0.5 * (lo + hi));
                    }
                    k += 1;
                }
                None
            };
            match along {
                Some(m) => walk_column(scene, o, d, m, tn, tf, |c, ta, tb, _| visit(c, ta, tb)),
                None => walk(scene, o, d, tn, tf, visit),
            }
        }
    }?;
    let entry = t == tn;
    let normal = if entry {
        match axis {
            Some(a) => {
                let mut n = DVec3::ZERO;
                n[a] = -ray.dir[a].signum();
                n
            }
            None => -ray.dir,
        }
    } else {
        let (_, g) = field.value_grad(o + d * t);
        let g = g / scene.spacing;
        let len = g.length();
        if len > 0.0 && len.is_finite() {
            -g / len
        } else {
            -ray.dir
        }
    };
    Some(Hit { t, normal, entry })
}

/// The paper's baseline, without any empty-space skipping: samples at `t_in + k·step_mm`
/// along the whole clipped ray, then bisection to the scene's tolerance. Returns the depth
/// (mm from the ray origin). For benchmarks; [`cast`] with [`Search::Fixed`] gives the same
/// depth faster, by evaluating only the samples in cells that may reach the iso-value.
pub fn cast_fixed_unskipped(scene: &Scene, ray: &Ray, step_mm: f64) -> Option<f64> {
    let (tn, tf, _) = scene.clip(ray)?;
    let o = scene.to_voxel(ray.origin);
    let d = ray.dir / scene.spacing;
    let at = |t: f64| scene.field.value(o + d * t);
    let mut k = 0u64;
    loop {
        let t = tn + k as f64 * step_mm;
        if t > tf {
            return None;
        }
        if at(t) >= scene.iso {
            if k == 0 {
                return Some(tn);
            }
            let (mut lo, mut hi) = (t - step_mm, t);
            while hi - lo > scene.tolerance {
                let mid = 0.5 * (lo + hi);
                if at(mid) >= scene.iso {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return Some(0.5 * (lo + hi));
        }
        k += 1;
    }
}

/// Walks the candidate cells of the segment `[tn, tf]` of the ray `o + t·d` (voxel
/// coordinates) in order, calling `visit(cell, t_a, t_b)` until it returns a hit.
#[inline]
fn walk<F>(scene: &Scene, o: DVec3, d: DVec3, tn: f64, tf: f64, mut visit: F) -> Option<f64>
where
    F: FnMut([usize; 3], f64, f64) -> Option<f64>,
{
    let mut step = [0i64; 3];
    let mut inv = [f64::INFINITY; 3];
    for a in 0..3 {
        if d[a] != 0.0 {
            step[a] = if d[a] > 0.0 { 1 } else { -1 };
            inv[a] = 1.0 / d[a];
        }
    }
    let ray = Dda { o, d, step, inv };
    let top = LEVEL_SIZE.len() - 1;
    let n = scene.skip.levels[top].n;
    let hi = [n[0] as i64 - 1, n[1] as i64 - 1, n[2] as i64 - 1];
    walk_level(scene, &ray, top, [0; 3], hi, tn, tf, &mut visit)
}

/// [`walk`] for a ray moving along axis `m` only: the cells of one column in order. A
/// candidate cell is one flag lookup (the column's flags are a strided run of the cell
/// level); at an empty cell the walk jumps to the far face of the coarsest empty brick
/// around it, so an empty brick is crossed in one step. Cell and brick boundaries are the same numbers as in
/// [`walk`] (`(edge − o)/d` with integer edges), so the visited segments are too. `visit`
/// also learns whether the segment is the whole cell (entered and left at its faces).
#[inline]
fn walk_column<F>(
    scene: &Scene,
    o: DVec3,
    d: DVec3,
    m: usize,
    tn: f64,
    tf: f64,
    mut visit: F,
) -> Option<f64>
where
    F: FnMut([usize; 3], f64, f64, bool) -> Option<f64>,
{
    let ncell = scene.field.ncell();
    let p = o + d * tn;
    let mut c = [0usize; 3];
    for a in 0..3 {
        c[a] = (p[a].floor().max(0.0) as usize).min(ncell[a] - 1);
    }
    let forward = d[m] > 0.0;
    let inv = 1.0 / d[m];
    let levels = &scene.skip.levels;
    let cells = &levels[0];
    let stride = [1, cells.n[0], cells.n[0] * cells.n[1]][m];
    let mut fixed = c;
    fixed[m] = 0;
    let column = cells.index(fixed);
    let mut t = tn;
    // Whether `t` is the face the walk entered the current cell through.
    let mut at_face = false;
    loop {
        if cells.flag(column + c[m] * stride) {
            let (t_next, whole) = {
                let edge = if forward { c[m] + 1 } else { c[m] };
                let tx = (edge as f64 - o[m]) * inv;
                if tx < tf {
                    (tx.max(t), at_face && tx > t)
                } else {
                    (tf.max(t), false)
                }
            };
            if let Some(hit) = visit(c, t, t_next, whole) {
                return Some(hit);
            }
            if t_next >= tf {
                return None;
            }
            if forward {
                c[m] += 1;
                if c[m] >= ncell[m] {
                    return None;
                }
            } else {
                if c[m] == 0 {
                    return None;
                }
                c[m] -= 1;
            }
            t = t_next;
            at_face = true;
            continue;
        }
        // The coarsest empty node here (the cell itself is empty). A node inside an empty one
        // is empty, so the levels are tested from the finest up: near a surface, where most
        // empty cells are, the first test ends the search.
        let mut shift = 0;
        for level in 1..LEVEL_SIZE.len() {
            let s = LEVEL_SHIFT[level];
            if levels[level].get(c.map(|v| v >> s)) {
                break;
            }
            shift = s;
        }
        let node = c[m] >> shift;
        let edge = if forward { node + 1 } else { node } << shift;
        let tx = (edge as f64 - o[m]) * inv;
        let t_next = if tx < tf { tx } else { tf }.max(t);
        if t_next >= tf {
            return None;
        }
        if forward {
            if edge >= ncell[m] {
                return None;
            }
            c[m] = edge;
        } else {
            if edge == 0 {
                return None;
            }
            c[m] = edge - 1;
        }
        t = t_next;
        at_face = true;
    }
}

/// A ray prepared for the DDA: origin, direction, step signs and inverse direction.
struct Dda {
    o: DVec3,
    d: DVec3,
    step: [i64; 3],
    inv: [f64; 3],
}

#[inline]
fn argmin(v: &[f64; 3]) -> usize {
    if v[0] <= v[1] {
        if v[0] <= v[2] {
            0
        } else {
            2
        }
    } else if v[1] <= v[2] {
        1
    } else {
        2
    }
}

/// Amanatides–Woo over the nodes `lo..=hi` of one level of the hierarchy, for `[t0, t1]`:
/// flagged nodes are descended into (cells are visited). The starting node is clamped into
/// the range, which keeps the levels consistent whatever the rounding of `o + t·d`.
#[allow(clippy::too_many_arguments)]
fn walk_level<F>(
    scene: &Scene,
    ray: &Dda,
    level: usize,
    lo: [i64; 3],
    hi: [i64; 3],
    t0: f64,
    t1: f64,
    visit: &mut F,
) -> Option<f64>
where
    F: FnMut([usize; 3], f64, f64) -> Option<f64>,
{
    let size = LEVEL_SIZE[level] as f64;
    let flags = &scene.skip.levels[level];
    let p = ray.o + ray.d * t0;
    let mut c = [0i64; 3];
    for a in 0..3 {
        c[a] = ((p[a] / size).floor() as i64).clamp(lo[a], hi[a]);
    }
    let mut t = t0;
    loop {
        let mut tx = [f64::INFINITY; 3];
        for a in 0..3 {
            if ray.step[a] != 0 {
                let edge = if ray.step[a] > 0 { c[a] + 1 } else { c[a] } as f64 * size;
                tx[a] = (edge - ray.o[a]) * ray.inv[a];
            }
        }
        let axis = argmin(&tx);
        // min(tx, t1), then max(·, t), without the NaN handling of f64::min/max.
        let mut t_next = if tx[axis] < t1 { tx[axis] } else { t1 };
        if t_next < t {
            t_next = t;
        }
        let cu = [c[0] as usize, c[1] as usize, c[2] as usize];
        if flags.get(cu) {
            let found = if level == 0 {
                visit(cu, t, t_next)
            } else {
                let r = (LEVEL_SIZE[level] / LEVEL_SIZE[level - 1]) as i64;
                let n = scene.skip.levels[level - 1].n;
                let clo = [c[0] * r, c[1] * r, c[2] * r];
                let chi = [
                    (clo[0] + r).min(n[0] as i64) - 1,
                    (clo[1] + r).min(n[1] as i64) - 1,
                    (clo[2] + r).min(n[2] as i64) - 1,
                ];
                walk_level(scene, ray, level - 1, clo, chi, t, t_next, visit)
            };
            if found.is_some() {
                return found;
            }
        }
        if t_next >= t1 {
            return None;
        }
        c[axis] += ray.step[axis];
        if c[axis] < lo[axis] || c[axis] > hi[axis] {
            return None;
        }
        t = t_next;
    }
}
