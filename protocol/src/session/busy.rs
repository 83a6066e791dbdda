//! The exchanges that hold the session until they end: the connect handshake, the setup
//! read before a job and the setup operations (homing, work zero). Each sends a line and
//! waits for its `ok`, or waits for a banner, a quiet spell or a status report; requests
//! queue meanwhile and no status is polled.

use std::time::Duration;

use super::setup::{agree, collect, MillSetup};
use super::{Event, Level, MillAlarm, MillError, OpError, Phase, Session, SetupDone, SetupOp};
use crate::codes::AlarmCode;
use crate::message::{Message, ParamKind};
use crate::realtime::Realtime;
use crate::streamer::MIN_RX_BUFFER;

/// Quiet time after the banner before the handshake talks to the board.
const SETTLE: Duration = Duration::from_millis(150);

/// Longest homing cycle waited for: seek the whole travel of each axis group at the seek
/// rate, locate and pull off (GRBL answers `$H` only at the end).
const HOMING_TIMEOUT: Duration = Duration::from_secs(180);

/// GRBL puts `WCO:` in every tenth status report when idle (`REPORT_WCO_REFRESH_IDLE_COUNT`).
const REPORTS_FOR_WCO: usize = 12;

/// The queries of a setup read, in order.
const SETUP_QUERIES: [&str; 4] = ["$I", "$$", "$#", "$G"];

pub(super) struct Busy {
    task: Task,
    until: Duration,
    /// The line whose answer is awaited, if one is.
    pending: Option<Pending>,
}

struct Pending {
    line: String,
    got: Vec<Message>,
    /// A setup operation's line: alarms and resets answer it, and silence means the link
    /// is dead.
    op: bool,
    timeout: Duration,
}

// One exchange at a time lives in the session: its size does not matter.
#[allow(clippy::large_enum_variant)]
enum Task {
    Connect {
        step: Connect,
        version: String,
        at_connect: Option<String>,
    },
    ReadSetup {
        id: u64,
        got: Vec<Message>,
        asked: usize,
        setup: Option<MillSetup>,
        reports: usize,
    },
    Operate {
        id: u64,
        op: SetupOp,
        line: String,
        step: OpStep,
        before: Option<[f64; 3]>,
    },
}

#[derive(Clone, Copy)]
enum Connect {
    Banner,
    Quiet,
    Info,
    Settings,
    Mask,
}

#[derive(Clone, Copy)]
enum OpStep {
    Before,
    Run,
    After,
}

/// How a line ended: answered, refused by the mill, or the link broke.
enum Answer {
    Ok(Vec<Message>),
    Refused(String),
    Link(String),
}

/// What the session does next.
#[allow(clippy::large_enum_variant)]
enum Flow {
    Wait(Busy),
    Idle,
    Close(String),
}

impl Busy {
    /// Resets the board and waits for its banner.
    pub(super) fn connect(s: &mut Session) -> Busy {
        s.parser.clear();
        s.send(vec![Realtime::SoftReset.byte()]);
        Busy {
            task: Task::Connect {
                step: Connect::Banner,
                version: String::new(),
                at_connect: None,
            },
            until: s.now + s.cfg.answer_timeout,
            pending: None,
        }
    }

    pub(super) fn read_setup(s: &mut Session, id: u64) -> Busy {
        let mut b = Busy {
            task: Task::ReadSetup {
                id,
                got: Vec::new(),
                asked: 0,
                setup: None,
                reports: 0,
            },
            until: s.now,
            pending: None,
        };
        b.ask(s, SETUP_QUERIES[0], false, s.cfg.answer_timeout);
        b
    }

    /// Starts `op`, or answers at once when it names nothing to do.
    pub(super) fn operate(s: &mut Session, id: u64, op: SetupOp) -> Option<Busy> {
        let Some(line) = op_line(op) else {
            s.events.push_back(Event::Operated(
                id,
                Err(OpError::Refused("zero: name at least one axis".into())),
            ));
            return None;
        };
        let mut b = Busy {
            task: Task::Operate {
                id,
                op,
                line,
                step: OpStep::Before,
                before: None,
            },
            until: s.now,
            pending: None,
        };
        b.ask(s, "$#", true, s.cfg.answer_timeout);
        Some(b)
    }

    fn ask(&mut self, s: &mut Session, line: &str, op: bool, timeout: Duration) {
        s.send(format!("{line}\n").into_bytes());
        self.until = s.now + timeout;
        self.pending = Some(Pending {
            line: line.to_string(),
            got: Vec::new(),
            op,
            timeout,
        });
    }

    pub(super) fn deadline(&self) -> Duration {
        self.until
    }

