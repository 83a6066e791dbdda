//! The API's wire format: one JSON object per line each way.
//!
//! A request is `{"cmd": "...", ...}` with an optional `"token"` (required on TCP). A reply is
//! `{"ok": true, ...}` with the fields of the request's [`Answer`], or
//! `{"ok": false, "error": "..."}` ([`Reply`]). After `subscribe`, the daemon sends
//! `{"event": ...}` lines ([`Event`]) until the client goes away. The daemon writes these
//! types and the client reads the same ones.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use thiserror::Error;
use tokio::io::{AsyncBufRead, AsyncBufReadExt};

use super::journal::JobRecord;
use super::link::{MillStatus, SetupDone};
use super::position::PositionTrust;
use super::store::Unreadable;

/// Longest request line accepted, newline excluded.
pub const MAX_REQUEST: usize = 64 * 1024;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Request {
    /// Either the text of a `JOB.toml` (relative paths taken from `base_dir`) or the path of
    /// a G-code file.
    Submit {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        job_toml: Option<String>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        gcode: Option<PathBuf>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        base_dir: Option<PathBuf>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        name: Option<String>,
    },
    Status,
    Jobs,
    Hold,
    Resume,
    Abort,
    Unlock,
    /// Feed override change in percent points (GRBL steps of 10 and 1).
    Override {
        feed: i32,
    },
    /// `from_line`: resume after this line; default the last line known executed.
    /// `position_confirmed`: the operator has homed or set work zero since the mill may have
    /// lost its position, and checked it; without it such a resume is refused.
    ResumeJob {
        id: u64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        from_line: Option<u64>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        position_confirmed: bool,
    },
    /// The homing cycle (`$H`); refused while a job streams or is held.
    Home,
    /// G54 work zero at the tool's present position on these axes (all when empty);
    /// refused while a job streams or is held.
    Zero {
        #[serde(default)]
        axes: Vec<Axis>,
    },
    ResumeQueue,
    Clear,
    Subscribe,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaemonStatus {
    /// Why the queue is stopped; `None` while it runs.
    pub queue_stopped: Option<String>,
    pub active: Option<JobRecord>,
    pub queued: usize,
    pub mill: MillStatus,
    /// Whether the mill's machine position can be trusted.
    #[serde(default)]
    pub position: PositionTrust,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// Records made a few times a second and serialised at once: boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
#[serde(tag = "event", rename_all = "kebab-case")]
pub enum Event {
    /// A job changed stage or made progress.
    Job { job: JobRecord },
    /// The mill's state changed.
    Mill { mill: MillStatus },
    /// Subscribers that fall behind lose events; this says how many.
    Lagged { missed: u64 },
}

#[derive(Debug, Error, PartialEq)]
pub enum RequestError {
    #[error("request is longer than {MAX_REQUEST} bytes")]
    TooLong,
    #[error("request is not UTF-8")]
    NotUtf8,
    #[error("bad request: {0}")]
    BadJson(String),
    #[error("unauthorized: a valid token is required")]
    Unauthorized,
}

/// Reads one line of at most `max` bytes (newline excluded). `Ok(None)` at a clean end of
/// stream. A longer line is an error and the rest of it is not read: the caller closes.
pub async fn read_line_limited<R>(
    r: &mut R,
    max: usize,
) -> std::io::Result<Result<Option<Vec<u8>>, RequestError>>
where
    R: AsyncBufRead + Unpin,
{
    let mut line = Vec::new();
    loop {
        let buf = r.fill_buf().await?;
        if buf.is_empty() {
            // EOF: a last line without newline still counts.
            return Ok(Ok((!line.is_empty()).then_some(line)));
        }
        let (chunk, done) = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => (&buf[..i], Some(i + 1)),
            None => (buf, None),
        };
        if line.len() + chunk.len() > max {
            return Ok(Err(RequestError::TooLong));
        }
        line.extend_from_slice(chunk);
        let used = done.unwrap_or(buf.len());
        r.consume(used);
        if done.is_some() {
            if line.last() == Some(&b'\r') {
                line.pop();
            }
            return Ok(Ok(Some(line)));
        }
    }
}

/// Compares secrets in time that depends only on their lengths, so that a network client
/// cannot find the token byte by byte from response times.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let diff = a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y));
    std::hint::black_box(diff) == 0
}

