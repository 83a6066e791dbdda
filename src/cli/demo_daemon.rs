//! The demo's cut as a daemon job. The daemon runs in this process on a thread of its own: it
//! opens the simulated mill's pseudo-terminal with the real serial link, serves its API on a
//! Unix socket, and the demo submits `job.nc` through the API client and follows the job's
//! events, as an operator's `isomill submit` and `isomill watch` would.
//!
//! A G-code job, not a render job: the daemon's render job renders a view centred on the
//! whole volume and plans with a fixed stepover, while the demo's job is a 20 mm window off
//! centre with a scallop-driven stepover and a refined CL grid, which a `JOB.toml` cannot
//! say. So the demo plans, and the daemon checks the program (syntax, machine travel) and
//! streams it.

use std::io::{IsTerminal as _, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};

use crate::daemon::api::{Answer, Event, Queued, Request};
use crate::daemon::background::Background;
use crate::daemon::client::Client;
use crate::daemon::config::{self, MachineSettings};
use crate::daemon::job::Stage;
use crate::daemon::journal::JobRecord;
use crate::daemon::stop::StopReason;

/// How long the serial link may take to find the mill Idle after the daemon starts.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);
/// A reply or event later than this means the daemon hangs (its watchdog is 10 s).
const REPLY_TIMEOUT: Duration = Duration::from_secs(60);

/// How a daemon job went.
pub struct DaemonRun {
    pub job: JobRecord,
    /// The stages the job went through, in order.
    pub stages: Vec<Stage>,
    /// From submission to `done`.
    pub wall_seconds: f64,
    /// The daemon's data directory (journal and copy of the job).
    pub data_dir: PathBuf,
}

fn toml_str(p: &Path) -> anyhow::Result<String> {
    let s = p
        .to_str()
        .with_context(|| format!("{}: the path is not UTF-8", p.display()))?;
    Ok(toml::Value::String(s.to_owned()).to_string())
}

/// The daemon's configuration, written as an operator would write `isomill.toml` and read
/// through the same checks.
fn settings(
    port: &Path,
    machine: &MachineSettings,
    data_dir: &Path,
    input_dir: &Path,
    socket: &Path,
) -> anyhow::Result<config::Settings> {
    let [tx, ty, tz] = machine.travel_mm;
    let text = format!(
        "[serial]\nport = {}\n[machine]\ntravel_mm = [{tx}, {ty}, {tz}]\nsafe_z_mm = {}\n\
         require_soft_limits = {}\n\
         [storage]\ndata_dir = {}\ninput_dirs = [{}]\n[api]\nsocket = {}\n\
         [timing]\nstatus_poll_ms = 50\ndead_after_polls = 40\n",
        toml_str(port)?,
        machine.safe_z_mm,
        machine.require_soft_limits,
        toml_str(data_dir)?,
        toml_str(input_dir)?,
        toml_str(socket)?,
    );
    Ok(config::parse(
        &text,
        Path::new("demo isomill.toml"),
        Path::new("/"),
    )?)
}

/// Streams the G-code file `nc` to the mill on `port` as a job of a daemon whose data
/// directory is `data_dir` (emptied first: the demo's daemon starts with no history).
pub fn run_gcode_job(
    nc: &Path,
    port: &Path,
    machine: &MachineSettings,
    data_dir: &Path,
) -> anyhow::Result<DaemonRun> {
    let nc = std::fs::canonicalize(nc).with_context(|| nc.display().to_string())?;
    let input_dir = nc
        .parent()
        .context("job.nc has no directory")?
        .to_path_buf();
    if data_dir.exists() {
        std::fs::remove_dir_all(data_dir).with_context(|| {
            format!(
                "emptying the demo's daemon directory {}",
                data_dir.display()
            )
        })?;
    }
    std::fs::create_dir_all(data_dir).with_context(|| data_dir.display().to_string())?;
    let data_dir = std::fs::canonicalize(data_dir)?;
    // A socket path must fit in 108 bytes: keep it short, out of the output directory; one
    // per call, so that daemons in one process never meet.
    static RUNS: AtomicU64 = AtomicU64::new(0);
    let socket = std::env::temp_dir().join(format!(
        "isomill-demo-{}-{}.sock",
        std::process::id(),
        RUNS.fetch_add(1, Ordering::Relaxed)
    ));
    // The daemon's config resolves paths against its own base, not our working directory.
    let port = std::path::absolute(port).with_context(|| port.display().to_string())?;
    let s = settings(&port, machine, &data_dir, &input_dir, &socket)?;
    let link_settings = s.clone();
    let daemon = Background::start(s, move || crate::daemon::serial_link(&link_settings))
        .context("starting the daemon")?;
    let run = follow_job(&daemon, &nc);
    let stopped = daemon.stop().context("stopping the daemon");
    let (job, stages, wall_seconds) = run?;
    stopped?;
    Ok(DaemonRun {
        job,
        stages,
        wall_seconds,
        data_dir,
    })
}

