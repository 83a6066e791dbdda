//! One connection to a GRBL mill as a sans-IO state machine, around the [`Streamer`](crate::Streamer).
//!
//! A [`Session`] starts by resetting the board (`0x18`), waits for the banner and for the
//! board to fall quiet (opening a port resets an Arduino too, so a second banner may
//! follow), reads `$I` (RX buffer and planner size from `[OPT:]`) and `$$`, and turns on the
//! buffer state in status reports (`$10` bit 1) when it is off. Connected, it polls `?` with
//! at most one request outstanding; `dead_after_polls` polls without an answer close it.
//! Requests (operator commands, a program to stream, a setup read, homing or work zero) are
//! served one at a time in the order they came; a command never overtakes what the mill has
//! already said, and a request that writes lines waits for the answers to the `$X` lines sent
//! before it, or the streamer would count that `ok` as its own line's.
//!
//! The session's one [`MessageParser`] frames every byte of the connection: the handshake,
//! the idle loop, setup reads and the streamer all take messages from it, one at a time, so
//! a line that arrives half before and half after a stream starts or ends is still one line,
//! and what follows the message that ends a stream belongs to the idle loop.
//!
//! While a program streams, the executed line is counted from the planner's free blocks
//! (`Bf:`): lines still in the planner are at most its used blocks, none when Idle; an `ok`
//! alone never counts as executed. `error:N` holds, waits for the mill to stop and resets
//! (the job fails at that line); `ALARM:N` or a reset of the mill fails it at once; no byte
//! from the mill for `dead_after_polls` poll intervals holds the mill and closes the session
//! with the job interrupted (to be resumed). A [`StatusGuard`] may refuse a status report
//! that does not fit the program: the stream is aborted the same way as for `error:N`.
//!
//! Each event after which the machine position may be wrong (a new connection, a reset
//! nobody asked for, an alarm GRBL marks as losing the position) is an
//! [`Event::PositionLost`]; homing and work zero are an [`Event::PositionSet`].
//!
//! Inputs are [`Session::handle_bytes`], [`Session::handle_timeout`],
//! [`Session::request`], [`Session::handle_disconnect`] and [`Session::shutdown`], each
//! with the time since the caller's epoch; outputs are [`Session::poll_transmit`],
//! [`Session::poll_event`] and [`Session::poll_timeout`].

mod busy;
mod setup;
mod stream;
mod types;

use std::collections::VecDeque;
use std::time::Duration;

use crate::framing::MessageParser;
use crate::message::Message;
use crate::realtime::Realtime;
use crate::status::StatusReport;
use crate::streamer::DEFAULT_RX_BUFFER;

pub use setup::{expected_wco, MillSetup};
pub use types::{
    override_bytes, Command, Failure, MillAlarm, MillError, Problem, SetupDone, SetupOp,
    StreamEvent,
};

use busy::Busy;
use stream::StreamRun;

/// GRBL 1.1h's planner on an Uno, until `[OPT:]` says otherwise.
const DEFAULT_PLANNER_BLOCKS: u16 = 15;

/// Timing of a session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionConfig {
    /// Interval between status requests.
    pub status_poll: Duration,
    /// How long a reset may take to bring the banner, and a line its answer.
    pub answer_timeout: Duration,
    /// Poll intervals without an answer after which the link is dead.
    pub dead_after_polls: u32,
    /// The travel the operator configured, checked against `$130…$132` (a warning only).
    pub travel_mm: Option<[f64; 3]>,
}

/// The caller's name for a request, given back with its answer.
pub type RequestId = u64;

/// Something to do on the mill.
pub enum Request {
    Command(Command),
    Stream(StreamRequest),
    /// Read the mill's offsets and settings before a job ([`MillSetup`]).
    ReadSetup,
    /// Homing or work zero between jobs.
    Operate(SetupOp),
}

/// A program to stream: `(line number in the file, text)`.
pub struct StreamRequest {
    pub lines: Vec<(u64, String)>,
    /// The last file line done before this program starts (the resume point; 0 for a fresh
    /// job): progress starts there.
    pub done_before: u64,
    /// What each status report of the stream must agree with.
    pub guard: Option<Box<dyn StatusGuard>>,
}

