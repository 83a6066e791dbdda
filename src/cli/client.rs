//! Client subcommands: talk to a running `isomill serve`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::daemon::api::{Answer, Axis, Event, Reply, Request};
use crate::daemon::client::Client;
use crate::daemon::fields::printable;
use crate::daemon::job::Stage;
use crate::daemon::journal::JobRecord;
use crate::daemon::stop::StopReason;
use anyhow::{bail, Context};
use clap::{Args, Subcommand};

/// Default socket when neither `--socket` nor `ISOMILL_SOCKET` is given.
pub const DEFAULT_SOCKET: &str = "/run/isomill/api.sock";

#[derive(Debug, Args)]
pub struct Conn {
    /// The daemon's Unix socket (default: $ISOMILL_SOCKET or /run/isomill/api.sock).
    #[arg(long, global = true, conflicts_with = "tcp")]
    pub socket: Option<PathBuf>,
    /// Connect over TCP instead (needs --token or $ISOMILL_TOKEN).
    #[arg(long, global = true)]
    pub tcp: Option<String>,
    /// The TCP token (prefer $ISOMILL_TOKEN: arguments are visible to other users).
    #[arg(long, global = true)]
    pub token: Option<String>,
    /// Print the daemon's JSON replies instead of text.
    #[arg(long, global = true)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum ClientCommand {
    /// Queue a job: a JOB.toml or a G-code file.
    Submit {
        /// A job description (JOB.toml: a render job or a G-code job) or a G-code file.
        file: PathBuf,
        #[command(flatten)]
        conn: Conn,
    },
    /// The daemon, the mill and the running job.
    Status(Conn),
    /// Every job with its stage.
    Jobs(Conn),
    /// Follow progress live.
    Watch(Conn),
    /// Feed hold.
    Hold(Conn),
    /// Cycle start after a hold.
    Resume(Conn),
    /// Stop the running job (hold, then reset).
    Abort(Conn),
    /// Clear a mill alarm ($X).
    Unlock(Conn),
    /// Change an override: `override feed +10`.
    Override {
        /// Only `feed` for now.
        what: String,
        /// Change in percent points, e.g. +10, -10, +1.
        #[arg(allow_hyphen_values = true)]
        delta: i32,
        #[command(flatten)]
        conn: Conn,
    },
    /// Queue a failed or interrupted job again after a line (default: the last line known
    /// executed), with a lead-in that restores the modal state and re-enters the cut.
    ///
    /// When the mill may have lost its position since the job stopped (it reset, the link
    /// was reopened, an alarm, a different machine position), the daemon refuses until the
    /// mill was homed (`home`) or its work zero set (`zero`) and the operator confirms with
    /// --position-confirmed.
    ResumeJob {
        /// The job's number, as `jobs` lists it.
        id: u64,
        #[arg(long)]
        from_line: Option<u64>,
        /// I have homed or re-zeroed the mill since it lost its position, and checked it.
        #[arg(long)]
        position_confirmed: bool,
        #[command(flatten)]
        conn: Conn,
    },
    /// Run the mill's homing cycle ($H; needs homing enabled in the mill's $22). Refused
    /// while a job streams or is held.
    Home(Conn),
    /// Set G54 work zero at the tool's present position (G10 L20 P1), on the axes named
    /// (default all). Refused while a job streams or is held.
    Zero {
        /// The axes to zero: any of x, y, z (default all three).
        #[arg(value_enum)]
        axes: Vec<ZeroAxis>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Let a stopped queue run again.
    ResumeQueue(Conn),
    /// Abort every queued job and let the queue run again.
    Clear(Conn),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ZeroAxis {
    X,
    Y,
    Z,
}

impl From<ZeroAxis> for Axis {
    fn from(a: ZeroAxis) -> Axis {
        match a {
            ZeroAxis::X => Axis::X,
            ZeroAxis::Y => Axis::Y,
            ZeroAxis::Z => Axis::Z,
        }
    }
}

fn connect(c: &Conn) -> anyhow::Result<Client> {
    if let Some(addr) = &c.tcp {
        let token = c
            .token
            .clone()
            .or_else(|| std::env::var("ISOMILL_TOKEN").ok())
            .context("--tcp needs --token or $ISOMILL_TOKEN")?;
        return Ok(Client::tcp(addr, token)?);
    }
    let path = c
        .socket
        .clone()
        .or_else(|| std::env::var_os("ISOMILL_SOCKET").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(DEFAULT_SOCKET));
    if !path.exists() {
        anyhow::bail!(
            "no daemon at {}: start one with `isomill serve --config isomill.toml` (its [api] \
             socket is the path to pass), or point at a running one with --socket PATH or \
             $ISOMILL_SOCKET",
            path.display()
        );
    }
    Ok(Client::unix(&path)?)
}

fn submit_request(file: &Path) -> anyhow::Result<Request> {
    let real = std::fs::canonicalize(file).with_context(|| file.display().to_string())?;
    let is_toml = real
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
    if is_toml {
        let text = std::fs::read_to_string(&real).with_context(|| file.display().to_string())?;
        Ok(Request::Submit {
            job_toml: Some(text),
            gcode: None,
            base_dir: real.parent().map(Path::to_path_buf),
            name: None,
        })
    } else {
        Ok(Request::Submit {
            job_toml: None,
            gcode: Some(real),
            base_dir: None,
            name: None,
        })
    }
}

pub fn run(cmd: ClientCommand) -> anyhow::Result<()> {
    let (req, conn) = match cmd {
        ClientCommand::Submit { file, conn } => (submit_request(&file)?, conn),
        ClientCommand::Status(c) => (Request::Status, c),
        ClientCommand::Jobs(c) => (Request::Jobs, c),
        ClientCommand::Watch(c) => return watch(&c),
        ClientCommand::Hold(c) => (Request::Hold, c),
        ClientCommand::Resume(c) => (Request::Resume, c),
        ClientCommand::Abort(c) => (Request::Abort, c),
        ClientCommand::Unlock(c) => (Request::Unlock, c),
        ClientCommand::Override { what, delta, conn } => {
            if what != "feed" {
                bail!("override `{what}`: only `feed` is supported");
            }
            (Request::Override { feed: delta }, conn)
        }
        ClientCommand::ResumeJob {
            id,
            from_line,
            position_confirmed,
            conn,
        } => (
            Request::ResumeJob {
                id,
                from_line,
                position_confirmed,
            },
            conn,
        ),
        ClientCommand::Home(c) => (Request::Home, c),
        ClientCommand::Zero { axes, conn } => (
            Request::Zero {
                axes: axes.into_iter().map(Axis::from).collect(),
            },
            conn,
        ),
        ClientCommand::ResumeQueue(c) => (Request::ResumeQueue, c),
        ClientCommand::Clear(c) => (Request::Clear, c),
    };
    let mut client = connect(&conn)?;
    let answer = client.call(&req)?;
    if conn.json {
        outln!("{}", serde_json::to_string(&Reply::Ok(answer))?);
        return Ok(());
    }
    print_human(&answer)
}

/// Why a job stopped, for a terminal: the reason and, when an older daemon recorded the
/// reason as text, the line it recorded beside it.
fn reason_text(j: &JobRecord) -> Option<String> {
    let r = j.reason.as_ref()?;
    // Names and reasons come from clients and from the mill: shown, never acted on.
    let mut s = printable(&r.to_string()).into_owned();
    if let (StopReason::Recorded { .. }, Some(l)) = (r, j.error_line) {
        s.push_str(&format!(" (line {l})"));
    }
    Some(s)
}

fn job_line(j: &JobRecord) -> String {
    let lines = match j.total_lines {
        Some(t) => format!("{}/{t} lines (executed {})", j.acked_line, j.executed_line),
        None => String::new(),
    };
    // Names and reasons come from clients and from the mill: shown, never acted on.
    let mut s = format!(
        "job {:>4}  {:<11} {lines:<28} {}",
        j.id,
        j.stage.to_string(),
        printable(&j.name)
    );
    if let Some(r) = reason_text(j) {
        s.push_str(&format!("\n            {r}"));
    }
    s
}

fn print_human(answer: &Answer) -> anyhow::Result<()> {
    match answer {
        Answer::Status(s) => {
            let st = &s.status;
            match &st.queue_stopped {
                Some(why) => outln!("queue: STOPPED: {}", printable(why)),
                None => outln!("queue: running, {} queued", st.queued),
            }
            let m = &st.mill;
            out!("mill:  {}", m.state_text());
            if let Some([x, y, z]) = m.mpos {
                out!("  MPos {x:.3},{y:.3},{z:.3}");
            }
            if let Some(f) = m.feed_override {
                out!("  feed {f}%");
            }
            outln!();
            if let Some(p) = &m.last_problem {
                outln!("       {}", printable(p));
            }
            match (&st.position.set_by, &st.position.lost) {
                (Some(how), _) => outln!("       position: {}", printable(how)),
                (None, Some(why)) => outln!("       position not set since: {}", printable(why)),
                (None, None) => {}
            }
            if let Some(j) = &st.active {
                outln!("{}", job_line(j));
            }
        }
        Answer::Jobs(list) => {
            if list.jobs.is_empty() {
                outln!("no jobs");
            }
            for j in &list.jobs {
                outln!("{}", job_line(j));
            }
            // Damaged journals stay listed: the job exists on disk, only its record is lost.
            for u in &list.unreadable {
                outln!(
                    "{:>6}  journal unreadable: {} ({})",
                    u.id,
                    printable(&u.reason),
                    printable(&u.dir.display().to_string())
                );
            }
        }
        Answer::Queued(q) => {
            outln!("queued job {} ({})", q.job.id, q.job.source.kind());
            if let Some(n) = &q.note {
                outln!("{n}");
            }
        }
        Answer::Cleared(c) => outln!("cleared: {:?}", c.aborted),
        Answer::Aborting(a) => match a.aborting {
            Some(id) => outln!("aborting job {id}"),
            None => outln!("no job running; mill stopped"),
        },
        Answer::Operated(o) => {
            let xyz = |p: Option<[f64; 3]>| match p {
                Some([x, y, z]) => format!("{x:.3},{y:.3},{z:.3}"),
                None => "unknown".into(),
            };
            outln!(
                "done: G54 {} -> {}, machine position {}",
                xyz(o.done.g54_before),
                xyz(o.done.g54_after),
                xyz(o.done.mpos)
            );
        }
        Answer::Subscribed(_) | Answer::Empty(_) => outln!("ok"),
    }
    Ok(())
}

/// Which job `watch` follows: the one running when it subscribes, else the next one the
/// daemon reports. Events about other jobs are not its business.
#[derive(Debug, Default)]
pub struct Follow {
    job: Option<u64>,
}

impl Follow {
    /// The record in `ev` when it is about the followed job (choosing it if none is yet).
    pub fn update<'a>(&mut self, ev: &'a Event) -> Option<&'a JobRecord> {
        let Event::Job { job } = ev else { return None };
        match self.job {
            None if !job.stage.is_terminal() => {
                self.job = Some(job.id);
                Some(job)
            }
            Some(id) if id == job.id => Some(job),
            _ => None,
        }
    }

