//! The daemon and a mill link that is not up yet, or comes up in alarm: a job waits for the
//! link (bounded), and an alarm met at connect is reported with GRBL's explanation.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use isomill::daemon::api::Request;
use isomill::daemon::client::Client;
use isomill::daemon::config;
use isomill::daemon::job::Stage;
use isomill::daemon::journal::JobRecord;
use isomill::daemon::link::MillLink;
use isomill::daemon::serial::SerialLink;
use isomill_sim::stock::StockBox;
use isomill_sim::{Sim, SimConfig, SimHandle};

use super::common::{follow, submit_gcode, ServedDaemon};

fn sim_config(root: &Path, time_scale: f64) -> SimConfig {
    let mut cfg = SimConfig::new(root.join("mill"));
    cfg.time_scale = time_scale;
    cfg.machine.stock = Some("-30,-30,-15:0,0,-5".parse::<StockBox>().unwrap());
    cfg.machine.cell = 0.5;
    cfg.machine.tool = "ball:3".parse().unwrap();
    cfg
}

fn spawn_sim(cfg: SimConfig) -> SimHandle {
    let _g = super::common::pty_lock();
    Sim::spawn(cfg).unwrap().0
}

fn config_text(root: &Path, timing: &str) -> String {
    format!(
        "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 200]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
         [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n\
         [timing]\nstatus_poll_ms = 20\nreconnect_min_ms = 50\nreconnect_max_ms = 200\n{timing}\n",
        root.join("mill").display()
    )
}

fn start(root: &Path, timing: &str) -> ServedDaemon {
    std::fs::create_dir_all(root.join("in")).unwrap();
    let s = config::parse(&config_text(root, timing), Path::new("isomill.toml"), root).unwrap();
    let (serial, machine, timing) = (s.serial.clone(), s.machine.clone(), s.timing.clone());
    ServedDaemon::start(s, move || -> Arc<dyn MillLink> {
        Arc::new(SerialLink::spawn(serial, machine, timing))
    })
}

const PROGRAM: &str = "G21 G90 G94\nG0 Z-2\nG1 X-10 Y-10 F3000\nG1 X-20\nG0 Z-2\n";

/// Polls the status until `pred` holds for it (`what` names it in the panic).
fn wait_status(c: &mut Client, what: &str, pred: impl Fn(&serde_json::Value) -> bool) {
    let mut last = serde_json::Value::Null;
    for _ in 0..1000 {
        let st = c.request(&Request::Status).unwrap();
        if pred(&st["status"]) {
            return;
        }
        last = st;
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("{what}: {last}");
}

/// Submits [`PROGRAM`] as `in/job.nc`: a client, a subscribed client, and the job's id.
fn submit_program(d: &ServedDaemon, root: &Path) -> (Client, Client, u64) {
    let mut c = d.client();
    let mut sub = d.client();
    sub.request(&Request::Subscribe).unwrap();
    let nc = root.join("in/job.nc");
    std::fs::write(&nc, PROGRAM).unwrap();
    let id = submit_gcode(&mut c, nc);
    (c, sub, id)
}

#[test]
fn a_job_waits_for_a_link_still_connecting() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // No mill yet: the link keeps trying to connect.
    let d = start(root, "");
    let (mut c, mut sub, id) = submit_program(&d, root);
    wait_status(&mut c, "the job was checked", |st| {
        st["active"]["stage"] == "checking" && st["mill"]["connected"] == false
    });
    // It waits, still checked and unstreamed, while the mill is away.
    std::thread::sleep(Duration::from_millis(400));
    let st = c.request(&Request::Status).unwrap();
    assert_eq!(st["status"]["active"]["id"], id, "{st}");
    assert!(st["status"]["queue_stopped"].is_null(), "{st}");

    let sim = spawn_sim(sim_config(root, 0.0));
    let (stages, end) = follow(&mut sub, id);
    assert_eq!(end.stage, Stage::Done, "{:?} {stages:?}", end.reason);
    assert_eq!(Some(end.executed_line), end.total_lines);
    d.stop();
    sim.stop().unwrap();
}

#[test]
fn a_link_that_never_comes_fails_the_job_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let d = start(root, "link_wait_ms = 300");
    let (mut c, mut sub, id) = submit_program(&d, root);
    let (stages, end) = follow(&mut sub, id);
    assert_eq!(end.stage, Stage::Failed, "{stages:?}");
    assert!(!stages.contains(&Stage::Streaming), "{stages:?}");
    let reason = end.reason.unwrap().to_string();
    assert!(reason.contains("did not come up within 300 ms"), "{reason}");
    assert!(reason.contains("mill"), "{reason}");
    let st = c.request(&Request::Status).unwrap();
    assert!(st["status"]["queue_stopped"].is_string(), "{st}");
    d.stop();
}

#[test]
fn a_restart_mid_move_reports_the_alarm_it_finds() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // Real time and slow moves: the mill's buffer holds half a minute of motion, so a slow
    // restart on a busy machine still finds it moving.
    let _sim = spawn_sim(sim_config(root, 1.0));
    std::fs::create_dir_all(root.join("in")).unwrap();
    let config = root.join("isomill.toml");
    std::fs::write(&config, config_text(root, "")).unwrap();
    let mut text = String::from("G21 G90 G94\nG0 Z-2\n");
    for i in 0..40 {
        text.push_str(&format!("G1 X-{} F100\n", 4 + i * 4));
    }
    let nc = root.join("in/job.nc");
    std::fs::write(&nc, text).unwrap();
    let socket = root.join("api.sock");
    let child = super::common::serve_child(&config, Some(&root.join("first.log")));
    let mut c = super::common::connect_when_up(&socket, Duration::from_secs(10));
    wait_status(&mut c, "the mill came up", |st| {
        st["mill"]["state"] == "Idle"
    });
    let id = submit_gcode(&mut c, nc);
    wait_status(&mut c, "the job got going", |st| {
        st["active"]["stage"] == "streaming" && st["mill"]["state"] == "Run"
    });
    drop(c);
    drop(child);
    let log = root.join("second.log");
    let _child = super::common::serve_child(&config, Some(&log));
    let mut c = super::common::connect_when_up(&socket, Duration::from_secs(10));
    wait_status(&mut c, "the mill connected", |st| {
        st["mill"]["connected"] == true && st["mill"]["state"] != "Disconnected"
    });
    let st = c.request(&Request::Status).unwrap();
    let mill = &st["status"]["mill"];
    assert_eq!(mill["state"], "Alarm", "{st}");
    // The ALARM:3 line itself when it came through, GRBL's unlock request otherwise.
    let problem = mill["last_problem"].as_str().unwrap_or_default();
    assert!(
        problem.contains("at connect")
            && problem.contains("ALARM:3")
            && problem.contains("Reset while moving"),
        "{st}"
    );
    let jobs: Vec<JobRecord> =
        serde_json::from_value(c.request(&Request::Jobs).unwrap()["jobs"].clone()).unwrap();
    assert_eq!(jobs[0].id, id);
    assert_eq!(jobs[0].stage, Stage::Interrupted);
    let logged = std::fs::read_to_string(&log).unwrap();
    assert!(
        logged.contains("alarm at connect") && logged.contains("ALARM:3"),
        "{logged}"
    );
}
