//! Stopping and timed transitions: a hold or cancel deferred by GRBL's prepared stepper
//! segments, the firmware's pause after an abort, and the times the main loop must wake
//! up at without new input.

use crate::machine::Machine;
use crate::pending::Step;

/// GRBL's stepper segment: `1/ACCELERATION_TICKS_PER_SECOND` (100 per second).
pub const SEGMENT_S: f64 = 0.01;
/// Prepared segments queued behind the executing one (`SEGMENT_BUFFER_SIZE` 6, one slot
/// always free).
pub const QUEUED_SEGMENTS: usize = 4;
/// How long the real firmware is silent after `ALARM:3` before it re-initialises.
pub const ABORT_PAUSE_S: f64 = 0.5;

impl Machine {
    /// The end of the pause after an abort: buffers cleared, banner.
    pub(crate) fn finish_abort(&mut self) {
        self.abort_until = None;
        self.rx.clear();
        self.asm.reset();
        self.status_requested = false;
        self.boot();
    }

    /// Stop the motion as GRBL's stepper does: the segments already prepared (the one
    /// executing and [`QUEUED_SEGMENTS`] more of [`SEGMENT_S`]) run as planned, the
    /// deceleration starts after them.
    pub(crate) fn begin_stop(&mut self) {
        if self.planner.stopped() {
            self.planner.start_hold();
            return;
        }
        let into = (self.now - self.cycle_t0).rem_euclid(SEGMENT_S);
        let at = self.now + (SEGMENT_S - into) + QUEUED_SEGMENTS as f64 * SEGMENT_S;
        self.hold_at = Some(self.hold_at.map_or(at, |h: f64| h.min(at)));
    }

    /// Timed transitions due by now: a deferred stop, the end of an abort pause, the end
    /// of a door restore.
    pub(crate) fn fire_timers(&mut self) {
        if self.hold_at.is_some_and(|t| t <= self.now + 1e-12) {
            self.hold_at = None;
            if !self.planner.is_empty() {
                self.planner.start_hold();
            }
        }
        if self.abort_until.is_some_and(|t| t <= self.now + 1e-12) {
            self.finish_abort();
        }
        if self
            .door_restore_until
            .is_some_and(|t| t <= self.now + 1e-12)
        {
            self.finish_door_restore();
        }
        if self.door_close_at.is_some_and(|t| t <= self.now + 1e-12) {
            self.door_close_at = None;
            let mut pins = self.pins;
            pins.door_open = false;
            self.apply_pins(pins);
        }
    }

    /// Times at which something is due without new input (besides motion).
    pub(crate) fn timers(&self) -> impl Iterator<Item = f64> + '_ {
        let step = self.pending.as_ref().and_then(|p| match p.steps.front() {
            Some(
                Step::Dwell { until: Some(u), .. }
                | Step::Until(u)
                | Step::Eeprom { until: Some(u) },
            ) => Some(*u),
            _ => None,
        });
        [
            step,
            self.hold_at,
            self.abort_until,
            self.door_restore_until,
            self.door_close_at,
        ]
        .into_iter()
        .flatten()
    }
}
