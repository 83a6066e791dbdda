//! The daemon's view of the mill: commands in, status and stream progress out.
//!
//! [`MillLink`] is all the job runner and the API need; the serial implementation drives a
//! GRBL board through the protocol crate's streamer. [`NoMill`] stands in when no link is
//! open, and refuses everything with a reason instead of pretending.

use serde::{Deserialize, Serialize};
use thiserror::Error;
use tokio::sync::{mpsc, oneshot, watch};

use super::position::PositionTrust;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MillStatus {
    pub connected: bool,
    /// GRBL's machine state (`Idle`, `Run`, `Hold:0`, `Alarm`, …) or `Disconnected`.
    pub state: String,
    pub mpos: Option<[f64; 3]>,
    /// Feed override in percent.
    pub feed_override: Option<u32>,
    /// The last `error:N` / `ALARM:N` / link problem, for the operator.
    pub last_problem: Option<String>,
}

impl MillStatus {
    pub fn disconnected(problem: Option<String>) -> MillStatus {
        MillStatus {
            connected: false,
            state: "Disconnected".into(),
            mpos: None,
            feed_override: None,
            last_problem: problem,
        }
    }

    /// Whether the mill may be moving (so a shutdown must hold it first).
    pub fn may_move(&self) -> bool {
        self.connected && !matches!(self.state.as_str(), "Idle" | "Alarm")
    }
}

/// What the mill reports about itself before a job (`$I`, `$$`, `$#`, `$G`, `?`): where its
/// work coordinates are, what its build accepts, whether it guards its own travel. Positions
/// in machine millimetres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MillSetup {
    /// G54…G59 (`$#`).
    pub wcs: [[f64; 3]; 6],
    pub g28: [f64; 3],
    pub g30: [f64; 3],
    /// The G92 offset in force.
    pub g92: [f64; 3],
    /// Tool length offset along Z.
    pub tlo: f64,
    /// The parser state words of `$G`, e.g. `G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0`.
    pub gc: Vec<String>,
    /// The option codes of `[OPT:…]`, e.g. `V`.
    pub options: String,
    /// `$20`, `$130…$132`, `$100…$102` and `$12` as the mill reported them.
    pub soft_limits: Option<bool>,
    pub travel: [Option<f64>; 3],
    pub steps_per_mm: [Option<f64>; 3],
    pub arc_tolerance: Option<f64>,
    /// Machine position and work offset (`WCO:`) from a status report read with the rest.
    pub mpos: [f64; 3],
    pub wco: [f64; 3],
}

impl MillSetup {
    /// A mill at GRBL's power-on defaults at machine zero: no offsets, soft limits on.
    pub fn zero() -> MillSetup {
        MillSetup {
            wcs: [[0.0; 3]; 6],
            g28: [0.0; 3],
            g30: [0.0; 3],
            g92: [0.0; 3],
            tlo: 0.0,
            gc: "G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0"
                .split(' ')
                .map(str::to_string)
                .collect(),
            options: "V".into(),
            soft_limits: Some(true),
            travel: [None; 3],
            steps_per_mm: [None; 3],
            arc_tolerance: None,
            mpos: [0.0; 3],
            wco: [0.0; 3],
        }
    }
}

/// Operator commands that go straight to the mill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MillCommand {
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

/// A program ready to stream: `(line number in job.nc, text)`, blank and comment-only lines
/// already left out but numbered as in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    pub lines: Vec<(u64, String)>,
    /// Lines in the file.
    pub total: u64,
    /// The last file line done before this program starts (the resume point; 0 for a fresh
    /// job): progress starts there, not at the first line's number less one, since a
    /// resume's lead-in lines carry the resume point's number.
    pub done_before: u64,
    /// What the stream's status reports must agree with ([`super::watch`]); `None` streams
    /// unwatched (the program was not checked against a mill's setup).
    pub watch: Option<std::sync::Arc<super::watch::Geometry>>,
}

