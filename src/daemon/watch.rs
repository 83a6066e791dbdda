//! Watching a stream: does what the mill reports agree with the program that was sent?
//!
//! GRBL has no checksum: a byte lost or changed on the wire can turn a line into another line
//! GRBL accepts (`Z-6.192` into `Z-6.92`). The daemon cannot see the damaged line, but it
//! sees every status report, and each one must fit the program:
//!
//! - the machine position lies inside the travel and inside the program's own box (its
//!   machine-coordinate extent, the start position included, plus [`Geometry::tol`]; upward
//!   the box reaches the top of the travel, since a retract is always allowed);
//! - the work offset (`WCO:`) is the one the program was checked against;
//! - the position lies on the program's path near the lines in the planner: GRBL follows
//!   the programmed polyline exactly (junction deviation changes speeds, not the path), so
//!   the position is within `tol` of a segment between the last line known executed and
//!   the last line acknowledged. The executed line is counted from the planner's free
//!   blocks (`Bf:`), which counts a line without motion as a block: it can be ahead of the
//!   truth by up to the planner's size, so the window reaches back that many lines. A line
//!   cannot run before its `ok`, except an arc, whose chords run while later chords are
//!   still being planned: the first unacknowledged line counts when it is an arc.
//!
//! `tol` = 2 × the step diagonal (GRBL reports whole steps, and Bresenham keeps each axis
//! within a step of the ideal line) + `$12` (arc chords) + 0.002 mm (three-decimal reports).
//! At GRBL's defaults (250 steps/mm, `$12=0.002`) it is 0.018 mm.
//!
//! Detection bound: a damaged line is seen at the first status report taken while the tool
//! is off the path by more than `tol` (or outside the box). Until then it can cut wrong by
//! `tol` plus what the mill moves between two reports, plus the stopping distance of the feed
//! hold (v²/2a): at feed v and report interval T, at most `tol + v·T + v²/2a` along the
//! wrong direction. A wrong move that ends and is undone by the next line between two
//! reports is not seen at all; the mill's soft limits (`$20=1`) refuse a damaged target
//! beyond the travel before any motion.

use std::sync::Arc;

use isomill_protocol::{Position, StatusReport};
use thiserror::Error;

use super::bounds::{Checked, Step};
use super::link::MillSetup;
use crate::toolpath::MachineEnvelope;

const AXES: [char; 3] = ['X', 'Y', 'Z'];

/// GRBL's defaults where the mill did not report `$100…$102` or `$12`.
const DEFAULT_STEPS_PER_MM: f64 = 250.0;
const DEFAULT_ARC_TOLERANCE: f64 = 0.002;
/// Two three-decimal roundings on a report.
const REPORT_ROUNDING: f64 = 0.002;

/// Why the stream must stop.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Violation {
    #[error(
        "the mill reported machine position {} outside the machine travel on {axis} \
         (limit {bound:.3}): feed hold",
        fmt3(.pos)
    )]
    Travel {
        pos: [f64; 3],
        axis: char,
        bound: f64,
    },
    #[error(
        "the mill reported machine position {} outside the program's own extent on {axis} \
         (limit {bound:.3} with {tol:.3} mm margin): feed hold",
        fmt3(.pos)
    )]
    Extent {
        pos: [f64; 3],
        axis: char,
        bound: f64,
        tol: f64,
    },
    #[error(
        "the mill reported work offset WCO:{} but the program was checked against {}: feed hold",
        fmt3(.got), fmt3(.want)
    )]
    Offset { got: [f64; 3], want: [f64; 3] },
    #[error(
        "the mill reported machine position {} with line {executed} known executed and line \
         {acked} acknowledged; that is {distance:.3} mm from the program's path over lines \
         {first}…{last} (tolerance {tol:.3} mm): the mill is not running the lines as sent \
         (a damaged line or a lost answer); feed hold",
        fmt3(.pos)
    )]
    OffPath {
        pos: [f64; 3],
        executed: u64,
        acked: u64,
        first: u64,
        last: u64,
        distance: f64,
        tol: f64,
    },
}

fn fmt3(p: &[f64; 3]) -> String {
    format!("{:.3},{:.3},{:.3}", p[0], p[1], p[2])
}

/// A program's motion in machine coordinates, as the stream watch needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    start: [f64; 3],
    steps: Vec<Step>,
    lo: [f64; 3],
    hi: [f64; 3],
    env: MachineEnvelope,
    wco: [f64; 3],
    /// Lines up to this one were done before the stream (a resume's lead-in carries its number).
    done_before: u64,
    /// The stream starts with a resume's lead-in, which is not on the program's path.
    lead_in: bool,
    pub tol: f64,
}

/// `tol` for a mill's settings (see the module doc).
pub fn tolerance(setup: &MillSetup) -> f64 {
    let step2: f64 = setup
        .steps_per_mm
        .iter()
        .map(|s| {
            let s = s.filter(|s| *s > 0.0).unwrap_or(DEFAULT_STEPS_PER_MM);
            (1.0 / s).powi(2)
        })
        .sum();
    2.0 * step2.sqrt() + setup.arc_tolerance.unwrap_or(DEFAULT_ARC_TOLERANCE) + REPORT_ROUNDING
}

