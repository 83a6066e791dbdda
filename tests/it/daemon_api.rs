//! The daemon end to end over its sockets, with a stand-in mill.

use std::io::{Read, Write};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use isomill::daemon::api::{Event, Request};
use isomill::daemon::client::{Client, ClientError};
use isomill::daemon::config;
use isomill::daemon::job::Stage;
use isomill::daemon::journal::JobRecord;
use isomill::daemon::link::{
    LinkError, MillCommand, MillLink, MillStatus, NoMill, Program, StreamEvent,
};
use isomill::daemon::stop::{Check, StopReason};
use isomill::daemon::store::Store;
use tokio::sync::{mpsc, watch};

const TOKEN: &str = "test-token-0123456789";

/// How the stand-in mill answers a program.
#[derive(Clone, Copy)]
enum Script {
    /// `ok` to every line, then Idle.
    AllOk,
    /// `error:22` at this file line.
    ErrorAt(u64),
    /// Answers the first line, then stays silent (until the daemon lets go).
    Stall,
}

struct FakeMill {
    script: Script,
    status: watch::Sender<MillStatus>,
    commands: Arc<Mutex<Vec<MillCommand>>>,
    /// The running stream's events, so that an abort can end it as the real link does.
    current: Mutex<Option<mpsc::Sender<StreamEvent>>>,
}

impl FakeMill {
    fn new(script: Script) -> (Arc<FakeMill>, Arc<Mutex<Vec<MillCommand>>>) {
        let (status, _) = watch::channel(MillStatus {
            connected: true,
            state: Some(isomill_protocol::MachineState::Idle),
            mpos: Some([0.0; 3]),
            feed_override: Some(100),
            last_problem: None,
        });
        let commands = Arc::new(Mutex::new(Vec::new()));
        (
            Arc::new(FakeMill {
                script,
                status,
                commands: commands.clone(),
                current: Mutex::new(None),
            }),
            commands,
        )
    }
}

impl MillLink for FakeMill {
    fn read_setup(
        &self,
    ) -> Result<
        tokio::sync::oneshot::Receiver<Result<isomill::daemon::link::MillSetup, LinkError>>,
        LinkError,
    > {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let _ = tx.send(Ok(isomill::daemon::link::MillSetup::zero()));
        Ok(rx)
    }
    fn command(&self, cmd: MillCommand) -> Result<(), LinkError> {
        self.commands.lock().unwrap().push(cmd);
        if cmd == MillCommand::Abort {
            if let Some(ev) = self.current.lock().unwrap().take() {
                let _ = ev.try_send(StreamEvent::Failed {
                    line: None,
                    reason: isomill::daemon::link::Failure::Aborted,
                });
            }
        }
        Ok(())
    }
    fn status(&self) -> watch::Receiver<MillStatus> {
        self.status.subscribe()
    }
    fn start_stream(
        &self,
        _id: u64,
        program: Program,
        events: mpsc::Sender<StreamEvent>,
    ) -> Result<(), LinkError> {
        let script = self.script;
        *self.current.lock().unwrap() = Some(events.clone());
        tokio::spawn(async move {
            let mut executed = program.lines[0].0 - 1;
            for (n, _) in &program.lines {
                match script {
                    Script::ErrorAt(l) if l == *n => {
                        let _ = events
                            .send(StreamEvent::Failed {
                                line: Some(l),
                                reason: isomill::daemon::link::Failure::Rejected(
                                    isomill_protocol::MillError::from_code(22),
                                ),
                            })
                            .await;
                        return;
                    }
                    Script::Stall if *n > program.lines[0].0 => {
                        events.closed().await;
                        return;
                    }
                    _ => {}
                }
                // The line before is known executed once this one is acknowledged.
                let _ = events
                    .send(StreamEvent::Progress {
                        acked: *n,
                        executed,
                    })
                    .await;
                executed = *n;
            }
            let _ = events
                .send(StreamEvent::Progress {
                    acked: executed,
                    executed,
                })
                .await;
            let _ = events.send(StreamEvent::Done).await;
        });
        Ok(())
    }
}

