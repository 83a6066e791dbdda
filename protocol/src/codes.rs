//! GRBL 1.1h's status (`error:N`) and alarm (`ALARM:N`) codes, with short texts.
//!
//! The texts are our own wording of what each code means; the numbers are GRBL's.

use std::fmt;

/// An `error:N` code as GRBL 1.1h reports it (codes 18 and 19 are unused by GRBL).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[repr(u8)]
pub enum GrblError {
    ExpectedCommandLetter = 1,
    BadNumberFormat = 2,
    InvalidStatement = 3,
    NegativeValue = 4,
    HomingDisabled = 5,
    StepPulseTooShort = 6,
    EepromReadFail = 7,
    NotIdle = 8,
    GcodeLocked = 9,
    SoftLimitsNeedHoming = 10,
    LineOverflow = 11,
    StepRateTooHigh = 12,
    CheckDoor = 13,
    LineLengthExceeded = 14,
    TravelExceeded = 15,
    InvalidJogCommand = 16,
    LaserModeNeedsPwm = 17,
    UnsupportedCommand = 20,
    ModalGroupViolation = 21,
    UndefinedFeedRate = 22,
    CommandValueNotInteger = 23,
    AxisCommandConflict = 24,
    WordRepeated = 25,
    NoAxisWords = 26,
    InvalidLineNumber = 27,
    ValueWordMissing = 28,
    UnsupportedCoordSys = 29,
    G53InvalidMotionMode = 30,
    AxisWordsExist = 31,
    NoAxisWordsInPlane = 32,
    InvalidTarget = 33,
    ArcRadiusError = 34,
    NoOffsetsInPlane = 35,
    UnusedWords = 36,
    G43DynamicAxisError = 37,
    MaxValueExceeded = 38,
}

/// GRBL's error table: code, variant, text. One row per code GRBL 1.1h defines.
pub const ERROR_TABLE: &[(u8, GrblError, &str)] = &[
    (
        1,
        GrblError::ExpectedCommandLetter,
        "Expected a command letter",
    ),
    (2, GrblError::BadNumberFormat, "Bad or missing number"),
    (3, GrblError::InvalidStatement, "Unrecognised '$' statement"),
    (
        4,
        GrblError::NegativeValue,
        "Negative value for a word that must be positive",
    ),
    (
        5,
        GrblError::HomingDisabled,
        "Homing is not enabled in the settings",
    ),
    (
        6,
        GrblError::StepPulseTooShort,
        "Step pulse must be at least 3 us",
    ),
    (
        7,
        GrblError::EepromReadFail,
        "EEPROM read failed; defaults restored",
    ),
    (8, GrblError::NotIdle, "'$' command needs the Idle state"),
    (
        9,
        GrblError::GcodeLocked,
        "G-code locked out in Alarm or Jog state",
    ),
    (
        10,
        GrblError::SoftLimitsNeedHoming,
        "Soft limits need homing enabled",
    ),
    (
        11,
        GrblError::LineOverflow,
        "Line longer than 79 kept characters",
    ),
    (
        12,
        GrblError::StepRateTooHigh,
        "Setting makes the step rate too high",
    ),
    (13, GrblError::CheckDoor, "Safety door is open"),
    (
        14,
        GrblError::LineLengthExceeded,
        "Build info or startup line too long for EEPROM",
    ),
    (
        15,
        GrblError::TravelExceeded,
        "Jog target beyond machine travel",
    ),
    (
        16,
        GrblError::InvalidJogCommand,
        "Jog command without '=' or with forbidden G-code",
    ),
    (
        17,
        GrblError::LaserModeNeedsPwm,
        "Laser mode needs PWM output",
    ),
    (
        20,
        GrblError::UnsupportedCommand,
        "Unsupported or invalid G-code command",
    ),
    (
        21,
        GrblError::ModalGroupViolation,
        "Two commands of one modal group in a block",
    ),
    (
        22,
        GrblError::UndefinedFeedRate,
        "Feed rate not set or undefined",
    ),
    (
        23,
        GrblError::CommandValueNotInteger,
        "Command needs an integer value",
    ),
    (
        24,
        GrblError::AxisCommandConflict,
        "Two commands in the block both need the axis words",
    ),
    (25, GrblError::WordRepeated, "Word repeated in the block"),
    (
        26,
        GrblError::NoAxisWords,
        "Command needs axis words and none were given",
    ),
    (27, GrblError::InvalidLineNumber, "Line number out of range"),
    (
        28,
        GrblError::ValueWordMissing,
        "Command is missing its P or L word",
    ),
    (
        29,
        GrblError::UnsupportedCoordSys,
        "Work coordinate system not supported",
    ),
    (30, GrblError::G53InvalidMotionMode, "G53 needs G0 or G1"),
    (
        31,
        GrblError::AxisWordsExist,
        "Axis words given but nothing uses them",
    ),
    (
        32,
        GrblError::NoAxisWordsInPlane,
        "Arc needs an axis word in the selected plane",
    ),
    (33, GrblError::InvalidTarget, "Motion target is invalid"),
    (34, GrblError::ArcRadiusError, "Arc radius is invalid"),
    (
        35,
        GrblError::NoOffsetsInPlane,
        "Arc needs an offset word in the selected plane",
    ),
    (
        36,
        GrblError::UnusedWords,
        "Unused value words in the block",
    ),
    (
        37,
        GrblError::G43DynamicAxisError,
        "G43.1 offset not on the tool length axis (Z)",
    ),
    (
        38,
        GrblError::MaxValueExceeded,
        "Tool number above the maximum (255)",
    ),
];

