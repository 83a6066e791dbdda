//! Empty-space skipping that cannot miss a crossing: conservative per-cell upper bounds of the
//! interpolant, gathered into a hierarchy of bricks (4³, 16³, 64³ cells).
//!
//! In a cell the interpolant is `f = Σ W·c` over the cell's support (4³ coefficients for the
//! cubics, 2³ for tri-linear) with tensor weights `W = wx·wy·wz` that sum to 1. Writing each
//! coefficient as `c = mid + δ` with `mid = (max+min)/2` and `|δ| ≤ h = (max−min)/2`:
//!
//! `f = mid·ΣW + ΣW·δ`, so `|f − mid| ≤ h·Σ|W| = h·(Σ|wx|)(Σ|wy|)(Σ|wz|) ≤ h·A³`
//!
//! where `A` bounds the one-dimensional absolute weight sum over the cell (see
//! [`Kernel::abs_sum`](super::kernel::Kernel)). For non-negative kernels (B-spline,
//! tri-linear) `A = 1` and this is the convex hull: `f ≤ max`. A cell whose bound
//! `mid + A³·h` is below the iso-value holds no point at or above it, so skipping it can never
//! skip a first crossing. A brick is skipped when all its cells are.

use rayon::prelude::*;

use super::field::Field;

/// Cells per z-chunk of the parallel flag computation (a chunk reads `16 + 3` coefficient
/// planes, so larger chunks waste less; smaller ones balance the threads better).
const CHUNK: usize = 16;

/// The upper bound of the interpolant over a cell whose support coefficients lie in
/// `[mn, mx]`, for a kernel whose absolute weight sum is at most `abs_sum`.
#[inline]
pub fn upper_bound(mn: f64, mx: f64, abs_sum: f64) -> f64 {
    let mid = 0.5 * (mx + mn);
    let half = 0.5 * (mx - mn);
    if abs_sum == 1.0 {
        mx
    } else {
        mid + abs_sum * abs_sum * abs_sum * half
    }
}

/// The lower bound matching [`upper_bound`].
#[inline]
pub fn lower_bound(mn: f64, mx: f64, abs_sum: f64) -> f64 {
    let mid = 0.5 * (mx + mn);
    let half = 0.5 * (mx - mn);
    if abs_sum == 1.0 {
        mn
    } else {
        mid - abs_sum * abs_sum * abs_sum * half
    }
}

/// Edge length, in cells, of the nodes of each level: cells, then bricks of 4³, 16³ and 64³
/// cells. Fine bricks keep the cell walk short near surfaces; coarse ones cross empty space
/// in few steps.
pub const LEVEL_SIZE: [usize; 4] = [1, 4, 16, 64];
/// `LEVEL_SIZE[l] = 1 << LEVEL_SHIFT[l]`.
pub const LEVEL_SHIFT: [u32; 4] = [0, 2, 4, 6];

/// One level of the hierarchy: a node is flagged when any cell inside it is.
pub struct Level {
    pub n: [usize; 3],
    flags: Vec<u8>,
}

impl Level {
    #[inline]
    pub fn get(&self, i: [usize; 3]) -> bool {
        self.flag(self.index(i))
    }

    /// The linear index of node `i` (x fastest).
    #[inline]
    pub fn index(&self, i: [usize; 3]) -> usize {
        i[0] + self.n[0] * (i[1] + self.n[1] * i[2])
    }

    /// The flag at a linear index.
    #[inline]
    pub fn flag(&self, index: usize) -> bool {
        self.flags[index] != 0
    }

    /// The level above, `ratio` times coarser.
    fn coarsen(&self, ratio: usize) -> Level {
        let n = self.n.map(|v| v.div_ceil(ratio));
        let mut flags = vec![0u8; n.iter().product()];
        for z in 0..self.n[2] {
            for y in 0..self.n[1] {
                let row = &self.flags[self.n[0] * (y + self.n[1] * z)..][..self.n[0]];
                let out = &mut flags[n[0] * (y / ratio + n[1] * (z / ratio))..][..n[0]];
                for (o, chunk) in out.iter_mut().zip(row.chunks(ratio)) {
                    *o |= chunk.iter().fold(0, |a, &f| a | f);
                }
            }
        }
        Level { n, flags }
    }
}

/// Which cells, and bricks of each level, may hold a point with value ≥ iso.
pub struct Skip {
    pub levels: [Level; 4],
}

