//! Drop-cutter bounds that are tight against the bilinear target, by branch and bound.
//!
//! The exact cutter location at `p` is `CL(p) = max_q S(q) − F(q)` with `F(q) = f_δ(|q − p|)`
//! over the tool's disc, where `S` is the bilinear target and `f_δ(ρ) = f((ρ − δ)₊)` is the
//! tool profile relaxed by the XY rounding slack `δ` (radius `R + δ`): a bound for `f_δ` holds
//! for every tool position within `δ` of `p`. Beyond the node rectangle the target is the
//! constant `outside`, reached at the nearest point of the border: that part is closed form.
//!
//! Inside, the search runs over axis-aligned boxes, each inside one grid cell, so `S` is
//! bilinear on a box and is determined by its four corner heights. A box gets the lower of two
//! upper bounds on `max_{q∈B} S(q) − F(q)`:
//! - *prism*: the highest corner minus `F` at the box's nearest point (`f` is increasing);
//! - *second order*, when the whole box is within reach: with bilinear weights `wᵢ`,
//!   `S(q) − F(q) = Σ wᵢ (S(cᵢ) − F(cᵢ)) + [Σ wᵢ F(cᵢ) − F(q)]`; the bracket is the bilinear
//!   interpolation error of `F`, at most `(a_x² + a_y²)·K/8` for box sides `a_x`, `a_y` when
//!   `K` bounds the Hessian's eigenvalues of `F` on the box. Those are `f_δ''(ρ)` and
//!   `f_δ'(ρ)/ρ`; for the profiles here `f''` is non-decreasing and `f'` vanishes where `f''`
//!   starts, so `f'(r) ≤ r·f''(r)` and both are at most `f''` at the box's largest distance
//!   ([`hessian_bound`]).
//!
//! Corner values within reach are attained, so they give the lower bound. The box with the
//! highest upper bound is split until that bound is within `eps` of the lower bound.
//!
//! A straight move `p(t) = a + t(b − a)` with tip heights on the chord `L(t)` is bounded the
//! same way over (box × t-interval): `S(q) − L(t)` is trilinear in `(q, t)` and the second
//! derivative of `F(q − p(t))` along `t` is at most `K·|b − a|²`, so the second-order bound adds
//! `K·|b − a|²·τ²/8` for an interval of length `τ`; the prism bound uses the distance between
//! the box and the sub-segment and the lowest chord value on the interval.

use super::cls::seg_box_dist;
use super::placement::HeightGrid;
use super::tool::ToolShape;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Boxes split per bound at most; beyond it the bound stays valid but may be looser than
/// `eps` (never reached in the tests and the skull job).
pub const MAX_SPLITS: usize = 50_000;

/// Bounds on the exact (slack-relaxed) drop-cutter height at a point: `lb ≤ CL ≤ ub`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    pub ub: f64,
    pub lb: f64,
}

/// Largest Hessian eigenvalue of `q ↦ f(|q|)` over `|q| ≤ r` (+∞ at or beyond the radius):
/// `f''(r)` of the corner arc, 0 on a flat bottom.
pub fn hessian_bound(tool: &ToolShape, r: f64) -> f64 {
    let big_r = tool.radius();
    let rc = tool.corner_radius();
    if rc <= 0.0 {
        return 0.0;
    }
    let u = r - (big_r - rc);
    if u < 0.0 {
        return 0.0;
    }
    if u >= rc {
        return f64::INFINITY;
    }
    let s2 = rc * rc - u * u;
    rc * rc / (s2 * s2.sqrt())
}

/// The slack-relaxed profile in node units of the grid.
#[derive(Clone, Copy)]
struct Prof {
    tool: ToolShape,
    slack: f64,
    /// `R + δ`, mm.
    reach: f64,
    g: f64,
}

impl Prof {
    fn new(tool: &ToolShape, slack: f64, g: f64) -> Prof {
        Prof {
            tool: *tool,
            slack,
            reach: tool.radius() + slack,
            g,
        }
    }

    /// `f_δ` at a distance given in node units; +∞ out of reach.
    #[inline]
    fn f(&self, d: f64) -> f64 {
        let rho = d * self.g;
        if rho > self.reach {
            return f64::INFINITY;
        }
        self.tool.profile((rho - self.slack).max(0.0))
    }

