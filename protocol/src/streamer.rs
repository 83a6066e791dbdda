//! A sans-IO sender for a prepared [`Program`].
//!
//! Feed it what the mill sends ([`Streamer::handle_bytes`]) and the clock
//! ([`Streamer::handle_timeout`]); take what to write from [`Streamer::poll_transmit`] and
//! what happened from [`Streamer::poll_event`]. Time is a [`Duration`] since any epoch
//! the caller likes (it must not go backwards).
//!
//! Flow control is GRBL character counting: one FIFO of the byte lengths of sent,
//! unanswered lines; a line goes out only while the FIFO's sum plus its length stays within
//! the RX buffer budget (128 bytes unless configured, updated from `[OPT:…]`); each `ok` or
//! `error:N` pops the oldest. Realtime bytes and push messages never count.
//!
//! `$` lines and EEPROM writes ([`SendKind::Exclusive`]) are sent alone on an empty
//! planner: the streamer waits for every line in flight to be answered, sends a `G4P0`
//! barrier (GRBL answers a zero dwell only once the planner is empty), waits for its `ok`,
//! then sends the line and waits for its answer before streaming on. A barrier is internal:
//! it produces no line event. A barrier refused with error:9 (G-code locked in Alarm or
//! Jog) still counts as passed, so `$X` and `$H` work from an alarm; any other refusal
//! halts.
//!
//! Completion is the last line's answer followed by a status report in `Idle` (or `Check`
//! in check mode); a `?` is sent right after the last answer to learn it quickly.
//!
//! ```
//! use isomill_protocol::{Event, Program, Streamer, StreamerConfig};
//! use std::time::Duration;
//!
//! let program = Program::from_text("G21 G90\nG1 X10 F500 (cut)\n").unwrap();
//! let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
//! let now = Duration::ZERO;
//! s.start(now);
//! let mut wire = Vec::new();
//! while let Some(bytes) = s.poll_transmit() {
//!     wire.extend(bytes); // write to the serial port
//! }
//! assert_eq!(wire, b"?G21G90\nG1X10F500\n");
//! // What the mill answered:
//! s.handle_bytes(b"ok\r\nok\r\n<Idle|MPos:10.000,0.000,0.000|FS:0,0>\r\n", now);
//! let events: Vec<Event> = std::iter::from_fn(|| s.poll_event()).collect();
//! assert_eq!(events[0], Event::LineAcked { line: 1 });
//! assert_eq!(events[1], Event::LineAcked { line: 2 });
//! assert_eq!(events.last(), Some(&Event::ProgramComplete));
//! ```

use crate::framing::MessageParser;
use crate::message::{Message, ParseError};
use crate::preparse::MAX_LINE_CHARS;
use crate::program::{Program, SendKind};
use crate::realtime::Realtime;
use crate::status::{MachineState, StatusReport};
use std::collections::VecDeque;
use std::time::Duration;
use thiserror::Error;

/// GRBL 1.1h's RX buffer.
pub const DEFAULT_RX_BUFFER: usize = 128;
/// The smallest usable budget: the longest line plus its `\n`.
pub const MIN_RX_BUFFER: usize = MAX_LINE_CHARS + 1;
/// The empty-planner barrier.
pub const BARRIER: &[u8] = b"G4P0\n";

/// Status poll period once every line is answered and only the mill's Idle is awaited.
pub const COMPLETION_POLL: Duration = Duration::from_millis(10);

/// Status poll period of an abort waiting for the mill to stop when no status interval is
/// configured.
pub const ABORT_POLL: Duration = Duration::from_millis(50);

/// How lines are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StreamMode {
    /// Character counting against the RX buffer.
    CharacterCounting,
    /// One line at a time, each waiting for its answer (slow; a benchmark baseline).
    SendResponse,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamerConfig {
    /// Bytes the mill's RX buffer holds.
    pub rx_buffer_size: usize,
    pub mode: StreamMode,
    /// How often to send `?`; `None` disables polling.
    pub status_interval: Option<Duration>,
    /// Stop sending after the first `error:N` (lines already sent still run on the mill).
    pub stop_on_error: bool,
    /// Take the RX buffer size from `[OPT:…,rx]` when the mill reports it.
    pub follow_reported_rx_size: bool,
}