impl Skip {
    pub fn new(field: &Field, iso: f64) -> Skip {
        let ncell = field.ncell();
        let plane = ncell[0] * ncell[1];
        // Each chunk's flags go straight into place: no second copy of the cell level.
        let mut flags = vec![0u8; plane * ncell[2]];
        flags
            .par_chunks_mut(plane * CHUNK)
            .enumerate()
            .for_each(|(chunk, out)| {
                let cz0 = chunk * CHUNK;
                let cz1 = (cz0 + CHUNK).min(ncell[2]);
                out.copy_from_slice(&if field.kernel.abs_sum == 1.0 {
                    row_mask_nonnegative(field, iso, cz0, cz1)
                } else {
                    row_bounds(field, iso, cz0, cz1)
                });
            });
        let cells = Level { n: ncell, flags };
        let l1 = cells.coarsen(LEVEL_SIZE[1]);
        let l2 = l1.coarsen(LEVEL_SIZE[2] / LEVEL_SIZE[1]);
        let l3 = l2.coarsen(LEVEL_SIZE[3] / LEVEL_SIZE[2]);
        Skip {
            levels: [cells, l1, l2, l3],
        }
    }

    #[inline]
    pub fn cell(&self, c: [usize; 3]) -> bool {
        self.levels[0].get(c)
    }

    /// Fraction of cells that must be searched (for statistics).
    pub fn candidate_fraction(&self) -> f64 {
        let c = &self.levels[0].flags;
        c.iter().filter(|&&v| v != 0).count() as f64 / c.len().max(1) as f64
    }
}

/// Element-wise OR of `v` into `acc`.
#[inline]
fn fold_or(acc: &mut [u8], v: &[u8]) {
    for (a, &x) in acc.iter_mut().zip(v) {
        *a |= x;
    }
}

/// The cell flags of z-chunk `cz0..cz1` for non-negative kernels, where the bound is the hull
/// maximum: a cell is flagged iff some coefficient of its support is ≥ iso. Computed as a
/// separable OR-dilation of the mask `coefficient ≥ iso` (exact: both sides compared as f64).
fn row_mask_nonnegative(field: &Field, iso: f64, cz0: usize, cz1: usize) -> Vec<u8> {
    let ncell = field.ncell();
    let pd = field.pdims();
    let coef = field.coefficients();
    let (lo, hi) = field.kernel.taps;
    let w = hi - lo + 1;
    let (ncx, ncy) = (ncell[0], ncell[1]);
    let pz0 = cz0 + lo;
    let pz1 = cz1 - 1 + hi;
    // iso as an f32 threshold with the same outcome as the f64 comparison.
    let iso32 = iso as f32;
    let thr = if (iso32 as f64) < iso {
        next_up(iso32)
    } else {
        iso32
    };
    let mut rowmask = vec![0u8; pd[0]];
    let mut tx = vec![0u8; ncx * pd[1]];
    let mut planes = Vec::with_capacity(pz1 - pz0 + 1);
    for pz in pz0..=pz1 {
        for pj in 0..pd[1] {
            let row = &coef[pd[0] * (pj + pd[1] * pz)..][..pd[0]];
            for (m, &v) in rowmask.iter_mut().zip(row) {
                *m = (v >= thr) as u8;
            }
            let t = &mut tx[pj * ncx..][..ncx];
            t.copy_from_slice(&rowmask[lo..lo + ncx]);
            for dx in 1..w {
                fold_or(t, &rowmask[lo + dx..lo + dx + ncx]);
            }
        }
        let mut plane = vec![0u8; ncx * ncy];
        for cy in 0..ncy {
            let o = &mut plane[cy * ncx..][..ncx];
            o.copy_from_slice(&tx[(cy + lo) * ncx..][..ncx]);
            for dj in 1..w {
                fold_or(o, &tx[(cy + lo + dj) * ncx..][..ncx]);
            }
        }
        planes.push(plane);
    }
    let plane = ncx * ncy;
    let mut cells = vec![0u8; plane * (cz1 - cz0)];
    for cz in cz0..cz1 {
        let out = &mut cells[plane * (cz - cz0)..][..plane];
        let first = cz + lo - pz0;
        out.copy_from_slice(&planes[first]);
        for dz in 1..w {
            fold_or(out, &planes[first + dz]);
        }
    }
    cells
}

/// The smallest f32 above `x` (finite `x`).
fn next_up(x: f32) -> f32 {
    if x == 0.0 {
        f32::from_bits(1)
    } else if x > 0.0 {
        f32::from_bits(x.to_bits() + 1)
    } else {
        f32::from_bits(x.to_bits() - 1)
    }
}

/// Element-wise running minimum and maximum: `mn = min(mn, v)`, `mx = max(mx, v)` (written
/// with comparisons so that they vectorise; the data has no NaN).
#[inline]
fn fold_minmax(mn: &mut [f32], mx: &mut [f32], v: &[f32]) {
    for ((a, b), &x) in mn.iter_mut().zip(mx.iter_mut()).zip(v) {
        *a = if x < *a { x } else { *a };
        *b = if x > *b { x } else { *b };
    }
}

