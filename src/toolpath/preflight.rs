//! What the inputs alone decide, checked before any cutter-location work: the settings, the
//! tool against the stock, the stock and the retract height against the machine's travel,
//! the tolerance split, and the smallest tolerance whose scallop share the node spacing can
//! meet. Each refusal carries the value that would pass, so the caller can say how to fix it.

use super::placement::HeightGrid;

const AXES: [char; 3] = ['X', 'Y', 'Z'];
use super::raster::{scallop_height, slope_across, Axis};
use super::tool::Tool;
use super::{Direction, Stepover, ToolpathError, ToolpathSettings};

fn positive(name: &str, v: f64) -> Result<(), ToolpathError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ToolpathError::Setting(format!(
            "{name} must be finite and > 0, got {v}"
        )))
    }
}

pub(super) fn validate_settings(s: &ToolpathSettings) -> Result<(), ToolpathError> {
    s.tool.validate()?;
    positive("tolerance", s.tolerance)?;
    for (name, v) in [("link_max", s.link_max), ("floor_margin", s.floor_margin)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(ToolpathError::Setting(format!(
                "{name} must be finite and ≥ 0, got {v}"
            )));
        }
    }
    if !(0.0..0.9).contains(&s.simplify_share) {
        return Err(ToolpathError::Setting(format!(
            "simplify_share must be in [0, 0.9), got {}",
            s.simplify_share
        )));
    }
    if !(s.max_slope_deg > 0.0 && s.max_slope_deg < 89.0) {
        return Err(ToolpathError::Setting(format!(
            "max_slope_deg must be in (0, 89), got {}",
            s.max_slope_deg
        )));
    }
    if let Direction::Both { contact_deg } = s.direction {
        if !(contact_deg > 0.0 && contact_deg < 89.0) {
            return Err(ToolpathError::Setting(format!(
                "contact angle must be in (0, 89) degrees, got {contact_deg}"
            )));
        }
    }
    if let Stepover::Given(v) = s.stepover {
        positive("stepover", v)?;
    }
    if !(1..=8).contains(&s.refine) {
        return Err(ToolpathError::Setting(format!(
            "refine must be 1…8, got {}",
            s.refine
        )));
    }
    if !(s.dwell.is_finite() && s.dwell >= 0.0) {
        return Err(ToolpathError::Setting(format!(
            "dwell must be ≥ 0, got {}",
            s.dwell
        )));
    }
    if let Some(r) = &s.rough {
        r.tool.validate()?;
        positive("rough stepdown", r.stepdown)?;
        if !(r.allowance.is_finite() && r.allowance >= 0.0) {
            return Err(ToolpathError::Setting(format!(
                "rough allowance must be ≥ 0, got {}",
                r.allowance
            )));
        }
        if let Some(v) = r.stepover {
            positive("rough stepover", v)?;
        }
        let depth = s.stock.max[2] - s.stock.min[2];
        if depth / r.stepdown > 10_000.0 {
            return Err(ToolpathError::Setting(format!(
                "rough stepdown {} gives more than 10000 levels in {depth} mm of stock",
                r.stepdown
            )));
        }
        if r.stepdown > r.tool.flute_length {
            return Err(ToolpathError::Setting(format!(
                "rough stepdown {} exceeds the flute length {}",
                r.stepdown, r.tool.flute_length
            )));
        }
    }
    for (a, (&lo, &hi)) in s
        .machine
        .envelope
        .min
        .iter()
        .zip(&s.machine.envelope.max)
        .enumerate()
    {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return Err(ToolpathError::Setting(format!(
                "machine envelope axis {a}: min {lo} > max {hi}"
            )));
        }
    }
    for a in 0..3 {
        positive("machine max rate", s.machine.max_rate[a])?;
        positive("machine acceleration", s.machine.accel[a])?;
    }
    positive("junction deviation", s.machine.junction_deviation)?;
    Ok(())
}

pub(super) fn check_fits(
    which: &'static str,
    t: &Tool,
    s: &ToolpathSettings,
) -> Result<(), ToolpathError> {
    let (w, d) = (
        s.stock.max[0] - s.stock.min[0],
        s.stock.max[1] - s.stock.min[1],
    );
    if t.shape.diameter() > w.min(d) {
        return Err(ToolpathError::ToolTooBig {
            which,
            diameter: t.shape.diameter(),
            width: w,
            depth: d,
        });
    }
    Ok(())
}

/// Room kept between the stock top and the top of the Z travel for the retracts, mm.
pub const RETRACT_ROOM: f64 = 1.0;

