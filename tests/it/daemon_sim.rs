//! The daemon against the software mill on a pseudo-terminal (fast time): whole jobs, mill
//! errors and alarms, a lost link, a stalled mill, line noise (resumed cuts: daemon_resume).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use isomill::daemon::api::Request;
use isomill::daemon::client::Client;
use isomill::daemon::config;
use isomill::daemon::job::Stage;
use isomill::daemon::journal::JobRecord;
use isomill::daemon::link::MillLink;
use isomill::daemon::serial::SerialLink;
use isomill_sim::stock::{HeightField, StockBox};
use isomill_sim::{Sim, SimConfig, SimHandle};

use super::common::ServedDaemon;

pub(super) const CELL: f64 = 0.25;

/// Lines the daemon sends before each job to read the mill's setup: `$I`, `$$`, `$#`, `$G`.
const JOB_SETUP_LINES: u64 = 4;

fn spawn_sim(dir: &Path, faults: &str) -> SimHandle {
    spawn_sim_at(dir, faults, 0.0)
}

fn spawn_sim_at(dir: &Path, faults: &str, time_scale: f64) -> SimHandle {
    let mut cfg = sim_config(dir, faults);
    cfg.time_scale = time_scale;
    spawn_sim_with(cfg)
}

pub(super) fn spawn_sim_with(cfg: SimConfig) -> SimHandle {
    let _g = super::common::pty_lock();
    Sim::spawn(cfg).unwrap().0
}

/// The sim of these tests: fast time, a stock, a 3 mm ball, the faults given.
pub(super) fn sim_config(dir: &Path, faults: &str) -> SimConfig {
    let mut cfg = SimConfig::new(dir.join("mill"));
    cfg.time_scale = 0.0;
    cfg.machine.stock = Some("-30,-30,-15:0,0,-5".parse::<StockBox>().unwrap());
    cfg.machine.cell = CELL;
    cfg.machine.tool = "ball:3".parse().unwrap();
    cfg.machine.faults = faults.parse().unwrap();
    cfg
}

/// A raster of short segments over a wavy surface: about 500 lines.
pub(super) fn program() -> String {
    let mut s = String::from("G21 G90 G94\nG0 Z-2\nG0 X-25 Y-25\nS10000 M3\nG4 P0.5\n");
    s.push_str("G1 Z-6 F600\nF1500\n");
    for row in 0..21 {
        let y = -25.0 + row as f64;
        let cols: Vec<i32> = if row % 2 == 0 {
            (0..=20).collect()
        } else {
            (0..=20).rev().collect()
        };
        for c in cols {
            let x = -25.0 + c as f64;
            let z = -7.0 + 0.8 * (x * 0.3).sin() * (y * 0.2).cos();
            s.push_str(&format!("G1 X{x:.3} Y{y:.3} Z{z:.3}\n"));
        }
    }
    s.push_str("G0 Z-2\nM5\n");
    s
}

/// A daemon on its own runtime thread, stopped on drop.
pub(super) struct Running {
    daemon: ServedDaemon,
    root: PathBuf,
}

pub(super) fn start(root: &Path, timing: &str) -> Running {
    std::fs::create_dir_all(root.join("in")).unwrap();
    let text = format!(
        "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 200]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
         [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n\
         [timing]\nstatus_poll_ms = 20\nreconnect_min_ms = 50\nreconnect_max_ms = 200\n{timing}\n",
        root.join("mill").display()
    );
    let s = config::parse(&text, Path::new("isomill.toml"), root).unwrap();
    let (serial, machine, timing) = (s.serial.clone(), s.machine.clone(), s.timing.clone());
    let link =
        move || -> Arc<dyn MillLink> { Arc::new(SerialLink::spawn(serial, machine, timing)) };
    Running {
        daemon: ServedDaemon::start(s, link),
        root: root.to_path_buf(),
    }
}

impl Running {
    pub(super) fn client(&self) -> Client {
        self.daemon.client()
    }

    pub(super) fn wait_idle(&self) {
        crate::common::wait_idle(&mut self.client());
    }

    /// Submits `text` as a G-code job and follows it to its end.
    pub(super) fn run(&self, text: &str) -> JobRecord {
        let nc = self.root.join("in/job.nc");
        std::fs::write(&nc, text).unwrap();
        self.wait_idle();
        let mut sub = self.client();
        sub.request(&Request::Subscribe).unwrap();
        let id = crate::common::submit_gcode(&mut self.client(), nc);
        follow(&mut sub, id)
    }
}

pub(super) fn follow(sub: &mut Client, id: u64) -> JobRecord {
    crate::common::follow(sub, id).1
}

pub(super) fn max_diff(a: &HeightField, b: &HeightField) -> f64 {
    assert_eq!((a.nx, a.ny), (b.nx, b.ny));
    a.heights
        .iter()
        .zip(&b.heights)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).abs())
        .fold(0.0, f64::max)
}

/// The cut of an uninterrupted, fault-free run.
pub(super) fn reference_cut() -> HeightField {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path(), "");
    let d = start(dir.path(), "");
    let end = d.run(&program());
    assert_eq!(end.stage, Stage::Done, "{:?}", end.reason);
    drop(d);
    sim.stock().unwrap()
}

