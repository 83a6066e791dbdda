//! The continuous field: a precomputed coefficient volume and its tensor-product evaluation.
//!
//! Coordinates are voxel coordinates (voxel centres at whole numbers). Cell `c` along an axis
//! spans `[c, c+1]` and reads taps `c-1 ..= c+2`. The coefficient volume is padded by one
//! voxel below and two above with copies of the edge coefficients, which is exactly "taps
//! beyond the volume edge clamp to the nearest voxel", so no evaluation needs a bounds check.

use glam::DVec3;
use rayon::prelude::*;

use super::kernel::{prefilter_row, Kernel};
use crate::volume::Volume;

pub struct Field {
    pub kernel: Kernel,
    /// The weights along a whole cell crossed forward (`t = s`) and backward (`t = 1 − s`),
    /// as [`Kernel::weights_along`] gives them, and the same as Bernstein control values:
    /// most cells of an axis ray are crossed whole, so these are computed once per field.
    whole: [WholeCell; 2],
    dims: [usize; 3],
    /// Padded dimensions: `dims + 3`.
    pdims: [usize; 3],
    /// Cells per axis: `max(n - 1, 1)` (an axis with one voxel keeps one degenerate cell).
    ncell: [usize; 3],
    coef: Vec<f32>,
}

impl Field {
    /// Builds the coefficient volume (prefiltered for `bspline-prefiltered`).
    /// Run inside the render's thread pool; the result does not depend on the thread count.
    pub fn new(volume: &Volume, kernel: Kernel) -> Field {
        let dims = volume.dims();
        let pdims = [dims[0] + 3, dims[1] + 3, dims[2] + 3];
        let ncell = dims.map(|n| n.saturating_sub(1).max(1));
        let coef = build_coefficients(volume.data(), dims, kernel.prefilter);
        Field {
            kernel,
            whole: [
                WholeCell::new(&kernel, 0.0, 1.0),
                WholeCell::new(&kernel, 1.0, -1.0),
            ],
            dims,
            pdims,
            ncell,
            coef,
        }
    }

    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    pub fn ncell(&self) -> [usize; 3] {
        self.ncell
    }
    pub fn pdims(&self) -> [usize; 3] {
        self.pdims
    }
    /// The padded coefficients, x fastest; padded index `p` holds voxel `p - 1` (clamped).
    pub fn coefficients(&self) -> &[f32] {
        &self.coef
    }

    /// The cell holding `p` and the local coordinates in it (in [0, 1] inside the box).
    #[inline]
    pub fn locate(&self, p: DVec3) -> ([usize; 3], DVec3) {
        let mut cell = [0usize; 3];
        let mut t = [0.0f64; 3];
        for a in 0..3 {
            let f = p[a].floor();
            let c = if f <= 0.0 {
                0
            } else {
                (f as usize).min(self.ncell[a] - 1)
            };
            cell[a] = c;
            t[a] = p[a] - c as f64;
        }
        (cell, DVec3::from_array(t))
    }

    /// Padded index of tap 0 (voxel `c - 1`) of cell `c`.
    #[inline]
    pub fn base(&self, cell: [usize; 3]) -> usize {
        // Padding is one voxel below, so voxel c-1 sits at padded index c.
        cell[0] + self.pdims[0] * (cell[1] + self.pdims[1] * cell[2])
    }

    /// The interpolated value at `p` (voxel coordinates).
    // The tap index addresses the weights and the coefficient rows together.
    #[allow(clippy::needless_range_loop)]
    pub fn value(&self, p: DVec3) -> f64 {
        let (cell, t) = self.locate(p);
        let k = &self.kernel;
        let (wx, wy, wz) = (k.weights(t.x), k.weights(t.y), k.weights(t.z));
        let (lo, hi) = k.taps;
        let base = self.base(cell);
        let mut sum = 0.0;
        for kz in lo..=hi {
            let mut sy = 0.0;
            for jy in lo..=hi {
                let row = &self.coef[base + self.pdims[0] * (jy + self.pdims[1] * kz)..][..4];
                let mut sx = 0.0;
                for ix in lo..=hi {
                    sx += wx[ix] * row[ix] as f64;
                }
                sy += wy[jy] * sx;
            }
            sum += wz[kz] * sy;
        }
        sum
    }

