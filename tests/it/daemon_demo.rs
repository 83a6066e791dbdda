//! The daemon's own render job end to end on the simulated mill, `isomill watch` against a
//! job in flight, and the data-directory lock.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use isomill::cutcheck::CutTarget;
use isomill::daemon::api::{Event, Request};
use isomill::daemon::background::Background;
use isomill::daemon::client::Client;
use isomill::daemon::config::{self, Settings};
use isomill::daemon::job::{PlacementSpec, Stage, ToolpathSpec};
use isomill::daemon::journal::JobRecord;
use isomill::daemon::link::NoMill;
use isomill::daemon::link::{LinkError, MillCommand, MillLink, MillStatus, Program, StreamEvent};
use isomill::daemon::planning::{self, PlanInput};
use isomill::daemon::serial::SerialLink;
use isomill::depthmap::DepthMap;
use isomill::render::RenderStats;
use isomill::volume::phantom::{build, PhantomKind, PhantomSpec};
use isomill_sim::stock::StockBox;
use isomill_sim::{Sim, SimConfig, SimHandle};
use tokio::sync::{mpsc, watch, Semaphore};

use super::common::ServedDaemon;

/// The sim's height-field cell, mm: also the bound on the largest gouge.
const CELL: f64 = 0.05;

fn settings(root: &Path, port: &Path, extra: &str) -> Settings {
    std::fs::create_dir_all(root.join("in")).unwrap();
    let text = format!(
        "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 200]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
         [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n\
         [timing]\nstatus_poll_ms = 50\ndead_after_polls = 40\n{extra}",
        port.display()
    );
    config::parse(&text, Path::new("isomill.toml"), root).unwrap()
}

use crate::common::{follow, wait_idle};

const TOOLS: &str =
    "[tools.ball3]\nshape = \"ball:3\"\nfeed_mm_min = 800\nplunge_mm_min = 200\nrpm = 12000\n";

/// The top of the sphere phantom (radius 40 mm) seen down −z: 121² pixels of 0.05 mm, on a
/// 6 × 6 × 4 mm stock, 0.25 mm stepover (a scallop within the job's budget). Slopes stay
/// under 10°, so the plain (unrefined) CL grid the daemon plans with adds little material.
const JOB: &str = "name = \"sphere top\"\nvolume = \"sphere.nrrd\"\ntool = \"ball3\"\n\
    [render]\niso = 0.0\npixel_mm = 0.05\nsize = [121, 121]\n\
    [placement]\nstock_mm = [6, 6, 4]\n[toolpath]\nstepover_mm = 0.25\n";

/// The sphere phantom in `root/in`, a sim (with `faults`) whose stock is the block the daemon
/// places the job in, and a daemon on it.
fn sphere_job_rig(root: &Path, faults: &str) -> (Settings, SimHandle, ServedDaemon) {
    let mut s = settings(root, &root.join("mill"), TOOLS);
    let p = build(&PhantomSpec {
        kind: PhantomKind::Sphere,
        spacing: [2.0; 3],
        noise_hu: 0.0,
        blur_mm: 0.0,
        seed: 1,
    });
    isomill::volume::io::save(&root.join("in/sphere.nrrd"), &p.volume).unwrap();

    // The sim's stock is the job's whole block, as the daemon places it in machine space.
    let placement: PlacementSpec = toml::from_str("stock_mm = [6, 6, 4]").unwrap();
    let block = planning::stock_box(&placement, &s.machine).unwrap();
    let mut cfg = SimConfig::new(root.join("mill"));
    cfg.time_scale = 0.0;
    cfg.machine.stock = Some(block);
    cfg.machine.cell = CELL;
    cfg.machine.tool = "ball:3".parse().unwrap();
    cfg.machine.faults = faults.parse().unwrap();
    let sim = {
        let _g = super::common::pty_lock();
        Sim::spawn(cfg).unwrap().0
    };
    // The sim runs as fast as it can and may answer late on a busy machine: these tests are
    // about the cut, not about detecting a dead link.
    s.timing.watchdog = Duration::from_secs(30);
    s.timing.dead_after_polls = 200;
    let (serial, machine, timing) = (s.serial.clone(), s.machine.clone(), s.timing.clone());
    let d = ServedDaemon::start(s.clone(), move || -> Arc<dyn MillLink> {
        Arc::new(SerialLink::spawn(serial, machine, timing))
    });
    (s, sim, d)
}

/// Submits [`JOB`] once the mill is Idle and follows it to its end (id, stages, record).
fn submit_sphere_job(
    c: &mut Client,
    sub: &mut Client,
    root: &Path,
) -> (u64, Vec<Stage>, JobRecord) {
    wait_idle(c);
    sub.request(&Request::Subscribe).unwrap();
    let r = c
        .request(&Request::Submit {
            job_toml: Some(JOB.into()),
            gcode: None,
            base_dir: Some(root.join("in")),
            name: None,
        })
        .unwrap();
    let id = r["job"]["id"].as_u64().unwrap();
    let (stages, end) = follow(sub, id);
    (id, stages, end)
}

#[test]
fn render_job_through_the_daemon_cuts_its_depth_map() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (s, sim, d) = sphere_job_rig(root, "");
    let placement: PlacementSpec = toml::from_str("stock_mm = [6, 6, 4]").unwrap();
    let (mut c, mut sub) = (d.client(), d.client());
    let (id, stages, end) = submit_sphere_job(&mut c, &mut sub, root);
    assert_eq!(end.stage, Stage::Done, "{:?}", end.reason);
    use Stage::*;
    assert_eq!(
        stages,
        [Queued, Rendering, Planning, Checking, Streaming, Done]
    );
    assert_eq!(Some(end.executed_line), end.total_lines);
    let cut = sim.stock().unwrap();
    let stats = sim.stats().unwrap();
    assert_eq!(stats.crashes, 0, "{:?}", stats.first_crash);
    d.stop();
    sim.stop().unwrap();

    let job_dir = root.join(format!("data/jobs/{id:06}"));
    for f in [
        "depth.exr",
        "shaded.png",
        "job.nc",
        "report.json",
        "JOB.toml",
    ] {
        let p = job_dir.join(f);
        assert!(
            p.metadata().map(|m| m.len() > 0).unwrap_or(false),
            "{}",
            p.display()
        );
    }
    // The target is the job's own depth-map, placed as the daemon's planner placed it.
    let map = DepthMap::read_exr(&job_dir.join("depth.exr")).unwrap();
    assert_eq!((map.width, map.height), (121, 121));
    assert_eq!(map.hits(), 121 * 121, "the window is all sphere");
    let toolpath: ToolpathSpec = toml::from_str("stepover_mm = 0.25").unwrap();
    let input = PlanInput {
        map: map.clone(),
        render: RenderStats::default(),
        tool: s.tools["ball3"].tool.clone(),
        placement,
        toolpath,
        machine: s.machine.clone(),
        dir: PathBuf::new(),
        fill: None,
    };
    let ts = planning::settings(&input).unwrap();
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(job_dir.join("report.json")).unwrap()).unwrap();
    let scallop = report["plan"]["budget"]["scallop_target"].as_f64().unwrap();
    assert_eq!(report["plan"]["scallop_within_budget"], true, "{report}");
    let target = CutTarget::new(&map, &ts).unwrap();
    let (check, _) = target.check(&cut, ts.tolerance);
    eprintln!(
        "sphere top via the daemon: {} lines, max gouge {:.4} mm, excess p95 {:.4} mm \
         reachable ({:.0} %), scallop {scallop:.4} + tolerance {}",
        end.executed_line,
        check.all.max_gouge,
        check.reachable.excess_p95,
        100.0 * check.reachable_fraction,
        ts.tolerance
    );
    assert!(check.all.cells_compared > 10_000, "{:?}", check.all);
    assert!(check.all.max_gouge <= CELL, "{:?}", check.all);
    assert!(
        check.reachable_fraction > 0.5,
        "{}",
        check.reachable_fraction
    );
    assert!(
        check.reachable.excess_p95 <= scallop + ts.tolerance,
        "excess p95 {} > scallop {scallop} + tolerance {}",
        check.reachable.excess_p95,
        ts.tolerance
    );
}

