//! `isomill bench stream`: streaming efficiency at 115 200 baud on the paced simulator.
//!
//! A short-segment raster is streamed to the software mill in real time (time scale 1).
//! The job's wall time is set against the larger of two lower bounds: the link-limited time
//! (every byte of the stripped program at 10 bits a byte) and the motion-limited time
//! ([`crate::toolpath::motion::estimate`], the simulator's own planner model with a planner
//! that never starves). Efficiency is `max(link, motion) / wall`.
//!
//! Each case runs six senders. On a virtual cable ([`via_virtual`]: the streamer and the
//! in-memory mill joined by wires paced at the baud rate, simulated time, no operating
//! system) character counting and send-response give the streamer's own efficiency, with a
//! mill that parses lines in no time; `virtual-avr` is character counting again with
//! GRBL's per-line processing time on the AVR (`block_ms`, 4 ms), which caps short lines at
//! about 250 a second. On the pseudo-terminal in real time, where the simulator has that
//! processing time on by default: the daemon's [`SerialLink`] (character counting, what a
//! job uses), the protocol crate's streamer in a plain blocking loop with character
//! counting (the streamer without the daemon around it), and the same loop in
//! send-response mode (the baseline). The real-time figures depend on the machine's load.
//!
//! Cases: link-limited (a small router, `$110…$112` = 5000 mm/min, `$120…$122` = 500 mm/s²,
//! 0.02 mm segments at F3000: the 15-block look-ahead would allow more lines a second than
//! 115 200 baud carries), the same router at 0.2 mm segments (the planner sets the pace),
//! and motion-limited (GRBL's default rates, 0.25 mm segments). Measured, never asserted.

