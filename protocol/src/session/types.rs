//! What goes into a session and what comes out: operator commands, setup operations, the
//! mill's setup, stream events, and the typed reasons a job or the mill stopped.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::codes::{AlarmCode, GrblError};
use crate::realtime::Realtime;

/// Operator commands that go straight to the mill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Feed hold (`!`).
    Hold,
    /// Cycle start (`~`).
    Resume,
    /// Stop the running job: hold, wait for the mill to stop, then soft reset.
    Abort,
    /// Clear an alarm (`$X`), only when no job is streaming.
    Unlock,
    /// Change the feed override by this many percent points.
    FeedOverride(i32),
}

/// Machine setup between jobs: refused while a job streams or is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SetupOp {
    /// The homing cycle, `$H` (GRBL refuses it with error:5 unless `$22` enables homing).
    Home,
    /// G54 work zero at the present position on the axes set, `G10 L20 P1`.
    Zero { x: bool, y: bool, z: bool },
}

/// What a setup operation did: the G54 offset read with `$#` before and after it, and the
/// machine position after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetupDone {
    pub g54_before: Option<[f64; 3]>,
    pub g54_after: Option<[f64; 3]>,
    pub mpos: Option<[f64; 3]>,
}

/// An `error:N` as the mill sent it: GRBL's error when 1.1h defines the number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MillError {
    Grbl(GrblError),
    Unknown(u8),
}

impl MillError {
    pub fn from_code(code: u8) -> MillError {
        GrblError::from_code(code).map_or(MillError::Unknown(code), MillError::Grbl)
    }
}

impl fmt::Display for MillError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MillError::Grbl(e) => e.fmt(f),
            MillError::Unknown(c) => write!(f, "error:{c}"),
        }
    }
}

/// An `ALARM:N` as the mill sent it: GRBL's alarm when 1.1h defines the number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MillAlarm {
    Grbl(AlarmCode),
    Unknown(u8),
}

impl MillAlarm {
    pub fn from_code(code: u8) -> MillAlarm {
        AlarmCode::from_code(code).map_or(MillAlarm::Unknown(code), MillAlarm::Grbl)
    }

    /// Whether the machine position may be wrong after it (an alarm GRBL does not define is
    /// taken to lose it).
    pub fn loses_position(self) -> bool {
        match self {
            MillAlarm::Grbl(a) => a.position_lost(),
            MillAlarm::Unknown(_) => true,
        }
    }
}

impl fmt::Display for MillAlarm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MillAlarm::Grbl(a) => a.fmt(f),
            MillAlarm::Unknown(c) => write!(f, "ALARM:{c}"),
        }
    }
}

/// Why a stream stopped short of its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// The mill refused a line (the event's line).
    Rejected(MillError),
    /// The mill raised an alarm while the program ran.
    Alarm(MillAlarm),
    /// The mill reset while lines were unanswered.
    Reset { unanswered: usize },
    /// A status report did not fit the program (what it showed).
    Watch(String),
    /// An answer came with nothing in flight (the message seen).
    Drift(String),
    /// The operator aborted it.
    Aborted,
    /// The program could not be prepared for streaming.
    Program(String),
    /// It never started: the link refused it (why).
    NotStarted(String),
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Failure::Rejected(e) => e.fmt(f),
            Failure::Alarm(a) => write!(f, "{a} during the job"),
            Failure::Reset { unanswered } => write!(
                f,
                "the mill reset during the job ({unanswered} lines unanswered)"
            ),
            Failure::Drift(m) => write!(
                f,
                "unexpected {m} with nothing in flight: the line count drifted"
            ),
            Failure::Aborted => f.write_str("aborted by the operator"),
            Failure::Watch(t) | Failure::Program(t) | Failure::NotStarted(t) => f.write_str(t),
        }
    }
}

/// What a stream reports back, in order, until `Done`, `Failed` or `LinkLost`.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamEvent {
    /// `acked`: last file line answered `ok`; `executed`: last file line known done.
    Progress { acked: u64, executed: u64 },
    /// Every line acknowledged and the mill back to Idle with an empty buffer.
    Done,
    /// The job must stop; `line` is the file line concerned, when known.
    Failed { line: Option<u64>, reason: Failure },
    /// The link to the mill was lost mid-job (port closed, silent mill): the job is
    /// interrupted, to be resumed by the operator once the mill is back.
    LinkLost { line: Option<u64>, reason: String },
}

/// What the operator should know about the mill outside a job's own report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Problem {
    /// `error:N` to a line sent outside a stream (`$X`).
    Error(MillError),
    /// `ALARM:N` outside a stream.
    Alarm(MillAlarm),
    /// A banner nobody asked for.
    ResetByItself,
    /// What stopped a stream.
    Stream(Failure),
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::Error(e) => e.fmt(f),
            Problem::Alarm(a) => a.fmt(f),
            Problem::ResetByItself => f.write_str("the mill reset by itself"),
            Problem::Stream(s) => s.fmt(f),
        }
    }
}

/// The bytes of a feed override change: steps of 10 first, then 1.
pub fn override_bytes(delta: i32) -> Vec<u8> {
    let (ten, one) = if delta >= 0 {
        (Realtime::FeedOverridePlus10, Realtime::FeedOverridePlus1)
    } else {
        (Realtime::FeedOverrideMinus10, Realtime::FeedOverrideMinus1)
    };
    let d = delta.unsigned_abs();
    let mut out = vec![ten.byte(); (d / 10) as usize];
    out.extend(std::iter::repeat_n(one.byte(), (d % 10) as usize));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides() {
        assert_eq!(override_bytes(21), vec![0x91, 0x91, 0x93]);
        assert_eq!(override_bytes(-10), vec![0x92]);
        assert_eq!(override_bytes(-3), vec![0x94, 0x94, 0x94]);
    }

    #[test]
    fn texts_name_the_code_and_its_meaning() {
        assert!(Failure::Rejected(MillError::from_code(22))
            .to_string()
            .starts_with("error:22 ("));
        assert_eq!(MillError::from_code(200).to_string(), "error:200");
        assert!(Problem::Alarm(MillAlarm::from_code(2))
            .to_string()
            .starts_with("ALARM:2 ("));
        assert!(MillAlarm::from_code(99).loses_position());
    }
}