impl Default for StreamerConfig {
    fn default() -> Self {
        StreamerConfig {
            rx_buffer_size: DEFAULT_RX_BUFFER,
            mode: StreamMode::CharacterCounting,
            status_interval: Some(Duration::from_millis(200)),
            stop_on_error: true,
            follow_reported_rx_size: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ConfigError {
    #[error("rx_buffer_size {0} is smaller than {MIN_RX_BUFFER} bytes (the longest line GRBL accepts, with its newline)")]
    RxBufferTooSmall(usize),
}

/// Why sending stopped before the end.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HaltReason {
    /// A line was refused and `stop_on_error` is set.
    Rejected {
        line: usize,
        code: u8,
    },
    Alarm(u8),
    /// The mill reset by itself; these lines were sent and never answered.
    Reset {
        unacked: Vec<usize>,
    },
    /// The `G4P0` barrier before an exclusive line was refused.
    BarrierRejected(u8),
}

/// What happened, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// `ok` for the line with this source line number.
    LineAcked {
        line: usize,
    },
    /// `error:code` for the line with this source line number.
    LineRejected {
        line: usize,
        code: u8,
    },
    Alarm {
        code: u8,
    },
    Status(StatusReport),
    /// Any other message (`[MSG:…]`, `[GC:…]`, `$n=`, `>…:ok`, …).
    Feedback(Message),
    /// The banner: the mill (re)started.
    ResetSeen,
    /// Sending stopped; answers for lines in flight are still reported.
    Halted(HaltReason),
    ProgramComplete,
    /// The abort finished with a soft reset; these lines were never answered.
    Aborted {
        unacked: Vec<usize>,
    },
    /// An `ok`/`error` with nothing in flight: the count has drifted.
    UnexpectedResponse(Message),
    /// A line from the mill that is not GRBL's.
    Garbled(ParseError),
}

/// What was in flight when [`Streamer::abort`] was called.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AbortReport {
    /// Source line numbers sent and not yet answered, oldest first.
    pub in_flight: Vec<usize>,
    /// Source line number of the first line never sent.
    pub next_unsent: Option<usize>,
}

/// Where the streamer is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Phase {
    NotStarted,
    Streaming,
    Halted(HaltReason),
    /// Feed hold sent; waiting for a stopped state, then the reset's banner.
    Aborting {
        reset_sent: bool,
    },
    Aborted,
    Complete,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Entry {
    Line {
        index: usize,
        len: usize,
        exclusive: bool,
    },
    Barrier,
}

impl Entry {
    fn len(&self) -> usize {
        match self {
            Entry::Line { len, .. } => *len,
            Entry::Barrier => BARRIER.len(),
        }
    }
}

pub struct Streamer {
    program: Program,
    cfg: StreamerConfig,
    budget: usize,
    next: usize,
    fifo: VecDeque<Entry>,
    in_flight: usize,
    realtime: VecDeque<u8>,
    events: VecDeque<Event>,
    parser: MessageParser,
    phase: Phase,
    paused: bool,
    /// The exclusive line whose barrier has been answered.
    barrier_done_for: Option<usize>,
    next_status: Option<Duration>,
    awaiting_idle: bool,
    statuses_since_abort: u32,
    answered: usize,
}

impl Streamer {
    pub fn new(program: Program, cfg: StreamerConfig) -> Result<Streamer, ConfigError> {
        if cfg.rx_buffer_size < MIN_RX_BUFFER {
            return Err(ConfigError::RxBufferTooSmall(cfg.rx_buffer_size));
        }
        Ok(Streamer {
            program,
            budget: cfg.rx_buffer_size,
            cfg,
            next: 0,
            fifo: VecDeque::new(),
            in_flight: 0,
            realtime: VecDeque::new(),
            events: VecDeque::new(),
            parser: MessageParser::new(),
            phase: Phase::NotStarted,
            paused: false,
            barrier_done_for: None,
            next_status: None,
            awaiting_idle: false,
            statuses_since_abort: 0,
            answered: 0,
        })
    }

    /// Starts sending (and polling status, first `?` at once).
    pub fn start(&mut self, now: Duration) {
        if self.phase != Phase::NotStarted {
            return;
        }
        self.phase = Phase::Streaming;
        self.queue_realtime(Realtime::StatusQuery);
        self.next_status = self.cfg.status_interval.map(|i| now + i);
        self.check_all_answered();
    }