use std::io::{Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use isomill_protocol::{Event, Program as PProgram, StreamMode, Streamer, StreamerConfig};
use isomill_sim::link::Wire;
use isomill_sim::{MachineConfig, Sim, SimConfig, DEFAULT_BLOCK_TIME_S};
use thiserror::Error;

use super::csv::{num, Table};
use crate::daemon::config::{MachineSettings, SerialSettings, Timing};
use crate::daemon::link::{MillLink, Program, StreamEvent};
use crate::daemon::serial::SerialLink;
use crate::toolpath::gcode::read_program;
use crate::toolpath::motion::{estimate, Machine};

#[derive(Debug, Error)]
pub enum StreamBenchError {
    #[error("bench stream: case `{case}`: {why}")]
    Run { case: String, why: String },
    #[error("bench stream: starting the simulated mill: {0}")]
    Sim(#[from] isomill_sim::SimError),
    #[error(transparent)]
    Csv(#[from] super::csv::CsvError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// One raster to stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub name: String,
    /// Segment length along X, mm.
    pub seg_mm: f64,
    pub rows: usize,
    pub per_row: usize,
    /// Programmed feed, mm/min.
    pub feed: f64,
    /// `$110…$112` (mm/min) and `$120…$122` (mm/s²) of the simulated mill.
    pub max_rate: f64,
    pub accel: f64,
}

impl Case {
    /// The machine model matching the simulated mill's settings (junction deviation and
    /// everything else at GRBL's defaults, as the simulator has them).
    pub fn machine(&self) -> Machine {
        Machine {
            max_rate: [self.max_rate; 3],
            accel: [self.accel; 3],
            ..Machine::default()
        }
    }

    /// Rows along X, alternating direction, Z on a gentle wave so every junction bends.
    pub fn program(&self) -> String {
        let mut s = format!("G21G90G94\nG0X-1Y-1Z-1\nG1F{}\n", self.feed);
        for row in 0..self.rows {
            let y = -1.0 - row as f64 * 0.25;
            for k in 0..self.per_row {
                let k = if row % 2 == 0 {
                    k
                } else {
                    self.per_row - 1 - k
                };
                let x = -1.0 - k as f64 * self.seg_mm;
                let z = -1.0 - 0.2 * (x * 0.7).sin() * (y * 0.5).cos();
                s.push_str(&format!("X{x:.3}Y{y:.3}Z{z:.3}\n"));
            }
        }
        s
    }
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamPlan {
    pub baud: u32,
    pub status_poll: Duration,
    pub cases: Vec<Case>,
}

impl StreamPlan {
    /// The two reference cases, a few seconds of motion each.
    pub fn full() -> StreamPlan {
        StreamPlan {
            baud: 115_200,
            status_poll: Duration::from_millis(50),
            cases: vec![
                Case {
                    name: "link-limited".into(),
                    seg_mm: 0.02,
                    rows: 8,
                    per_row: 400,
                    feed: 3000.0,
                    max_rate: 5000.0,
                    accel: 500.0,
                },
                // The same router at 0.2 mm segments, where
                // the planner rather than the link sets the pace.
                Case {
                    name: "router-0.2mm".into(),
                    seg_mm: 0.2,
                    rows: 8,
                    per_row: 100,
                    feed: 3000.0,
                    max_rate: 5000.0,
                    accel: 500.0,
                },
                Case {
                    name: "motion-limited".into(),
                    seg_mm: 0.25,
                    rows: 4,
                    per_row: 100,
                    feed: 3000.0,
                    max_rate: 500.0,
                    accel: 10.0,
                },
            ],
        }
    }

    /// Shorter rasters (one or two seconds each) for a smoke run.
    pub fn quick() -> StreamPlan {
        let mut p = StreamPlan::full();
        p.cases[0].rows = 2;
        p.cases[1].rows = 2;
        p.cases[2].rows = 1;
        p.cases[2].per_row = 40;
        p
    }
}

/// How a program is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    /// The streamer and the in-memory mill on a virtual paced cable (no OS in the loop).
    Virtual(StreamMode),
    /// The same with character counting and GRBL's per-line processing time.
    VirtualAvr,
    /// The daemon's serial link (character counting).
    Daemon,
    /// The protocol streamer in a blocking loop.
    Plain(StreamMode),
}

impl Sender {
    /// The mill's per-line processing time in this run, seconds.
    pub fn block_time(self) -> f64 {
        match self {
            Sender::Virtual(_) => 0.0,
            _ => DEFAULT_BLOCK_TIME_S,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Sender::Virtual(StreamMode::CharacterCounting) => "virtual-cc",
            Sender::Virtual(StreamMode::SendResponse) => "virtual-sr",
            Sender::VirtualAvr => "virtual-avr",
            Sender::Daemon => "daemon-cc",
            Sender::Plain(StreamMode::CharacterCounting) => "plain-cc",
            Sender::Plain(StreamMode::SendResponse) => "plain-sr",
        }
    }
}

/// One measured run.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamRow {
    pub case: String,
    pub sender: &'static str,
    pub lines: usize,
    pub bytes: usize,
    /// The mill's per-line processing time, ms.
    pub block_ms: f64,
    pub link_s: f64,
    pub motion_s: f64,
    pub wall_s: f64,
}

impl StreamRow {
    pub fn bound_s(&self) -> f64 {
        self.link_s.max(self.motion_s)
    }
    pub fn efficiency(&self) -> f64 {
        self.bound_s() / self.wall_s
    }
}

/// Lines, bytes as sent (stripped, newline included), link-limited and motion-limited time.
pub fn bounds(
    text: &str,
    machine: &Machine,
    baud: u32,
) -> Result<(usize, usize, f64, f64), String> {
    let program = PProgram::from_text(text).map_err(|e| e.to_string())?;
    let bytes: usize = program.lines.iter().map(|l| l.bytes.len()).sum();
    let steps: Vec<_> = read_program(text)
        .map_err(|e| e.to_string())?
        .into_iter()
        .map(|(_, s)| s)
        .collect();
    let link = bytes as f64 * 10.0 / f64::from(baud);
    Ok((
        program.lines.len(),
        bytes,
        link,
        estimate(&steps, [0.0; 3], machine),
    ))
}

fn machine_config(case: &Case, block_time: f64) -> Result<MachineConfig, StreamBenchError> {
    let mut cfg = MachineConfig {
        block_time: Some(block_time),
        ..MachineConfig::default()
    };
    for axis in 0..3u16 {
        for (id, v) in [(110 + axis, case.max_rate), (120 + axis, case.accel)] {
            cfg.settings.set(id, v).map_err(|e| StreamBenchError::Run {
                case: case.name.clone(),
                why: format!("${id}={v}: {e:?}"),
            })?;
        }
    }
    Ok(cfg)
}

fn spawn(port: &Path, case: &Case, baud: u32) -> Result<isomill_sim::SimHandle, StreamBenchError> {
    let mut cfg = SimConfig::new(port);
    cfg.baud = baud;
    cfg.time_scale = 1.0;
    cfg.machine = machine_config(case, DEFAULT_BLOCK_TIME_S)?;
    Ok(Sim::spawn(cfg)?.0)
}

fn secs(t: f64) -> Duration {
    Duration::from_secs_f64(t.max(0.0))
}

/// Simulated seconds of one job on a virtual cable: the protocol streamer and the in-memory
/// mill joined by two [`Wire`]s paced at the baud rate, time jumping from event to event.
/// No operating system in the loop, so this is the streamer's own efficiency: what the
/// real-time runs lose beyond it is scheduling, pty and wake-up latency. `block_time` is the
/// mill's per-line processing time (seconds).
pub fn via_virtual(
    text: &str,
    case: &Case,
    mode: StreamMode,
    block_time: f64,
    plan: &StreamPlan,
) -> Result<f64, StreamBenchError> {
    let err = |why: String| StreamBenchError::Run {
        case: case.name.clone(),
        why,
    };
    let mut m = isomill_sim::Machine::new(machine_config(case, block_time)?);
    m.poll_output();
    let (mut to_mill, mut to_host) = (Wire::new(plan.baud), Wire::new(plan.baud));
    let prog = PProgram::from_text(text).map_err(|e| err(e.to_string()))?;
    let cfg = StreamerConfig {
        mode,
        status_interval: Some(plan.status_poll),
        ..StreamerConfig::default()
    };
    let mut s = Streamer::new(prog, cfg).map_err(|e| err(e.to_string()))?;
    let mut t = 0.0f64;
    s.start(secs(t));
    let mut arrived: Vec<(u8, f64)> = Vec::new();
    let mut back: Vec<u8> = Vec::new();
    for _ in 0..100_000_000u64 {
        arrived.clear();
        to_mill.receive_timed(t, &mut arrived);
        for &(b, at) in &arrived {
            m.handle_bytes(&[b], at);
            to_host.send(&m.poll_output(), at);
        }
        m.advance(t);
        to_host.send(&m.poll_output(), t);
        back.clear();
        to_host.receive(t, &mut back);
        if !back.is_empty() {
            s.handle_bytes(&back, secs(t));
        }
        s.handle_timeout(secs(t));
        while let Some(ev) = s.poll_event() {
            match ev {
                Event::ProgramComplete => return Ok(t),
                Event::LineRejected { line, code } => {
                    return Err(err(format!("virtual: line {line}: error:{code}")))
                }
                Event::Alarm { code } => return Err(err(format!("virtual: ALARM:{code}"))),
                Event::Halted(h) => return Err(err(format!("virtual: halted: {h:?}"))),
                _ => {}
            }
        }
        // What the answers just freed goes out now, not at the next event.
        while let Some(b) = s.poll_transmit() {
            to_mill.send(&b, t);
        }
        let next = [
            to_mill.next_arrival(),
            to_host.next_arrival(),
            m.next_event(),
            s.poll_timeout().map(|d| d.as_secs_f64()),
        ]
        .into_iter()
        .flatten()
        .fold(f64::INFINITY, f64::min);
        if !next.is_finite() || t > 3600.0 {
            return Err(err(format!("virtual: stalled at {t:.3} s")));
        }
        // Time only moves forward; an event already due is handled on the next pass.
        t = next.max(t);
    }
    Err(err(format!("virtual: no end after {t:.3} s")))
}

/// Wall seconds of one job through the daemon's serial link, from `start_stream` to `Done`.
fn via_daemon(port: &Path, text: &str, plan: &StreamPlan) -> Result<f64, String> {
    let rt = tokio::runtime::Runtime::new().map_err(|e| format!("tokio runtime: {e}"))?;
    rt.block_on(async {
        let timing = Timing {
            status_poll: plan.status_poll,
            banner_timeout: Duration::from_secs(3),
            watchdog: Duration::from_secs(30),
            dead_after_polls: 40,
            reconnect_min: Duration::from_millis(100),
            reconnect_max: Duration::from_secs(1),
            link_wait: Duration::from_secs(10),
        };
        let link = Arc::new(SerialLink::spawn(
            SerialSettings {
                port: port.to_path_buf(),
                baud: plan.baud,
            },
            MachineSettings {
                travel_mm: [200.0; 3],
                safe_z_mm: 1.0,
                require_soft_limits: false,
            },
            timing,
        ));
        let mut st = link.status();
        let ready = async {
            while !(st.borrow().connected
                && st.borrow().state == Some(isomill_protocol::MachineState::Idle))
            {
                if st.changed().await.is_err() {
                    return false;
                }
            }
            true
        };
        match tokio::time::timeout(Duration::from_secs(10), ready).await {
            Ok(true) => {}
            _ => return Err("the daemon's link never reached Idle".to_string()),
        }
        let lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i as u64 + 1, l.to_string()))
            .collect();
        let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
        let t0 = Instant::now();
        link.start_stream(
            1,
            Program {
                lines,
                total: text.lines().count() as u64,
                done_before: 0,
                watch: None,
            },
            tx,
        )
        .map_err(|e| e.to_string())?;
        while let Some(ev) = rx.recv().await {
            match ev {
                StreamEvent::Done => return Ok(t0.elapsed().as_secs_f64()),
                StreamEvent::Progress { .. } => {}
                other => return Err(format!("{other:?}")),
            }
        }
        Err("the stream ended without Done".to_string())
    })
}

