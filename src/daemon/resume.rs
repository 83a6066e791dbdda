//! Restarting a program part-way, after a reset, a disconnect or a crash.
//!
//! GRBL forgets its modal state on a reset, and the tool may have stopped anywhere, possibly
//! down in the work. So the resumed stream begins with a lead-in: metric absolute moves in
//! the program's coordinate system, a retract in machine coordinates (`G53 G0 Z`, near the
//! top of the Z travel: a work Z may lie below the tool when the work offset is not what
//! the program assumed), a rapid over the point where line N left the tool, down to the
//! program's own rapid height, the spindle started as the program had it and a dwell to
//! spin up, a plunge at the plunge feed, then the modal state the program had after line N
//! (the protocol crate's `Program::modal_state_before` and `ModalState::to_gcode_preamble`).
//! Only an operator's `resume-job` gets here, after the position check of
//! [`super::position`]: nothing restarts motion on its own.

use isomill_protocol::{ModalState, Program as PProgram, Spindle};
use thiserror::Error;

use super::link::Program;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum ResumeError {
    #[error("resume after line {line}: {why}")]
    Cannot { line: u64, why: String },
}

/// The lead-in's retract stays this far below the top of the Z travel (machine Z 0 in
/// GRBL's convention, where homing leaves the tool a pull-off below), mm.
pub const TOP_MARGIN_MM: f64 = 1.0;

/// The lead-in's retract height in machine coordinates: the top of the Z travel less a
/// margin, or where the tool is when that is higher (a retract never moves down).
pub fn machine_retract_z(travel_z: f64, now_z: Option<f64>) -> f64 {
    let top = -TOP_MARGIN_MM.min(travel_z / 2.0);
    match now_z {
        Some(z) if z.is_finite() && z > top => z.min(0.0),
        _ => top,
    }
}

/// How the lead-in moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeadIn {
    /// First retract, machine Z mm (`G53`), see [`machine_retract_z`].
    pub machine_z: f64,
    /// Height to come down to over the resume point before the plunge, work Z mm.
    pub safe_z: f64,
    /// Plunge feed, mm/min.
    pub plunge: f64,
    /// Spindle spin-up, s.
    pub dwell: f64,
}

