//! Raster lines over the node grid, cut into runs, simplified and linked into passes.
//!
//! Lines run along node rows (X raster) or node columns (Y raster) so every sample is a node
//! of the CL grid, one pixel apart. The CL grid used for an X raster covers each node ± one
//! node along X, so the straight move between two neighbours is bounded by both end values
//! (see `cls`); likewise for Y.

use std::time::Instant;

use super::cls::{segment_bound, Cells, ClGrid};
use super::exact::{chord_excess_until, cl_point};
use super::placement::HeightGrid;
use super::simplify::simplify_run;
use super::tool::ToolShape;
use serde::Serialize;

/// Raster direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Axis {
    X,
    Y,
}

/// A cutting pass: entered from above at its first point, left upwards from its last; the
/// tool moves in straight feed moves through the points.
#[derive(Debug, Clone, PartialEq)]
pub struct Pass {
    pub points: Vec<[f64; 3]>,
}

/// How runs become lines.
#[derive(Debug, Clone, Copy)]
pub struct Lines<'a> {
    pub hg: &'a HeightGrid,
    pub axis: Axis,
    /// Node index spacing between lines (≥ 1).
    pub spacing: usize,
    pub zigzag: bool,
    /// Air gaps up to this many nodes inside a line are crossed at CL height, not retracted.
    pub max_gap: usize,
    /// One-sided simplification tolerance, mm.
    pub tol: f64,
}

/// The line indices: every `spacing`-th, and always the last.
pub fn line_indices(count: usize, spacing: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..count).step_by(spacing.max(1)).collect();
    if v.last() != Some(&(count - 1)) {
        v.push(count - 1);
    }
    v
}

/// One sample along a raster line: position `t` (node units along the line), tool-tip height,
/// and whether there is material to cut there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub z: f64,
    pub cut: bool,
}

/// Machine XY of position `t` along line `line`.
pub fn line_xy(hg: &HeightGrid, axis: Axis, line: usize, t: f64) -> (f64, f64) {
    match axis {
        Axis::X => hg.node_xy(t, line as f64),
        Axis::Y => hg.node_xy(line as f64, t),
    }
}