    /// The session closed under it: whoever asked learns why.
    pub(super) fn abandon(self, events: &mut std::collections::VecDeque<Event>, why: &str) {
        match self.task {
            Task::ReadSetup { id, .. } => events.push_back(Event::SetupRead(id, Err(why.into()))),
            Task::Operate { id, .. } => {
                events.push_back(Event::Operated(id, Err(OpError::Link(why.into()))))
            }
            Task::Connect { .. } => {}
        }
    }
}

/// The line that does `op`; `None` for a zero on no axis.
pub(super) fn op_line(op: SetupOp) -> Option<String> {
    match op {
        SetupOp::Home => Some("$H".into()),
        SetupOp::Zero { x, y, z } => {
            let words: String = [(x, "X0"), (y, "Y0"), (z, "Z0")]
                .iter()
                .filter(|(on, _)| *on)
                .map(|(_, w)| *w)
                .collect();
            (!words.is_empty()).then(|| format!("G10L20P1{words}"))
        }
    }
}

/// The G54 offset in the answer to `$#`.
fn g54(msgs: &[Message]) -> Option<[f64; 3]> {
    msgs.iter().find_map(|m| match m {
        Message::Parameter {
            kind: ParamKind::Wcs(0),
            values,
        } => Some(*values),
        _ => None,
    })
}

fn fmt_offset(o: Option<[f64; 3]>) -> String {
    match o {
        Some([x, y, z]) => format!("{x:.3},{y:.3},{z:.3}"),
        None => "unknown".into(),
    }
}

/// Keeps what says the mill is in alarm while connecting: the alarm itself, or GRBL's
/// request to unlock (after a reset, a locked mill says only that).
fn note_at_connect(at_connect: &mut Option<String>, m: &Message) {
    match m {
        Message::Alarm(c) => {
            *at_connect = Some(format!("{} at connect", MillAlarm::from_code(*c)));
        }
        // GRBL repeats no code after a reset, and a port opened mid-motion may lose the
        // ALARM line itself: name the usual cause with the table's text.
        Message::Feedback(t) if t.contains("to unlock") && at_connect.is_none() => {
            *at_connect = Some(format!(
                "the mill is in Alarm at connect ([MSG:{t}]), from before this connection; if \
                 it was moving when the link was reset (a daemon restart mid-job) that is {}",
                AlarmCode::AbortDuringCycle
            ));
        }
        _ => {}
    }
}

impl Session {
    pub(super) fn busy_message(&mut self, m: Message) {
        let Phase::Busy(mut b) = std::mem::replace(&mut self.phase, Phase::Idle) else {
            return;
        };
        let flow = if b.pending.is_some() {
            match self.answer(&mut b, m) {
                Some(a) => {
                    b.pending = None;
                    self.answered(b, a)
                }
                None => Flow::Wait(b),
            }
        } else {
            self.waiting_message(b, m)
        };
        self.apply(flow);
    }

    pub(super) fn busy_timeout(&mut self) {
        let Phase::Busy(mut b) = std::mem::replace(&mut self.phase, Phase::Idle) else {
            return;
        };
        let flow = match b.pending.take() {
            Some(p) if p.op => self.answered(
                b,
                Answer::Link(format!(
                    "no answer to {} within {} s",
                    p.line,
                    p.timeout.as_secs()
                )),
            ),
            Some(p) => self.answered(b, Answer::Refused(format!("no answer to {}", p.line))),
            None => self.waited_out(b),
        };
        self.apply(flow);
    }

    fn apply(&mut self, flow: Flow) {
        match flow {
            Flow::Wait(b) => self.phase = Phase::Busy(b),
            Flow::Idle => self.enter_idle(),
            Flow::Close(why) => self.close(why),
        }
    }

    /// A message while a line waits for its answer; `Some` once it is answered.
    fn answer(&mut self, b: &mut Busy, m: Message) -> Option<Answer> {
        let p = b.pending.as_mut()?;
        match m {
            Message::Ok => Some(Answer::Ok(std::mem::take(&mut p.got))),
            Message::Error(c) => Some(Answer::Refused(format!(
                "{} answered {}",
                p.line,
                MillError::from_code(c)
            ))),
            Message::Banner { .. } if p.op => {
                let why = format!("the mill reset during {}", p.line);
                self.events.push_back(Event::PositionLost(why.clone()));
                Some(Answer::Refused(why))
            }
            Message::Banner { .. } => Some(Answer::Refused("the mill reset during setup".into())),
            Message::Alarm(c) if p.op => {
                let line = p.line.clone();
                self.alarm(c);
                Some(Answer::Refused(format!(
                    "{line}: {}",
                    MillAlarm::from_code(c)
                )))
            }
            Message::Status(r) if p.op => {
                self.emit_status(r);
                None
            }
            m => {
                p.got.push(m);
                None
            }
        }
    }

