//! One reader of the mill's bytes: a message that arrives half while the idle loop reads and
//! half once a stream has started (or the other way round) is still one message. The task
//! runs on one thread against a scripted mill on an in-memory pipe, so the order of bytes
//! and control messages is exactly the one written here.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt, DuplexStream};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

use super::task::{Ctl, Task};
use crate::daemon::config::{MachineSettings, SerialSettings, Timing};
use crate::daemon::link::{MillCommand, MillStatus, Program, StreamEvent};
use crate::daemon::position::PositionTrust;

/// How long the scripted mill waits for the daemon before the test fails (never reached
/// when the daemon behaves; only a hang ends there).
const PATIENCE: Duration = Duration::from_secs(20);

fn report(p: [f64; 3]) -> Vec<u8> {
    format!(
        "<Idle|MPos:{:.3},{:.3},{:.3}|Bf:15,128|FS:0,0>\r\n",
        p[0], p[1], p[2]
    )
    .into_bytes()
}

struct Rig {
    mill: DuplexStream,
    /// Bytes the daemon sent that no `expect` consumed yet.
    rx: Vec<u8>,
    ctl: mpsc::UnboundedSender<Ctl>,
    status: watch::Receiver<MillStatus>,
    task: JoinHandle<Option<String>>,
    _shutdown: watch::Sender<bool>,
}

impl Rig {
    /// A connected link, past setup, its idle loop waiting for the answer to its first `?`.
    async fn start() -> Rig {
        let (daemon, mill) = tokio::io::duplex(1 << 16);
        let (r, w) = tokio::io::split(daemon);
        let (ctl, ctl_rx) = mpsc::unbounded_channel();
        let (st_tx, status) = watch::channel(MillStatus::disconnected(None));
        let (shutdown, shutdown_rx) = watch::channel(false);
        let timing = Timing {
            status_poll: Duration::from_millis(50),
            banner_timeout: PATIENCE,
            watchdog: PATIENCE,
            // Unanswered polls are part of the script: never a dead link here.
            dead_after_polls: 100_000,
            reconnect_min: Duration::from_millis(50),
            reconnect_max: Duration::from_millis(200),
            link_wait: PATIENCE,
        };
        let mut task = Task::new(
            SerialSettings {
                port: "/dev/null".into(),
                baud: 115_200,
            },
            MachineSettings {
                travel_mm: [200.0; 3],
                safe_z_mm: 5.0,
                require_soft_limits: false,
            },
            timing,
            ctl_rx,
            shutdown_rx,
            st_tx,
            Arc::new(AtomicBool::new(true)),
            Arc::new(Mutex::new(PositionTrust::default())),
        );
        let task = tokio::spawn(async move { task.session(Box::new(r), Box::new(w)).await });
        let mut rig = Rig {
            mill,
            rx: Vec::new(),
            ctl,
            status,
            task,
            _shutdown: shutdown,
        };
        rig.expect(&[0x18]).await;
        rig.send(b"\r\nGrbl 1.1h ['$' for help]\r\n").await;
        rig.expect(b"$I\n").await;
        rig.send(b"[VER:1.1h.20190830:]\r\n[OPT:V,15,128]\r\nok\r\n")
            .await;
        rig.expect(b"$$\n").await;
        rig.send(b"$10=2\r\n$130=200.000\r\n$131=200.000\r\n$132=200.000\r\nok\r\n")
            .await;
        rig.expect(b"?").await;
        rig
    }

    async fn send(&mut self, bytes: &[u8]) {
        self.mill.write_all(bytes).await.unwrap();
    }

    /// Reads what the daemon sends until `pat`, dropping everything up to its end.
    async fn expect(&mut self, pat: &[u8]) {
        let deadline = tokio::time::Instant::now() + PATIENCE;
        loop {
            if let Some(i) = self.rx.windows(pat.len()).position(|w| w == pat) {
                self.rx.drain(..i + pat.len());
                return;
            }
            let mut buf = [0u8; 512];
            match tokio::time::timeout_at(deadline, self.mill.read(&mut buf)).await {
                Ok(Ok(n)) if n > 0 => self.rx.extend_from_slice(&buf[..n]),
                Ok(_) => panic!("the daemon closed the link"),
                Err(_) => panic!(
                    "the daemon never sent {:?}; it sent {:?}",
                    String::from_utf8_lossy(pat),
                    String::from_utf8_lossy(&self.rx)
                ),
            }
        }
    }

    /// Starts streaming a one-line program; returns once its line reached the mill.
    async fn stream(&mut self) -> mpsc::Receiver<StreamEvent> {
        let (tx, rx) = mpsc::channel(256);
        let program = Program {
            lines: vec![(1, "G1X1F100".into())],
            total: 1,
            done_before: 0,
            watch: None,
        };
        // After the bytes already sent: the link reads those before it looks at commands.
        let _ = self.ctl.send(Ctl::Stream {
            program,
            events: tx,
        });
        self.expect(b"G1X1F100\n").await;
        rx
    }

    async fn status_where(&mut self, what: &str, f: impl FnMut(&MillStatus) -> bool) {
        let seen = matches!(
            tokio::time::timeout(PATIENCE, self.status.wait_for(f)).await,
            Ok(Ok(_))
        );
        assert!(seen, "never saw {what}; status {:?}", *self.status.borrow());
    }

    async fn stop(self) {
        drop(self.ctl);
        assert_eq!(self.task.await.unwrap(), None);
    }
}

/// The stream's last event other than progress.
async fn outcome(events: &mut mpsc::Receiver<StreamEvent>) -> StreamEvent {
    loop {
        match tokio::time::timeout(PATIENCE, events.recv()).await {
            Ok(Some(StreamEvent::Progress { .. })) => {}
            Ok(Some(ev)) => return ev,
            Ok(None) => panic!("the stream ended without a word"),
            Err(_) => panic!("the stream never ended"),
        }
    }
}

