//! The in-memory GRBL 1.1h core: the receive interrupt (realtime bytes, RX buffer), the
//! main loop (lines, one at a time, with `ok` withheld while the planner is full), states,
//! realtime commands, soft reset and status reports. No I/O: bytes in, bytes out, time
//! passed in (simulated seconds).
//!
//! `handle_bytes(bytes, now)` is the RX interrupt followed by the main loop, `advance(now)`
//! runs motion and the main loop up to `now`, `poll_output()` takes what the mill sent.
//! As in GRBL, a hold or the safety door suspends the main loop (lines wait, unanswered,
//! until `~`), and so does the firmware's re-initialisation after an abort; stopping
//! and the other timed transitions are in [`crate::timers`], the door in [`crate::door`].

use std::collections::VecDeque;

use isomill_protocol::{classify_rx_byte, LineAssembler, ModalState, Offsets, Realtime, RxByte};

use crate::cut::{CutStats, Cutter};
use crate::faults::{FaultEvent, FaultSpec, Faults, LineFault};
use crate::link::RxBuffer;
use crate::options::BuildOptions;
pub(crate) use crate::pending::{Pending, PendingMove, Step};
use crate::pins::Pins;
use crate::planner::{Piece, Planner};
pub use crate::timers::{ABORT_PAUSE_S, QUEUED_SEGMENTS, SEGMENT_S};

/// GRBL's time to parse and plan a line on a 16 MHz AVR (3 to 5 ms), seconds.
pub const DEFAULT_BLOCK_TIME_S: f64 = 0.004;
use crate::report::{self, RefreshCounters};
use crate::settings::Settings;
use crate::stock::{HeightField, StockBox};
use crate::tool::Tool;

/// GRBL's machine states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Idle,
    Run,
    /// Feed hold (or M0): decelerating (`Hold:1`) or stopped (`Hold:0`).
    Hold,
    Jog,
    Home,
    Alarm,
    Check,
    Sleep,
    /// Safety door: stopping (`Door:2`), stopped with the door open (`Door:1`) or closed
    /// (`Door:0`), restoring the spindle and coolant (`Door:3`).
    Door,
}

/// What the server must do for the mill (faults that act on the port).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MachineEvent {
    /// Close the port, come back after this many (simulated) seconds.
    Disconnect(f64),
}

/// How the mill is set up.
#[derive(Debug, Clone)]
pub struct MachineConfig {
    pub settings: Settings,
    pub tool: Tool,
    pub stock: Option<StockBox>,
    /// Height-field cell size, mm.
    pub cell: f64,
    pub faults: FaultSpec,
    /// The build's `$I` options (GRBL's default build: `V`).
    pub options: BuildOptions,
    /// The switches wired to the mill (all open by default).
    pub pins: Pins,
    /// GRBL's time to parse and plan one G-code line on the AVR, seconds; `None` is
    /// [`DEFAULT_BLOCK_TIME_S`] on the pseudo-terminal at a real clock and nothing in fast
    /// mode or in memory (where only motion takes time).
    pub block_time: Option<f64>,
}

impl Default for MachineConfig {
    fn default() -> Self {
        MachineConfig {
            settings: Settings::default(),
            tool: Tool::Ball { d: 6.0 },
            stock: None,
            cell: 0.05,
            faults: FaultSpec::default(),
            options: BuildOptions::default(),
            pins: Pins::default(),
            block_time: None,
        }
    }
}

