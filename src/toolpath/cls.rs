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
//! structuring function along X is convex, so a 1-D dilation by it has a monotone argmax and is
//! computed with a deque of candidates whose dominance intervals are found by galloping
//! bisection: O(n log R) per row and level, O(pixels · R/pixel · log R) in all. The deque's
//! constant is large (~40 ns a sample), so windows narrower than [`DEQUE_FROM`] cells use a
//! register-blocked direct scan of the row window instead (O(R) per row sample, ~0.25 ns a
//! term, so O(pixels · R²) for those tools): both give the same values (tested), the choice
//! only changes speed. Bands of output rows run in parallel, each computing the cell-row
//! dilations it needs into one cached row buffer (no full-grid intermediate); max is exact, so
//! results do not depend on the thread count.

use super::placement::HeightGrid;
use super::tool::ToolShape;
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
        let mut max_spread = 0.0f64;
        for cj in 0..hg.height - 1 {
            for ci in 0..hg.width - 1 {
                let c = [
                    hg.at(ci, cj),
                    hg.at(ci + 1, cj),
                    hg.at(ci, cj + 1),
                    hg.at(ci + 1, cj + 1),
                ];
                let hi = c.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let lo = c.iter().copied().fold(f64::INFINITY, f64::min);
                max_spread = max_spread.max(hi - lo);
                m[(cj + pad) * w + ci + pad] = hi;
            }
        }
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

/// The 1-D row kernel. Both give identical values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The deque when the row window is wide, else the direct scan (which is faster there).
    Auto,
    /// Monotone deque with bisection: O(log w) per sample.
    Deque,
    /// Direct vectorised scan over the window: O(w) per sample, ~0.3 ns per term.
    Scan,
}

/// Window width above which the deque beats the scan (measured: the deque costs ~40 ns per
/// sample, the scan ~0.25 ns per window term).
pub const DEQUE_FROM: usize = 160;

pub fn cl_grid_from_cells(
    hg: &HeightGrid,
    cells: &Cells,
    tool: &ToolShape,
    cover: Cover,
) -> ClGrid {
    cl_grid_with(hg, cells, tool, cover, Kernel::Auto)
}

pub fn cl_grid_with(
    hg: &HeightGrid,
    cells: &Cells,
    tool: &ToolShape,
    cover: Cover,
    kernel: Kernel,
) -> ClGrid {
    let (ax, ay) = (cover.ax as isize, cover.ay as isize);
    let g = hg.spacing;
    let (nw, nh) = (hg.width, hg.height);
    let kmax = ((tool.radius() + cover.slack) / g).ceil() as isize + 1;
    let pad = cells.pad as isize;
    // The 1-D structuring function for each row gap k, over cell offsets o = ci − x.
    let ses: Vec<Option<(Vec<f64>, isize)>> = (0..=kmax)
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
        .collect();
    // Bands of output rows, each computing the cell-row dilations it needs into one row
    // buffer and folding them in at once: everything stays in cache. Max is exact, so the
    // order of folding (and the thread count) cannot change a value.
    const BAND: usize = 128;
    let mut cl = vec![f64::NEG_INFINITY; nw * nh];
    cl.par_chunks_mut(nw * BAND)
        .enumerate()
        .for_each(|(bi, cl_band)| {
            let y0 = (bi * BAND) as isize;
            let y1 = y0 + (cl_band.len() / nw) as isize;
            let mut trow = vec![0.0f64; nw];
            for (k, entry) in ses.iter().enumerate() {
                let Some((se, o_lo)) = entry else { continue };
                let k = k as isize;
                // Cell rows (unpadded) this band needs at gap k, and the output rows each feeds.
                let (a, b) = if k == 0 {
                    ((y0 - ay - 1, y1 - 1 + ay), (0, -1))
                } else {
                    (
                        (y0 + ay + k, y1 - 1 + ay + k),
                        (y0 - ay - 1 - k, y1 - 2 - ay - k),
                    )
                };
                let lo = if b.0 <= b.1 { a.0.min(b.0) } else { a.0 };
                let hi = a.1.max(b.1);
                for cj in lo..=hi {
                    let in_a = (a.0..=a.1).contains(&cj);
                    let in_b = (b.0..=b.1).contains(&cj);
                    if !in_a && !in_b {
                        continue;
                    }
                    let j = (cj + pad) as usize;
                    let row = &cells.m[j * cells.w..(j + 1) * cells.w];
                    let deque = match kernel {
                        Kernel::Auto => se.len() >= DEQUE_FROM,
                        Kernel::Deque => true,
                        Kernel::Scan => false,
                    };
                    if deque {
                        dilate_row(row, se, o_lo + pad, &mut trow);
                    } else {
                        scan_row(row, se, (o_lo + pad) as usize, &mut trow);
                    }
                    let mut fold = |y: isize| {
                        if y >= y0 && y < y1 {
                            let off = (y - y0) as usize * nw;
                            acc(&mut cl_band[off..off + nw], &trow);
                        }
                    };
                    if k == 0 {
                        for y in (cj - ay)..=(cj + ay + 1) {
                            fold(y);
                        }
                    } else {
                        fold(cj - ay - k);
                        fold(cj + ay + 1 + k);
                    }
                }
            }
        });
    ClGrid {
        width: nw,
        height: nh,
        z: cl,
        cover,
    }
}

