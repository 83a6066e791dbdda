//! Bounds check of a written program against the stock and the machine's travel, before the
//! program is handed out: the protocol crate's bounds check, the one the daemon runs before
//! streaming, from a mill fresh out of reset (the program is planned in work = machine
//! coordinates), with the words as written ([`Precision::Written`]) so that the bound is the
//! written value's to 1e-9 mm, not GRBL's f32 rounding.
//!
//! Stock rule: every feed move keeps the tool axis inside the stock's XY box and the tip at or
//! above the stock bottom (below is the fixture); rapids only need the travel. Travel rule:
//! every end point (rapids included) lies inside the machine envelope.

use isomill_protocol::bounds::{self, Violation};
use isomill_protocol::reader::{Precision, Start};

use super::motion::MachineEnvelope;
use super::placement::Stock;
use super::ToolpathError;

pub fn check_bounds(text: &str, stock: &Stock, env: &MachineEnvelope) -> Result<(), ToolpathError> {
    let lines = text.lines().enumerate().map(|(i, l)| (i as u64 + 1, l));
    match bounds::check_read(lines, env, Some(stock), &Start::fresh(), Precision::Written) {
        Ok(_) => Ok(()),
        Err(Violation::Outside {
            line,
            axis,
            value,
            limit,
            bound,
            ..
        }) => Err(ToolpathError::OutOfBounds {
            limit,
            axis,
            value,
            bound,
            line: line as usize,
        }),
        // The planner writes absolute moves only, from known commands: anything else is a bug.
        Err(other) => Err(ToolpathError::ReadBack(super::gcode::ReadError {
            line: other.line() as usize,
            why: other.to_string(),
        })),
    }
}
