//! The real mill: a GRBL board on a serial port (or a pseudo-terminal), driven through the
//! protocol crate's streamer.
//!
//! One task owns the port. It connects (with backoff), resets the board and waits for the
//! banner, reads `$I` (RX buffer size from `[OPT:]`) and `$$`, then polls `?` with at most one
//! request outstanding. Before each job it reads the mill's setup (`setup`: offsets, options,
//! settings, position). No status for `dead_after_polls` intervals, end of file or an I/O
//! error means the link is dead: the task reconnects. A banner nobody asked for means the
//! board reset.
//!
//! The task's one [`MessageParser`] frames every byte of a connection: setup, the idle loop
//! and the streamer all take messages from it, so a line that arrives half before and half
//! after a stream starts or ends is still one line. Each event after which the machine
//! position may be wrong (a new connection, a reset nobody asked for, an alarm that loses
//! the position) starts a new position epoch ([`super::position`]); homing and setting work
//! zero ([`SetupOp`]) mark the position as set again.
//!
//! An alarm met while connecting (a reset while the mill was still moving raises ALARM:3,
//! as when the daemon restarts mid-job) is kept as the status's `last_problem` and logged,
//! so the operator learns why the mill is locked.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use isomill_protocol::{
    AlarmCode, GrblError, MachineState, Message, MessageParser, Position, Realtime, StatusReport,
};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

#[cfg(test)]
mod handover_tests;
mod setup;
mod setup_ops;
mod stream;

use super::config::{MachineSettings, SerialSettings, Timing};
use super::journal::now_ms;
use super::link::{
    LinkError, MillCommand, MillLink, MillSetup, MillStatus, Program, SetupDone, SetupOp,
    StreamEvent,
};
use super::position::PositionTrust;
use super::stop::{Check, StopReason};

/// GRBL 1.1h's planner on an Uno, until `[OPT:]` says otherwise.
const DEFAULT_PLANNER_BLOCKS: u16 = 15;

/// Quiet time after the banner before setup talks to the board.
const SETTLE: std::time::Duration = std::time::Duration::from_millis(150);

type Reader = Box<dyn AsyncRead + Send + Unpin>;
type Writer = Box<dyn AsyncWrite + Send + Unpin>;

enum Ctl {
    Command(MillCommand),
    Stream {
        program: Program,
        events: mpsc::Sender<StreamEvent>,
    },
    /// Read the mill's offsets and settings before a job.
    Setup(oneshot::Sender<Result<MillSetup, LinkError>>),
    /// Homing or work zero between jobs.
    Operate {
        op: SetupOp,
        reply: oneshot::Sender<Result<SetupDone, LinkError>>,
    },
}

pub struct SerialLink {
    ctl: mpsc::UnboundedSender<Ctl>,
    status: watch::Receiver<MillStatus>,
    streaming: Arc<AtomicBool>,
    trust: Arc<Mutex<PositionTrust>>,
}

/// The position epoch a link starts at: epochs of an earlier daemon never come back.
fn first_epoch() -> u64 {
    now_ms().saturating_mul(1000)
}

impl SerialLink {
    /// Starts the connection task on the current runtime.
    pub fn spawn(serial: SerialSettings, machine: MachineSettings, timing: Timing) -> SerialLink {
        let (ctl, rx) = mpsc::unbounded_channel();
        let (tx, status) = watch::channel(MillStatus::disconnected(Some("connecting".into())));
        let streaming = Arc::new(AtomicBool::new(false));
        let trust = Arc::new(Mutex::new(PositionTrust {
            epoch: first_epoch(),
            lost: Some("the daemon started".into()),
            set_by: None,
            set_at_ms: None,
        }));
        let task = Task::new(
            serial,
            machine,
            timing,
            rx,
            tx,
            streaming.clone(),
            trust.clone(),
        );
        tokio::spawn(task.run());
        SerialLink {
            ctl,
            status,
            streaming,
            trust,
        }
    }
}

impl MillLink for SerialLink {
    fn command(&self, cmd: MillCommand) -> Result<(), LinkError> {
        let st = self.status.borrow().clone();
        if !st.connected {
            return Err(LinkError::NotConnected(st.last_problem));
        }
        if cmd == MillCommand::Unlock && self.streaming.load(Ordering::SeqCst) {
            return Err(LinkError::Busy("a program is streaming".into()));
        }
        self.ctl
            .send(Ctl::Command(cmd))
            .map_err(|_| LinkError::NotConnected(Some("link task ended".into())))
    }