/// The simulated GRBL.
#[derive(Debug)]
pub struct Machine {
    pub(crate) settings: Settings,
    pub(crate) defaults: Settings,
    pub(crate) rx: RxBuffer,
    pub(crate) asm: LineAssembler,
    pub(crate) out: VecDeque<(f64, Vec<u8>)>,
    pub(crate) now: f64,
    pub(crate) state: State,
    /// A hard or soft limit alarm: nothing but reset is served.
    pub(crate) critical: bool,
    pub(crate) modal: ModalState,
    pub(crate) offsets: Offsets,
    /// The parser's idea of the position (GRBL's `gc_state.position`), machine mm.
    pub(crate) parser_pos: [f64; 3],
    pub(crate) planner: Planner,
    pub(crate) pending: Option<Pending>,
    pub(crate) status_requested: bool,
    pub(crate) counters: RefreshCounters,
    pub(crate) spindle_ovr: u8,
    pub(crate) spindle_stopped: bool,
    pub(crate) rpm: f64,
    pub(crate) lines: u64,
    pub(crate) faults: Faults,
    pub(crate) cutter: Option<Cutter>,
    pub(crate) probe: ([f64; 3], bool),
    pub(crate) startup: [String; 2],
    pub(crate) build_info: String,
    pub(crate) events: Vec<MachineEvent>,
    pub(crate) stalled: Option<f64>,
    /// Jog cancel in progress (flush when stopped).
    pub(crate) jog_cancel: bool,
    /// Scratch buffer for executed pieces.
    pub(crate) pieces: Vec<Piece>,
    /// Interrupts are off for an EEPROM write until then: arriving bytes are lost.
    pub(crate) eeprom_until: f64,
    /// Bytes lost to EEPROM writes.
    pub(crate) eeprom_lost: u64,
    /// Decelerating before a soft-limit alarm.
    pub(crate) soft_limit_pending: bool,
    /// What a `$C` / `$RST` / `$SLP` does after its `ok`.
    pub(crate) after_response: Option<crate::exec::AfterResponse>,
    pub(crate) options: BuildOptions,
    pub(crate) pins: Pins,
    /// Seconds the main loop spends on each G-code line.
    pub(crate) block_time: f64,
    /// A hold or cancel waiting for the stepper's prepared segments to run out.
    pub(crate) hold_at: Option<f64>,
    /// When the stepper last started from rest (its 10 ms segments count from there).
    pub(crate) cycle_t0: f64,
    /// After `ALARM:3`: the firmware re-initialises then; bytes arriving before are lost.
    pub(crate) abort_until: Option<f64>,
    /// Bytes lost while the firmware re-initialised after an abort.
    pub(crate) abort_lost: u64,
    /// A suspend (safety door) has switched the spindle and coolant off.
    pub(crate) suspend_off: bool,
    /// The door was opened during a jog: the door state follows the cancel.
    pub(crate) door_after_jog: bool,
    /// The spindle and coolant restore after a door: resume then.
    pub(crate) door_restore_until: Option<f64>,
    /// A door opened by a fault closes then.
    pub(crate) door_close_at: Option<f64>,
}

impl Machine {
    /// Power up: banner, settings, empty stock.
    pub fn new(cfg: MachineConfig) -> Self {
        let cutter = cfg
            .stock
            .as_ref()
            .map(|b| Cutter::new(b, cfg.cell, cfg.tool));
        let state = if cfg.settings.homing() {
            State::Alarm
        } else {
            State::Idle
        };
        let mut m = Machine {
            defaults: Settings::default(),
            settings: cfg.settings,
            rx: RxBuffer::default(),
            asm: LineAssembler::new(),
            out: VecDeque::new(),
            now: 0.0,
            state,
            critical: false,
            modal: ModalState::default(),
            offsets: Offsets::default(),
            parser_pos: [0.0; 3],
            planner: Planner::new([0.0; 3]),
            pending: None,
            status_requested: false,
            counters: RefreshCounters::default(),
            spindle_ovr: 100,
            spindle_stopped: false,
            rpm: 0.0,
            lines: 0,
            faults: Faults::new(cfg.faults),
            cutter,
            probe: ([0.0; 3], false),
            startup: [String::new(), String::new()],
            build_info: String::new(),
            events: Vec::new(),
            stalled: None,
            jog_cancel: false,
            pieces: Vec::new(),
            after_response: None,
            soft_limit_pending: false,
            eeprom_until: f64::NEG_INFINITY,
            eeprom_lost: 0,
            options: cfg.options,
            pins: cfg.pins,
            block_time: cfg.block_time.unwrap_or(0.0).max(0.0),
            hold_at: None,
            cycle_t0: 0.0,
            abort_until: None,
            abort_lost: 0,
            suspend_off: false,
            door_after_jog: false,
            door_restore_until: None,
            door_close_at: None,
        };
        m.boot();
        m
    }

    /// Banner and start-up lines, as after power-up or reset.
    pub(crate) fn boot(&mut self) {
        self.push_raw(report::BANNER.as_bytes().to_vec());
        if matches!(self.state, State::Alarm | State::Sleep) {
            self.state = State::Alarm;
            self.push_line(&report::msg("'$H'|'$X' to unlock"));
        } else {
            self.state = State::Idle;
            if self.door_ajar() {
                self.door_event();
            }
            for i in 0..2 {
                let line = self.startup[i].clone();
                if !line.is_empty() {
                    let r = self.exec_gcode_text(&line);
                    let status = match r {
                        Ok(()) => "ok".to_string(),
                        Err(c) => format!("error:{c}"),
                    };
                    self.push_line(&format!(">{line}:{status}"));
                }
            }
        }
    }