/// Runs in machining order. `node(c, r)` gives the safe tool height at the node and whether
/// there is material to cut there; runs keep the cutting nodes and short gaps between them.
pub fn runs<F>(l: &Lines<'_>, node: F) -> Vec<Vec<[f64; 3]>>
where
    F: Fn(usize, usize) -> (f64, bool),
{
    let (nw, nh) = (l.hg.width, l.hg.height);
    let (count, len) = match l.axis {
        Axis::X => (nh, nw),
        Axis::Y => (nw, nh),
    };
    let lines: Vec<(usize, Vec<Sample>)> = line_indices(count, l.spacing)
        .into_iter()
        .map(|line| {
            let samples = (0..len)
                .map(|k| {
                    let (z, cut) = match l.axis {
                        Axis::X => node(k, line),
                        Axis::Y => node(line, k),
                    };
                    Sample {
                        t: k as f64,
                        z,
                        cut,
                    }
                })
                .collect();
            (line, samples)
        })
        .collect();
    sample_runs(l, &lines)
}

/// Runs in machining order from the samples of each line (lines in order, samples by
/// increasing `t`, straight moves between consecutive samples safe): runs keep the cutting
/// samples and gaps of up to `max_gap` nodes between them.
pub fn sample_runs(l: &Lines<'_>, lines: &[(usize, Vec<Sample>)]) -> Vec<Vec<[f64; 3]>> {
    let mut out = Vec::new();
    for (li, (line, vals)) in lines.iter().enumerate() {
        // Spans [a, b] of cutting samples, merged across short gaps.
        let mut spans: Vec<(usize, usize)> = Vec::new();
        for (k, s) in vals.iter().enumerate() {
            if !s.cut {
                continue;
            }
            match spans.last_mut() {
                Some((_, b)) if s.t - vals[*b].t <= l.max_gap as f64 + 1.0 + 1e-9 => *b = k,
                _ => spans.push((k, k)),
            }
        }
        let reverse = l.zigzag && li % 2 == 1;
        let mut line_runs: Vec<Vec<[f64; 3]>> = spans
            .into_iter()
            .map(|(a, b)| {
                let t: Vec<f64> = vals[a..=b].iter().map(|s| s.t).collect();
                let z: Vec<f64> = vals[a..=b].iter().map(|s| s.z).collect();
                let mut pts: Vec<[f64; 3]> = simplify_run(&t, &z, l.tol)
                    .into_iter()
                    .map(|i| {
                        let (x, y) = line_xy(l.hg, l.axis, *line, t[i]);
                        [x, y, z[i]]
                    })
                    .collect();
                if reverse {
                    pts.reverse();
                }
                pts
            })
            .collect();
        if reverse {
            line_runs.reverse();
        }
        out.extend(line_runs);
    }
    out
}

/// Finishing samples along raster lines from the exact bounds of [`super::exact`]: a sample
/// at every node at the point bound, then every move between consecutive samples checked with
/// [`super::exact::chord_excess`]; a move whose chord may dip below the CL surface by more than `lift` gets a
/// midpoint sample (recursively, down to `1/2^max_depth` node), a smaller excess (or one left
/// at the depth limit) lifts both ends of the move by it. Raising an end only raises the
/// neighbouring move's chord, so every move stays clear.
#[derive(Debug, Clone, Copy)]
pub struct ExactSampler<'a> {
    pub hg: &'a HeightGrid,
    pub tool: ToolShape,
    pub axis: Axis,
    /// XY rounding slack, mm.
    pub slack: f64,
    /// Tolerance of the point and move bounds, mm.
    pub eps: f64,
    /// Move excess (mm) up to which the ends are lifted instead of splitting the move.
    pub lift: f64,
    pub max_depth: u32,
    /// Optional cheap filter: a cell-max CL grid whose node values each bound the CL along
    /// both moves to the neighbouring nodes on the line (cover ± 1 node along `axis`, same
    /// slack); a node-to-node move whose ends are both at or above the lower of its two grid
    /// values is clear without a search.
    pub grid: Option<&'a ClGrid>,
    /// Stock top: no material at or above it.
    pub top: f64,
}

/// Work and lifts of [`ExactSampler`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SampleStats {
    pub samples: usize,
    pub searched_moves: usize,
    pub filtered_moves: usize,
    pub splits: usize,
    pub lifts: usize,
    /// Largest lift applied, mm.
    pub max_lift: f64,
    /// Largest lift left at the depth limit (above `lift`), mm.
    pub max_forced_lift: f64,
    /// Time in the point bounds and in the move proofs (per thread, summed), s.
    pub point_seconds: f64,
    pub move_seconds: f64,
}

impl SampleStats {
    pub fn add(&mut self, o: &SampleStats) {
        self.samples += o.samples;
        self.searched_moves += o.searched_moves;
        self.filtered_moves += o.filtered_moves;
        self.splits += o.splits;
        self.lifts += o.lifts;
        self.max_lift = self.max_lift.max(o.max_lift);
        self.max_forced_lift = self.max_forced_lift.max(o.max_forced_lift);
        self.point_seconds += o.point_seconds;
        self.move_seconds += o.move_seconds;
    }
}