    fn status(&self) -> watch::Receiver<MillStatus> {
        self.status.clone()
    }

    fn start_stream(
        &self,
        _job_id: u64,
        program: Program,
        events: mpsc::Sender<StreamEvent>,
    ) -> Result<(), LinkError> {
        let st = self.status.borrow().clone();
        if !st.connected {
            return Err(LinkError::NotConnected(st.last_problem));
        }
        if st.state != "Idle" {
            return Err(LinkError::Busy(format!(
                "the mill is {}, not Idle",
                st.state
            )));
        }
        if self.streaming.swap(true, Ordering::SeqCst) {
            return Err(LinkError::Busy("a program is already streaming".into()));
        }
        self.ctl
            .send(Ctl::Stream { program, events })
            .map_err(|_| LinkError::NotConnected(Some("link task ended".into())))
    }

    fn read_setup(&self) -> Result<oneshot::Receiver<Result<MillSetup, LinkError>>, LinkError> {
        let st = self.status.borrow().clone();
        if !st.connected {
            return Err(LinkError::NotConnected(st.last_problem));
        }
        let (tx, rx) = oneshot::channel();
        self.ctl
            .send(Ctl::Setup(tx))
            .map_err(|_| LinkError::NotConnected(Some("link task ended".into())))?;
        Ok(rx)
    }

    fn position_trust(&self) -> PositionTrust {
        lock_trust(&self.trust).clone()
    }

    fn operate(&self, op: SetupOp) -> oneshot::Receiver<Result<SetupDone, LinkError>> {
        let (tx, rx) = oneshot::channel();
        let st = self.status.borrow().clone();
        let refusal = if !st.connected {
            Some(LinkError::NotConnected(st.last_problem))
        } else if self.streaming.load(Ordering::SeqCst) {
            Some(LinkError::Busy("a program is streaming".into()))
        } else {
            setup_ops::refusal(op, &st.state)
        };
        match refusal {
            Some(e) => {
                let _ = tx.send(Err(e));
            }
            None => {
                if let Err(mpsc::error::SendError(Ctl::Operate { reply, .. })) =
                    self.ctl.send(Ctl::Operate { op, reply: tx })
                {
                    let _ =
                        reply.send(Err(LinkError::NotConnected(Some("link task ended".into()))));
                }
            }
        }
        rx
    }
}

/// The trust state, even if a panic poisoned its lock (it is plain data, always whole).
fn lock_trust(t: &Mutex<PositionTrust>) -> std::sync::MutexGuard<'_, PositionTrust> {
    t.lock().unwrap_or_else(|e| e.into_inner())
}

fn state_name(s: &MachineState) -> String {
    match s {
        MachineState::Idle => "Idle".into(),
        MachineState::Run => "Run".into(),
        MachineState::Hold(n) => format!("Hold:{n}"),
        MachineState::Jog => "Jog".into(),
        MachineState::Alarm => "Alarm".into(),
        MachineState::Door(n) => format!("Door:{n}"),
        MachineState::Check => "Check".into(),
        MachineState::Home => "Home".into(),
        MachineState::Sleep => "Sleep".into(),
    }
}

fn error_text(code: u8) -> String {
    match GrblError::from_code(code) {
        Some(e) => format!("error:{code} ({})", e.text()),
        None => format!("error:{code}"),
    }
}