/// Checks a status report taken while a program streams; `Some` says why it does not fit
/// the program, and the stream is aborted.
pub trait StatusGuard: Send + Sync {
    fn check(
        &self,
        report: &StatusReport,
        acked: u64,
        executed: u64,
        planner_blocks: usize,
    ) -> Option<String>;
}

/// Why a request was not served.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// A program is streaming.
    Busy(String),
    /// The session is over (why).
    Closed(String),
}

/// Why a setup operation did not complete: the mill refused it, or the link failed (and
/// the session closes).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OpError {
    Refused(String),
    Link(String),
}

/// How much a log line matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Debug,
    Info,
    Warn,
}

/// What happened.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum Event {
    /// The handshake is done; `at_connect` says why the mill was found in alarm, if it was.
    Connected {
        version: String,
        at_connect: Option<String>,
    },
    /// A status report (also one taken during a stream or a setup read).
    Status(StatusReport),
    /// Something the operator should see.
    Problem(Problem),
    /// The machine position may be wrong from now on (why).
    PositionLost(String),
    /// The operator set the position again (how).
    PositionSet(String),
    Log(Level, String),
    Stream(RequestId, StreamEvent),
    SetupRead(RequestId, Result<MillSetup, String>),
    Operated(RequestId, Result<SetupDone, OpError>),
    Refused(RequestId, Refusal),
    /// The session is over (why); the caller reconnects with a new one.
    Closed(String),
}

#[allow(clippy::large_enum_variant)]
enum Phase {
    Busy(Busy),
    Idle,
    Stream(Box<StreamRun>),
    Closed,
}

pub struct Session {
    cfg: SessionConfig,
    parser: MessageParser,
    phase: Phase,
    queue: VecDeque<(RequestId, Request)>,
    transmit: VecDeque<Vec<u8>>,
    events: VecDeque<Event>,
    now: Duration,
    /// From `[OPT:]`.
    rx_buffer: usize,
    planner_blocks: u16,
    /// The last machine position reported.
    mpos: Option<[f64; 3]>,
    /// Idle polling: when the next `?` is due, whether one is unanswered, and how many
    /// intervals passed without an answer.
    poll_at: Duration,
    outstanding: bool,
    missed: u32,
    /// Lines the idle loop sent (`$X`) whose answer has not come.
    unanswered: usize,
    /// Since when a request has waited for those answers.
    blocked_since: Option<Duration>,
    /// Why the session closed.
    ended: String,
}

impl Session {
    /// A new connection: resets the board and starts the handshake.
    pub fn new(cfg: SessionConfig, now: Duration) -> Session {
        let mut s = Session {
            cfg,
            parser: MessageParser::new(),
            phase: Phase::Closed,
            queue: VecDeque::new(),
            transmit: VecDeque::new(),
            events: VecDeque::new(),
            now,
            rx_buffer: DEFAULT_RX_BUFFER,
            planner_blocks: DEFAULT_PLANNER_BLOCKS,
            mpos: None,
            poll_at: now,
            outstanding: false,
            missed: 0,
            unanswered: 0,
            blocked_since: None,
            ended: String::new(),
        };
        // What happened to the board while no link was open is unknown, and opening the port
        // may reset it (DTR) as the reset below may not keep a moving axis in place.
        s.events.push_back(Event::PositionLost(
            "the link to the mill was (re)opened and the board reset".into(),
        ));
        s.phase = Phase::Busy(Busy::connect(&mut s));
        s
    }

    /// Bytes from the mill.
    pub fn handle_bytes(&mut self, bytes: &[u8], now: Duration) {
        self.now = now;
        if matches!(self.phase, Phase::Closed) || bytes.is_empty() {
            return;
        }
        if let Phase::Stream(run) = &mut self.phase {
            run.last_rx = now;
        }
        self.parser.push(bytes);
        loop {
            match self.parser.next() {
                Ok(Some(m)) => self.on_message(m),
                Ok(None) => break,
                Err(e) => self.log(Level::Warn, format!("mill sent garbage: {e}")),
            }
            self.serve_queue();
        }
        self.tick();
    }

    /// The clock moved on.
    pub fn handle_timeout(&mut self, now: Duration) {
        self.now = now;
        self.tick();
        // An exchange that ended on the clock leaves the session idle: serve what waited.
        self.serve_queue();
        self.tick();
    }