/// What a stream reports back to the runner.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamEvent {
    /// `acked`: last file line answered `ok`; `executed`: last file line known done.
    Progress { acked: u64, executed: u64 },
    /// Every line acknowledged and the mill back to Idle with an empty buffer.
    Done,
    /// The job must stop, for `reason` (which names the file line concerned, when known).
    Failed { reason: super::stop::StopReason },
    /// The link to the mill was lost mid-job (port closed, silent mill): the job is
    /// interrupted, to be resumed by the operator once the mill is back.
    LinkLost { line: Option<u64>, reason: String },
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum LinkError {
    #[error("no mill connected{}", .0.as_ref().map(|r| format!(" ({r})")).unwrap_or_default())]
    NotConnected(Option<String>),
    #[error("the mill is busy: {0}")]
    Busy(String),
    #[error("refused: {0}")]
    Refused(String),
}

pub trait MillLink: Send + Sync + 'static {
    /// Sends an operator command; returns once it is handed to the link, not when the mill
    /// has acted on it.
    fn command(&self, cmd: MillCommand) -> Result<(), LinkError>;

    /// Follows the mill's status.
    fn status(&self) -> watch::Receiver<MillStatus>;

    /// Starts streaming `program`; events arrive on `events` until `Done` or `Failed`.
    /// Refused while another program streams or the mill is not Idle. The link sends a
    /// `Progress` at least at every status report (the runner's watchdog counts on it), and
    /// if `events` is dropped it holds the mill and stops the stream.
    fn start_stream(
        &self,
        job_id: u64,
        program: Program,
        events: mpsc::Sender<StreamEvent>,
    ) -> Result<(), LinkError>;

    /// Reads the mill's offsets, build options and settings ([`MillSetup`]) for the job about
    /// to stream. A link that cannot report them refuses, so no job runs on a guess.
    fn read_setup(&self) -> Result<oneshot::Receiver<Result<MillSetup, LinkError>>, LinkError> {
        Err(LinkError::Refused(
            "this mill link cannot read the mill's offsets".into(),
        ))
    }

    /// Whether the machine position can be trusted (see [`super::position`]). A link that
    /// cannot tell keeps one epoch for ever.
    fn position_trust(&self) -> PositionTrust {
        PositionTrust::default()
    }

    /// Homes or sets work zero; the answer comes once the mill has answered.
    fn operate(&self, op: SetupOp) -> oneshot::Receiver<Result<SetupDone, LinkError>> {
        let (tx, rx) = oneshot::channel();
        let _ = tx.send(Err(LinkError::Refused(format!(
            "this mill link cannot do {op:?}"
        ))));
        rx
    }
}

/// No mill: every command is refused with the reason the link is down.
pub struct NoMill {
    reason: String,
    tx: watch::Sender<MillStatus>,
}

impl NoMill {
    pub fn new(reason: impl Into<String>) -> NoMill {
        let reason = reason.into();
        let (tx, _) = watch::channel(MillStatus::disconnected(Some(reason.clone())));
        NoMill { reason, tx }
    }
}

impl MillLink for NoMill {
    fn command(&self, _cmd: MillCommand) -> Result<(), LinkError> {
        Err(LinkError::NotConnected(Some(self.reason.clone())))
    }

    fn status(&self) -> watch::Receiver<MillStatus> {
        self.tx.subscribe()
    }

    fn start_stream(
        &self,
        _job_id: u64,
        _program: Program,
        _events: mpsc::Sender<StreamEvent>,
    ) -> Result<(), LinkError> {
        Err(LinkError::NotConnected(Some(self.reason.clone())))
    }

    fn read_setup(&self) -> Result<oneshot::Receiver<Result<MillSetup, LinkError>>, LinkError> {
        Err(LinkError::NotConnected(Some(self.reason.clone())))
    }

    fn operate(&self, _op: SetupOp) -> oneshot::Receiver<Result<SetupDone, LinkError>> {
        let (tx, rx) = oneshot::channel();
        let _ = tx.send(Err(LinkError::NotConnected(Some(self.reason.clone()))));
        rx
    }
}
