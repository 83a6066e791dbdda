//! Reading a G-code program the way GRBL's parser places it, one line at a time: each line
//! through [`parse_block`], the modes through [`ModalState::apply`], and each motion's end
//! point in machine coordinates.
//!
//! Machine = work + the active G54…G59 offset + G92, plus the tool length offset on Z
//! (GRBL's `WCO:`); G53 targets are machine coordinates already. Where the start position
//! is unknown, an axis stays unknown until the program's first absolute move on it; until
//! then its position is relative to the unknown start. Commands whose target a sender cannot
//! know from the program alone (G28, G30, G92, G10) are refused: the mill's stored positions
//! and the offsets they write are not in the text.

use thiserror::Error;

use crate::aabb::Aabb;
use crate::block::{AxisCommand, Block};
use crate::codes::GrblError;
use crate::modal::{Distance, ModalState, MotionMode, ProgramFlow};
use crate::{parse_block, preparse, NonModal};

/// Why a line could not be read.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ReadError {
    /// GRBL's parser refuses the line.
    #[error("GRBL would refuse this line: error:{} ({})", .0.code(), .0.text())]
    Parse(GrblError),
    /// A move to a place the program does not say.
    #[error("{0}: the target depends on what the mill has stored, not on the program")]
    Unknown(&'static str),
}

/// Where a program starts: the parser state, the offsets in force and the machine position.
#[derive(Debug, Clone, PartialEq)]
pub struct Start {
    /// Includes the tool length offset in force (`tool_length_offset`, mm).
    pub modal: ModalState,
    /// G54…G59, machine mm.
    pub wcs: [[f64; 3]; 6],
    pub g92: [f64; 3],
    /// `None`: unknown.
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

    /// Machine less work coordinates under `modal`.
    pub fn offset(&self, modal: &ModalState) -> [f64; 3] {
        let g5x = self.wcs[usize::from(modal.wcs).min(5)];
        let mut o: [f64; 3] = std::array::from_fn(|a| g5x[a] + self.g92[a]);
        o[2] += modal.tool_length_offset;
        o
    }
}

/// A straight move or an arc of one line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    /// Machine position before and after; on an axis not `known`, relative to the unknown
    /// start.
    pub from: [f64; 3],
    pub to: [f64; 3],
    pub mode: MotionMode,
    /// G53: machine coordinates for this block, offsets ignored.
    pub machine_coords: bool,
    /// For an arc, a box holding its whole circle (in its plane; the third axis is linear
    /// between the end points). For `R` arcs, a box of twice the radius around the start:
    /// it may be larger than the arc, never smaller.
    pub arc: Option<Aabb>,
}

/// What one line does.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// The file's line number.
    pub line: u64,
    pub block: Block,
    pub motion: Option<Move>,
    /// G4 P seconds (`None` for a G4 without P, which GRBL refuses).
    pub dwell: Option<Option<f64>>,
    /// M0 or M1: the planner empties and the mill waits for cycle start.
    pub pause: bool,
    /// Machine less work coordinates in force after the line.
    pub offset: [f64; 3],
}

/// How axis words are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// As GRBL reads them: 32-bit floats (what the mill runs).
    Grbl,
    /// The decimals as written, in f64: for a sender checking a program it wrote against its
    /// own guarantees, below the f32 rounding the mill adds.
    Written,
}

/// Reads a program line by line from a [`Start`].
#[derive(Debug, Clone)]
pub struct Reader {
    precision: Precision,
    start: Start,
    modal: ModalState,
    pos: [f64; 3],
    known: [bool; 3],
}

impl Reader {
    /// A reader of axis words as GRBL reads them.
    pub fn new(start: Start) -> Reader {
        Reader::with_precision(start, Precision::Grbl)
    }

    pub fn with_precision(start: Start, precision: Precision) -> Reader {
        Reader {
            precision,
            modal: start.modal,
            pos: start.position.unwrap_or([0.0; 3]),
            known: [start.position.is_some(); 3],
            start,
        }
    }

    /// The parser's modes so far.
    pub fn modal(&self) -> &ModalState {
        &self.modal
    }

    /// Which axes have a known machine position.
    pub fn known(&self) -> [bool; 3] {
        self.known
    }

    /// The machine position, NaN on an axis still unknown.
    pub fn position(&self) -> [f64; 3] {
        std::array::from_fn(|a| if self.known[a] { self.pos[a] } else { f64::NAN })
    }

    /// Machine less work coordinates in force.
    pub fn offset(&self) -> [f64; 3] {
        self.start.offset(&self.modal)
    }