    /// Queues `req`; its answer comes as an event carrying `id`.
    pub fn request(&mut self, id: RequestId, req: Request, now: Duration) {
        self.now = now;
        match &mut self.phase {
            Phase::Closed => {
                let why = self.ended.clone();
                self.refuse(id, req, Refusal::Closed(why));
            }
            Phase::Stream(_) => match req {
                Request::Command(c) => self.stream_command(c),
                other => self.refuse(id, other, Refusal::Busy("a program is streaming".into())),
            },
            _ => self.queue.push_back((id, req)),
        }
        self.serve_queue();
        self.tick();
    }

    /// The port closed or failed (why): a stream is interrupted and the session is over.
    pub fn handle_disconnect(&mut self, why: &str, now: Duration) {
        self.now = now;
        if let Phase::Stream(run) = &self.phase {
            let id = run.id;
            self.events.push_back(Event::Stream(
                id,
                StreamEvent::LinkLost {
                    line: None,
                    reason: format!("the link failed during the job: {why}"),
                },
            ));
        }
        self.close(why.to_string());
    }

    /// The caller is going away: a streaming mill is held, nothing more is sent after that.
    pub fn shutdown(&mut self) {
        if let Phase::Stream(run) = &mut self.phase {
            run.s.hold();
            self.pump_stream();
        }
        self.queue.clear();
        self.phase = Phase::Closed;
        self.ended = "the session was shut down".into();
    }

    /// The stream's reader gave up on it: hold the mill and stop streaming.
    pub fn stop_stream(&mut self, now: Duration) {
        self.now = now;
        if let Phase::Stream(run) = &mut self.phase {
            run.s.hold();
            self.pump_stream();
            if matches!(self.phase, Phase::Stream(_)) {
                self.enter_idle();
            }
        }
        self.serve_queue();
        self.tick();
    }

    pub fn poll_transmit(&mut self) -> Option<Vec<u8>> {
        self.transmit.pop_front()
    }

    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When [`Session::handle_timeout`] is due next.
    pub fn poll_timeout(&self) -> Option<Duration> {
        match &self.phase {
            Phase::Busy(b) => Some(b.deadline()),
            Phase::Idle => {
                let blocked = self.blocked_since.map(|t| t + self.cfg.answer_timeout);
                Some(blocked.map_or(self.poll_at, |b| b.min(self.poll_at)))
            }
            Phase::Stream(run) => Some(run.deadline(&self.cfg)),
            Phase::Closed => None,
        }
    }

    /// Whether the session has ended.
    pub fn is_closed(&self) -> bool {
        matches!(self.phase, Phase::Closed)
    }

    /// The id of the stream running, if one is.
    pub fn streaming(&self) -> Option<RequestId> {
        match &self.phase {
            Phase::Stream(run) => Some(run.id),
            _ => None,
        }
    }

    fn on_message(&mut self, m: Message) {
        match &self.phase {
            Phase::Busy(_) => self.busy_message(m),
            Phase::Idle => self.idle_message(m),
            Phase::Stream(_) => self.stream_message(m),
            Phase::Closed => {}
        }
    }

    /// Acts on what is due by now.
    fn tick(&mut self) {
        match &self.phase {
            Phase::Busy(b) if b.deadline() <= self.now => self.busy_timeout(),
            Phase::Idle => self.idle_tick(),
            Phase::Stream(_) => self.stream_tick(),
            _ => {}
        }
    }

    fn idle_tick(&mut self) {
        if let Some(since) = self.blocked_since {
            if since + self.cfg.answer_timeout <= self.now {
                let why = format!(
                    "the mill did not answer $X within {} ms",
                    self.cfg.answer_timeout.as_millis()
                );
                if let Some((id, req)) = self.queue.pop_front() {
                    self.refuse(id, req, Refusal::Closed(why.clone()));
                }
                self.close(why);
                return;
            }
        }
        if self.poll_at > self.now {
            return;
        }
        if self.outstanding {
            self.missed += 1;
            if self.missed >= self.cfg.dead_after_polls {
                self.close(format!(
                    "no status report for {} polls: link dead",
                    self.missed
                ));
                return;
            }
        } else {
            self.send(vec![Realtime::StatusQuery.byte()]);
            self.outstanding = true;
        }
        self.poll_at = self.now + self.cfg.status_poll;
    }

