//! Fault soak, run by hand: `ISOMILL_SOAK_SECS=300 cargo test --test it soak -- --ignored
//! --nocapture` (seed: `ISOMILL_SOAK_SEED`, default 1; `ISOMILL_SOAK_FAULTS` replaces the
//! random choice of the mill's byte faults, e.g. `corrupt-tx=0.0005`).
//!
//! Cycles, at seeded random moments: SIGKILL of the daemon (a child `isomill serve`), the
//! simulated mill going away (its port closes) and coming back with byte faults both ways,
//! and abuse of the API socket. After every crash and failure it checks that
//!   - no job starts without an operator: the restarted daemon has the queue stopped and
//!     nothing active until the soak, as operator, resumes it;
//!   - no journal is lost: every job directory's journal reads, and the daemon lists every
//!     job submitted;
//!   - the cut never goes deeper than an uninterrupted run's by more than
//!     `ISOMILL_SOAK_GOUGE_MM` (default: the stream watch's detection bound at the soak's
//!     mill clock, [`super::common::detection_bound`]; the mill runs at twice real time, so
//!     that a status report comes every few sim-milliseconds as on a real link);
//!   - the daemon answers.

use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::{Duration, Instant};

use isomill::daemon::api::Request;
use isomill::daemon::client::Client;
use isomill::daemon::job::Stage;
use isomill::daemon::journal::{JobRecord, Journal};
use isomill_sim::stock::{HeightField, StockBox};
use isomill_sim::{Sim, SimConfig, SimHandle};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

const CELL: f64 = 0.25;

fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The faulty mill's clock: sim seconds per wall second.
const MILL_TIME_SCALE: f64 = 2.0;

fn spawn_sim(root: &Path, time_scale: f64, faults: &str) -> SimHandle {
    let mut cfg = SimConfig::new(root.join("mill"));
    cfg.time_scale = time_scale;
    cfg.machine.stock = Some("-30,-30,-15:0,0,-5".parse::<StockBox>().unwrap());
    cfg.machine.cell = CELL;
    cfg.machine.tool = "ball:3".parse().unwrap();
    cfg.machine.faults = faults.parse().unwrap();
    let _g = super::common::pty_lock();
    Sim::spawn(cfg).unwrap().0
}

/// How much deeper than `reference` the cut went anywhere, mm.
fn gouge(cut: &HeightField, reference: &HeightField) -> f64 {
    cut.heights
        .iter()
        .zip(&reference.heights)
        .map(|(c, r)| f64::from(*r) - f64::from(*c))
        .fold(0.0, f64::max)
}

fn jobs(c: &mut Client) -> Vec<JobRecord> {
    serde_json::from_value(c.request(&Request::Jobs).unwrap()["jobs"].clone()).unwrap()
}

/// Every job directory's journal reads; returns how many there are.
fn journals_readable(data: &Path) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(data.join("jobs")).unwrap() {
        let e = e.unwrap();
        if e.file_name().to_string_lossy().starts_with('.') {
            continue;
        }
        if let Err(err) = Journal::open(&e.path()) {
            panic!("journal lost: {err}");
        }
        n += 1;
    }
    n
}

/// Garbage on the API socket: a bad line, binary, a long line, a half request.
fn abuse(socket: &Path, rng: &mut Pcg64) {
    let Ok(mut s) = UnixStream::connect(socket) else {
        return;
    };
    let _ = s.set_write_timeout(Some(Duration::from_secs(2)));
    let junk: Vec<u8> = match rng.random_range(0..4) {
        0 => b"{garbage\n".to_vec(),
        1 => (0..4096).map(|_| rng.random()).collect(),
        2 => vec![b'x'; 1 << 20],
        _ => b"{\"req\":\"submit\",\"gcode\":".to_vec(),
    };
    let _ = s.write_all(&junk);
}