impl GrblError {
    /// The number GRBL prints after `error:`.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The error with this number, if GRBL 1.1h defines one.
    pub fn from_code(code: u8) -> Option<GrblError> {
        ERROR_TABLE
            .iter()
            .find(|(c, _, _)| *c == code)
            .map(|(_, e, _)| *e)
    }

    /// A short description of the error.
    pub fn text(self) -> &'static str {
        ERROR_TABLE
            .iter()
            .find(|(_, e, _)| *e == self)
            .map(|(_, _, t)| *t)
            .unwrap_or("unknown error")
    }
}

impl fmt::Display for GrblError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "error:{} ({})", self.code(), self.text())
    }
}

impl std::error::Error for GrblError {}

/// An `ALARM:N` code as GRBL 1.1h reports it.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[repr(u8)]
pub enum AlarmCode {
    HardLimit = 1,
    SoftLimit = 2,
    AbortDuringCycle = 3,
    ProbeInitialState = 4,
    ProbeNoContact = 5,
    HomingReset = 6,
    HomingDoorOpened = 7,
    HomingPullOff = 8,
    HomingSwitchNotFound = 9,
    HomingDualAxis = 10,
}

/// GRBL's alarm table: code, variant, text, and whether machine position is lost.
pub const ALARM_TABLE: &[(u8, AlarmCode, &str, bool)] = &[
    (
        1,
        AlarmCode::HardLimit,
        "Hard limit switch hit; position lost",
        true,
    ),
    (
        2,
        AlarmCode::SoftLimit,
        "Target beyond soft limits; position kept",
        false,
    ),
    (
        3,
        AlarmCode::AbortDuringCycle,
        "Reset while moving; position lost, re-home",
        true,
    ),
    (
        4,
        AlarmCode::ProbeInitialState,
        "Probe not in its expected initial state",
        false,
    ),
    (5, AlarmCode::ProbeNoContact, "Probe made no contact", false),
    (6, AlarmCode::HomingReset, "Homing cycle reset", true),
    (
        7,
        AlarmCode::HomingDoorOpened,
        "Safety door opened during homing",
        true,
    ),
    (
        8,
        AlarmCode::HomingPullOff,
        "Homing pull-off did not clear the switch",
        true,
    ),
    (
        9,
        AlarmCode::HomingSwitchNotFound,
        "Homing switch not found",
        true,
    ),
    (
        10,
        AlarmCode::HomingDualAxis,
        "Second switch of a dual axis not found",
        true,
    ),
];

impl AlarmCode {
    /// The number GRBL prints after `ALARM:`.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The alarm with this number, if GRBL 1.1h defines one.
    pub fn from_code(code: u8) -> Option<AlarmCode> {
        ALARM_TABLE
            .iter()
            .find(|(c, ..)| *c == code)
            .map(|(_, a, ..)| *a)
    }