    /// Value and gradient at `p`; the gradient is per voxel (divide by spacing for mm).
    #[allow(clippy::needless_range_loop)]
    pub fn value_grad(&self, p: DVec3) -> (f64, DVec3) {
        let (cell, t) = self.locate(p);
        let k = &self.kernel;
        let (wx, wy, wz) = (k.weights(t.x), k.weights(t.y), k.weights(t.z));
        let (dx, dy, dz) = (k.dweights(t.x), k.dweights(t.y), k.dweights(t.z));
        let (lo, hi) = k.taps;
        let base = self.base(cell);
        let (mut v, mut gx, mut gy, mut gz) = (0.0, 0.0, 0.0, 0.0);
        for kz in lo..=hi {
            let (mut v_y, mut gx_y, mut gy_y) = (0.0, 0.0, 0.0);
            for jy in lo..=hi {
                let row = &self.coef[base + self.pdims[0] * (jy + self.pdims[1] * kz)..][..4];
                let (mut sx, mut dsx) = (0.0, 0.0);
                for ix in lo..=hi {
                    let c = row[ix] as f64;
                    sx += wx[ix] * c;
                    dsx += dx[ix] * c;
                }
                v_y += wy[jy] * sx;
                gx_y += wy[jy] * dsx;
                gy_y += dy[jy] * sx;
            }
            v += wz[kz] * v_y;
            gx += wz[kz] * gx_y;
            gy += wz[kz] * gy_y;
            gz += dz[kz] * v_y;
        }
        (v, DVec3::new(gx, gy, gz))
    }

    /// The field along the segment `cell + a + s·b`, `s ∈ [0, 1]`, as the monomial
    /// coefficients of a degree-9 polynomial in `s` (degree 3 per axis).
    #[inline]
    #[allow(clippy::needless_range_loop)]
    pub fn line_poly(&self, cell: [usize; 3], a: DVec3, b: DVec3) -> [f64; 10] {
        // Rays along an axis (the usual views) give a cubic: contract the two fixed axes
        // with constant weights first, which is several times cheaper.
        let moving = [b.x != 0.0, b.y != 0.0, b.z != 0.0];
        match moving {
            [true, false, false] => return self.axis_poly(cell, a, b, 0),
            [false, true, false] => return self.axis_poly(cell, a, b, 1),
            [false, false, true] => return self.axis_poly(cell, a, b, 2),
            _ => {}
        }
        let k = &self.kernel;
        let wx = k.weights_along(a.x, b.x);
        let wy = k.weights_along(a.y, b.y);
        let wz = k.weights_along(a.z, b.z);
        let (lo, hi) = k.taps;
        let base = self.base(cell);
        let mut out = [0.0f64; 10];
        for kz in lo..=hi {
            let mut h = [0.0f64; 7];
            for jy in lo..=hi {
                let row = &self.coef[base + self.pdims[0] * (jy + self.pdims[1] * kz)..][..4];
                let mut g = [0.0f64; 4];
                for ix in lo..=hi {
                    let c = row[ix] as f64;
                    for q in 0..4 {
                        g[q] += c * wx[ix][q];
                    }
                }
                let y = &wy[jy];
                for (p, gp) in g.iter().enumerate() {
                    for q in 0..4 {
                        h[p + q] += gp * y[q];
                    }
                }
            }
            let z = &wz[kz];
            for (p, hp) in h.iter().enumerate() {
                for q in 0..4 {
                    out[p + q] += hp * z[q];
                }
            }
        }
        out
    }

