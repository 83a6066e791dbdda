//! Bounds of every motion before anything is streamed: each end point against the machine
//! travel, each cutting move (G1/G2/G3) against the stock when the stock is known, both in
//! MACHINE coordinates. The check is the protocol crate's [`bounds::check`] over its program
//! reader (GRBL's `parse_block` and modal state, offsets, arcs by the box of their circle,
//! G28/G30/G92/G10 refused); this module names the job's file in its refusals and starts it
//! where the mill is.
//!
//! [`check_from`] starts from what the mill reported ([`start_from_setup`]): its modal state,
//! offsets and machine position, so every position is known. [`check`] is the offline check
//! of a mill fresh out of reset with zero offsets and an unknown position: before a
//! program's first absolute move on an axis that axis's position is unknown, and then the
//! span of its moves must still fit in the travel. The envelope is GRBL's `−$13x … 0` for a
//! machine homed at the positive end. The stock of a render-planned program is in machine
//! coordinates (it was planned with work = machine) and is checked as such.

use isomill_protocol::bounds;
use isomill_protocol::ModalState;
use thiserror::Error;

pub use isomill_protocol::bounds::{Checked, Step, Violation};
pub use isomill_protocol::reader::Start;

use super::link::MillSetup;
use crate::toolpath::{MachineEnvelope, Stock};

/// A motion of the job's file the check refuses.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{file}: {violation}")]
pub struct BoundsError {
    pub file: String,
    pub violation: Violation,
}

/// Where a job starts, as the mill reported itself before it.
pub fn start_from_setup(s: &MillSetup) -> Result<Start, String> {
    let mut modal = ModalState::from_gc_words(&s.gc).map_err(|e| format!("$G: {e}"))?;
    modal.tool_length_offset = s.tlo;
    Ok(Start {
        modal,
        wcs: s.wcs,
        g92: s.g92,
        position: Some(s.mpos),
    })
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
    let lines = lines.iter().map(|(n, code)| (*n, code.as_str()));
    bounds::check(lines, env, stock, start).map_err(|violation| BoundsError {
        file: file.into(),
        violation,
    })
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
            match check(&lines(text), "a.nc", &env(), Some(&stock)).map_err(|e| e.violation) {
                Err(Violation::Outside {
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
            check(&lines("G0 X-1\nG28\n"), "a.nc", &env(), None).map_err(|e| e.violation),
            Err(Violation::Unknown { line: 2, .. })
        ));
        // G53 is machine coordinates even in G91.
        check(&lines("G91\nG53 G0 X-99\n"), "a.nc", &env(), None).unwrap();
    }

    fn outside(r: Result<Checked, BoundsError>) -> (u64, char, f64, f64) {
        match r.map_err(|e| e.violation) {
            Err(Violation::Outside {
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
                e.violation,
                Violation::Outside {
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
        match check(&g91, "a.nc", &env, None).map_err(|e| e.violation) {
            Err(Violation::Span {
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