/// The cell flags of z-chunk `cz0..cz1` from the min/max of each support, widened by the
/// kernel's absolute weight sum (any kernel).
fn row_bounds(field: &Field, iso: f64, cz0: usize, cz1: usize) -> Vec<u8> {
    let ncell = field.ncell();
    let pd = field.pdims();
    let coef = field.coefficients();
    let (lo, hi) = field.kernel.taps;
    let w = hi - lo + 1;
    let a = field.kernel.abs_sum;
    let (ncx, ncy) = (ncell[0], ncell[1]);
    // Padded z planes read by these cells: cz + lo ..= cz + hi.
    let pz0 = cz0 + lo;
    let pz1 = cz1 - 1 + hi;
    let mut planes = Vec::with_capacity(pz1 - pz0 + 1);
    let mut tmin = vec![0.0f32; ncx * pd[1]];
    let mut tmax = vec![0.0f32; ncx * pd[1]];
    for pz in pz0..=pz1 {
        // Window along x, for every padded row.
        for pj in 0..pd[1] {
            let row = &coef[pd[0] * (pj + pd[1] * pz)..][..pd[0]];
            let (mn, mx) = (&mut tmin[pj * ncx..][..ncx], &mut tmax[pj * ncx..][..ncx]);
            mn.copy_from_slice(&row[lo..lo + ncx]);
            mx.copy_from_slice(&row[lo..lo + ncx]);
            for dx in 1..w {
                fold_minmax(mn, mx, &row[lo + dx..lo + dx + ncx]);
            }
        }
        // Window along y.
        let mut pmin = vec![0.0f32; ncx * ncy];
        let mut pmax = vec![0.0f32; ncx * ncy];
        for cy in 0..ncy {
            let (mn, mx) = (&mut pmin[cy * ncx..][..ncx], &mut pmax[cy * ncx..][..ncx]);
            mn.copy_from_slice(&tmin[(cy + lo) * ncx..][..ncx]);
            mx.copy_from_slice(&tmax[(cy + lo) * ncx..][..ncx]);
            for dj in 1..w {
                let r = (cy + lo + dj) * ncx;
                for ((a, b), (&x, &y)) in mn
                    .iter_mut()
                    .zip(mx.iter_mut())
                    .zip(tmin[r..r + ncx].iter().zip(&tmax[r..r + ncx]))
                {
                    *a = if x < *a { x } else { *a };
                    *b = if y > *b { y } else { *b };
                }
            }
        }
        planes.push((pmin, pmax));
    }
    let plane = ncx * ncy;
    let mut cells = vec![0u8; plane * (cz1 - cz0)];
    let mut mn = vec![0.0f32; plane];
    let mut mx = vec![0.0f32; plane];
    for cz in cz0..cz1 {
        let first = cz + lo - pz0;
        mn.copy_from_slice(&planes[first].0);
        mx.copy_from_slice(&planes[first].1);
        for dz in 1..w {
            let (pmin, pmax) = &planes[first + dz];
            for ((a, b), (&x, &y)) in mn.iter_mut().zip(mx.iter_mut()).zip(pmin.iter().zip(pmax)) {
                *a = if x < *a { x } else { *a };
                *b = if y > *b { y } else { *b };
            }
        }
        let out = &mut cells[plane * (cz - cz0)..][..plane];
        for ((o, &l), &h) in out.iter_mut().zip(&mn).zip(&mx) {
            *o = (upper_bound(l as f64, h as f64, a) >= iso) as u8;
        }
    }
    cells
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::kernel::Kernel;
    use crate::render::Interpolant;
    use crate::volume::Volume;
    use glam::DVec3;
    use rand::{Rng, SeedableRng};

    /// The bound holds against dense sampling of the interpolant, for every kernel, on
    /// random data where negative lobes overshoot.
    #[test]
    fn bounds_hold_under_dense_sampling() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let dims = [6, 6, 6];
        let data: Vec<f32> = (0..216)
            .map(|_| {
                if rng.random::<f64>() < 0.5 {
                    -1000.0
                } else {
                    1000.0
                }
            })
            .collect();
        let v = Volume::new(dims, [1.0; 3], [0.0; 3], data).unwrap();
        for ip in [
            Interpolant::BSpline,
            Interpolant::BSplinePrefiltered,
            Interpolant::CatmullRom,
            Interpolant::Mitchell,
            Interpolant::Trilinear,
            Interpolant::Bc { b: 0.0, c: 1.0 },
        ] {
            let f = Field::new(&v, Kernel::new(ip));
            let (lo, hi) = f.kernel.taps;
            let pd = f.pdims();
            let mut worst_over: f64 = 0.0;
            for cell in [[0, 0, 0], [2, 2, 2], [4, 1, 3], [1, 4, 2]] {
                let base = f.base(cell);
                let (mut mn, mut mx) = (f64::INFINITY, f64::NEG_INFINITY);
                for k in lo..=hi {
                    for j in lo..=hi {
                        for i in lo..=hi {
                            let c = f.coefficients()[base + i + pd[0] * (j + pd[1] * k)] as f64;
                            mn = mn.min(c);
                            mx = mx.max(c);
                        }
                    }
                }
                let (ub, lb) = (
                    upper_bound(mn, mx, f.kernel.abs_sum),
                    lower_bound(mn, mx, f.kernel.abs_sum),
                );
                let n = 24;
                for k in 0..=n {
                    for j in 0..=n {
                        for i in 0..=n {
                            let p = DVec3::new(
                                cell[0] as f64 + i as f64 / n as f64,
                                cell[1] as f64 + j as f64 / n as f64,
                                cell[2] as f64 + k as f64 / n as f64,
                            );
                            let val = f.value(p);
                            assert!(
                                val <= ub + 1e-6 && val >= lb - 1e-6,
                                "{ip} {cell:?}: {val} not in [{lb}, {ub}]"
                            );
                            worst_over = worst_over.max(val - mx);
                        }
                    }
                }
            }
            if matches!(ip, Interpolant::CatmullRom) {
                // The widening is needed: Catmull-Rom overshoots the coefficient hull here.
                assert!(worst_over > 0.0, "{ip}: expected an overshoot");
            }
        }
    }

    /// The exact u8 mask path for non-negative kernels flags the same cells as the general
    /// min/max path, including for an iso-value that is not an f32.
    #[test]
    fn mask_path_equals_bound_path() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let dims = [21, 9, 19];
        let n: usize = dims.iter().product();
        let data: Vec<f32> = (0..n)
            .map(|i| {
                let (x, y, z) = ((i % 21) as f32, ((i / 21) % 9) as f32, (i / 189) as f32);
                100.0 * (0.3 * x).sin() * (0.4 * y + 0.2 * z).cos() + rng.random_range(-5.0..5.0f32)
            })
            .collect();
        let v = Volume::new(dims, [1.0; 3], [0.0; 3], data).unwrap();
        for ip in [
            Interpolant::BSpline,
            Interpolant::BSplinePrefiltered,
            Interpolant::Trilinear,
        ] {
            let f = Field::new(&v, Kernel::new(ip));
            for iso in [50.0, 0.1 + 1e-12, -3.0] {
                for (z0, z1) in [(0, 8), (8, 16), (16, 18)] {
                    let a = row_mask_nonnegative(&f, iso, z0, z1);
                    let b = row_bounds(&f, iso, z0, z1);
                    assert_eq!(a, b, "{ip} iso {iso}");
                    if iso == 50.0 {
                        assert!(
                            a.contains(&0) && a.contains(&1),
                            "{ip}: both kinds of cells"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn flags_cover_every_cell_at_or_above_iso() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let dims = [19, 10, 12];
        let n: usize = dims.iter().product();
        let data: Vec<f32> = (0..n)
            .map(|i| {
                let (x, y, z) = ((i % 19) as f32, ((i / 19) % 10) as f32, (i / 190) as f32);
                100.0 * (0.3 * x).sin() * (0.4 * y + 0.2 * z).cos() + rng.random_range(-5.0..5.0f32)
            })
            .collect();
        let v = Volume::new(dims, [1.0; 3], [0.0; 3], data).unwrap();
        let f = Field::new(&v, Kernel::new(Interpolant::Mitchell));
        let iso = 60.0;
        let s = Skip::new(&f, iso);
        let mut skipped = 0;
        for cz in 0..11 {
            for cy in 0..9 {
                for cx in 0..18 {
                    let c = [cx, cy, cz];
                    if s.cell(c) {
                        for (level, size) in s.levels.iter().zip(LEVEL_SIZE).skip(1) {
                            let b = c.map(|v| v / size);
                            assert!(level.get(b), "level of {size}³ misses cell {c:?}");
                        }
                        continue;
                    }
                    skipped += 1;
                    for q in 0..27 {
                        let p = DVec3::new(
                            cx as f64 + (q % 3) as f64 * 0.5,
                            cy as f64 + ((q / 3) % 3) as f64 * 0.5,
                            cz as f64 + (q / 9) as f64 * 0.5,
                        );
                        assert!(f.value(p) < iso, "skipped cell {c:?} reaches iso");
                    }
                }
            }
        }
        assert!(skipped > 0, "the test must exercise skipped cells");
    }
}
