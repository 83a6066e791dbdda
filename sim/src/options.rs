//! GRBL's compile-time build options, as `$I` reports them in `[OPT:letters,blocks,rx]`.
//!
//! The letters are GRBL 1.1h's (`report.c`): a letter is printed for each feature a build
//! has, in a fixed order. The default is GRBL's default `config.h` build, which reports
//! `[OPT:V,15,128]`. Only the letters that change what a sender sees act here: `M` (mist
//! coolant: `M7` and 0xA1), `N` (line numbers: `Ln:` in status reports), `+` (a safety
//! door input pin), `E` and `W` (no planner sync before EEPROM writes / offset changes).

use std::fmt;
use std::str::FromStr;

/// The option letters in the order GRBL prints them, with what each one means.
pub const LETTERS: [(char, &str); 22] = [
    ('V', "variable spindle"),
    ('N', "line numbers"),
    ('M', "mist coolant (M7)"),
    ('C', "CoreXY"),
    ('P', "parking"),
    ('Z', "homing sets the origin"),
    ('H', "single-axis homing commands"),
    ('T', "two limit switches on an axis"),
    ('A', "feed override during probe cycles"),
    ('D', "spindle direction pin as enable"),
    ('0', "spindle enable off at zero speed"),
    ('S', "software limit pin debouncing"),
    ('R', "parking override control"),
    ('+', "safety door input pin"),
    ('*', "restore-all (`$RST=*`) disabled"),
    ('$', "restore of `$` settings disabled"),
    ('#', "restore of parameters disabled"),
    ('I', "build info write disabled"),
    ('E', "no planner sync before EEPROM writes"),
    ('W', "no planner sync on work offset changes"),
    ('L', "homing does not lock at power-up"),
    ('2', "dual-axis motors"),
];

/// A `--options` value that is not a set of GRBL option letters.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("build options {text:?}: {why} (letters: VNMCPZHTAD0SR+*$#IEWL2, optionally followed by ,blocks,rx as `$I` prints them)")]
pub struct BuildOptionsError {
    pub text: String,
    pub why: String,
}

/// The build's option letters (a set: stored in GRBL's print order).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BuildOptions {
    letters: String,
}

impl Default for BuildOptions {
    /// GRBL 1.1h's default build: variable spindle only.
    fn default() -> Self {
        BuildOptions {
            letters: "V".into(),
        }
    }
}

impl BuildOptions {
    /// Whether the build has option `letter`.
    pub fn has(&self, letter: char) -> bool {
        self.letters.contains(letter)
    }
    /// The letters, in GRBL's order.
    pub fn letters(&self) -> &str {
        &self.letters
    }
    /// Mist coolant (`M`): `M7` is accepted and 0xA1 toggles mist.
    pub fn mist(&self) -> bool {
        self.has('M')
    }
    /// Line numbers (`N`): status reports carry `Ln:`.
    pub fn line_numbers(&self) -> bool {
        self.has('N')
    }
    /// A safety door input pin (`+`).
    pub fn door_pin(&self) -> bool {
        self.has('+')
    }
    /// The planner is emptied before an EEPROM write (unless `E`).
    pub fn sync_eeprom(&self) -> bool {
        !self.has('E')
    }
    /// The planner is emptied before a work offset changes (unless `W`).
    pub fn sync_wco(&self) -> bool {
        !self.has('W')
    }
    /// The `$I` line: `[OPT:letters,blocks,rx]`.
    pub fn report_line(&self, blocks: usize, rx: usize) -> String {
        format!("[OPT:{},{blocks},{rx}]", self.letters)
    }
}

impl FromStr for BuildOptions {
    type Err = BuildOptionsError;

    /// `VM`, `V,15,128` or `[OPT:V,15,128]`: the letters (in any order, each at most
    /// once); the block and RX counts, if given, must be this sim's (15 and 128).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |why: String| BuildOptionsError {
            text: s.to_string(),
            why,
        };
        let body = s.trim();
        let body = body
            .strip_prefix("[OPT:")
            .and_then(|b| b.strip_suffix(']'))
            .unwrap_or(body);
        let mut parts = body.split(',');
        let letters = parts.next().unwrap_or("");
        let rest: Vec<&str> = parts.collect();
        match rest.as_slice() {
            [] => {}
            [blocks, rx] => {
                let want = [crate::planner::PLANNER_BLOCKS, crate::link::RX_BUFFER_SIZE];
                for (what, (got, want)) in ["planner blocks", "RX bytes"]
                    .iter()
                    .zip([blocks, rx].into_iter().zip(want))
                {
                    if got.trim().parse::<usize>().ok() != Some(want) {
                        return Err(err(format!("{what} {got:?}: this sim has {want}")));
                    }
                }
            }
            _ => return Err(err("expected letters or letters,blocks,rx".into())),
        }
        let mut seen = String::new();
        for c in letters.chars() {
            if !LETTERS.iter().any(|&(l, _)| l == c) {
                return Err(err(format!("unknown option letter {c:?}")));
            }
            if seen.contains(c) {
                return Err(err(format!("option letter {c:?} given twice")));
            }
            seen.push(c);
        }
        let letters = LETTERS
            .iter()
            .map(|&(l, _)| l)
            .filter(|l| seen.contains(*l))
            .collect();
        Ok(BuildOptions { letters })
    }
}

impl fmt::Display for BuildOptions {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.letters)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_grbls_default_build() {
        let o = BuildOptions::default();
        assert_eq!(o.report_line(15, 128), "[OPT:V,15,128]");
        assert!(!o.mist() && o.sync_eeprom() && o.sync_wco() && !o.door_pin());
    }

    #[test]
    fn parses_letters_and_opt_lines_in_grbl_order() {
        let o: BuildOptions = "MV".parse().unwrap();
        assert_eq!(o.letters(), "VM");
        assert!(o.mist());
        let o: BuildOptions = "[OPT:VN+,15,128]".parse().unwrap();
        assert_eq!(o.letters(), "VN+");
        assert!(o.line_numbers() && o.door_pin());
        let o: BuildOptions = "V,15,128".parse().unwrap();
        assert_eq!(o, BuildOptions::default());
        let o: BuildOptions = "".parse().unwrap();
        assert_eq!(o.report_line(15, 128), "[OPT:,15,128]");
    }

    #[test]
    fn refuses_unknown_or_repeated_letters_and_other_sizes() {
        for bad in ["VX", "VV", "V,16,128", "V,15,256", "V,15"] {
            let e = bad.parse::<BuildOptions>().unwrap_err();
            assert_eq!(e.text, bad);
        }
    }
}
