//! Status reports: `<State|MPos:…|Bf:…|Ln:…|FS:…|Pn:…|WCO:…|Ov:…|A:…>`.
//!
//! Parsing accepts the fields in any order (GRBL varies which appear); formatting writes
//! them in GRBL 1.1h's order with GRBL's number formatting.

use crate::numfmt::{format_coord, format_float, format_rate, RPM_DECIMALS};
use std::fmt;

/// The machine state in a status report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MachineState {
    Idle,
    Run,
    /// `Hold:0` (complete, can resume) or `Hold:1` (decelerating).
    Hold(u8),
    Jog,
    Alarm,
    /// `Door:0` closed, ready; `1` ajar; `2` retracting; `3` restoring.
    Door(u8),
    Check,
    Home,
    Sleep,
}

impl MachineState {
    pub fn parse(s: &str) -> Option<MachineState> {
        Some(match s {
            "Idle" => MachineState::Idle,
            "Run" => MachineState::Run,
            "Hold:0" => MachineState::Hold(0),
            "Hold:1" => MachineState::Hold(1),
            "Jog" => MachineState::Jog,
            "Alarm" => MachineState::Alarm,
            "Door:0" => MachineState::Door(0),
            "Door:1" => MachineState::Door(1),
            "Door:2" => MachineState::Door(2),
            "Door:3" => MachineState::Door(3),
            "Check" => MachineState::Check,
            "Home" => MachineState::Home,
            "Sleep" => MachineState::Sleep,
            _ => return None,
        })
    }
}

impl fmt::Display for MachineState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MachineState::Idle => f.write_str("Idle"),
            MachineState::Run => f.write_str("Run"),
            MachineState::Hold(n) => write!(f, "Hold:{n}"),
            MachineState::Jog => f.write_str("Jog"),
            MachineState::Alarm => f.write_str("Alarm"),
            MachineState::Door(n) => write!(f, "Door:{n}"),
            MachineState::Check => f.write_str("Check"),
            MachineState::Home => f.write_str("Home"),
            MachineState::Sleep => f.write_str("Sleep"),
        }
    }
}

/// The state as GRBL prints it (`"Hold:0"`), so that a client reads the same text the mill
/// sent.
impl serde::Serialize for MachineState {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for MachineState {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = <std::borrow::Cow<'de, str> as serde::Deserialize>::deserialize(d)?;
        MachineState::parse(&text).ok_or_else(|| {
            serde::de::Error::custom(format!("{text:?} is not a GRBL machine state"))
        })
    }
}

/// The position field: machine (`MPos`) or work (`WPos`) coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Position {
    Machine([f64; 3]),
    Work([f64; 3]),
}

/// Input pins shown in `Pn:` (GRBL prints them in the order P X Y Z D R H S).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Pins {
    pub probe: bool,
    pub x: bool,
    pub y: bool,
    pub z: bool,
    pub door: bool,
    pub reset: bool,
    pub hold: bool,
    pub start: bool,
}

impl Pins {
    pub fn any(&self) -> bool {
        self.probe
            || self.x
            || self.y
            || self.z
            || self.door
            || self.reset
            || self.hold
            || self.start
    }
}

/// `A:` accessory states: spindle CW (`S`) or CCW (`C`), flood (`F`), mist (`M`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Accessories {
    pub spindle_cw: bool,
    pub spindle_ccw: bool,
    pub flood: bool,
    pub mist: bool,
}

impl Accessories {
    pub fn any(&self) -> bool {
        self.spindle_cw || self.spindle_ccw || self.flood || self.mist
    }
}

/// One status report. Fields GRBL left out are `None`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusReport {
    pub state: MachineState,
    pub position: Position,
    /// `Bf:` free planner blocks, free RX bytes.
    pub buffer: Option<(u16, u16)>,
    /// `Ln:` line number of the block executing.
    pub line: Option<u32>,
    /// Current feed (from `FS:` or `F:`).
    pub feed: Option<f64>,
    /// Current spindle speed (from `FS:`).
    pub spindle: Option<f64>,
    pub pins: Option<Pins>,
    /// `WCO:` work coordinate offset (WCS + G92 + tool length).
    pub wco: Option<[f64; 3]>,
    /// `Ov:` feed, rapid, spindle override percentages.
    pub overrides: Option<(u8, u8, u8)>,
    pub accessories: Option<Accessories>,
}

