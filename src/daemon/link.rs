//! The daemon's view of the mill: commands in, status and stream progress out.
//!
//! [`MillLink`] is all the job runner and the API need; the serial implementation drives a
//! GRBL board through the protocol crate's streamer. [`NoMill`] stands in when no link is
//! open, and refuses everything with a reason instead of pretending.

use serde::{Deserialize, Serialize};
use thiserror::Error;
use tokio::sync::{mpsc, oneshot, watch};

use isomill_protocol::MachineState;

use super::position::PositionTrust;

pub use isomill_protocol::session::{
    Command as MillCommand, Failure, MillSetup, SetupDone, SetupOp, StreamEvent,
};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MillStatus {
    pub connected: bool,
    /// GRBL's machine state of the last status report; `None` (`"Disconnected"` in JSON)
    /// until a connection has reported one.
    #[serde(with = "state_json")]
    pub state: Option<MachineState>,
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
            state: None,
            mpos: None,
            feed_override: None,
            last_problem: problem,
        }
    }

    /// Whether the mill may be moving (so a shutdown must hold it first).
    pub fn may_move(&self) -> bool {
        self.connected && !matches!(self.state, Some(MachineState::Idle | MachineState::Alarm))
    }

    /// The state for the operator, as the API spells it.
    pub fn state_text(&self) -> String {
        self.state
            .map_or_else(|| state_json::DISCONNECTED.to_string(), |s| s.to_string())
    }
}

/// A machine state in JSON is GRBL's text (`"Hold:0"`), and no state is `"Disconnected"`,
/// so clients read what they always read.
mod state_json {
    use isomill_protocol::MachineState;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub const DISCONNECTED: &str = "Disconnected";

    pub fn serialize<S: Serializer>(s: &Option<MachineState>, ser: S) -> Result<S::Ok, S::Error> {
        match s {
            Some(m) => m.serialize(ser),
            None => ser.serialize_str(DISCONNECTED),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<MachineState>, D::Error> {
        let text = String::deserialize(d)?;
        if text == DISCONNECTED {
            return Ok(None);
        }
        MachineState::parse(&text)
            .map(Some)
            .ok_or_else(|| serde::de::Error::custom(format!("{text:?} is not a machine state")))
    }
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