use super::common::ServedDaemon as Running;

fn settings(root: &Path, tcp: bool) -> config::Settings {
    std::fs::create_dir_all(root.join("in")).unwrap();
    let mut text = String::from(
        "[serial]\nport = \"/dev/null\"\n[machine]\ntravel_mm = [200, 200, 100]\nsafe_z_mm = 5\n\
         [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n\
         [timing]\nlink_wait_ms = 300\n",
    );
    if tcp {
        text.push_str(&format!(
            "[api.tcp]\nlisten = \"127.0.0.1:0\"\ntoken = \"{TOKEN}\"\n"
        ));
    }
    config::parse(&text, Path::new("isomill.toml"), root).unwrap()
}

fn start(root: &Path, link: Arc<dyn MillLink>, tcp: bool) -> Running {
    Running::start(settings(root, tcp), move || link)
}

fn write_nc(root: &Path, name: &str, lines: usize) -> PathBuf {
    let p = root.join("in").join(name);
    let text: String = (1..=lines).map(|i| format!("G1 X-{i} F300\n")).collect();
    std::fs::write(&p, text).unwrap();
    p
}

fn submit_nc(c: &mut Client, path: &Path) -> JobRecord {
    let r = c
        .request(&Request::Submit {
            job_toml: None,
            gcode: Some(path.into()),
            base_dir: None,
            name: None,
        })
        .unwrap();
    serde_json::from_value(r["job"].clone()).unwrap()
}

/// Follows events until job `id` ends; returns the stages seen and the last record.
fn follow(sub: &mut Client, id: u64) -> (Vec<Stage>, JobRecord) {
    let mut stages = Vec::new();
    loop {
        match sub
            .next_event()
            .unwrap()
            .expect("daemon closed the subscription")
        {
            Event::Job { job } if job.id == id => {
                if stages.last() != Some(&job.stage) {
                    stages.push(job.stage);
                }
                if job.stage.is_terminal() {
                    return (stages, job);
                }
            }
            _ => {}
        }
    }
}

fn subscribe(r: &Running) -> Client {
    let mut sub = r.client();
    let reply = sub.request(&Request::Subscribe).unwrap();
    assert_eq!(reply["subscribed"], true);
    sub
}

#[test]
fn round_trip_without_a_mill() {
    let dir = tempfile::tempdir().unwrap();
    let r = start(dir.path(), Arc::new(NoMill::new("test: no port")), false);
    let mode = std::fs::metadata(&r.socket).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let mut c = r.client();
    let st = c.request(&Request::Status).unwrap();
    assert_eq!(st["status"]["mill"]["state"], "Disconnected");
    assert_eq!(st["status"]["queue_stopped"], serde_json::Value::Null);
    assert_eq!(
        c.request(&Request::Jobs).unwrap()["jobs"],
        serde_json::json!([])
    );
    let err = c.request(&Request::Hold).unwrap_err();
    assert!(
        err.to_string()
            .contains("no mill connected (test: no port)"),
        "{err}"
    );

    let mut sub = subscribe(&r);
    let nc = write_nc(dir.path(), "a.nc", 5);
    let job = submit_nc(&mut c, &nc);
    assert_eq!(job.stage, Stage::Queued);
    let (stages, end) = follow(&mut sub, job.id);
    assert_eq!(stages.last(), Some(&Stage::Failed), "{stages:?}");
    assert!(stages.contains(&Stage::Checking));
    let reason = end.reason.unwrap();
    assert!(
        matches!(&reason, StopReason::Refused { check: Check::Link, message } if message.contains("no mill connected")),
        "{reason:?}"
    );
    let st = c.request(&Request::Status).unwrap();
    assert!(st["status"]["queue_stopped"]
        .as_str()
        .unwrap()
        .contains("job 1"));

    // Outside the input directories: refused, naming the path.
    let err = c
        .request(&Request::Submit {
            job_toml: None,
            gcode: Some("/etc/passwd".into()),
            base_dir: None,
            name: None,
        })
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("outside the allowed input directories"),
        "{err}"
    );
    let err = c
        .request(&Request::Submit {
            job_toml: Some("volume = 3\n".into()),
            gcode: None,
            base_dir: None,
            name: None,
        })
        .unwrap_err();
    assert!(err.to_string().starts_with("JOB.toml: line 1"), "{err}");
    r.stop();
    assert!(
        !dir.path().join("api.sock").exists(),
        "socket file left behind"
    );
}

