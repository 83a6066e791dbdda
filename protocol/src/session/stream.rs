//! Streaming one program through the [`Streamer`], and what its events mean for the job.
//!
//! The streamer takes its messages from the session's parser one at a time, each with its
//! events, so the stream ends right after the message that ends it.

use std::time::Duration;

use super::{
    override_bytes, Command, Event, Failure, Level, MillAlarm, MillError, Phase, Problem,
    RequestId, Session, SessionConfig, StatusGuard, StreamEvent, StreamRequest,
};
use crate::message::Message;
use crate::program::Program;
use crate::realtime::Realtime;
use crate::status::MachineState;
use crate::streamer::{Event as SEvent, HaltReason, Streamer, StreamerConfig};

pub(super) struct StreamRun {
    pub(super) id: RequestId,
    pub(super) s: Streamer,
    /// File lines answered `ok`, in order.
    acked: Vec<u64>,
    /// The last file line known executed.
    executed: u64,
    /// Why the stream is being aborted, when it is not the operator's abort.
    failure: Option<(Option<u64>, Failure)>,
    guard: Option<Box<dyn StatusGuard>>,
    /// When the mill last sent a byte.
    pub(super) last_rx: Duration,
}

impl StreamRun {
    /// The streamer's next timer, or the moment the link counts as dead.
    pub(super) fn deadline(&self, cfg: &SessionConfig) -> Duration {
        let dead = self.last_rx + dead_after(cfg);
        self.s.poll_timeout().map_or(dead, |t| t.min(dead))
    }

    /// The file line after the last one answered: where a failure of the mill is.
    fn next_line(&self) -> Option<u64> {
        self.acked.last().map(|l| l + 1)
    }
}

fn dead_after(cfg: &SessionConfig) -> Duration {
    cfg.status_poll * cfg.dead_after_polls
}

impl Session {
    pub(super) fn start_stream(&mut self, id: RequestId, r: StreamRequest) {
        let fail = |reason: String| {
            Event::Stream(
                id,
                StreamEvent::Failed {
                    line: None,
                    reason: Failure::Program(reason),
                },
            )
        };
        let program =
            match Program::from_lines(r.lines.iter().map(|(n, t)| (*n as usize, t.as_str()))) {
                Ok(p) => p,
                Err(e) => return self.events.push_back(fail(format!("job.nc: {e}"))),
            };
        let cfg = StreamerConfig {
            rx_buffer_size: self.rx_buffer,
            status_interval: Some(self.cfg.status_poll),
            ..StreamerConfig::default()
        };
        let mut s = match Streamer::new(program, cfg) {
            Ok(s) => s,
            Err(e) => return self.events.push_back(fail(e.to_string())),
        };
        s.start(self.now);
        self.phase = Phase::Stream(Box::new(StreamRun {
            id,
            s,
            acked: Vec::new(),
            executed: r.done_before,
            failure: None,
            guard: r.guard,
            last_rx: self.now,
        }));
        self.pump_stream();
    }

    pub(super) fn stream_message(&mut self, m: Message) {
        if let Phase::Stream(run) = &mut self.phase {
            run.s.handle_message(m, self.now);
        }
        self.pump_stream();
    }

    pub(super) fn stream_command(&mut self, c: Command) {
        if let Phase::Stream(run) = &mut self.phase {
            match c {
                Command::Hold => run.s.hold(),
                Command::Resume => run.s.resume(),
                Command::Abort => {
                    run.s.abort();
                }
                Command::FeedOverride(d) => {
                    for b in override_bytes(d) {
                        if let Some(rt) = Realtime::from_byte(b) {
                            run.s.send_realtime(rt);
                        }
                    }
                }
                // The link refuses it while a program streams.
                Command::Unlock => {}
            }
        }
        self.pump_stream();
    }

    pub(super) fn stream_tick(&mut self) {
        let now = self.now;
        let dead = dead_after(&self.cfg);
        let Phase::Stream(run) = &mut self.phase else {
            return;
        };
        if run.s.poll_timeout().is_some_and(|t| t <= now) {
            run.s.handle_timeout(now);
            self.pump_stream();
        }
        let Phase::Stream(run) = &mut self.phase else {
            return;
        };
        if now >= run.last_rx + dead {
            let reason = format!(
                "no answer from the mill for {} ms: link dead",
                dead.as_millis()
            );
            let (id, line) = (run.id, run.next_line());
            self.send(vec![Realtime::FeedHold.byte()]);
            self.events.push_back(Event::Stream(
                id,
                StreamEvent::LinkLost {
                    line,
                    reason: reason.clone(),
                },
            ));
            self.close(reason);
        }
    }