impl Geometry {
    /// From a program checked from `setup` (its whole file), streamed after `done_before`,
    /// behind a resume's lead-in when `lead_in`.
    pub fn new(
        checked: &Checked,
        setup: &MillSetup,
        env: &MachineEnvelope,
        done_before: u64,
        lead_in: bool,
    ) -> Arc<Geometry> {
        let tol = tolerance(setup);
        let mut lo = setup.mpos;
        let mut hi = setup.mpos;
        let mut widen = |p: &[f64; 3]| {
            for a in 0..3 {
                if p[a].is_finite() {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
        };
        for s in &checked.steps {
            widen(&s.to);
            if let Some(b) = &s.arc {
                widen(&b.min);
                widen(&b.max);
            }
        }
        for a in 0..3 {
            lo[a] -= tol;
            hi[a] += tol;
        }
        hi[2] = hi[2].max(env.max[2]);
        Arc::new(Geometry {
            start: setup.mpos,
            steps: checked.steps.clone(),
            lo,
            hi,
            env: *env,
            wco: setup.wco,
            done_before,
            lead_in,
            tol,
        })
    }

    /// Checks one status report taken with `acked` the last line answered `ok` and
    /// `executed` the last line known executed (file line numbers); `planner_blocks` is the
    /// planner's size.
    pub fn check(
        &self,
        report: &StatusReport,
        acked: u64,
        executed: u64,
        planner_blocks: usize,
    ) -> Option<Violation> {
        if let Some(got) = report.wco {
            if (0..3).any(|a| (got[a] - self.wco[a]).abs() > REPORT_ROUNDING) {
                return Some(Violation::Offset {
                    got,
                    want: self.wco,
                });
            }
        }
        let w = report.wco.unwrap_or(self.wco);
        let pos = match report.position {
            Position::Machine(p) => p,
            Position::Work(p) => [p[0] + w[0], p[1] + w[1], p[2] + w[2]],
        };
        self.check_position(pos, acked, executed, planner_blocks)
    }

    /// As [`Geometry::check`], for a machine position.
    pub fn check_position(
        &self,
        pos: [f64; 3],
        acked: u64,
        executed: u64,
        planner_blocks: usize,
    ) -> Option<Violation> {
        for (a, &axis) in AXES.iter().enumerate() {
            let v = pos[a];
            for (out, bound) in [
                (v < self.env.min[a] - REPORT_ROUNDING, self.env.min[a]),
                (v > self.env.max[a] + REPORT_ROUNDING, self.env.max[a]),
            ] {
                if out {
                    // `+ 0.0`: the top of the travel is 0, not `-0`.
                    return Some(Violation::Travel {
                        pos,
                        axis,
                        bound: bound + 0.0,
                    });
                }
            }
            for (out, bound) in [(v < self.lo[a], self.lo[a]), (v > self.hi[a], self.hi[a])] {
                if out {
                    return Some(Violation::Extent {
                        pos,
                        axis,
                        bound,
                        tol: self.tol,
                    });
                }
            }
        }
        self.off_path(pos, acked, executed, planner_blocks)
    }

    fn off_path(
        &self,
        pos: [f64; 3],
        acked: u64,
        executed: u64,
        planner_blocks: usize,
    ) -> Option<Violation> {
        // The lead-in of a resume is not on the program's path.
        let first_streamed = self.steps.partition_point(|s| s.line <= self.done_before);
        let done = self.steps.partition_point(|s| s.line <= executed);
        let from = done.saturating_sub(planner_blocks);
        if from <= first_streamed && self.lead_in {
            return None;
        }
        let mut to = self.steps.partition_point(|s| s.line <= acked);
        if self.steps.get(to).is_some_and(|s| s.arc.is_some()) {
            to += 1;
        }
        let end_of = |i: usize| -> [f64; 3] {
            if i == 0 {
                self.start
            } else {
                self.steps[i - 1].to
            }
        };
        let mut best = dist_to_segment(pos, end_of(from), end_of(from));
        for i in from..to {
            let s = &self.steps[i];
            let d = match &s.arc {
                Some(b) => dist_to_box(pos, &b.min, &b.max),
                None => dist_to_segment(pos, end_of(i), s.to),
            };
            best = best.min(d);
        }
        // A NaN (an axis the trace could not know) never counts against the mill.
        if best.is_nan() || best <= self.tol {
            return None;
        }
        let line_at = |i: usize| self.steps.get(i).map_or(self.done_before, |s| s.line);
        Some(Violation::OffPath {
            pos,
            executed,
            acked,
            first: line_at(from),
            last: line_at(to.saturating_sub(1).max(from)),
            distance: best,
            tol: self.tol,
        })
    }
}

fn dist_to_segment(p: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let ab: [f64; 3] = std::array::from_fn(|i| b[i] - a[i]);
    let ap: [f64; 3] = std::array::from_fn(|i| p[i] - a[i]);
    let len2: f64 = ab.iter().map(|x| x * x).sum();
    let t = if len2 > 0.0 {
        (ab.iter().zip(&ap).map(|(x, y)| x * y).sum::<f64>() / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (0..3)
        .map(|i| (ap[i] - t * ab[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn dist_to_box(p: [f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> f64 {
    (0..3)
        .map(|i| (lo[i] - p[i]).max(p[i] - hi[i]).max(0.0).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::bounds::{check_from, start_from_setup};

    fn geometry(text: &str, wcs: [f64; 3], done_before: u64) -> Arc<Geometry> {
        let lines: Vec<(u64, String)> = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i as u64 + 1, l.to_string()))
            .collect();
        let mut setup = MillSetup::zero();
        setup.wcs[0] = wcs;
        setup.wco = wcs;
        // The tool at work zero.
        setup.mpos = wcs;
        let env = MachineEnvelope::from_grbl([200.0; 3], [0.0; 3]);
        let mut start = start_from_setup(&setup).unwrap();
        start.position = Some(setup.mpos);
        let checked = check_from(&lines, "a.nc", &env, None, &start).unwrap();
        Geometry::new(&checked, &setup, &env, done_before, done_before > 0)
    }

    /// Six lines: down, a square of 10 mm at Z -5 (G54 X -50), up.
    const SQUARE: &str = "G21 G90\nG0 Z-5\nG1 X10 F500\nG1 Y-10\nG1 X0\nG0 Z0\n";

    #[test]
    fn on_the_path_near_the_planner_is_fine() {
        let g = geometry(SQUARE, [-50.0, 0.0, 0.0], 0);
        assert!((g.tol - 0.0179).abs() < 1e-3, "{}", g.tol);
        // At the start, nothing acknowledged.
        assert_eq!(g.check_position([-50.0, 0.0, 0.0], 0, 0, 15), None);
        // Halfway along line 3 (machine X -45) while lines up to 5 are acknowledged.
        assert_eq!(g.check_position([-45.0, 0.0, -5.0], 5, 2, 15), None);
        // Off the path by 0.01 mm: within the tolerance.
        assert_eq!(g.check_position([-45.0, -0.01, -5.0], 5, 2, 15), None);
    }

    #[test]
    fn off_the_path_beyond_the_acknowledged_line_or_outside_is_a_violation() {
        let g = geometry(SQUARE, [-50.0, 0.0, 0.0], 0);
        // A damaged line 3 went to machine X -45 Y -3: inside the box, off every segment.
        match g.check_position([-45.0, -3.0, -5.0], 4, 2, 15) {
            Some(Violation::OffPath { distance, .. }) => assert!((distance - 3.0).abs() < 1e-9),
            other => panic!("{other:?}"),
        }
        // On line 4's path while only line 3 is acknowledged: the count drifted.
        assert!(matches!(
            g.check_position([-40.0, -5.0, -5.0], 3, 2, 15),
            Some(Violation::OffPath { acked: 3, .. })
        ));
        // Below the program's lowest Z.
        let v = g.check_position([-45.0, 0.0, -5.5], 5, 2, 15).unwrap();
        assert!(matches!(v, Violation::Extent { axis: 'Z', .. }), "{v}");
        assert!(v.to_string().contains("-45.000,0.000,-5.500"), "{v}");
        // Outside the travel.
        assert!(matches!(
            g.check_position([25.5, 0.0, 10.5], 5, 2, 15),
            Some(Violation::Travel { axis: 'X', .. })
        ));
        // Far behind the executed line: more than a planner's worth of lines back.
        let many: String = std::iter::once("G0 Z-5\n".to_string())
            .chain((1..=40).map(|i| format!("G1 X{} F500\n", i)))
            .collect();
        let g = geometry(&many, [-50.0, 0.0, 0.0], 0);
        assert_eq!(g.check_position([-48.5, 0.0, -5.0], 30, 16, 15), None);
        assert!(g.check_position([-48.5, 0.0, -5.0], 40, 30, 15).is_some());
    }

    #[test]
    fn a_changed_work_offset_and_a_resume_lead_in() {
        let g = geometry(SQUARE, [-50.0, 0.0, 0.0], 0);
        let mut r =
            StatusReport::parse_inner("Run|MPos:-45.000,0.000,-5.000|WCO:-50.000,0.000,0.000")
                .unwrap();
        assert_eq!(g.check(&r, 5, 2, 15), None);
        r.wco = Some([-40.0, 0.0, 0.0]);
        assert!(matches!(
            g.check(&r, 5, 2, 15),
            Some(Violation::Offset { .. })
        ));
        // Resumed after line 4: the lead-in's moves (off the path, inside the box) pass
        // until the program's own lines are past the planner.
        let g = geometry(SQUARE, [-50.0, 0.0, 0.0], 4);
        assert_eq!(g.check_position([-45.0, -5.0, -2.0], 4, 4, 15), None);
        assert!(g.check_position([-45.0, -5.0, -6.0], 4, 4, 15).is_some());
    }
}
