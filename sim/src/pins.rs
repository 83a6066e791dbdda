//! The input pins: limit switches, the probe and the safety door, as GRBL reads them.
//!
//! Switches are given as what they physically do (a limit switch closed, the probe
//! touching, the door open). Unconnected inputs idle high through the pull-ups, as on a
//! real board, and a closed normally-open switch pulls its pin low; GRBL counts a pin as
//! triggered when its level differs from the idle level, with `$5` (limits) and `$6`
//! (probe) inverting that. So with every switch open, `$5=1` reports `Pn:XYZ` and `$6=1`
//! reports `Pn:P`, as the real firmware does.

use std::fmt;
use std::str::FromStr;

/// The physical state of the switches wired to the mill.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Pins {
    /// Limit switch closed, per axis (X, Y, Z).
    pub limit: [bool; 3],
    /// The probe touches.
    pub probe: bool,
    /// The safety door is open (read only by builds with the `+` option).
    pub door_open: bool,
}

/// A `--pins` value that names no switch.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "pins {text:?}: unknown switch {item:?} (use X, Y, Z, P or door, comma-separated, or none)"
)]
pub struct PinsParseError {
    pub text: String,
    pub item: String,
}

impl FromStr for Pins {
    type Err = PinsParseError;

    /// `X,Z,P,door`: the switches that are closed (the door: open). `none` or empty: none.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut p = Pins::default();
        for item in s.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            match item {
                "X" | "x" => p.limit[0] = true,
                "Y" | "y" => p.limit[1] = true,
                "Z" | "z" => p.limit[2] = true,
                "P" | "p" | "probe" => p.probe = true,
                "door" | "D" => p.door_open = true,
                "none" => {}
                _ => {
                    return Err(PinsParseError {
                        text: s.to_string(),
                        item: item.to_string(),
                    })
                }
            }
        }
        Ok(p)
    }
}

impl fmt::Display for Pins {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut items: Vec<&str> = Vec::new();
        for (i, n) in ["X", "Y", "Z"].iter().enumerate() {
            if self.limit[i] {
                items.push(n);
            }
        }
        if self.probe {
            items.push("P");
        }
        if self.door_open {
            items.push("door");
        }
        if items.is_empty() {
            f.write_str("none")
        } else {
            f.write_str(&items.join(","))
        }
    }
}

impl Pins {
    /// Limit inputs GRBL reads as triggered (bit per axis), given `$5`.
    pub fn limits_triggered(&self, invert: bool) -> u8 {
        (0..3).fold(0, |m, i| m | (u8::from(self.limit[i] != invert) << i))
    }
    /// The probe input as GRBL reads it, given `$6`.
    pub fn probe_triggered(&self, invert: bool) -> bool {
        self.probe != invert
    }
    /// The inputs a status report's `Pn:` shows (the door only in a build with its pin).
    pub fn report(
        &self,
        invert_limits: bool,
        invert_probe: bool,
        door_pin: bool,
    ) -> isomill_protocol::Pins {
        let lim = self.limits_triggered(invert_limits);
        isomill_protocol::Pins {
            probe: self.probe_triggered(invert_probe),
            x: lim & 1 != 0,
            y: lim & 2 != 0,
            z: lim & 4 != 0,
            door: door_pin && self.door_open,
            ..isomill_protocol::Pins::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use isomill_protocol::{MachineState, StatusReport};

    /// The `Pn:` letters of a report with these inputs, empty if none.
    fn pn(p: isomill_protocol::Pins) -> String {
        let mut r = StatusReport::new(MachineState::Idle, [0.0; 3]);
        r.pins = Some(p);
        let s = r.format(false);
        s.split("|Pn:")
            .nth(1)
            .map_or(String::new(), |t| t.trim_end_matches('>').to_string())
    }

    #[test]
    fn idle_high_inputs_read_as_triggered_only_when_inverted() {
        let p = Pins::default();
        assert_eq!(pn(p.report(false, false, true)), "");
        assert_eq!(pn(p.report(true, false, true)), "XYZ");
        assert_eq!(pn(p.report(false, true, true)), "P");
        let q: Pins = "Z,P,door".parse().unwrap();
        assert_eq!(pn(q.report(false, false, true)), "PZD");
        assert_eq!(
            pn(q.report(false, false, false)),
            "PZ",
            "no door pin in this build"
        );
        assert_eq!(pn(q.report(true, true, false)), "XY");
        assert_eq!(q.to_string(), "Z,P,door");
        assert_eq!("none".parse::<Pins>().unwrap(), Pins::default());
        assert!("Q".parse::<Pins>().is_err());
    }
}