    // ---- output ----

    fn push_raw(&mut self, bytes: Vec<u8>) {
        let at = self.out.back().map_or(self.now, |b| b.0.max(self.now));
        self.out.push_back((at, bytes));
    }

    /// Queue a line (adds `\r\n`).
    pub(crate) fn push_line(&mut self, s: &str) {
        let mut v = Vec::with_capacity(s.len() + 2);
        v.extend_from_slice(s.as_bytes());
        v.extend_from_slice(b"\r\n");
        self.push_raw(v);
    }

    /// Queue a response (`ok` / `error:N`), delayed if a fault says so.
    pub(crate) fn push_response(&mut self, s: &str) {
        let delay = self.faults.spec.delay_ok;
        let mut v = s.as_bytes().to_vec();
        v.extend_from_slice(b"\r\n");
        let at = self
            .out
            .back()
            .map_or(self.now, |b| b.0.max(self.now))
            .max(self.now + delay);
        self.out.push_back((at, v));
    }

    /// Everything the mill has sent by now.
    pub fn poll_output(&mut self) -> Vec<u8> {
        let mut v = Vec::new();
        while let Some((at, _)) = self.out.front() {
            if *at > self.now + 1e-12 {
                break;
            }
            let (_, b) = self.out.pop_front().unwrap_or_default();
            if self.stalled.is_none() {
                v.extend_from_slice(&b);
            }
        }
        v
    }

    // ---- input ----

    /// Bytes arriving at `now`: realtime commands act at once, the rest go to the RX
    /// buffer (dropped when it is full); then the main loop runs.
    pub fn handle_bytes(&mut self, bytes: &[u8], now: f64) {
        self.advance(now);
        if let Some(until) = self.stalled {
            if now < until {
                return;
            }
            self.stalled = None;
        }
        for &b in bytes {
            if self.abort_until.is_some() {
                // The firmware is re-initialising: its buffers and flags are cleared then.
                self.abort_lost += 1;
                continue;
            }
            if self.now < self.eeprom_until {
                // The receive interrupt is blocked while EEPROM is written.
                self.eeprom_lost += 1;
                continue;
            }
            match classify_rx_byte(b) {
                RxByte::Realtime(Realtime::StatusQuery) => self.status_requested = true,
                RxByte::Realtime(Realtime::FeedHold) => self.feed_hold(),
                RxByte::Realtime(Realtime::CycleStart) => self.cycle_start(),
                RxByte::Realtime(Realtime::SoftReset) => self.soft_reset(),
                RxByte::Realtime(c) => self.realtime_ext(c),
                RxByte::Discarded => {}
                RxByte::Buffered(b) => {
                    // The firmware drains the buffer as fast as it can: bytes only pile
                    // up (and overflow) while the main loop is blocked.
                    self.rx.push(b);
                    if self.pending.is_none() {
                        self.main_loop();
                    }
                }
            }
        }
        self.main_loop();
        self.flush_status();
    }

    /// Ctrl-X: stop at once, flush everything, banner. Moving → ALARM:3.
    pub fn soft_reset(&mut self) {
        let moving = match self.state {
            State::Run | State::Jog | State::Home => true,
            State::Hold | State::Door => self.planner.speed() > 0.0,
            _ => false,
        };
        self.abort_until = None;
        self.hold_at = None;
        self.door_after_jog = false;
        self.door_restore_until = None;
        self.suspend_off = false;
        if let Some(p) = self.planner.flush() {
            self.cut(&p);
        }
        self.rx.clear();
        self.asm.reset();
        self.pending = None;
        self.jog_cancel = false;
        self.critical = false;
        self.soft_limit_pending = false;
        if moving {
            let alarm = if self.state == State::Home { 6 } else { 3 };
            self.push_line(&format!("ALARM:{alarm}"));
            self.state = State::Alarm;
        }
        if matches!(self.state, State::Check | State::Hold | State::Door) {
            self.state = State::Idle;
        }
        self.parser_pos = self.step_position();
        self.modal = ModalState::default();
        self.offsets.g92 = [0.0; 3];
        self.planner.feed_ovr = 100;
        self.planner.rapid_ovr = 100;
        self.spindle_ovr = 100;
        self.spindle_stopped = false;
        self.rpm = 0.0;
        self.counters = RefreshCounters::default();
        if moving {
            self.abort_until = Some(self.now + ABORT_PAUSE_S);
        } else {
            self.boot();
        }
    }

