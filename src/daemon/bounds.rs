//! Bounds of every motion before anything is streamed: each end point against the machine
//! travel, each cutting move (G1/G2/G3) against the stock when the stock is known, both in
//! MACHINE coordinates.
//!
//! Targets come from GRBL's own parser (`parse_block`) and the protocol crate's modal state
//! (units, distance mode, plane, motion mode, coordinate system). Machine = work + the active
//! G54…G59 offset + G92, plus the tool length offset on Z (GRBL's `WCO:`); G53 targets are
//! machine coordinates already. Straight moves and boxes are convex, so end points check
//! whole lines; an arc is checked by the box of its whole circle (for `R` arcs, a box of
//! twice the radius around the start), which may refuse a legal arc but never passes an
//! illegal one. Moves whose target the daemon cannot know (G28, G30, G92, G10) are refused.
//!
//! [`check_from`] starts from what the mill reported ([`Start::from_setup`]): its modal state,
//! offsets and machine position, so every position is known. [`check`] is the offline check
//! of a mill fresh out of reset with zero offsets and an unknown position: before a
//! program's first absolute move on an axis that axis's position is unknown, and then the
//! span of its moves (largest less smallest, relative to the unknown start) must still fit
//! in the travel. The envelope is GRBL's `−$13x … 0` for a machine homed at the positive
//! end. The stock of a render-planned program is in machine coordinates (it was planned
//! with work = machine) and is checked as such.

use isomill_protocol::block::AxisCommand;
use isomill_protocol::{parse_block, Distance, ModalState, MotionMode, NonModal, Plane};
use thiserror::Error;

use super::link::MillSetup;
use crate::toolpath::{MachineEnvelope, Stock};

const AXES: [char; 3] = ['X', 'Y', 'Z'];
const EPS: f64 = 1e-6;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum BoundsError {
    #[error(
        "{file}: line {line}: {axis} {value:.4} in machine coordinates{} leaves the {limit} \
         ({bound:.4}) by {:.4} mm",
        offset_text(*value, *offset), (value - bound).abs()
    )]
    Outside {
        file: String,
        line: u64,
        axis: char,
        /// Machine coordinate.
        value: f64,
        /// Machine less work coordinate (the offsets in force), 0 for G53.
        offset: f64,
        limit: &'static str,
        bound: f64,
    },
    #[error("{file}: line {line}: {what}: the daemon cannot know where this moves, so it is not allowed in a job")]
    Unknown {
        file: String,
        line: u64,
        what: &'static str,
    },
    #[error(
        "{file}: line {line}: the moves on {axis} span {span:.4} mm from where the program \
         starts, more than the machine travel ({travel:.4} mm)"
    )]
    Span {
        file: String,
        line: u64,
        axis: char,
        span: f64,
        travel: f64,
    },
}

fn offset_text(value: f64, offset: f64) -> String {
    if offset.abs() < EPS {
        String::new()
    } else {
        format!(" (work {:.4} + offset {offset:.4})", value - offset)
    }
}

/// Where a program starts: the parser state, the offsets in force and the machine position.
#[derive(Debug, Clone, PartialEq)]
pub struct Start {
    /// Includes the tool length offset in force (`tool_length_offset`, mm).
    pub modal: ModalState,
    /// G54…G59, machine mm.
    pub wcs: [[f64; 3]; 6],
    pub g92: [f64; 3],
    /// `None`: unknown (the offline check).
    pub position: Option<[f64; 3]>,
}

impl Start {
    /// A mill fresh out of reset with zero offsets, position unknown.
    pub fn fresh() -> Start {
        Start {
            modal: ModalState::default(),
            wcs: [[0.0; 3]; 6],
            g92: [0.0; 3],
            position: None,
        }
    }

    /// As the mill reported itself before the job.
    pub fn from_setup(s: &MillSetup) -> Result<Start, String> {
        let mut modal = ModalState::from_gc_words(&s.gc).map_err(|e| format!("$G: {e}"))?;
        modal.tool_length_offset = s.tlo;
        Ok(Start {
            modal,
            wcs: s.wcs,
            g92: s.g92,
            position: Some(s.mpos),
        })
    }

    /// Machine less work coordinates under `modal`.
    fn offset(&self, modal: &ModalState) -> [f64; 3] {
        let g5x = self.wcs[usize::from(modal.wcs).min(5)];
        let mut o = [0.0; 3];
        for a in 0..3 {
            o[a] = g5x[a] + self.g92[a];
        }
        o[2] += modal.tool_length_offset;
        o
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
    pub arc: Option<([f64; 3], [f64; 3])>,
}

/// What the check found: positions after each line, in the program's own (work)
/// coordinates for the resume lead-in, and in machine coordinates for the stream watch.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked {
    pub trace: Vec<[f64; 3]>,
    pub steps: Vec<Step>,
}