    /// `f_δ'` at a distance given in node units, per node unit; +∞ where the profile is
    /// vertical or out of reach.
    #[inline]
    fn slope(&self, d: f64) -> f64 {
        let rho = d * self.g;
        if rho >= self.reach {
            return f64::INFINITY;
        }
        self.g * self.tool.profile_slope((rho - self.slack).max(0.0))
    }

    /// `F` and its gradient at the node-unit offset `w` from the axis, if `F` is
    /// differentiable there.
    #[inline]
    fn with_gradient(&self, w: (f64, f64)) -> Option<(f64, (f64, f64))> {
        let d = norm(w.0, w.1);
        let f = self.f(d);
        let s = self.slope(d);
        if !(f.is_finite() && s.is_finite()) {
            return None;
        }
        let grad = if d > 0.0 {
            (s * w.0 / d, s * w.1 / d)
        } else {
            (0.0, 0.0)
        };
        Some((f, grad))
    }

    /// Hessian bound of `F` over distances up to `d` node units.
    #[inline]
    fn k(&self, d: f64) -> f64 {
        hessian_bound(&self.tool, d * self.g - self.slack)
    }
}

/// A sub-rectangle of one cell (node units) with its corner heights, in the order
/// (u0, v0), (u1, v0), (u0, v1), (u1, v1).
#[derive(Clone, Copy, Debug)]
struct Rect {
    u0: f64,
    v0: f64,
    u1: f64,
    v1: f64,
    h: [f64; 4],
}

impl Rect {
    fn cell(hg: &HeightGrid, ci: usize, cj: usize) -> Rect {
        Rect {
            u0: ci as f64,
            v0: cj as f64,
            u1: (ci + 1) as f64,
            v1: (cj + 1) as f64,
            h: [
                hg.at(ci, cj),
                hg.at(ci + 1, cj),
                hg.at(ci, cj + 1),
                hg.at(ci + 1, cj + 1),
            ],
        }
    }

    #[inline]
    fn corner(&self, i: usize) -> (f64, f64) {
        (
            if i & 1 == 0 { self.u0 } else { self.u1 },
            if i & 2 == 0 { self.v0 } else { self.v1 },
        )
    }

    /// The bilinear height at (u, v) inside the box.
    fn height(&self, u: f64, v: f64) -> f64 {
        let s = (u - self.u0) / (self.u1 - self.u0);
        let t = (v - self.v0) / (self.v1 - self.v0);
        let top = self.h[0] + s * (self.h[1] - self.h[0]);
        let bot = self.h[2] + s * (self.h[3] - self.h[2]);
        top + t * (bot - top)
    }

    /// Centre, height and gradient there (per node unit), and the largest magnitude of the
    /// twist term `H·(u − uc)(v − vc)` over the box: `S` on the box is exactly the tangent
    /// plane at the centre plus that term.
    fn centre_plane(&self) -> ((f64, f64), f64, (f64, f64), f64) {
        let h = self.h;
        let (du, dv) = (self.u1 - self.u0, self.v1 - self.v0);
        let c = (0.5 * (self.u0 + self.u1), 0.5 * (self.v0 + self.v1));
        let z = 0.25 * (h[0] + h[1] + h[2] + h[3]);
        let su = 0.5 * ((h[1] - h[0]) + (h[3] - h[2])) / du;
        let sv = 0.5 * ((h[2] - h[0]) + (h[3] - h[1])) / dv;
        let twist = 0.25 * (h[0] - h[1] - h[2] + h[3]).abs();
        (c, z, (su, sv), twist)
    }

    fn hmax(&self) -> f64 {
        self.h[0].max(self.h[1]).max(self.h[2]).max(self.h[3])
    }

