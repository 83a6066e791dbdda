//! The cutter-location (CL) surface: the lowest tool-tip height at which the tool touches the
//! target surface (drop-cutter), as a grey-scale dilation by the reflected tool.
//!
//! Conservative construction (never below the exact drop-cutter height):
//! - The bilinear surface over a cell never exceeds the cell's highest corner, so each cell is
//!   replaced by a flat-topped square prism at that height (`Cells`). The excess this costs is
//!   at most the corner spread of the cells under the tool (≤ local slope · √2 · pixel).
//! - A prism is reached at the smallest distance between the tool axis and the square, so a
//!   cell at offset (i, j) costs the tool profile `f` at that distance. Measuring the distance
//!   from a rectangle `[x−ax, x+ax] × [y−ay, y+ay]` of node units around the node, less a slack
//!   `δ` mm, makes the value a bound for every tool position in that rectangle grown by `δ`:
//!   that is how straight moves between samples (`ax`/`ay` = 1 along the raster direction) and
//!   coordinate rounding (`δ`) stay gouge-free.
//!
//! Speed: the dilation is decomposed into cell rows. For each distinct row distance `k` the
//! structuring function along X is convex (`kernel.rs`). Bands of output rows run in
//! parallel, each computing the cell-row dilations it needs and folding them straight into its
//! rows (no full-grid intermediate). The row kernel is a register-blocked direct scan, O(R) per
//! row sample and so O(pixels · R²) at worst, with branch-and-bound pruning: row gaps go in
//! increasing order and a block of outputs skips every window segment whose best possible term
//! cannot beat what its output rows already hold. Where the surface is smooth at the tool's
//! scale the far, steep rows of the tool are skipped almost everywhere, so the work tends to
//! O(pixels · R · contact rows). Pruning never changes a value (the bound is ≥ every skipped
//! term). [`Kernel::Scan32`] runs the scan on f32 offsets (twice the SIMD lanes on the baseline
//! x86-64 target), rounded so the result is never below the f64 one and at most `2·lift32`
//! above it (`narrow.rs`); very wide windows use the f64 deque (O(log R) per sample). Max is
//! exact, so results do not depend on the thread count.

mod kernel;
mod narrow;

use super::placement::HeightGrid;
use super::tool::ToolShape;
use kernel::{dilate_fold, dilate_row, fold, Lane, RowSe, Scratch, SEG};
use rayon::prelude::*;

/// Cells between nodes, each at its highest corner, padded on every side by `pad` cells at
/// the grid's `outside` height.
#[derive(Debug, Clone)]
pub struct Cells {
    pub pad: usize,
    /// Padded size: `width − 1 + 2·pad` by `height − 1 + 2·pad`.
    pub w: usize,
    pub h: usize,
    pub m: Vec<f64>,
    pub spacing: f64,
    pub outside: f64,
    /// Largest corner spread of an inner cell: the bound on the cell-max excess.
    pub max_spread: f64,
}

impl Cells {
    pub fn new(hg: &HeightGrid, pad: usize) -> Cells {
        let (w, h) = (hg.width - 1 + 2 * pad, hg.height - 1 + 2 * pad);
        let mut m = vec![hg.outside; w * h];
        // Rows in parallel; the spread is a max, so the split cannot change it.
        let max_spread = m
            .par_chunks_mut(w)
            .enumerate()
            .filter(|(j, _)| (pad..pad + hg.height - 1).contains(j))
            .map(|(j, row)| {
                let cj = j - pad;
                let mut spread = 0.0f64;
                for ci in 0..hg.width - 1 {
                    let c = [
                        hg.at(ci, cj),
                        hg.at(ci + 1, cj),
                        hg.at(ci, cj + 1),
                        hg.at(ci + 1, cj + 1),
                    ];
                    let hi = c.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let lo = c.iter().copied().fold(f64::INFINITY, f64::min);
                    spread = spread.max(hi - lo);
                    row[ci + pad] = hi;
                }
                spread
            })
            .reduce(|| 0.0, f64::max);
        Cells {
            pad,
            w,
            h,
            m,
            spacing: hg.spacing,
            outside: hg.outside,
            max_spread,
        }
    }

