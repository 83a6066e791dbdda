//! Lines the mill prints: status reports, `$#`, messages, in GRBL 1.1h's exact form.

use isomill_protocol::numfmt::{format_coord, format_float, format_rate};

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

/// Three coordinates in report units.
pub fn coords(v: [f64; 3], inches: bool) -> String {
    let k = if inches { 1.0 / 25.4 } else { 1.0 };
    format!(
        "{},{},{}",
        format_coord(v[0] * k, inches),
        format_coord(v[1] * k, inches),
        format_coord(v[2] * k, inches)
    )
}

/// A rate in report units.
pub fn rate(v: f64, inches: bool) -> String {
    format_rate(if inches { v / 25.4 } else { v }, inches)
}

/// An rpm value.
pub fn rpm(v: f64) -> String {
    format_float(v, 0)
}

/// `[MSG:text]`
pub fn msg(text: &str) -> String {
    format!("[MSG:{text}]")
}

/// The power-up / reset banner, with GRBL's leading blank line.
pub const BANNER: &str = "\r\nGrbl 1.1h ['$' for help]\r\n";

/// `$` help.
pub const HELP: &str = "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]";

/// Build version line prefix.
pub const VERSION: &str = "1.1h.20190830";
