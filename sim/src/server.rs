//! The mill on a pseudo-terminal: one thread serving one sender after another.
//!
//! Each loop: read the master, put the bytes on the RX wire (paced at the baud rate in
//! simulated time: 10 bits a byte), hand the bytes that have arrived to the machine, run
//! it to the present simulated time, and send its output back over the TX wire. In fast
//! mode (time scale 0) the wires are unpaced and time jumps to the mill's next event, so a
//! program runs as fast as the host allows. A new connection is a reset (as the DTR line
//! resets an Arduino): the sender sees the banner.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::clock::SimClock;
use crate::cut::CutStats;
use crate::faults::FaultEvent;
use crate::link::Wire;
use crate::machine::{Machine, MachineConfig, MachineEvent, State, DEFAULT_BLOCK_TIME_S};
use crate::pins::Pins;
use crate::pty::{PtyError, PtyMaster, PublishedLink, ReadOutcome};
use crate::stock::{HeightField, HeightFieldIoError};

/// How to run the simulated mill.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Where to publish the pty (a symlink).
    pub link: PathBuf,
    /// Serial speed for pacing (0: unpaced).
    pub baud: u32,
    /// Simulated seconds per wall second; 0 is fast mode.
    pub time_scale: f64,
    pub machine: MachineConfig,
    /// Write the cut surface here when the sim stops.
    pub cut_out: Option<PathBuf>,
    /// Stop after this many wall seconds idle, once at least one line was received.
    pub exit_when_idle: Option<f64>,
}

impl SimConfig {
    /// Defaults: 115 200 baud, real time, no stock.
    pub fn new(link: impl Into<PathBuf>) -> Self {
        SimConfig {
            link: link.into(),
            baud: 115_200,
            time_scale: 1.0,
            machine: MachineConfig::default(),
            cut_out: None,
            exit_when_idle: None,
        }
    }
}

/// Errors running the sim.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Pty(#[from] PtyError),
    #[error("pty I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    CutOut(#[from] HeightFieldIoError),
    #[error("the sim thread panicked")]
    Panicked,
}

struct Shared {
    machine: Mutex<Machine>,
    stop: AtomicBool,
    finished: AtomicBool,
    /// Path of the pty currently behind the link.
    pts: Mutex<PathBuf>,
    connections: Mutex<u64>,
}

/// A running sim. Dropping it stops the thread, writes the cut (if configured) and
/// removes the link.
pub struct SimHandle {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<(), SimError>>>,
    link: PathBuf,
}

/// The simulated mill as a thread.
pub struct Sim;

impl Sim {
    /// Create the pty, publish `config.link`, start serving. Returns the handle and the
    /// pty's path.
    pub fn spawn(config: SimConfig) -> Result<(SimHandle, PathBuf), SimError> {
        let master = PtyMaster::open()?;
        let pts = master.slave_path().to_path_buf();
        let published = PublishedLink::publish(&config.link, &pts)?;
        let mut machine = config.machine.clone();
        // GRBL's per-line time is on at a real clock; fast mode runs only the motion.
        let fast = SimClock::new(config.time_scale).is_fast();
        machine.block_time =
            Some(
                machine
                    .block_time
                    .unwrap_or(if fast { 0.0 } else { DEFAULT_BLOCK_TIME_S }),
            );
        let shared = Arc::new(Shared {
            machine: Mutex::new(Machine::new(machine)),
            stop: AtomicBool::new(false),
            finished: AtomicBool::new(false),
            pts: Mutex::new(pts.clone()),
            connections: Mutex::new(0),
        });
        let s2 = shared.clone();
        let link = config.link.clone();
        let thread = std::thread::Builder::new()
            .name("isomill-sim".into())
            .spawn(move || {
                let r = serve(&s2, master, published, &config);
                s2.finished.store(true, Ordering::SeqCst);
                r
            })?;
        Ok((
            SimHandle {
                shared,
                thread: Some(thread),
                link,
            },
            pts,
        ))
    }
}