/// Ends the one-line stream: `ok`, then the Idle report that completes it.
async fn finish(rig: &mut Rig, events: &mut mpsc::Receiver<StreamEvent>, tail: &[u8]) {
    let mut bytes = b"ok\r\n".to_vec();
    bytes.extend(report([4.0, 5.0, 6.0]));
    bytes.extend_from_slice(tail);
    rig.send(&bytes).await;
    assert_eq!(outcome(events).await, StreamEvent::Done);
}

#[tokio::test(flavor = "current_thread")]
async fn a_status_report_split_as_a_stream_starts_or_ends_arrives_whole() {
    let mut rig = Rig::start().await;
    let split = report([1.0, 2.0, 3.0]);
    for k in 1..split.len() {
        // Idle → stream: the idle loop holds the first k bytes when the stream starts.
        rig.send(&split[..k]).await;
        let mut events = rig.stream().await;
        rig.send(&split[k..]).await;
        rig.status_where(&format!("the split report (k = {k})"), |s| {
            s.mpos == Some([1.0, 2.0, 3.0])
        })
        .await;
        // Stream → idle: the report that ends the stream comes with the first k bytes of
        // the next one; the idle loop gets the rest.
        let next = report([7.0, 8.0, 9.0]);
        finish(&mut rig, &mut events, &next[..k]).await;
        rig.send(&next[k..]).await;
        rig.status_where(&format!("the report after the stream (k = {k})"), |s| {
            s.mpos == Some([7.0, 8.0, 9.0])
        })
        .await;
    }
    rig.stop().await;
}

#[tokio::test(flavor = "current_thread")]
async fn an_ok_split_as_a_stream_starts_answers_its_line() {
    let mut rig = Rig::start().await;
    let ok = b"ok\r\n";
    for k in 1..ok.len() {
        rig.send(&ok[..k]).await;
        let mut events = rig.stream().await;
        let mut rest = ok[k..].to_vec();
        rest.extend(report([4.0, 5.0, 6.0]));
        rig.send(&rest).await;
        assert_eq!(outcome(&mut events).await, StreamEvent::Done, "k = {k}");
    }
    rig.stop().await;
}

#[tokio::test(flavor = "current_thread")]
async fn an_alarm_split_as_a_stream_starts_or_ends_is_not_lost() {
    let mut rig = Rig::start().await;
    let (hard, soft) = (b"ALARM:1\r\n", b"ALARM:2\r\n");
    for k in 1..hard.len() {
        rig.send(&hard[..k]).await;
        let mut events = rig.stream().await;
        rig.send(&hard[k..]).await;
        match outcome(&mut events).await {
            StreamEvent::Failed { reason, .. } => {
                let reason = reason.to_string();
                assert!(reason.contains("ALARM:1"), "k = {k}: {reason}")
            }
            other => panic!("k = {k}: {other:?}"),
        }
        // Stream → idle: another alarm right after the report that ends a stream (the
        // operator's problem line shows ALARM:1 until then).
        let mut events = rig.stream().await;
        finish(&mut rig, &mut events, &soft[..k]).await;
        rig.send(&soft[k..]).await;
        rig.status_where(&format!("the alarm after the stream (k = {k})"), |s| {
            s.last_problem
                .as_deref()
                .is_some_and(|p| p.starts_with("ALARM:2"))
        })
        .await;
    }
    rig.stop().await;
}

/// The reason carries the failed line apart from the mill's error text.
#[tokio::test(flavor = "current_thread")]
async fn a_refused_line_fails_the_stream_with_a_reason_that_does_not_repeat_the_line() {
    let mut rig = Rig::start().await;
    let mut events = rig.stream().await;
    rig.send(b"error:22\r\n").await;
    // The abort: feed hold, a report of the stopped mill, the reset and its banner.
    rig.expect(b"!").await;
    rig.send(b"<Hold:0|MPos:1.000,0.000,0.000|Bf:15,128|FS:0,0>\r\n")
        .await;
    rig.expect(&[0x18]).await;
    rig.send(b"\r\nGrbl 1.1h ['$' for help]\r\n").await;
    match outcome(&mut events).await {
        StreamEvent::Failed { line, reason } => {
            let reason = reason.to_string();
            assert_eq!(line, Some(1));
            assert!(reason.starts_with("error:22"), "{reason}");
            assert!(!reason.contains("line"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    rig.stop().await;
}

/// An `ok` for the idle loop's `$X` that comes after a stream was asked for belongs to the
/// `$X`: the stream starts once it has come, and its own line gets the next `ok`.
#[tokio::test(flavor = "current_thread")]
async fn a_stream_waits_for_the_answer_to_an_unlock() {
    let mut rig = Rig::start().await;
    let _ = rig.ctl.send(Ctl::Command(MillCommand::Unlock));
    rig.expect(b"$X\n").await;
    let (tx, mut events) = mpsc::channel(256);
    let _ = rig.ctl.send(Ctl::Stream {
        program: Program {
            lines: vec![(1, "G1X1F100".into())],
            total: 1,
            done_before: 0,
            watch: None,
        },
        events: tx,
    });
    // Let the link take the request before the `$X` is answered.
    for _ in 0..20 {
        tokio::task::yield_now().await;
    }
    rig.send(b"[MSG:Caution: Unlocked]\r\nok\r\n").await;
    rig.expect(b"G1X1F100\n").await;
    let mut end = b"ok\r\n".to_vec();
    end.extend(report([4.0, 5.0, 6.0]));
    rig.send(&end).await;
    assert_eq!(outcome(&mut events).await, StreamEvent::Done);
    rig.stop().await;
}