#[test]
fn streams_a_job_and_journals_progress() {
    let dir = tempfile::tempdir().unwrap();
    let (mill, _) = FakeMill::new(Script::AllOk);
    let r = start(dir.path(), mill, false);
    let mut sub = subscribe(&r);
    let mut c = r.client();
    let job = submit_nc(&mut c, &write_nc(dir.path(), "a.nc", 40));
    let (stages, end) = follow(&mut sub, job.id);
    assert_eq!(
        stages,
        vec![
            Stage::Queued,
            Stage::Checking,
            Stage::Streaming,
            Stage::Done
        ]
    );
    assert_eq!(
        (end.acked_line, end.executed_line, end.total_lines),
        (40, 40, Some(40))
    );
    r.stop();
    let (store, rec) = Store::open(&dir.path().join("data")).unwrap();
    assert!(rec.interrupted.is_empty() && rec.warnings.is_empty());
    assert_eq!(store.get(job.id).unwrap(), &end);
}

#[test]
fn mill_error_fails_the_job_and_stops_the_queue() {
    let dir = tempfile::tempdir().unwrap();
    let (mill, _) = FakeMill::new(Script::ErrorAt(3));
    let r = start(dir.path(), mill, false);
    let mut sub = subscribe(&r);
    let mut c = r.client();
    let nc = write_nc(dir.path(), "a.nc", 10);
    let a = submit_nc(&mut c, &nc);
    let b = submit_nc(&mut c, &nc);
    let (_, end) = follow(&mut sub, a.id);
    assert_eq!(end.stage, Stage::Failed);
    assert_eq!(end.error_line, Some(3));
    assert!(
        matches!(&end.reason, Some(StopReason::MillError { line: 3, error }) if error.starts_with("error:22")),
        "{:?}",
        end.reason
    );
    assert_eq!((end.acked_line, end.executed_line), (2, 1));
    // b waits for the operator.
    let jobs: Vec<JobRecord> =
        serde_json::from_value(c.request(&Request::Jobs).unwrap()["jobs"].clone()).unwrap();
    assert_eq!(jobs[1].stage, Stage::Queued);
    // Resume job a after its last executed line, then let the queue go.
    let resumed: JobRecord = serde_json::from_value(
        c.request(&Request::ResumeJob {
            id: a.id,
            from_line: Some(1),
            position_confirmed: false,
        })
        .unwrap()["job"]
            .clone(),
    )
    .unwrap();
    assert_eq!(resumed.from_line, 1);
    c.request(&Request::ResumeQueue).unwrap();
    let (_, end_b) = follow(&mut sub, b.id);
    assert_eq!(
        end_b.error_line,
        Some(3),
        "b runs first (queue order), fails the same way"
    );
    r.stop();
}

#[test]
fn stopping_the_daemon_interrupts_the_running_job() {
    let dir = tempfile::tempdir().unwrap();
    let (mill, commands) = FakeMill::new(Script::Stall);
    mill.status
        .send_modify(|s| s.state = Some(isomill_protocol::MachineState::Run));
    let r = start(dir.path(), mill, false);
    let mut sub = subscribe(&r);
    let mut c = r.client();
    let job = submit_nc(&mut c, &write_nc(dir.path(), "a.nc", 10));
    loop {
        if let Some(Event::Job { job: j }) = sub.next_event().unwrap() {
            if j.acked_line == 1 {
                break;
            }
        }
    }
    r.stop();
    assert!(
        commands.lock().unwrap().contains(&MillCommand::Hold),
        "moving mill not held"
    );
    let (store, rec) = Store::open(&dir.path().join("data")).unwrap();
    assert!(
        rec.interrupted.is_empty(),
        "the daemon recorded it before exiting"
    );
    let j = store.get(job.id).unwrap();
    assert_eq!(j.stage, Stage::Interrupted);
    assert_eq!(j.acked_line, 1);
    assert!(store.stopped().is_some());
}

