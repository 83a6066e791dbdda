//! Lines the mill prints, in GRBL 1.1h's exact form: the protocol crate's [`Message`]
//! formatting, with the mill's report units and its status refresh counters.

use isomill_protocol::modal::MM_PER_INCH;
use isomill_protocol::Message;

/// Status reports carry `WCO:` every 10 (idle) or 30 (busy) reports and `Ov:` every 10 or
/// 20, never in the same report (GRBL's refresh counters).
#[derive(Debug, Clone, Copy, Default)]
pub struct RefreshCounters {
    pub wco: u8,
    pub ovr: u8,
}

pub(crate) const WCO_IDLE: u8 = 10;
pub(crate) const WCO_BUSY: u8 = 30;
pub(crate) const OVR_IDLE: u8 = 10;
pub(crate) const OVR_BUSY: u8 = 20;

/// A line of the mill's in GRBL's form, coordinates given in mm and printed in the report
/// units (the protocol crate's formatting).
pub fn line(m: &Message, inches: bool) -> String {
    m.to_line_units(inches)
}

/// Three machine coordinates (mm) in report units.
pub fn in_units(v: [f64; 3], inches: bool) -> [f64; 3] {
    v.map(|x| if inches { x / MM_PER_INCH } else { x })
}

/// `[MSG:text]`
pub fn msg(text: &str) -> String {
    Message::Feedback(text.to_string()).to_line()
}

/// The power-up / reset banner, with GRBL's leading blank line.
pub const BANNER: &str = "\r\nGrbl 1.1h ['$' for help]\r\n";

/// `$` help.
pub const HELP: &str = "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]";

/// Build version line prefix.
pub const VERSION: &str = "1.1h.20190830";