/// The operator after trouble: unlock a mill in alarm, resume what was interrupted or
/// failed mid-cut, let the queue go on.
fn operator(c: &mut Client) {
    let st = c.request(&Request::Status).unwrap();
    if st["status"]["mill"]["state"] == "Alarm" {
        let _ = c.request(&Request::Unlock);
    }
    for j in jobs(c) {
        let was_cutting = j.executed_line > 0 && j.total_lines.is_some();
        let fresh = !j.acknowledged;
        if fresh && was_cutting && matches!(j.stage, Stage::Interrupted | Stage::Failed) {
            let _ = c.request(&Request::ResumeJob {
                id: j.id,
                from_line: None,
                position_confirmed: false,
            });
        }
    }
    c.request(&Request::ResumeQueue).unwrap();
}

#[test]
#[ignore = "a fault soak: run by hand with ISOMILL_SOAK_SECS"]
fn fault_soak() {
    let secs = env_f64("ISOMILL_SOAK_SECS", 60.0);
    let seed = env_f64("ISOMILL_SOAK_SEED", 1.0) as u64;
    let bound = env_f64(
        "ISOMILL_SOAK_GOUGE_MM",
        super::common::detection_bound(MILL_TIME_SCALE),
    );
    eprintln!("soak: gouge bound {bound:.2} mm");
    let mut rng = Pcg64::seed_from_u64(seed);
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("in")).unwrap();
    let nc = root.join("in/job.nc");
    std::fs::write(&nc, super::daemon_sim::program()).unwrap();
    let config = root.join("isomill.toml");
    std::fs::write(
        &config,
        format!(
            "[serial]\nport = \"{}\"\n[machine]\ntravel_mm = [200, 200, 200]\nsafe_z_mm = 5\nrequire_soft_limits = false\n\
             [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n\
             [timing]\nstatus_poll_ms = 20\nwatchdog_ms = 3000\nreconnect_min_ms = 50\n\
             reconnect_max_ms = 200\nlink_wait_ms = 5000\n",
            root.join("mill").display()
        ),
    )
    .unwrap();
    let socket = root.join("api.sock");
    let data = root.join("data");
    let log = root.join("daemon.log");

    // The cut of one uninterrupted, fault-free run.
    let reference = {
        let sim = spawn_sim(root, 0.0, "");
        let d = super::common::serve_child(&config, Some(&log));
        let mut c = super::common::connect_when_up(&socket, Duration::from_secs(30));
        let id = super::common::submit_gcode(&mut c, nc.clone());
        let end = wait_end(&mut c, id);
        assert_eq!(end.stage, Stage::Done, "{:?}", end.reason);
        drop(d);
        let cut = sim.stock().unwrap();
        sim.stop().unwrap();
        cut
    };
    std::fs::remove_dir_all(&data).unwrap();

    let start = Instant::now();
    let mut submitted = 0usize;
    let (mut kills, mut sim_losses, mut worst) = (0u32, 0u32, 0.0f64);
    let mut outcomes = std::collections::BTreeMap::<String, u32>::new();
    let fixed = std::env::var("ISOMILL_SOAK_FAULTS").ok();
    let faults = |rng: &mut Pcg64| -> String {
        let s = rng.random_range(1..1_000_000u64);
        if let Some(f) = &fixed {
            return if f.is_empty() {
                String::new()
            } else {
                format!("{f},seed={s}")
            };
        }
        match rng.random_range(0..4) {
            0 => String::new(),
            1 => format!("drop-rx=0.0002,seed={s}"),
            2 => format!("corrupt-tx=0.0005,seed={s}"),
            _ => format!("corrupt-rx=0.0003,drop-tx=0.0003,seed={s}"),
        }
    };
    let mut spec = faults(&mut rng);
    let mut sim = spawn_sim(root, MILL_TIME_SCALE, &spec);
    let mut daemon = super::common::serve_child(&config, Some(&log));
    let mut c = super::common::connect_when_up(&socket, Duration::from_secs(30));
    while start.elapsed().as_secs_f64() < secs {
        for _ in 0..rng.random_range(1..3) {
            super::common::submit_gcode(&mut c, nc.clone());
            submitted += 1;
        }
        abuse(&socket, &mut rng);
        std::thread::sleep(Duration::from_millis(rng.random_range(0..2500)));
        assert!(
            c.request(&Request::Status).is_ok(),
            "the daemon stopped answering"
        );
        match rng.random_range(0..3) {
            0 => {
                // kill -9 of the daemon, restart at once or a little later.
                drop(c);
                drop(daemon);
                kills += 1;
                let on_disk = journals_readable(&data);
                assert_eq!(on_disk, submitted_dirs(&data), "a job directory vanished");
                std::thread::sleep(Duration::from_millis(rng.random_range(0..300)));
                daemon = super::common::serve_child(&config, Some(&log));
                c = super::common::connect_when_up(&socket, Duration::from_secs(30));
                let listed = jobs(&mut c);
                assert_eq!(listed.len(), on_disk, "every job listed after a crash");
                let interrupted = listed.iter().any(|j| {
                    matches!(j.stage, Stage::Interrupted | Stage::Failed) && !j.acknowledged
                });
                if interrupted {
                    nothing_starts(&mut c);
                }
            }
            1 => {
                // The mill goes away mid-job and comes back, with new line noise.
                let cut = sim.stock().unwrap();
                worst = worst.max(gouge(&cut, &reference));
                sim.stop().unwrap();
                sim_losses += 1;
                std::thread::sleep(Duration::from_millis(rng.random_range(0..500)));
                spec = faults(&mut rng);
                sim = spawn_sim(root, MILL_TIME_SCALE, &spec);
            }
            _ => {}
        }
        // Whatever ended badly keeps the queue stopped until the operator looks.
        let listed = jobs(&mut c);
        let unseen = listed
            .iter()
            .any(|j| matches!(j.stage, Stage::Interrupted | Stage::Failed) && !j.acknowledged);
        if unseen {
            nothing_starts(&mut c);
            operator(&mut c);
        }
        let cut = sim.stock().unwrap();
        let g = gouge(&cut, &reference);
        worst = worst.max(g);
        if g > bound {
            let listed = jobs(&mut c);
            for j in listed.iter().rev().take(6) {
                eprintln!(
                    "soak: job {} {} from {} acked {} executed {}: {:?}",
                    j.id, j.stage, j.from_line, j.acked_line, j.executed_line, j.reason
                );
            }
            eprintln!("soak: mill faults `{spec}`: {:?}", sim.fault_log());
            panic!("gouged {g:.3} mm below an uninterrupted run");
        }
    }
    let listed = jobs(&mut c);
    for j in &listed {
        *outcomes.entry(j.stage.to_string()).or_default() += 1;
    }
    assert_eq!(journals_readable(&data), listed.len());
    eprintln!(
        "soak: {:.0} s, seed {seed}: {submitted} submitted, {} jobs in all, {kills} daemon \
         kills, {sim_losses} mill losses, outcomes {outcomes:?}, worst gouge {worst:.3} mm",
        start.elapsed().as_secs_f64(),
        listed.len()
    );
    drop(c);
    drop(daemon);
    let _ = sim.stop();
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    eprintln!("soak: daemon log {} lines", text.lines().count());
}

fn submitted_dirs(data: &Path) -> usize {
    std::fs::read_dir(data.join("jobs"))
        .unwrap()
        .filter(|e| {
            !e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with('.')
        })
        .count()
}

/// For a few status polls: the queue is stopped and no job is active.
fn nothing_starts(c: &mut Client) {
    for _ in 0..5 {
        let st = c.request(&Request::Status).unwrap();
        assert!(st["status"]["queue_stopped"].is_string(), "{st}");
        assert!(
            st["status"]["active"].is_null(),
            "a job started without an operator: {st}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn wait_end(c: &mut Client, id: u64) -> JobRecord {
    for _ in 0..3000 {
        if let Some(j) = jobs(c).into_iter().find(|j| j.id == id) {
            if j.stage.is_terminal() {
                return j;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("job {id} never ended");
}