    fn idle_message(&mut self, m: Message) {
        match m {
            Message::Status(s) => {
                self.outstanding = false;
                self.missed = 0;
                self.emit_status(s);
            }
            Message::Banner { .. } => {
                // A reset answers every line sent before it.
                self.unanswered = 0;
                self.reset_by_itself();
            }
            Message::Alarm(c) => self.alarm(c),
            Message::Error(c) => {
                self.unanswered = self.unanswered.saturating_sub(1);
                self.problem(Problem::Error(MillError::from_code(c)));
            }
            Message::Ok => self.unanswered = self.unanswered.saturating_sub(1),
            _ => {}
        }
    }

    fn idle_command(&mut self, c: Command) {
        let bytes = match c {
            Command::Hold => vec![Realtime::FeedHold.byte()],
            Command::Resume => vec![Realtime::CycleStart.byte()],
            // Not streaming: nothing to lose but motion; hold then reset.
            Command::Abort => vec![Realtime::FeedHold.byte(), Realtime::SoftReset.byte()],
            Command::Unlock => {
                self.unanswered += 1;
                b"$X\n".to_vec()
            }
            Command::FeedOverride(d) => override_bytes(d),
        };
        self.send(bytes);
    }

    /// Serves queued requests while the session is idle.
    fn serve_queue(&mut self) {
        while matches!(self.phase, Phase::Idle) {
            let Some((_, front)) = self.queue.front() else {
                return;
            };
            if !matches!(front, Request::Command(_)) && self.unanswered > 0 {
                self.blocked_since.get_or_insert(self.now);
                return;
            }
            self.blocked_since = None;
            let Some((id, req)) = self.queue.pop_front() else {
                return;
            };
            match req {
                Request::Command(c) => self.idle_command(c),
                Request::Stream(r) => self.start_stream(id, r),
                Request::ReadSetup => self.phase = Phase::Busy(Busy::read_setup(self, id)),
                Request::Operate(op) => {
                    if let Some(b) = Busy::operate(self, id, op) {
                        self.phase = Phase::Busy(b);
                    }
                }
            }
        }
    }

    fn enter_idle(&mut self) {
        self.phase = Phase::Idle;
        self.outstanding = false;
        self.missed = 0;
        self.poll_at = self.now;
    }

    /// Ends the session: what waits is refused, and the caller learns why.
    fn close(&mut self, why: String) {
        if matches!(self.phase, Phase::Closed) {
            return;
        }
        if let Phase::Busy(b) = std::mem::replace(&mut self.phase, Phase::Closed) {
            b.abandon(&mut self.events, &why);
        }
        while let Some((id, req)) = self.queue.pop_front() {
            self.refuse(id, req, Refusal::Closed(why.clone()));
        }
        self.ended = why.clone();
        self.events.push_back(Event::Closed(why));
    }

    fn refuse(&mut self, id: RequestId, req: Request, why: Refusal) {
        let text = match &why {
            Refusal::Busy(t) | Refusal::Closed(t) => t.clone(),
        };
        match req {
            Request::Command(_) => {}
            Request::Stream(_) => self.events.push_back(Event::Stream(
                id,
                StreamEvent::Failed {
                    line: None,
                    reason: Failure::NotStarted(text),
                },
            )),
            _ => self.events.push_back(Event::Refused(id, why)),
        }
    }

    fn send(&mut self, bytes: Vec<u8>) {
        self.transmit.push_back(bytes);
    }

    fn log(&mut self, level: Level, text: String) {
        self.events.push_back(Event::Log(level, text));
    }

    fn problem(&mut self, p: Problem) {
        self.events.push_back(Event::Problem(p));
    }

    fn emit_status(&mut self, r: StatusReport) {
        if let Some(p) = r.machine_position() {
            self.mpos = Some(p);
        }
        self.events.push_back(Event::Status(r));
    }

    fn reset_by_itself(&mut self) {
        self.problem(Problem::ResetByItself);
        self.events.push_back(Event::PositionLost(
            "the mill reset by itself (a banner)".into(),
        ));
    }

    /// An alarm outside a stream: the operator sees it; the position may be lost.
    fn alarm(&mut self, code: u8) {
        let a = MillAlarm::from_code(code);
        self.problem(Problem::Alarm(a));
        self.alarm_seen(a);
    }

    /// An alarm that GRBL says loses the machine position starts a new epoch.
    fn alarm_seen(&mut self, a: MillAlarm) {
        if a.loses_position() {
            self.events.push_back(Event::PositionLost(a.to_string()));
        }
    }
}