/// A mill that answers the first line of a program, then waits for the test to open the
/// gate before it answers the rest: a job in flight for as long as the test needs. An abort
/// ends the stream as the serial link does.
struct GatedMill {
    status: watch::Sender<MillStatus>,
    gate: Arc<Semaphore>,
    current: Mutex<Option<mpsc::Sender<StreamEvent>>>,
}

impl MillLink for GatedMill {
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
        let gate = self.gate.clone();
        *self.current.lock().unwrap() = Some(events.clone());
        tokio::spawn(async move {
            let first = program.lines[0].0;
            let _ = events
                .send(StreamEvent::Progress {
                    acked: first,
                    executed: 0,
                })
                .await;
            let Ok(_permit) = gate.acquire().await else {
                return;
            };
            for (n, _) in &program.lines {
                let _ = events
                    .send(StreamEvent::Progress {
                        acked: *n,
                        executed: *n,
                    })
                    .await;
            }
            let _ = events.send(StreamEvent::Done).await;
        });
        Ok(())
    }
}

fn gated_daemon(root: &Path) -> (ServedDaemon, Arc<Semaphore>) {
    let s = settings(root, Path::new("/dev/null"), "");
    let gate = Arc::new(Semaphore::new(0));
    let (status, _) = watch::channel(MillStatus {
        connected: true,
        state: Some(isomill_protocol::MachineState::Idle),
        mpos: Some([0.0; 3]),
        feed_override: Some(100),
        last_problem: None,
    });
    let link = Arc::new(GatedMill {
        status,
        gate: gate.clone(),
        current: Mutex::new(None),
    });
    (ServedDaemon::start(s, move || link), gate)
}