    /// A short description of the alarm.
    pub fn text(self) -> &'static str {
        ALARM_TABLE
            .iter()
            .find(|(_, a, ..)| *a == self)
            .map(|(_, _, t, _)| *t)
            .unwrap_or("unknown alarm")
    }

    /// Whether GRBL considers the machine position lost (homing needed to trust it again).
    pub fn position_lost(self) -> bool {
        ALARM_TABLE
            .iter()
            .find(|(_, a, ..)| *a == self)
            .map(|(.., lost)| *lost)
            .unwrap_or(true)
    }
}

impl fmt::Display for AlarmCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ALARM:{} ({})", self.code(), self.text())
    }
}

/// The `[MSG:…]` feedback messages GRBL 1.1h prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Feedback {
    /// After a hard or soft limit alarm: GRBL waits for a reset.
    CriticalEvent,
    /// Alarm state after reset or power-up.
    AlarmLock,
    /// `$X` in Alarm.
    AlarmUnlock,
    /// `$C` on.
    Enabled,
    /// `$C` off.
    Disabled,
    SafetyDoorAjar,
    /// Hard limit switch engaged at start-up.
    CheckLimits,
    /// M2/M30.
    ProgramEnd,
    /// `$RST=`.
    RestoreDefaults,
    /// Spindle restarting after a door or hold.
    SpindleRestore,
    /// `$SLP`.
    SleepMode,
}

/// Each feedback message and its exact text (inside `[MSG:` … `]`).
pub const FEEDBACK_TABLE: &[(Feedback, &str)] = &[
    (Feedback::CriticalEvent, "Reset to continue"),
    (Feedback::AlarmLock, "'$H'|'$X' to unlock"),
    (Feedback::AlarmUnlock, "Caution: Unlocked"),
    (Feedback::Enabled, "Enabled"),
    (Feedback::Disabled, "Disabled"),
    (Feedback::SafetyDoorAjar, "Check Door"),
    (Feedback::CheckLimits, "Check Limits"),
    (Feedback::ProgramEnd, "Pgm End"),
    (Feedback::RestoreDefaults, "Restoring defaults"),
    (Feedback::SpindleRestore, "Restoring spindle"),
    (Feedback::SleepMode, "Sleeping"),
];

impl Feedback {
    pub fn text(self) -> &'static str {
        FEEDBACK_TABLE
            .iter()
            .find(|(f, _)| *f == self)
            .map(|(_, t)| *t)
            .unwrap_or("")
    }

    pub fn from_text(text: &str) -> Option<Feedback> {
        FEEDBACK_TABLE
            .iter()
            .find(|(_, t)| *t == text)
            .map(|(f, _)| *f)
    }
}

/// The `$` help text (inside `[HLP:` … `]`).
pub const HELP_TEXT: &str = "$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x";
/// The version and build date `$I` reports (`[VER:1.1h.20190830:]`).
pub const VERSION: &str = "1.1h";
pub const BUILD_DATE: &str = "20190830";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_table_round_trips_and_skips_18_19() {
        for code in 0..=255u8 {
            match GrblError::from_code(code) {
                Some(e) => {
                    assert_eq!(e.code(), code);
                    assert!(!e.text().is_empty());
                }
                None => assert!(code == 0 || code == 18 || code == 19 || code > 38),
            }
        }
        assert_eq!(ERROR_TABLE.len(), 36);
    }

    #[test]
    fn alarm_table_round_trips() {
        for code in 1..=10u8 {
            let a = AlarmCode::from_code(code).unwrap();
            assert_eq!(a.code(), code);
        }
        assert!(AlarmCode::from_code(0).is_none());
        assert!(AlarmCode::from_code(11).is_none());
        assert!(!AlarmCode::SoftLimit.position_lost());
        assert!(AlarmCode::HardLimit.position_lost());
    }

    #[test]
    fn feedback_texts_round_trip() {
        for &(f, t) in FEEDBACK_TABLE {
            assert_eq!(f.text(), t);
            assert_eq!(Feedback::from_text(t), Some(f));
        }
        assert_eq!(Feedback::from_text("nope"), None);
    }

    #[test]
    fn display_names_the_code() {
        assert!(GrblError::WordRepeated.to_string().starts_with("error:25 "));
        assert!(AlarmCode::ProbeNoContact
            .to_string()
            .starts_with("ALARM:5 "));
    }
}