    /// An upper bound of the field over the segment `cell + a + s·b`, `s ∈ [0, 1]`, for
    /// monotone non-negative kernels ([`Kernel::monotone`]). With `m` the smallest of the
    /// cell's coefficients, `f − m = Σ W·(c − m) ≤ Σ Ŵ·(c − m)` where `Ŵ` is the product of
    /// each axis weight's maximum over the segment's range of `t`, found at the range's start
    /// for `w0, w1` and at its end for `w2, w3`. Much tighter than the cell's hull when the
    /// material sits only in the outer taps, and several times cheaper than the polynomial.
    #[allow(clippy::needless_range_loop)]
    #[inline]
    pub fn segment_upper_bound(&self, cell: [usize; 3], a: DVec3, b: DVec3) -> f64 {
        let k = &self.kernel;
        let w = |i: usize, t: f64| {
            let r = &k.m[i];
            let t = t.clamp(0.0, 1.0);
            ((r[3] * t + r[2]) * t + r[1]) * t + r[0]
        };
        let mut wmax = [[0.0f64; 4]; 3];
        let mut total = 1.0;
        for ax in 0..3 {
            let (t0, t1) = (a[ax], a[ax] + b[ax]);
            let (lo, hi) = if t0 <= t1 { (t0, t1) } else { (t1, t0) };
            wmax[ax] = [w(0, lo), w(1, lo), w(2, hi), w(3, hi)];
            total *= wmax[ax].iter().sum::<f64>();
        }
        let (lo, hi) = k.taps;
        let base = self.base(cell);
        // One pass: m = min c and S = Σ Ŵ·c; then Σ Ŵ·(c − m) = S − m·ΣŴ.
        let mut m = f64::INFINITY;
        let mut sum = 0.0;
        for kz in lo..=hi {
            let mut sy = 0.0;
            for jy in lo..=hi {
                let row = &self.coef[base + self.pdims[0] * (jy + self.pdims[1] * kz)..][..4];
                let mut sx = 0.0;
                for ix in lo..=hi {
                    let c = row[ix] as f64;
                    m = if c < m { c } else { m };
                    sx += wmax[0][ix] * c;
                }
                sy += wmax[1][jy] * sx;
            }
            sum += wmax[2][kz] * sy;
        }
        m + (sum - m * total)
    }

    /// The reduction over the two fixed axes of a ray moving along axis `m` only, starting in
    /// `cell` at local coordinates `a` (only its fixed components matter): see
    /// [`Field::column_poly`].
    pub fn column(&self, cell: [usize; 3], a: DVec3, m: usize) -> Column {
        let k = &self.kernel;
        let mut c0 = cell;
        c0[m] = 0;
        let stride = [1, self.pdims[0], self.pdims[0] * self.pdims[1]][m];
        Column {
            m,
            w: [k.weights(a.x), k.weights(a.y), k.weights(a.z)],
            base0: self.base(c0),
            stride,
            slots: [(usize::MAX, 0.0); 4],
        }
    }

    /// The coefficient plane `p` (padded index along the column's axis) reduced with the
    /// fixed-axis weights, summed in exactly the order of [`Field::axis_poly`].
    #[allow(clippy::needless_range_loop)]
    fn column_plane(&self, col: &Column, p: usize) -> f64 {
        let (lo, hi) = self.kernel.taps;
        let (w, pd) = (&col.w, self.pdims);
        let base = col.base0 + p * col.stride;
        let mut v = 0.0;
        match col.m {
            0 => {
                for kz in lo..=hi {
                    for jy in lo..=hi {
                        let wyz = w[1][jy] * w[2][kz];
                        v += wyz * self.coef[base + pd[0] * (jy + pd[1] * kz)] as f64;
                    }
                }
            }
            1 => {
                for kz in lo..=hi {
                    let row = &self.coef[base + pd[0] * pd[1] * kz..][..4];
                    let mut sx = 0.0;
                    for ix in lo..=hi {
                        sx += w[0][ix] * row[ix] as f64;
                    }
                    v += w[2][kz] * sx;
                }
            }
            _ => {
                for jy in lo..=hi {
                    let row = &self.coef[base + pd[0] * jy..][..4];
                    let mut sx = 0.0;
                    for ix in lo..=hi {
                        sx += w[0][ix] * row[ix] as f64;
                    }
                    v += w[1][jy] * sx;
                }
            }
        }
        v
    }