#[test]
fn bad_requests_get_error_replies() {
    let dir = tempfile::tempdir().unwrap();
    let r = start(dir.path(), Arc::new(NoMill::new("none")), false);
    let mut c = r.client();
    let e = c.raw(b"{\"cmd\":").unwrap();
    assert_eq!(e["ok"], false);
    assert!(
        e["error"].as_str().unwrap().starts_with("bad request: EOF"),
        "{e}"
    );
    let e = c.raw(br#"{"cmd":"fly"}"#).unwrap();
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .contains("unknown variant `fly`"),
        "{e}"
    );
    let e = c.raw(br#"{"cmd":"override","feed":"lots"}"#).unwrap();
    assert!(e["error"].as_str().unwrap().contains("invalid type"), "{e}");
    let e = c.raw(br#"{"cmd":"override","feed":500}"#).unwrap();
    assert!(
        e["error"].as_str().unwrap().contains("override feed: 500"),
        "{e}"
    );
    // The connection survives bad requests.
    assert_eq!(c.raw(br#"{"cmd":"status"}"#).unwrap()["ok"], true);

    // An oversize line: error, then the daemon closes.
    let mut s = std::os::unix::net::UnixStream::connect(&r.socket).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let big = vec![b'x'; 70 * 1024];
    let _ = s.write_all(&big);
    let _ = s.write_all(b"\n");
    let mut reply = String::new();
    let _ = s.read_to_string(&mut reply);
    assert!(reply.contains("longer than 65536 bytes"), "{reply}");
    assert_eq!(reply.lines().count(), 1);
}

#[test]
fn tcp_needs_the_token_first() {
    let dir = tempfile::tempdir().unwrap();
    let r = start(dir.path(), Arc::new(NoMill::new("none")), true);
    let addr = r.tcp.unwrap().to_string();
    assert!(r.tcp.unwrap().ip().is_loopback());
    // No token: refused and closed, nothing served.
    let mut s = std::net::TcpStream::connect(&addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    s.write_all(b"{\"cmd\":\"jobs\"}\n{\"cmd\":\"status\",\"token\":\"test-token-0123456789\"}\n")
        .unwrap();
    let mut reply = String::new();
    let _ = s.read_to_string(&mut reply);
    assert_eq!(reply.lines().count(), 1, "{reply}");
    assert!(reply.contains("unauthorized"), "{reply}");
    // Wrong token, and bad JSON before any token, are refused the same way.
    for line in [
        "{\"cmd\":\"status\",\"token\":\"test-token-0123456788\"}\n",
        "{\"cmd\":\n",
    ] {
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        s.write_all(line.as_bytes()).unwrap();
        let mut reply = String::new();
        let _ = s.read_to_string(&mut reply);
        assert!(reply.contains("unauthorized"), "{line}: {reply}");
    }
    let mut c = Client::tcp(&addr, "wrong-token-0123456789".into()).unwrap();
    assert!(
        matches!(c.request(&Request::Status), Err(ClientError::Refused(m)) if m.contains("unauthorized"))
    );
    let mut c = Client::tcp(&addr, TOKEN.into()).unwrap();
    assert_eq!(c.request(&Request::Status).unwrap()["ok"], true);
    assert_eq!(c.request(&Request::Jobs).unwrap()["ok"], true);
}

#[test]
fn operator_abort_ends_the_job_as_aborted() {
    let dir = tempfile::tempdir().unwrap();
    let (mill, commands) = FakeMill::new(Script::Stall);
    let r = start(dir.path(), mill, false);
    let mut sub = subscribe(&r);
    let mut c = r.client();
    let nc = write_nc(dir.path(), "a.nc", 10);
    let job = submit_nc(&mut c, &nc);
    let next = submit_nc(&mut c, &nc);
    loop {
        if let Some(Event::Job { job: j }) = sub.next_event().unwrap() {
            if j.id == job.id && j.acked_line == 1 {
                break;
            }
        }
    }
    // Unlocking under a running job is refused; abort is not.
    let err = c.request(&Request::Unlock).unwrap_err();
    assert!(
        err.to_string().contains("abort it before unlocking"),
        "{err}"
    );
    let reply = c.request(&Request::Abort).unwrap();
    assert_eq!(reply["aborting"], job.id);
    let (_, end) = follow(&mut sub, job.id);
    assert_eq!(end.stage, Stage::Aborted);
    assert_eq!(end.reason, Some(StopReason::Aborted));
    assert!(commands.lock().unwrap().contains(&MillCommand::Abort));
    // The next job waits: an aborted job stops the queue like a failed one.
    let st = c.request(&Request::Status).unwrap();
    assert!(
        st["status"]["queue_stopped"]
            .as_str()
            .unwrap()
            .contains("aborted"),
        "{st}"
    );
    let jobs: Vec<JobRecord> =
        serde_json::from_value(c.request(&Request::Jobs).unwrap()["jobs"].clone()).unwrap();
    assert_eq!(
        jobs.iter().find(|j| j.id == next.id).unwrap().stage,
        Stage::Queued
    );
    r.stop();
}

/// The client reads every reply into the type the daemon wrote it from.
#[test]
fn replies_arrive_typed() {
    use isomill::daemon::api::{Answer, Cleared, Queued};
    let dir = tempfile::tempdir().unwrap();
    let (mill, _) = FakeMill::new(Script::Stall);
    let r = start(dir.path(), mill, false);
    let mut c = r.client();
    let mut sub = subscribe(&r);
    let nc = write_nc(dir.path(), "a.nc", 5);
    let submit = Request::Submit {
        job_toml: None,
        gcode: Some(nc.clone()),
        base_dir: None,
        name: Some("typed".into()),
    };
    let Answer::Queued(Queued { job, note: None }) = c.call(&submit).unwrap() else {
        panic!("submit answers the job queued")
    };
    assert_eq!((job.name.as_str(), job.stage), ("typed", Stage::Queued));
    let Answer::Queued(Queued { job: next, .. }) = c.call(&submit).unwrap() else {
        panic!("submit answers the job queued")
    };
    // The first job streams (and stalls); the second waits behind it.
    loop {
        if let Some(Event::Job { job: j }) = sub.next_event().unwrap() {
            if j.id == job.id && j.stage == Stage::Streaming {
                break;
            }
        }
    }
    let st = c.status().unwrap();
    assert_eq!(st.active.as_ref().map(|j| j.id), Some(job.id));
    assert_eq!(st.queued, 1);
    let list = c.jobs().unwrap();
    assert_eq!(
        list.jobs.iter().map(|j| j.id).collect::<Vec<_>>(),
        [job.id, next.id]
    );
    assert!(list.unreadable.is_empty());
    assert_eq!(
        c.call(&Request::Abort).unwrap(),
        Answer::Aborting(isomill::daemon::api::Aborting {
            aborting: Some(job.id)
        })
    );
    let (_, end) = follow(&mut sub, job.id);
    assert_eq!(end.reason, Some(StopReason::Aborted));
    assert_eq!(
        c.call(&Request::Clear).unwrap(),
        Answer::Cleared(Cleared {
            aborted: vec![next.id]
        })
    );
    assert_eq!(
        c.jobs().unwrap().jobs[1].reason,
        Some(StopReason::Cleared),
        "a cleared job says so"
    );
    r.stop();
}
