//! Realtime commands: feed hold, cycle start, overrides, jog cancel (acted on as the bytes
//! arrive, before the RX buffer). The bytes are the protocol crate's [`Realtime`] table.

use isomill_protocol::Realtime;

use crate::machine::{Machine, State};
use crate::pending::Step;
use crate::report;

impl Machine {
    /// The commands beyond `?`, `!`, `~` and ctrl-x.
    pub(crate) fn realtime_ext(&mut self, c: Realtime) {
        let p = &mut self.planner;
        let (f0, r0, s0) = (p.feed_ovr, p.rapid_ovr, self.spindle_ovr);
        match c {
            Realtime::JogCancel if self.state == State::Jog && !self.jog_cancel => {
                self.jog_cancel = true;
                self.begin_stop();
            }
            Realtime::SafetyDoor => self.door_event(),
            Realtime::FeedOverrideReset => p.feed_ovr = 100,
            Realtime::FeedOverridePlus10 => p.feed_ovr = (p.feed_ovr + 10).min(200),
            Realtime::FeedOverrideMinus10 => p.feed_ovr = p.feed_ovr.saturating_sub(10).max(10),
            Realtime::FeedOverridePlus1 => p.feed_ovr = (p.feed_ovr + 1).min(200),
            Realtime::FeedOverrideMinus1 => p.feed_ovr = p.feed_ovr.saturating_sub(1).max(10),
            Realtime::RapidOverrideFull => p.rapid_ovr = 100,
            Realtime::RapidOverrideHalf => p.rapid_ovr = 50,
            Realtime::RapidOverrideQuarter => p.rapid_ovr = 25,
            Realtime::SpindleOverrideReset => self.spindle_ovr = 100,
            Realtime::SpindleOverridePlus10 => self.spindle_ovr = (self.spindle_ovr + 10).min(200),
            Realtime::SpindleOverrideMinus10 => {
                self.spindle_ovr = self.spindle_ovr.saturating_sub(10).max(10)
            }
            Realtime::SpindleOverridePlus1 => self.spindle_ovr = (self.spindle_ovr + 1).min(200),
            Realtime::SpindleOverrideMinus1 => {
                self.spindle_ovr = self.spindle_ovr.saturating_sub(1).max(10)
            }
            Realtime::SpindleStopToggle if self.state == State::Hold && self.hold_complete() => {
                if self.spindle_stopped {
                    self.restore_spindle();
                } else if self.modal.spindle != isomill_protocol::Spindle::Off {
                    self.spindle_stopped = true;
                    self.update_rpm();
                    self.counters.ovr = 0;
                }
            }
            Realtime::FloodToggle
                if matches!(self.state, State::Idle | State::Run | State::Hold) =>
            {
                self.modal.coolant.flood = !self.modal.coolant.flood;
                self.counters.ovr = 0;
            }
            // Only a build with mist coolant (`M`) has this command.
            Realtime::MistToggle
                if self.options.mist()
                    && matches!(self.state, State::Idle | State::Run | State::Hold) =>
            {
                self.modal.coolant.mist = !self.modal.coolant.mist;
                self.counters.ovr = 0;
            }
            // `?`, `!`, `~` and ctrl-x are handled with the RX bytes.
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
        self.resume_motion();
    }

    /// The planner runs again: Run, or Idle if it has nothing left.
    pub(crate) fn resume_motion(&mut self) {
        self.planner.resume();
        self.cycle_t0 = self.now;
        self.state = if self.planner.is_empty() {
            State::Idle
        } else {
            State::Run
        };
    }
}