    /// Height of cell (ci, cj) in unpadded cell indices (cell (0,0) spans nodes 0..1).
    #[inline]
    pub fn get(&self, ci: isize, cj: isize) -> f64 {
        let (i, j) = (ci + self.pad as isize, cj + self.pad as isize);
        if i < 0 || j < 0 || i >= self.w as isize || j >= self.h as isize {
            self.outside
        } else {
            self.m[j as usize * self.w + i as usize]
        }
    }
}

/// The region each CL value covers: node ± (`ax`, `ay`) node units, grown by `slack` mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cover {
    pub ax: usize,
    pub ay: usize,
    pub slack: f64,
}

/// CL heights at the nodes of a height grid (same layout).
#[derive(Debug, Clone)]
pub struct ClGrid {
    pub width: usize,
    pub height: usize,
    pub z: Vec<f64>,
    pub cover: Cover,
}

impl ClGrid {
    #[inline]
    pub fn at(&self, c: usize, r: usize) -> f64 {
        self.z[r * self.width + c]
    }
}

/// Distance in cells between a span `[n − a, n + a]` of node units and cell `n + o`
/// (which spans `[n + o, n + o + 1]`).
#[inline]
fn gap(o: isize, a: isize) -> isize {
    (o - a).max(-a - 1 - o).max(0)
}

/// Distance in cells between a span `[n + a.0, n + a.1]` of node units and cell `n + o`.
#[inline]
pub fn gap_span(o: isize, a: (isize, isize)) -> isize {
    (o - a.1).max(a.0 - 1 - o).max(0)
}

/// Padding (cells) needed so every cell the tool can reach exists.
pub fn pad_for(tool: &ToolShape, spacing: f64, cover: Cover) -> usize {
    ((tool.radius() + cover.slack) / spacing).ceil() as usize + cover.ax.max(cover.ay) + 2
}

/// The penalty of a cell at gaps (gx, gy) cells, or `None` if out of reach.
#[inline]
fn penalty(tool: &ToolShape, spacing: f64, slack: f64, gx: isize, gy: isize) -> Option<f64> {
    let d = spacing * ((gx * gx + gy * gy) as f64).sqrt();
    let p = tool.profile((d - slack).max(0.0));
    p.is_finite().then_some(p)
}

/// The CL grid for `tool` over `hg`, each value covering `cover`.
pub fn cl_grid(hg: &HeightGrid, tool: &ToolShape, cover: Cover) -> ClGrid {
    let pad = pad_for(tool, hg.spacing, cover);
    let cells = Cells::new(hg, pad);
    cl_grid_from_cells(hg, &cells, tool, cover)
}

/// The 1-D row kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// [`Kernel::Scan32`] when the widest row window has [`SCAN32_FROM`] up to [`SCAN32_UNTIL`]
    /// cells, else f64 with the deque on rows at least [`DEQUE_FROM`] wide and the scan on the
    /// others (exact: narrow windows cost less than the f32 conversion).
    Auto,
    /// Monotone deque with bisection in f64: O(log w) per sample. Exact.
    Deque,
    /// Pruned direct scan in f64 over the window: O(w) per sample at worst. Exact.
    Scan,
    /// The pruned scan on f32 offsets (twice the SIMD lanes), rounded conservatively and
    /// lifted: never below the f64 result, at most `2 · lift32` above it.
    Scan32,
}

/// Window width from which the f64 deque beats the f64 scan (measured unpruned: the deque
/// costs ~40 ns per sample, the scan ~0.25 ns per window term).
pub const DEQUE_FROM: usize = 160;

