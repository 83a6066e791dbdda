//! Bounds of every motion before anything is streamed: each end point against the machine
//! travel, each cutting move (G1/G2/G3) against the stock when the stock is known.
//!
//! Targets come from GRBL's own parser (`parse_block`) and the protocol crate's modal state
//! (units, distance mode, plane, motion mode). Straight moves and boxes are convex, so end
//! points check whole lines; an arc is checked by the box of its whole circle (for `R` arcs,
//! a box of twice the radius around the start), which may refuse a legal arc but never
//! passes an illegal one. Moves whose target the daemon cannot know (G28, G30, G92, G10)
//! are refused. Before a program's first move on an axis its position is unknown and that
//! axis is not checked: the mill's soft limits stay the last guard.
//!
//! Work coordinates are taken to equal machine coordinates (work offset 0): the envelope is
//! GRBL's `−$13x … 0` for a machine homed at the positive end. A resumed job whose program a
//! render job planned is checked against that job's stock too (`planning::planned_stock`).

use isomill_protocol::block::AxisCommand;
use isomill_protocol::{parse_block, Distance, ModalState, MotionMode, NonModal, Plane};
use thiserror::Error;

use crate::toolpath::{MachineEnvelope, Stock};

const AXES: [char; 3] = ['X', 'Y', 'Z'];
const EPS: f64 = 1e-6;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum BoundsError {
    #[error("{file}: line {line}: {axis} {value:.4} leaves the {limit} ({bound:.4})")]
    Outside {
        file: String,
        line: u64,
        axis: char,
        value: f64,
        limit: &'static str,
        bound: f64,
    },
    #[error("{file}: line {line}: {what}: the daemon cannot know where this moves, so it is not allowed in a job")]
    Unknown {
        file: String,
        line: u64,
        what: &'static str,
    },
}

/// Checks `lines` (file line number, code without comments) from a mill fresh out of reset.
/// Returns the tool position (work coordinates, mm; NaN while unknown) after each line.
pub fn check(
    lines: &[(u64, String)],
    file: &str,
    env: &MachineEnvelope,
    stock: Option<&Stock>,
) -> Result<Vec<[f64; 3]>, BoundsError> {
    let mut modal = ModalState::default();
    let mut pos = [f64::NAN; 3];
    let mut trace = Vec::with_capacity(lines.len());
    for (n, code) in lines {
        trace.push(pos);
        // The checking stage already refused lines GRBL would not parse.
        let Ok(b) = parse_block(code) else { continue };
        let unknown = |what| BoundsError::Unknown {
            file: file.into(),
            line: *n,
            what,
        };
        let g53 = match b.non_modal {
            Some(NonModal::GoHome0 | NonModal::GoHome1) => return Err(unknown("G28/G30")),
            Some(NonModal::SetCoordinateOffset) => return Err(unknown("G92")),
            Some(NonModal::SetCoordinateData) => return Err(unknown("G10")),
            Some(NonModal::AbsoluteOverride) => true,
            _ => false,
        };
        modal.apply(&b);
        if b.jog
            || !b.has_axis_words()
            || matches!(
                b.axis_command,
                AxisCommand::NonModal | AxisCommand::ToolLengthOffset
            )
        {
            continue;
        }
        let scale = modal.units.scale();
        let start = pos;
        trace.pop();
        for a in 0..3 {
            if let Some(v) = b.xyz[a] {
                let v = v * scale;
                pos[a] = if modal.distance == Distance::Incremental && !g53 {
                    start[a] + v
                } else {
                    v
                };
            }
        }
        let feed = !matches!(modal.motion, MotionMode::Rapid) && !g53;
        let mut points = vec![pos];
        if matches!(modal.motion, MotionMode::ArcCw | MotionMode::ArcCcw) {
            points.extend(arc_box(&b, &modal, start, pos, scale));
        }
        let outside = |a: usize, v: f64, limit: &'static str, bound: f64| BoundsError::Outside {
            file: file.into(),
            line: *n,
            axis: AXES[a],
            value: v,
            limit,
            bound,
        };
        for p in &points {
            for (a, &v) in p.iter().enumerate() {
                if v.is_nan() {
                    continue;
                }
                if v < env.min[a] - EPS {
                    return Err(outside(a, v, "machine travel", env.min[a]));
                }
                if v > env.max[a] + EPS {
                    return Err(outside(a, v, "machine travel", env.max[a]));
                }
                if let (true, Some(s)) = (feed, stock) {
                    if v < s.min[a] - EPS {
                        return Err(outside(a, v, "stock", s.min[a]));
                    }
                    if a < 2 && v > s.max[a] + EPS {
                        return Err(outside(a, v, "stock", s.max[a]));
                    }
                }
            }
        }
        trace.push(pos);
    }
    Ok(trace)
}

