//! The serial link against a scripted GRBL on a pseudo-terminal.

use std::io::{Read, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use isomill::daemon::api::{Event, Request};
use isomill::daemon::client::Client;
use isomill::daemon::config;
use isomill::daemon::job::Stage;
use isomill::daemon::journal::JobRecord;
use isomill::daemon::link::MillLink;
use isomill::daemon::serial::SerialLink;
use isomill::daemon::server::{self, Listeners};
use isomill::daemon::Daemon;
use serialport::{SerialPort, TTYPort};
use tokio::sync::watch;

struct FakeGrbl {
    stop: Arc<AtomicBool>,
    /// While set, `?` goes unanswered (a dead link, as far as the daemon can tell).
    mute: Arc<AtomicBool>,
    lines: Arc<Mutex<Vec<String>>>,
    thread: Option<std::thread::JoinHandle<()>>,
    _slave: TTYPort,
    path: String,
}

impl Drop for FakeGrbl {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A GRBL that answers `ok` to every program line except the `error_at`-th (1-based).
fn fake_grbl(error_at: Option<usize>) -> FakeGrbl {
    fake_grbl_with(error_at, None)
}

/// As [`fake_grbl`], holding back the first program line's `ok` for `first_ok_delay` while
/// still answering `?`.
fn fake_grbl_with(error_at: Option<usize>, first_ok_delay: Option<Duration>) -> FakeGrbl {
    let (mut master, slave) = {
        let _g = super::common::pty_lock();
        TTYPort::pair().unwrap()
    };
    let path = slave.name().unwrap();
    master.set_timeout(Duration::from_millis(20)).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let mute = Arc::new(AtomicBool::new(false));
    let lines = Arc::new(Mutex::new(Vec::new()));
    let (stop2, lines2, mute2) = (stop.clone(), lines.clone(), mute.clone());
    let thread = std::thread::spawn(move || {
        let mut line = Vec::new();
        let mut n = 0usize;
        let mut buf = [0u8; 256];
        let mut held_ok: Option<(std::time::Instant, Vec<u8>)> = None;
        while !stop2.load(Ordering::SeqCst) {
            if held_ok
                .as_ref()
                .is_some_and(|(at, _)| *at <= std::time::Instant::now())
            {
                let (_, rest) = held_ok.take().unwrap();
                let _ = master.write_all(&rest);
            }
            let got = match master.read(&mut buf) {
                Ok(k) => k,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(_) => {
                    std::thread::sleep(Duration::from_millis(10));
                    continue;
                }
            };
            let mut out = Vec::new();
            for &b in &buf[..got] {
                match b {
                    0x18 => {
                        line.clear();
                        out.extend_from_slice(b"\r\nGrbl 1.1h ['$' for help]\r\n");
                    }
                    b'?' if mute2.load(Ordering::SeqCst) => {}
                    b'?' => out.extend_from_slice(
                        b"<Idle|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0|WCO:0.000,0.000,0.000>\r\n",
                    ),
                    b'!' | b'~' | 0x80..=0xff => {}
                    b'\n' => {
                        let l = String::from_utf8_lossy(&line).into_owned();
                        line.clear();
                        match l.as_str() {
                            "$I" => out.extend_from_slice(
                                b"[VER:1.1h.20190830:]\r\n[OPT:V,15,128]\r\nok\r\n",
                            ),
                            "$$" => out.extend_from_slice(
                                b"$130=200.000\r\n$131=200.000\r\n$132=100.000\r\nok\r\n",
                            ),
                            "$#" => {
                                for p in [
                                    "G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92",
                                ] {
                                    out.extend_from_slice(
                                        format!("[{p}:0.000,0.000,0.000]\r\n").as_bytes(),
                                    );
                                }
                                out.extend_from_slice(
                                    b"[TLO:0.000]\r\n[PRB:0.000,0.000,0.000:0]\r\nok\r\n",
                                );
                            }
                            "$G" => out.extend_from_slice(
                                b"[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]\r\nok\r\n",
                            ),
                            "G4P0" => out.extend_from_slice(b"ok\r\n"),
                            _ => {
                                n += 1;
                                lines2.lock().unwrap().push(l);
                                let answer: &[u8] = if Some(n) == error_at {
                                    b"error:22\r\n"
                                } else {
                                    b"ok\r\n"
                                };
                                match (&mut held_ok, first_ok_delay) {
                                    (Some((_, rest)), _) => rest.extend_from_slice(answer),
                                    (None, Some(d)) if n == 1 => {
                                        held_ok =
                                            Some((std::time::Instant::now() + d, answer.to_vec()))
                                    }
                                    _ => out.extend_from_slice(answer),
                                }
                            }
                        }
                    }
                    b'\r' => {}
                    b => line.push(b),
                }
            }
            if !out.is_empty() {
                let _ = master.write_all(&out);
            }
        }
    });
    FakeGrbl {
        stop,
        mute,
        lines,
        thread: Some(thread),
        _slave: slave,
        path,
    }
}

fn run_job(root: &Path, grbl: &FakeGrbl, lines: usize) -> JobRecord {
    std::fs::create_dir_all(root.join("in")).unwrap();
    let text = format!(
        "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 100]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
         [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n\
         [timing]\nstatus_poll_ms = 20\nwatchdog_ms = 30000\n",
        grbl.path
    );
    let s = config::parse(&text, Path::new("isomill.toml"), root).unwrap();
    let socket = s.api.socket.clone();
    let nc = root.join("in/a.nc");
    let program: String = (1..=lines).map(|i| format!("G1 X-{i}.5 F300\n")).collect();
    std::fs::write(&nc, program).unwrap();
    let (tx, rx) = watch::channel(false);
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let link: Arc<dyn MillLink> = Arc::new(SerialLink::spawn(
                s.serial.clone(),
                s.machine.clone(),
                s.timing.clone(),
            ));
            let mut st = link.status();
            let (d, _) = Daemon::open(s, link).await.unwrap();
            let l = Listeners::bind(&d.settings.api).await.unwrap();
            // Wait for the link to come up (banner, $I, $$, first status).
            while !(st.borrow().connected
                && st.borrow().state == Some(isomill_protocol::MachineState::Idle))
            {
                st.changed().await.unwrap();
            }
            ready_tx.send(()).unwrap();
            server::run(d, l, rx).await.unwrap();
        });
    });
    ready_rx.recv().unwrap();
    let mut sub = Client::unix(&socket).unwrap();
    sub.set_timeout(Some(Duration::from_secs(60))).unwrap();
    sub.request(&Request::Subscribe).unwrap();
    let mut c = Client::unix(&socket).unwrap();
    let id = crate::common::submit_gcode(&mut c, nc);
    let end = loop {
        if let Some(Event::Job { job }) = sub.next_event().unwrap() {
            if job.id == id && job.stage.is_terminal() {
                break job;
            }
        }
    };
    tx.send(true).unwrap();
    thread.join().unwrap();
    end
}

