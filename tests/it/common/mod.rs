//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// One pseudo-terminal test at a time: opening PTYs from several threads at once is not
/// safe, and the sim publishes a link and resets on open.
static PTY: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds the pseudo-terminal lock for the test's scope (a test that panicked while holding
/// it does not poison the rest).
pub fn pty_lock() -> std::sync::MutexGuard<'static, ()> {
    PTY.lock().unwrap_or_else(|e| e.into_inner())
}

/// The repository's root (where fixtures live).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A daemon serving its API on a runtime thread of its own (the library's
/// [`Background`](isomill::daemon::background::Background)); dropping it shuts the daemon
/// down and joins the thread, so no test leaves a server behind.
pub struct ServedDaemon {
    inner: Option<isomill::daemon::background::Background>,
    pub socket: PathBuf,
    pub tcp: Option<std::net::SocketAddr>,
}

impl ServedDaemon {
    /// Opens the daemon on the link `make_link` builds (inside the daemon's runtime, since a
    /// serial link spawns tasks), binds its listeners and returns once they accept.
    pub fn start<F>(settings: isomill::daemon::config::Settings, make_link: F) -> ServedDaemon
    where
        F: FnOnce() -> std::sync::Arc<dyn isomill::daemon::link::MillLink> + Send + 'static,
    {
        let bg = isomill::daemon::background::Background::start(settings, make_link).unwrap();
        ServedDaemon {
            socket: bg.socket.clone(),
            tcp: bg.tcp,
            inner: Some(bg),
        }
    }

    /// A client on the Unix socket, with a timeout so a hung daemon fails the test.
    pub fn client(&self) -> isomill::daemon::client::Client {
        self.inner
            .as_ref()
            .unwrap()
            .client(std::time::Duration::from_secs(60))
            .unwrap()
    }

    /// Shuts down and asserts that the daemon ended cleanly.
    pub fn stop(mut self) {
        self.inner.take().unwrap().stop().unwrap();
    }
}

/// Polls the daemon's status until its mill is connected and Idle (10 s at most).
pub fn wait_idle(c: &mut isomill::daemon::client::Client) {
    use isomill::daemon::api::Request;
    let mut last = serde_json::Value::Null;
    for _ in 0..500 {
        let st = c.request(&Request::Status).unwrap();
        let m = &st["status"]["mill"];
        if m["connected"] == true && m["state"] == "Idle" {
            return;
        }
        last = st;
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    panic!("the mill never came up Idle: {last}");
}

/// Follows a subscription until job `id` ends; returns the stages seen and the last record.
pub fn follow(
    sub: &mut isomill::daemon::client::Client,
    id: u64,
) -> (
    Vec<isomill::daemon::job::Stage>,
    isomill::daemon::journal::JobRecord,
) {
    use isomill::daemon::api::Event;
    let mut stages = Vec::new();
    loop {
        let ev = sub.next_event().unwrap().expect("the daemon closed");
        if let Event::Job { job } = ev {
            if job.id != id {
                continue;
            }
            if stages.last() != Some(&job.stage) {
                stages.push(job.stage);
            }
            if job.stage.is_terminal() {
                return (stages, job);
            }
        }
    }
}

/// Submits the G-code file `nc` as a job; returns its id.
pub fn submit_gcode(c: &mut isomill::daemon::client::Client, nc: PathBuf) -> u64 {
    use isomill::daemon::api::Request;
    let r = c
        .request(&Request::Submit {
            job_toml: None,
            gcode: Some(nc),
            base_dir: None,
            name: None,
        })
        .unwrap();
    r["job"]["id"].as_u64().expect("submitted")
}

/// The stream watch's detection bound (`daemon::watch`) for the raster of
/// `daemon_sim::program` on the software mill at `time_scale`, with the daemon polling status
/// every 20 ms: how much deeper than a fault-free cut a damaged line may cut before a status
/// report shows it. Along Z that is `v_z·T + v_z²/(2·a_z)` (the sim's `$112` and `$122`), plus
/// the watch's tolerance (at most 0.02 mm), plus the program's own Z range (1.6 mm) for a
/// sideways excursion at cutting depth. T is ten poll intervals (a loaded machine answers
/// late), in simulated seconds.
pub fn detection_bound(time_scale: f64) -> f64 {
    let settings = isomill_sim::settings::Settings::default();
    let v_z = settings.max_rate(2) / 60.0;
    let a_z = settings.accel(2);
    let t = 10.0 * 0.020 * time_scale;
    let z_range = 1.6;
    0.02 + v_z * t + v_z * v_z / (2.0 * a_z) + z_range
}

/// An `isomill serve` child process, killed with SIGKILL on drop (a crash, as far as the
/// daemon can tell).
pub struct ServeChild(std::process::Child);

impl Drop for ServeChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `isomill serve --config config`, its log (at `info`) appended to `log` when given.
pub fn serve_child(config: &std::path::Path, log: Option<&std::path::Path>) -> ServeChild {
    use std::process::{Command, Stdio};
    let stderr = match log {
        Some(p) => Stdio::from(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .unwrap(),
        ),
        None => Stdio::null(),
    };
    ServeChild(
        Command::new(env!("CARGO_BIN_EXE_isomill"))
            .arg("serve")
            .arg("--config")
            .arg(config)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap(),
    )
}

/// A client of the daemon on `socket` once it answers, trying every 20 ms for `patience`.
pub fn connect_when_up(
    socket: &std::path::Path,
    patience: std::time::Duration,
) -> isomill::daemon::client::Client {
    use isomill::daemon::api::Request;
    use isomill::daemon::client::Client;
    let until = std::time::Instant::now() + patience;
    while std::time::Instant::now() < until {
        if let Ok(mut c) = Client::unix(socket) {
            c.set_timeout(Some(std::time::Duration::from_secs(30)))
                .unwrap();
            if c.request(&Request::Status).is_ok() {
                return c;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    panic!("the daemon does not answer on {}", socket.display());
}