/// Parses a request line; returns the token it carried (if any) with the request.
pub fn parse_request(line: &[u8]) -> Result<(Option<String>, Request), RequestError> {
    let text = std::str::from_utf8(line).map_err(|_| RequestError::NotUtf8)?;
    let mut v: Value =
        serde_json::from_str(text).map_err(|e| RequestError::BadJson(e.to_string()))?;
    let obj = v
        .as_object_mut()
        .ok_or_else(|| RequestError::BadJson("a request is a JSON object".into()))?;
    let token = match obj.remove("token") {
        None => None,
        Some(Value::String(s)) => Some(s),
        Some(_) => return Err(RequestError::BadJson("`token` must be a string".into())),
    };
    if !obj.contains_key("cmd") {
        return Err(RequestError::BadJson("missing field `cmd`".into()));
    }
    let keys: Vec<String> = obj.keys().cloned().collect();
    let req: Request =
        serde_json::from_value(v).map_err(|e| RequestError::BadJson(e.to_string()))?;
    // serde ignores extra fields on variants without fields; refuse them like the others,
    // since a misspelt argument silently dropped is a wrong command.
    if let Ok(Value::Object(back)) = serde_json::to_value(&req) {
        if back.len() == 1 {
            if let Some(extra) = keys.iter().find(|k| *k != "cmd") {
                return Err(RequestError::BadJson(format!(
                    "unknown field `{extra}` for `{}`",
                    back["cmd"].as_str().unwrap_or_default()
                )));
            }
        }
    }
    Ok((token, req))
}

/// `submit`, `resume-job`: the job queued.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Queued {
    pub job: JobRecord,
    /// What the operator does next, when the job does not run by itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// `status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReply {
    pub status: DaemonStatus,
}

/// `jobs`: every job, and the job directories whose journal cannot be read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobList {
    pub jobs: Vec<JobRecord>,
    #[serde(default)]
    pub unreadable: Vec<Unreadable>,
}

/// `abort`: the job aborted, if one was running (the mill is stopped either way).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aborting {
    pub aborting: Option<u64>,
}

/// `clear`: the queued jobs aborted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cleared {
    pub aborted: Vec<u64>,
}

/// `home`, `zero`: what the mill did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Operated {
    pub done: SetupDone,
}

/// `subscribe`: events follow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Subscribed {
    pub subscribed: bool,
}

/// A request that answers nothing but that it was done (or handed to the mill).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Empty {}

/// The answer to a request that succeeded. On the wire its fields sit beside `"ok": true`;
/// which variant a reply holds follows from the request ([`Answer::parse`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
// Made once per request and serialised at once: boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
#[serde(untagged)]
pub enum Answer {
    Queued(Queued),
    Status(StatusReply),
    Jobs(JobList),
    Aborting(Aborting),
    Cleared(Cleared),
    Operated(Operated),
    Subscribed(Subscribed),
    Empty(Empty),
}

impl Answer {
    /// Reads the answer to `req` from the fields of an `ok` reply.
    pub fn parse(req: &Request, fields: Value) -> Result<Answer, serde_json::Error> {
        use serde_json::from_value as from;
        Ok(match req {
            Request::Submit { .. } | Request::ResumeJob { .. } => Answer::Queued(from(fields)?),
            Request::Status => Answer::Status(from(fields)?),
            Request::Jobs => Answer::Jobs(from(fields)?),
            Request::Abort => Answer::Aborting(from(fields)?),
            Request::Clear => Answer::Cleared(from(fields)?),
            Request::Home | Request::Zero { .. } => Answer::Operated(from(fields)?),
            Request::Subscribe => Answer::Subscribed(from(fields)?),
            Request::Hold
            | Request::Resume
            | Request::Unlock
            | Request::Override { .. }
            | Request::ResumeQueue => Answer::Empty(from(fields)?),
        })
    }
}

/// One reply line: `{"ok": true, <answer's fields>}` or `{"ok": false, "error": "..."}`.
#[derive(Debug, Clone, PartialEq)]
// Made once per request and serialised at once: boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
pub enum Reply {
    Ok(Answer),
    Err(String),
}

impl Reply {
    pub fn error(message: impl std::fmt::Display) -> Reply {
        Reply::Err(message.to_string())
    }

    /// Reads a reply line's JSON: the answer `req` expects, or the daemon's message.
    pub fn parse(req: &Request, mut v: Value) -> Result<Reply, serde_json::Error> {
        let obj = v
            .as_object_mut()
            .ok_or_else(|| serde::de::Error::custom("a reply is a JSON object"))?;
        match obj.remove("ok") {
            Some(Value::Bool(true)) => Ok(Reply::Ok(Answer::parse(req, v)?)),
            Some(Value::Bool(false)) => {
                let ErrorFields { error } = serde_json::from_value(v)?;
                Ok(Reply::Err(error))
            }
            _ => Err(serde::de::Error::custom("a reply has `ok`: true or false")),
        }
    }
}

#[derive(Serialize, Deserialize)]
struct ErrorFields {
    error: String,
}

