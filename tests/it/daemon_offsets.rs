//! Where the tool may go, as the daemon checks it before a job streams: the mill's work
//! offsets (G54 set with G10, a G92), its build options (`$I`), its soft limits, a program
//! whose extent exceeds the travel; on the software mill (fast time) and on a scripted GRBL.

use std::io::{Read, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use isomill::daemon::api::Request;
use isomill::daemon::config;
use isomill::daemon::job::Stage;
use isomill::daemon::journal::JobRecord;
use isomill::daemon::link::MillLink;
use isomill::daemon::serial::SerialLink;
use isomill_sim::stock::StockBox;
use isomill_sim::{Sim, SimConfig, SimHandle};
use serialport::{SerialPort, TTYPort};

use super::common::ServedDaemon;

/// The setup queries the daemon sends before every job: `$I`, `$$`, `$#`, `$G`.
const SETUP_LINES: u64 = 4;

fn spawn_sim(dir: &Path) -> SimHandle {
    let mut cfg = SimConfig::new(dir.join("mill"));
    cfg.time_scale = 0.0;
    cfg.machine.stock = Some("-130,-80,-15:0,0,-5".parse::<StockBox>().unwrap());
    cfg.machine.cell = 0.5;
    cfg.machine.tool = "ball:3".parse().unwrap();
    let _g = super::common::pty_lock();
    Sim::spawn(cfg).unwrap().0
}

/// Sends a line to the mill the way a pendant or another sender would, lets the mill finish
/// it (an EEPROM write keeps its interrupts off for a while) and takes its answer.
fn mill_line(sim: &SimHandle, line: &str) {
    let answer = sim.with_machine(|m| {
        let now = m.now();
        m.handle_bytes(format!("{line}\n").as_bytes(), now);
        m.advance(now + 0.1);
        m.poll_output()
    });
    assert!(
        String::from_utf8_lossy(&answer).contains("ok"),
        "{answer:?}"
    );
}

fn daemon(root: &Path, port: &Path, machine: &str) -> ServedDaemon {
    std::fs::create_dir_all(root.join("in")).unwrap();
    let text = format!(
        "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 200]\nsafe_z_mm = 5\n\
         {machine}\n[storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\n\
         socket = \"api.sock\"\n[timing]\nstatus_poll_ms = 20\nreconnect_min_ms = 50\n\
         reconnect_max_ms = 200\n",
        port.display()
    );
    let s = config::parse(&text, Path::new("isomill.toml"), root).unwrap();
    let (serial, machine, timing) = (s.serial.clone(), s.machine.clone(), s.timing.clone());
    let link =
        move || -> Arc<dyn MillLink> { Arc::new(SerialLink::spawn(serial, machine, timing)) };
    ServedDaemon::start(s, link)
}

const NO_SOFT_LIMITS: &str = "require_soft_limits = false";

fn wait_idle(d: &ServedDaemon) {
    crate::common::wait_idle(&mut d.client());
}

/// Submits `text` and follows the job to its end.
fn run(d: &ServedDaemon, root: &Path, text: &str) -> JobRecord {
    let nc = root.join("in/job.nc");
    std::fs::write(&nc, text).unwrap();
    wait_idle(d);
    let mut sub = d.client();
    sub.request(&Request::Subscribe).unwrap();
    let id = crate::common::submit_gcode(&mut d.client(), nc);
    crate::common::follow(&mut sub, id).1
}

/// Inside −200…0 in work coordinates: X −25 … −5, Y −25 … −5, Z down to −8.
fn program() -> String {
    let mut s = String::from("G21 G90 G94\nG0 Z-2\nG0 X-25 Y-25\nS10000 M3\nG1 Z-8 F600\n");
    for row in 0..5 {
        let y = -25.0 + 5.0 * f64::from(row);
        s.push_str(&format!("G1 X-5 Y{y:.1} F1500\nG1 X-25\n"));
    }
    s.push_str("G0 Z-2\nM5\n");
    s
}

/// Asserts the job failed at checking, naming what `want` lists, with nothing but the setup
/// queries sent and the tool where it was.
fn refused_before_motion(sim: &SimHandle, before: (u64, [f64; 3]), end: &JobRecord, want: &[&str]) {
    assert_eq!(end.stage, Stage::Failed, "{:?}", end.reason);
    assert_eq!(end.acked_line, 0, "no line was acknowledged");
    let reason = end.reason.clone().unwrap().to_string();
    for w in want {
        assert!(reason.contains(w), "{w:?} not in {reason}");
    }
    assert_eq!(
        sim.lines_received() - before.0,
        SETUP_LINES,
        "only the setup queries reached the mill"
    );
    assert_eq!(sim.state().1, before.1, "the tool did not move");
}

fn snapshot(sim: &SimHandle) -> (u64, [f64; 3]) {
    (sim.lines_received(), sim.state().1)
}

#[test]
fn a_g54_offset_that_takes_the_program_beyond_the_travel_is_refused_before_any_motion() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path());
    // Stored in EEPROM: survives the reset the daemon sends on connecting.
    mill_line(&sim, "G10 L2 P1 X-180");
    let d = daemon(dir.path(), &dir.path().join("mill"), NO_SOFT_LIMITS);
    wait_idle(&d);
    let before = snapshot(&sim);
    let end = run(&d, dir.path(), &program());
    // Line 3 goes to work X −25: machine X −205, 5 mm beyond the 200 mm travel.
    refused_before_motion(
        &sim,
        before,
        &end,
        &["line 3", "X -205.0000", "offset -180.0000", "by 5.0000"],
    );
    let mill = end.mill.expect("the offsets read are journalled");
    assert_eq!(mill.wcs[0], [-180.0, 0.0, 0.0]);
    assert_eq!(mill.wco, [-180.0, 0.0, 0.0]);
}