    /// `Field::axis_poly` of the cell at index `cm` along the column, for the segment
    /// `t = am + s·bm` along its axis: bit-identical, but each reduced plane is computed once
    /// per ray and reused by the next cells (a cell shares 3 of its 4 planes with the next).
    #[allow(clippy::needless_range_loop)]
    pub fn column_poly(&self, col: &mut Column, cm: usize, am: f64, bm: f64) -> [f64; 10] {
        let k = &self.kernel;
        let (lo, hi) = k.taps;
        let mut v = [0.0f64; 4];
        for t in lo..=hi {
            v[t] = self.cached_plane(col, cm + t);
        }
        let wm = k.weights_along(am, bm);
        let mut out = [0.0f64; 10];
        for t in lo..=hi {
            for q in 0..4 {
                out[q] += v[t] * wm[t][q];
            }
        }
        out
    }

    /// [`Field::column_poly`] for the whole cell `cm`, crossed forward (`t = s`) or backward
    /// (`t = 1 − s`) along the column's axis: `None` when the Bernstein control values of
    /// `field − iso` on the cell are all below zero (no point of the cell's segment reaches
    /// iso), else the monomial coefficients of `field − iso`. The hull test is four products
    /// per tap, with no conversion to the Bernstein basis.
    #[allow(clippy::needless_range_loop)]
    pub fn column_whole(
        &self,
        col: &mut Column,
        cm: usize,
        forward: bool,
        iso: f64,
    ) -> Option<[f64; 10]> {
        let (lo, hi) = self.kernel.taps;
        let mut v = [0.0f64; 4];
        for t in lo..=hi {
            v[t] = self.cached_plane(col, cm + t);
        }
        let w = &self.whole[usize::from(!forward)];
        let mut bern = [-iso; 4];
        for t in lo..=hi {
            for q in 0..4 {
                bern[q] += v[t] * w.bernstein[t][q];
            }
        }
        if bern.iter().all(|&b| b < 0.0) {
            return None;
        }
        let mut out = [0.0f64; 10];
        for t in lo..=hi {
            for q in 0..4 {
                out[q] += v[t] * w.monomial[t][q];
            }
        }
        out[0] -= iso;
        Some(out)
    }

    /// The reduced plane `p` of the column, from its cache when a neighbouring cell of the
    /// same ray computed it.
    #[inline]
    fn cached_plane(&self, col: &mut Column, p: usize) -> f64 {
        let slot = col.slots[p & 3];
        if slot.0 == p {
            slot.1
        } else {
            let val = self.column_plane(col, p);
            col.slots[p & 3] = (p, val);
            val
        }
    }

    /// [`Field::line_poly`] for a segment moving along axis `m` only: a cubic.
    #[allow(clippy::needless_range_loop)]
    fn axis_poly(&self, cell: [usize; 3], a: DVec3, b: DVec3, m: usize) -> [f64; 10] {
        let k = &self.kernel;
        let w = [k.weights(a.x), k.weights(a.y), k.weights(a.z)];
        let (lo, hi) = k.taps;
        let base = self.base(cell);
        // v[t]: the field's coefficients reduced over the two fixed axes, tap t along m.
        let mut v = [0.0f64; 4];
        for kz in lo..=hi {
            for jy in lo..=hi {
                let row = &self.coef[base + self.pdims[0] * (jy + self.pdims[1] * kz)..][..4];
                match m {
                    0 => {
                        let wyz = w[1][jy] * w[2][kz];
                        for ix in lo..=hi {
                            v[ix] += wyz * row[ix] as f64;
                        }
                    }
                    _ => {
                        let mut sx = 0.0;
                        for ix in lo..=hi {
                            sx += w[0][ix] * row[ix] as f64;
                        }
                        if m == 1 {
                            v[jy] += w[2][kz] * sx;
                        } else {
                            v[kz] += w[1][jy] * sx;
                        }
                    }
                }
            }
        }
        let wm = k.weights_along(a[m], b[m]);
        let mut out = [0.0f64; 10];
        for t in lo..=hi {
            for q in 0..4 {
                out[q] += v[t] * wm[t][q];
            }
        }
        out
    }
}

/// A ray's column of coefficients along one axis (see [`Field::column`]), with the last
/// few reduced planes cached by padded index.
pub struct Column {
    m: usize,
    w: [[f64; 4]; 3],
    base0: usize,
    stride: usize,
    slots: [(usize, f64); 4],
}

/// The weights of a whole cell crossed as `t = a + b·s` (`(a, b)` = `(0, 1)` or `(1, −1)`),
/// in the monomial and the Bernstein basis of `s`.
#[derive(Debug, Clone, Copy)]
struct WholeCell {
    monomial: [[f64; 4]; 4],
    bernstein: [[f64; 4]; 4],
}