impl StatusReport {
    /// The machine position: `MPos`, or `WPos` plus a `WCO:` in the same report.
    pub fn machine_position(&self) -> Option<[f64; 3]> {
        match self.position {
            Position::Machine(p) => Some(p),
            Position::Work(p) => self.wco.map(|o| [p[0] + o[0], p[1] + o[1], p[2] + o[2]]),
        }
    }

    /// A report with just a state and a machine position.
    pub fn new(state: MachineState, mpos: [f64; 3]) -> StatusReport {
        StatusReport {
            state,
            position: Position::Machine(mpos),
            buffer: None,
            line: None,
            feed: None,
            spindle: None,
            pins: None,
            wco: None,
            overrides: None,
            accessories: None,
        }
    }

    /// Formats like GRBL (without `\r\n`): mm with 3 decimals, or with `inches` (values
    /// already converted) 4 decimals for positions and 1 for feed.
    pub fn format(&self, inches: bool) -> String {
        let axes = |v: &[f64; 3]| {
            v.iter()
                .map(|x| format_coord(*x, inches))
                .collect::<Vec<_>>()
                .join(",")
        };
        let mut s = format!("<{}", self.state);
        match &self.position {
            Position::Machine(p) => s.push_str(&format!("|MPos:{}", axes(p))),
            Position::Work(p) => s.push_str(&format!("|WPos:{}", axes(p))),
        }
        if let Some((blocks, bytes)) = self.buffer {
            s.push_str(&format!("|Bf:{blocks},{bytes}"));
        }
        if let Some(ln) = self.line {
            s.push_str(&format!("|Ln:{ln}"));
        }
        match (self.feed, self.spindle) {
            (Some(f), Some(sp)) => s.push_str(&format!(
                "|FS:{},{}",
                format_rate(f, inches),
                format_float(sp, RPM_DECIMALS)
            )),
            (Some(f), None) => s.push_str(&format!("|F:{}", format_rate(f, inches))),
            _ => {}
        }
        if let Some(p) = self.pins.filter(Pins::any) {
            s.push_str("|Pn:");
            for (on, c) in [
                (p.probe, 'P'),
                (p.x, 'X'),
                (p.y, 'Y'),
                (p.z, 'Z'),
                (p.door, 'D'),
                (p.reset, 'R'),
                (p.hold, 'H'),
                (p.start, 'S'),
            ] {
                if on {
                    s.push(c);
                }
            }
        }
        if let Some(w) = &self.wco {
            s.push_str(&format!("|WCO:{}", axes(w)));
        }
        if let Some((f, r, sp)) = self.overrides {
            s.push_str(&format!("|Ov:{f},{r},{sp}"));
            if let Some(a) = self.accessories.filter(Accessories::any) {
                s.push_str("|A:");
                if a.spindle_cw {
                    s.push('S');
                } else if a.spindle_ccw {
                    s.push('C');
                }
                if a.flood {
                    s.push('F');
                }
                if a.mist {
                    s.push('M');
                }
            }
        }
        s.push('>');
        s
    }