impl ExactSampler<'_> {
    fn z_at(&self, line: usize, t: f64, st: &mut SampleStats) -> f64 {
        let t0 = Instant::now();
        let p = line_xy(self.hg, self.axis, line, t);
        let z = cl_point(self.hg, &self.tool, p, self.slack, self.eps).ub;
        st.point_seconds += t0.elapsed().as_secs_f64();
        z
    }

    /// The samples of line `line`; `inside(c, r)` limits cutting to a region.
    pub fn line(
        &self,
        line: usize,
        inside: impl Fn(usize, usize) -> bool,
    ) -> (Vec<Sample>, SampleStats) {
        let (nw, nh) = (self.hg.width, self.hg.height);
        let len = match self.axis {
            Axis::X => nw,
            Axis::Y => nh,
        };
        let cr = |k: usize| match self.axis {
            Axis::X => (k, line),
            Axis::Y => (line, k),
        };
        let mut st = SampleStats::default();
        let mut out: Vec<Sample> = Vec::with_capacity(len);
        for k in 0..len {
            let (c, r) = cr(k);
            let z = self.z_at(line, k as f64, &mut st);
            let node = Sample {
                t: k as f64,
                z,
                cut: inside(c, r) && z < self.top - 1e-9,
            };
            st.samples += 1;
            let Some(&prev) = out.last() else {
                out.push(node);
                continue;
            };
            if let Some(g) = self.grid {
                let (c0, r0) = cr(k - 1);
                if prev.z.min(node.z) >= g.at(c0, r0).min(g.at(c, r)) {
                    st.filtered_moves += 1;
                    out.push(node);
                    continue;
                }
            }
            self.refine(line, &mut out, node, 0, &mut st);
        }
        (out, st)
    }

    /// Appends `b` after the last sample, splitting or lifting the move so it stays clear.
    fn refine(
        &self,
        line: usize,
        out: &mut Vec<Sample>,
        b: Sample,
        depth: u32,
        st: &mut SampleStats,
    ) {
        let a = *out.last().expect("a move starts at a sample");
        let xy = |t: f64| line_xy(self.hg, self.axis, line, t);
        let at_limit = depth >= self.max_depth;
        // Below the limit a move known to exceed `lift` is split whatever its exact excess.
        let stop = if at_limit { f64::INFINITY } else { self.lift };
        // At the limit the excess becomes a lift whatever its size: an eighth of it is
        // precision enough, and resolving a lift of millimetres (a move beside a cliff) to
        // the CL share would cost thousands of boxes for no change to the program.
        let rel = if at_limit { 0.125 } else { 0.0 };
        st.searched_moves += 1;
        let t0 = Instant::now();
        let e = chord_excess_until(
            self.hg,
            &self.tool,
            xy(a.t),
            xy(b.t),
            (a.z, b.z),
            self.slack,
            (self.eps, rel),
            stop,
        );
        st.move_seconds += t0.elapsed().as_secs_f64();
        if e <= 0.0 {
            out.push(b);
        } else if e <= self.lift || at_limit {
            st.lifts += 1;
            st.max_lift = st.max_lift.max(e);
            if e > self.lift {
                st.max_forced_lift = st.max_forced_lift.max(e);
            }
            out.last_mut().expect("non-empty").z += e;
            out.push(Sample { z: b.z + e, ..b });
        } else {
            st.splits += 1;
            st.samples += 1;
            let t = 0.5 * (a.t + b.t);
            let m = Sample {
                t,
                z: self.z_at(line, t, st),
                cut: a.cut && b.cut,
            };
            self.refine(line, out, m, depth + 1, st);
            self.refine(line, out, b, depth + 1, st);
        }
    }
}

/// Joins runs by direct links where that is short and safe.
pub struct Linker<'a> {
    pub hg: &'a HeightGrid,
    pub cells: &'a Cells,
    pub tool: ToolShape,
    /// Added to the bound (the roughing allowance; the grown tool's tip is this far below).
    pub offset: f64,
    pub slack: f64,
    /// Longest link in XY, mm; longer ones retract.
    pub max_len: f64,
}

impl Linker<'_> {
    /// Points between the end of one run and the start of the next (both ends included), or
    /// `None` to retract instead.
    fn link(&self, a: [f64; 3], b: [f64; 3]) -> Option<[[f64; 3]; 2]> {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len > self.max_len {
            return None;
        }
        let bound = segment_bound(
            self.hg,
            self.cells,
            &self.tool,
            (a[0], a[1]),
            (b[0], b[1]),
            self.slack,
        ) + self.offset;
        let z = a[2].max(b[2]).max(bound);
        Some([[a[0], a[1], z], [b[0], b[1], z]])
    }

    pub fn assemble(&self, runs: Vec<Vec<[f64; 3]>>) -> Vec<Pass> {
        let mut passes: Vec<Pass> = Vec::new();
        for run in runs {
            if run.is_empty() {
                continue;
            }
            if let Some(p) = passes.last_mut() {
                let last = *p.points.last().expect("passes are never empty");
                if let Some(link) = self.link(last, run[0]) {
                    p.points.extend(link);
                    p.points.extend(run);
                    continue;
                }
            }
            passes.push(Pass { points: run });
        }
        passes
    }
}