#[inline]
fn acc(out: &mut [f64], src: &[f64]) {
    for (o, &s) in out.iter_mut().zip(src) {
        *o = if s > *o { s } else { *o };
    }
}

/// `out[x] = max_i row[x + base + i] − se[i]` by direct scan (any `se`). Blocks of 8
/// outputs stay in registers across the window so the loop is loads, subtracts and maxes.
fn scan_row(row: &[f64], se: &[f64], base: usize, out: &mut [f64]) {
    const B: usize = 8;
    let n = out.len();
    let mut x = 0;
    while x + B <= n {
        let mut acc = [f64::NEG_INFINITY; B];
        for (i, &e) in se.iter().enumerate() {
            let src: &[f64; B] = row[base + x + i..base + x + i + B]
                .try_into()
                .expect("slice of length B");
            for l in 0..B {
                let c = src[l] - e;
                // A plain select (not f64::max, whose NaN rule blocks vectorisation).
                acc[l] = if c > acc[l] { c } else { acc[l] };
            }
        }
        out[x..x + B].copy_from_slice(&acc);
        x += B;
    }
    for (xx, o) in out.iter_mut().enumerate().skip(x) {
        let mut m = f64::NEG_INFINITY;
        for (i, &e) in se.iter().enumerate() {
            let c = row[base + xx + i] - e;
            m = if c > m { c } else { m };
        }
        *o = m;
    }
}