impl WholeCell {
    fn new(kernel: &Kernel, a: f64, b: f64) -> WholeCell {
        let monomial = kernel.weights_along(a, b);
        // Cubic monomial to Bernstein on [0, 1]: b_k = Σ_{j≤k} C(k,j)/C(3,j)·a_j.
        let conv = [
            [1.0, 0.0, 0.0, 0.0],
            [1.0, 1.0 / 3.0, 0.0, 0.0],
            [1.0, 2.0 / 3.0, 1.0 / 3.0, 0.0],
            [1.0, 1.0, 1.0, 1.0],
        ];
        let mut bernstein = [[0.0; 4]; 4];
        for (bt, mt) in bernstein.iter_mut().zip(&monomial) {
            for (k, row) in conv.iter().enumerate() {
                bt[k] = row.iter().zip(mt).map(|(c, m)| c * m).sum();
            }
        }
        WholeCell {
            monomial,
            bernstein,
        }
    }
}

/// `4/3·here − (below + above)/6`, the quasi-interpolation prefilter, over whole rows.
#[inline]
fn stencil(out: &mut [f32], below: &[f32], here: &[f32], above: &[f32]) {
    for (((o, &b), &h), &a) in out.iter_mut().zip(below).zip(here).zip(above) {
        *o = (4.0 / 3.0) * h - (b + a) * (1.0 / 6.0);
    }
}

