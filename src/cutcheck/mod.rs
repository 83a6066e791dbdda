//! Checking a cut against the depth-map it was planned from, in machine coordinates.
//!
//! The **target** is the planner's own ([`crate::toolpath::target_surface`]): bilinear between pixel
//! centres, placed by the settings' placement. Only the rectangle spanned by the pixel centres
//! is compared; beyond it (the depth-map does not say what the surface is) cells are ignored.
//!
//! **Where the tool can reach.** A tool of radius R cannot enter a hollow narrower than itself,
//! so material left there is not a toolpath error. The reachable surface is the envelope of the
//! tool riding the exact drop-cutter surface of the target ([`exact_cl`], dense sampling):
//! `E(u, v) = min over nodes (x, y) within R of cl(x, y) + f(|(u, v) − (x, y)|)`.
//! A node is *reachable* when `E − S ≤ tolerance`. A point between nodes is reachable when
//! the four nodes around it are. The planner's own CL surface is deliberately not used: its
//! conservative bounds (cell-max, raster cover) are part of what the excess measures.
//! Gouges are measured everywhere on the target; excess only where reachable.
//!
//! [`stream`] runs a program through the protocol's streamer into the simulated mill, in
//! memory or over its pseudo-terminal.

pub mod picture;
pub mod stream;

use isomill_sim::stock::HeightField;
use isomill_sim::verify::{compare, Target, VerifyReport};

use crate::depthmap::DepthMap;
use crate::toolpath::cls::sampled_drop;
use crate::toolpath::{
    target_surface, HeightGrid, Placement, ToolShape, ToolpathError, ToolpathSettings,
};

/// The placed target of a depth-map with its reachable-node mask.
#[derive(Debug, Clone)]
pub struct CutTarget {
    pub placement: Placement,
    pub grid: HeightGrid,
    /// Per node (grid layout): the finishing tool riding its CL surface touches the target
    /// within `reach_tolerance`.
    pub reach: Vec<bool>,
    pub reach_tolerance: f64,
}

/// What [`CutTarget::check`] measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CutCheck {
    /// Over the whole target rectangle: gouges (and the unrestricted excess figures).
    pub all: VerifyReport,
    /// Over the reachable part only: the excess figures that judge the toolpath.
    pub reachable: VerifyReport,
    /// Share of the compared cells that are reachable.
    pub reachable_fraction: f64,
}

impl CutTarget {
    /// Builds the target and the reach mask for the finishing pass `s` describes.
    pub fn new(dm: &DepthMap, s: &ToolpathSettings) -> Result<CutTarget, ToolpathError> {
        let (placement, grid) = target_surface(dm, s)?;
        let reach_tolerance = s.tolerance;
        let reach = reach_mask(&grid, s, reach_tolerance);
        Ok(CutTarget {
            placement,
            grid,
            reach,
            reach_tolerance,
        })
    }

    /// The target height at machine (x, y), `None` beyond the pixel-centre rectangle.
    pub fn height(&self, x: f64, y: f64) -> Option<f64> {
        self.cell_at(x, y).map(|_| self.grid.sample(x, y))
    }

    /// The target height where the tool can reach, `None` elsewhere.
    pub fn reachable_height(&self, x: f64, y: f64) -> Option<f64> {
        let (c, r) = self.cell_at(x, y)?;
        let w = self.grid.width;
        let ok = [(c, r), (c + 1, r), (c, r + 1), (c + 1, r + 1)]
            .iter()
            .all(|&(a, b)| self.reach[b * w + a]);
        ok.then(|| self.grid.sample(x, y))
    }

    /// The grid cell (lower-index corner node) holding (x, y), if inside the rectangle.
    fn cell_at(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let g = &self.grid;
        let u = (x - g.x0) / g.spacing;
        let v = (g.y0 - y) / g.spacing;
        let (wm, hm) = ((g.width - 1) as f64, (g.height - 1) as f64);
        if !(u >= 0.0 && u <= wm && v >= 0.0 && v <= hm) {
            return None;
        }
        Some((
            (u.floor() as usize).min(g.width - 2),
            (v.floor() as usize).min(g.height - 2),
        ))
    }

    /// Compares a cut: gouges over the whole target, excess over the reachable part.
    pub fn check(&self, cut: &HeightField, tolerance: f64) -> (CutCheck, Vec<f64>) {
        let all_t = Full(self);
        let reach_t = Reach(self);
        let (all, dev) = compare(cut, &all_t, tolerance);
        let (reachable, _) = compare(cut, &reach_t, tolerance);
        let reachable_fraction = if all.cells_compared > 0 {
            reachable.cells_compared as f64 / all.cells_compared as f64
        } else {
            0.0
        };
        (
            CutCheck {
                all,
                reachable,
                reachable_fraction,
            },
            dev,
        )
    }

    /// Share of nodes that are reachable.
    pub fn reach_fraction(&self) -> f64 {
        self.reach.iter().filter(|&&b| b).count() as f64 / self.reach.len().max(1) as f64
    }
}