#[test]
fn full_job_completes_and_cuts() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path(), "");
    let fresh = sim.stock().unwrap();
    let d = start(dir.path(), "");
    d.wait_idle();
    let setup = sim.lines_received();
    let text = program();
    let end = d.run(&text);
    assert_eq!(end.stage, Stage::Done, "{:?}", end.reason);
    let lines = text.lines().count() as u64;
    assert_eq!(end.executed_line, lines);
    assert_eq!(sim.lines_received() - setup, JOB_SETUP_LINES + lines);
    let cut = sim.stock().unwrap();
    assert!(max_diff(&cut, &fresh) > 1.0, "the job cut the stock");
}

#[test]
fn mill_error_fails_at_its_line_and_sends_nothing_after() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path(), "error@120=20");
    let d = start(dir.path(), "");
    d.wait_idle();
    // The sim counts every line it reads, the link's setup queries too.
    let setup = sim.lines_received() + JOB_SETUP_LINES;
    let k = 120 - setup;
    let end = d.run(&program());
    assert_eq!(end.stage, Stage::Failed);
    assert_eq!(end.error_line, Some(k), "{:?}", end.reason);
    assert!(end
        .reason
        .as_ref()
        .unwrap()
        .to_string()
        .contains("error:20"));
    // After the refused line, at most what was already in flight in the 128-byte RX buffer
    // (program lines are at least 20 bytes) reached the mill.
    let got = sim.lines_received() - setup;
    assert!(
        (k..=k + 128 / 20).contains(&got),
        "{got} lines reached the mill"
    );
    assert!(end.acked_line <= k + 128 / 20, "acked {}", end.acked_line);
}

#[test]
fn alarm_fails_the_job_and_stops_the_queue() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = spawn_sim(dir.path(), "alarm@200=1");
    let d = start(dir.path(), "");
    let end = d.run(&program());
    assert_eq!(end.stage, Stage::Failed);
    assert!(
        end.reason.as_ref().unwrap().to_string().contains("ALARM:1"),
        "{:?}",
        end.reason
    );
    let st = d.client().request(&Request::Status).unwrap();
    assert!(st["status"]["queue_stopped"].is_string(), "{st}");
    let problem = st["status"]["mill"]["last_problem"].as_str().unwrap_or("");
    assert!(problem.contains("ALARM:1"), "{st}");
}

/// A mill that keeps answering `?` but never answers one line (so character counting waits
/// for ever) makes no progress: status reports alone must not keep the job alive. The line
/// is the program's last, so the mill is nowhere off the path (an earlier lost answer puts
/// the mill one line ahead of the count, which the stream watch reports instead).
#[test]
fn a_mill_that_reports_but_never_answers_trips_the_watchdog() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path(), "");
    let d = start(dir.path(), "watchdog_ms = 1000");
    d.wait_idle();
    let last = sim.lines_received() + JOB_SETUP_LINES + program().lines().count() as u64;
    sim.with_machine(|m| m.faults_mut().spec.withhold_ok.push(last));
    let end = d.run(&program());
    assert_eq!(end.stage, Stage::Failed);
    let reason = end.reason.unwrap().to_string();
    assert!(
        reason.contains("watchdog: no progress") && reason.contains("Idle"),
        "{reason}"
    );
}

#[test]
fn stalled_mill_trips_the_watchdog() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = spawn_sim(dir.path(), "stall@150");
    // The watchdog (1 s) before the link's own dead-link check (200 polls of 20 ms).
    let d = start(dir.path(), "watchdog_ms = 1000\ndead_after_polls = 200");
    let end = d.run(&program());
    assert_eq!(end.stage, Stage::Failed);
    assert!(
        end.reason
            .as_ref()
            .unwrap()
            .to_string()
            .contains("watchdog"),
        "{:?}",
        end.reason
    );
}

/// How much deeper than the fault-free run any cut may be (fault-free heights less cut
/// heights, mm; 0 when nowhere deeper).
fn deeper(cut: &HeightField, reference: &HeightField) -> f64 {
    assert_eq!((cut.nx, cut.ny), (reference.nx, reference.ny));
    reference
        .heights
        .iter()
        .zip(&cut.heights)
        .map(|(r, c)| f64::from(*r) - f64::from(*c))
        .fold(0.0, f64::max)
}