/// A resumed program's lead-in lines carry the resume point's number; status reports that
/// arrive before the first `ok` must not report progress before that point (the journal
/// refuses progress that goes back, which would fail the resumed job).
#[test]
fn progress_of_a_resumed_program_starts_at_its_resume_point() {
    use isomill::daemon::link::{Program, StreamEvent};
    let dir = tempfile::tempdir().unwrap();
    let grbl = fake_grbl_with(None, Some(Duration::from_millis(300)));
    let text = format!(
        "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 100]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
         [storage]\ndata_dir = \"data\"\n[api]\nsocket = \"api.sock\"\n\
         [timing]\nstatus_poll_ms = 20\nwatchdog_ms = 30000\n",
        grbl.path
    );
    let s = config::parse(&text, Path::new("isomill.toml"), dir.path()).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let events = rt.block_on(async move {
        let link = SerialLink::spawn(s.serial.clone(), s.machine.clone(), s.timing.clone());
        let mut st = link.status();
        while !(st.borrow().connected
            && st.borrow().state == Some(isomill_protocol::MachineState::Idle))
        {
            st.changed().await.unwrap();
        }
        let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
        let lines = vec![
            (7, "G0Z5".to_string()),
            (7, "G1X-1F300".to_string()),
            (8, "G1X-2".to_string()),
            (9, "G1X-3".to_string()),
        ];
        link.start_stream(
            1,
            Program {
                lines,
                total: 9,
                done_before: 7,
                watch: None,
            },
            tx,
        )
        .unwrap();
        let mut seen = Vec::new();
        while let Some(ev) = rx.recv().await {
            let end = !matches!(ev, StreamEvent::Progress { .. });
            seen.push(ev);
            if end {
                break;
            }
        }
        seen
    });
    assert_eq!(events.last(), Some(&StreamEvent::Done), "{events:?}");
    let progress: Vec<(u64, u64)> = events
        .iter()
        .filter_map(|e| match e {
            StreamEvent::Progress { acked, executed } => Some((*acked, *executed)),
            _ => None,
        })
        .collect();
    assert!(
        progress.len() > 3,
        "status reports arrived while the first ok was held: {progress:?}"
    );
    assert!(
        progress.iter().all(|&(a, e)| a >= 7 && e >= 7 && e <= a),
        "{progress:?}"
    );
    assert!(progress
        .windows(2)
        .all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1));
    assert_eq!(progress.last(), Some(&(9, 9)));
}

