//! Status reports (`<State|MPos:…|…>`) with GRBL's WCO/Ov refresh counters.

use isomill_protocol::modal::MM_PER_INCH;
use isomill_protocol::{Accessories, MachineState, Position, Spindle, StatusReport};

use crate::machine::{Machine, State};
use crate::report;

impl Machine {
    pub(crate) fn flush_status(&mut self) {
        if self.status_requested {
            self.status_requested = false;
            let r = self.status_report();
            self.push_line(&r);
        }
    }

    /// The state of a status report.
    pub fn machine_state(&self) -> MachineState {
        match self.state {
            State::Idle => MachineState::Idle,
            State::Run => MachineState::Run,
            State::Hold => MachineState::Hold(u8::from(self.planner.speed() > 0.0)),
            State::Jog => MachineState::Jog,
            State::Home => MachineState::Home,
            State::Alarm => MachineState::Alarm,
            State::Check => MachineState::Check,
            State::Sleep => MachineState::Sleep,
            State::Door => MachineState::Door(self.door_phase()),
        }
    }

    /// Work coordinate offset (G5x + G92 + tool length on Z).
    pub fn wco(&self) -> [f64; 3] {
        let w = self.offsets.wcs[usize::from(self.modal.wcs).min(5)];
        let g = self.offsets.g92;
        [
            w[0] + g[0],
            w[1] + g[1],
            w[2] + g[2] + self.modal.tool_length_offset,
        ]
    }

    /// Build a status report (advancing GRBL's refresh counters), formatted by the protocol
    /// crate.
    pub fn status_report(&mut self) -> String {
        let inches = self.settings.report_inches();
        let unit = |v: [f64; 3]| v.map(|x| if inches { x / MM_PER_INCH } else { x });
        let mask = self.settings.status_mask();
        let pos = self.step_position();
        let wco = self.wco();
        let mut r = StatusReport::new(self.machine_state(), unit(pos));
        if mask & 1 == 0 {
            r.position = Position::Work(unit(std::array::from_fn(|a| pos[a] - wco[a])));
        }
        if mask & 2 != 0 {
            let narrow = |n: usize| u16::try_from(n).unwrap_or(u16::MAX);
            r.buffer = Some((narrow(self.planner.available()), narrow(self.rx.free())));
        }
        if self.options.line_numbers() {
            r.line = self.planner.front().and_then(|b| b.line).filter(|&n| n > 0);
        }
        let feed = if self.planner.is_empty() {
            0.0
        } else {
            self.planner.speed() * 60.0
        };
        r.feed = Some(if inches { feed / MM_PER_INCH } else { feed });
        r.spindle = Some(self.rpm);
        r.pins = Some(self.pins.report(
            self.settings.get(5).unwrap_or(0.0) != 0.0,
            self.settings.get(6).unwrap_or(0.0) != 0.0,
            self.options.door_pin(),
        ));
        let busy = matches!(
            self.state,
            State::Home | State::Run | State::Hold | State::Jog | State::Door
        );
        if self.counters.wco > 0 {
            self.counters.wco -= 1;
        } else {
            self.counters.wco = if busy {
                report::WCO_BUSY
            } else {
                report::WCO_IDLE
            } - 1;
            if self.counters.ovr == 0 {
                self.counters.ovr = 1;
            }
            r.wco = Some(unit(wco));
        }
        if self.counters.ovr > 0 {
            self.counters.ovr -= 1;
        } else {
            self.counters.ovr = if busy {
                report::OVR_BUSY
            } else {
                report::OVR_IDLE
            } - 1;
            let p = &self.planner;
            r.overrides = Some((p.feed_ovr, p.rapid_ovr, self.spindle_ovr));
            // `A:` shows the outputs, which a spindle stop or a door may have switched off.
            let (sp, c) = self.outputs();
            r.accessories = Some(Accessories {
                spindle_cw: sp == Spindle::Cw,
                spindle_ccw: sp == Spindle::Ccw,
                flood: c.flood,
                mist: c.mist,
            });
        }
        r.format(inches)
    }

    /// The spindle and coolant as the output pins have them.
    pub(crate) fn outputs(&self) -> (Spindle, isomill_protocol::Coolant) {
        let mut sp = self.modal.spindle;
        let mut c = self.modal.coolant;
        if self.spindle_stopped || self.suspend_off {
            sp = Spindle::Off;
        }
        if self.suspend_off {
            c = isomill_protocol::Coolant::default();
        }
        (sp, c)
    }

    /// An offset changed: the next report carries `WCO:`.
    pub(crate) fn wco_changed(&mut self) {
        self.counters.wco = 0;
    }

    /// Recompute the spindle speed GRBL reports (override applied, clamped to `$30`/`$31`).
    pub(crate) fn update_rpm(&mut self) {
        self.rpm = if self.outputs().0 == Spindle::Off {
            0.0
        } else {
            let max = self.settings.max_rpm();
            let min = self.settings.get(31).unwrap_or(0.0);
            let r = self.modal.spindle_speed * f64::from(self.spindle_ovr) / 100.0;
            if r <= 0.0 {
                0.0
            } else {
                r.clamp(min, max.max(min))
            }
        };
    }
}