/// The whole target rectangle as a sim [`Target`].
pub struct Full<'a>(pub &'a CutTarget);
/// The reachable part as a sim [`Target`].
pub struct Reach<'a>(pub &'a CutTarget);

impl Target for Full<'_> {
    fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        self.0.height(x, y)
    }
}

impl Target for Reach<'_> {
    fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        self.0.reachable_height(x, y)
    }
}

/// The exact drop-cutter height at every node, from below by dense sampling of the target
/// (samples at most [`SAMPLE_MM`] apart: the ball between samples sits at most
/// `R − √(R² − (step/√2)²)` ≈ 1 µm for a 3 mm ball too low).
pub fn exact_cl(hg: &HeightGrid, tool: &ToolShape) -> Vec<f64> {
    use rayon::prelude::*;
    let n = (hg.spacing / SAMPLE_MM).ceil().max(1.0) as usize;
    (0..hg.width * hg.height)
        .into_par_iter()
        .map(|i| {
            let (x, y) = hg.node_xy((i % hg.width) as f64, (i / hg.width) as f64);
            sampled_drop(hg, tool, x, y, n)
        })
        .collect()
}

/// Largest distance between target samples of [`exact_cl`], mm.
pub const SAMPLE_MM: f64 = 0.05;

/// Reachable nodes: the envelope of the tool riding the exact drop-cutter surface is within
/// `tol` of the target.
fn reach_mask(hg: &HeightGrid, s: &ToolpathSettings, tol: f64) -> Vec<bool> {
    use rayon::prelude::*;
    let cl = exact_cl(hg, &s.tool.shape);
    let shape: ToolShape = s.tool.shape;
    let g = hg.spacing;
    let k = (shape.radius() / g).floor() as isize;
    let (w, h) = (hg.width as isize, hg.height as isize);
    let offsets: Vec<(isize, isize, f64)> = (-k..=k)
        .flat_map(|dy| (-k..=k).map(move |dx| (dx, dy)))
        .filter_map(|(dx, dy)| {
            let p = shape.profile(g * ((dx * dx + dy * dy) as f64).sqrt());
            p.is_finite().then_some((dx, dy, p))
        })
        .collect();
    (0..hg.width * hg.height)
        .into_par_iter()
        .map(|i| {
            let (c, r) = ((i % hg.width) as isize, (i / hg.width) as isize);
            let mut env = f64::INFINITY;
            for &(dx, dy, p) in &offsets {
                let (x, y) = (c + dx, r + dy);
                if x >= 0 && y >= 0 && x < w && y < h {
                    env = env.min(cl[(y * w + x) as usize] + p);
                }
            }
            env - hg.h[i] <= tol
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::toolpath::{Stock, Tool};

    fn dm(w: usize, h: usize, z: impl Fn(usize, usize) -> f32) -> DepthMap {
        DepthMap::looking_down(w, h, 0.25, z)
    }

    #[test]
    fn a_narrow_slot_is_unreachable_and_the_flat_is_reachable() {
        // 20 × 20 mm flat at depth 1 with a 1 mm wide, 2 mm deep slot along Y at x = 10.
        let d = dm(
            81,
            81,
            |c, _| if (38..=42).contains(&c) { 3.0 } else { 1.0 },
        );
        let st = Stock::new([0.0, 0.0, -10.0], [20.0, 20.0, 0.0]).unwrap();
        let s = ToolpathSettings::new(st, Tool::new(ToolShape::Ball { d: 3.0 }));
        let t = CutTarget::new(&d, &s).unwrap();
        let (x0, y0) = (t.grid.x0, t.grid.y0);
        assert!(t.reachable_height(x0 + 5.0, y0 - 10.0).is_some());
        assert!(t.reachable_height(x0 + 10.0, y0 - 10.0).is_none());
        assert!(t.height(x0 + 10.0, y0 - 10.0).is_some());
        // Beyond the pixel-centre rectangle nothing is compared.
        assert!(t.height(x0 - 0.1, y0).is_none() && t.height(x0, y0 + 0.1).is_none());
        let f = t.reach_fraction();
        assert!(f > 0.8 && f < 0.99, "{f}");
    }

    #[test]
    fn rows_follow_machine_y() {
        // Depth grows with the row: row 0 (top of the image) is the highest, at the largest Y.
        let d = dm(21, 21, |_, r| r as f32 * 0.1);
        let st = Stock::new([0.0, 0.0, -10.0], [5.0, 5.0, 0.0]).unwrap();
        let s = ToolpathSettings::new(st, Tool::new(ToolShape::Ball { d: 3.0 }));
        let t = CutTarget::new(&d, &s).unwrap();
        let top = t.height(2.5, t.grid.y0).unwrap();
        let bottom = t.height(2.5, t.grid.y0 - 5.0).unwrap();
        assert!((top - 0.0).abs() < 1e-9 && (bottom - -2.0).abs() < 1e-6);
    }
}