    /// Bytes to write to the mill, if any: queued realtime bytes first, else one line.
    pub fn poll_transmit(&mut self) -> Option<Vec<u8>> {
        if !self.realtime.is_empty() {
            return Some(self.realtime.drain(..).collect());
        }
        if self.phase != Phase::Streaming || self.paused || self.next >= self.program.len() {
            return None;
        }
        let line = &self.program.lines[self.next];
        let len = line.bytes.len();
        if self.fifo.iter().any(|e| {
            matches!(
                e,
                Entry::Line {
                    exclusive: true,
                    ..
                }
            )
        }) {
            return None;
        }
        if line.kind == SendKind::Exclusive {
            if !self.fifo.is_empty() {
                return None;
            }
            if self.barrier_done_for != Some(self.next) {
                self.push_entry(Entry::Barrier);
                return Some(BARRIER.to_vec());
            }
        } else if self.cfg.mode == StreamMode::SendResponse && !self.fifo.is_empty() {
            return None;
        }
        if self.in_flight + len > self.budget {
            return None;
        }
        let bytes = line.bytes.clone();
        self.push_entry(Entry::Line {
            index: self.next,
            len,
            exclusive: line.kind == SendKind::Exclusive,
        });
        self.next += 1;
        Some(bytes)
    }

    fn push_entry(&mut self, e: Entry) {
        self.in_flight += e.len();
        self.fifo.push_back(e);
    }

    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When [`Streamer::handle_timeout`] wants to be called next.
    pub fn poll_timeout(&self) -> Option<Duration> {
        match self.phase {
            Phase::Streaming | Phase::Halted(_) | Phase::Aborting { .. } => self.next_status,
            _ => None,
        }
    }

    /// Sends `?` when the status interval has passed.
    pub fn handle_timeout(&mut self, now: Duration) {
        if let (Some(t), Some(interval)) = (self.poll_timeout(), self.poll_interval()) {
            if now >= t {
                self.queue_realtime(Realtime::StatusQuery);
                self.next_status = Some(now + interval);
            }
        }
    }

    /// The status poll period now: an abort polls even when polling is off, or it would
    /// never see the mill stop.
    fn poll_interval(&self) -> Option<Duration> {
        match self.phase {
            Phase::Aborting { .. } => Some(self.cfg.status_interval.unwrap_or(ABORT_POLL)),
            _ => self.cfg.status_interval,
        }
    }

    /// Bytes received from the mill.
    pub fn handle_bytes(&mut self, bytes: &[u8], now: Duration) {
        self.parser.push(bytes);
        loop {
            match self.parser.next() {
                Ok(Some(m)) => self.handle_message(m, now),
                Ok(None) => break,
                Err(e) => self.events.push_back(Event::Garbled(e)),
            }
        }
    }

    /// One parsed message from the mill.
    pub fn handle_message(&mut self, msg: Message, now: Duration) {
        match msg {
            Message::Ok | Message::Error(_) => self.handle_response(msg),
            Message::Alarm(code) => {
                self.events.push_back(Event::Alarm { code });
                if self.phase == Phase::Streaming {
                    self.halt(HaltReason::Alarm(code));
                }
            }
            Message::Banner { .. } => self.handle_reset(),
            Message::Status(r) => self.handle_status(r, now),
            Message::Options { rx_buffer, .. } => {
                if self.cfg.follow_reported_rx_size {
                    self.budget = usize::from(rx_buffer).max(MIN_RX_BUFFER);
                }
                self.events.push_back(Event::Feedback(msg));
            }
            other => self.events.push_back(Event::Feedback(other)),
        }
    }

    fn handle_response(&mut self, msg: Message) {
        let Some(entry) = self.fifo.pop_front() else {
            self.events.push_back(Event::UnexpectedResponse(msg));
            return;
        };
        self.in_flight -= entry.len();
        let code = match msg {
            Message::Error(c) => Some(c),
            _ => None,
        };
        match entry {
            Entry::Barrier => match code {
                // error:9: G-code is locked because the mill is in Alarm (or Jog): its planner
                // is empty or jogging, and `$` lines like `$X` must still get through.
                None | Some(9) => self.barrier_done_for = Some(self.next),
                Some(c) => {
                    if self.phase == Phase::Streaming {
                        self.halt(HaltReason::BarrierRejected(c));
                    }
                }
            },
            Entry::Line { index, .. } => {
                let line = self.program.lines[index].source_line;
                self.answered += 1;
                match code {
                    None => self.events.push_back(Event::LineAcked { line }),
                    Some(code) => {
                        self.events.push_back(Event::LineRejected { line, code });
                        if self.cfg.stop_on_error && self.phase == Phase::Streaming {
                            self.halt(HaltReason::Rejected { line, code });
                        }
                    }
                }
            }
        }
        self.check_all_answered();
    }

    fn check_all_answered(&mut self) {
        if self.phase == Phase::Streaming
            && self.next >= self.program.len()
            && self.fifo.is_empty()
            && !self.awaiting_idle
        {
            self.awaiting_idle = true;
            self.queue_realtime(Realtime::StatusQuery);
        }
    }