    /// Reads the next line (`code` may hold comments and spaces). On an error the reader's
    /// state is unchanged.
    pub fn read(&mut self, line: u64, code: &str) -> Result<Line, ReadError> {
        let mut b = parse_block(code).map_err(ReadError::Parse)?;
        if self.precision == Precision::Written {
            written_axes(code, &mut b);
        }
        let g53 = match b.non_modal {
            Some(NonModal::GoHome0 | NonModal::GoHome1) => {
                return Err(ReadError::Unknown("G28/G30"))
            }
            Some(NonModal::SetCoordinateOffset) => return Err(ReadError::Unknown("G92")),
            Some(NonModal::SetCoordinateData) => return Err(ReadError::Unknown("G10")),
            Some(NonModal::AbsoluteOverride) => true,
            _ => false,
        };
        self.modal.apply(&b);
        let offset = self.offset();
        let moves = !(b.jog
            || !b.has_axis_words()
            || matches!(
                b.axis_command,
                AxisCommand::NonModal | AxisCommand::ToolLengthOffset
            ));
        let motion = moves.then(|| self.step(&b, g53, offset));
        Ok(Line {
            line,
            dwell: (b.non_modal == Some(NonModal::Dwell)).then_some(b.p),
            pause: matches!(
                b.program_flow,
                Some(ProgramFlow::Pause | ProgramFlow::OptionalStop)
            ),
            block: b,
            motion,
            offset,
        })
    }

    fn step(&mut self, b: &Block, g53: bool, offset: [f64; 3]) -> Move {
        let scale = self.modal.units.scale();
        let from = self.pos;
        for a in 0..3 {
            if let Some(v) = b.xyz[a] {
                let v = v * scale;
                if self.modal.distance == Distance::Incremental && !g53 {
                    self.pos[a] = from[a] + v;
                } else {
                    self.pos[a] = if g53 { v } else { v + offset[a] };
                    self.known[a] = true;
                }
            }
        }
        let arc = matches!(self.modal.motion, MotionMode::ArcCw | MotionMode::ArcCcw)
            .then(|| arc_box(b, &self.modal, from, self.pos, scale));
        Move {
            from,
            to: self.pos,
            mode: self.modal.motion,
            machine_coords: g53,
            arc,
        }
    }
}

/// Replaces the block's X, Y and Z values by the decimals as written (the block parsed, so
/// every word is a letter and a number).
fn written_axes(code: &str, b: &mut Block) {
    let text = preparse(code).text;
    let bytes = text.as_bytes();
    let mut k = 0;
    while k < bytes.len() {
        let letter = bytes[k];
        let s = k + 1;
        k = s;
        while k < bytes.len() && !bytes[k].is_ascii_uppercase() {
            k += 1;
        }
        if let (Some(a), Ok(v)) = (
            b"XYZ".iter().position(|&c| c == letter),
            text[s..k].parse::<f64>(),
        ) {
            b.xyz[a] = Some(v);
        }
    }
}

/// A box holding the whole circle of an arc in its plane, the end point's value on the
/// third axis.
fn arc_box(b: &Block, m: &ModalState, start: [f64; 3], end: [f64; 3], scale: f64) -> Aabb {
    let (i, j, _) = m.plane.axes();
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
    let mut out = Aabb { min: end, max: end };
    out.min[i] = centre[0] - reach;
    out.max[i] = centre[0] + reach;
    out.min[j] = centre[1] - reach;
    out.max[j] = centre[1] + reach;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_units_and_unknown_axes() {
        let mut start = Start::fresh();
        start.wcs[1] = [-100.0, -50.0, 0.0];
        let mut r = Reader::new(start);
        let l = r.read(1, "G20 G91 G0 X1 (relative)").unwrap();
        let m = l.motion.unwrap();
        assert_eq!((m.to[0], m.mode), (25.4, MotionMode::Rapid));
        assert!(r.position()[0].is_nan());
        r.read(2, "G90 G55 X1").unwrap();
        assert_eq!(r.known(), [true, false, false]);
        assert!((r.position()[0] - (25.4 - 100.0)).abs() < 1e-9);
        r.read(3, "G21 G53 G0 Z-3").unwrap();
        assert_eq!(r.position()[2], -3.0);
        let l = r.read(4, "G4 P0.5 M0").unwrap();
        assert_eq!((l.dwell, l.pause, l.motion), (Some(Some(0.5)), true, None));
        assert_eq!(r.read(5, "G28"), Err(ReadError::Unknown("G28/G30")));
        assert!(matches!(r.read(6, "M6"), Err(ReadError::Parse(_))));
        // A refused line leaves the state alone.
        assert_eq!(r.modal().wcs, 1);
    }

    #[test]
    fn written_precision_keeps_the_decimals() {
        let mut grbl = Reader::new(Start::fresh());
        let mut written = Reader::with_precision(Start::fresh(), Precision::Written);
        for r in [&mut grbl, &mut written] {
            r.read(1, "G0 X12.345 Y-0.001 (c) Z+3").unwrap();
        }
        assert_eq!(written.position(), [12.345, -0.001, 3.0]);
        let x = grbl.position()[0];
        assert!(x != 12.345 && (x - 12.345).abs() < 1e-5, "{x}");
    }

    #[test]
    fn arcs_are_boxed_by_their_circle() {
        let mut r = Reader::new(Start {
            position: Some([0.0; 3]),
            ..Start::fresh()
        });
        let l = r.read(1, "G2 X0 Y0 I-5 J0 F100").unwrap();
        let a = l.motion.unwrap().arc.unwrap();
        assert_eq!((a.min, a.max), ([-10.0, -5.0, 0.0], [0.0, 5.0, 0.0]));
    }
}
