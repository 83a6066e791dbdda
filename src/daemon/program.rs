//! The checking stage for a program: what may be streamed to the mill at all.
//!
//! Stream-level rules (the line buffer, characters GRBL would take as realtime commands, `$`
//! system commands that would change settings or home mid-job) and GRBL's own syntax check of
//! each block, so that a typo fails the job before any motion rather than halfway. Checks
//! that need the modal state (error:22 and the like) are left to the mill, whose errors stop
//! the job at that line. [`check_options`] holds the program against the build options the
//! connected mill reports (`$I`), from the protocol crate's option table.

use thiserror::Error;

use isomill_protocol::program::strip_line;
use isomill_protocol::{parse_block, BuildOptions, MAX_LINE_CHARS};

use super::link::Program;

#[derive(Debug, Error, PartialEq)]
pub enum ProgramError {
    #[error("{file}: line {line}: {message}")]
    Line {
        file: String,
        line: u64,
        message: String,
    },
    #[error("{file}: no G-code to run")]
    Empty { file: String },
}

/// Strips `( … )` and `; …` comments and surrounding blanks.
fn strip_comments(line: &str) -> Result<String, &'static str> {
    let mut out = String::with_capacity(line.len());
    let mut in_paren = false;
    for ch in line.chars() {
        match (in_paren, ch) {
            (false, ';') => break,
            (false, '(') => in_paren = true,
            (true, ')') => in_paren = false,
            (true, _) => {}
            (false, c) => out.push(c),
        }
    }
    if in_paren {
        return Err("comment `(` is not closed on its line");
    }
    Ok(out.trim().to_string())
}

/// Checks a job's G-code text and numbers its lines; `from_line` skips the lines up to and
/// including that one (a resumed job).
pub fn prepare(text: &str, file: &str, from_line: u64) -> Result<Program, ProgramError> {
    let all = code_lines(text, file)?;
    let lines: Vec<_> = all
        .lines
        .into_iter()
        .filter(|(n, _)| *n > from_line)
        .collect();
    if lines.is_empty() {
        return Err(ProgramError::Empty { file: file.into() });
    }
    Ok(Program {
        lines,
        total: all.total,
        done_before: from_line,
        watch: None,
    })
}

/// Checks a whole G-code text: every line with code, numbered as in the file.
pub fn code_lines(text: &str, file: &str) -> Result<Program, ProgramError> {
    let mut lines = Vec::new();
    let mut total = 0u64;
    for (i, raw) in text.lines().enumerate() {
        let n = i as u64 + 1;
        total = n;
        let err = |message: String| ProgramError::Line {
            file: file.into(),
            line: n,
            message,
        };
        if let Some(c) = raw
            .chars()
            .find(|c| !c.is_ascii() || (c.is_ascii_control() && *c != '\t' && *c != '\r'))
        {
            return Err(err(format!(
                "character {:?} is not allowed (GRBL takes it as a realtime command or noise)",
                c
            )));
        }
        let code = strip_comments(raw).map_err(|m| err(m.into()))?;
        if code.is_empty() {
            continue;
        }
        if let Some(c) = code.chars().find(|c| matches!(c, '?' | '!' | '~')) {
            return Err(err(format!(
                "`{c}` is a realtime command to GRBL and must not appear in a program"
            )));
        }
        if code.starts_with('$') {
            return Err(err(
                "`$` system commands are not allowed in a job (settings, homing, jogging)".into(),
            ));
        }
        let kept = strip_line(&code).1;
        if kept > MAX_LINE_CHARS {
            return Err(err(format!(
                "{kept} characters without spaces; GRBL accepts at most {MAX_LINE_CHARS} per line"
            )));
        }
        if let Err(e) = parse_block(&code) {
            return Err(err(format!(
                "GRBL would refuse this line: error:{} ({})",
                e.code(),
                e.text()
            )));
        }
        lines.push((n, code));
    }
    if lines.is_empty() {
        return Err(ProgramError::Empty { file: file.into() });
    }
    Ok(Program {
        lines,
        total,
        done_before: 0,
        watch: None,
    })
}

/// Refuses the first line the mill's build would refuse or run differently (M7 without the
/// `M` option, and the like).
pub fn check_options(
    lines: &[(u64, String)],
    file: &str,
    options: &BuildOptions,
) -> Result<(), ProgramError> {
    for (n, code) in lines {
        let Ok(b) = parse_block(code) else { continue };
        if let Some(r) = options.refusal(&b) {
            return Err(ProgramError::Line {
                file: file.into(),
                line: *n,
                message: format!("{r} (`[OPT:{}]`)", options.codes()),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_and_skips() {
        let p = prepare(
            "G21 G90 ; metric\n\n(setup)\nG0 Z5\nG1 X1 F100\n",
            "a.nc",
            0,
        )
        .unwrap();
        assert_eq!(p.total, 5);
        assert_eq!(
            p.lines,
            vec![
                (1, "G21 G90".to_string()),
                (4, "G0 Z5".to_string()),
                (5, "G1 X1 F100".to_string())
            ]
        );
        let p = prepare("G21\nG0 Z5\nG1 X1 F100\n", "a.nc", 2).unwrap();
        assert_eq!(p.lines, vec![(3, "G1 X1 F100".to_string())]);
    }

    #[test]
    fn build_options() {
        let p = prepare("G21\nS1000 M3\nM7\nG0 Z5\n", "a.nc", 0).unwrap();
        let e = check_options(&p.lines, "a.nc", &BuildOptions::new("V")).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, ProgramError::Line { line: 3, .. }), "{text}");
        assert!(text.contains("M7") && text.contains("`M`"), "{text}");
        check_options(&p.lines, "a.nc", &BuildOptions::new("VM")).unwrap();
    }

    #[test]
    fn refuses_with_line() {
        let cases = [
            ("G0 X1\nG1 X2 ?\n", 2),
            ("$H\n", 1),
            ("G0\nG0\nG1 (open\n", 3),
            ("G0 X\u{e9}\n", 1),
            ("G0 X1\nG1 X1 X2 F100\n", 2),
            ("G0 X1\nG0 Z5\nG1 Q\n", 3),
        ];
        for (text, line) in cases {
            match prepare(text, "a.nc", 0) {
                Err(ProgramError::Line { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: {other:?}"),
            }
        }
        let long = format!("G1 X{}\n", "1".repeat(90));
        assert!(prepare(&long, "a.nc", 0).is_err());
        // Spaces do not count against the line buffer: GRBL drops them.
        let spaced = format!("G1 X1 {}F100\n", " ".repeat(90));
        assert!(prepare(&spaced, "a.nc", 0).is_ok());
        assert!(matches!(
            prepare("(only)\n", "a.nc", 0),
            Err(ProgramError::Empty { .. })
        ));
    }
}