/// Window widths for which [`Kernel::Auto`] uses the f32 scan (measured on 1024² grids: a
/// 16-cell window is faster in f64, which skips the conversions; a 61-cell one takes 0.13 s
/// in f32 against 0.22 s in f64; the f32 scan costs ~0.1 ns per term unpruned).
pub const SCAN32_FROM: usize = 32;
pub const SCAN32_UNTIL: usize = 512;

pub fn cl_grid_from_cells(
    hg: &HeightGrid,
    cells: &Cells,
    tool: &ToolShape,
    cover: Cover,
) -> ClGrid {
    cl_grid_with(hg, cells, tool, cover, Kernel::Auto)
}

/// The 1-D structuring function for each row gap k (0..=kmax), over cell offsets o = ci − x.
fn row_penalties(tool: &ToolShape, g: f64, cover: Cover) -> Vec<Option<(Vec<f64>, isize)>> {
    let ax = cover.ax as isize;
    let kmax = ((tool.radius() + cover.slack) / g).ceil() as isize + 1;
    (0..=kmax)
        .map(|k| {
            let mut se = Vec::new();
            let mut o_lo = None;
            let reach = kmax + ax + 2;
            for o in -reach..=reach {
                if let Some(p) = penalty(tool, g, cover.slack, gap(o, ax), k) {
                    o_lo.get_or_insert(o);
                    se.push(p);
                } else if o_lo.is_some() {
                    break;
                }
            }
            o_lo.map(|o| (se, o))
        })
        .collect()
}

fn max_penalty(ses: &[Option<(Vec<f64>, isize)>]) -> f64 {
    ses.iter()
        .flatten()
        .flat_map(|(se, _)| se.iter().copied())
        .fold(0.0, f64::max)
}

/// The margin `M` of [`Kernel::Scan32`] for these cells and this tool (mm; see
/// `cls/narrow.rs`): its values are never below the f64 ones and at most `2·M` above. `None`
/// if a height is not finite (then `Scan32` falls back to the exact f64 scan).
pub fn lift32(cells: &Cells, tool: &ToolShape, cover: Cover) -> Option<f64> {
    let s_max = max_penalty(&row_penalties(tool, cells.spacing, cover));
    narrow::Narrow::new(cells).map(|n| n.margin(s_max))
}

fn takes_f32(ses: &[Option<(Vec<f64>, isize)>], kernel: Kernel) -> bool {
    let widest = ses.iter().flatten().map(|(se, _)| se.len()).max();
    match kernel {
        Kernel::Scan32 => true,
        Kernel::Auto => (SCAN32_FROM..SCAN32_UNTIL).contains(&widest.unwrap_or(0)),
        Kernel::Deque | Kernel::Scan => false,
    }
}

/// Whether `kernel` runs in f32 for this tool and spacing (then, with finite heights, the
/// values carry the [`lift32`] margin), or in exact f64.
pub fn uses_f32(tool: &ToolShape, spacing: f64, cover: Cover, kernel: Kernel) -> bool {
    takes_f32(&row_penalties(tool, spacing, cover), kernel)
}

pub fn cl_grid_with(
    hg: &HeightGrid,
    cells: &Cells,
    tool: &ToolShape,
    cover: Cover,
    kernel: Kernel,
) -> ClGrid {
    let ses = row_penalties(tool, hg.spacing, cover);
    let narrow = takes_f32(&ses, kernel);
    let z = match narrow.then(|| narrow::Narrow::new(cells)).flatten() {
        Some(n) => {
            let lift0 = n.lift0(max_penalty(&ses));
            let ses32: Vec<Option<RowSe<f32>>> = ses
                .iter()
                .map(|e| {
                    e.as_ref().map(|(se, o)| {
                        RowSe::new(se.iter().map(|&p| narrow::down32(p)).collect(), *o)
                    })
                })
                .collect();
            let v = dilate_bands::<f32, 32>(hg, &n.m, cells, &ses32, cover, &|_| false);
            v.par_iter().map(|&v| n.widen(v, lift0)).collect()
        }
        None => {
            let ses64: Vec<Option<RowSe<f64>>> = ses
                .into_iter()
                .map(|e| e.map(|(se, o)| RowSe::new(se, o)))
                .collect();
            let deque = |w: usize| match kernel {
                Kernel::Deque => true,
                Kernel::Scan | Kernel::Scan32 => false,
                Kernel::Auto => w >= DEQUE_FROM,
            };
            dilate_bands::<f64, 16>(hg, &cells.m, cells, &ses64, cover, &deque)
        }
    };
    ClGrid {
        width: hg.width,
        height: hg.height,
        z,
        cover,
    }
}

