//! Streaming one program through the protocol crate's streamer, and what its events mean
//! for the job: `error:N` holds, waits for the mill to stop and resets (the job fails at that
//! line); `ALARM:N` or a reset of the mill fails it at once; a silent link fails it too. A
//! status report that does not fit the program (`daemon::watch`: outside the travel or the
//! program's extent, off its path, another work offset) holds, resets and fails it the same
//! way, naming what the report showed.
//!
//! The streamer takes its messages from the task's parser, one at a time, and the stream
//! returns right after the message that ends it: what follows stays in the parser for the
//! idle loop, and what the idle loop had half received is finished here.

use isomill_protocol::{
    Event as PEvent, HaltReason, MachineState, Program as PProgram, Realtime, Streamer,
    StreamerConfig,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::{alarm_text, error_text, override_bytes, write, Ctl, Reader, Task, Writer};
use crate::daemon::link::{LinkError, MillCommand, Program, StreamEvent};
use crate::daemon::stop::{Check, StopReason};

impl Task {
    /// Streams one program. `Err` only when the link itself failed (the job is failed too).
    pub(super) async fn stream(
        &mut self,
        r: &mut Reader,
        w: &mut Writer,
        rx: usize,
        program: Program,
        events: &mpsc::Sender<StreamEvent>,
    ) -> Result<(), String> {
        let fail = |reason: StopReason| StreamEvent::Failed { reason };
        let pp = match PProgram::from_lines(
            program.lines.iter().map(|(n, t)| (*n as usize, t.as_str())),
        ) {
            Ok(p) => p,
            Err(e) => {
                let _ = events
                    .send(fail(StopReason::refused(
                        Check::Program,
                        format!("job.nc: {e}"),
                    )))
                    .await;
                return Ok(());
            }
        };
        let cfg = StreamerConfig {
            rx_buffer_size: rx,
            status_interval: Some(self.timing.status_poll),
            ..StreamerConfig::default()
        };
        let mut s = match Streamer::new(pp, cfg) {
            Ok(s) => s,
            Err(e) => {
                let _ = events
                    .send(fail(StopReason::refused(Check::Program, e)))
                    .await;
                return Ok(());
            }
        };
        let epoch = Instant::now();
        let now = || Instant::now() - epoch;
        s.start(now());
        let mut acked: Vec<u64> = Vec::new();
        let mut executed = program.done_before;
        let mut failure: Option<StopReason> = None;
        let mut last_rx = Instant::now();
        let dead = self.timing.status_poll * self.timing.dead_after_polls;
        let mut buf = [0u8; 1024];
        loop {
            while let Some(bytes) = s.poll_transmit() {
                write(w, &bytes).await?;
            }
            while let Some(ev) = s.poll_event() {
                match ev {
                    PEvent::LineAcked { line } => acked.push(line as u64),
                    PEvent::LineRejected { line, code } => {
                        if failure.is_none() {
                            // Stop what is already buffered too: hold, wait for Hold:0, reset.
                            // The line goes with the failure, not into its reason.
                            failure = Some(StopReason::MillError {
                                line: line as u64,
                                error: error_text(code),
                            });
                            s.abort();
                        }
                    }
                    PEvent::Alarm { code } => {
                        let reason = StopReason::Alarm {
                            alarm: alarm_text(code),
                            line: acked.last().map(|l| l + 1),
                        };
                        self.problem(reason.to_string());
                        self.alarm_seen(code);
                        let _ = events.send(fail(reason)).await;
                        return Ok(());
                    }
                    PEvent::Status(st) => {
                        self.publish_status(&st);
                        // Lines still in the planner are at most its used blocks; when Idle it
                        // is empty. An `ok` alone never counts as executed.
                        let in_planner = match (&st.state, st.buffer) {
                            (MachineState::Idle, _) => Some(0),
                            (_, Some((free, _))) => {
                                Some(usize::from(self.planner_blocks().saturating_sub(free)))
                            }
                            _ => None,
                        };
                        if let Some(p) = in_planner {
                            let done = acked.len().saturating_sub(p);
                            if done > 0 {
                                executed = executed.max(acked[done - 1]);
                            }
                        }
                        let a = acked.last().copied().unwrap_or(executed);
                        // A report that does not fit the program: hold, reset, fail.
                        if let (None, Some(g)) = (&failure, &program.watch) {
                            if let Some(v) =
                                g.check(&st, a, executed, usize::from(self.planner_blocks()))
                            {
                                self.problem(v.to_string());
                                failure = Some(StopReason::refused(Check::Watch, v));
                                s.abort();
                            }
                        }
                        let _ = events
                            .send(StreamEvent::Progress { acked: a, executed })
                            .await;
                    }
                    PEvent::Halted(HaltReason::Reset { unacked }) => {
                        let reason = format!(
                            "the mill reset during the job ({} lines unanswered)",
                            unacked.len()
                        );
                        self.problem(reason.clone());
                        self.position_lost("the mill reset by itself during a job".into());
                        let _ = events
                            .send(fail(StopReason::MillFault {
                                line: unacked.first().map(|l| *l as u64),
                                detail: reason,
                            }))
                            .await;
                        return Ok(());
                    }
                    PEvent::Halted(_) => {}
                    PEvent::UnexpectedResponse(m) => {
                        if failure.is_none() {
                            failure = Some(StopReason::MillFault { line: None, detail: format!("unexpected {m:?} with nothing in flight: the line count drifted") });
                            s.abort();
                        }
                    }
                    PEvent::ProgramComplete => {
                        let last = acked.last().copied().unwrap_or(executed);
                        let _ = events
                            .send(StreamEvent::Progress {
                                acked: last,
                                executed: last,
                            })
                            .await;
                        let _ = events.send(StreamEvent::Done).await;
                        return Ok(());
                    }
                    PEvent::Aborted { .. } => {
                        let reason = failure.take().unwrap_or(StopReason::Aborted);
                        let _ = events.send(fail(reason)).await;
                        return Ok(());
                    }
                    PEvent::Garbled(e) => tracing::warn!("mill sent garbage: {e}"),
                    PEvent::ResetSeen | PEvent::Feedback(_) => {}
                }
            }
            // One message at a time, each with its events, so that the stream ends right after
            // the message that ends it.
            match self.parser.next() {
                Ok(Some(m)) => {
                    s.handle_message(m, now());
                    continue;
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!("mill sent garbage: {e}");
                    continue;
                }
            }
            if last_rx.elapsed() > dead {
                let reason = format!(
                    "no answer from the mill for {} ms: link dead",
                    dead.as_millis()
                );
                let _ = w.write_all(&[Realtime::FeedHold.byte()]).await;
                let _ = events
                    .send(StreamEvent::LinkLost {
                        line: acked.last().map(|l| l + 1),
                        reason: reason.clone(),
                    })
                    .await;
                return Err(reason);
            }
            let wake = s
                .poll_timeout()
                .map(|t| epoch + t)
                .unwrap_or_else(|| Instant::now() + self.timing.status_poll);
            tokio::select! {
                n = r.read(&mut buf) => match n {
                    Ok(0) => {
                        let _ = events.send(StreamEvent::LinkLost { line: None, reason: "the port closed during the job".into() }).await;
                        return Err("the port closed (end of file)".into());
                    }
                    Ok(n) => { last_rx = Instant::now(); self.parser.push(&buf[..n]); }
                    Err(e) => {
                        let _ = events.send(StreamEvent::LinkLost { line: None, reason: format!("read: {e}") }).await;
                        return Err(format!("read: {e}"));
                    }
                },
                _ = tokio::time::sleep_until(wake) => s.handle_timeout(now()),
                c = self.ctl.recv() => match c {
                    None => { s.hold(); while let Some(b) = s.poll_transmit() { write(w, &b).await?; } return Ok(()); }
                    Some(Ctl::Command(MillCommand::Hold)) => s.hold(),
                    Some(Ctl::Command(MillCommand::Resume)) => s.resume(),
                    Some(Ctl::Command(MillCommand::Abort)) => { s.abort(); }
                    Some(Ctl::Command(MillCommand::FeedOverride(d))) => {
                        for b in override_bytes(d) {
                            if let Some(rt) = Realtime::from_byte(b) { s.send_realtime(rt); }
                        }
                    }
                    Some(Ctl::Command(MillCommand::Unlock)) => {}
                    Some(Ctl::Setup(reply)) => { let _ = reply.send(Err(crate::daemon::link::LinkError::Busy("a program is streaming".into()))); }
                    Some(Ctl::Stream { events: other, .. }) => {
                        let _ = other.try_send(fail(StopReason::refused(Check::Link, "a program is already streaming")));
                    }
                    Some(Ctl::Operate { reply, .. }) => {
                        let _ = reply.send(Err(LinkError::Busy("a program is streaming".into())));
                    }
                },
                _ = events.closed() => {
                    // The runner gave up (shutdown or watchdog): hold and stop streaming.
                    s.hold();
                    while let Some(b) = s.poll_transmit() { write(w, &b).await?; }
                    return Ok(());
                }
            }
        }
    }

    pub(super) fn planner_blocks(&self) -> u16 {
        self.planner_blocks
    }
}