fn alarm_text(code: u8) -> String {
    match AlarmCode::from_code(code) {
        Some(a) => format!("ALARM:{code} ({})", a.text()),
        None => format!("ALARM:{code}"),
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

/// Opens the port raw and exclusive (a second daemon on the same mill fails here). Works for
/// a pseudo-terminal too, where the baud rate means nothing.
async fn open(path: &Path, baud: u32) -> std::io::Result<(Reader, Writer)> {
    let real = std::fs::canonicalize(path)?;
    let port = tokio_serial::SerialStream::open(&tokio_serial::new(real.to_string_lossy(), baud))
        .map_err(std::io::Error::other)?;
    let (r, w) = tokio::io::split(port);
    Ok((Box::new(r), Box::new(w)))
}

struct Task {
    serial: SerialSettings,
    machine: MachineSettings,
    timing: Timing,
    ctl: mpsc::UnboundedReceiver<Ctl>,
    status: watch::Sender<MillStatus>,
    streaming: Arc<AtomicBool>,
    /// The one reader of the mill's bytes for the whole connection.
    parser: MessageParser,
    /// Planner blocks, from `[OPT:]`.
    planner_blocks: u16,
    /// Why the mill was in alarm when the connection was set up, if it was.
    at_connect: Option<String>,
    /// Position epochs and who set the position, shared with the link's handle.
    trust: Arc<Mutex<PositionTrust>>,
}

enum Got {
    Msg(Message),
    Ctl(Option<Ctl>),
    Timeout,
}

impl Task {
    fn new(
        serial: SerialSettings,
        machine: MachineSettings,
        timing: Timing,
        ctl: mpsc::UnboundedReceiver<Ctl>,
        status: watch::Sender<MillStatus>,
        streaming: Arc<AtomicBool>,
        trust: Arc<Mutex<PositionTrust>>,
    ) -> Task {
        Task {
            serial,
            machine,
            timing,
            ctl,
            status,
            streaming,
            parser: MessageParser::new(),
            planner_blocks: DEFAULT_PLANNER_BLOCKS,
            at_connect: None,
            trust,
        }
    }

    /// The machine position may be wrong from now on.
    fn position_lost(&self, why: String) {
        tracing::warn!("mill position may be lost: {why}");
        let mut t = lock_trust(&self.trust);
        t.epoch += 1;
        t.lost = Some(why);
        t.set_by = None;
        t.set_at_ms = None;
    }

    /// The operator set the position again (homed, or set work zero).
    fn position_set(&self, how: String) {
        let mut t = lock_trust(&self.trust);
        t.set_by = Some(how);
        t.set_at_ms = Some(now_ms());
    }

    /// An alarm that GRBL says loses the machine position starts a new epoch.
    fn alarm_seen(&self, code: u8) {
        if AlarmCode::from_code(code).is_none_or(AlarmCode::position_lost) {
            self.position_lost(alarm_text(code));
        }
    }

    async fn run(mut self) {
        let mut backoff = self.timing.reconnect_min;
        loop {
            let problem = match open(&self.serial.port, self.serial.baud).await {
                Ok((r, w)) => {
                    let started = Instant::now();
                    let p = self.session(r, w).await;
                    if started.elapsed() > self.timing.reconnect_max {
                        backoff = self.timing.reconnect_min;
                    }
                    p
                }
                Err(e) => Some(format!("{}: {e}", self.serial.port.display())),
            };
            let Some(problem) = problem else { return };
            tracing::warn!(
                "mill link: {problem}; retrying in {} ms",
                backoff.as_millis()
            );
            self.status
                .send_replace(MillStatus::disconnected(Some(problem.clone())));
            let until = Instant::now() + backoff;
            loop {
                tokio::select! {
                    _ = tokio::time::sleep_until(until) => break,
                    c = self.ctl.recv() => match c {
                        None => return,
                        Some(c) => self.refuse(c, &problem),
                    },
                }
            }
            backoff = (backoff * 2).min(self.timing.reconnect_max);
        }
    }

    fn refuse(&self, c: Ctl, problem: &str) {
        match c {
            Ctl::Stream { events, .. } => {
                self.streaming.store(false, Ordering::SeqCst);
                let _ = events.try_send(StreamEvent::Failed {
                    reason: StopReason::refused(
                        Check::Link,
                        format!("no mill connected ({problem})"),
                    ),
                });
            }
            Ctl::Operate { reply, .. } => {
                let _ = reply.send(Err(LinkError::NotConnected(Some(problem.to_string()))));
            }
            Ctl::Setup(reply) => {
                let _ = reply.send(Err(LinkError::NotConnected(Some(problem.into()))));
            }
            Ctl::Command(_) => {}
        }
    }

    /// The next message from the connection's parser, reading more bytes as needed, until
    /// `deadline`. With `ctl`, a control message ends the wait too; bytes already arrived
    /// are read first, so a command never overtakes what the mill has said.
    async fn read_msg(
        &mut self,
        r: &mut Reader,
        deadline: Instant,
        ctl: bool,
    ) -> Result<Got, String> {
        let mut buf = [0u8; 512];
        loop {
            match self.parser.next() {
                Ok(Some(m)) => return Ok(Got::Msg(m)),
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!("mill sent garbage: {e}");
                    continue;
                }
            }
            tokio::select! {
                biased;
                n = r.read(&mut buf) => match n {
                    Ok(0) => return Err("the port closed (end of file)".into()),
                    Ok(n) => self.parser.push(&buf[..n]),
                    Err(e) => return Err(format!("read: {e}")),
                },
                c = self.ctl.recv(), if ctl => return Ok(Got::Ctl(c)),
                _ = tokio::time::sleep_until(deadline) => return Ok(Got::Timeout),
            }
        }
    }

    /// Reads until one message arrives, a control message, or `deadline`.
    async fn next(&mut self, r: &mut Reader, deadline: Instant) -> Result<Got, String> {
        self.read_msg(r, deadline, true).await
    }

    /// Like `next` but leaves control messages queued for later (setup only).
    async fn next_msg(
        &mut self,
        r: &mut Reader,
        deadline: Instant,
    ) -> Result<Option<Message>, String> {
        match self.read_msg(r, deadline, false).await? {
            Got::Msg(m) => Ok(Some(m)),
            _ => Ok(None),
        }
    }

    /// Sends `line` and collects messages until its `ok`; control messages wait.
    async fn query(
        &mut self,
        r: &mut Reader,
        w: &mut Writer,
        line: &[u8],
    ) -> Result<Vec<Message>, String> {
        write(w, line).await?;
        let deadline = Instant::now() + self.timing.banner_timeout;
        let mut got = Vec::new();
        loop {
            match self.next_msg(r, deadline).await? {
                Some(Message::Ok) => return Ok(got),
                Some(Message::Error(c)) => {
                    return Err(format!(
                        "{} answered {}",
                        String::from_utf8_lossy(line).trim(),
                        error_text(c)
                    ))
                }
                Some(Message::Banner { .. }) => return Err("the mill reset during setup".into()),
                Some(m) => got.push(m),
                None => {
                    return Err(format!(
                        "no answer to {}",
                        String::from_utf8_lossy(line).trim()
                    ))
                }
            }
        }
    }

    /// One connection; `None` when the daemon is going away, else why the link ended.
    async fn session(&mut self, mut r: Reader, mut w: Writer) -> Option<String> {
        self.parser.clear();
        // What happened to the board while no link was open is unknown, and opening the port
        // may reset it (DTR) as the setup's reset may not keep a moving axis in place.
        self.position_lost("the link to the mill was (re)opened and the board reset".into());
        match self.setup(&mut r, &mut w).await {
            Ok(rx) => self.idle(&mut r, &mut w, rx).await,
            Err(e) => Some(e),
        }
    }

    /// Resets the board, waits for the banner, reads `$I` and `$$`; returns the RX size.
    async fn setup(&mut self, r: &mut Reader, w: &mut Writer) -> Result<usize, String> {
        self.at_connect = None;
        write(w, &[Realtime::SoftReset.byte()]).await?;
        let deadline = Instant::now() + self.timing.banner_timeout;
        loop {
            match self.next_msg(r, deadline).await? {
                Some(Message::Banner { version }) => {
                    tracing::info!("mill: Grbl {version}");
                    break;
                }
                Some(m) => self.note_at_connect(&m),
                None => {
                    return Err(format!(
                        "no Grbl banner within {} ms of a reset",
                        self.timing.banner_timeout.as_millis()
                    ))
                }
            }
        }
        // Opening a port resets an Arduino (DTR) as well: a second banner may follow ours.
        // Wait until the board has been quiet for a moment before talking to it.
        while let Some(m) = self.next_msg(r, Instant::now() + SETTLE).await? {
            if let Message::Banner { .. } = m {
                tracing::debug!("mill: a second banner (reset on open)");
            }
            self.note_at_connect(&m);
        }
        if let Some(p) = &self.at_connect {
            tracing::warn!("mill in alarm at connect: {p}");
        }
        let mut rx = isomill_protocol::streamer::DEFAULT_RX_BUFFER;
        for m in self.query(r, w, b"$I\n").await? {
            if let Message::Options {
                rx_buffer,
                planner_blocks,
                ..
            } = m
            {
                rx = usize::from(rx_buffer).max(isomill_protocol::streamer::MIN_RX_BUFFER);
                self.planner_blocks = planner_blocks;
            }
        }
        let mut report_mask = None;
        for m in self.query(r, w, b"$$\n").await? {
            if let Message::Setting { id, value } = m {
                if id == 10 {
                    report_mask = value.trim().parse::<u8>().ok();
                }
                if (130..=132).contains(&id) {
                    let axis = usize::from(id - 130);
                    let want = self.machine.travel_mm[axis];
                    match value.parse::<f64>() {
                        Ok(v) if (v - want).abs() <= 1e-3 => {}
                        _ => tracing::warn!(
                            "mill ${id}={value} but the config says machine.travel_mm = {want}"
                        ),
                    }
                }
            }
        }
        // Which lines are executed (not only buffered) is read from the planner's free
        // blocks, `Bf:` in the status report: `$10` bit 1. Turn it on when it is off; the
        // EEPROM write is a line of its own, answered before anything else is sent.
        if let Some(mask) = report_mask {
            if mask & 2 == 0 {
                let line = format!("$10={}\n", mask | 2);
                tracing::info!("mill: {}: status reports get the buffer state", line.trim());
                self.query(r, w, line.as_bytes()).await?;
            }
        }
        Ok(rx)
    }

    fn publish_status(&self, r: &StatusReport) {
        let mpos = match r.position {
            Position::Machine(p) => Some(p),
            Position::Work(p) => r.wco.map(|o| [p[0] + o[0], p[1] + o[1], p[2] + o[2]]),
        };
        self.status.send_modify(|s| {
            s.connected = true;
            s.state = state_name(&r.state);
            if mpos.is_some() {
                s.mpos = mpos;
            }
            if let Some((f, _, _)) = r.overrides {
                s.feed_override = Some(u32::from(f));
            }
        });
    }

    /// Keeps what says the mill is in alarm while connecting: the alarm itself, or GRBL's
    /// request to unlock (after a reset, a locked mill says only that).
    fn note_at_connect(&mut self, m: &Message) {
        match m {
            Message::Alarm(c) => {
                self.at_connect = Some(format!("{} at connect", alarm_text(*c)));
            }
            // GRBL repeats no code after a reset, and a port opened mid-motion may lose the
            // ALARM line itself: name the usual cause with the table's text.
            Message::Feedback(t) if t.contains("to unlock") && self.at_connect.is_none() => {
                self.at_connect = Some(format!(
                    "the mill is in Alarm at connect ([MSG:{t}]), from before this \
                     connection; if it was moving when the link was reset (a daemon restart \
                     mid-job) that is {}",
                    alarm_text(AlarmCode::AbortDuringCycle as u8)
                ));
            }
            _ => {}
        }
    }

    fn problem(&self, p: String) {
        self.status.send_modify(|s| s.last_problem = Some(p));
    }

    /// Connected, no program: poll status, pass operator commands on.
    async fn idle(&mut self, r: &mut Reader, w: &mut Writer, rx: usize) -> Option<String> {
        let poll = self.timing.status_poll;
        let mut missed = 0u32;
        let mut outstanding = false;
        // Lines sent from here (`$X`) whose `ok` has not come: a stream must not start
        // before it, or the streamer would count that `ok` as its own line's.
        let mut unanswered = 0usize;
        let mut next_poll = Instant::now();
        let at_connect = self.at_connect.clone();
        self.status.send_modify(|s| {
            s.connected = true;
            s.last_problem = at_connect;
        });
        loop {
            if Instant::now() >= next_poll {
                if outstanding {
                    missed += 1;
                    if missed >= self.timing.dead_after_polls {
                        return Some(format!("no status report for {missed} polls: link dead"));
                    }
                } else {
                    if let Err(e) = write(w, &[Realtime::StatusQuery.byte()]).await {
                        return Some(e);
                    }
                    outstanding = true;
                }
                next_poll = Instant::now() + poll;
            }
            match self.next(r, next_poll).await {
                Err(e) => return Some(e),
                Ok(Got::Timeout) => {}
                Ok(Got::Ctl(None)) => return None,
                Ok(Got::Msg(m)) => match m {
                    Message::Status(s) => {
                        outstanding = false;
                        missed = 0;
                        self.publish_status(&s);
                    }
                    Message::Banner { .. } => {
                        unanswered = 0;
                        self.problem("the mill reset by itself".into());
                        self.position_lost("the mill reset by itself (a banner)".into());
                    }
                    Message::Alarm(c) => {
                        self.problem(alarm_text(c));
                        self.alarm_seen(c);
                    }
                    Message::Error(c) => {
                        unanswered = unanswered.saturating_sub(1);
                        self.problem(error_text(c));
                    }
                    Message::Ok => unanswered = unanswered.saturating_sub(1),
                    _ => {}
                },
                Ok(Got::Ctl(Some(Ctl::Operate { op, reply }))) => {
                    let (done, link) = self.setup_op(r, w, op).await;
                    let _ = reply.send(done);
                    outstanding = false;
                    next_poll = Instant::now();
                    if let Some(e) = link {
                        return Some(e);
                    }
                }
                Ok(Got::Ctl(Some(Ctl::Command(c)))) => {
                    let bytes: Vec<u8> = match c {
                        MillCommand::Hold => vec![Realtime::FeedHold.byte()],
                        MillCommand::Resume => vec![Realtime::CycleStart.byte()],
                        // Not streaming: nothing to lose but motion; hold then reset.
                        MillCommand::Abort => {
                            vec![Realtime::FeedHold.byte(), Realtime::SoftReset.byte()]
                        }
                        MillCommand::Unlock => {
                            unanswered += 1;
                            b"$X\n".to_vec()
                        }
                        MillCommand::FeedOverride(d) => override_bytes(d),
                    };
                    if let Err(e) = write(w, &bytes).await {
                        return Some(e);
                    }
                }
                Ok(Got::Ctl(Some(Ctl::Setup(reply)))) => {
                    let got = self.read_setup(r, w).await;
                    outstanding = false;
                    let _ = reply.send(got.map_err(LinkError::Refused));
                }
                Ok(Got::Ctl(Some(Ctl::Stream { program, events }))) => {
                    if let Err(why) = self.await_answers(r, &mut unanswered).await {
                        self.streaming.store(false, Ordering::SeqCst);
                        let _ = events.try_send(StreamEvent::Failed {
                            reason: StopReason::MillFault {
                                line: None,
                                detail: why.clone(),
                            },
                        });
                        return Some(why);
                    }
                    let end = self.stream(r, w, rx, program, &events).await;
                    self.streaming.store(false, Ordering::SeqCst);
                    outstanding = false;
                    if let Err(e) = end {
                        // Whatever broke the link (a failed write as much as a failed read),
                        // the job is interrupted, not failed: it may be resumed. A stream
                        // that already said so has dropped nothing, and a second report to a
                        // runner that has moved on goes nowhere.
                        let _ = events
                            .send(StreamEvent::LinkLost {
                                line: None,
                                reason: format!("the link failed during the job: {e}"),
                            })
                            .await;
                        return Some(e);
                    }
                }
            }
        }
    }
}

impl Task {
    /// Reads until every line the idle loop sent is answered (a reset answers them all).
    async fn await_answers(
        &mut self,
        r: &mut Reader,
        unanswered: &mut usize,
    ) -> Result<(), String> {
        let deadline = Instant::now() + self.timing.banner_timeout;
        while *unanswered > 0 {
            match self.next_msg(r, deadline).await? {
                None => {
                    return Err(format!(
                        "the mill did not answer $X within {} ms",
                        self.timing.banner_timeout.as_millis()
                    ))
                }
                Some(Message::Ok) => *unanswered -= 1,
                Some(Message::Error(c)) => {
                    *unanswered -= 1;
                    self.problem(error_text(c));
                }
                Some(Message::Banner { .. }) => {
                    *unanswered = 0;
                    self.problem("the mill reset by itself".into());
                    self.position_lost("the mill reset by itself (a banner)".into());
                }
                Some(Message::Alarm(c)) => {
                    self.problem(alarm_text(c));
                    self.alarm_seen(c);
                }
                Some(Message::Status(s)) => self.publish_status(&s),
                Some(_) => {}
            }
        }
        Ok(())
    }
}

async fn write(w: &mut Writer, bytes: &[u8]) -> Result<(), String> {
    w.write_all(bytes)
        .await
        .map_err(|e| format!("write: {e}"))?;
    w.flush().await.map_err(|e| format!("write: {e}"))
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
}