    /// The machine position in whole steps (`$100…$102`), as GRBL counts and reports it.
    pub fn step_position(&self) -> [f64; 3] {
        let p = self.planner.position();
        [0, 1, 2].map(|i| {
            let k = self.settings.steps_per_mm(i);
            if k > 0.0 {
                (p[i] * k).round() / k + 0.0
            } else {
                p[i]
            }
        })
    }

    /// A soft-limit violation: like GRBL, a running cycle first decelerates to a stop
    /// (position kept), then ALARM:2 locks the mill until reset. No more lines are read.
    pub(crate) fn soft_limit(&mut self) {
        self.critical = true;
        if self.planner.stopped() {
            self.critical = false;
            self.raise_alarm(2);
        } else {
            self.soft_limit_pending = true;
            self.begin_stop();
        }
    }

    /// A reboot (watchdog, brown-out): everything flushed, no alarm, power-up state.
    pub fn reboot(&mut self) {
        if let Some(p) = self.planner.flush() {
            self.cut(&p);
        }
        self.state = if self.settings.homing() {
            State::Alarm
        } else {
            State::Idle
        };
        self.soft_reset();
    }

    /// Raise an alarm (motion stops at once; hard and soft limits lock until reset).
    pub fn raise_alarm(&mut self, code: u8) {
        if let Some(p) = self.planner.flush() {
            self.cut(&p);
        }
        self.hold_at = None;
        self.pending = None;
        self.parser_pos = self.step_position();
        self.state = State::Alarm;
        self.push_line(&format!("ALARM:{code}"));
        if code == 1 || code == 2 {
            self.critical = true;
            self.push_line(&report::msg("Reset to continue"));
        }
    }

    fn cut(&mut self, p: &Piece) {
        if let Some(c) = &mut self.cutter {
            c.apply(p, self.now);
        }
    }

    // ---- the main loop ----

    /// Run motion and the main loop up to simulated time `now`.
    pub fn advance(&mut self, now: f64) {
        if now.partial_cmp(&self.now) != Some(std::cmp::Ordering::Greater) {
            self.fire_timers();
            self.update_motion_state();
            self.main_loop();
            self.flush_status();
            return;
        }
        let mut guard = 0u32;
        while self.now < now && guard < 1_000_000 {
            guard += 1;
            self.fire_timers();
            for n in self.faults.timed_alarms(self.now, self.lines) {
                self.raise_alarm(n);
            }
            self.main_loop();
            let mut horizon = now;
            if let Some(t) = self.faults.next_timed() {
                if t > self.now {
                    horizon = horizon.min(t);
                }
            }
            for t in self.timers() {
                if t > self.now {
                    horizon = horizon.min(t);
                }
            }
            let mut dt = horizon - self.now;
            if self.settings.hard_limits() && !self.planner.stopped() {
                // Limit switches are checked every simulated millisecond of motion.
                dt = dt.min(1e-3);
                horizon = self.now + dt;
            }
            let moving = !self.planner.stopped();
            let used = if moving {
                let mut pieces = std::mem::take(&mut self.pieces);
                let used = self.planner.step(dt, 1.0, &mut pieces);
                for p in pieces.drain(..) {
                    self.cut(&p);
                }
                self.pieces = pieces;
                used
            } else {
                dt
            };
            self.now = if used >= dt {
                horizon
            } else {
                self.now + used.max(0.0)
            };
            if moving && used <= 0.0 {
                // No progress possible (numerical corner): let time pass.
                self.now = horizon;
            }
            self.check_hard_limits();
            self.update_motion_state();
        }
        self.now = self.now.max(now);
        self.fire_timers();
        self.update_motion_state();
        self.main_loop();
        self.flush_status();
    }