    fn answered(&mut self, mut b: Busy, a: Answer) -> Flow {
        match &mut b.task {
            Task::Connect { step, .. } => {
                let msgs = match a {
                    Answer::Ok(m) => m,
                    Answer::Refused(e) | Answer::Link(e) => return Flow::Close(e),
                };
                match *step {
                    Connect::Info => {
                        for m in msgs {
                            if let Message::Options {
                                rx_buffer,
                                planner_blocks,
                                ..
                            } = m
                            {
                                self.rx_buffer = usize::from(rx_buffer).max(MIN_RX_BUFFER);
                                self.planner_blocks = planner_blocks;
                            }
                        }
                        *step = Connect::Settings;
                        b.ask(self, "$$", false, self.cfg.answer_timeout);
                        Flow::Wait(b)
                    }
                    Connect::Settings => match self.report_mask(&msgs) {
                        // Which lines are executed (not only buffered) is read from the
                        // planner's free blocks, `Bf:` in the status report: `$10` bit 1.
                        // The EEPROM write is a line of its own, answered before anything
                        // else is sent.
                        Some(mask) if mask & 2 == 0 => {
                            let line = format!("$10={}", mask | 2);
                            self.log(
                                Level::Info,
                                format!("mill: {line}: status reports get the buffer state"),
                            );
                            *step = Connect::Mask;
                            b.ask(self, &line, false, self.cfg.answer_timeout);
                            Flow::Wait(b)
                        }
                        _ => self.connected(b),
                    },
                    Connect::Mask | Connect::Banner | Connect::Quiet => self.connected(b),
                }
            }
            Task::ReadSetup {
                id,
                got,
                asked,
                setup,
                ..
            } => {
                let id = *id;
                match a {
                    Answer::Ok(m) => got.extend(m),
                    Answer::Refused(e) | Answer::Link(e) => return self.setup_read(id, Err(e)),
                }
                *asked += 1;
                if let Some(q) = SETUP_QUERIES.get(*asked) {
                    b.ask(self, q, false, self.cfg.answer_timeout);
                    return Flow::Wait(b);
                }
                match collect(got) {
                    Ok(s) => *setup = Some(s),
                    Err(e) => return self.setup_read(id, Err(e)),
                }
                self.ask_report(b)
            }
            Task::Operate {
                id,
                op,
                line,
                step,
                before,
            } => {
                let id = *id;
                let offset = match a {
                    Answer::Link(e) => {
                        self.events
                            .push_back(Event::Operated(id, Err(OpError::Link(e.clone()))));
                        return Flow::Close(e);
                    }
                    Answer::Refused(e) => Err(e),
                    Answer::Ok(m) => Ok(g54(&m)),
                };
                match *step {
                    // Homing from an alarm cannot read `$#` first (it works in Alarm, but a
                    // failed read must not keep the operator from homing): the offset
                    // before is best effort.
                    OpStep::Before => {
                        *before = offset.ok().flatten();
                        *step = OpStep::Run;
                        let timeout = match op {
                            SetupOp::Home => HOMING_TIMEOUT,
                            SetupOp::Zero { .. } => self.cfg.answer_timeout,
                        };
                        let line = line.clone();
                        b.ask(self, &line, true, timeout);
                        Flow::Wait(b)
                    }
                    OpStep::Run => match offset {
                        Err(e) => {
                            self.events
                                .push_back(Event::Operated(id, Err(OpError::Refused(e))));
                            Flow::Idle
                        }
                        Ok(_) => {
                            *step = OpStep::After;
                            b.ask(self, "$#", true, self.cfg.answer_timeout);
                            Flow::Wait(b)
                        }
                    },
                    OpStep::After => {
                        let after = offset.ok().flatten();
                        let how = match op {
                            SetupOp::Home => "homed ($H)".to_string(),
                            SetupOp::Zero { .. } => format!("work zero set ({line})"),
                        };
                        self.log(
                            Level::Info,
                            format!(
                                "mill: {how}; G54 before {}, after {}",
                                fmt_offset(*before),
                                fmt_offset(after)
                            ),
                        );
                        self.events.push_back(Event::PositionSet(how));
                        let done = SetupDone {
                            g54_before: *before,
                            g54_after: after,
                            mpos: self.mpos,
                        };
                        self.events.push_back(Event::Operated(id, Ok(done)));
                        Flow::Idle
                    }
                }
            }
        }
    }