impl Serialize for Reply {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Ok<'a> {
            ok: bool,
            #[serde(flatten)]
            answer: &'a Answer,
        }
        #[derive(Serialize)]
        struct Err<'a> {
            ok: bool,
            error: &'a str,
        }
        match self {
            Reply::Ok(answer) => Ok { ok: true, answer }.serialize(s),
            Reply::Err(error) => Err { ok: false, error }.serialize(s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_names_problems() {
        let (tok, r) = parse_request(br#"{"cmd":"override","feed":10,"token":"abc"}"#).unwrap();
        assert_eq!(tok.as_deref(), Some("abc"));
        assert_eq!(r, Request::Override { feed: 10 });
        let e = parse_request(br#"{"cmd":"launch"}"#).unwrap_err();
        assert!(e.to_string().contains("launch"), "{e}");
        let (_, r) = parse_request(br#"{"cmd":"resume-job","id":3}"#).unwrap();
        assert_eq!(
            r,
            Request::ResumeJob {
                id: 3,
                from_line: None,
                position_confirmed: false,
            }
        );
        let (_, r) =
            parse_request(br#"{"cmd":"resume-job","id":3,"position_confirmed":true}"#).unwrap();
        assert!(matches!(
            r,
            Request::ResumeJob {
                position_confirmed: true,
                ..
            }
        ));
        let (_, r) = parse_request(br#"{"cmd":"zero","axes":["x","z"]}"#).unwrap();
        assert_eq!(
            r,
            Request::Zero {
                axes: vec![Axis::X, Axis::Z]
            }
        );
        let (_, r) = parse_request(br#"{"cmd":"zero"}"#).unwrap();
        assert_eq!(r, Request::Zero { axes: vec![] });
        let e = parse_request(br#"{"cmd":"zero","axes":["w"]}"#).unwrap_err();
        assert!(e.to_string().contains('w'), "{e}");
        let e = parse_request(br#"{"cmd":"home","axes":["x"]}"#).unwrap_err();
        assert!(e.to_string().contains("axes"), "{e}");
        let e = parse_request(br#"{"cmd":"resume-job","from_line":3}"#).unwrap_err();
        assert!(e.to_string().contains("id"), "{e}");
        let e = parse_request(br#"{"cmd":"status","extra":1}"#).unwrap_err();
        assert!(e.to_string().contains("extra"), "{e}");
        assert!(matches!(
            parse_request(b"[1]"),
            Err(RequestError::BadJson(_))
        ));
        assert_eq!(parse_request(&[0xff, 0xfe]), Err(RequestError::NotUtf8));
    }

    #[test]
    fn replies_read_back_into_the_types_they_were_written_from() {
        use crate::daemon::job::JobSource;
        let job = JobRecord::new(
            4,
            "j".into(),
            JobSource::Gcode {
                path: "/in/a.nc".into(),
            },
            0,
        );
        let cases = [
            (
                Request::Jobs,
                Answer::Jobs(JobList {
                    jobs: vec![job.clone()],
                    unreadable: vec![],
                }),
            ),
            (
                Request::Clear,
                Answer::Cleared(Cleared {
                    aborted: vec![2, 3],
                }),
            ),
            (
                Request::Abort,
                Answer::Aborting(Aborting { aborting: None }),
            ),
            (
                Request::ResumeJob {
                    id: 1,
                    from_line: None,
                    position_confirmed: false,
                },
                Answer::Queued(Queued {
                    job,
                    note: Some("n".into()),
                }),
            ),
            (Request::Hold, Answer::Empty(Empty {})),
        ];
        for (req, answer) in cases {
            let reply = Reply::Ok(answer);
            let v = serde_json::to_value(&reply).unwrap();
            assert_eq!(v["ok"], true, "{v}");
            assert_eq!(Reply::parse(&req, v).unwrap(), reply);
        }
        // The wire keeps its shape: the answer's fields beside `ok`.
        let line = serde_json::to_string(&Reply::Ok(Answer::Cleared(Cleared { aborted: vec![5] })))
            .unwrap();
        assert_eq!(line, r#"{"ok":true,"aborted":[5]}"#);
        let line = serde_json::to_string(&Reply::error("no")).unwrap();
        assert_eq!(line, r#"{"ok":false,"error":"no"}"#);
        let e = serde_json::from_str(&line).unwrap();
        assert_eq!(
            Reply::parse(&Request::Status, e).unwrap(),
            Reply::Err("no".into())
        );
        // A reply without the answer the request expects is not taken for one.
        let v = serde_json::json!({"ok": true, "aborted": [1]});
        assert!(Reply::parse(&Request::Status, v).is_err());
    }

    #[test]
    fn ct_eq() {
        assert!(constant_time_eq(b"abcdef", b"abcdef"));
        assert!(!constant_time_eq(b"abcdef", b"abcdeg"));
        assert!(!constant_time_eq(b"abc", b"abcdef"));
    }

    #[tokio::test]
    async fn line_limit() {
        let data = b"short\nxxxxxxxxxx\n".to_vec();
        let mut r = tokio::io::BufReader::with_capacity(4, &data[..]);
        assert_eq!(
            read_line_limited(&mut r, 8).await.unwrap(),
            Ok(Some(b"short".to_vec()))
        );
        assert_eq!(
            read_line_limited(&mut r, 8).await.unwrap(),
            Err(RequestError::TooLong)
        );
        let mut r = tokio::io::BufReader::new(&b"last"[..]);
        assert_eq!(
            read_line_limited(&mut r, 8).await.unwrap(),
            Ok(Some(b"last".to_vec()))
        );
        assert_eq!(read_line_limited(&mut r, 8).await.unwrap(), Ok(None));
    }
}