    pub fn job(&self) -> Option<u64> {
        self.job
    }
}

/// How a followed job ended: `Ok` when done, the daemon's reason otherwise.
fn outcome(j: &JobRecord) -> anyhow::Result<()> {
    if j.stage == Stage::Done {
        return Ok(());
    }
    bail!(
        "job {} {}: {}",
        j.id,
        j.stage,
        reason_text(j).unwrap_or_else(|| "no reason given".into())
    )
}

/// Plain progress for a pipe or a log: a line per stage and per tenth of the program.
struct Lines {
    last: Option<(u64, Stage, u64)>,
}

impl Lines {
    fn show(&mut self, j: &JobRecord) -> std::io::Result<()> {
        let total = j.total_lines.unwrap_or(0);
        let tenth = (j.acked_line * 10).checked_div(total).unwrap_or(0);
        let key = (j.id, j.stage, tenth);
        if self.last != Some(key) {
            self.last = Some(key);
            outln!("{}", job_line(j));
        }
        Ok(())
    }
}

/// Follows one job (see [`Follow`]) until it ends: a progress bar on a terminal, plain lines
/// otherwise, one JSON event per line with `--json`. Fails when the job does not end `done`.
fn watch(conn: &Conn) -> anyhow::Result<()> {
    use std::io::{IsTerminal as _, Write as _};
    let mut client = connect(conn)?;
    client.request(&Request::Subscribe)?;
    let tty = std::io::stdout().is_terminal() && !conn.json;
    let bar = indicatif::ProgressBar::new(0);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{prefix} {bar:40} {pos}/{len} lines  {msg}  {elapsed} elapsed, ~{eta} left",
    ) {
        bar.set_style(style);
    }
    if tty {
        bar.enable_steady_tick(Duration::from_millis(500));
    } else {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut follow = Follow::default();
    let mut lines = Lines { last: None };
    let mut first = true;
    while let Some(ev) = client.next_event()? {
        if conn.json {
            let mut out = std::io::stdout().lock();
            writeln!(out, "{}", serde_json::to_string(&ev)?)?;
            // A reader of the pipe sees each event as it comes.
            out.flush()?;
        }
        let was_first = std::mem::replace(&mut first, false);
        let Some(job) = follow.update(&ev) else {
            match &ev {
                Event::Mill { mill } if tty => {
                    bar.set_message(format!("mill {}", mill.state_text()))
                }
                Event::Mill { mill } if was_first && !conn.json => {
                    outln!(
                        "no job running (mill {}); waiting for the next one",
                        mill.state_text()
                    )
                }
                Event::Lagged { missed } if !conn.json => {
                    bar.suspend(|| -> std::io::Result<()> {
                        outln!("({missed} events missed)");
                        Ok(())
                    })?
                }
                _ => {}
            }
            continue;
        };
        if tty {
            bar.set_prefix(format!("job {}", job.id));
            bar.set_length(job.total_lines.unwrap_or(0));
            bar.set_position(job.acked_line);
            bar.set_message(job.stage.to_string());
        } else if !conn.json {
            lines.show(job)?;
        }
        if job.stage.is_terminal() {
            bar.finish_and_clear();
            if tty {
                outln!("{}", job_line(job));
            }
            return outcome(job);
        }
    }
    bar.finish_and_clear();
    match follow.job() {
        Some(id) => bail!("the daemon closed the connection before job {id} ended"),
        None => bail!("the daemon closed the connection"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::job::JobSource;
    use crate::daemon::link::MillStatus;

    fn ev(id: u64, stage: Stage) -> Event {
        let mut job = JobRecord::new(
            id,
            format!("j{id}"),
            JobSource::Gcode {
                path: "/in/a.nc".into(),
            },
            0,
        );
        job.stage = stage;
        Event::Job { job }
    }

    #[test]
    fn follows_the_first_live_job_only() {
        let mut f = Follow::default();
        let mill = Event::Mill {
            mill: MillStatus::disconnected(None),
        };
        assert!(f.update(&mill).is_none());
        // A job that already ended is history, not the one to wait for.
        assert!(f.update(&ev(1, Stage::Done)).is_none());
        assert_eq!(f.update(&ev(2, Stage::Streaming)).map(|j| j.id), Some(2));
        assert!(f.update(&ev(3, Stage::Queued)).is_none());
        assert_eq!(f.update(&ev(2, Stage::Failed)).map(|j| j.id), Some(2));
        assert_eq!(f.job(), Some(2));
    }

    #[test]
    fn outcome_is_ok_only_when_done() {
        let Event::Job { mut job } = ev(4, Stage::Done) else {
            unreachable!()
        };
        assert!(outcome(&job).is_ok());
        job.stage = Stage::Failed;
        job.reason = Some(StopReason::MillError {
            line: 17,
            error: "error:22".into(),
        });
        job.error_line = Some(17);
        let e = outcome(&job).unwrap_err().to_string();
        assert_eq!(e, "job 4 failed: the mill refused line 17: error:22");
        // A reason an older daemon wrote as text keeps the line it recorded beside it.
        job.reason = Some(StopReason::Recorded {
            message: "error:22".into(),
        });
        let e = outcome(&job).unwrap_err().to_string();
        assert_eq!(e, "job 4 failed: error:22 (line 17)");
    }
}