#[test]
fn a_g92_offset_that_takes_the_program_beyond_the_travel_is_refused_before_any_motion() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path());
    let d = daemon(dir.path(), &dir.path().join("mill"), NO_SOFT_LIMITS);
    wait_idle(&d);
    // A reset clears G92, so it is set once the daemon is connected: here the tool (at
    // machine Z 0) becomes work Z 195, and the program's Z −8 is machine Z −203.
    mill_line(&sim, "G92 Z195");
    std::thread::sleep(Duration::from_millis(200));
    let before = snapshot(&sim);
    let end = run(&d, dir.path(), &program());
    refused_before_motion(&sim, before, &end, &["line 5", "Z -203.0000", "by 3.0000"]);
    assert_eq!(end.mill.unwrap().g92, [0.0, 0.0, -195.0]);
}

#[test]
fn an_offset_inside_the_travel_is_accepted_and_the_cut_lands_where_it_says() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path());
    mill_line(&sim, "G10 L2 P1 X-100 Y-50");
    let d = daemon(dir.path(), &dir.path().join("mill"), NO_SOFT_LIMITS);
    let end = run(&d, dir.path(), &program());
    assert_eq!(end.stage, Stage::Done, "{:?}", end.reason);
    let cut = sim.stock().unwrap();
    let height = |x: f64, y: f64| {
        let (c, r) = cut.cell_of(x, y).unwrap();
        f64::from(cut.at(c, r))
    };
    // Work (−15, −15) is machine (−115, −65): cut to the tip's Z −8; work coordinates taken
    // as machine ones are untouched.
    assert!(
        (height(-115.0, -65.0) + 8.0).abs() < 0.05,
        "{}",
        height(-115.0, -65.0)
    );
    assert_eq!(height(-15.0, -15.0), -5.0);
}

#[test]
fn a_g91_program_wider_than_the_travel_is_refused_from_the_machine_position() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path());
    let d = daemon(dir.path(), &dir.path().join("mill"), NO_SOFT_LIMITS);
    wait_idle(&d);
    let before = snapshot(&sim);
    let end = run(&d, dir.path(), "G21 G91\nG1 X-110 F3000\nG1 X-110\n");
    refused_before_motion(&sim, before, &end, &["line 3", "X -220.0000", "by 20.0000"]);
}

#[test]
fn a_mill_without_soft_limits_gets_no_job_unless_the_config_opts_out() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path());
    let d = daemon(dir.path(), &dir.path().join("mill"), "");
    wait_idle(&d);
    let before = snapshot(&sim);
    let end = run(&d, dir.path(), &program());
    refused_before_motion(
        &sim,
        before,
        &end,
        &["soft limits are off ($20=0)", "require_soft_limits"],
    );
}

#[test]
fn mist_is_refused_on_a_mill_whose_build_has_no_m_option() {
    let dir = tempfile::tempdir().unwrap();
    let sim = spawn_sim(dir.path());
    let d = daemon(dir.path(), &dir.path().join("mill"), NO_SOFT_LIMITS);
    wait_idle(&d);
    let before = snapshot(&sim);
    let mut text = program();
    text = text.replace("S10000 M3\n", "S10000 M3\nM7\n");
    let end = run(&d, dir.path(), &text);
    refused_before_motion(&sim, before, &end, &["line 5", "M7", "`M`", "[OPT:V]"]);
}

/// A GRBL that reports the given build options and soft limits on, answers `ok` to every
/// other line and keeps them. With `stray` set, once a program line has arrived it reports
/// itself running at machine X +25.5, Z +10.5 (outside the travel), until a feed hold.
struct ScriptedGrbl {
    stop: Arc<AtomicBool>,
    lines: Arc<Mutex<Vec<String>>>,
    holds: Arc<Mutex<usize>>,
    thread: Option<std::thread::JoinHandle<()>>,
    _slave: TTYPort,
    path: String,
}

