//! The task that owns the port: one loop per connection moving bytes from the port into the
//! session and the session's bytes to the port, waking the session at its timers, handing it
//! the daemon's requests and publishing what it reports. Bytes already arrived are read
//! before a request is handed over, so a command never overtakes what the mill has said.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use isomill_protocol::session::{
    Event, Level, OpError, Refusal, Request, StatusGuard, StreamRequest,
};
use isomill_protocol::{Failure, Session, SessionConfig, StatusReport};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

use crate::daemon::config::{MachineSettings, SerialSettings, Timing};
use crate::daemon::journal::now_ms;
use crate::daemon::link::{
    LinkError, MillCommand, MillSetup, MillStatus, Program, SetupDone, SetupOp, StreamEvent,
};
use crate::daemon::position::PositionTrust;
use crate::daemon::watch::Geometry;

pub(super) type Reader = Box<dyn AsyncRead + Send + Unpin>;
pub(super) type Writer = Box<dyn AsyncWrite + Send + Unpin>;

pub(super) enum Ctl {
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

/// Where the answer to a request goes.
enum Reply {
    Stream(mpsc::Sender<StreamEvent>),
    Setup(oneshot::Sender<Result<MillSetup, LinkError>>),
    Operate(oneshot::Sender<Result<SetupDone, LinkError>>),
}

/// The trust state, even if a panic poisoned its lock (it is plain data, always whole).
pub(super) fn lock_trust(t: &Mutex<PositionTrust>) -> std::sync::MutexGuard<'_, PositionTrust> {
    t.lock().unwrap_or_else(|e| e.into_inner())
}

/// The watch of [`crate::daemon::watch`] as the session's guard of a stream.
struct Guard(Arc<Geometry>);

impl StatusGuard for Guard {
    fn check(
        &self,
        report: &StatusReport,
        acked: u64,
        executed: u64,
        planner_blocks: usize,
    ) -> Option<String> {
        self.0
            .check(report, acked, executed, planner_blocks)
            .map(|v| v.to_string())
    }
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

pub(super) struct Task {
    serial: SerialSettings,
    machine: MachineSettings,
    timing: Timing,
    ctl: mpsc::UnboundedReceiver<Ctl>,
    shutdown: watch::Receiver<bool>,
    status: watch::Sender<MillStatus>,
    streaming: Arc<AtomicBool>,
    /// Position epochs and who set the position, shared with the link's handle.
    trust: Arc<Mutex<PositionTrust>>,
    /// The session's clock starts here.
    epoch: Instant,
    next_id: u64,
    replies: HashMap<u64, Reply>,
}

impl Task {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        serial: SerialSettings,
        machine: MachineSettings,
        timing: Timing,
        ctl: mpsc::UnboundedReceiver<Ctl>,
        shutdown: watch::Receiver<bool>,
        status: watch::Sender<MillStatus>,
        streaming: Arc<AtomicBool>,
        trust: Arc<Mutex<PositionTrust>>,
    ) -> Task {
        Task {
            serial,
            machine,
            timing,
            ctl,
            shutdown,
            status,
            streaming,
            trust,
            epoch: Instant::now(),
            next_id: 0,
            replies: HashMap::new(),
        }
    }

    fn now(&self) -> std::time::Duration {
        Instant::now() - self.epoch
    }

