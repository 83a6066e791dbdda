//! The mill's setup as read before a job: `$I` (build options), `$$` (soft limits, travel,
//! steps), `$#` (G54–G59, G28, G30, G92, TLO), `$G` (active coordinate system and modal
//! state) and a status report carrying `WCO:`, which must agree with `$#`.
//!
//! GRBL's `WCO:` is the active G5x offset plus G92, plus the tool length offset on Z: the
//! two answers are two views of the same state, so a mismatch means one of them is not what
//! the mill will use (an offset changed in between, or a line was damaged) and no job runs.

use serde::{Deserialize, Serialize};

use crate::message::{Message, ParamKind};
use crate::modal::ModalState;

/// How far `WCO:` may lie from the sum of the `$#` offsets: both are printed with three
/// decimals, so two roundings.
const WCO_AGREE_MM: f64 = 0.0011;

/// What the mill reports about itself before a job (`$I`, `$$`, `$#`, `$G`, `?`): where its
/// work coordinates are, what its build accepts, whether it guards its own travel. Positions
/// in machine millimetres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MillSetup {
    /// G54…G59 (`$#`).
    pub wcs: [[f64; 3]; 6],
    pub g28: [f64; 3],
    pub g30: [f64; 3],
    /// The G92 offset in force.
    pub g92: [f64; 3],
    /// Tool length offset along Z.
    pub tlo: f64,
    /// The parser state words of `$G`, e.g. `G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0`.
    pub gc: Vec<String>,
    /// The option codes of `[OPT:…]`, e.g. `V`.
    pub options: String,
    /// `$20`, `$130…$132`, `$100…$102` and `$12` as the mill reported them.
    pub soft_limits: Option<bool>,
    pub travel: [Option<f64>; 3],
    pub steps_per_mm: [Option<f64>; 3],
    pub arc_tolerance: Option<f64>,
    /// Machine position and work offset (`WCO:`) from a status report read with the rest.
    pub mpos: [f64; 3],
    pub wco: [f64; 3],
}

impl MillSetup {
    /// A mill at GRBL's power-on defaults at machine zero: no offsets, soft limits on.
    pub fn zero() -> MillSetup {
        MillSetup {
            wcs: [[0.0; 3]; 6],
            g28: [0.0; 3],
            g30: [0.0; 3],
            g92: [0.0; 3],
            tlo: 0.0,
            gc: "G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0"
                .split(' ')
                .map(str::to_string)
                .collect(),
            options: "V".into(),
            soft_limits: Some(true),
            travel: [None; 3],
            steps_per_mm: [None; 3],
            arc_tolerance: None,
            mpos: [0.0; 3],
            wco: [0.0; 3],
        }
    }
}

/// The setup from the answers to `$I`, `$$`, `$#` and `$G` (position and WCO still zero).
pub(super) fn collect(got: &[Message]) -> Result<MillSetup, String> {
    let mut s = MillSetup::zero();
    s.soft_limits = None;
    let (mut options, mut gc, mut params) = (None, None, 0u16);
    for m in got {
        match m {
            Message::Options { codes, .. } => options = Some(codes.clone()),
            Message::ParserState(words) => gc = Some(words.clone()),
            Message::Parameter { kind, values } => {
                let slot = match kind {
                    ParamKind::Wcs(i) => &mut s.wcs[usize::from(*i).min(5)],
                    ParamKind::G28 => &mut s.g28,
                    ParamKind::G30 => &mut s.g30,
                    ParamKind::G92 => &mut s.g92,
                };
                *slot = *values;
                params |= 1 << param_bit(*kind);
            }
            Message::ToolLengthOffset(z) => {
                s.tlo = *z;
                params |= 1 << 9;
            }
            Message::Setting { id, value } => {
                let v = value.trim().parse::<f64>().ok();
                match id {
                    20 => s.soft_limits = v.map(|v| v != 0.0),
                    12 => s.arc_tolerance = v,
                    100..=102 => s.steps_per_mm[usize::from(id - 100)] = v,
                    130..=132 => s.travel[usize::from(id - 130)] = v,
                    _ => {}
                }
            }
            _ => {}
        }
    }
    if params != (1 << 10) - 1 {
        return Err("$# did not report every offset (G54…G59, G28, G30, G92, TLO)".into());
    }
    s.options = options.ok_or("$I did not report [OPT:]")?;
    let gc = gc.ok_or("$G did not report [GC:]")?;
    ModalState::from_gc_words(&gc).map_err(|e| format!("$G: {e}"))?;
    s.gc = gc;
    Ok(s)
}

