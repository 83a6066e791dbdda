//! f32 heights for the CL dilation, rounded so the result stays conservative.
//!
//! Heights become f32 offsets from a per-grid reference `h_ref` (the middle of the cell
//! range), each rounded *up*; penalties are rounded *down*. With `A = max |a|` over the
//! offsets, `S = max se` and `H = max |c|` over the heights (mm):
//!
//! - each offset `a ≥ fl64(c − h_ref) ≥ (c − h_ref) − 2⁻⁵³·2H`, each penalty `b ≤ se`;
//! - each f32 term `v = fl32(a − b) ≥ (a − b) − 2⁻²⁴·|a − b|`, and since the result `V` is the
//!   max of the terms (exact) one gets `a − b ≤ V + 2⁻²³·|V|` for every term (for `v ≥ 0`
//!   because `|v| ≤ V`, for `v < 0` because `v·(1 − 2⁻²⁴·…) ≤ V·(1 − 2⁻²⁴·…)`);
//! - the f64 reference term `fl64(c − se)` exceeds `c − se` by at most `2⁻⁵³·(H + S)`;
//! - mapping back, `fl64(fl64(V + h_ref) + L)` loses at most `2⁻⁵²·(|V| + H + L)`.
//!
//! So with the per-node lift `L(V) = 2⁻²²·|V| + 2⁻⁴⁸·(H + A + S + 1)` the result is never
//! below the f64 reference (the `+1` mm covers subnormal differences and the lift's own
//! rounding). Above the reference it is at most the rounding-up of `a` (≤ 2⁻²³·A), of `se`
//! (≤ 2⁻²³·S), one subtraction and the lift: below `2·M` with `M = 2⁻²²·(A + S) + 2⁻⁴⁸·(H + A
//! + S + 1)` ([`Narrow::margin`]), about 4·10⁻⁶ mm for heights within ±10 mm and a 3 mm
//! tool, and next to nothing where the tool sits at the reference height (`V ≈ 0`).

use super::Cells;
use rayon::prelude::*;

/// The next f32 above `a` (`f32::next_up`, which is newer than the crate's MSRV).
#[inline]
fn next_up(a: f32) -> f32 {
    if a.is_nan() || a == f32::INFINITY {
        a
    } else if a == 0.0 {
        f32::from_bits(1)
    } else if a > 0.0 {
        f32::from_bits(a.to_bits() + 1)
    } else {
        f32::from_bits(a.to_bits() - 1)
    }
}

/// `x` rounded up to f32 (never below `x`).
#[inline]
pub(crate) fn up32(x: f64) -> f32 {
    let a = x as f32;
    if (a as f64) < x {
        next_up(a)
    } else {
        a
    }
}

/// `x` rounded down to f32 (never above `x`).
#[inline]
pub(crate) fn down32(x: f64) -> f32 {
    let a = x as f32;
    if (a as f64) > x {
        -next_up(-a)
    } else {
        a
    }
}

/// The padded cell grid as rounded-up f32 offsets from `h_ref`.
pub(crate) struct Narrow {
    pub m: Vec<f32>,
    pub h_ref: f64,
    /// Largest |offset| (A) and |height| (H), mm.
    pub a_max: f64,
    pub h_max: f64,
}

impl Narrow {
    /// `None` if some height is not finite (the f64 path then handles it).
    pub fn new(cells: &Cells) -> Option<Narrow> {
        let (lo, hi) = cells
            .m
            .par_iter()
            .fold(
                || (cells.outside, cells.outside),
                |(lo, hi), &c| (lo.min(c), hi.max(c)),
            )
            .reduce(
                || (cells.outside, cells.outside),
                |a, b| (a.0.min(b.0), a.1.max(b.1)),
            );
        if !(lo.is_finite() && hi.is_finite()) || cells.m.iter().any(|c| c.is_nan()) {
            return None;
        }
        let h_ref = 0.5 * (lo + hi);
        let m: Vec<f32> = cells.m.par_iter().map(|&c| up32(c - h_ref)).collect();
        let a_max = m
            .par_iter()
            .map(|&a| (a as f64).abs())
            .reduce(|| 0.0, f64::max);
        if !a_max.is_finite() {
            return None;
        }
        Some(Narrow {
            m,
            h_ref,
            a_max,
            h_max: lo.abs().max(hi.abs()),
        })
    }

    /// The constant part of the lift, `2⁻⁴⁸·(H + A + S + 1)`, for penalties up to `s_max`.
    pub fn lift0(&self, s_max: f64) -> f64 {
        2f64.powi(-48) * (self.h_max + self.a_max + s_max + 1.0)
    }

    /// The f64 height of an f32 result `v`, lifted by `L(v)` (see the module doc).
    #[inline]
    pub fn widen(&self, v: f32, lift0: f64) -> f64 {
        let v = v as f64;
        (v + self.h_ref) + (2f64.powi(-22) * v.abs() + lift0)
    }

    /// `M`: the largest lift, half the bound on the excess over the f64 result.
    pub fn margin(&self, s_max: f64) -> f64 {
        2f64.powi(-22) * (self.a_max + s_max) + self.lift0(s_max)
    }
}
