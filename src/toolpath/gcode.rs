//! Compact GRBL G-code: no spaces, modal G0/G1 and unchanged axes and feeds omitted, numbers
//! on a decimal quantum (X/Y rounded to nearest, Z rounded up so rounding never lowers the
//! tool), every line ≤ 79 bytes. And [`read_program`], the written program read back as GRBL
//! reads it, to check and estimate what is handed out.

use isomill_protocol::reader::{Precision, Reader, Start};
use isomill_protocol::MotionMode;

use super::motion::Step;

/// GRBL keeps at most 79 characters of a line.
pub const MAX_LINE: usize = 79;

/// Builds a program line by line.
pub struct Emitter {
    decimals: u32,
    scale: f64,
    pub lines: Vec<String>,
    motion: Option<u8>,
    pos: [Option<i64>; 3],
    feed: Option<i64>,
}

impl Emitter {
    pub fn new(decimals: u32) -> Emitter {
        Emitter {
            decimals,
            scale: 10f64.powi(decimals as i32),
            lines: Vec::new(),
            motion: None,
            pos: [None; 3],
            feed: None,
        }
    }

    /// The value `v` will be written as on `axis` (2 = Z rounds up).
    pub fn quantise(&self, axis: usize, v: f64) -> f64 {
        self.q(axis, v) as f64 / self.scale
    }

    fn q(&self, axis: usize, v: f64) -> i64 {
        let s = v * self.scale;
        // A hair of slack so values already on the grid do not round up by one step.
        if axis == 2 {
            (s - 1e-9).ceil() as i64
        } else {
            s.round() as i64
        }
    }

    fn num(&self, k: i64) -> String {
        let p = 10i64.pow(self.decimals);
        let (neg, a) = (k < 0, k.unsigned_abs());
        let (int, frac) = (a / p as u64, a % p as u64);
        let mut s = String::new();
        if neg {
            s.push('-');
        }
        s.push_str(&int.to_string());
        if frac > 0 {
            let f = format!("{:0w$}", frac, w = self.decimals as usize);
            s.push('.');
            s.push_str(f.trim_end_matches('0'));
        }
        s
    }

    /// A comment line, cut to the line limit; parentheses inside are replaced.
    pub fn comment(&mut self, text: &str) {
        let clean: String = text
            .chars()
            .map(|c| match c {
                '(' => '[',
                ')' => ']',
                c if c.is_ascii() && !c.is_ascii_control() => c,
                _ => '?',
            })
            .collect();
        let mut line = format!("({clean}");
        line.truncate(MAX_LINE - 1);
        line.push(')');
        self.lines.push(line);
    }

    /// A literal line (modal state is not tracked: only for non-motion words).
    pub fn raw(&mut self, line: &str) {
        debug_assert!(line.len() <= MAX_LINE);
        self.lines.push(line.to_string());
    }

    /// Rapid (G0) to the given axes.
    pub fn rapid(&mut self, to: [Option<f64>; 3]) {
        self.motion_line(0, to, None);
    }

    /// Feed move (G1) at `feed` mm/min.
    pub fn feed(&mut self, to: [f64; 3], feed: f64) {
        self.motion_line(1, to.map(Some), Some(feed));
    }

    fn motion_line(&mut self, g: u8, to: [Option<f64>; 3], feed: Option<f64>) {
        let mut words = String::new();
        for (a, letter) in ['X', 'Y', 'Z'].into_iter().enumerate() {
            if let Some(v) = to[a] {
                let k = self.q(a, v);
                if self.pos[a] != Some(k) {
                    words.push(letter);
                    words.push_str(&self.num(k));
                    self.pos[a] = Some(k);
                }
            }
        }
        if words.is_empty() {
            return;
        }
        let mut line = String::new();
        if self.motion != Some(g) {
            line.push_str(if g == 0 { "G0" } else { "G1" });
            self.motion = Some(g);
        }
        line.push_str(&words);
        if let Some(f) = feed {
            let f = f.round().max(1.0) as i64;
            if self.feed != Some(f) {
                line.push('F');
                line.push_str(&f.to_string());
                self.feed = Some(f);
            }
        }
        self.lines.push(line);
    }