/// The dilation of the padded cell grid `m` (layout of `cells`) by the row penalties, at the
/// nodes of `hg`. Bands of output rows run in parallel, each computing the cell-row dilations
/// it needs and folding them straight into its rows: everything stays in cache. Row gaps go
/// in increasing order so the near rows set the floor that prunes the far ones. Max is exact,
/// so neither the order of folding nor the thread count can change a value.
fn dilate_bands<T: Lane, const B: usize>(
    hg: &HeightGrid,
    m: &[T],
    cells: &Cells,
    ses: &[Option<RowSe<T>>],
    cover: Cover,
    deque: &(dyn Fn(usize) -> bool + Sync),
) -> Vec<T> {
    let ay = cover.ay as isize;
    let (nw, nh) = (hg.width, hg.height);
    let pad = cells.pad as isize;
    const BAND: usize = 128;
    let mut cl = vec![T::NEG_INF; nw * nh];
    cl.par_chunks_mut(nw * BAND)
        .enumerate()
        .for_each(|(bi, cl_band)| {
            let y0 = (bi * BAND) as isize;
            let y1 = y0 + (cl_band.len() / nw) as isize;
            let mut trow = vec![T::NEG_INF; nw];
            let mut outs: Vec<usize> = Vec::new();
            let mut scratch = Scratch::default();
            for (k, entry) in ses.iter().enumerate() {
                let Some(rs) = entry else { continue };
                let k = k as isize;
                // Cell rows (unpadded) this band needs at gap k: output row y takes cell rows
                // y − ay − 1 ..= y + ay at gap 0, and y + ay + k, y − ay − 1 − k at gap k.
                let (lo, hi) = if k == 0 {
                    (y0 - ay - 1, y1 - 1 + ay)
                } else {
                    (y0 - ay - 1 - k, y1 - 1 + ay + k)
                };
                for cj in lo..=hi {
                    outs.clear();
                    let mut push = |y: isize| {
                        if y >= y0 && y < y1 {
                            outs.push((y - y0) as usize * nw);
                        }
                    };
                    if k == 0 {
                        (cj - ay..=cj + ay + 1).for_each(&mut push);
                    } else {
                        push(cj - ay - k);
                        push(cj + ay + 1 + k);
                    }
                    if outs.is_empty() {
                        continue;
                    }
                    let j = (cj + pad) as usize;
                    let row = &m[j * cells.w..(j + 1) * cells.w];
                    let base = rs.o_lo + pad;
                    if deque(rs.se.len()) {
                        dilate_row(row, &rs.se, base, &mut trow);
                        for &off in &outs {
                            fold(&mut cl_band[off..off + nw], &trow);
                        }
                    } else {
                        // Narrow windows (two segments or fewer) cost less to scan than to
                        // bound (measured).
                        let prune = k > 0 && rs.se.len() > 2 * SEG;
                        dilate_fold::<T, B>(
                            row,
                            rs,
                            base as usize,
                            cl_band,
                            &outs,
                            nw,
                            prune,
                            &mut scratch,
                        );
                    }
                }
            }
        });
    cl
}

