//! Status reports (`<State|MPos:…|…>`) with GRBL's WCO/Ov refresh counters.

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

    /// The state word of a status report.
    pub fn state_name(&self) -> &'static str {
        match self.state {
            State::Idle => "Idle",
            State::Run => "Run",
            State::Hold if self.planner.speed() > 0.0 => "Hold:1",
            State::Hold => "Hold:0",
            State::Jog => "Jog",
            State::Home => "Home",
            State::Alarm => "Alarm",
            State::Check => "Check",
            State::Sleep => "Sleep",
            State::Door => self.door_state_name(),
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

    /// Build a status report (advancing GRBL's refresh counters).
    pub fn status_report(&mut self) -> String {
        let inches = self.settings.report_inches();
        let mask = self.settings.status_mask();
        let pos = self.step_position();
        let wco = self.wco();
        let mut s = format!("<{}", self.state_name());
        if mask & 1 != 0 {
            s.push_str("|MPos:");
            s.push_str(&report::coords(pos, inches));
        } else {
            s.push_str("|WPos:");
            s.push_str(&report::coords(
                [pos[0] - wco[0], pos[1] - wco[1], pos[2] - wco[2]],
                inches,
            ));
        }
        if mask & 2 != 0 {
            s.push_str(&format!(
                "|Bf:{},{}",
                self.planner.available(),
                self.rx.free()
            ));
        }
        if self.options.line_numbers() {
            if let Some(n) = self.planner.front().and_then(|b| b.line).filter(|&n| n > 0) {
                s.push_str(&format!("|Ln:{n}"));
            }
        }
        let feed = if self.planner.is_empty() {
            0.0
        } else {
            self.planner.speed() * 60.0
        };
        s.push_str("|FS:");
        s.push_str(&report::rate(feed, inches));
        s.push(',');
        s.push_str(&report::rpm(self.rpm));
        let pins = self.pins.report(
            self.settings.get(5).unwrap_or(0.0) != 0.0,
            self.settings.get(6).unwrap_or(0.0) != 0.0,
            self.options.door_pin(),
        );
        if !pins.is_empty() {
            s.push_str("|Pn:");
            s.push_str(&pins);
        }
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
            s.push_str("|WCO:");
            s.push_str(&report::coords(wco, inches));
        }
        if self.counters.ovr > 0 {
            self.counters.ovr -= 1;
        } else {
            self.counters.ovr = if busy {
                report::OVR_BUSY
            } else {
                report::OVR_IDLE
            } - 1;
            s.push_str(&format!(
                "|Ov:{},{},{}",
                self.planner.feed_ovr, self.planner.rapid_ovr, self.spindle_ovr
            ));
            // `A:` shows the outputs, which a spindle stop or a door may have switched off.
            let (sp, c) = self.outputs();
            let on = sp != isomill_protocol::Spindle::Off;
            if on || c.flood || c.mist {
                s.push_str("|A:");
                match sp {
                    isomill_protocol::Spindle::Cw => s.push('S'),
                    isomill_protocol::Spindle::Ccw => s.push('C'),
                    isomill_protocol::Spindle::Off => {}
                }
                if c.flood {
                    s.push('F');
                }
                if c.mist {
                    s.push('M');
                }
            }
        }
        s.push('>');
        s
    }

    /// The spindle and coolant as the output pins have them.
    pub(crate) fn outputs(&self) -> (isomill_protocol::Spindle, isomill_protocol::Coolant) {
        let mut sp = self.modal.spindle;
        let mut c = self.modal.coolant;
        if self.spindle_stopped || self.suspend_off {
            sp = isomill_protocol::Spindle::Off;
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
        self.rpm = if self.outputs().0 == isomill_protocol::Spindle::Off {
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