/// Per-node slope angle (radians) across lines of `axis` (the derivative perpendicular to
/// the line direction), from one-sided differences, the steeper side.
pub fn slope_across(hg: &HeightGrid, axis: Axis) -> Vec<f64> {
    let (nw, nh) = (hg.width, hg.height);
    let mut out = vec![0.0; nw * nh];
    for r in 0..nh {
        for c in 0..nw {
            let h = hg.at(c, r);
            let mut d = 0.0f64;
            let nb: [(isize, isize); 2] = match axis {
                Axis::X => [(0, -1), (0, 1)],
                Axis::Y => [(-1, 0), (1, 0)],
            };
            for (dc, dr) in nb {
                let (cc, rr) = (c as isize + dc, r as isize + dr);
                if cc >= 0 && rr >= 0 && (cc as usize) < nw && (rr as usize) < nh {
                    d = d.max((hg.at(cc as usize, rr as usize) - h).abs());
                }
            }
            out[r * nw + c] = (d / hg.spacing).atan();
        }
    }
    out
}

/// Square dilation of a boolean grid by `k` nodes (separable running counts).
pub fn dilate_mask(m: &[bool], nw: usize, nh: usize, k: usize) -> Vec<bool> {
    let pass = |src: &[bool], along_x: bool| {
        let mut dst = vec![false; nw * nh];
        let (outer, inner) = if along_x { (nh, nw) } else { (nw, nh) };
        for o in 0..outer {
            let idx = |i: usize| if along_x { o * nw + i } else { i * nw + o };
            let mut count = 0usize;
            // Window [i − k, i + k].
            for i in 0..inner.min(k) {
                count += src[idx(i)] as usize;
            }
            for i in 0..inner {
                if i + k < inner {
                    count += src[idx(i + k)] as usize;
                }
                if i > k {
                    count -= src[idx(i - k - 1)] as usize;
                }
                dst[idx(i)] = count > 0;
            }
        }
        dst
    };
    let a = pass(m, true);
    pass(&a, false)
}

/// Scallop height left between neighbouring lines `s` mm apart on a surface inclined by
/// `alpha` across the lines (the corner radius acts; a flat end mill leaves `s·tan α`).
pub fn scallop_height(tool: &ToolShape, s: f64, alpha: f64) -> f64 {
    let rc = tool.corner_radius();
    if rc <= 0.0 {
        return s * alpha.tan();
    }
    let half = s / (2.0 * alpha.cos());
    if half >= rc {
        return rc;
    }
    rc - (rc * rc - half * half).sqrt()
}