    fn handle_status(&mut self, r: StatusReport, now: Duration) {
        let state = r.state;
        self.events.push_back(Event::Status(r));
        match self.phase {
            Phase::Streaming if self.awaiting_idle => {
                if matches!(state, MachineState::Idle | MachineState::Check) {
                    self.phase = Phase::Complete;
                    self.events.push_back(Event::ProgramComplete);
                } else if let Some(t) = self.next_status {
                    // Every line is answered: the job's end shows only in a report, so ask
                    // again soon. One `?` at a time (the next waits for this answer), so a
                    // slow link is never flooded.
                    self.next_status = Some(t.min(now + COMPLETION_POLL));
                }
            }
            Phase::Aborting { reset_sent: false } => {
                self.statuses_since_abort += 1;
                // The first report may predate the hold, so Idle counts only from the second.
                let stopped = match state {
                    MachineState::Hold(0)
                    | MachineState::Alarm
                    | MachineState::Check
                    | MachineState::Sleep
                    | MachineState::Door(0)
                    | MachineState::Door(1) => true,
                    MachineState::Idle => self.statuses_since_abort >= 2,
                    _ => false,
                };
                if stopped {
                    self.reset_now();
                } else {
                    // The next `?` at the poll period, not at once: asked back to back, the
                    // queries fill the link while the mill decelerates.
                    let due = now + self.poll_interval().unwrap_or(ABORT_POLL);
                    self.next_status = Some(self.next_status.map_or(due, |t| t.min(due)));
                }
            }
            _ => {}
        }
    }

    fn handle_reset(&mut self) {
        self.events.push_back(Event::ResetSeen);
        let unacked = self.take_unacked();
        match self.phase {
            Phase::NotStarted | Phase::Complete | Phase::Aborted => {}
            Phase::Aborting { .. } => {
                self.phase = Phase::Aborted;
                self.events.push_back(Event::Aborted { unacked });
            }
            Phase::Streaming => self.halt(HaltReason::Reset { unacked }),
            Phase::Halted(_) => {
                if !unacked.is_empty() {
                    self.events
                        .push_back(Event::Halted(HaltReason::Reset { unacked }));
                }
            }
        }
    }

    fn take_unacked(&mut self) -> Vec<usize> {
        let lines = self.in_flight_lines();
        self.fifo.clear();
        self.in_flight = 0;
        lines
    }

    fn halt(&mut self, reason: HaltReason) {
        self.phase = Phase::Halted(reason.clone());
        self.events.push_back(Event::Halted(reason));
    }

    fn queue_realtime(&mut self, r: Realtime) {
        let b = r.byte();
        // A second `?` before the first is answered is ignored by GRBL anyway.
        if !(r == Realtime::StatusQuery && self.realtime.contains(&b)) {
            self.realtime.push_back(b);
        }
    }

    /// Queues any realtime command (overrides, coolant toggles, …).
    pub fn send_realtime(&mut self, r: Realtime) {
        self.queue_realtime(r);
    }

    /// Feed hold: sends `!` and stops sending lines until [`Streamer::resume`].
    pub fn hold(&mut self) {
        self.paused = true;
        self.queue_realtime(Realtime::FeedHold);
    }

    /// Cycle start: sends `~` and sends lines again.
    pub fn resume(&mut self) {
        self.paused = false;
        self.queue_realtime(Realtime::CycleStart);
    }

    /// Stops for good, keeping the machine position: no more lines, feed hold, and once a
    /// status report shows the machine stopped, a soft reset; the banner that follows ends
    /// it with [`Event::Aborted`]. Answers arriving meanwhile are still reported.
    pub fn abort(&mut self) -> AbortReport {
        let report = AbortReport {
            in_flight: self.in_flight_lines(),
            next_unsent: self.program.lines.get(self.next).map(|l| l.source_line),
        };
        if self.phase != Phase::Aborted {
            self.phase = Phase::Aborting { reset_sent: false };
            self.paused = true;
            self.statuses_since_abort = 0;
            self.queue_realtime(Realtime::FeedHold);
            self.queue_realtime(Realtime::StatusQuery);
        }
        report
    }

    /// Soft reset at once (during motion GRBL raises ALARM:3 and the position is lost).
    pub fn reset_now(&mut self) {
        self.queue_realtime(Realtime::SoftReset);
        if !matches!(self.phase, Phase::Aborted) {
            self.phase = Phase::Aborting { reset_sent: true };
        }
    }

    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// Bytes sent and not yet answered.
    pub fn in_flight_bytes(&self) -> usize {
        self.in_flight
    }

