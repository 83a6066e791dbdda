//! GRBL 1.1h's compile-time build options, as `$I` reports them in `[OPT:codes,blocks,rx]`,
//! and which program lines each one decides.
//!
//! GRBL prints one character per option (report.c, `report_build_info`). Most show that an
//! option is compiled in; a few (`*`, `$`, `#`, `I`, `E`, `W`) show that a default feature
//! is compiled out. The default build answers `[OPT:V,15,128]`.
//!
//! [`OPTIONS`] is the whole table. Those with a [`Gate`] change what a line does on the mill,
//! so a sender must check a program against the options of the mill it is connected to
//! rather than against one assumed build: [`BuildOptions::refusal`] names the option a block
//! needs and the mill lacks. The other options change timing, homing or pins, not which
//! lines are accepted.

use crate::block::{Block, CoolantCommand};
use crate::modal::Spindle;

/// What a build option decides about program lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gate {
    /// Without the option GRBL refuses M7 (error:20).
    Mist,
    /// With the option the direction pin is the spindle enable: M4 turns the spindle on
    /// clockwise, like M3. A program asking for counter-clockwise does not get it.
    SpindleDirAsEnable,
    /// Without the option GRBL refuses M56 (error:20).
    ParkingOverride,
    /// Without the option GRBL refuses `$HX`, `$HY`, `$HZ`.
    SingleAxisHoming,
    /// With the code shown GRBL refuses this `$RST=` or `$I=` command.
    SystemCommandOff(&'static str),
}

/// One `[OPT:]` character.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BuildOption {
    pub code: char,
    /// What the character says, as GRBL's documentation words it.
    pub meaning: &'static str,
    pub gate: Option<Gate>,
}

const fn opt(code: char, meaning: &'static str, gate: Option<Gate>) -> BuildOption {
    BuildOption {
        code,
        meaning,
        gate,
    }
}

/// Every option GRBL 1.1h reports, in its print order.
pub const OPTIONS: &[BuildOption] = &[
    opt('V', "variable spindle", None),
    opt('N', "line numbers", None),
    opt('M', "mist coolant (M7)", Some(Gate::Mist)),
    opt('C', "CoreXY", None),
    opt('P', "parking motion", None),
    opt('Z', "homing force origin", None),
    opt(
        'H',
        "homing single axis commands",
        Some(Gate::SingleAxisHoming),
    ),
    opt('T', "two limit switches on axis", None),
    opt('A', "feed overrides in probe cycles", None),
    opt(
        'D',
        "spindle direction pin as enable",
        Some(Gate::SpindleDirAsEnable),
    ),
    opt('0', "spindle enable off when speed is zero", None),
    opt('S', "software limit pin debouncing", None),
    opt(
        'R',
        "parking override control (M56)",
        Some(Gate::ParkingOverride),
    ),
    opt('+', "safety door input pin", None),
    opt(
        '*',
        "restore all EEPROM command disabled",
        Some(Gate::SystemCommandOff("$RST=*")),
    ),
    opt(
        '$',
        "restore EEPROM $ settings command disabled",
        Some(Gate::SystemCommandOff("$RST=$")),
    ),
    opt(
        '#',
        "restore EEPROM parameter data command disabled",
        Some(Gate::SystemCommandOff("$RST=#")),
    ),
    opt(
        'I',
        "build info write user string command disabled",
        Some(Gate::SystemCommandOff("$I=")),
    ),
    opt('E', "force sync upon EEPROM write disabled", None),
    opt(
        'W',
        "force sync upon work coordinate offset change disabled",
        None,
    ),
    opt('L', "homing initialization auto-lock", None),
    opt('2', "dual axis motors", None),
];

/// The options a mill reported.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BuildOptions {
    codes: String,
}

/// Why a block cannot run as written on this build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Refusal {
    /// The word concerned (`M7`, `M4`).
    pub word: &'static str,
    pub option: BuildOption,
    /// Whether the option is missing (else it is present and changes the word's meaning).
    pub missing: bool,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.missing {
            write!(
                f,
                "{} needs build option `{}` ({}), which the mill does not report in $I",
                self.word, self.option.code, self.option.meaning
            )
        } else {
            write!(
                f,
                "{} does not do what it says on this mill: its build has option `{}` ({})",
                self.word, self.option.code, self.option.meaning
            )
        }
    }
}

impl BuildOptions {
    /// From the first field of `[OPT:…]`. Characters outside the table are kept and ignored.
    pub fn new(codes: &str) -> BuildOptions {
        BuildOptions {
            codes: codes.to_string(),
        }
    }

    /// GRBL 1.1h's default build: `V`.
    pub fn grbl_default() -> BuildOptions {
        BuildOptions::new("V")
    }

    pub fn has(&self, code: char) -> bool {
        self.codes.contains(code)
    }

    pub fn codes(&self) -> &str {
        &self.codes
    }

    fn gated(&self, gate: Gate) -> (BuildOption, bool) {
        let o = *OPTIONS
            .iter()
            .find(|o| o.gate == Some(gate))
            .expect("every gate is in the table");
        (o, self.has(o.code))
    }

    /// The option that keeps this G-code block from running as written, if any.
    pub fn refusal(&self, b: &Block) -> Option<Refusal> {
        if b.coolant == Some(CoolantCommand::Mist) {
            let (option, has) = self.gated(Gate::Mist);
            if !has {
                return Some(Refusal {
                    word: "M7",
                    option,
                    missing: true,
                });
            }
        }
        if b.spindle == Some(Spindle::Ccw) {
            let (option, has) = self.gated(Gate::SpindleDirAsEnable);
            if has {
                return Some(Refusal {
                    word: "M4",
                    option,
                    missing: false,
                });
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse_block;

    #[test]
    fn table_has_one_entry_per_code_and_every_gate() {
        for (i, o) in OPTIONS.iter().enumerate() {
            assert!(
                OPTIONS[i + 1..].iter().all(|p| p.code != o.code),
                "{}",
                o.code
            );
        }
        for g in [Gate::Mist, Gate::SpindleDirAsEnable, Gate::ParkingOverride] {
            assert!(OPTIONS.iter().any(|o| o.gate == Some(g)), "{g:?}");
        }
    }

    #[test]
    fn mist_needs_m_and_m4_is_refused_with_d() {
        let m7 = parse_block("M7").unwrap();
        let m4 = parse_block("S1000 M4").unwrap();
        let m3 = parse_block("S1000 M3 M8").unwrap();
        let default = BuildOptions::grbl_default();
        let r = default.refusal(&m7).unwrap();
        assert_eq!((r.word, r.option.code, r.missing), ("M7", 'M', true));
        assert!(r.to_string().contains("`M`"), "{r}");
        assert_eq!(default.refusal(&m4), None);
        assert_eq!(default.refusal(&m3), None);
        assert_eq!(BuildOptions::new("VM").refusal(&m7), None);
        let d = BuildOptions::new("VD");
        assert_eq!(
            d.refusal(&m4).map(|r| (r.word, r.missing)),
            Some(("M4", false))
        );
        assert_eq!(d.refusal(&m3), None);
    }
}