/// Conservative CL bound for every tool position on the segment `a`–`b` (machine XY), grown by
/// `slack`: brute force over the cells in reach. For links and checks, not for whole grids.
pub fn segment_bound(
    hg: &HeightGrid,
    cells: &Cells,
    tool: &ToolShape,
    a: (f64, f64),
    b: (f64, f64),
    slack: f64,
) -> f64 {
    let g = hg.spacing;
    // Work in node units (u right, v down).
    let to_uv = |p: (f64, f64)| ((p.0 - hg.x0) / g, (hg.y0 - p.1) / g);
    let (pa, pb) = (to_uv(a), to_uv(b));
    let reach = (tool.radius() + slack) / g + 1.0;
    let (u0, u1) = (pa.0.min(pb.0) - reach, pa.0.max(pb.0) + reach);
    let (v0, v1) = (pa.1.min(pb.1) - reach, pa.1.max(pb.1) + reach);
    let mut best = f64::NEG_INFINITY;
    let mut ci = u0.floor() as isize;
    while (ci as f64) <= u1 {
        let mut cj = v0.floor() as isize;
        while (cj as f64) <= v1 {
            let d = g * seg_box_dist(
                pa,
                pb,
                (ci as f64, cj as f64),
                (ci as f64 + 1.0, cj as f64 + 1.0),
            );
            let p = tool.profile((d - slack).max(0.0));
            if p.is_finite() {
                best = best.max(cells.get(ci, cj) - p);
            }
            cj += 1;
        }
        ci += 1;
    }
    best
}

fn point_box_dist(p: (f64, f64), lo: (f64, f64), hi: (f64, f64)) -> f64 {
    let dx = (lo.0 - p.0).max(p.0 - hi.0).max(0.0);
    let dy = (lo.1 - p.1).max(p.1 - hi.1).max(0.0);
    (dx * dx + dy * dy).sqrt()
}

fn point_seg_dist(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (ex, ey) = (a.0 + t * dx - p.0, a.1 + t * dy - p.1);
    (ex * ex + ey * ey).sqrt()
}