fn num(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.').to_string();
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

/// The program to stream when resuming after `from_line`: the lead-in, then every line after
/// it. `all` is the whole checked program and `trace` the tool position after each of its
/// lines (from [`super::bounds::check`]). Lead-in lines carry the number `from_line`, so
/// progress never appears to go back.
pub fn resumed(
    all: &Program,
    trace: &[[f64; 3]],
    from_line: u64,
    lead: &LeadIn,
) -> Result<Program, ResumeError> {
    let cannot = |why: String| ResumeError::Cannot {
        line: from_line,
        why,
    };
    let next = all
        .lines
        .iter()
        .position(|(n, _)| *n > from_line)
        .ok_or_else(|| cannot("no program line follows it".into()))?;
    let retract = format!("G53 G0 Z{}", num(lead.machine_z));
    if next == 0 {
        // From the start: the program makes its own way in, but the tool may be down in the
        // work where the interrupted run left it.
        let mut lines = vec![
            (from_line, "G21 G90 G17 G94 G54".to_string()),
            (from_line, retract),
        ];
        lines.extend(all.lines.iter().cloned());
        return Ok(Program {
            lines,
            total: all.total,
            done_before: from_line,
            watch: None,
        });
    }
    let pp = PProgram::from_lines(all.lines.iter().map(|(n, t)| (*n as usize, t.as_str())))
        .map_err(|e| cannot(e.to_string()))?;
    let index = pp
        .index_of_source_line(all.lines[next].0 as usize)
        .ok_or_else(|| cannot("the line is not in the prepared program".into()))?;
    let modal = pp.modal_state_before(index, ModalState::default());
    if let Some(m) = modal.motion_needing_a_move() {
        return Err(cannot(format!(
            "the program is in {} there, which GRBL cannot be put in without a move",
            m.gcode()
        )));
    }
    // An axis the program has not moved yet stays where it is: the program never said where
    // it should be.
    let at = trace[next - 1];
    let mut lead_in = vec![format!("G21 G90 G17 G94 G{}", 54 + modal.wcs), retract];
    let xy: Vec<String> = (0..2)
        .filter(|&a| !at[a].is_nan())
        .map(|a| format!("{}{}", ['X', 'Y'][a], num(at[a])))
        .collect();
    if !xy.is_empty() {
        lead_in.push(format!("G0 {}", xy.join(" ")));
    }
    if !at[2].is_nan() {
        lead_in.push(format!("G0 Z{}", num(lead.safe_z.max(at[2]))));
    }
    if modal.spindle != Spindle::Off {
        lead_in.push(format!(
            "S{} {}",
            num(modal.spindle_speed),
            modal.spindle.gcode()
        ));
        if lead.dwell > 0.0 {
            lead_in.push(format!("G4 P{}", num(lead.dwell)));
        }
    }
    if !at[2].is_nan() {
        lead_in.push(format!("G1 Z{} F{}", num(at[2]), num(lead.plunge)));
    }
    lead_in.extend(modal.to_gcode_preamble());
    let mut lines: Vec<(u64, String)> = lead_in.into_iter().map(|l| (from_line, l)).collect();
    lines.extend(all.lines[next..].iter().cloned());
    Ok(Program {
        lines,
        total: all.total,
        done_before: from_line,
        watch: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::bounds;
    use crate::daemon::program::code_lines;
    use crate::toolpath::MachineEnvelope;

    #[test]
    fn lead_in_restores_state_and_position() {
        let text =
            "G20 G91\nG90\nG0 Z-0.1\nG0 X-1 Y-1\nS9000 M3\nG1 Z-0.3 F20\nG1 X-2\nG1 X-3\nM5\n";
        let all = code_lines(text, "a.nc").unwrap();
        let env = MachineEnvelope::from_grbl([200.0; 3], [0.0; 3]);
        let trace = bounds::check(&all.lines, "a.nc", &env, None).unwrap();
        let lead = LeadIn {
            machine_z: -1.0,
            safe_z: -1.0,
            plunge: 100.0,
            dwell: 1.5,
        };
        let p = resumed(&all, &trace, 7, &lead).unwrap();
        let texts: Vec<&str> = p.lines.iter().map(|(_, t)| t.as_str()).collect();
        assert_eq!(texts[0], "G21 G90 G17 G94 G54");
        assert_eq!(texts[1], "G53 G0 Z-1");
        assert_eq!(texts[2], "G0 X-50.8 Y-25.4");
        assert_eq!(texts[3], "G0 Z-1");
        assert_eq!(texts[4], "S9000 M3");
        assert_eq!(texts[5], "G4 P1.5");
        assert_eq!(texts[6], "G1 Z-7.62 F100");
        // Then the program's own state: inches, absolute, its feed, then line 8.
        assert!(texts[7].starts_with("G20 G90 G17 G94 G54"), "{}", texts[7]);
        assert!(texts.contains(&"F20"), "{texts:?}");
        assert_eq!(p.lines.last().unwrap(), &(9, "M5".to_string()));
        assert!(p.lines.iter().all(|(n, _)| *n >= 7));
        assert_eq!(p.lines[p.lines.len() - 2], (8, "G1 X-3".to_string()));
        assert!(resumed(&all, &trace, 9, &lead).is_err());
        // Axes not moved yet are left alone.
        let p = resumed(&all, &trace, 2, &lead).unwrap();
        assert_eq!(p.lines[2].1, "G20 G90 G17 G94 G54");
    }

    /// The case of a controller that restarted with the tool down in the work: the first
    /// motion of the lead-in is a retract in machine coordinates, before any XY move and
    /// before any move to a work Z.
    #[test]
    fn the_first_motion_is_a_machine_z_retract() {
        let text = "G21 G90\nG0 Z-5\nG0 X-43 Y-39\nG1 Z-11 F300\nG1 X-40\nG1 X-30\n";
        let all = code_lines(text, "a.nc").unwrap();
        let env = MachineEnvelope::from_grbl([200.0; 3], [0.0; 3]);
        let trace = bounds::check(&all.lines, "a.nc", &env, None).unwrap();
        let lead = LeadIn {
            machine_z: machine_retract_z(200.0, Some(-11.0)),
            safe_z: -5.0,
            plunge: 100.0,
            dwell: 0.0,
        };
        let p = resumed(&all, &trace, 5, &lead).unwrap();
        let motion: Vec<&str> = p
            .lines
            .iter()
            .map(|(_, t)| t.as_str())
            .filter(|t| t.contains('X') || t.contains('Y') || t.contains('Z'))
            .collect();
        assert_eq!(motion[0], "G53 G0 Z-1", "{motion:?}");
        assert_eq!(motion[1], "G0 X-40 Y-39", "{motion:?}");
        assert_eq!(motion[2], "G0 Z-5", "{motion:?}");
        assert_eq!(motion[3], "G1 Z-11 F100", "{motion:?}");
    }

    #[test]
    fn a_resume_from_the_start_retracts_first_too() {
        let all = code_lines("G21 G90\nG0 Z-5\nG1 Z-11 F300\n", "a.nc").unwrap();
        let env = MachineEnvelope::from_grbl([200.0; 3], [0.0; 3]);
        let trace = bounds::check(&all.lines, "a.nc", &env, None).unwrap();
        let lead = LeadIn {
            machine_z: -1.0,
            safe_z: -5.0,
            plunge: 100.0,
            dwell: 0.0,
        };
        let p = resumed(&all, &trace, 0, &lead).unwrap();
        let texts: Vec<&str> = p.lines.iter().map(|(_, t)| t.as_str()).collect();
        assert_eq!(
            texts,
            [
                "G21 G90 G17 G94 G54",
                "G53 G0 Z-1",
                "G21 G90",
                "G0 Z-5",
                "G1 Z-11 F300"
            ]
        );
        assert_eq!(p.done_before, 0);
    }

    #[test]
    fn the_machine_retract_never_moves_down() {
        assert_eq!(machine_retract_z(200.0, None), -TOP_MARGIN_MM);
        assert_eq!(machine_retract_z(200.0, Some(-150.0)), -TOP_MARGIN_MM);
        // Already above the usual height (a pull-off smaller than the margin): stay there.
        assert_eq!(machine_retract_z(200.0, Some(-0.5)), -0.5);
        assert_eq!(machine_retract_z(200.0, Some(f64::NAN)), -TOP_MARGIN_MM);
        assert_eq!(machine_retract_z(1.0, None), -0.5);
    }
}