/// Wall seconds of one job through the protocol streamer in a blocking loop.
fn via_plain(port: &Path, text: &str, mode: StreamMode, plan: &StreamPlan) -> Result<f64, String> {
    let mut port = serialport::new(port.to_string_lossy(), plan.baud)
        .timeout(Duration::from_millis(1))
        .open_native()
        .map_err(|e| format!("{}: {e}", port.display()))?;
    // Wait out the banner (and the one a reset on open may add).
    let mut buf = [0u8; 1024];
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(500) {
        let _ = port.read(&mut buf);
    }
    let prog = PProgram::from_text(text).map_err(|e| e.to_string())?;
    let cfg = StreamerConfig {
        mode,
        status_interval: Some(plan.status_poll),
        ..StreamerConfig::default()
    };
    let mut s = Streamer::new(prog, cfg).map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    s.start(t0.elapsed());
    loop {
        while let Some(b) = s.poll_transmit() {
            port.write_all(&b).map_err(|e| format!("write: {e}"))?;
        }
        match port.read(&mut buf) {
            Ok(n) => s.handle_bytes(&buf[..n], t0.elapsed()),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => return Err(format!("read: {e}")),
        }
        s.handle_timeout(t0.elapsed());
        while let Some(ev) = s.poll_event() {
            match ev {
                Event::ProgramComplete => return Ok(t0.elapsed().as_secs_f64()),
                Event::LineRejected { line, code } => {
                    return Err(format!("line {line}: error:{code}"))
                }
                Event::Alarm { code } => return Err(format!("ALARM:{code}")),
                Event::Halted(h) => return Err(format!("halted: {h:?}")),
                _ => {}
            }
        }
        if t0.elapsed() > Duration::from_secs(120) {
            return Err("not complete within 120 s".into());
        }
    }
}