    /// States that follow from motion: Run→Idle, hold completion, jog cancel.
    fn update_motion_state(&mut self) {
        let stopped = self.planner.stopped();
        if self.soft_limit_pending && stopped {
            self.soft_limit_pending = false;
            self.critical = false;
            self.raise_alarm(2);
        }
        if self.jog_cancel && stopped && self.hold_at.is_none() {
            self.jog_cancel = false;
            if let Some(p) = self.planner.flush() {
                self.cut(&p);
            }
            self.parser_pos = self.step_position();
            // A jog line still waiting for a block is dropped with the jog.
            if self.state == State::Jog {
                self.state = State::Idle;
            }
            if std::mem::take(&mut self.door_after_jog) {
                self.state = State::Door;
            }
        }
        if self.state == State::Door && stopped && self.hold_at.is_none() {
            self.door_stopped();
        }
        match self.state {
            State::Run if self.planner.is_empty() => self.state = State::Idle,
            State::Jog if self.planner.is_empty() && !self.pending_moves() => {
                self.state = State::Idle
            }
            _ => {}
        }
    }

    fn pending_moves(&self) -> bool {
        self.pending
            .as_ref()
            .is_some_and(|p| p.steps.iter().any(|s| matches!(s, Step::Moves(_))))
    }

    fn check_hard_limits(&mut self) {
        if !self.settings.hard_limits() || self.critical {
            return;
        }
        let p = self.planner.position();
        let out = (0..3).any(|i| p[i] > 1e-9 || p[i] < -self.settings.max_travel(i) - 1e-9);
        if out {
            self.raise_alarm(1);
        }
    }

    /// Take lines from the RX buffer while nothing blocks.
    pub(crate) fn main_loop(&mut self) {
        let mut guard = 0;
        loop {
            guard += 1;
            if guard > 100_000 {
                break;
            }
            // A hold, a jog cancel or the door suspends the main loop; so does the pause
            // after an abort.
            if self.critical
                || matches!(self.state, State::Sleep | State::Hold | State::Door)
                || self.jog_cancel
                || self.abort_until.is_some()
            {
                return;
            }
            if self.stalled.is_some() {
                return;
            }
            if self.pending.is_some() {
                self.run_pending();
                if self.pending.is_some() {
                    return;
                }
            }
            let Some(b) = self.rx.pop() else {
                return;
            };
            if let Some(line) = self.asm.push(b) {
                self.lines += 1;
                self.on_line(line);
            }
        }
    }

    fn on_line(&mut self, line: isomill_protocol::Preparsed) {
        let k = self.lines;
        let mut withhold = false;
        for f in self.faults.at_line(k, self.now) {
            match f {
                LineFault::Error(n) => {
                    self.push_response(&format!("error:{n}"));
                    return;
                }
                LineFault::Alarm(n) => self.raise_alarm(n),
                LineFault::WithholdOk => withhold = true,
                LineFault::Disconnect(d) => self.events.push(MachineEvent::Disconnect(d)),
                LineFault::Stall(d) => {
                    self.stalled = Some(d.map_or(f64::INFINITY, |d| self.now + d));
                    return;
                }
                LineFault::Door(close_after) => {
                    if self.options.door_pin() {
                        let mut pins = self.pins;
                        pins.door_open = true;
                        self.apply_pins(pins);
                        self.door_close_at = close_after.map(|d| self.now + d);
                    } else {
                        self.door_event();
                    }
                }
                LineFault::Reset => {
                    // A spontaneous reboot: the line is lost with the buffers.
                    self.reboot();
                    return;
                }
            }
        }
        if self.critical {
            return;
        }
        let result = if line.overflow {
            Err(11)
        } else if line.text.is_empty() {
            Ok(())
        } else if line.text.starts_with('$') {
            self.exec_system(&line.text)
        } else if matches!(self.state, State::Alarm | State::Jog) {
            Err(9)
        } else {
            self.exec_gcode_text(&line.text)
        };
        let response = match result {
            Ok(()) => "ok".to_string(),
            Err(crate::exec::SILENT) => return,
            Err(c) => format!("error:{c}"),
        };
        let response = (!withhold).then_some(response);
        let gcode = !line.overflow
            && !line.text.is_empty()
            && (!line.text.starts_with('$') || line.text.starts_with("$J="));
        if gcode && self.block_time > 0.0 {
            // The AVR's parse and plan time: the answer and the line's motion wait for it,
            // and the RX buffer fills meanwhile.
            let until = Step::Until(self.now + self.block_time);
            match &mut self.pending {
                Some(p) => p.steps.push_front(until),
                None => {
                    self.pending = Some(Pending {
                        steps: [until].into(),
                        response: None,
                    })
                }
            }
        }
        match &mut self.pending {
            Some(p) => p.response = response,
            None => {
                if let Some(r) = response {
                    self.push_response(&r);
                }
            }
        }
        if self.pending.is_some() {
            self.run_pending();
        }
        match self.after_response.take() {
            Some(crate::exec::AfterResponse::Reset) => self.soft_reset(),
            Some(crate::exec::AfterResponse::Sleep) => {
                self.push_line(&report::msg("Sleeping"));
                self.state = State::Sleep;
            }
            None => {}
        }
    }