    /// Parses the text between `<` and `>` (exclusive). Errors name the field.
    pub fn parse_inner(inner: &str) -> Result<StatusReport, String> {
        let mut parts = inner.split('|');
        let state_s = parts.next().unwrap_or("");
        let state = MachineState::parse(state_s).ok_or(format!("unknown state {state_s:?}"))?;
        let mut position = None;
        let mut r = StatusReport::new(state, [0.0; 3]);
        for field in parts {
            let (name, value) = field
                .split_once(':')
                .ok_or(format!("field {field:?} has no ':'"))?;
            let dup = || format!("field {name} repeated");
            match name {
                "MPos" | "WPos" => {
                    if position.is_some() {
                        return Err("two position fields".into());
                    }
                    let v = parse_axes(value).ok_or(format!("bad {name} {value:?}"))?;
                    position = Some(if name == "MPos" {
                        Position::Machine(v)
                    } else {
                        Position::Work(v)
                    });
                }
                "Bf" => {
                    if r.buffer.is_some() {
                        return Err(dup());
                    }
                    let (a, b) = value.split_once(',').ok_or(format!("bad Bf {value:?}"))?;
                    r.buffer = Some((
                        parse_uint(a).ok_or(format!("bad Bf {value:?}"))?,
                        parse_uint(b).ok_or(format!("bad Bf {value:?}"))?,
                    ));
                }
                "Ln" => {
                    if r.line.is_some() {
                        return Err(dup());
                    }
                    r.line = Some(parse_uint(value).ok_or(format!("bad Ln {value:?}"))?);
                }
                "FS" => {
                    if r.feed.is_some() {
                        return Err(dup());
                    }
                    let (a, b) = value.split_once(',').ok_or(format!("bad FS {value:?}"))?;
                    r.feed = Some(parse_num(a).ok_or(format!("bad FS {value:?}"))?);
                    r.spindle = Some(parse_num(b).ok_or(format!("bad FS {value:?}"))?);
                }
                "F" => {
                    if r.feed.is_some() {
                        return Err(dup());
                    }
                    r.feed = Some(parse_num(value).ok_or(format!("bad F {value:?}"))?);
                }
                "Pn" => {
                    if r.pins.is_some() {
                        return Err(dup());
                    }
                    let mut p = Pins::default();
                    for c in value.chars() {
                        let slot = match c {
                            'P' => &mut p.probe,
                            'X' => &mut p.x,
                            'Y' => &mut p.y,
                            'Z' => &mut p.z,
                            'D' => &mut p.door,
                            'R' => &mut p.reset,
                            'H' => &mut p.hold,
                            'S' => &mut p.start,
                            _ => return Err(format!("unknown pin {c:?} in Pn")),
                        };
                        *slot = true;
                    }
                    r.pins = Some(p);
                }
                "WCO" => {
                    if r.wco.is_some() {
                        return Err(dup());
                    }
                    r.wco = Some(parse_axes(value).ok_or(format!("bad WCO {value:?}"))?);
                }
                "Ov" => {
                    if r.overrides.is_some() {
                        return Err(dup());
                    }
                    let v: Vec<&str> = value.split(',').collect();
                    let bad = || format!("bad Ov {value:?}");
                    if v.len() != 3 {
                        return Err(bad());
                    }
                    let p = |s: &str| parse_uint::<u8>(s).ok_or_else(bad);
                    r.overrides = Some((p(v[0])?, p(v[1])?, p(v[2])?));
                }
                "A" => {
                    if r.accessories.is_some() {
                        return Err(dup());
                    }
                    let mut a = Accessories::default();
                    for c in value.chars() {
                        let slot = match c {
                            'S' => &mut a.spindle_cw,
                            'C' => &mut a.spindle_ccw,
                            'F' => &mut a.flood,
                            'M' => &mut a.mist,
                            _ => return Err(format!("unknown accessory {c:?} in A")),
                        };
                        *slot = true;
                    }
                    r.accessories = Some(a);
                }
                _ => return Err(format!("unknown field {name:?}")),
            }
        }
        r.position = position.ok_or("no MPos or WPos field")?;
        Ok(r)
    }
}

/// A decimal number as GRBL prints it: optional `-`, digits, optional `.digits`.
pub(crate) fn parse_num(s: &str) -> Option<f64> {
    let body = s.strip_prefix('-').unwrap_or(s);
    let (int, frac) = body.split_once('.').unwrap_or((body, ""));
    let digits_ok = |d: &str| d.bytes().all(|b| b.is_ascii_digit());
    if int.is_empty()
        || !digits_ok(int)
        || !digits_ok(frac)
        || (body.contains('.') && frac.is_empty())
    {
        return None;
    }
    s.parse().ok()
}