/// The offline check: `lines` (file line number, code without comments) from a mill fresh
/// out of reset, zero offsets. Returns the tool position (work coordinates, mm; NaN while
/// unknown) after each line.
pub fn check(
    lines: &[(u64, String)],
    file: &str,
    env: &MachineEnvelope,
    stock: Option<&Stock>,
) -> Result<Vec<[f64; 3]>, BoundsError> {
    check_from(lines, file, env, stock, &Start::fresh()).map(|c| c.trace)
}

/// Checks `lines` in machine coordinates from `start`.
pub fn check_from(
    lines: &[(u64, String)],
    file: &str,
    env: &MachineEnvelope,
    stock: Option<&Stock>,
    start: &Start,
) -> Result<Checked, BoundsError> {
    let mut modal = start.modal;
    // Machine position; on an axis not `known`, relative to the unknown start.
    let mut pos = start.position.unwrap_or([0.0; 3]);
    let mut known = [start.position.is_some(); 3];
    let mut rel = [(0.0f64, 0.0f64); 3];
    let mut out = Checked {
        trace: Vec::with_capacity(lines.len()),
        steps: Vec::with_capacity(lines.len()),
    };
    let shown = |pos: [f64; 3], known: [bool; 3]| -> [f64; 3] {
        std::array::from_fn(|a| if known[a] { pos[a] } else { f64::NAN })
    };
    for (n, code) in lines {
        // The checking stage already refused lines GRBL would not parse.
        let Ok(b) = parse_block(code) else {
            out.steps.push(Step {
                line: *n,
                to: shown(pos, known),
                arc: None,
            });
            let o = start.offset(&modal);
            out.trace
                .push(std::array::from_fn(|a| shown(pos, known)[a] - o[a]));
            continue;
        };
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
        let offset = start.offset(&modal);
        let moves = !(b.jog
            || !b.has_axis_words()
            || matches!(
                b.axis_command,
                AxisCommand::NonModal | AxisCommand::ToolLengthOffset
            ));
        let mut step = Step {
            line: *n,
            to: [0.0; 3],
            arc: None,
        };
        if moves {
            let scale = modal.units.scale();
            let from = pos;
            for a in 0..3 {
                if let Some(v) = b.xyz[a] {
                    let v = v * scale;
                    if modal.distance == Distance::Incremental && !g53 {
                        pos[a] = from[a] + v;
                    } else {
                        pos[a] = if g53 { v } else { v + offset[a] };
                        if !known[a] {
                            known[a] = true;
                            rel[a] = (0.0, 0.0);
                        }
                    }
                }
            }
            let feed = !matches!(modal.motion, MotionMode::Rapid) && !g53;
            let mut points = vec![pos];
            if matches!(modal.motion, MotionMode::ArcCw | MotionMode::ArcCcw) {
                let corners = arc_box(&b, &modal, from, pos, scale);
                let lo = std::array::from_fn(|a| {
                    corners.iter().map(|c| c[a]).fold(f64::INFINITY, f64::min)
                });
                let hi = std::array::from_fn(|a| {
                    corners
                        .iter()
                        .map(|c| c[a])
                        .fold(f64::NEG_INFINITY, f64::max)
                });
                step.arc = Some((lo, hi));
                points.extend(corners);
            }
            let outside =
                |a: usize, v: f64, limit: &'static str, bound: f64| BoundsError::Outside {
                    file: file.into(),
                    line: *n,
                    axis: AXES[a],
                    value: v,
                    offset: if g53 { 0.0 } else { offset[a] },
                    limit,
                    bound,
                };
            for p in &points {
                for (a, &v) in p.iter().enumerate() {
                    if !known[a] {
                        rel[a] = (rel[a].0.min(v), rel[a].1.max(v));
                        let travel = env.max[a] - env.min[a];
                        if rel[a].1 - rel[a].0 > travel + EPS {
                            return Err(BoundsError::Span {
                                file: file.into(),
                                line: *n,
                                axis: AXES[a],
                                span: rel[a].1 - rel[a].0,
                                travel,
                            });
                        }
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
        }
        step.to = shown(pos, known);
        out.steps.push(step);
        out.trace
            .push(std::array::from_fn(|a| step.to[a] - offset[a]));
    }
    Ok(out)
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

    fn outside(r: Result<Checked, BoundsError>) -> (u64, char, f64, f64) {
        match r {
            Err(BoundsError::Outside {
                line,
                axis,
                value,
                bound,
                ..
            }) => (line, axis, value, value - bound),
            other => panic!("{other:?}"),
        }
    }

    fn near(a: [f64; 3], b: [f64; 3]) {
        assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-5), "{a:?} != {b:?}");
    }

    fn at(position: [f64; 3]) -> Start {
        Start {
            position: Some(position),
            ..Start::fresh()
        }
    }

    #[test]
    fn work_offsets_are_checked_in_machine_coordinates() {
        let env = MachineEnvelope::from_grbl([200.0; 3], [0.0; 3]);
        let text = lines("G90 G0 Z-1\nG0 X-10\nG1 X-46.2 F300\n");
        check_from(&text, "a.nc", &env, None, &at([0.0; 3])).unwrap();
        // G10 L2 P1 X-180 on the mill: work X -46.2 is machine X -226.2.
        let mut g54 = at([-180.0, 0.0, 0.0]);
        g54.wcs[0] = [-180.0, 0.0, 0.0];
        let (line, axis, value, by) = outside(check_from(&text, "a.nc", &env, None, &g54));
        assert_eq!((line, axis), (3, 'X'));
        // GRBL's words are f32.
        assert!(
            (value + 226.2).abs() < 1e-5 && (by + 26.2).abs() < 1e-5,
            "{value} {by}"
        );
        let e = check_from(&text, "a.nc", &env, None, &g54)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 3") && e.contains("offset -180.0000") && e.contains("by 26.2000"),
            "{e}"
        );
        // G92 adds to it, the tool length offset moves Z.
        let mut g92 = at([0.0; 3]);
        g92.g92 = [0.0, 0.0, -199.5];
        assert_eq!(outside(check_from(&text, "a.nc", &env, None, &g92)).0, 1);
        let mut tlo = at([0.0; 3]);
        tlo.modal.tool_length_offset = 2.0;
        assert_eq!(outside(check_from(&text, "a.nc", &env, None, &tlo)).1, 'Z');
        // An offset that keeps the program inside: the steps are where the mill goes.
        let mut inside = at([0.0; 3]);
        inside.wcs[0] = [-100.0, -50.0, -20.0];
        let c = check_from(&text, "a.nc", &env, None, &inside).unwrap();
        near(c.steps[2].to, [-146.2, 0.0, -21.0]);
        near(c.trace[2], [-46.2, 50.0, -1.0]);
        // The program's own G55 selection uses the G55 offset the mill reported.
        let mut g55 = at([0.0; 3]);
        g55.wcs[1] = [-180.0, 0.0, 0.0];
        check_from(&text, "a.nc", &env, None, &g55).unwrap();
        let sel = lines("G55\nG0 X-46.2\n");
        assert_eq!(outside(check_from(&sel, "a.nc", &env, None, &g55)).0, 2);
        // G53 ignores every offset.
        let g53 = lines("G53 G0 X-199\n");
        check_from(&g53, "a.nc", &env, None, &g54).unwrap();
        // A stock in machine coordinates: the same program shifted by G54 leaves it.
        let stock = Stock::new([-50.0, -50.0, -30.0], [0.0; 3]).unwrap();
        check_from(&text, "a.nc", &env, Some(&stock), &at([0.0; 3])).unwrap();
        let mut shifted = at([0.0; 3]);
        shifted.wcs[0] = [-10.0, 0.0, 0.0];
        let e = check_from(&text, "a.nc", &env, Some(&stock), &shifted).unwrap_err();
        assert!(
            matches!(
                e,
                BoundsError::Outside {
                    line: 3,
                    limit: "stock",
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn an_extent_wider_than_the_travel_is_refused_from_an_unknown_start() {
        let env = MachineEnvelope::from_grbl([200.0; 3], [0.0; 3]);
        let g91 = lines("G91\nG1 X-110 F500\nG1 X-110\n");
        match check(&g91, "a.nc", &env, None) {
            Err(BoundsError::Span {
                line: 3,
                axis: 'X',
                span,
                ..
            }) => assert!((span - 220.0).abs() < 1e-9),
            other => panic!("{other:?}"),
        }
        // Back and forth within the travel is fine, and so is 220 mm after an absolute move
        // that makes the position known, as long as it stays inside.
        check(
            &lines("G91\nG1 X-150 F500\nG1 X100\nG1 X-150\n"),
            "a.nc",
            &env,
            None,
        )
        .unwrap();
        // From the machine position the trace knows every axis at once.
        let (line, axis, value, _) = outside(check_from(&g91, "a.nc", &env, None, &at([0.0; 3])));
        assert_eq!((line, axis), (3, 'X'));
        assert!((value + 220.0).abs() < 1e-5, "{value}");
        let c = check_from(
            &lines("G91\nG1 X-10 F500\n"),
            "a.nc",
            &env,
            None,
            &at([-5.0, -6.0, -7.0]),
        )
        .unwrap();
        near(c.trace[1], [-15.0, -6.0, -7.0]);
    }
}