/// Runs every case with every sender; writes `stream.csv` into `out`; returns the rows and
/// a printable table.
pub fn run(
    plan: &StreamPlan,
    out: &Path,
    log: &mut dyn std::io::Write,
) -> Result<(Vec<StreamRow>, String), StreamBenchError> {
    std::fs::create_dir_all(out).map_err(|source| StreamBenchError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let mut rows = Vec::new();
    for case in &plan.cases {
        let text = case.program();
        let err = |why: String| StreamBenchError::Run {
            case: case.name.clone(),
            why,
        };
        let (lines, bytes, link_s, motion_s) =
            bounds(&text, &case.machine(), plan.baud).map_err(err)?;
        for sender in [
            Sender::Virtual(StreamMode::CharacterCounting),
            Sender::Virtual(StreamMode::SendResponse),
            Sender::VirtualAvr,
            Sender::Daemon,
            Sender::Plain(StreamMode::CharacterCounting),
            Sender::Plain(StreamMode::SendResponse),
        ] {
            let wall_s = match sender {
                Sender::Virtual(mode) => via_virtual(&text, case, mode, 0.0, plan)?,
                Sender::VirtualAvr => via_virtual(
                    &text,
                    case,
                    StreamMode::CharacterCounting,
                    sender.block_time(),
                    plan,
                )?,
                _ => {
                    // A fresh mill for every run, published next to the results.
                    let port = out.join(format!("mill-{}.pty", rows.len()));
                    let _sim = spawn(&port, case, plan.baud)?;
                    match sender {
                        Sender::Plain(mode) => via_plain(&port, &text, mode, plan),
                        _ => via_daemon(&port, &text, plan),
                    }
                    .map_err(|why| err(format!("{}: {why}", sender.name())))?
                }
            };
            let row = StreamRow {
                case: case.name.clone(),
                sender: sender.name(),
                lines,
                bytes,
                block_ms: sender.block_time() * 1000.0,
                link_s,
                motion_s,
                wall_s,
            };
            let _ = writeln!(
                log,
                "{}: {} {:.3} s, efficiency {:.3}",
                row.case,
                row.sender,
                row.wall_s,
                row.efficiency()
            );
            rows.push(row);
        }
    }
    let table = table(&rows)?;
    table.write(&out.join("stream.csv"))?;
    Ok((rows.clone(), summary(&rows, plan)))
}

fn table(rows: &[StreamRow]) -> Result<Table, StreamBenchError> {
    let mut t = Table::new(
        "stream",
        &[
            "case",
            "sender",
            "lines",
            "bytes",
            "block_ms",
            "link_s",
            "motion_s",
            "bound_s",
            "wall_s",
            "efficiency",
        ],
    );
    for r in rows {
        t.push(vec![
            r.case.clone(),
            r.sender.to_string(),
            r.lines.to_string(),
            r.bytes.to_string(),
            num(r.block_ms, 3),
            num(r.link_s, 5),
            num(r.motion_s, 5),
            num(r.bound_s(), 5),
            num(r.wall_s, 5),
            num(r.efficiency(), 4),
        ])?;
    }
    Ok(t)
}

/// The printed table.
pub fn summary(rows: &[StreamRow], plan: &StreamPlan) -> String {
    let mut s = format!(
        "streaming efficiency, {} baud, real time, status every {} ms\n",
        plan.baud,
        plan.status_poll.as_millis()
    );
    s.push_str(&format!(
        "{:<15} {:<11} {:>6} {:>7} {:>8} {:>8} {:>8} {:>8} {:>6}\n",
        "case", "sender", "lines", "bytes", "block ms", "link s", "motion s", "wall s", "eff"
    ));
    for r in rows {
        s.push_str(&format!(
            "{:<15} {:<11} {:>6} {:>7} {:>8.1} {:>8.3} {:>8.3} {:>8.3} {:>6.3}\n",
            r.case,
            r.sender,
            r.lines,
            r.bytes,
            r.block_ms,
            r.link_s,
            r.motion_s,
            r.wall_s,
            r.efficiency()
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_cases_are_what_they_claim() {
        // The link-limited case needs more link time than motion time, and the other way
        // round; this checks the plan, not a timing.
        let p = StreamPlan::full();
        for c in &p.cases {
            let (lines, bytes, link, motion) = bounds(&c.program(), &c.machine(), p.baud).unwrap();
            assert_eq!(lines, 3 + c.rows * c.per_row);
            assert!(bytes > lines * 10);
            if c.name == "link-limited" {
                assert!(
                    link > motion * 1.2,
                    "{}: link {link} motion {motion}",
                    c.name
                );
            } else {
                assert!(
                    motion > link * 1.2,
                    "{}: link {link} motion {motion}",
                    c.name
                );
            }
        }
    }

    /// On the virtual cable (simulated time, deterministic) nothing beats either bound,
    /// and character counting beats send-response when the link is the limit.
    #[test]
    fn virtual_runs_respect_both_bounds() {
        let p = StreamPlan::full();
        let mut c = p.cases[0].clone();
        c.rows = 2;
        c.per_row = 150;
        let text = c.program();
        let (_, _, link, motion) = bounds(&text, &c.machine(), p.baud).unwrap();
        let cc = via_virtual(&text, &c, StreamMode::CharacterCounting, 0.0, &p).unwrap();
        let sr = via_virtual(&text, &c, StreamMode::SendResponse, 0.0, &p).unwrap();
        assert!(
            cc >= link && cc >= motion,
            "cc {cc} link {link} motion {motion}"
        );
        assert!(sr > cc * 1.05, "sr {sr} cc {cc}");
        // Motion-limited: the mill's time is the estimate, the sender adds little.
        let mut c = p.cases[2].clone();
        c.rows = 1;
        c.per_row = 40;
        let text = c.program();
        let (_, _, link, motion) = bounds(&text, &c.machine(), p.baud).unwrap();
        assert!(motion > 10.0 * link);
        let cc = via_virtual(&text, &c, StreamMode::CharacterCounting, 0.0, &p).unwrap();
        assert!(cc >= motion, "cc {cc} motion {motion}");
    }

    /// With GRBL's per-line time on, short lines are paced by the AVR: a line at most every
    /// 4 ms, however fast the link and the planner would go.
    #[test]
    fn virtual_runs_with_the_avr_block_time_are_paced_by_it() {
        let p = StreamPlan::full();
        let mut c = p.cases[0].clone();
        c.rows = 1;
        c.per_row = 200;
        let text = c.program();
        let (lines, _, link, motion) = bounds(&text, &c.machine(), p.baud).unwrap();
        let cc = via_virtual(&text, &c, StreamMode::CharacterCounting, 0.0, &p).unwrap();
        let avr = via_virtual(
            &text,
            &c,
            StreamMode::CharacterCounting,
            DEFAULT_BLOCK_TIME_S,
            &p,
        )
        .unwrap();
        let parse = lines as f64 * DEFAULT_BLOCK_TIME_S;
        assert!(parse > link.max(motion), "the case is parse-limited");
        assert!(avr >= parse, "avr {avr} parse {parse}");
        assert!(avr > cc * 1.2, "avr {avr} cc {cc}");
    }

    #[test]
    fn efficiency_is_the_bound_over_the_wall_time() {
        let r = StreamRow {
            case: "c".into(),
            sender: "s",
            lines: 1,
            bytes: 1,
            block_ms: 4.0,
            link_s: 2.0,
            motion_s: 3.0,
            wall_s: 4.0,
        };
        assert_eq!(r.bound_s(), 3.0);
        assert_eq!(r.efficiency(), 0.75);
        let t = table(&[r]).unwrap();
        assert_eq!(t.rows()[0][9], "0.75");
    }
}