fn param_bit(k: ParamKind) -> u8 {
    match k {
        ParamKind::Wcs(i) => i.min(5),
        ParamKind::G28 => 6,
        ParamKind::G30 => 7,
        ParamKind::G92 => 8,
    }
}

/// The active coordinate system's offset plus G92 (and TLO on Z), as GRBL computes `WCO:`.
pub fn expected_wco(s: &MillSetup) -> Result<[f64; 3], String> {
    let modal = ModalState::from_gc_words(&s.gc).map_err(|e| format!("$G: {e}"))?;
    let g5x = s.wcs[usize::from(modal.wcs).min(5)];
    let mut wco = [0.0; 3];
    for a in 0..3 {
        wco[a] = g5x[a] + s.g92[a];
    }
    wco[2] += s.tlo;
    Ok(wco)
}

pub(super) fn agree(s: &MillSetup) -> Result<(), String> {
    let want = expected_wco(s)?;
    if (0..3).all(|a| (want[a] - s.wco[a]).abs() <= WCO_AGREE_MM) {
        return Ok(());
    }
    Err(format!(
        "the status WCO:{:.3},{:.3},{:.3} does not match the offsets of $# and $G \
         ({:.3},{:.3},{:.3}): no job runs until they agree",
        s.wco[0], s.wco[1], s.wco[2], want[0], want[1], want[2]
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answers(extra: &str) -> Vec<Message> {
        let text = format!(
            "[VER:1.1h.20190830:]\n[OPT:V,15,128]\n$20=1\n$100=250.000\n$130=200.000\n\
             [G54:-180.000,0.000,0.000]\n[G55:1.000,2.000,3.000]\n[G56:0.000,0.000,0.000]\n\
             [G57:0.000,0.000,0.000]\n[G58:0.000,0.000,0.000]\n[G59:0.000,0.000,0.000]\n\
             [G28:0.000,0.000,0.000]\n[G30:0.000,0.000,0.000]\n[G92:0.000,0.000,-2.000]\n\
             [TLO:0.500]\n[PRB:0.000,0.000,0.000:0]\n{extra}"
        );
        text.lines().map(|l| Message::parse(l).unwrap()).collect()
    }

    #[test]
    fn collects_every_offset_and_checks_wco() {
        let mut s = collect(&answers("[GC:G0 G55 G17 G21 G90 G94 M5 M9 T0 F0 S0]")).unwrap();
        assert_eq!(s.wcs[0], [-180.0, 0.0, 0.0]);
        assert_eq!((s.g92, s.tlo), ([0.0, 0.0, -2.0], 0.5));
        assert_eq!((s.soft_limits, s.travel[0]), (Some(true), Some(200.0)));
        assert_eq!(s.options, "V");
        assert_eq!(expected_wco(&s).unwrap(), [1.0, 2.0, 1.5]);
        s.wco = [1.0, 2.0, 1.5];
        agree(&s).unwrap();
        s.wco = [-180.0, 0.0, -1.5];
        let e = agree(&s).unwrap_err();
        assert!(
            e.contains("WCO:-180.000") && e.contains("1.000,2.000,1.500"),
            "{e}"
        );
    }

    #[test]
    fn refuses_incomplete_answers() {
        assert!(collect(&answers("")).unwrap_err().contains("$G"));
        let mut m = answers("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]");
        m.retain(|m| !matches!(m, Message::ToolLengthOffset(_)));
        assert!(collect(&m).unwrap_err().contains("$#"));
    }
}