    // ---- accessors ----

    /// Set the switches at `now`: a door opening acts like 0x84 (builds with `+`), a limit
    /// switch closing with `$21` on is a hard limit (ALARM:1).
    pub fn set_pins(&mut self, pins: Pins, now: f64) {
        self.advance(now);
        self.apply_pins(pins);
        self.main_loop();
        self.flush_status();
    }

    pub(crate) fn apply_pins(&mut self, pins: Pins) {
        let old = self.pins;
        self.pins = pins;
        if self.options.door_pin() && pins.door_open && !old.door_open {
            self.door_event();
        }
        let inv = self.settings.get(5).unwrap_or(0.0) != 0.0;
        let newly = pins.limits_triggered(inv) & !old.limits_triggered(inv);
        if self.settings.hard_limits() && newly != 0 && self.state != State::Alarm {
            self.raise_alarm(1);
        }
    }

    /// The switches as set.
    pub fn pins(&self) -> Pins {
        self.pins
    }
    /// The build options.
    pub fn options(&self) -> &BuildOptions {
        &self.options
    }
    /// Bytes lost while the firmware re-initialised after an abort (`ALARM:3`).
    pub fn abort_lost(&self) -> u64 {
        self.abort_lost
    }

    /// Present simulated time.
    pub fn now(&self) -> f64 {
        self.now
    }
    /// Present state.
    pub fn state(&self) -> State {
        self.state
    }
    /// Present machine position (mm).
    pub fn position(&self) -> [f64; 3] {
        self.planner.position()
    }
    /// Live settings.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }
    /// Lines taken from the RX buffer so far.
    pub fn lines_received(&self) -> u64 {
        self.lines
    }
    /// Bytes lost to RX overflow.
    pub fn rx_dropped(&self) -> u64 {
        self.rx.dropped()
    }
    /// Bytes lost because they arrived during an EEPROM write.
    pub fn eeprom_lost(&self) -> u64 {
        self.eeprom_lost
    }
    /// Free RX bytes.
    pub fn rx_free(&self) -> usize {
        self.rx.free()
    }
    /// The stock's surface, if there is a stock.
    pub fn stock(&self) -> Option<&HeightField> {
        self.cutter.as_ref().map(|c| &c.stock)
    }
    /// Cutting statistics, if there is a stock.
    pub fn cut_stats(&self) -> Option<CutStats> {
        self.cutter.as_ref().map(|c| c.stats.clone())
    }
    /// Faults injected so far.
    pub fn fault_log(&self) -> &[FaultEvent] {
        &self.faults.log
    }
    /// Port actions the server must perform.
    pub fn take_events(&mut self) -> Vec<MachineEvent> {
        std::mem::take(&mut self.events)
    }
    /// A new sender connected: a stall ends with the connection.
    pub fn on_connect(&mut self) {
        self.stalled = None;
    }
    /// Faults on the wire (the server applies them to bytes).
    pub fn faults_mut(&mut self) -> &mut Faults {
        &mut self.faults
    }
    /// True while the mill has anything to do without new input.
    pub fn busy(&self) -> bool {
        !self.planner.stopped()
            || self
                .pending
                .as_ref()
                .is_some_and(|p| matches!(p.steps.front(), Some(Step::Dwell { .. })))
    }

    /// The next simulated time at which something happens without new input (fast mode
    /// jumps there): motion, a dwell, delayed output, a timed alarm.
    pub fn next_event(&self) -> Option<f64> {
        let mut t: Option<f64> = None;
        let mut take = |v: f64| t = Some(t.map_or(v, |u: f64| u.min(v)));
        if !self.planner.stopped() {
            if let Some(d) = self.planner.time_to_next_block_end() {
                take(self.now + d);
            }
        }
        for u in self.timers() {
            if u > self.now {
                take(u);
            }
        }
        if let Some(&(at, _)) = self.out.front() {
            if at > self.now {
                take(at);
            }
        }
        if let Some(a) = self.faults.next_timed() {
            if a > self.now {
                take(a);
            }
        }
        if let Some(s) = self.stalled {
            if s.is_finite() && s > self.now {
                take(s);
            }
        }
        t
    }
}