impl Drop for ScriptedGrbl {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn scripted_grbl(options: &'static str) -> ScriptedGrbl {
    scripted_grbl_with(options, false)
}

fn scripted_grbl_with(options: &'static str, stray: bool) -> ScriptedGrbl {
    let (mut master, slave) = {
        let _g = super::common::pty_lock();
        TTYPort::pair().unwrap()
    };
    let path = slave.name().unwrap();
    master.set_timeout(Duration::from_millis(20)).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let lines = Arc::new(Mutex::new(Vec::new()));
    let holds = Arc::new(Mutex::new(0usize));
    let (stop2, lines2, holds2) = (stop.clone(), lines.clone(), holds.clone());
    let thread = std::thread::spawn(move || {
        let mut line = Vec::new();
        let (mut running, mut held) = (false, false);
        let mut buf = [0u8; 256];
        while !stop2.load(Ordering::SeqCst) {
            let got = match master.read(&mut buf) {
                Ok(k) => k,
                Err(_) => continue,
            };
            let mut out = String::new();
            for &b in &buf[..got] {
                match b {
                    0x18 => {
                        line.clear();
                        (running, held) = (false, false);
                        out.push_str("\r\nGrbl 1.1h ['$' for help]\r\n");
                    }
                    b'?' if running => out.push_str(&format!(
                        "<{}|MPos:25.500,0.000,10.500|Bf:14,120|FS:500,0|WCO:0.000,0.000,0.000>\r\n",
                        if held { "Hold:0" } else { "Run" }
                    )),
                    b'?' => out.push_str(
                        "<Idle|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0|WCO:0.000,0.000,0.000>\r\n",
                    ),
                    b'!' => {
                        *holds2.lock().unwrap() += 1;
                        held = true;
                    }
                    b'~' | 0x80..=0xff | b'\r' => {}
                    b'\n' => {
                        let l = String::from_utf8_lossy(&line).into_owned();
                        line.clear();
                        match l.as_str() {
                            "$I" => out.push_str(&format!(
                                "[VER:1.1h.20190830:]\r\n[OPT:{options},15,128]\r\n"
                            )),
                            "$$" => out.push_str(
                                "$20=1\r\n$22=1\r\n$130=200.000\r\n$131=200.000\r\n$132=200.000\r\n",
                            ),
                            "$#" => {
                                for p in ["G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30"] {
                                    out.push_str(&format!("[{p}:0.000,0.000,0.000]\r\n"));
                                }
                                out.push_str("[G92:0.000,0.000,0.000]\r\n[TLO:0.000]\r\n");
                            }
                            "$G" => out.push_str("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]\r\n"),
                            _ => {
                                running = stray;
                                lines2.lock().unwrap().push(l)
                            }
                        }
                        out.push_str("ok\r\n");
                    }
                    b => line.push(b),
                }
            }
            if !out.is_empty() {
                let _ = master.write_all(out.as_bytes());
            }
        }
    });
    ScriptedGrbl {
        stop,
        lines,
        holds,
        thread: Some(thread),
        _slave: slave,
        path,
    }
}

#[test]
fn mist_runs_on_a_mill_whose_build_reports_m() {
    for (options, runs) in [("VM", true), ("V", false)] {
        let dir = tempfile::tempdir().unwrap();
        let grbl = scripted_grbl(options);
        // Soft limits are on: the default config needs nothing more.
        let d = daemon(dir.path(), Path::new(&grbl.path), "");
        let end = run(&d, dir.path(), "G21 G90\nM7\nG0 Z-1\nM9\n");
        let sent = grbl.lines.lock().unwrap().clone();
        if runs {
            assert_eq!(end.stage, Stage::Done, "{options}: {:?}", end.reason);
            assert!(sent.iter().any(|l| l == "M7"), "{sent:?}");
        } else {
            assert_eq!(end.stage, Stage::Failed, "{options}");
            assert!(end.reason.unwrap().to_string().contains("M7"));
            assert!(
                !sent
                    .iter()
                    .any(|l| l.starts_with('G') || l.starts_with('M')),
                "{sent:?}"
            );
        }
    }
}

/// The daemon's own status showing the mill outside the travel mid-job (as seen with line
/// noise on the real firmware): feed hold at once, the job fails saying what was seen.
#[test]
fn a_reported_position_outside_the_travel_holds_and_fails_the_job() {
    let dir = tempfile::tempdir().unwrap();
    let grbl = scripted_grbl_with("V", true);
    let d = daemon(dir.path(), Path::new(&grbl.path), "");
    let end = run(&d, dir.path(), &program());
    assert_eq!(end.stage, Stage::Failed, "{:?}", end.reason);
    let reason = end.reason.unwrap().to_string();
    assert!(
        reason.contains("25.500,0.000,10.500") && reason.contains("outside the machine travel"),
        "{reason}"
    );
    assert!(*grbl.holds.lock().unwrap() >= 1, "a feed hold was sent");
}