/// Submits a 40-line G-code job and waits until it streams (held at the gate).
fn job_in_flight(d: &ServedDaemon, root: &Path) -> u64 {
    let nc = root.join("in/job.nc");
    let text: String = (1..=40).map(|i| format!("G1 X-{i} F300\n")).collect();
    std::fs::write(&nc, text).unwrap();
    let mut sub = d.client();
    sub.request(&Request::Subscribe).unwrap();
    let id = crate::common::submit_gcode(&mut d.client(), nc);
    loop {
        if let Some(Event::Job { job }) = sub.next_event().unwrap() {
            if job.id == id && job.stage == Stage::Streaming && job.acked_line > 0 {
                return id;
            }
            assert!(!job.stage.is_terminal(), "{job:?}");
        }
    }
}

/// Runs `isomill watch` on `d`; returns its stdout lines once the first one is out (the
/// watcher has subscribed and seen the job), after opening `gate`, and its exit status.
fn watch(d: &ServedDaemon, gate: &Semaphore, json: bool) -> (Vec<String>, bool) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_isomill"));
    cmd.arg("watch").arg("--socket").arg(&d.socket);
    if json {
        cmd.arg("--json");
    }
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut lines = vec![out.next().expect("watch printed nothing").unwrap()];
    gate.add_permits(1);
    lines.extend(out.map(Result::unwrap));
    let ok = child.wait().unwrap().success();
    (lines, ok)
}

/// A render job that failed mid-cut resumes as a G-code job of the daemon, and keeps the
/// render job's stock check: with the stock in its report moved out from under the program,
/// the resume is refused before any motion; as planned, it finishes the cut.
#[test]
fn a_resumed_render_job_is_checked_against_its_stock() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (_s, sim, d) = sphere_job_rig(root, "error@300=20");
    let (mut c, mut sub) = (d.client(), d.client());
    let (id, _, end) = submit_sphere_job(&mut c, &mut sub, root);
    assert_eq!(end.stage, Stage::Failed, "{:?}", end.reason);
    let report_path = root.join(format!("data/jobs/{id:06}/report.json"));
    let planned = std::fs::read_to_string(&report_path).unwrap();

    // The stock moved 50 mm aside: every cutting move now leaves it.
    let mut v: serde_json::Value = serde_json::from_str(&planned).unwrap();
    for k in ["min", "max"] {
        let x = v["plan"]["stock"][k][0].as_f64().unwrap();
        v["plan"]["stock"][k][0] = serde_json::json!(x - 50.0);
    }
    std::fs::write(&report_path, v.to_string()).unwrap();
    let resume = |c: &mut Client, sub: &mut Client| {
        wait_idle(c);
        let r = c
            .request(&Request::ResumeJob {
                id,
                from_line: None,
                position_confirmed: false,
            })
            .unwrap();
        let rid = r["job"]["id"].as_u64().expect("resumed");
        c.request(&Request::ResumeQueue).unwrap();
        follow(sub, rid).1
    };
    let refused = resume(&mut c, &mut sub);
    assert_eq!(refused.stage, Stage::Failed);
    let reason = refused.reason.unwrap().to_string();
    assert!(reason.contains("stock"), "{reason}");
    assert_eq!(
        refused.acked_line, refused.from_line,
        "nothing was streamed"
    );

    std::fs::write(&report_path, planned).unwrap();
    let again = resume(&mut c, &mut sub);
    assert_eq!(again.stage, Stage::Done, "{:?}", again.reason);
    assert_eq!(Some(again.executed_line), again.total_lines);
    let stats = sim.stats().unwrap();
    assert_eq!(stats.crashes, 0, "{:?}", stats.first_crash);
    d.stop();
    sim.stop().unwrap();
}