    /// `$10` from the answer to `$$`; warns where the travel differs from the config.
    fn report_mask(&mut self, msgs: &[Message]) -> Option<u8> {
        let mut mask = None;
        for m in msgs {
            let Message::Setting { id, value } = m else {
                continue;
            };
            if *id == 10 {
                mask = value.trim().parse::<u8>().ok();
            }
            if let (130..=132, Some(travel)) = (*id, self.cfg.travel_mm) {
                let want = travel[usize::from(id - 130)];
                match value.parse::<f64>() {
                    Ok(v) if (v - want).abs() <= 1e-3 => {}
                    _ => self.log(
                        Level::Warn,
                        format!(
                            "mill ${id}={value} but the config says machine.travel_mm = {want}"
                        ),
                    ),
                }
            }
        }
        mask
    }

    fn connected(&mut self, b: Busy) -> Flow {
        if let Task::Connect {
            version,
            at_connect,
            ..
        } = b.task
        {
            self.events.push_back(Event::Connected {
                version,
                at_connect,
            });
        }
        Flow::Idle
    }

    fn setup_read(&mut self, id: u64, r: Result<MillSetup, String>) -> Flow {
        self.events.push_back(Event::SetupRead(id, r));
        Flow::Idle
    }

    fn ask_report(&mut self, mut b: Busy) -> Flow {
        self.send(vec![Realtime::StatusQuery.byte()]);
        b.until = self.now + self.cfg.answer_timeout;
        Flow::Wait(b)
    }

    /// A message while no line is unanswered: the handshake's banner and quiet spell, or
    /// the setup read's status reports.
    fn waiting_message(&mut self, mut b: Busy, m: Message) -> Flow {
        match &mut b.task {
            Task::Connect {
                step,
                version,
                at_connect,
            } => {
                match (*step, &m) {
                    (Connect::Banner, Message::Banner { version: v }) => {
                        self.log(Level::Info, format!("mill: Grbl {v}"));
                        *version = v.clone();
                        *step = Connect::Quiet;
                    }
                    (Connect::Quiet, Message::Banner { .. }) => {
                        self.log(Level::Debug, "mill: a second banner (reset on open)".into())
                    }
                    _ => {}
                }
                note_at_connect(at_connect, &m);
                if matches!(step, Connect::Quiet) {
                    b.until = self.now + SETTLE;
                }
                Flow::Wait(b)
            }
            Task::ReadSetup {
                id, setup, reports, ..
            } => {
                let id = *id;
                match m {
                    Message::Status(r) => {
                        self.emit_status(r);
                        *reports += 1;
                        match (r.wco, setup.take()) {
                            (Some(wco), Some(mut s)) => {
                                s.wco = wco;
                                s.mpos = r.machine_position().unwrap_or_default();
                                let r = agree(&s).map(|()| s);
                                self.setup_read(id, r)
                            }
                            (None, s) if *reports < REPORTS_FOR_WCO => {
                                *setup = s;
                                self.ask_report(b)
                            }
                            _ => self.setup_read(
                                id,
                                Err(format!(
                                    "no WCO: in {REPORTS_FOR_WCO} status reports, so the work \
                                     offset cannot be cross-checked"
                                )),
                            ),
                        }
                    }
                    Message::Banner { .. } => self
                        .setup_read(id, Err("the mill reset while its offsets were read".into())),
                    _ => Flow::Wait(b),
                }
            }
            Task::Operate { .. } => Flow::Wait(b),
        }
    }

    /// The wait ran out with no line unanswered.
    fn waited_out(&mut self, mut b: Busy) -> Flow {
        match &mut b.task {
            Task::Connect {
                step: step @ Connect::Quiet,
                at_connect,
                ..
            } => {
                if let Some(p) = at_connect {
                    let text = format!("mill in alarm at connect: {p}");
                    self.log(Level::Warn, text);
                }
                *step = Connect::Info;
                b.ask(self, SETUP_QUERIES[0], false, self.cfg.answer_timeout);
                Flow::Wait(b)
            }
            Task::Connect { .. } => Flow::Close(format!(
                "no Grbl banner within {} ms of a reset",
                self.cfg.answer_timeout.as_millis()
            )),
            Task::ReadSetup { id, .. } => {
                let id = *id;
                self.setup_read(id, Err("no status report while reading the offsets".into()))
            }
            Task::Operate { .. } => Flow::Idle,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_for_each_operation() {
        assert_eq!(op_line(SetupOp::Home).as_deref(), Some("$H"));
        let all = SetupOp::Zero {
            x: true,
            y: true,
            z: true,
        };
        assert_eq!(op_line(all).as_deref(), Some("G10L20P1X0Y0Z0"));
        let z = SetupOp::Zero {
            x: false,
            y: false,
            z: true,
        };
        assert_eq!(op_line(z).as_deref(), Some("G10L20P1Z0"));
        let none = SetupOp::Zero {
            x: false,
            y: false,
            z: false,
        };
        assert_eq!(op_line(none), None);
    }
}