    /// Forget the position (after a tool change the operator may move the machine).
    pub fn forget_position(&mut self) {
        self.pos = [None; 3];
        self.motion = None;
    }

    pub fn text(&self) -> String {
        let mut s = String::with_capacity(self.lines.iter().map(|l| l.len() + 1).sum());
        for l in &self.lines {
            s.push_str(l);
            s.push('\n');
        }
        s
    }
}

/// A reading error: line (1-based) and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("G-code line {line}: {why}")]
pub struct ReadError {
    pub line: usize,
    pub why: String,
}

/// Reads a program into steps with their 1-based line numbers, through the protocol
/// crate's [`Reader`] (GRBL's parser and modal state) from a mill fresh out of reset, axis
/// values as written (the guarantees hold for the written decimals). Axes not
/// yet set are `NaN` in a step's target. Refused: lines over [`MAX_LINE`], what GRBL would
/// refuse, feed moves without a feed, arcs and probes (a [`Step`] is straight).
pub fn read_program(text: &str) -> Result<Vec<(usize, Step)>, ReadError> {
    let mut out = Vec::new();
    let mut reader = Reader::with_precision(Start::fresh(), Precision::Written);
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let err = |why: String| ReadError { line, why };
        if raw.len() > MAX_LINE {
            return Err(err(format!("{} bytes, more than {MAX_LINE}", raw.len())));
        }
        let l = reader
            .read(line as u64, raw)
            .map_err(|e| err(e.to_string()))?;
        if let Some(p) = l.dwell {
            out.push((
                line,
                Step::Dwell(p.ok_or_else(|| err("G4 without P".into()))?),
            ));
        }
        if let Some(m) = l.motion {
            let feed = match m.mode {
                MotionMode::Rapid => None,
                MotionMode::Linear if reader.modal().feed_rate > 0.0 => {
                    Some(reader.modal().feed_rate)
                }
                MotionMode::Linear => return Err(err("G1 without a feed".into())),
                other => return Err(err(format!("{} is not a straight move", other.gcode()))),
            };
            // Offsets are zero from a fresh start: machine = work coordinates.
            out.push((
                line,
                Step::Line {
                    to: reader.position(),
                    feed,
                },
            ));
        }
        if l.pause {
            out.push((line, Step::Pause));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compact_modal_output() {
        let mut e = Emitter::new(3);
        e.rapid([None, None, Some(5.0)]);
        e.rapid([Some(1.0), Some(2.0), None]);
        e.feed([1.0, 2.0, -0.0004], 300.0);
        e.feed([1.5, 2.0, -0.25], 800.0);
        e.feed([2.0, 2.0, -0.25], 800.0);
        e.feed([2.0, 2.0, -0.25], 800.0);
        e.feed([2.0, 2.0, -0.0015], 800.0);
        assert_eq!(
            e.lines,
            vec![
                "G0Z5",
                "X1Y2",
                "G1Z0F300",
                "X1.5Z-0.25F800",
                "X2",
                "Z-0.001"
            ]
        );
        assert_eq!(e.quantise(2, -0.0015), -0.001);
        assert_eq!(e.quantise(0, -0.0015), -0.002);
        let steps = read_program(&e.text()).unwrap();
        assert_eq!(steps.len(), 6);
        assert_eq!(
            steps[5].1,
            Step::Line {
                to: [2.0, 2.0, -0.001],
                feed: Some(800.0)
            }
        );
    }

    #[test]
    fn comments_fit() {
        let mut e = Emitter::new(3);
        e.comment(&"x(y)".repeat(40));
        assert!(e.lines[0].len() <= MAX_LINE);
        assert!(e.lines[0].starts_with("(x[y]") && e.lines[0].ends_with(')'));
        assert!(read_program(&e.text()).unwrap().is_empty());
    }

    #[test]
    fn reader_errors_name_the_line() {
        let e = read_program("G21\nG1X1\n").unwrap_err();
        assert_eq!(e.line, 2);
        let e = read_program("G0X1\nM6\n").unwrap_err();
        assert_eq!(e.line, 2);
    }
}
