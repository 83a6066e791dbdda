//! Realtime commands: feed hold, cycle start, overrides, jog cancel (acted on as the bytes
//! arrive, before the RX buffer).

use crate::machine::{Machine, State};
use crate::pending::Step;
use crate::report;

/// Realtime command bytes (picked off before the RX buffer).
pub mod rt {
    pub const STATUS: u8 = b'?';
    pub const HOLD: u8 = b'!';
    pub const START: u8 = b'~';
    pub const RESET: u8 = 0x18;
    pub const DOOR: u8 = 0x84;
    pub const JOG_CANCEL: u8 = 0x85;
    pub const FEED_100: u8 = 0x90;
    pub const FEED_P10: u8 = 0x91;
    pub const FEED_M10: u8 = 0x92;
    pub const FEED_P1: u8 = 0x93;
    pub const FEED_M1: u8 = 0x94;
    pub const RAPID_100: u8 = 0x95;
    pub const RAPID_50: u8 = 0x96;
    pub const RAPID_25: u8 = 0x97;
    pub const SPINDLE_100: u8 = 0x99;
    pub const SPINDLE_P10: u8 = 0x9A;
    pub const SPINDLE_M10: u8 = 0x9B;
    pub const SPINDLE_P1: u8 = 0x9C;
    pub const SPINDLE_M1: u8 = 0x9D;
    pub const SPINDLE_STOP: u8 = 0x9E;
    pub const FLOOD: u8 = 0xA0;
    pub const MIST: u8 = 0xA1;
}

impl Machine {
    pub(crate) fn realtime_ext(&mut self, b: u8) {
        let p = &mut self.planner;
        let (f0, r0, s0) = (p.feed_ovr, p.rapid_ovr, self.spindle_ovr);
        match b {
            rt::JOG_CANCEL if self.state == State::Jog && !self.jog_cancel => {
                self.jog_cancel = true;
                self.begin_stop();
            }
            rt::DOOR => self.door_event(),
            rt::FEED_100 => p.feed_ovr = 100,
            rt::FEED_P10 => p.feed_ovr = (p.feed_ovr + 10).min(200),
            rt::FEED_M10 => p.feed_ovr = p.feed_ovr.saturating_sub(10).max(10),
            rt::FEED_P1 => p.feed_ovr = (p.feed_ovr + 1).min(200),
            rt::FEED_M1 => p.feed_ovr = p.feed_ovr.saturating_sub(1).max(10),
            rt::RAPID_100 => p.rapid_ovr = 100,
            rt::RAPID_50 => p.rapid_ovr = 50,
            rt::RAPID_25 => p.rapid_ovr = 25,
            rt::SPINDLE_100 => self.spindle_ovr = 100,
            rt::SPINDLE_P10 => self.spindle_ovr = (self.spindle_ovr + 10).min(200),
            rt::SPINDLE_M10 => self.spindle_ovr = self.spindle_ovr.saturating_sub(10).max(10),
            rt::SPINDLE_P1 => self.spindle_ovr = (self.spindle_ovr + 1).min(200),
            rt::SPINDLE_M1 => self.spindle_ovr = self.spindle_ovr.saturating_sub(1).max(10),
            rt::SPINDLE_STOP if self.state == State::Hold && self.hold_complete() => {
                if self.spindle_stopped {
                    self.restore_spindle();
                } else if self.modal.spindle != isomill_protocol::Spindle::Off {
                    self.spindle_stopped = true;
                    self.update_rpm();
                    self.counters.ovr = 0;
                }
            }
            rt::FLOOD if matches!(self.state, State::Idle | State::Run | State::Hold) => {
                self.modal.coolant.flood = !self.modal.coolant.flood;
                self.counters.ovr = 0;
            }
            // Only a build with mist coolant (`M`) has this command.
            rt::MIST
                if self.options.mist()
                    && matches!(self.state, State::Idle | State::Run | State::Hold) =>
            {
                self.modal.coolant.mist = !self.modal.coolant.mist;
                self.counters.ovr = 0;
            }
            // Anything else ≥ 0x80 is ignored.
            _ => {}
        }
        let p = &self.planner;
        if (p.feed_ovr, p.rapid_ovr, self.spindle_ovr) != (f0, r0, s0) {
            self.counters.ovr = 0;
            self.planner.replan();
            self.update_rpm();
        }
    }

    pub(crate) fn feed_hold(&mut self) {
        match self.state {
            State::Run => {
                self.state = State::Hold;
                self.begin_stop();
            }
            State::Jog if !self.jog_cancel => {
                self.jog_cancel = true;
                self.begin_stop();
            }
            State::Idle => {
                self.state = State::Hold;
                self.planner.start_hold();
            }
            _ => {}
        }
    }

    /// A hold has come to a stop (no deceleration or prepared segments left).
    pub(crate) fn hold_complete(&self) -> bool {
        self.planner.speed() == 0.0 && self.hold_at.is_none()
    }

    /// The spindle stop override ends: GRBL says so and switches the spindle back on.
    fn restore_spindle(&mut self) {
        self.spindle_stopped = false;
        if self.modal.spindle != isomill_protocol::Spindle::Off {
            self.push_line(&report::msg("Restoring spindle"));
        }
        self.update_rpm();
        self.counters.ovr = 0;
    }

    pub(crate) fn cycle_start(&mut self) {
        if self.state == State::Door {
            self.door_resume();
            return;
        }
        if self.state != State::Hold || !self.hold_complete() {
            return;
        }
        // M0 waits in a hold: resume its line.
        if let Some(p) = &mut self.pending {
            if let Some(Step::Pause { armed: true }) = p.steps.front() {
                p.steps.pop_front();
            }
        }
        if self.spindle_stopped {
            self.restore_spindle();
        }
        self.planner.resume();
        self.cycle_t0 = self.now;
        self.state = if self.planner.is_empty() {
            State::Idle
        } else {
            State::Run
        };
    }
}