/// Feed moves stay inside the stock's XY box and above its bottom, and rapids retract above
/// its top: the stock box, with room above it, must lie inside the travel.
pub(super) fn check_travel(s: &ToolpathSettings) -> Result<(), ToolpathError> {
    let (st, env) = (&s.stock, &s.machine.envelope);
    let size = [0, 1, 2].map(|a| st.max[a] - st.min[a]);
    for (a, &axis) in AXES.iter().enumerate() {
        let hi = if a == 2 {
            st.max[2] + RETRACT_ROOM
        } else {
            st.max[a]
        };
        if st.min[a] < env.min[a] - 1e-9 || hi > env.max[a] + 1e-9 {
            return Err(ToolpathError::StockOutsideTravel {
                axis,
                lo: st.min[a],
                hi,
                travel_lo: env.min[a],
                travel_hi: env.max[a],
                size,
            });
        }
    }
    if let Some(z) = s.safe_z {
        if z > env.max[2] + 1e-9 {
            return Err(ToolpathError::Setting(format!(
                "safe Z {z} is above the top of the Z travel {}",
                env.max[2]
            )));
        }
    }
    Ok(())
}

/// Every node with material above it (below the stock top) lies inside the stock: within its
/// XY box and at or above its bottom.
pub(super) fn check_stock_box(hg: &HeightGrid, s: &ToolpathSettings) -> Result<(), ToolpathError> {
    let st = &s.stock;
    let top = st.top();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for r in 0..hg.height {
        for c in 0..hg.width {
            let z = hg.at(c, r);
            if z >= top {
                continue;
            }
            let (x, y) = hg.node_xy(c as f64, r as f64);
            for (a, v) in [x, y, z].into_iter().enumerate() {
                lo[a] = lo[a].min(v);
                hi[a] = hi[a].max(v);
            }
        }
    }
    if !lo[0].is_finite() {
        return Ok(());
    }
    hi[2] = top;
    for a in 0..3 {
        if lo[a] < st.min[a] - 1e-9 || hi[a] > st.max[a] + 1e-9 {
            return Err(ToolpathError::SurfaceOutsideStock {
                axis: AXES[a],
                lo: lo[a],
                hi: hi[a],
                stock_lo: st.min[a],
                stock_hi: st.max[a],
            });
        }
    }
    Ok(())
}

/// Decimals so that the quantum is at most half the tolerance.
pub fn decimals_for(tol: f64) -> u32 {
    let mut d = 0;
    while 10f64.powi(-(d as i32)) > tol / 2.0 && d < 6 {
        d += 1;
    }
    d
}

/// The tolerance split: `tolerance = scallop + simplify + cl_eps + quantum` (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Split {
    pub decimals: u32,
    pub quantum: f64,
    /// The exact CL samples' share: they lie at most `¾·cl_eps` above the exact CL (point
    /// bound plus a lift on each side, ¼ each); taken from the simplification's share, or
    /// from the scallop's when the simplification has less.
    pub cl_eps: f64,
    pub simplify: f64,
    pub scallop: f64,
}

pub(super) fn split(tolerance: f64, simplify_share: f64) -> Split {
    let decimals = decimals_for(tolerance);
    let quantum = 10f64.powi(-(decimals as i32));
    let cl_eps = 0.05 * tolerance;
    let simplify = (simplify_share * tolerance - cl_eps).max(0.0);
    Split {
        decimals,
        quantum,
        cl_eps,
        simplify,
        scallop: tolerance - simplify - cl_eps - quantum,
    }
}

/// The smallest tolerance whose scallop share (with `simplify_share` of it for
/// simplification and its own Z quantum) is at least `scallop`.
pub fn tolerance_for_scallop(scallop: f64, simplify_share: f64) -> f64 {
    let f = simplify_share.max(0.05);
    (0..=6)
        .map(|d| {
            let q = 10f64.powi(-d);
            (d, (scallop + q) / (1.0 - f))
        })
        .find(|&(d, t)| decimals_for(t) == d as u32)
        .map_or(scallop / (1.0 - f) + 1e-6, |(_, t)| t)
}

/// The largest scallop the planner can predict on `hg`: lines at least one node apart (or
/// the given stepover's whole number of nodes), on slopes up to the cap.
pub(super) fn worst_scallop(hg: &HeightGrid, s: &ToolpathSettings) -> f64 {
    let cap = s.max_slope_deg.to_radians();
    let alpha = slope_across(hg, Axis::X)
        .into_iter()
        .chain(slope_across(hg, Axis::Y))
        .fold(0.0f64, f64::max)
        .min(cap);
    let g = hg.spacing;
    let spacing = match s.stepover {
        Stepover::Given(v) => (v / g + 1e-9).floor().max(1.0) * g,
        Stepover::Scallop => g,
    };
    scallop_height(&s.tool.shape, spacing, alpha)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tolerance_for_scallop_leaves_the_scallop() {
        for sc in [0.005, 0.01, 0.02, 0.05, 0.1, 0.231] {
            let t = tolerance_for_scallop(sc, 0.25);
            let sp = split(t, 0.25);
            assert!((sp.scallop - sc).abs() < 1e-12, "{sc}: {t} {sp:?}");
        }
        assert!((tolerance_for_scallop(0.02, 0.25) - 0.04).abs() < 1e-12);
    }
}