#[test]
fn streams_a_program_to_grbl() {
    let dir = tempfile::tempdir().unwrap();
    let grbl = fake_grbl(None);
    let end = run_job(dir.path(), &grbl, 60);
    assert_eq!(end.stage, Stage::Done, "{:?}", end.reason);
    assert_eq!((end.acked_line, end.executed_line), (60, 60));
    let sent = grbl.lines.lock().unwrap().clone();
    assert_eq!(sent.len(), 60);
    assert_eq!(sent[0], "G1X-1.5F300");
    assert_eq!(sent[59], "G1X-60.5F300");
}

#[test]
fn grbl_error_fails_the_job_at_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let grbl = fake_grbl(Some(7));
    let end = run_job(dir.path(), &grbl, 60);
    assert_eq!(end.stage, Stage::Failed);
    assert_eq!(end.error_line, Some(7));
    let reason = end.reason.unwrap().to_string();
    assert!(reason.contains("error:22"), "{reason}");
    // Lines sent after the bad one were still accepted (GRBL goes on with its buffer) until
    // the hold and reset; character counting keeps at most 128 bytes in flight, so only a few.
    let sent = grbl.lines.lock().unwrap().len() as u64;
    assert!(sent < 7 + 128 / 11 + 1, "{sent} lines sent");
    assert!(
        end.acked_line <= sent,
        "{} acked of {sent} sent",
        end.acked_line
    );
    assert!(end.executed_line <= end.acked_line);
}

#[test]
fn dead_link_is_detected_and_reconnected() {
    let grbl = fake_grbl(None);
    let text = format!(
        "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 100]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
         [storage]\ndata_dir = \"data\"\n[api]\nsocket = \"api.sock\"\n\
         [timing]\nstatus_poll_ms = 20\ndead_after_polls = 3\nreconnect_min_ms = 20\nreconnect_max_ms = 100\n",
        grbl.path
    );
    let dir = tempfile::tempdir().unwrap();
    let s = config::parse(&text, Path::new("isomill.toml"), dir.path()).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let link = SerialLink::spawn(s.serial.clone(), s.machine.clone(), s.timing.clone());
        let st = link.status();
        let wait = |want: bool| {
            let mut st = st.clone();
            async move {
                loop {
                    let cur = st.borrow_and_update().clone();
                    if cur.connected == want
                        && (!want || cur.state == Some(isomill_protocol::MachineState::Idle))
                    {
                        return cur;
                    }
                    st.changed().await.unwrap();
                }
            }
        };
        wait(true).await;
        grbl.mute.store(true, Ordering::SeqCst);
        let down = wait(false).await;
        assert!(
            down.last_problem.as_deref().unwrap().contains("link dead"),
            "{down:?}"
        );
        grbl.mute.store(false, Ordering::SeqCst);
        let up = wait(true).await;
        assert_eq!(up.mpos, Some([0.0; 3]));
    });
}