    /// Moves the streamer's bytes out and acts on its events until it has none, or the
    /// stream has ended.
    pub(super) fn pump_stream(&mut self) {
        loop {
            let Phase::Stream(run) = &mut self.phase else {
                return;
            };
            while let Some(b) = run.s.poll_transmit() {
                self.transmit.push_back(b);
            }
            let Some(ev) = run.s.poll_event() else {
                return;
            };
            if let Some(end) = self.stream_event(ev) {
                let Phase::Stream(run) = &self.phase else {
                    return;
                };
                let id = run.id;
                for e in end {
                    self.events.push_back(Event::Stream(id, e));
                }
                self.enter_idle();
                return;
            }
        }
    }

    /// Acts on one streamer event; `Some` with the last stream events when it ends the
    /// stream.
    fn stream_event(&mut self, ev: SEvent) -> Option<Vec<StreamEvent>> {
        let planner = self.planner_blocks;
        let Phase::Stream(run) = &mut self.phase else {
            return None;
        };
        match ev {
            SEvent::LineAcked { line } => run.acked.push(line as u64),
            SEvent::LineRejected { line, code } => {
                if run.failure.is_none() {
                    // Stop what is already buffered too: hold, wait for Hold:0, reset. The
                    // line goes with the failure, not into its reason.
                    let reason = Failure::Rejected(MillError::from_code(code));
                    run.failure = Some((Some(line as u64), reason));
                    run.s.abort();
                }
            }
            SEvent::Alarm { code } => {
                let a = MillAlarm::from_code(code);
                let line = run.next_line();
                let reason = Failure::Alarm(a);
                self.problem(Problem::Stream(reason.clone()));
                self.alarm_seen(a);
                return Some(vec![StreamEvent::Failed { line, reason }]);
            }
            SEvent::Status(st) => {
                // Lines still in the planner are at most its used blocks; when Idle it is
                // empty. An `ok` alone never counts as executed.
                let in_planner = match (&st.state, st.buffer) {
                    (MachineState::Idle, _) => Some(0),
                    (_, Some((free, _))) => Some(usize::from(planner.saturating_sub(free))),
                    _ => None,
                };
                if let Some(p) = in_planner {
                    let done = run.acked.len().saturating_sub(p);
                    if done > 0 {
                        run.executed = run.executed.max(run.acked[done - 1]);
                    }
                }
                let (acked, executed) = (
                    run.acked.last().copied().unwrap_or(run.executed),
                    run.executed,
                );
                let mut violation = None;
                if let (None, Some(g)) = (&run.failure, &run.guard) {
                    violation = g.check(&st, acked, executed, usize::from(planner));
                    if let Some(v) = &violation {
                        run.failure = Some((None, Failure::Watch(v.clone())));
                        run.s.abort();
                    }
                }
                self.emit_status(st);
                if let Some(v) = violation {
                    self.problem(Problem::Stream(Failure::Watch(v)));
                }
                let Phase::Stream(run) = &self.phase else {
                    return None;
                };
                self.events.push_back(Event::Stream(
                    run.id,
                    StreamEvent::Progress { acked, executed },
                ));
            }
            SEvent::Halted(HaltReason::Reset { unacked }) => {
                let reason = Failure::Reset {
                    unanswered: unacked.len(),
                };
                self.problem(Problem::Stream(reason.clone()));
                self.events.push_back(Event::PositionLost(
                    "the mill reset by itself during a job".into(),
                ));
                let line = unacked.first().map(|l| *l as u64);
                return Some(vec![StreamEvent::Failed { line, reason }]);
            }
            SEvent::Halted(_) => {}
            SEvent::UnexpectedResponse(m) => {
                if run.failure.is_none() {
                    run.failure = Some((None, Failure::Drift(format!("{m:?}"))));
                    run.s.abort();
                }
            }
            SEvent::ProgramComplete => {
                let last = run.acked.last().copied().unwrap_or(run.executed);
                return Some(vec![
                    StreamEvent::Progress {
                        acked: last,
                        executed: last,
                    },
                    StreamEvent::Done,
                ]);
            }
            SEvent::Aborted { .. } => {
                let (line, reason) = run.failure.take().unwrap_or((None, Failure::Aborted));
                return Some(vec![StreamEvent::Failed { line, reason }]);
            }
            SEvent::Garbled(e) => self.log(Level::Warn, format!("mill sent garbage: {e}")),
            SEvent::ResetSeen | SEvent::Feedback(_) => {}
        }
        None
    }
}