fn lock(m: &Mutex<Machine>) -> MutexGuard<'_, Machine> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl SimHandle {
    /// The published link path.
    pub fn link(&self) -> &Path {
        &self.link
    }
    /// The pty behind the link now (changes after a simulated disconnect).
    pub fn pts(&self) -> PathBuf {
        self.shared
            .pts
            .lock()
            .map(|p| p.clone())
            .unwrap_or_default()
    }
    /// A copy of the cut surface (None without stock).
    pub fn stock(&self) -> Option<HeightField> {
        lock(&self.shared.machine).stock().cloned()
    }
    /// Cutting statistics (None without stock).
    pub fn stats(&self) -> Option<CutStats> {
        lock(&self.shared.machine).cut_stats()
    }
    /// Faults injected so far.
    pub fn fault_log(&self) -> Vec<FaultEvent> {
        lock(&self.shared.machine).fault_log().to_vec()
    }
    /// Bytes the mill lost to RX overflow.
    pub fn rx_dropped(&self) -> u64 {
        lock(&self.shared.machine).rx_dropped()
    }
    /// Bytes lost because they arrived during an EEPROM write.
    pub fn eeprom_lost(&self) -> u64 {
        lock(&self.shared.machine).eeprom_lost()
    }
    /// Lines the mill has taken from its RX buffer.
    pub fn lines_received(&self) -> u64 {
        lock(&self.shared.machine).lines_received()
    }
    /// Machine state and position.
    pub fn state(&self) -> (State, [f64; 3]) {
        let m = lock(&self.shared.machine);
        (m.state(), m.position())
    }
    /// Senders served so far.
    pub fn connections(&self) -> u64 {
        self.shared.connections.lock().map(|c| *c).unwrap_or(0)
    }
    /// The thread has ended (stop, idle exit or error).
    pub fn finished(&self) -> bool {
        self.shared.finished.load(Ordering::SeqCst)
    }
    /// Set the switches (door, limits, probe) now, as [`Machine::set_pins`].
    pub fn set_pins(&self, pins: Pins) {
        let mut m = lock(&self.shared.machine);
        let now = m.now();
        m.set_pins(pins, now);
    }
    /// Run a closure on the machine (tests, reports).
    pub fn with_machine<R>(&self, f: impl FnOnce(&mut Machine) -> R) -> R {
        f(&mut lock(&self.shared.machine))
    }
    /// Stop and wait; writes the cut if configured; the link is removed.
    pub fn stop(mut self) -> Result<(), SimError> {
        self.stop_inner()
    }
    fn stop_inner(&mut self) -> Result<(), SimError> {
        self.shared.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| SimError::Panicked)?,
            None => Ok(()),
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        let _ = self.stop_inner();
    }
}

/// Poll period while a sender is connected.
const TICK: Duration = Duration::from_millis(1);
/// Shortest sleep while bytes are on the wire.
const BATCH: Duration = Duration::from_micros(500);
/// Retry period while nobody has the slave open.
const NO_PEER_RETRY: Duration = Duration::from_millis(5);