#[test]
fn watch_follows_a_job_in_flight_and_exits_when_it_ends() {
    let dir = tempfile::tempdir().unwrap();
    let (d, gate) = gated_daemon(dir.path());
    let id = job_in_flight(&d, dir.path());
    let (lines, ok) = watch(&d, &gate, false);
    assert!(ok, "{lines:?}");
    assert!(
        lines[0].contains(&format!("job {id:>4}")) && lines[0].contains("streaming"),
        "{lines:?}"
    );
    let last = lines.last().unwrap();
    assert!(last.contains("done") && last.contains("40/40"), "{lines:?}");
    // Progress in between, a line per tenth at most: not one per event.
    assert!((3..=13).contains(&lines.len()), "{lines:?}");
    d.stop();
}

#[test]
fn watch_json_prints_one_event_per_line() {
    let dir = tempfile::tempdir().unwrap();
    let (d, gate) = gated_daemon(dir.path());
    let id = job_in_flight(&d, dir.path());
    let (lines, ok) = watch(&d, &gate, true);
    assert!(ok, "{lines:?}");
    let events: Vec<Event> = lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    let Some(Event::Job { job }) = events.last() else {
        panic!("{lines:?}")
    };
    assert_eq!(
        (job.id, job.stage, job.executed_line),
        (id, Stage::Done, 40)
    );
    let progress = events
        .iter()
        .filter(|e| matches!(e, Event::Job { job } if job.stage == Stage::Streaming))
        .count();
    assert!(progress >= 2, "{lines:?}");
    d.stop();
}

#[test]
fn watch_fails_with_the_jobs_reason() {
    let dir = tempfile::tempdir().unwrap();
    let (d, _gate) = gated_daemon(dir.path());
    let _id = job_in_flight(&d, dir.path());
    let mut child = Command::new(env!("CARGO_BIN_EXE_isomill"))
        .arg("watch")
        .arg("--socket")
        .arg(&d.socket)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap()).lines();
    out.next().expect("watch printed nothing").unwrap();
    d.client().request(&Request::Abort).unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("aborted"), "{err}");
    d.stop();
}

#[test]
fn a_second_daemon_on_the_same_data_dir_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let s = settings(root, Path::new("/dev/null"), "");
    let first = Background::start(s.clone(), || Arc::new(NoMill::new("test"))).unwrap();
    let mut other = s.clone();
    other.api.socket = root.join("other.sock");
    let e = Background::start(other.clone(), || Arc::new(NoMill::new("test")))
        .err()
        .expect("a second daemon started on the same data directory")
        .to_string();
    let data = root.join("data");
    assert!(e.contains(&data.display().to_string()), "{e}");
    assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
    assert!(
        !other.api.socket.exists(),
        "the refused daemon bound its socket"
    );
    // The first one still serves, and once it is gone the directory is free again.
    let mut c = Client::unix(&first.socket).unwrap();
    c.request(&Request::Status).unwrap();
    first.stop().unwrap();
    Background::start(other, || Arc::new(NoMill::new("test")))
        .unwrap()
        .stop()
        .unwrap();
}

fn demo_sim(dir: &Path, faults: &str) -> isomill_sim::SimHandle {
    let mut cfg = SimConfig::new(dir.join("mill"));
    cfg.time_scale = 0.0;
    cfg.machine.stock = Some("-30,-30,-15:0,0,-5".parse::<StockBox>().unwrap());
    cfg.machine.cell = 0.25;
    cfg.machine.tool = "ball:3".parse().unwrap();
    cfg.machine.faults = faults.parse().unwrap();
    let _g = super::common::pty_lock();
    Sim::spawn(cfg).unwrap().0
}