    /// Source line numbers sent and not yet answered, oldest first.
    pub fn in_flight_lines(&self) -> Vec<usize> {
        self.fifo
            .iter()
            .filter_map(|e| match e {
                Entry::Line { index, .. } => Some(self.program.lines[*index].source_line),
                Entry::Barrier => None,
            })
            .collect()
    }

    /// The current RX budget in bytes.
    pub fn budget(&self) -> usize {
        self.budget
    }

    /// Lines sent so far / answered so far / in the program.
    pub fn progress(&self) -> (usize, usize, usize) {
        (self.next, self.answered, self.program.len())
    }

    pub fn is_paused(&self) -> bool {
        self.paused
    }
}

#[cfg(test)]
mod completion_tests {
    use super::*;
    use crate::status::StatusReport;

    fn report(state: MachineState) -> Vec<u8> {
        Message::Status(StatusReport::new(state, [0.0; 3])).to_wire()
    }

    #[test]
    fn once_all_is_answered_the_next_poll_follows_each_report_soon() {
        let ms = Duration::from_millis;
        let program = Program::from_text("G1X1F100\n").unwrap();
        let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
        s.start(ms(0));
        while s.poll_transmit().is_some() {}
        assert_eq!(
            s.poll_timeout(),
            Some(ms(200)),
            "the normal interval while lines are out"
        );
        s.handle_bytes(b"ok\r\n", ms(5));
        assert_eq!(
            s.poll_transmit(),
            Some(vec![b'?']),
            "all answered: ask at once"
        );
        // Still running: the next `?` comes COMPLETION_POLL after this report, not 200 ms.
        s.handle_bytes(&report(MachineState::Run), ms(7));
        assert_eq!(s.poll_timeout(), Some(ms(7) + COMPLETION_POLL));
        s.handle_timeout(ms(7) + COMPLETION_POLL);
        assert_eq!(s.poll_transmit(), Some(vec![b'?']));
        // No answer yet: only the normal interval's fallback poll.
        assert_eq!(s.poll_timeout(), Some(ms(7) + COMPLETION_POLL + ms(200)));
        s.handle_bytes(&report(MachineState::Idle), ms(20));
        assert!(std::iter::from_fn(|| s.poll_event()).any(|e| e == Event::ProgramComplete));
    }
}

#[cfg(test)]
mod abort_poll_tests {
    use super::*;
    use crate::status::StatusReport;

    /// A mill that answers every `?` a millisecond later and needs `stop_ms` to decelerate
    /// after the feed hold; returns how many `?` it received between the abort and the reset.
    fn queries_during_abort(interval: Option<Duration>, stop_ms: u64) -> u32 {
        let ms = Duration::from_millis;
        let program = Program::from_text("G1X100F100\nG1X0\n").unwrap();
        let cfg = StreamerConfig {
            status_interval: interval,
            ..StreamerConfig::default()
        };
        let mut s = Streamer::new(program, cfg).unwrap();
        s.start(ms(0));
        while s.poll_transmit().is_some() {}
        s.handle_bytes(b"ok\r\nok\r\n", ms(0));
        let _ = s.abort();
        let mut queries = 0;
        let mut answers: VecDeque<Duration> = VecDeque::new();
        for t in 0..10 * stop_ms {
            let now = ms(t);
            s.handle_timeout(now);
            while let Some(bytes) = s.poll_transmit() {
                if bytes.contains(&Realtime::SoftReset.byte()) {
                    return queries;
                }
                for b in bytes {
                    if b == b'?' {
                        queries += 1;
                        answers.push_back(now + ms(1));
                    }
                }
            }
            while answers.front().is_some_and(|&a| a <= now) {
                answers.pop_front();
                let state = if t < stop_ms {
                    MachineState::Hold(1)
                } else {
                    MachineState::Hold(0)
                };
                let r = Message::Status(StatusReport::new(state, [0.0; 3])).to_wire();
                s.handle_bytes(&r, now);
            }
        }
        panic!("the abort never reset the mill");
    }

    #[test]
    fn an_abort_polls_at_the_status_interval_not_back_to_back() {
        // One second of deceleration at a 200 ms interval: the `?` of the abort itself, one
        // per interval, and at most one more for the report that shows Hold:0.
        let n = queries_during_abort(Some(Duration::from_millis(200)), 1000);
        assert!((2..=1000 / 200 + 2).contains(&n), "{n} status queries");
        // Without a status interval the abort still polls, on its own short timer.
        let n = queries_during_abort(None, 1000);
        let most = (1000 / ABORT_POLL.as_millis()) as u32 + 2;
        assert!((2..=most).contains(&n), "{n} status queries");
    }
}
