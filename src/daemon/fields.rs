//! The rules a value from a client must meet before the daemon acts on it or stores it.
//!
//! Each kind of field has one rule here, and [`check_request`] says which rule each field of
//! each request follows, so a new request variant gets its checks by listing its fields. A
//! string the daemon stores is later printed to operators' terminals, so none may carry
//! control characters (terminal escapes), and none may be unboundedly long.

use std::path::Path;

use thiserror::Error;

use super::api::Request;

/// Longest job name, in characters (the same for `JOB.toml` and the API).
pub const NAME_MAX_CHARS: usize = 200;
/// Longest path accepted, in bytes (Linux's PATH_MAX).
pub const PATH_MAX_BYTES: usize = 4096;
/// Largest feed override change of one request, percent points.
pub const FEED_CHANGE_MAX: u32 = 100;

#[derive(Debug, Error, PartialEq)]
#[error("{field}: {message}")]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

fn err(field: &str, message: String) -> FieldError {
    FieldError {
        field: field.into(),
        message,
    }
}

/// A name shown in job lists: at most [`NAME_MAX_CHARS`] characters, no control characters.
pub fn name(field: &str, v: &str) -> Result<(), FieldError> {
    let chars = v.chars().count();
    if chars > NAME_MAX_CHARS || v.chars().any(char::is_control) {
        return Err(err(
            field,
            format!(
                "at most {NAME_MAX_CHARS} characters, no control characters (got {chars} characters{})",
                first_control(v)
                    .map(|c| format!(", {}", c.escape_unicode()))
                    .unwrap_or_default()
            ),
        ));
    }
    Ok(())
}

/// A path: at most [`PATH_MAX_BYTES`] bytes, no control characters.
pub fn path(field: &str, v: &Path) -> Result<(), FieldError> {
    let s = v.to_string_lossy();
    if s.len() > PATH_MAX_BYTES {
        return Err(err(
            field,
            format!("a path of at most {PATH_MAX_BYTES} bytes, got {}", s.len()),
        ));
    }
    if let Some(c) = first_control(&s) {
        return Err(err(
            field,
            format!(
                "a path must not contain control characters (found {})",
                c.escape_unicode()
            ),
        ));
    }
    Ok(())
}

/// A document such as a `JOB.toml` text: lines, tabs allowed, no other control characters.
/// Its length is bounded by the request line limit.
pub fn document(field: &str, v: &str) -> Result<(), FieldError> {
    match v
        .char_indices()
        .find(|&(_, c)| c.is_control() && !matches!(c, '\n' | '\r' | '\t'))
    {
        Some((at, c)) => Err(err(
            field,
            format!(
                "control character {} at byte {at}: only newlines and tabs are allowed",
                c.escape_unicode()
            ),
        )),
        None => Ok(()),
    }
}

/// A feed override change: ±1 ..= ±[`FEED_CHANGE_MAX`] percent points. The magnitude is
/// taken without overflow (`i32::MIN` has no positive counterpart).
pub fn feed_change(field: &str, v: i32) -> Result<(), FieldError> {
    if v == 0 || v.unsigned_abs() > FEED_CHANGE_MAX {
        return Err(err(
            field,
            format!("{v}: give a change of ±1..={FEED_CHANGE_MAX} percent"),
        ));
    }
    Ok(())
}

fn first_control(s: &str) -> Option<char> {
    s.chars().find(|c| c.is_control())
}

/// Checks every field of `req` against its rule.
pub fn check_request(req: &Request) -> Result<(), FieldError> {
    match req {
        Request::Submit {
            job_toml,
            gcode,
            base_dir,
            name: job_name,
        } => {
            if let Some(t) = job_toml {
                document("job_toml", t)?;
            }
            if let Some(p) = gcode {
                path("gcode", p)?;
            }
            if let Some(p) = base_dir {
                path("base_dir", p)?;
            }
            if let Some(n) = job_name {
                name("name", n)?;
            }
            Ok(())
        }
        Request::Override { feed } => feed_change("override feed", *feed),
        // Numbers only: a job id or line the store looks up and refuses when unknown.
        Request::ResumeJob { .. } => Ok(()),
        // Typed axes: serde already refused anything else; three at most, each once.
        Request::Zero { axes } => {
            let mut seen = Vec::with_capacity(axes.len());
            for a in axes {
                if seen.contains(a) {
                    return Err(err("axes", format!("{a:?} is named twice")));
                }
                seen.push(*a);
            }
            Ok(())
        }
        Request::Status
        | Request::Jobs
        | Request::Hold
        | Request::Resume
        | Request::Abort
        | Request::Unlock
        | Request::ResumeQueue
        | Request::Clear
        | Request::Home
        | Request::Subscribe => Ok(()),
    }
}

/// A string made safe for a terminal: control characters (escapes, newlines, bells) are
/// shown as `\u{..}` instead of acted on.
pub fn printable(s: &str) -> std::borrow::Cow<'_, str> {
    if !s.chars().any(char::is_control) {
        return std::borrow::Cow::Borrowed(s);
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        if c.is_control() {
            out.extend(c.escape_unicode());
        } else {
            out.push(c);
        }
    }
    std::borrow::Cow::Owned(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules() {
        assert!(name("name", &"é".repeat(200)).is_ok());
        let e = name("name", &"é".repeat(201)).unwrap_err().to_string();
        assert!(
            e.starts_with("name: at most 200") && e.contains("201"),
            "{e}"
        );
        let e = name("name", "a\u{1b}[2J").unwrap_err().to_string();
        assert!(e.contains("\\u{1b}"), "{e}");
        assert!(path("gcode", Path::new("/srv/a.nc")).is_ok());
        assert!(path("gcode", Path::new("/srv/a\n.nc")).is_err());
        assert!(path("gcode", Path::new(&"a".repeat(4097))).is_err());
        assert!(document("job_toml", "a = 1\r\n\tb = 2\n").is_ok());
        assert!(document("job_toml", "a = \"\u{7}\"").is_err());
        for ok in [-100, -1, 1, 100] {
            assert!(feed_change("feed", ok).is_ok(), "{ok}");
        }
        for bad in [i32::MIN, i32::MIN + 1, -101, 0, 101, i32::MAX] {
            let e = feed_change("feed", bad).unwrap_err().to_string();
            assert!(e.contains(&bad.to_string()), "{e}");
        }
        assert_eq!(printable("plain"), "plain");
        assert_eq!(printable("a\u{1b}[2Jb\n"), "a\\u{1b}[2Jb\\u{a}");
    }
}