/// `out[x] = max_i row[x + base + i] − se[i]` for a convex `se`, via a monotone deque.
fn dilate_row(row: &[f64], se: &[f64], base: isize, out: &mut [f64]) {
    let n = out.len() as isize;
    let w = se.len() as isize;
    // Candidate q is valid for x in [q − base − w + 1, q − base].
    let val = |q: isize, x: isize| row[q as usize] - se[(q - x - base) as usize];
    let last_x = |q: isize| q - base;
    // A deque as a vector with a head index: candidates in increasing q, each with the first
    // x from which it beats every older candidate still held.
    let cap = (n + w) as usize;
    let mut qs: Vec<isize> = Vec::with_capacity(cap);
    let mut starts: Vec<isize> = Vec::with_capacity(cap);
    let mut head = 0usize;
    let mut next_q = base;
    for x in 0..n {
        // Expiry is monotone in q, so expired candidates are all at the front.
        while head < qs.len() && last_x(qs[head]) < x {
            head += 1;
        }
        while next_q < x + base + w {
            let q = next_q;
            next_q += 1;
            let start = loop {
                if qs.len() == head {
                    break x;
                }
                let (b, bs) = (qs[qs.len() - 1], starts[qs.len() - 1]);
                let s = bs.max(x);
                if val(q, s) >= val(b, s) {
                    qs.pop();
                    starts.pop();
                    continue;
                }
                // First x in (s, last_x(b)] where q wins, else just after b expires. The
                // crossing tends to lie early, so gallop from the start.
                let (mut lo, mut hi) = (s, last_x(b) + 1);
                let mut step = 1;
                while hi - lo > 1 {
                    let probe = (lo + step).min(hi - 1);
                    if val(q, probe) >= val(b, probe) {
                        hi = probe;
                        break;
                    }
                    lo = probe;
                    step *= 2;
                }
                while hi - lo > 1 {
                    let mid = lo + (hi - lo) / 2;
                    if val(q, mid) >= val(b, mid) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                break hi;
            };
            qs.push(q);
            starts.push(start);
        }
        while head + 1 < qs.len() && starts[head + 1] <= x {
            head += 1;
        }
        out[x as usize] = val(qs[head], x);
    }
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
    dx.hypot(dy)
}

fn point_seg_dist(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a.0 + t * dx - p.0).hypot(a.1 + t * dy - p.1)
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
                for kernel in [Kernel::Deque, Kernel::Scan] {
                    let cl = cl_grid_with(&hg, &cells, tool, cover, kernel);
                    for r in 0..hg.height {
                        for c in 0..hg.width {
                            let want = reference_cl_cells(&cells, tool, cover, c, r);
                            let got = cl.at(c, r);
                            assert!(
                                (got - want).abs() < 1e-9,
                                "{kernel:?} {tool} {cover:?} node ({c},{r}): {got} vs {want}"
                            );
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
            let cl = cl_grid_with(&hg, &cells, &tool, cover, Kernel::Auto);
            for r in 0..hg.height {
                for c in 0..hg.width {
                    let want = reference_cl_cells(&cells, &tool, cover, c, r);
                    assert!((cl.at(c, r) - want).abs() < 1e-9, "({c},{r}) {cover:?}");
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
    fn tight_bound_never_below_along_moves_and_tighter() {
        for (seed, tool) in TOOLS.iter().enumerate() {
            let hg = random_grid(30 + seed as u64, 19, 15, 0.3);
            for cover in [
                Cover {
                    ax: 1,
                    ay: 0,
                    slack: 0.0,
                },
                Cover {
                    ax: 0,
                    ay: 1,
                    slack: 0.0005,
                },
            ] {
                let (t, _) = super::super::tight::tight_cl(&hg, tool, cover);
                let cm = cl_grid(&hg, tool, cover);
                let cl: Vec<f64> = t.z.iter().zip(&cm.z).map(|(a, b)| a.min(*b)).collect();
                let at = |c: usize, r: usize| cl[r * hg.width + c];
                for r in 0..hg.height {
                    for c in 0..hg.width {
                        let (c1, r1) = (c + cover.ax, r + cover.ay);
                        if c1 >= hg.width || r1 >= hg.height {
                            continue;
                        }
                        let chord_min = at(c, r).min(at(c1, r1));
                        for k in 0..=4 {
                            let f = k as f64 / 4.0;
                            let (x, y) = hg.node_xy(
                                c as f64 + f * cover.ax as f64,
                                r as f64 + f * cover.ay as f64,
                            );
                            let lb = sampled_drop(&hg, tool, x, y, 6);
                            assert!(
                                chord_min >= lb - 1e-9,
                                "{tool} {cover:?} ({c},{r})+{f}: {chord_min} < {lb}"
                            );
                        }
                    }
                }
                let gain: f64 = cm.z.iter().zip(&cl).map(|(a, b)| a - b).sum();
                // On this coarse grid (4 px radius) only the ball's allowance is small enough to
                // win somewhere; the point of this test is the bound, not the gain.
                if matches!(tool, ToolShape::Ball { .. }) {
                    assert!(gain > 0.0, "{tool}: tight bound never helped");
                }
            }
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