    pub(super) async fn run(mut self) {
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
            let mut shutdown = self.shutdown.clone();
            loop {
                tokio::select! {
                    _ = tokio::time::sleep_until(until) => break,
                    _ = shut_down(&mut shutdown) => return,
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
        let why = || LinkError::NotConnected(Some(problem.to_string()));
        match c {
            Ctl::Stream { events, .. } => {
                self.streaming.store(false, Ordering::SeqCst);
                let _ = events.try_send(StreamEvent::Failed {
                    line: None,
                    reason: Failure::NotStarted(format!("no mill connected ({problem})")),
                });
            }
            Ctl::Operate { reply, .. } => {
                let _ = reply.send(Err(why()));
            }
            Ctl::Setup(reply) => {
                let _ = reply.send(Err(why()));
            }
            Ctl::Command(_) => {}
        }
    }

    fn config(&self) -> SessionConfig {
        SessionConfig {
            status_poll: self.timing.status_poll,
            answer_timeout: self.timing.banner_timeout,
            dead_after_polls: self.timing.dead_after_polls,
            travel_mm: Some(self.machine.travel_mm),
        }
    }

    /// One connection; `None` when the daemon is going away, else why the link ended.
    pub(super) async fn session(&mut self, mut r: Reader, mut w: Writer) -> Option<String> {
        let mut sess = Session::new(self.config(), self.now());
        let mut buf = [0u8; 1024];
        let mut shutdown = self.shutdown.clone();
        loop {
            while let Some(bytes) = sess.poll_transmit() {
                if let Err(e) = write(&mut w, &bytes).await {
                    sess.handle_disconnect(&e, self.now());
                    while sess.poll_transmit().is_some() {}
                }
            }
            while let Some(ev) = sess.poll_event() {
                if let Some(end) = self.on_event(ev).await {
                    return Some(end);
                }
            }
            let wake = sess.poll_timeout().map(|t| self.epoch + t);
            let stream = sess.streaming().and_then(|id| match self.replies.get(&id) {
                Some(Reply::Stream(tx)) => Some(tx.clone()),
                _ => None,
            });
            tokio::select! {
                biased;
                n = r.read(&mut buf) => match n {
                    Ok(0) => sess.handle_disconnect("the port closed (end of file)", self.now()),
                    Ok(n) => sess.handle_bytes(&buf[..n], self.now()),
                    Err(e) => sess.handle_disconnect(&format!("read: {e}"), self.now()),
                },
                _ = shut_down(&mut shutdown) => return self.end(&mut sess, &mut w).await,
                c = self.ctl.recv() => match c {
                    None => return self.end(&mut sess, &mut w).await,
                    Some(c) => self.submit(&mut sess, c),
                },
                _ = sleep_until(wake) => sess.handle_timeout(self.now()),
                // The runner gave up on the stream (shutdown or watchdog).
                _ = closed(stream) => sess.stop_stream(self.now()),
            }
        }
    }

    /// The daemon is going away: a streaming mill is held before the port closes.
    async fn end(&self, sess: &mut Session, w: &mut Writer) -> Option<String> {
        sess.shutdown();
        while let Some(bytes) = sess.poll_transmit() {
            let _ = write(w, &bytes).await;
        }
        None
    }

    fn submit(&mut self, sess: &mut Session, c: Ctl) {
        let id = self.next_id;
        self.next_id += 1;
        let req = match c {
            Ctl::Command(cmd) => Request::Command(cmd),
            Ctl::Stream { program, events } => {
                self.replies.insert(id, Reply::Stream(events));
                Request::Stream(StreamRequest {
                    lines: program.lines,
                    done_before: program.done_before,
                    guard: program
                        .watch
                        .map(|g| Box::new(Guard(g)) as Box<dyn StatusGuard>),
                })
            }
            Ctl::Setup(reply) => {
                self.replies.insert(id, Reply::Setup(reply));
                Request::ReadSetup
            }
            Ctl::Operate { op, reply } => {
                self.replies.insert(id, Reply::Operate(reply));
                Request::Operate(op)
            }
        };
        sess.request(id, req, self.now());
    }

    /// Publishes one session event; `Some` when the session is over.
    async fn on_event(&mut self, ev: Event) -> Option<String> {
        match ev {
            Event::Connected { at_connect, .. } => self.status.send_modify(|s| {
                s.connected = true;
                s.last_problem = at_connect;
            }),
            Event::Status(r) => self.publish_status(&r),
            Event::Problem(p) => self
                .status
                .send_modify(|s| s.last_problem = Some(p.to_string())),
            Event::PositionLost(why) => {
                tracing::warn!("mill position may be lost: {why}");
                let mut t = lock_trust(&self.trust);
                t.epoch += 1;
                t.lost = Some(why);
                t.set_by = None;
                t.set_at_ms = None;
            }
            Event::PositionSet(how) => {
                let mut t = lock_trust(&self.trust);
                t.set_by = Some(how);
                t.set_at_ms = Some(now_ms());
            }
            Event::Log(Level::Debug, t) => tracing::debug!("{t}"),
            Event::Log(Level::Info, t) => tracing::info!("{t}"),
            Event::Log(Level::Warn, t) => tracing::warn!("{t}"),
            Event::Stream(id, e) => {
                let last = !matches!(e, StreamEvent::Progress { .. });
                let tx = match self.replies.get(&id) {
                    Some(Reply::Stream(tx)) => Some(tx.clone()),
                    _ => None,
                };
                if last {
                    self.replies.remove(&id);
                    self.streaming.store(false, Ordering::SeqCst);
                }
                if let Some(tx) = tx {
                    let _ = tx.send(e).await;
                }
            }
            Event::SetupRead(id, r) => {
                if let Some(Reply::Setup(tx)) = self.replies.remove(&id) {
                    let _ = tx.send(r.map_err(LinkError::Refused));
                }
            }
            Event::Operated(id, r) => {
                if let Some(Reply::Operate(tx)) = self.replies.remove(&id) {
                    let _ = tx.send(r.map_err(|e| match e {
                        OpError::Refused(e) => LinkError::Refused(e),
                        OpError::Link(e) => LinkError::NotConnected(Some(e)),
                    }));
                }
            }
            Event::Refused(id, why) => {
                let e = match why {
                    Refusal::Busy(t) => LinkError::Busy(t),
                    Refusal::Closed(t) => LinkError::NotConnected(Some(t)),
                };
                match self.replies.remove(&id) {
                    Some(Reply::Setup(tx)) => {
                        let _ = tx.send(Err(e));
                    }
                    Some(Reply::Operate(tx)) => {
                        let _ = tx.send(Err(e));
                    }
                    Some(Reply::Stream(_)) | None => {}
                }
            }
            Event::Closed(why) => return Some(why),
        }
        None
    }

    fn publish_status(&self, r: &StatusReport) {
        let mpos = r.machine_position();
        self.status.send_modify(|s| {
            s.connected = true;
            s.state = Some(r.state);
            if mpos.is_some() {
                s.mpos = mpos;
            }
            if let Some((f, _, _)) = r.overrides {
                s.feed_override = Some(u32::from(f));
            }
        });
    }
}

/// Once the link is told to shut down (or its handle is gone).
async fn shut_down(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}

async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

async fn closed(stream: Option<mpsc::Sender<StreamEvent>>) {
    match stream {
        Some(tx) => tx.closed().await,
        None => std::future::pending().await,
    }
}

async fn write(w: &mut Writer, bytes: &[u8]) -> Result<(), String> {
    w.write_all(bytes)
        .await
        .map_err(|e| format!("write: {e}"))?;
    w.flush().await.map_err(|e| format!("write: {e}"))
}