    /// Halves along u or v; the bilinear surface is linear along an edge, so the new corner
    /// heights are edge midpoints.
    fn split(&self, along_u: bool) -> [Rect; 2] {
        let h = self.h;
        if along_u {
            let m = 0.5 * (self.u0 + self.u1);
            let (a, b) = (0.5 * (h[0] + h[1]), 0.5 * (h[2] + h[3]));
            [
                Rect {
                    u1: m,
                    h: [h[0], a, h[2], b],
                    ..*self
                },
                Rect {
                    u0: m,
                    h: [a, h[1], b, h[3]],
                    ..*self
                },
            ]
        } else {
            let m = 0.5 * (self.v0 + self.v1);
            let (a, b) = (0.5 * (h[0] + h[2]), 0.5 * (h[1] + h[3]));
            [
                Rect {
                    v1: m,
                    h: [h[0], h[1], a, b],
                    ..*self
                },
                Rect {
                    v0: m,
                    h: [a, b, h[2], h[3]],
                    ..*self
                },
            ]
        }
    }
}

/// A heap entry ordered by its upper bound.
struct Entry<T> {
    bound: f64,
    item: T,
}

impl<T> PartialEq for Entry<T> {
    fn eq(&self, o: &Self) -> bool {
        self.bound.total_cmp(&o.bound) == Ordering::Equal
    }
}
impl<T> Eq for Entry<T> {}
impl<T> PartialOrd for Entry<T> {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl<T> Ord for Entry<T> {
    fn cmp(&self, o: &Self) -> Ordering {
        self.bound.total_cmp(&o.bound)
    }
}

/// Euclidean norm; `f64::hypot` guards against overflow at several times the cost, and the
/// coordinates here are node offsets of a few hundred at most.
#[inline]
fn norm(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

/// Distance from `p` to the segment `a`–`b`.
fn point_seg(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let d = (b.0 - a.0, b.1 - a.1);
    let l2 = d.0 * d.0 + d.1 * d.1;
    let t = if l2 > 0.0 {
        (((p.0 - a.0) * d.0 + (p.1 - a.1) * d.1) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    norm(a.0 + t * d.0 - p.0, a.1 + t * d.1 - p.1)
}

/// Node-unit coordinates of machine XY.
#[inline]
fn to_uv(hg: &HeightGrid, p: (f64, f64)) -> (f64, f64) {
    ((p.0 - hg.x0) / hg.spacing, (hg.y0 - p.1) / hg.spacing)
}

/// Distance (node units) from `p` to the region beyond the open node rectangle.
#[inline]
fn outside_dist(hg: &HeightGrid, p: (f64, f64)) -> f64 {
    let (wm, hm) = ((hg.width - 1) as f64, (hg.height - 1) as f64);
    p.0.min(wm - p.0).min(p.1).min(hm - p.1).max(0.0)
}

/// Cells (ci, cj) within `reach` node units of the rectangle `lo..hi` (node units).
fn cells_near(
    hg: &HeightGrid,
    lo: (f64, f64),
    hi: (f64, f64),
    reach: f64,
) -> impl Iterator<Item = (usize, usize)> {
    let span = |a: f64, b: f64, n: usize| {
        if n < 2 {
            return (1, 0);
        }
        let first = (a - reach).floor().max(0.0) as usize;
        let last = ((b + reach).floor().max(0.0) as usize).min(n - 2);
        (first, last)
    };
    let (c0, c1) = span(lo.0, hi.0, hg.width);
    let (r0, r1) = span(lo.1, hi.1, hg.height);
    (r0..=r1).flat_map(move |cj| (c0..=c1).map(move |ci| (ci, cj)))
}

/// Runs the search: `eval` scores an item (updating the lower bound), `split` halves it.
/// Items whose bound is at most `floor(lb)` are dropped; the search stops when the best
/// remaining bound is at most `floor(lb)`, or the lower bound exceeds `stop_above`. Returns
/// (upper bound, lower bound).
fn search<T: Copy>(
    initial: Vec<T>,
    mut lb: f64,
    eval: impl Fn(&T, &mut f64) -> f64,
    split: impl Fn(&T) -> [T; 2],
    floor: impl Fn(f64) -> f64,
    stop_above: f64,
) -> (f64, f64) {
    let mut scored: Vec<Entry<T>> = initial
        .into_iter()
        .map(|item| Entry {
            bound: eval(&item, &mut lb),
            item,
        })
        .collect();
    let mut dropped = f64::NEG_INFINITY;
    scored.retain(|e| {
        let keep = e.bound > floor(lb);
        if !keep {
            dropped = dropped.max(e.bound);
        }
        keep
    });
    let mut heap = BinaryHeap::from(scored);
    let mut splits = 0;
    while let Some(top) = heap.peek() {
        if top.bound <= floor(lb) || splits >= MAX_SPLITS || lb > stop_above {
            break;
        }
        let top = heap.pop().expect("peeked");
        splits += 1;
        for child in split(&top.item) {
            let bound = eval(&child, &mut lb);
            if bound > floor(lb) {
                heap.push(Entry { bound, item: child });
            } else {
                dropped = dropped.max(bound);
            }
        }
    }
    let rest = heap.peek().map_or(f64::NEG_INFINITY, |e| e.bound);
    (rest.max(dropped).max(lb), lb)
}

/// Bounds on the exact drop-cutter height at machine XY `p`, relaxed by `slack` mm:
/// `lb ≤ CL ≤ ub` and `ub − lb ≤ eps` (unless [`MAX_SPLITS`] is reached).
/// The grid must have at least 2×2 nodes (as [`super::placement::validate_depthmap`] ensures).
pub fn cl_point(hg: &HeightGrid, tool: &ToolShape, p: (f64, f64), slack: f64, eps: f64) -> Bound {
    let pr = Prof::new(tool, slack, hg.spacing);
    let p = to_uv(hg, p);
    let reach = pr.reach / hg.spacing;
    let mut lb = f64::NEG_INFINITY;
    let f_out = pr.f(outside_dist(hg, p));
    if f_out.is_finite() {
        lb = hg.outside - f_out;
    }
    let initial: Vec<Rect> = cells_near(hg, p, p, reach)
        .map(|(ci, cj)| Rect::cell(hg, ci, cj))
        .collect();
    let eval = |b: &Rect, lb: &mut f64| point_rect(&pr, p, b, lb);
    let split = |b: &Rect| b.split(b.u1 - b.u0 >= b.v1 - b.v0);
    let (ub, lb) = search(initial, lb, eval, split, |lb| lb + eps, f64::INFINITY);
    Bound { ub, lb }
}

/// Upper bound of `S − F` over a box for the tool at `p`; corner values raise `lb`.
fn point_rect(pr: &Prof, p: (f64, f64), b: &Rect, lb: &mut f64) -> f64 {
    let dx = (b.u0 - p.0).max(p.0 - b.u1).max(0.0);
    let dy = (b.v0 - p.1).max(p.1 - b.v1).max(0.0);
    let f_near = pr.f(norm(dx, dy));
    if !f_near.is_finite() {
        return f64::NEG_INFINITY;
    }
    let mut prism = b.hmax() - f_near;
    // First order: `−F` is concave (the relaxed profile is convex and non-decreasing), so it
    // lies under its tangent plane at the box centre; with the exact plane-plus-twist form of
    // `S` the maximum of the sum over the box is in closed form. Unlike the prism bound its
    // error shrinks with the square of the box size wherever the gradients balance, which
    // is what keeps contacts on steep walls (near the rim of a ball) from needing boxes
    // of the tolerance over the slope.
    let (c, zc, (su, sv), twist) = b.centre_plane();
    if let Some((f, (fu, fv))) = pr.with_gradient((c.0 - p.0, c.1 - p.1)) {
        let val = zc - f;
        *lb = lb.max(val);
        let tangent =
            val + 0.5 * ((su - fu).abs() * (b.u1 - b.u0) + (sv - fv).abs() * (b.v1 - b.v0)) + twist;
        prism = prism.min(tangent);
    }
    // The box's point nearest the axis is where the tool is lowest: often the best contact.
    let near = (p.0.clamp(b.u0, b.u1), p.1.clamp(b.v0, b.v1));
    *lb = lb.max(b.height(near.0, near.1) - f_near);
    let mut best = f64::NEG_INFINITY;
    let mut far = 0.0f64;
    let mut all_in = true;
    for i in 0..4 {
        let (u, v) = b.corner(i);
        let d = norm(u - p.0, v - p.1);
        far = far.max(d);
        let f = pr.f(d);
        if f.is_finite() {
            let t = b.h[i] - f;
            best = best.max(t);
            *lb = lb.max(t);
        } else {
            all_in = false;
        }
    }
    if !all_in {
        return prism;
    }
    let (ax, ay) = (pr.g * (b.u1 - b.u0), pr.g * (b.v1 - b.v0));
    let second = best + pr.k(far) * (ax * ax + ay * ay) / 8.0;
    if second < prism {
        second
    } else {
        prism
    }
}

/// A (box or beyond-the-grid region) × t-interval item of the move search.
#[derive(Clone, Copy)]
enum Piece {
    Cell(Rect, f64, f64),
    Outside(f64, f64),
}

/// Upper bound on `max_{t∈[0,1]} CL(p(t)) − L(t)` along the move from machine XY `a` to `b`
/// with tip heights `za` → `zb` on the chord, the CL relaxed by `slack` mm. The result `e`
/// satisfies `E ≤ e ≤ max(E + eps, 0)` for the true maximum `E` (unless [`MAX_SPLITS`] is
/// reached): `e ≤ 0` proves the move clear of the target.
#[allow(clippy::too_many_arguments)]
pub fn chord_excess(
    hg: &HeightGrid,
    tool: &ToolShape,
    a: (f64, f64),
    b: (f64, f64),
    za: f64,
    zb: f64,
    slack: f64,
    eps: f64,
) -> f64 {
    chord_excess_until(hg, tool, a, b, (za, zb), slack, (eps, 0.0), f64::INFINITY)
}

/// [`chord_excess`] that may stop early (still with a valid, looser upper bound) as soon as
/// the excess is known to be above `stop_above`. `tol = (eps, rel)`: a positive excess is
/// resolved to within `max(eps, rel·E)`; a relative share keeps large excesses (moves that
/// are lifted by them anyway) from being resolved to the absolute tolerance.
#[allow(clippy::too_many_arguments)]
pub fn chord_excess_until(
    hg: &HeightGrid,
    tool: &ToolShape,
    a: (f64, f64),
    b: (f64, f64),
    z: (f64, f64),
    slack: f64,
    tol: (f64, f64),
    stop_above: f64,
) -> f64 {
    let (eps, rel) = tol;
    let pr = Prof::new(tool, slack, hg.spacing);
    let (a, b) = (to_uv(hg, a), to_uv(hg, b));
    let d = (b.0 - a.0, b.1 - a.1);
    let dn = norm(d.0, d.1);
    let len = pr.g * dn;
    let at = |t: f64| (a.0 + t * d.0, a.1 + t * d.1);
    let lz = |t: f64| z.0 + t * (z.1 - z.0);
    let reach = pr.reach / hg.spacing;
    let lo = (a.0.min(b.0), a.1.min(b.1));
    let hi = (a.0.max(b.0), a.1.max(b.1));
    let mut initial: Vec<Piece> = cells_near(hg, lo, hi, reach)
        .filter(|&(ci, cj)| {
            // Cell centre within reach plus half the cell's diagonal (a cheap superset; the
            // search drops cells that turn out to be out of reach).
            let c = (ci as f64 + 0.5, cj as f64 + 0.5);
            point_seg(c, a, b) <= reach + std::f64::consts::FRAC_1_SQRT_2
        })
        .map(|(ci, cj)| Piece::Cell(Rect::cell(hg, ci, cj), 0.0, 1.0))
        .collect();
    initial.push(Piece::Outside(0.0, 1.0));
    let floor = |lb: f64| (lb + eps.max(rel * lb)).max(0.0);
    // First order, as in `point_rect`, jointly in (q, t): `q − p(t)` is affine, so
    // `−F(q − p(t))` is concave in both and the chord is linear in t. Returns the value at
    // the centre of (box × interval), the bound's spread along u, v and t (each the size
    // times the gradient's magnitude along it), and the twist term.
    let first_order = |r: &Rect, t0: f64, t1: f64| -> Option<(f64, [f64; 3], f64)> {
        let (c, zc, (su, sv), twist) = r.centre_plane();
        let tm = 0.5 * (t0 + t1);
        let pm = at(tm);
        let (f, (fu, fv)) = pr.with_gradient((c.0 - pm.0, c.1 - pm.1))?;
        let gt = fu * d.0 + fv * d.1 - (z.1 - z.0);
        Some((
            zc - f - lz(tm),
            [
                (su - fu).abs() * (r.u1 - r.u0),
                (sv - fv).abs() * (r.v1 - r.v0),
                gt.abs() * (t1 - t0),
            ],
            twist,
        ))
    };
    let eval = |piece: &Piece, lb: &mut f64| match *piece {
        Piece::Outside(t0, t1) => {
            let (f0, f1) = (
                pr.f(outside_dist(hg, at(t0))),
                pr.f(outside_dist(hg, at(t1))),
            );
            for (f, t) in [(f0, t0), (f1, t1)] {
                if f.is_finite() {
                    *lb = lb.max(hg.outside - f - lz(t));
                }
            }
            // The distance to the outside is a concave function clipped at 0 along the move,
            // so its minimum on the interval is at an end.
            let f = f0.min(f1);
            if f.is_finite() {
                hg.outside - f - lz(t0).min(lz(t1))
            } else {
                f64::NEG_INFINITY
            }
        }
        Piece::Cell(r, t0, t1) => {
            let (p0, p1) = (at(t0), at(t1));
            let (l0, l1) = (lz(t0), lz(t1));
            let mut tangent = f64::INFINITY;
            if let Some((val, w, twist)) = first_order(&r, t0, t1) {
                *lb = lb.max(val);
                tangent = val + 0.5 * (w[0] + w[1] + w[2]) + twist;
                if tangent <= floor(*lb) {
                    return tangent;
                }
            }
            let mut best = f64::NEG_INFINITY;
            let mut far = 0.0f64;
            let mut all_in = true;
            for i in 0..4 {
                let (u, v) = r.corner(i);
                for (p, l) in [(p0, l0), (p1, l1)] {
                    let dd = norm(u - p.0, v - p.1);
                    far = far.max(dd);
                    let f = pr.f(dd);
                    if f.is_finite() {
                        let t = r.h[i] - f - l;
                        best = best.max(t);
                        *lb = lb.max(t);
                    } else {
                        all_in = false;
                    }
                }
            }
            let mut second = tangent;
            if all_in {
                let (ax, ay, at) = (pr.g * (r.u1 - r.u0), pr.g * (r.v1 - r.v0), len * (t1 - t0));
                second = second.min(best + pr.k(far) * (ax * ax + ay * ay + at * at) / 8.0);
                // Pruned anyway: the prism bound (a distance search) cannot change that.
                if second <= floor(*lb) {
                    return second;
                }
            }
            let f_near = pr.f(seg_box_dist(p0, p1, (r.u0, r.v0), (r.u1, r.v1)));
            if !f_near.is_finite() {
                return f64::NEG_INFINITY;
            }
            let prism = r.hmax() - f_near - l0.min(l1);
            if second < prism {
                second
            } else {
                prism
            }
        }
    };
    let split = |piece: &Piece| match *piece {
        Piece::Outside(t0, t1) => {
            let m = 0.5 * (t0 + t1);
            [Piece::Outside(t0, m), Piece::Outside(m, t1)]
        }
        Piece::Cell(r, t0, t1) => {
            let (ax, ay, at) = (r.u1 - r.u0, r.v1 - r.v0, (t1 - t0) * dn);
            // Where the first-order bound is what is left to tighten, halve the side that
            // contributes most to it: contacts beside steep walls are long and thin in
            // (q, t), and halving by size alone would tile them with tiny squares.
            let along = match first_order(&r, t0, t1) {
                Some((_, w, twist)) if w[0].max(w[1]).max(w[2]) > twist => {
                    if w[2] >= w[0].max(w[1]) {
                        2
                    } else {
                        (w[1] > w[0]) as usize
                    }
                }
                _ if at > ax.max(ay) => 2,
                _ => (ay > ax) as usize,
            };
            if along == 2 {
                let m = 0.5 * (t0 + t1);
                [Piece::Cell(r, t0, m), Piece::Cell(r, m, t1)]
            } else {
                let [x, y] = r.split(along == 0);
                [Piece::Cell(x, t0, t1), Piece::Cell(y, t0, t1)]
            }
        }
    };
    search(initial, f64::NEG_INFINITY, eval, split, floor, stop_above).0
}

#[cfg(test)]
mod tests {
    use super::super::cls::sampled_drop;
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Random relief with a wall, a spike and a hole (features narrower than the tools).
    fn surface(seed: u64, w: usize, h: usize) -> HeightGrid {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut z = vec![0.0; w * h];
        for r in 0..h {
            for c in 0..w {
                let wall = if c > w / 2 { 1.2 } else { 0.0 };
                z[r * w + c] = 0.4 * (c as f64 * 0.4).sin() * (r as f64 * 0.3).cos()
                    + wall
                    + 0.2 * rng.random_range(-1.0..1.0);
            }
        }
        z[(h / 2) * w + w / 4] += 2.0;
        z[(h / 3) * w + 2 * w / 3] -= 2.0;
        HeightGrid {
            width: w,
            height: h,
            spacing: 0.25,
            x0: 5.0,
            y0: 9.0,
            h: z,
            outside: -0.5,
        }
    }

    const TOOLS: [ToolShape; 4] = [
        ToolShape::Ball { d: 2.0 },
        ToolShape::Flat { d: 1.5 },
        ToolShape::Bull { d: 2.2, r: 0.4 },
        // Wider than every feature.
        ToolShape::Ball { d: 4.0 },
    ];

    /// An independent upper bound: uniform boxes of side g/n, each at its highest corner
    /// reached at its nearest point (the prism bound, no branch and bound).
    fn brute_upper(hg: &HeightGrid, tool: &ToolShape, p: (f64, f64), n: usize) -> f64 {
        let g = hg.spacing;
        let (pu, pv) = to_uv(hg, p);
        let pr = Prof::new(tool, 0.0, g);
        let reach = tool.radius() / g;
        let mut best = hg.outside - pr.f(outside_dist(hg, (pu, pv)));
        for (ci, cj) in cells_near(hg, (pu, pv), (pu, pv), reach) {
            let cell = Rect::cell(hg, ci, cj);
            for a in 0..n {
                for b in 0..n {
                    let (s0, s1) = (a as f64 / n as f64, (a + 1) as f64 / n as f64);
                    let (t0, t1) = (b as f64 / n as f64, (b + 1) as f64 / n as f64);
                    let at = |s: f64, t: f64| {
                        let top = cell.h[0] * (1.0 - s) + cell.h[1] * s;
                        let bot = cell.h[2] * (1.0 - s) + cell.h[3] * s;
                        top * (1.0 - t) + bot * t
                    };
                    let hmax = at(s0, t0).max(at(s1, t0)).max(at(s0, t1)).max(at(s1, t1));
                    let (u0, u1) = (ci as f64 + s0, ci as f64 + s1);
                    let (v0, v1) = (cj as f64 + t0, cj as f64 + t1);
                    let dx = (u0 - pu).max(pu - u1).max(0.0);
                    let dy = (v0 - pv).max(pv - v1).max(0.0);
                    best = best.max(hmax - pr.f(norm(dx, dy)));
                }
            }
        }
        best
    }

    #[test]
    fn hessian_bound_dominates_both_eigenvalues() {
        for tool in TOOLS {
            let big_r = tool.radius();
            let h = 1e-5;
            for k in 1..200 {
                let r = big_r * k as f64 / 201.0;
                let f2 =
                    (tool.profile(r + h) - 2.0 * tool.profile(r) + tool.profile(r - h)) / (h * h);
                let f1 = (tool.profile(r + h) - tool.profile(r - h)) / (2.0 * h) / r;
                let kk = hessian_bound(&tool, r);
                assert!(
                    kk >= f2 - 1e-3 && kk >= f1 - 1e-6,
                    "{tool} {r}: {kk} {f2} {f1}"
                );
                assert!(kk <= hessian_bound(&tool, r + 1e-3));
            }
            assert!(hessian_bound(&tool, big_r).is_infinite() || tool.corner_radius() == 0.0);
        }
    }

    #[test]
    fn point_bound_is_valid_and_tight() {
        let eps = 1e-3;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(41);
        for (seed, tool) in TOOLS.iter().enumerate() {
            let hg = surface(seed as u64, 22, 18);
            let (wm, hm) = ((hg.width - 1) as f64, (hg.height - 1) as f64);
            let mut worst = 0.0f64;
            for _ in 0..60 {
                // Some points beyond the border, where the outside competes.
                let (u, v) = (
                    rng.random_range(-2.0..wm + 2.0),
                    rng.random_range(-2.0..hm + 2.0),
                );
                let p = hg.node_xy(u, v);
                let b = cl_point(&hg, tool, p, 0.0, eps);
                assert!(b.lb <= b.ub && b.ub - b.lb <= eps + 1e-12, "{tool} {b:?}");
                let below = sampled_drop(&hg, tool, p.0, p.1, 12);
                assert!(
                    b.ub >= below - 1e-9,
                    "{tool} at ({u},{v}): {} < {below}",
                    b.ub
                );
                let above = brute_upper(&hg, tool, p, 12);
                assert!(
                    b.lb <= above + 1e-9,
                    "{tool} at ({u},{v}): lb {} > {above}",
                    b.lb
                );
                assert!(
                    b.ub <= above + eps + 1e-9,
                    "{tool}: ub {} vs brute {above}",
                    b.ub
                );
                worst = worst.max(b.ub - below);
            }
            // The brute-force pair brackets the truth within a first-order sampling allowance
            // (step g/12 ≈ 0.02 mm times the slopes); the bound lies inside the bracket.
            assert!(worst < 0.25, "{tool}: ub − samples up to {worst}");
        }
    }

    #[test]
    fn slack_covers_nearby_positions() {
        let hg = surface(7, 20, 20);
        let tool = ToolShape::Bull { d: 2.0, r: 0.5 };
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let slack = 0.03;
        for _ in 0..40 {
            let (u, v) = (rng.random_range(2.0..17.0), rng.random_range(2.0..17.0));
            let p = hg.node_xy(u, v);
            let b = cl_point(&hg, &tool, p, slack, 1e-3);
            for k in 0..8 {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                let q = (p.0 + slack * a.cos(), p.1 + slack * a.sin());
                assert!(b.ub >= sampled_drop(&hg, &tool, q.0, q.1, 10) - 1e-9);
            }
        }
    }

    #[test]
    fn flat_ground_is_exact() {
        let mut hg = surface(1, 12, 12);
        hg.h.iter_mut().for_each(|z| *z = 0.7);
        hg.outside = 0.7;
        for tool in TOOLS {
            let b = cl_point(&hg, &tool, hg.node_xy(5.3, 6.1), 0.0, 1e-4);
            assert!(
                (b.ub - 0.7).abs() < 1e-9 && (b.lb - 0.7).abs() < 1e-9,
                "{b:?}"
            );
        }
    }

    #[test]
    fn chord_excess_bounds_every_point_of_the_move() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(17);
        for (seed, tool) in TOOLS.iter().enumerate() {
            let hg = surface(20 + seed as u64, 20, 16);
            for _ in 0..25 {
                let (u, v) = (rng.random_range(-1.0..20.0), rng.random_range(-1.0..16.0));
                let ang = rng.random_range(0.0..std::f64::consts::TAU);
                let len = rng.random_range(0.0..2.0);
                let (a, b) = (
                    hg.node_xy(u, v),
                    hg.node_xy(u + len * ang.cos(), v + len * ang.sin()),
                );
                let za = cl_point(&hg, tool, a, 0.0, 1e-3).ub + rng.random_range(-0.1..0.1);
                let zb = cl_point(&hg, tool, b, 0.0, 1e-3).ub + rng.random_range(-0.1..0.1);
                let e = chord_excess(&hg, tool, a, b, za, zb, 0.0, 1e-3);
                let mut dense = f64::NEG_INFINITY;
                for k in 0..=16 {
                    let t = k as f64 / 16.0;
                    let p = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                    let low = sampled_drop(&hg, tool, p.0, p.1, 8) - (za + t * (zb - za));
                    assert!(e >= low - 1e-9, "{tool}: excess {e} < {low} at t {t}");
                    dense = dense.max(cl_point(&hg, tool, p, 0.0, 1e-4).ub - (za + t * (zb - za)));
                }
                // Tight where it matters: a positive excess is seen by the point bounds too
                // (up to the chord's eps and the t sampling of 1/16 of the move).
                // The CL changes at most by the target's steepest slope (≈ 12 here) per mm.
                let t_allow = 12.0 * 0.5 * len * hg.spacing / 16.0;
                if e > 0.0 {
                    assert!(dense >= e - 1e-3 - t_allow, "{tool}: {e} vs {dense}");
                }
            }
        }
    }
}