/// Builds the padded coefficient volume in place: each sample plane goes (prefiltered along
/// x and y when asked) into its padded plane with the x and y edges replicated, then the
/// z prefilter runs in place over whole padded planes (it is linear, so filtering the
/// replicated borders equals replicating the filtered values), then the z padding planes are
/// copied. One allocation of the final size; no intermediate volume.
fn build_coefficients(src: &[f32], dims: [usize; 3], prefilter: bool) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let plane = nx * ny;
    let (px, py) = (nx + 3, ny + 3);
    let pplane = px * py;
    let mut coef = vec![0.0f32; pplane * (nz + 3)];
    coef[pplane..pplane * (nz + 1)]
        .par_chunks_mut(pplane)
        .zip(src.par_chunks(plane))
        .for_each_init(
            || vec![0.0f32; plane],
            |xs, (out, s)| {
                let rows: &[f32] = if prefilter {
                    for (o, line) in xs.chunks_mut(nx).zip(s.chunks(nx)) {
                        prefilter_row(o, line);
                    }
                    xs
                } else {
                    s
                };
                let row = |j: usize| &rows[j * nx..(j + 1) * nx];
                for j in 0..ny {
                    let o = &mut out[(j + 1) * px..][..px];
                    if prefilter {
                        let (b, a) = (j.saturating_sub(1), (j + 1).min(ny - 1));
                        stencil(&mut o[1..nx + 1], row(b), row(j), row(a));
                    } else {
                        o[1..nx + 1].copy_from_slice(row(j));
                    }
                    o[0] = o[1];
                    o[nx + 1] = o[nx];
                    o[nx + 2] = o[nx];
                }
                out.copy_within(px..2 * px, 0);
                out.copy_within(ny * px..(ny + 1) * px, (ny + 1) * px);
                out.copy_within(ny * px..(ny + 1) * px, (ny + 2) * px);
            },
        );
    if prefilter && nz > 1 {
        // In place along z, in chunks of planes; each chunk first saves the original planes
        // just outside it, which its neighbours are about to overwrite.
        let per = nz.div_ceil(16).max(1);
        let interior = &mut coef[pplane..pplane * (nz + 1)];
        let edges: Vec<(Vec<f32>, Vec<f32>)> = (0..nz)
            .step_by(per)
            .map(|k0| {
                let k1 = (k0 + per).min(nz);
                let below = k0.saturating_sub(1);
                let above = k1.min(nz - 1);
                (
                    interior[below * pplane..][..pplane].to_vec(),
                    interior[above * pplane..][..pplane].to_vec(),
                )
            })
            .collect();
        interior
            .par_chunks_mut(per * pplane)
            .zip(edges)
            .for_each(|(chunk, (mut prev, after))| {
                let n = chunk.len() / pplane;
                let mut cur = vec![0.0f32; pplane];
                for i in 0..n {
                    cur.copy_from_slice(&chunk[i * pplane..][..pplane]);
                    let (head, tail) = chunk.split_at_mut((i + 1) * pplane);
                    let next: &[f32] = if i + 1 < n { &tail[..pplane] } else { &after };
                    stencil(&mut head[i * pplane..], &prev, &cur, next);
                    std::mem::swap(&mut prev, &mut cur);
                }
            });
    }
    coef.copy_within(pplane..2 * pplane, 0);
    coef.copy_within(nz * pplane..(nz + 1) * pplane, (nz + 1) * pplane);
    coef.copy_within(nz * pplane..(nz + 1) * pplane, (nz + 2) * pplane);
    coef
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::Interpolant;

    fn vol(dims: [usize; 3], f: impl Fn(f64, f64, f64) -> f64) -> Volume {
        let mut d = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    d.push(f(i as f64, j as f64, k as f64) as f32);
                }
            }
        }
        Volume::new(dims, [1.0; 3], [0.0; 3], d).unwrap()
    }

    #[test]
    fn prefiltered_bspline_reproduces_cubics() {
        let p = |x: f64, y: f64, z: f64| {
            0.02 * x * x * x - 0.1 * x * y + 0.03 * y * y * z + 0.01 * z * z * z - 0.2 * z + 1.0
        };
        let v = vol([12, 12, 12], p);
        let f = Field::new(&v, Kernel::new(Interpolant::BSplinePrefiltered));
        // Away from the clamped edges (two voxels: prefilter reach plus kernel reach).
        for q in [[3.3, 4.7, 5.1], [6.0, 6.0, 6.0], [7.9, 3.2, 4.45]] {
            let pt = DVec3::from_array(q);
            let got = f.value(pt);
            let want = p(q[0], q[1], q[2]);
            assert!((got - want).abs() < 1e-4, "{q:?}: {got} vs {want}");
        }
        // The plain B-spline (no prefilter) does not: it smooths the cubic.
        let g = Field::new(&v, Kernel::new(Interpolant::BSpline));
        let pt = DVec3::new(6.0, 6.0, 6.0);
        assert!((g.value(pt) - p(6.0, 6.0, 6.0)).abs() > 1e-3);
    }

    /// The (plain and prefiltered) B-spline stays within the min/max of the 64 coefficients
    /// of each cell: its weights are non-negative and sum to one.
    #[test]
    fn bspline_convex_hull() {
        let v = vol([7, 7, 7], |x, y, z| {
            ((x * 3.1 + y * 1.7 + z * 2.3).sin() * 1000.0).round()
        });
        for ip in [Interpolant::BSplinePrefiltered, Interpolant::BSpline] {
            let f = Field::new(&v, Kernel::new(ip));
            let pd = f.pdims();
            for cell in [[0, 0, 0], [2, 3, 1], [5, 5, 5]] {
                let base = f.base(cell);
                let (mut mn, mut mx) = (f64::INFINITY, f64::NEG_INFINITY);
                for q in 0..64 {
                    let c = f.coefficients()
                        [base + q % 4 + pd[0] * ((q / 4) % 4 + pd[1] * (q / 16))]
                        as f64;
                    mn = mn.min(c);
                    mx = mx.max(c);
                }
                for q in 0..1000 {
                    let t =
                        DVec3::new((q % 10) as f64, ((q / 10) % 10) as f64, (q / 100) as f64) / 9.0;
                    let val =
                        f.value(DVec3::new(cell[0] as f64, cell[1] as f64, cell[2] as f64) + t);
                    assert!(val >= mn - 1e-9 && val <= mx + 1e-9, "{ip} {cell:?}");
                }
            }
        }
    }

    /// The in-place, chunked construction equals a plain separable prefilter with clamped
    /// edges followed by edge replication, for odd sizes and degenerate axes.
    #[test]
    fn coefficients_match_a_plain_prefilter() {
        for dims in [[5, 4, 37], [3, 1, 2], [1, 1, 1], [2, 6, 1], [4, 3, 17]] {
            let v = vol(dims, |x, y, z| {
                ((x * 1.7 + y * 2.9 + z * 0.7).sin() * 500.0).round()
            });
            let f = Field::new(&v, Kernel::new(Interpolant::BSplinePrefiltered));
            let g = |c: [isize; 3]| {
                let cl = |a: usize| c[a].clamp(0, dims[a] as isize - 1) as usize;
                v.get(cl(0), cl(1), cl(2)) as f64
            };
            // (4/3 δ0 − 1/6 δ±1) along each axis, written out as the 27-point product.
            let w = [-1.0 / 6.0, 4.0 / 3.0, -1.0 / 6.0];
            let pd = f.pdims();
            for pk in 0..pd[2] {
                for pj in 0..pd[1] {
                    for pi in 0..pd[0] {
                        let at = [pi, pj, pk].map(|p| p as isize - 1);
                        let c = [0, 1, 2].map(|a| at[a].clamp(0, dims[a] as isize - 1));
                        let mut want = 0.0;
                        for q in 0..27 {
                            let o = [q % 3, (q / 3) % 3, q / 9];
                            let p = [0, 1, 2].map(|a| c[a] + o[a] as isize - 1);
                            want += w[o[0]] * w[o[1]] * w[o[2]] * g(p);
                        }
                        let got = f.coefficients()[pi + pd[0] * (pj + pd[1] * pk)] as f64;
                        assert!(
                            (got - want).abs() < 1e-3,
                            "{dims:?} at {:?}: {got} vs {want}",
                            [pi, pj, pk]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn catmull_rom_and_trilinear_interpolate_voxels() {
        let v = vol([5, 4, 3], |x, y, z| {
            (x * 7.0 + y * y * 3.0 - z * 11.0).sin() * 100.0
        });
        for ip in [Interpolant::CatmullRom, Interpolant::Trilinear] {
            let f = Field::new(&v, Kernel::new(ip));
            for k in 0..3 {
                for j in 0..4 {
                    for i in 0..5 {
                        let got = f.value(DVec3::new(i as f64, j as f64, k as f64));
                        assert!((got - v.get(i, j, k) as f64).abs() < 1e-3, "{ip}");
                    }
                }
            }
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let v = vol([9, 8, 7], |x, y, z| {
            (0.7 * x).sin() * 50.0 + (0.5 * y * z).cos() * 30.0
        });
        for ip in [
            Interpolant::BSpline,
            Interpolant::BSplinePrefiltered,
            Interpolant::CatmullRom,
            Interpolant::Mitchell,
            Interpolant::Bc { b: 0.5, c: 0.1 },
            Interpolant::Trilinear,
        ] {
            let f = Field::new(&v, Kernel::new(ip));
            for q in [[2.3, 3.6, 4.2], [5.5, 1.25, 2.8], [1.1, 6.3, 3.7]] {
                let p = DVec3::from_array(q);
                let (val, g) = f.value_grad(p);
                assert!((val - f.value(p)).abs() < 1e-9);
                let h = 1e-5;
                for a in 0..3 {
                    let mut e = DVec3::ZERO;
                    e[a] = h;
                    let fd = (f.value(p + e) - f.value(p - e)) / (2.0 * h);
                    assert!(
                        (fd - g[a]).abs() < 1e-4 * (1.0 + g[a].abs()),
                        "{ip} axis {a}"
                    );
                }
            }
        }
    }

    #[test]
    fn line_polynomial_equals_point_evaluation() {
        let v = vol([8, 8, 8], |x, y, z| {
            (x * 1.3 + y * 0.4).sin() * 80.0 - z * z
        });
        for ip in [
            Interpolant::BSpline,
            Interpolant::BSplinePrefiltered,
            Interpolant::Mitchell,
            Interpolant::Trilinear,
        ] {
            let f = Field::new(&v, Kernel::new(ip));
            let cell = [3, 2, 4];
            let a = DVec3::new(0.1, 0.95, 0.4);
            for b in [
                DVec3::new(0.7, -0.9, 0.55),
                DVec3::new(0.8, 0.0, 0.0),
                DVec3::new(0.0, -0.9, 0.0),
                DVec3::new(0.0, 0.0, 0.6),
                DVec3::new(0.0, -0.3, -0.4),
            ] {
                let poly = f.line_poly(cell, a, b);
                for s in [0.0, 0.3, 0.77, 1.0] {
                    let direct = f.value(DVec3::new(3.0, 2.0, 4.0) + a + b * s);
                    let horner = poly.iter().rev().fold(0.0, |acc, c| acc * s + c);
                    assert!((horner - direct).abs() < 1e-9, "{ip} {b} at {s}");
                }
            }
        }
    }

    /// The segment bound holds against dense sampling along random segments, and prunes.
    #[test]
    fn segment_bound_holds() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(17);
        let v = vol([9, 9, 9], |x, y, z| {
            if x + 0.5 * y - 0.3 * z > 5.0 {
                1000.0
            } else {
                -1000.0
            }
        });
        for ip in [
            Interpolant::BSpline,
            Interpolant::BSplinePrefiltered,
            Interpolant::Trilinear,
        ] {
            let f = Field::new(&v, Kernel::new(ip));
            let mut tighter = 0;
            for _ in 0..500 {
                let cell = [
                    rng.random_range(0..8),
                    rng.random_range(0..8),
                    rng.random_range(0..8),
                ];
                let a = DVec3::new(rng.random(), rng.random(), rng.random());
                let e = DVec3::new(rng.random(), rng.random(), rng.random());
                let b = e - a;
                let ub = f.segment_upper_bound(cell, a, b);
                let c = DVec3::new(cell[0] as f64, cell[1] as f64, cell[2] as f64);
                let mut best = f64::NEG_INFINITY;
                for i in 0..=200 {
                    best = best.max(f.value(c + a + b * (i as f64 / 200.0)));
                }
                assert!(best <= ub + 1e-6, "{ip} {cell:?}: {best} > {ub}");
                if ub < 0.0 && best < 0.0 {
                    tighter += 1;
                }
            }
            assert!(tighter > 0);
        }
    }

    /// The cached column reduction gives the same bits as the per-cell axis polynomial, for
    /// every axis, in either direction, across consecutive cells.
    #[test]
    fn column_poly_is_axis_poly() {
        let v = vol([9, 8, 7], |x, y, z| {
            (0.7 * x).sin() * 300.0 + (0.5 * y).cos() * 200.0 - 40.0 * z + x * y
        });
        for ip in [
            Interpolant::BSpline,
            Interpolant::BSplinePrefiltered,
            Interpolant::Trilinear,
            Interpolant::Mitchell,
        ] {
            let f = Field::new(&v, Kernel::new(ip));
            let a = DVec3::new(0.3, 0.85, 0.1);
            for m in 0..3 {
                let start = [2usize, 3, 1];
                let mut col = f.column(start, a, m);
                let n = f.ncell()[m];
                let order: Vec<usize> = (0..n).chain((0..n).rev()).collect();
                for cm in order {
                    let mut cell = start;
                    cell[m] = cm;
                    let mut am = a;
                    am[m] = 0.25;
                    let mut b = DVec3::ZERO;
                    b[m] = 0.6;
                    let want = f.axis_poly(cell, am, b, m);
                    let got = f.column_poly(&mut col, cm, 0.25, 0.6);
                    assert_eq!(want, got, "{ip} axis {m} cell {cm}");
                }
            }
        }
    }

    #[test]
    fn edge_taps_clamp() {
        let v = vol([3, 1, 1], |x, _, _| x * 10.0);
        let f = Field::new(&v, Kernel::new(Interpolant::CatmullRom));
        // Outside taps repeat the edge voxels, so the end values are the samples.
        assert!((f.value(DVec3::new(0.0, 0.0, 0.0)) - 0.0).abs() < 1e-9);
        assert!((f.value(DVec3::new(2.0, 0.0, 0.0)) - 20.0).abs() < 1e-9);
        // A one-voxel volume is a constant.
        let one = Volume::filled([1, 1, 1], [1.0; 3], [0.0; 3], 5.0).unwrap();
        let f = Field::new(&one, Kernel::new(Interpolant::BSpline));
        assert!((f.value(DVec3::ZERO) - 5.0).abs() < 1e-6);
    }
}