/// Line noise on the wire: whatever the outcome, the cut is checked. A completed job must cut
/// like a fault-free one; a stopped one may be deeper only by the detection bound
/// (`daemon::watch`, [`super::common::detection_bound`]): a damaged line is seen at the first
/// status report taken while the tool is off the program's path by more than the tolerance,
/// so before the hold it moves at most one report interval and then stops.
#[test]
fn line_noise_never_cuts_wrong() {
    const TIME_SCALE: f64 = 2.0;
    let reference = reference_cut();
    let bound = super::common::detection_bound(TIME_SCALE);
    eprintln!("line noise: detection bound {bound:.2} mm");
    for faults in [
        "corrupt-rx=0.001,drop-rx=0.001,corrupt-tx=0.001,seed=1",
        "corrupt-rx=0.001,drop-rx=0.001,corrupt-tx=0.001,seed=2",
        "drop-rx=0.0002,seed=3",
    ] {
        let dir = tempfile::tempdir().unwrap();
        let sim = spawn_sim_at(dir.path(), faults, TIME_SCALE);
        let d = start(dir.path(), "watchdog_ms = 3000");
        let end = d.run(&program());
        let cut = sim.stock().unwrap();
        let deeper = deeper(&cut, &reference);
        eprintln!(
            "line noise, {faults}: {} {:?}; {deeper:.3} mm deeper than the fault-free cut",
            end.stage, end.reason
        );
        match end.stage {
            Stage::Done => {
                let diff = max_diff(&cut, &reference);
                assert!(diff <= CELL, "{faults}: completed but off by {diff} mm");
            }
            Stage::Failed | Stage::Interrupted => {
                // Stopped: the mill refused a damaged line, the watch saw a report that does
                // not fit the program, or the link gave up.
                assert!(end.reason.is_some(), "{faults}");
                assert!(
                    deeper <= bound,
                    "{faults}: cut {deeper} mm deeper than the fault-free run, beyond the \
                     detection bound {bound} mm"
                );
            }
            other => panic!("{faults}: {other}"),
        }
    }
}

#[test]
fn a_program_leaving_the_travel_is_refused_before_any_motion() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path(), "");
    let d = start(dir.path(), "");
    d.wait_idle();
    let setup = sim.lines_received();
    let mut text = program();
    text.push_str("G0 X-250\n");
    let end = d.run(&text);
    assert_eq!(end.stage, Stage::Failed);
    let reason = end.reason.unwrap().to_string();
    let line = text.lines().count();
    assert!(
        reason.contains(&format!("line {line}"))
            && reason.contains("X -250")
            && reason.contains("travel"),
        "{reason}"
    );
    assert_eq!(
        sim.lines_received(),
        setup + JOB_SETUP_LINES,
        "nothing but the setup queries reached the mill"
    );
}

#[test]
fn sigkill_mid_job_leaves_it_interrupted_with_its_progress() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // Real time, so the job is still running when the daemon dies.
    let mut cfg = SimConfig::new(root.join("mill"));
    cfg.machine.stock = Some("-30,-30,-15:0,0,-5".parse::<StockBox>().unwrap());
    cfg.machine.cell = CELL;
    cfg.machine.tool = "ball:3".parse().unwrap();
    let _sim = {
        let _g = super::common::pty_lock();
        Sim::spawn(cfg).unwrap().0
    };
    std::fs::create_dir_all(root.join("in")).unwrap();
    let config = root.join("isomill.toml");
    std::fs::write(
        &config,
        format!(
            "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 200]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
             [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n\
             [timing]\nstatus_poll_ms = 20\n",
            root.join("mill").display()
        ),
    )
    .unwrap();
    let nc = root.join("in/job.nc");
    std::fs::write(&nc, program()).unwrap();
    let socket = root.join("api.sock");
    let child = super::common::serve_child(&config, None);
    let mut c = super::common::connect_when_up(&socket, Duration::from_secs(10));
    let mut idle = false;
    for _ in 0..500 {
        let st = c.request(&Request::Status).unwrap();
        if st["status"]["mill"]["state"] == "Idle" {
            idle = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(idle, "the mill came up");
    let r = c
        .request(&Request::Submit {
            job_toml: None,
            gcode: Some(nc),
            base_dir: None,
            name: None,
        })
        .unwrap();
    let id = r["job"]["id"].as_u64().unwrap();
    // Wait until some lines are executed, then kill it.
    let mut seen: Option<JobRecord> = None;
    let mut last = serde_json::Value::Null;
    for _ in 0..1000 {
        let st = c.request(&Request::Status).unwrap();
        last = st.clone();
        if let Ok(job) = serde_json::from_value::<JobRecord>(st["status"]["active"].clone()) {
            if job.stage == Stage::Streaming && job.executed_line > 20 {
                seen = Some(job);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let seen = seen.unwrap_or_else(|| panic!("the job got going: {last}"));
    drop(c);
    drop(child);
    let _child = super::common::serve_child(&config, None);
    let mut c = super::common::connect_when_up(&socket, Duration::from_secs(10));
    let jobs: Vec<JobRecord> =
        serde_json::from_value(c.request(&Request::Jobs).unwrap()["jobs"].clone()).unwrap();
    let job = jobs.iter().find(|j| j.id == id).unwrap();
    assert_eq!(job.stage, Stage::Interrupted, "{job:?}");
    assert!(
        job.executed_line >= seen.executed_line,
        "{job:?} vs {seen:?}"
    );
    assert!(job.acked_line >= seen.acked_line);
    let st = c.request(&Request::Status).unwrap();
    assert!(st["status"]["queue_stopped"].is_string(), "{st}");
    assert!(
        st["status"]["active"].is_null(),
        "nothing restarted by itself: {st}"
    );
}
