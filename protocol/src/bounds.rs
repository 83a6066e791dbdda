//! Bounds of every motion of a program before anything is sent: each end point against the
//! machine travel, each cutting move (G1/G2/G3 outside G53) against the stock when the stock
//! is known, both in machine coordinates as the [`reader`](crate::reader) places them.
//!
//! Straight moves and boxes are convex, so end points check whole lines; an arc is checked
//! by the box of its whole circle, which may refuse a legal arc but never passes an illegal
//! one. The stock's top is not a limit (the tool comes from above); its bottom and sides are.
//!
//! From an unknown start position an axis's position is unknown until the program's first
//! absolute move on it; until then the span of its moves (largest less smallest, relative to
//! the unknown start) must still fit in the travel.

use thiserror::Error;

use crate::aabb::Aabb;
use crate::modal::MotionMode;
use crate::reader::{Precision, ReadError, Reader, Start};

const AXES: [char; 3] = ['X', 'Y', 'Z'];
/// GRBL's words are f32: a value on a bound may read a few 1e-7 mm beyond it.
pub const EPS: f64 = 1e-6;
/// Slack for words read as written (f64): float rounding of the offsets' sums only.
pub const EPS_WRITTEN: f64 = 1e-9;

/// The first motion the check refuses.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Violation {
    #[error(
        "line {line}: {axis} {value:.4} in machine coordinates{} leaves the {limit} \
         ({bound:.4}) by {:.4} mm",
        offset_text(*value, *offset), (value - bound).abs()
    )]
    Outside {
        line: u64,
        axis: char,
        /// Machine coordinate.
        value: f64,
        /// Machine less work coordinate (the offsets in force), 0 for G53.
        offset: f64,
        /// `"machine travel"` or `"stock"`.
        limit: &'static str,
        bound: f64,
    },
    #[error(
        "line {line}: {what}: a sender cannot know where this moves, so it is not allowed in a job"
    )]
    Unknown { line: u64, what: &'static str },
    #[error(
        "line {line}: the moves on {axis} span {span:.4} mm from where the program starts, \
         more than the machine travel ({travel:.4} mm)"
    )]
    Span {
        line: u64,
        axis: char,
        span: f64,
        travel: f64,
    },
}

impl Violation {
    /// The file line refused.
    pub fn line(&self) -> u64 {
        match *self {
            Violation::Outside { line, .. }
            | Violation::Unknown { line, .. }
            | Violation::Span { line, .. } => line,
        }
    }
}

fn offset_text(value: f64, offset: f64) -> String {
    if offset.abs() < EPS {
        String::new()
    } else {
        format!(" (work {:.4} + offset {offset:.4})", value - offset)
    }
}

/// One program line's motion in machine coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// File line number.
    pub line: u64,
    /// Machine position after the line (NaN on an axis still unknown).
    pub to: [f64; 3],
    /// For an arc, a box holding its whole path.
    pub arc: Option<Aabb>,
}

/// What the check found: positions after each line in the program's own (work) coordinates,
/// and its steps in machine coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked {
    pub trace: Vec<[f64; 3]>,
    pub steps: Vec<Step>,
}

/// Checks `lines` (file line number, code) from `start` against the travel `env` and the
/// `stock`, both in machine coordinates, the words read as GRBL reads them. Lines GRBL would
/// not parse are passed over (the caller's syntax check refuses them), the position
/// unchanged.
pub fn check<'a>(
    lines: impl IntoIterator<Item = (u64, &'a str)>,
    env: &Aabb,
    stock: Option<&Aabb>,
    start: &Start,
) -> Result<Checked, Violation> {
    check_read(lines, env, stock, start, Precision::Grbl)
}

/// As [`check`], with the words read at `precision` ([`EPS`] of slack for GRBL's f32 words,
/// [`EPS_WRITTEN`] for the decimals as written).
pub fn check_read<'a>(
    lines: impl IntoIterator<Item = (u64, &'a str)>,
    env: &Aabb,
    stock: Option<&Aabb>,
    start: &Start,
    precision: Precision,
) -> Result<Checked, Violation> {
    let eps = match precision {
        Precision::Grbl => EPS,
        Precision::Written => EPS_WRITTEN,
    };
    let mut reader = Reader::with_precision(start.clone(), precision);
    // On an axis whose position is unknown: the range of positions relative to the start.
    let mut rel = [(0.0f64, 0.0f64); 3];
    let mut out = Checked {
        trace: Vec::new(),
        steps: Vec::new(),
    };
    for (n, code) in lines {
        let mut arc = None;
        match reader.read(n, code) {
            Err(ReadError::Parse(_)) => {}
            Err(ReadError::Unknown(what)) => return Err(Violation::Unknown { line: n, what }),
            Ok(l) => {
                if let Some(m) = l.motion {
                    let known = reader.known();
                    let cutting = !matches!(m.mode, MotionMode::Rapid) && !m.machine_coords;
                    let offset = if m.machine_coords { [0.0; 3] } else { l.offset };
                    let mut points = vec![m.to];
                    if let Some(b) = m.arc {
                        points.extend([b.min, b.max]);
                    }
                    arc = m.arc;
                    for p in &points {
                        for (a, &v) in p.iter().enumerate() {
                            if known[a] {
                                inside(n, a, v, offset[a], eps, env, stock.filter(|_| cutting))?;
                                continue;
                            }
                            rel[a] = (rel[a].0.min(v), rel[a].1.max(v));
                            let travel = env.max[a] - env.min[a];
                            if rel[a].1 - rel[a].0 > travel + eps {
                                return Err(Violation::Span {
                                    line: n,
                                    axis: AXES[a],
                                    span: rel[a].1 - rel[a].0,
                                    travel,
                                });
                            }
                        }
                    }
                }
            }
        }
        let to = reader.position();
        let offset = reader.offset();
        out.steps.push(Step { line: n, to, arc });
        out.trace.push(std::array::from_fn(|a| to[a] - offset[a]));
    }
    Ok(out)
}

/// One known coordinate against the travel and (for a cutting move) the stock's sides and
/// bottom.
fn inside(
    line: u64,
    a: usize,
    v: f64,
    offset: f64,
    eps: f64,
    env: &Aabb,
    stock: Option<&Aabb>,
) -> Result<(), Violation> {
    let outside = |limit, bound| Violation::Outside {
        line,
        axis: AXES[a],
        value: v,
        offset,
        limit,
        bound,
    };
    if v < env.min[a] - eps {
        return Err(outside("machine travel", env.min[a]));
    }
    if v > env.max[a] + eps {
        return Err(outside("machine travel", env.max[a]));
    }
    if let Some(s) = stock {
        if v < s.min[a] - eps {
            return Err(outside("stock", s.min[a]));
        }
        if a < 2 && v > s.max[a] + eps {
            return Err(outside("stock", s.max[a]));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slack_follows_the_precision_of_the_words() {
        let env = Aabb::from_grbl([100.0; 3], [0.0; 3]);
        let line = [(1, "G0 X0.0000005")];
        check(line, &env, None, &Start::fresh()).unwrap();
        let e = check_read(line, &env, None, &Start::fresh(), Precision::Written).unwrap_err();
        assert!(
            matches!(
                e,
                Violation::Outside {
                    line: 1,
                    axis: 'X',
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("machine travel"), "{e}");
    }
}