/// A 60-line cut in machine space, as the demo plans it.
fn demo_program(dir: &Path) -> PathBuf {
    let mut s = String::from("G21 G90 G94\nG0 Z0\nG0 X-25 Y-25\nS10000 M3\nG1 Z-6 F600\n");
    for i in 0..55 {
        let (x, y) = (-25.0 + 0.4 * i as f64, -25.0 + 0.2 * i as f64);
        s.push_str(&format!("G1 X{x:.3} Y{y:.3} Z-6.5 F1500\n"));
    }
    let nc = dir.join("job.nc");
    std::fs::write(&nc, s).unwrap();
    nc
}

const DEMO_MACHINE: config::MachineSettings = config::MachineSettings {
    travel_mm: [200.0, 200.0, 200.0],
    safe_z_mm: 5.0,
    require_soft_limits: false,
};

/// `p` (under the working directory) as a relative path, as `isomill demo --out out` gives.
fn relative_to_cwd(p: &Path) -> PathBuf {
    let cwd = std::fs::canonicalize(std::env::current_dir().unwrap()).unwrap();
    let p = std::fs::canonicalize(p.parent().unwrap())
        .unwrap()
        .join(p.file_name().unwrap());
    p.strip_prefix(&cwd)
        .expect("a directory under the working directory")
        .to_path_buf()
}

#[test]
fn the_demos_daemon_job_streams_the_whole_program() {
    // Under the working directory (the target dir's scratch space), so that the paths below
    // can be relative without `..`.
    let scratch = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let cwd = std::fs::canonicalize(".").unwrap();
    let base = match std::fs::canonicalize(scratch) {
        Ok(s) if s.starts_with(&cwd) => s,
        _ => cwd,
    };
    let dir = tempfile::tempdir_in(base).unwrap();
    let sim = demo_sim(dir.path(), "");
    let fresh = sim.stock().unwrap();
    let nc = demo_program(dir.path());
    // Relative paths, as the README's `cargo run --release -- demo` passes them.
    let run = isomill::cli::demo_daemon::run_gcode_job(
        &relative_to_cwd(&nc),
        &relative_to_cwd(sim.link()),
        &DEMO_MACHINE,
        &relative_to_cwd(&dir.path().join("d")),
    )
    .unwrap();
    use Stage::*;
    assert_eq!(run.stages, [Queued, Checking, Streaming, Done]);
    assert_eq!(run.job.executed_line, 60);
    assert!(run.data_dir.join("jobs/000001/journal.jsonl").exists());
    assert_ne!(
        sim.stock().unwrap().heights,
        fresh.heights,
        "nothing was cut"
    );
    sim.stop().unwrap();
}

#[test]
fn the_demo_fails_with_the_daemons_reason() {
    let dir = tempfile::tempdir().unwrap();
    let sim = demo_sim(dir.path(), "error@40=20");
    let nc = demo_program(dir.path());
    let e = isomill::cli::demo_daemon::run_gcode_job(
        &nc,
        sim.link(),
        &DEMO_MACHINE,
        &dir.path().join("d"),
    )
    .err()
    .expect("a job the mill refused succeeded");
    let msg = format!("{e:#}");
    assert!(
        msg.contains("job 1 failed at line") && msg.contains("error:20"),
        "{msg}"
    );
    sim.stop().unwrap();
    // Outside the travel: refused by the daemon's check before any motion.
    let sim = demo_sim(dir.path(), "");
    let bad = dir.path().join("bad.nc");
    std::fs::write(&bad, "G21 G90\nG0 Z0\nG0 X5 Y-5\n").unwrap();
    let e = isomill::cli::demo_daemon::run_gcode_job(
        &bad,
        sim.link(),
        &DEMO_MACHINE,
        &dir.path().join("d"),
    )
    .err()
    .expect("a program outside the travel was streamed");
    let msg = format!("{e:#}");
    assert!(
        msg.contains("line 3") && msg.contains("machine travel"),
        "{msg}"
    );
    assert_eq!(sim.with_machine(|m| m.position()), [0.0; 3]);
    sim.stop().unwrap();
}