/// The largest stepover leaving at most `h` scallop at slope `alpha`, capped at 0.8·D.
pub fn stepover_for(tool: &ToolShape, h: f64, alpha: f64) -> f64 {
    let cap = 0.8 * tool.diameter();
    let rc = tool.corner_radius();
    let s = if rc <= 0.0 {
        if alpha > 0.0 {
            h / alpha.tan()
        } else {
            cap
        }
    } else {
        let h = h.min(rc);
        2.0 * alpha.cos() * (h * (2.0 * rc - h)).sqrt()
    };
    s.min(cap)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scallop_formula_and_inverse() {
        let b = ToolShape::Ball { d: 6.0 };
        let s = 0.5;
        let want = 3.0 - (9.0f64 - 0.0625).sqrt();
        assert!((scallop_height(&b, s, 0.0) - want).abs() < 1e-12);
        for alpha in [0.0, 0.3, 0.7] {
            let s = stepover_for(&b, 0.01, alpha);
            assert!((scallop_height(&b, s, alpha) - 0.01).abs() < 1e-9);
        }
        assert!(stepover_for(&b, 0.01, 0.5) < stepover_for(&b, 0.01, 0.0));
        let f = ToolShape::Flat { d: 4.0 };
        assert!((stepover_for(&f, 0.01, 0.0) - 3.2).abs() < 1e-12);
    }

    #[test]
    fn lines_include_last() {
        assert_eq!(line_indices(10, 4), vec![0, 4, 8, 9]);
        assert_eq!(line_indices(9, 4), vec![0, 4, 8]);
    }

    /// Random relief with spikes and a ridge: the CL surface is concave over them, so
    /// node-to-node chords dip below it and must be split or lifted.
    fn spiky(seed: u64, w: usize, h: usize) -> HeightGrid {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut z: Vec<f64> = (0..w * h)
            .map(|i| 0.3 * ((i % w) as f64 * 0.5).sin() + 0.1 * rng.random_range(-1.0..1.0))
            .collect();
        for _ in 0..6 {
            let i = rng.random_range(0..w * h);
            z[i] += rng.random_range(0.5..2.0);
        }
        for r in 0..h {
            z[r * w + w / 2] += 1.0;
        }
        HeightGrid {
            width: w,
            height: h,
            spacing: 0.2,
            x0: 3.0,
            y0: 4.0,
            h: z,
            outside: -1.0,
        }
    }

    #[test]
    fn exact_samples_keep_every_move_clear() {
        use super::super::cls::{cl_grid, sampled_drop, Cover};
        let tools = [
            ToolShape::Ball { d: 1.6 },
            ToolShape::Flat { d: 1.0 },
            ToolShape::Bull { d: 2.0, r: 0.3 },
        ];
        for (seed, tool) in tools.iter().enumerate() {
            let hg = spiky(seed as u64, 17, 13);
            for axis in [Axis::X, Axis::Y] {
                let cover = Cover {
                    ax: (axis == Axis::X) as usize,
                    ay: (axis == Axis::Y) as usize,
                    slack: 0.0,
                };
                let grid = cl_grid(&hg, tool, cover);
                let sampler = ExactSampler {
                    hg: &hg,
                    tool: *tool,
                    axis,
                    slack: 0.0,
                    eps: 5e-4,
                    lift: 5e-4,
                    max_depth: 4,
                    grid: Some(&grid),
                    top: 10.0,
                };
                let mut all = SampleStats::default();
                for line in [0, 5, 12] {
                    let (v, st) = sampler.line(line, |_, _| true);
                    all.add(&st);
                    assert!(v.windows(2).all(|w| w[0].t < w[1].t));
                    for w in v.windows(2) {
                        for k in 0..=8 {
                            let f = k as f64 / 8.0;
                            let t = w[0].t + f * (w[1].t - w[0].t);
                            let z = w[0].z + f * (w[1].z - w[0].z);
                            let (x, y) = line_xy(&hg, axis, line, t);
                            let low = sampled_drop(&hg, tool, x, y, 8);
                            assert!(
                                z >= low - 1e-9,
                                "{tool} {axis:?} line {line} t {t}: {z} < {low}"
                            );
                        }
                    }
                    // Tight: each node sample within the bounds' tolerances of the grid value
                    // or below it (the grid is a valid but looser bound).
                    for s in v.iter().filter(|s| s.t.fract() == 0.0) {
                        let (c, r) = match axis {
                            Axis::X => (s.t as usize, line),
                            Axis::Y => (line, s.t as usize),
                        };
                        assert!(s.z <= grid.at(c, r) + 5e-4 + 2.0 * all.max_lift + 1e-9);
                    }
                }
                // The spikes and the ridge make the search split and lift somewhere.
                assert!(all.splits + all.lifts > 0, "{tool} {axis:?}: {all:?}");
                assert!(all.searched_moves > 0 && all.samples >= 3 * hg.width.min(hg.height));
            }
        }
    }

    #[test]
    fn mask_dilation() {
        let mut m = vec![false; 25];
        m[12] = true;
        let d = dilate_mask(&m, 5, 5, 1);
        assert_eq!(d.iter().filter(|&&b| b).count(), 9);
        assert!(d[6] && d[18] && !d[0]);
    }
}
