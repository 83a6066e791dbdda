//! The safety door, as GRBL 1.1h handles it: 0x84 (or a door switch opening, in builds with
//! the `+` option) prints `[MSG:Check Door]` and stops the motion like a feed hold; once
//! stopped the spindle and coolant are switched off. `~` resumes only with the door closed:
//! the spindle and coolant come back first, with GRBL's power-up delays, then the motion.
//! Without a door pin the door always reads closed, so 0x84 leads to `Door:0` at once.

use crate::machine::{Machine, State};
use crate::report;

/// GRBL's `SAFETY_DOOR_SPINDLE_DELAY`: spindle spin-up before resuming, seconds.
pub const SPINDLE_RESTORE_S: f64 = 4.0;
/// GRBL's `SAFETY_DOOR_COOLANT_DELAY`, seconds.
pub const COOLANT_RESTORE_S: f64 = 1.0;

impl Machine {
    /// The door input reads open (only a build with a door pin has one).
    pub(crate) fn door_ajar(&self) -> bool {
        self.options.door_pin() && self.pins.door_open
    }

    /// 0x84 or the door switch opening.
    pub(crate) fn door_event(&mut self) {
        match self.state {
            State::Alarm | State::Check => return,
            State::Home => {
                self.raise_alarm(7);
                return;
            }
            _ => {}
        }
        self.push_line(&report::msg("Check Door"));
        match self.state {
            State::Sleep => {}
            State::Jog => {
                // The jog is cancelled first; the door state follows.
                self.door_after_jog = true;
                if !self.jog_cancel {
                    self.jog_cancel = true;
                    self.begin_stop();
                }
            }
            _ => {
                self.door_restore_until = None;
                self.state = State::Door;
                if !self.planner.holding() && self.hold_at.is_none() {
                    self.begin_stop();
                }
                if self.planner.stopped() && self.hold_at.is_none() {
                    self.door_stopped();
                }
            }
        }
    }

    /// The motion has stopped in the door state: spindle and coolant off.
    pub(crate) fn door_stopped(&mut self) {
        if !self.suspend_off && self.door_restore_until.is_none() {
            self.suspend_off = true;
            self.update_rpm();
            // `spindle_set_state` and `coolant_set_state` put `Ov:`/`A:` in the next report.
            self.counters.ovr = 0;
        }
    }

    /// `~` in the door state: restore (if stopped and the door is closed), then resume.
    pub(crate) fn door_resume(&mut self) {
        if !self.suspend_off || self.door_ajar() || self.door_restore_until.is_some() {
            return;
        }
        self.suspend_off = false;
        self.update_rpm();
        let spindle = self.modal.spindle != isomill_protocol::Spindle::Off;
        let coolant = self.modal.coolant.flood || self.modal.coolant.mist;
        if spindle || coolant {
            self.counters.ovr = 0;
        }
        let wait = if spindle { SPINDLE_RESTORE_S } else { 0.0 }
            + if coolant { COOLANT_RESTORE_S } else { 0.0 };
        if wait > 0.0 {
            self.door_restore_until = Some(self.now + wait);
        } else {
            self.finish_door_restore();
        }
    }

    /// The restore delays are over: the motion resumes.
    pub(crate) fn finish_door_restore(&mut self) {
        self.door_restore_until = None;
        self.resume_motion();
    }

    /// The `N` of a status report's `Door:N`.
    pub(crate) fn door_phase(&self) -> u8 {
        if self.door_restore_until.is_some() {
            3
        } else if !self.suspend_off {
            2
        } else if self.door_ajar() {
            1
        } else {
            0
        }
    }
}