pub(crate) fn parse_uint<T: std::str::FromStr>(s: &str) -> Option<T> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse().ok()
}

pub(crate) fn parse_axes(s: &str) -> Option<[f64; 3]> {
    let mut it = s.split(',');
    let v = [
        parse_num(it.next()?)?,
        parse_num(it.next()?)?,
        parse_num(it.next()?)?,
    ];
    if it.next().is_some() {
        return None;
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_state() {
        for s in [
            "Idle", "Run", "Hold:0", "Hold:1", "Jog", "Alarm", "Door:0", "Door:1", "Door:2",
            "Door:3", "Check", "Home", "Sleep",
        ] {
            let r = StatusReport::parse_inner(&format!("{s}|MPos:0.000,0.000,0.000")).unwrap();
            assert_eq!(r.state.to_string(), s);
        }
        assert!(StatusReport::parse_inner("Hold:2|MPos:0,0,0").is_err());
        assert!(StatusReport::parse_inner("Running|MPos:0,0,0").is_err());
    }

    #[test]
    fn fields_in_any_order() {
        let a = StatusReport::parse_inner(
            "Run|MPos:1.000,-2.500,3.125|Bf:15,128|Ln:42|FS:500,12000|Pn:XZP|WCO:0.000,1.000,2.000|Ov:100,50,120|A:SFM",
        )
        .unwrap();
        let b = StatusReport::parse_inner(
            "Run|A:MFS|Ov:100,50,120|WCO:0.000,1.000,2.000|Pn:PZX|FS:500,12000|Ln:42|Bf:15,128|MPos:1.000,-2.500,3.125",
        )
        .unwrap();
        assert_eq!(a, b);
        assert_eq!(a.position, Position::Machine([1.0, -2.5, 3.125]));
        assert_eq!(a.buffer, Some((15, 128)));
        assert_eq!(a.line, Some(42));
        assert_eq!(a.feed, Some(500.0));
        assert_eq!(a.spindle, Some(12000.0));
        let p = a.pins.unwrap();
        assert!(p.x && p.z && p.probe && !p.y);
        assert_eq!(a.overrides, Some((100, 50, 120)));
        let acc = a.accessories.unwrap();
        assert!(acc.spindle_cw && acc.flood && acc.mist && !acc.spindle_ccw);
        // Formatting puts them back in GRBL's order.
        assert_eq!(
            b.format(false),
            "<Run|MPos:1.000,-2.500,3.125|Bf:15,128|Ln:42|FS:500,12000|Pn:PXZ|WCO:0.000,1.000,2.000|Ov:100,50,120|A:SFM>"
        );
    }

    #[test]
    fn wpos_and_plain_f() {
        let r = StatusReport::parse_inner("Idle|WPos:-0.001,0.000,10.000|F:300").unwrap();
        assert_eq!(r.position, Position::Work([-0.001, 0.0, 10.0]));
        assert_eq!(r.feed, Some(300.0));
        assert_eq!(r.spindle, None);
        assert_eq!(r.format(false), "<Idle|WPos:-0.001,0.000,10.000|F:300>");
    }

    #[test]
    fn bad_fields_are_errors() {
        for bad in [
            "Idle",
            "Idle|MPos:1,2",
            "Idle|MPos:1,2,3,4",
            "Idle|MPos:a,b,c",
            "Idle|MPos:1e3,0,0",
            "Idle|MPos:0,0,0|Bf:15",
            "Idle|MPos:0,0,0|Q:1",
            "Idle|MPos:0,0,0|Pn:Q",
            "Idle|MPos:0,0,0|Ov:100,100",
            "Idle|MPos:0,0,0|Ov:300,100,100",
            "Idle|MPos:0,0,0|MPos:0,0,0",
            "Idle|MPos:0,0,0|Ln:-1",
            "Idle|MPos:0,0,0|FS:1.,0",
            "Idle|MPos:0,0,0|",
        ] {
            assert!(StatusReport::parse_inner(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn grbl_number_formatting() {
        let mut r = StatusReport::new(MachineState::Idle, [0.0004, -0.0004, 123.4566]);
        r.feed = Some(1234.6);
        r.spindle = Some(0.0);
        assert_eq!(
            r.format(false),
            "<Idle|MPos:0.000,-0.000,123.457|FS:1235,0>"
        );
        r.position = Position::Machine([1.0 / 25.4, 0.0, 0.0]);
        r.feed = Some(10.04);
        assert_eq!(r.format(true), "<Idle|MPos:0.0394,0.0000,0.0000|FS:10.0,0>");
    }
}

#[cfg(test)]
mod prop {
    use super::*;
    use proptest::prelude::*;

    fn report_strategy() -> impl Strategy<Value = StatusReport> {
        let state = prop_oneof![
            Just(MachineState::Idle),
            Just(MachineState::Run),
            (0u8..2).prop_map(MachineState::Hold),
            Just(MachineState::Jog),
            Just(MachineState::Alarm),
            (0u8..4).prop_map(MachineState::Door),
            Just(MachineState::Check),
            Just(MachineState::Home),
            Just(MachineState::Sleep),
        ];
        let axes = proptest::array::uniform3(-9999i32..9999)
            .prop_map(|a| a.map(|v| f64::from(v) / 1000.0));
        (
            state,
            axes.clone(),
            any::<bool>(),
            proptest::option::of((0u16..16, 0u16..129)),
            proptest::option::of(1u32..10_000_000),
            proptest::option::of((0u32..20_000, 0u32..30_000)),
            proptest::option::of(axes),
            proptest::option::of((10u8..201, 25u8..101, 10u8..201)),
            any::<[bool; 8]>(),
            any::<[bool; 3]>(),
        )
            .prop_map(
                |(state, pos, work, bf, ln, fs, wco, ov, pins, acc)| StatusReport {
                    state,
                    position: if work {
                        Position::Work(pos)
                    } else {
                        Position::Machine(pos)
                    },
                    buffer: bf,
                    line: ln,
                    feed: fs.map(|f| f64::from(f.0)),
                    spindle: fs.map(|f| f64::from(f.1)),
                    pins: Some(Pins {
                        probe: pins[0],
                        x: pins[1],
                        y: pins[2],
                        z: pins[3],
                        door: pins[4],
                        reset: pins[5],
                        hold: pins[6],
                        start: pins[7],
                    })
                    .filter(Pins::any),
                    wco,
                    overrides: ov,
                    accessories: ov.and(
                        Some(Accessories {
                            spindle_cw: acc[0],
                            spindle_ccw: false,
                            flood: acc[1],
                            mist: acc[2],
                        })
                        .filter(Accessories::any),
                    ),
                },
            )
    }

    proptest! {
        #[test]
        fn format_then_parse_round_trips(r in report_strategy()) {
            let line = r.format(false);
            let inner = line.strip_prefix('<').unwrap().strip_suffix('>').unwrap();
            let back = StatusReport::parse_inner(inner).unwrap();
            prop_assert_eq!(back, r);
        }

        #[test]
        fn shuffled_fields_parse_the_same(r in report_strategy(), seed in any::<u64>()) {
            let line = r.format(false);
            let inner = line.strip_prefix('<').unwrap().strip_suffix('>').unwrap();
            let mut parts: Vec<&str> = inner.split('|').collect();
            let (state, rest) = parts.split_at_mut(1);
            // A seeded Fisher-Yates shuffle of the fields after the state.
            let mut s = seed;
            for i in (1..rest.len()).rev() {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                rest.swap(i, (s >> 33) as usize % (i + 1));
            }
            let shuffled = format!("{}|{}", state[0], rest.join("|"));
            let shuffled = shuffled.trim_end_matches('|');
            prop_assert_eq!(StatusReport::parse_inner(shuffled).unwrap(), r);
        }
    }
}