/// Corners of a box holding the whole circle of an arc (in its plane; the third axis is
/// linear between the end points, which are checked already).
fn arc_box(
    b: &isomill_protocol::Block,
    m: &ModalState,
    start: [f64; 3],
    end: [f64; 3],
    scale: f64,
) -> Vec<[f64; 3]> {
    let (i, j, _) = match m.plane {
        Plane::XY => (0, 1, 2),
        Plane::ZX => (2, 0, 1),
        Plane::YZ => (1, 2, 0),
    };
    let (centre, reach) = match b.r {
        Some(r) => ([start[i], start[j]], 2.0 * r.abs() * scale),
        None => {
            let c = [
                start[i] + b.ijk[i].unwrap_or(0.0) * scale,
                start[j] + b.ijk[j].unwrap_or(0.0) * scale,
            ];
            (c, (start[i] - c[0]).hypot(start[j] - c[1]))
        }
    };
    let mut out = Vec::new();
    for (di, dj) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
        let mut p = end;
        p[i] = centre[0] + di * reach;
        p[j] = centre[1] + dj * reach;
        out.push(p);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(text: &str) -> Vec<(u64, String)> {
        text.lines()
            .enumerate()
            .map(|(i, l)| (i as u64 + 1, l.to_string()))
            .collect()
    }

    fn env() -> MachineEnvelope {
        MachineEnvelope::from_grbl([100.0, 100.0, 50.0], [0.0; 3])
    }

    #[test]
    fn travel_and_stock() {
        let stock = Stock::new([-40.0, -40.0, -20.0], [0.0, 0.0, 0.0]).unwrap();
        let ok = "G21 G90\nG0 Z-1\nG0 X-10 Y-10\nG1 Z-5 F300\nG1 X-30\nG0 Z-1\n";
        check(&lines(ok), "a.nc", &env(), Some(&stock)).unwrap();
        let cases = [
            ("G0 X-10\nG0 X-101\n", 2, 'X', "machine travel"),
            ("G0 Z-1\nG0 Z1\n", 2, 'Z', "machine travel"),
            ("G0 X-10 Y-10\nG1 X-45 F100\n", 2, 'X', "stock"),
            ("G0 X-10 Y-10 Z-1\nG1 Z-21 F100\n", 2, 'Z', "stock"),
            ("G0 X-10\nG91\nG0 X-60\nG0 X-60\n", 4, 'X', "machine travel"),
            ("G20\nG0 X-4\n", 2, 'X', "machine travel"),
            (
                "G0 X-20 Y-20 Z-1\nG2 X-20 Y-20 I-15 J0 F100\n",
                2,
                'X',
                "stock",
            ),
        ];
        for (text, line, axis, limit) in cases {
            match check(&lines(text), "a.nc", &env(), Some(&stock)) {
                Err(BoundsError::Outside {
                    line: l,
                    axis: x,
                    limit: lim,
                    ..
                }) => assert_eq!((l, x, lim), (line, axis, limit), "{text:?}"),
                other => panic!("{text:?}: {other:?}"),
            }
        }
        // Rapids only need the travel.
        check(&lines("G0 X-45 Y-10\n"), "a.nc", &env(), Some(&stock)).unwrap();
        assert!(matches!(
            check(&lines("G0 X-1\nG28\n"), "a.nc", &env(), None),
            Err(BoundsError::Unknown { line: 2, .. })
        ));
        // G53 is machine coordinates even in G91.
        check(&lines("G91\nG53 G0 X-99\n"), "a.nc", &env(), None).unwrap();
    }
}