/// Exact distance between a segment and an axis-aligned box (0 if they meet).
pub(crate) fn seg_box_dist(a: (f64, f64), b: (f64, f64), lo: (f64, f64), hi: (f64, f64)) -> f64 {
    // Slab test for intersection.
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let d = (b.0 - a.0, b.1 - a.1);
    let mut meets = true;
    for (p, dd, l, h) in [(a.0, d.0, lo.0, hi.0), (a.1, d.1, lo.1, hi.1)] {
        if dd.abs() < 1e-300 {
            if p < l || p > h {
                meets = false;
            }
        } else {
            let (mut ta, mut tb) = ((l - p) / dd, (h - p) / dd);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    if meets && t0 <= t1 {
        return 0.0;
    }
    let corners = [lo, (hi.0, lo.1), hi, (lo.0, hi.1)];
    let mut best = point_box_dist(a, lo, hi).min(point_box_dist(b, lo, hi));
    for c in corners {
        best = best.min(point_seg_dist(c, a, b));
    }
    best
}

/// Brute-force reference of [`cl_grid`] at node (c, r): the same cell-prism bound, summed
/// directly over every cell in reach (O(tool area)). For tests and checks.
pub fn reference_cl(hg: &HeightGrid, tool: &ToolShape, cover: Cover, c: usize, r: usize) -> f64 {
    let pad = pad_for(tool, hg.spacing, cover);
    let cells = Cells::new(hg, pad);
    reference_cl_cells(&cells, tool, cover, c, r)
}

pub fn reference_cl_cells(
    cells: &Cells,
    tool: &ToolShape,
    cover: Cover,
    c: usize,
    r: usize,
) -> f64 {
    let reach = pad_for(tool, cells.spacing, cover) as isize;
    let (ax, ay) = (cover.ax as isize, cover.ay as isize);
    let mut best = f64::NEG_INFINITY;
    for o in -reach..=reach {
        for p in -reach..=reach {
            if let Some(pen) = penalty(tool, cells.spacing, cover.slack, gap(o, ax), gap(p, ay)) {
                best = best.max(cells.get(c as isize + o, r as isize + p) - pen);
            }
        }
    }
    best
}

/// The exact drop-cutter height at machine (x, y) against the bilinear surface, estimated
/// from below by dense sampling (`n` samples per node spacing). A lower bound of the truth,
/// so a valid CL must never be below it. For tests.
pub fn sampled_drop(hg: &HeightGrid, tool: &ToolShape, x: f64, y: f64, n: usize) -> f64 {
    let big_r = tool.radius();
    let step = hg.spacing / n as f64;
    let k = (big_r / step).ceil() as isize;
    let mut best = f64::NEG_INFINITY;
    for i in -k..=k {
        for j in -k..=k {
            let (dx, dy) = (i as f64 * step, j as f64 * step);
            let rho = dx.hypot(dy);
            if rho <= big_r {
                best = best.max(hg.sample(x + dx, y + dy) - tool.profile(rho));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_grid(seed: u64, w: usize, h: usize, rough: f64) -> HeightGrid {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut z = vec![0.0; w * h];
        for r in 0..h {
            for c in 0..w {
                z[r * w + c] = (c as f64 * 0.3).sin() + rough * rng.random_range(-1.0..1.0);
            }
        }
        // A spike and a hole.
        z[(h / 2) * w + w / 3] += 3.0;
        z[(h / 3) * w + w / 2] -= 3.0;
        HeightGrid {
            width: w,
            height: h,
            spacing: 0.25,
            x0: 10.0,
            y0: 20.0,
            h: z,
            outside: -2.0,
        }
    }

    /// The f64 scan must equal the reference bit for bit (same terms, exact max, pruning only
    /// skips); the deque up to its argmax search; the f32 scan (and `Auto`, which may pick
    /// it) never below, and at most the stated margin above.
    fn assert_within(kernel: Kernel, got: f64, want: f64, lift: f64, at: (usize, usize)) {
        match kernel {
            Kernel::Scan => assert_eq!(got, want, "{kernel:?} at {at:?}"),
            Kernel::Deque => assert!((got - want).abs() < 1e-9, "{kernel:?} at {at:?}"),
            Kernel::Scan32 | Kernel::Auto => assert!(
                got >= want && got - want <= 2.0 * lift,
                "{kernel:?} at {at:?}: {got} vs {want}, lift {lift}"
            ),
        }
    }

    #[test]
    fn f32_stays_conservative_far_from_zero() {
        // Heights near 1000 mm: f32 offsets from the grid's middle keep the rounding small,
        // the f64 parts of the bound grow, and the lift must still cover both and stay tiny.
        let mut hg = random_grid(41, 37, 29, 0.9);
        hg.h.iter_mut().for_each(|z| *z = 1000.0 + *z * 1.37);
        hg.outside = 997.3;
        for tool in TOOLS {
            let cover = Cover {
                ax: 1,
                ay: 0,
                slack: 0.0003,
            };
            let cells = Cells::new(&hg, pad_for(&tool, hg.spacing, cover));
            let lift = lift32(&cells, &tool, cover).unwrap();
            assert!(lift < 1e-5, "{lift}");
            let cl = cl_grid_with(&hg, &cells, &tool, cover, Kernel::Scan32);
            let exact = cl_grid_with(&hg, &cells, &tool, cover, Kernel::Scan);
            for r in 0..hg.height {
                for c in 0..hg.width {
                    let want = reference_cl_cells(&cells, &tool, cover, c, r);
                    assert_eq!(exact.at(c, r), want);
                    assert_within(Kernel::Scan32, cl.at(c, r), want, lift, (c, r));
                }
            }
        }
    }

    #[test]
    fn auto_takes_f32_on_wide_windows() {
        // R = 17 px: a 35-cell window, in the f32 range of `Auto`.
        let hg = random_grid(43, 45, 33, 0.7);
        let tool = ToolShape::Ball { d: 8.5 };
        let cover = Cover {
            ax: 0,
            ay: 1,
            slack: 0.0,
        };
        let cells = Cells::new(&hg, pad_for(&tool, hg.spacing, cover));
        let lift = lift32(&cells, &tool, cover).unwrap();
        assert!(uses_f32(&tool, hg.spacing, cover, Kernel::Auto));
        assert!(!uses_f32(&TOOLS[0], hg.spacing, cover, Kernel::Auto));
        let auto = cl_grid_with(&hg, &cells, &tool, cover, Kernel::Auto);
        let f32s = cl_grid_with(&hg, &cells, &tool, cover, Kernel::Scan32);
        assert_eq!(auto.z, f32s.z);
        for r in 0..hg.height {
            for c in 0..hg.width {
                let want = reference_cl_cells(&cells, &tool, cover, c, r);
                assert_within(Kernel::Auto, auto.at(c, r), want, lift, (c, r));
            }
        }
    }

    #[test]
    fn rounding_helpers_are_directed() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
        for _ in 0..10_000 {
            let x: f64 = rng.random_range(-2000.0..2000.0) * 10f64.powi(rng.random_range(-9..3));
            assert!(
                narrow::up32(x) as f64 >= x && narrow::down32(x) as f64 <= x,
                "{x}"
            );
            assert!((narrow::up32(x) as f64 - x).abs() <= x.abs() * 2f64.powi(-23));
            assert!((narrow::down32(x) as f64 - x).abs() <= x.abs() * 2f64.powi(-23));
        }
        // Edges: zero, below the smallest f32, either sign.
        for x in [0.0, 1e-50, -1e-50, 1e-40, -1e-40, 0.1, -0.1, 3.0] {
            assert!(
                narrow::up32(x) as f64 >= x && narrow::down32(x) as f64 <= x,
                "{x}"
            );
        }
        assert_eq!(narrow::up32(1e-50), f32::from_bits(1));
        assert_eq!(narrow::down32(1e-50), 0.0);
        assert_eq!(narrow::down32(-1e-50), -f32::from_bits(1));
    }

    #[test]
    fn same_values_on_one_thread() {
        let hg = random_grid(22, 41, 290, 0.6);
        let tool = ToolShape::Ball { d: 2.4 };
        let cover = Cover {
            ax: 1,
            ay: 0,
            slack: 0.0,
        };
        let cells = Cells::new(&hg, pad_for(&tool, hg.spacing, cover));
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        for kernel in [Kernel::Auto, Kernel::Scan, Kernel::Deque, Kernel::Scan32] {
            let many = cl_grid_with(&hg, &cells, &tool, cover, kernel);
            let single = one.install(|| cl_grid_with(&hg, &cells, &tool, cover, kernel));
            assert!(many
                .z
                .iter()
                .zip(&single.z)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }

    const TOOLS: [ToolShape; 3] = [
        ToolShape::Ball { d: 2.0 },
        ToolShape::Flat { d: 1.5 },
        ToolShape::Bull { d: 2.2, r: 0.4 },
    ];

    #[test]
    fn fast_equals_brute_force_reference() {
        for (seed, tool) in TOOLS.iter().enumerate() {
            let hg = random_grid(seed as u64, 23, 17, 0.5);
            for cover in [
                Cover {
                    ax: 0,
                    ay: 0,
                    slack: 0.0,
                },
                Cover {
                    ax: 1,
                    ay: 0,
                    slack: 0.0007,
                },
                Cover {
                    ax: 0,
                    ay: 1,
                    slack: 0.0,
                },
            ] {
                let cells = Cells::new(&hg, pad_for(tool, hg.spacing, cover));
                let lift = lift32(&cells, tool, cover).unwrap();
                for kernel in [Kernel::Deque, Kernel::Scan, Kernel::Scan32, Kernel::Auto] {
                    let cl = cl_grid_with(&hg, &cells, tool, cover, kernel);
                    for r in 0..hg.height {
                        for c in 0..hg.width {
                            let want = reference_cl_cells(&cells, tool, cover, c, r);
                            assert_within(kernel, cl.at(c, r), want, lift, (c, r));
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn never_below_the_bilinear_surface_along_moves() {
        for (seed, tool) in TOOLS.iter().enumerate() {
            let hg = random_grid(10 + seed as u64, 19, 15, 0.8);
            let cover = Cover {
                ax: 1,
                ay: 0,
                slack: 0.0,
            };
            let cl = cl_grid(&hg, tool, cover);
            for r in 0..hg.height {
                for c in 0..hg.width - 1 {
                    // Along the move from node c to c+1 both end values bound the chord.
                    let chord_min = cl.at(c, r).min(cl.at(c + 1, r));
                    for k in 0..=4 {
                        let (x, y) = hg.node_xy(c as f64 + k as f64 / 4.0, r as f64);
                        let truth_lb = sampled_drop(&hg, tool, x, y, 6);
                        assert!(
                            chord_min >= truth_lb - 1e-9,
                            "{tool} gouge at ({c}+{k}/4, {r}): {chord_min} < {truth_lb}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn bands_join_seamlessly() {
        // Taller than one band of output rows (128): band edges must not lose rows.
        let hg = random_grid(21, 9, 300, 0.6);
        let tool = ToolShape::Ball { d: 2.4 };
        for cover in [
            Cover {
                ax: 0,
                ay: 1,
                slack: 0.0,
            },
            Cover {
                ax: 1,
                ay: 0,
                slack: 0.0,
            },
        ] {
            let cells = Cells::new(&hg, pad_for(&tool, hg.spacing, cover));
            let lift = lift32(&cells, &tool, cover).unwrap();
            for kernel in [Kernel::Auto, Kernel::Scan, Kernel::Scan32] {
                let cl = cl_grid_with(&hg, &cells, &tool, cover, kernel);
                for r in 0..hg.height {
                    for c in 0..hg.width {
                        let want = reference_cl_cells(&cells, &tool, cover, c, r);
                        assert_within(kernel, cl.at(c, r), want, lift, (c, r));
                    }
                }
            }
        }
    }

    #[test]
    fn refinement_keeps_the_surface() {
        let hg = random_grid(8, 9, 7, 0.7);
        let fine = hg.refined(3);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
        for _ in 0..500 {
            let (u, v) = (rng.random_range(0.0..8.0), rng.random_range(0.0..6.0));
            let (x, y) = hg.node_xy(u, v);
            assert!((hg.sample(x, y) - fine.sample(x, y)).abs() < 1e-9);
        }
    }

    #[test]
    fn exact_on_flat_ground() {
        let mut hg = random_grid(3, 15, 15, 0.0);
        hg.h.iter_mut().for_each(|z| *z = 1.5);
        hg.outside = 1.5;
        let cl = cl_grid(
            &hg,
            &TOOLS[0],
            Cover {
                ax: 0,
                ay: 0,
                slack: 0.0,
            },
        );
        assert!(cl.z.iter().all(|&z| (z - 1.5).abs() < 1e-12));
    }

    #[test]
    fn segment_bound_covers_samples() {
        let hg = random_grid(5, 21, 21, 0.6);
        let tool = TOOLS[2];
        let cells = Cells::new(
            &hg,
            pad_for(
                &tool,
                hg.spacing,
                Cover {
                    ax: 1,
                    ay: 1,
                    slack: 0.0,
                },
            ),
        );
        let (a, b) = (hg.node_xy(3.3, 4.1), hg.node_xy(9.7, 12.2));
        let bound = segment_bound(&hg, &cells, &tool, a, b, 0.0);
        for k in 0..=20 {
            let t = k as f64 / 20.0;
            let p = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
            assert!(bound >= sampled_drop(&hg, &tool, p.0, p.1, 5) - 1e-9);
        }
    }
}