fn serve(
    shared: &Shared,
    mut master: PtyMaster,
    mut published: PublishedLink,
    cfg: &SimConfig,
) -> Result<(), SimError> {
    let mut clock = SimClock::new(cfg.time_scale);
    let baud = if clock.is_fast() { 0 } else { cfg.baud };
    let mut rx_wire = Wire::new(baud);
    let mut tx_wire = Wire::new(baud);
    let mut connected = false;
    let mut unsent: Vec<u8> = Vec::new();
    let mut buf = vec![0u8; 4096];
    let mut arrived: Vec<(u8, f64)> = Vec::new();
    let mut chunk: Vec<u8> = Vec::new();
    let mut idle_since: Option<Instant> = None;
    let result = loop {
        if shared.stop.load(Ordering::SeqCst) {
            break Ok(());
        }
        let now = clock.now();
        // Read whatever the sender wrote.
        let outcome = match master.read(&mut buf) {
            Ok(o) => o,
            Err(e) => break Err(SimError::Io(e)),
        };
        match outcome {
            ReadOutcome::Data(n) => {
                if !connected {
                    connected = true;
                    on_connect(shared, now);
                }
                let mut m = lock(&shared.machine);
                let bytes = m.faults_mut().rx(&buf[..n], now);
                drop(m);
                rx_wire.send(&bytes, now);
            }
            ReadOutcome::NoPeer => {
                if connected {
                    connected = false;
                    rx_wire.clear();
                    tx_wire.clear();
                    unsent.clear();
                }
            }
            ReadOutcome::Empty => {
                if !connected {
                    connected = true;
                    on_connect(shared, now);
                }
            }
        }
        // Deliver, run, collect output. Bytes reach the mill at their own arrival times
        // (a line's answer leaves when its last byte came in, even if this loop woke late).
        let mut m = lock(&shared.machine);
        arrived.clear();
        rx_wire.receive_timed(now, &mut arrived);
        let mut start = 0;
        for i in 0..arrived.len() {
            let (b, t) = arrived[i];
            let last = i + 1 == arrived.len();
            if last || b == b'\n' || b == b'\r' || b == b'?' || b >= 0x80 || b == 0x18 {
                chunk.clear();
                chunk.extend(arrived[start..=i].iter().map(|&(b, _)| b));
                m.handle_bytes(&chunk, t);
                start = i + 1;
                let out = m.poll_output();
                if connected && !out.is_empty() {
                    let out = m.faults_mut().tx(&out, t);
                    tx_wire.send(&out, t);
                }
            }
        }
        m.advance(now);
        if clock.is_fast() {
            let mut n = 0;
            while n < 10_000 {
                let Some(t) = m.next_event() else { break };
                clock.jump_to(t);
                m.advance(clock.now());
                n += 1;
            }
        }
        let now = clock.now();
        let out = m.poll_output();
        if connected && !out.is_empty() {
            let out = m.faults_mut().tx(&out, now);
            tx_wire.send(&out, now);
        }
        let events = m.take_events();
        let idle = m.lines_received() > 0
            && !m.busy()
            && matches!(m.state(), State::Idle | State::Alarm | State::Check);
        let next_event = m.next_event();
        drop(m);
        tx_wire.receive(now, &mut unsent);
        if connected && !unsent.is_empty() {
            match master.write(&unsent) {
                Ok(k) => {
                    unsent.drain(..k);
                }
                Err(_) => unsent.clear(),
            }
        }
        for ev in events {
            match ev {
                MachineEvent::Disconnect(secs) => {
                    // Close the port, wait, come back on a fresh pty behind the same link.
                    drop(master);
                    connected = false;
                    rx_wire.clear();
                    tx_wire.clear();
                    unsent.clear();
                    let wait = if clock.is_fast() {
                        Duration::from_secs_f64(secs.min(60.0))
                    } else {
                        Duration::from_secs_f64((secs / cfg.time_scale).min(60.0))
                    };
                    std::thread::sleep(wait);
                    master = PtyMaster::open()?;
                    let pts = master.slave_path().to_path_buf();
                    published.repoint(&pts)?;
                    if let Ok(mut p) = shared.pts.lock() {
                        *p = pts;
                    }
                }
            }
        }
        // Exit when idle long enough.
        if let Some(secs) = cfg.exit_when_idle {
            if idle {
                let since = *idle_since.get_or_insert_with(Instant::now);
                if since.elapsed().as_secs_f64() >= secs {
                    break Ok(());
                }
            } else {
                idle_since = None;
            }
        }
        // Sleep until input or the next thing to do.
        if !connected {
            std::thread::sleep(NO_PEER_RETRY);
            continue;
        }
        let mut wait = TICK;
        if clock.is_fast() && next_event.is_some() {
            wait = Duration::ZERO;
        }
        // Wake for the next byte, but not more often than every 0.5 ms: bytes are
        // timestamped, so delivering them in small batches changes no answer's time.
        for t in [rx_wire.next_arrival(), tx_wire.next_arrival()]
            .into_iter()
            .flatten()
        {
            wait = wait.min(clock.wall_until(t).max(BATCH));
        }
        if !unsent.is_empty() {
            wait = wait.min(Duration::from_micros(200));
        }
        if wait > Duration::ZERO {
            master.wait_readable(wait);
        }
    };
    if let Some(path) = &cfg.cut_out {
        let m = lock(&shared.machine);
        if let Some(hf) = m.stock() {
            hf.write_exr(path)?;
        }
    }
    drop(published);
    result
}

fn on_connect(shared: &Shared, now: f64) {
    if let Ok(mut c) = shared.connections.lock() {
        *c += 1;
    }
    let mut m = lock(&shared.machine);
    m.advance(now);
    // What the mill said while nobody listened is gone.
    let _ = m.poll_output();
    m.on_connect();
    // Opening the port resets the board (DTR), so the sender sees a banner.
    m.soft_reset();
}