fn wait_idle(c: &mut Client) -> anyhow::Result<()> {
    let t0 = Instant::now();
    loop {
        let m = c.status()?.mill;
        if m.connected && m.state == Some(isomill_protocol::MachineState::Idle) {
            return Ok(());
        }
        if t0.elapsed() > CONNECT_TIMEOUT {
            bail!(
                "the daemon's link did not find the mill Idle within {} s: {} ({})",
                CONNECT_TIMEOUT.as_secs(),
                m.state_text(),
                m.last_problem.as_deref().unwrap_or("no problem reported")
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn follow_job(d: &Background, nc: &Path) -> anyhow::Result<(JobRecord, Vec<Stage>, f64)> {
    let mut c = d.client(REPLY_TIMEOUT)?;
    wait_idle(&mut c)?;
    // Subscribed before submitting, so no stage is missed.
    let mut sub = d.client(REPLY_TIMEOUT)?;
    sub.request(&Request::Subscribe)?;
    let t0 = Instant::now();
    let reply = c.call(&Request::Submit {
        job_toml: None,
        gcode: Some(nc.to_path_buf()),
        base_dir: None,
        name: Some("demo".into()),
    })?;
    let Answer::Queued(Queued { job, .. }) = reply else {
        bail!("the daemon answered a submit with {reply:?}");
    };
    let id = job.id;
    let mut progress = Progress::new(id);
    let mut stages = vec![Stage::Queued];
    loop {
        let ev = sub
            .next_event()?
            .context("the daemon closed the event stream during the job")?;
        let Event::Job { job } = ev else { continue };
        if job.id != id {
            continue;
        }
        if stages.last() != Some(&job.stage) {
            stages.push(job.stage);
        }
        progress.show(&job);
        if job.stage.is_terminal() {
            progress.finish();
            if job.stage != Stage::Done {
                let why = match &job.reason {
                    Some(StopReason::MillError { line, error }) => {
                        format!(" at line {line} of job.nc: {error}")
                    }
                    Some(r) => format!(": {r}"),
                    None => ": no reason given".into(),
                };
                bail!("the daemon's job {id} {}{why}", job.stage);
            }
            return Ok((job, stages, t0.elapsed().as_secs_f64()));
        }
    }
}

/// One compact progress line on stderr: rewritten in place on a terminal, else a line per
/// stage and per tenth of the program.
struct Progress {
    id: u64,
    tty: bool,
    last: Option<(Stage, u64)>,
}

impl Progress {
    fn new(id: u64) -> Progress {
        Progress {
            id,
            tty: std::io::stderr().is_terminal(),
            last: None,
        }
    }

    fn show(&mut self, j: &JobRecord) {
        let total = j.total_lines.unwrap_or(0);
        let tenth = (j.acked_line * 10).checked_div(total).unwrap_or(0);
        let key = (j.stage, tenth);
        if !self.tty && self.last == Some(key) {
            return;
        }
        self.last = Some(key);
        let text = format!(
            "  daemon job {}: {:<10} {}/{} lines acked, {} executed",
            self.id, j.stage, j.acked_line, total, j.executed_line
        );
        let mut e = std::io::stderr().lock();
        let _ = if self.tty {
            write!(e, "\r{text}\x1b[K")
        } else {
            writeln!(e, "{text}")
        };
    }

    fn finish(&self) {
        if self.tty {
            eprintln!();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_quote_paths_and_pass_the_daemons_checks() {
        let m = MachineSettings {
            travel_mm: [200.0, 200.0, 100.0],
            safe_z_mm: 5.0,
            require_soft_limits: false,
        };
        let odd = Path::new("/tmp/a \"quoted\" dir");
        let s = settings(
            Path::new("/dev/ttyX"),
            &m,
            odd,
            Path::new("/"),
            Path::new("/tmp/s.sock"),
        )
        .unwrap();
        assert_eq!(s.storage.data_dir, odd);
        assert_eq!(s.machine, m);
        assert_eq!(s.serial.port, Path::new("/dev/ttyX"));
    }
}
