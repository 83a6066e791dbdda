//! Why a job stopped short: one variant per cause, carried from the place that saw it through
//! the journal, the API and the CLI, so that nothing downstream reads a cause out of a text.
//!
//! A reason fixes the stage the job ends in ([`StopReason::stage`]): the operator's abort and
//! clear end `aborted`, a lost link and a stopped daemon end `interrupted` (the job may be
//! resumed once the mill is back), everything else ends `failed`.
//!
//! Journals written when reasons were plain text still load: such a text becomes
//! [`StopReason::Recorded`], shown as it was written and never taken apart.

use std::fmt;

use isomill_protocol::session::Failure;
use serde::{Deserialize, Deserializer, Serialize};

use super::job::Stage;

/// The check that refused a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Check {
    /// The program's text: blocks that do not parse, a file that cannot be read.
    Program,
    /// The mill's build options (`[OPT:…]`) against what the program uses.
    Options,
    /// Every move against the machine travel and the stock.
    Bounds,
    /// Jobs need the mill's soft limits on (`$20=1`) unless the config opts out.
    SoftLimits,
    /// Reading the mill's offsets, options and settings before the job.
    MillSetup,
    /// A mill connected and free to take the program.
    Link,
    /// A resumed job streams only while the mill's position is trusted.
    Position,
    /// The mill's status reports against the program's geometry, while it streams.
    Watch,
}

impl fmt::Display for Check {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Check::Program => "program",
            Check::Options => "build options",
            Check::Bounds => "bounds",
            Check::SoftLimits => "soft limits",
            Check::MillSetup => "mill setup",
            Check::Link => "mill link",
            Check::Position => "position",
            Check::Watch => "stream watch",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StopReason {
    /// The mill answered program line `line` with `error`, its `error:N` and what it means.
    MillError { line: u64, error: String },
    /// The mill raised `alarm` (`ALARM:N` and what it means) during the job; `line`: the
    /// first line it had not acknowledged.
    Alarm { alarm: String, line: Option<u64> },
    /// The mill did something a stream cannot go on from: it reset by itself, or answered
    /// more lines than were sent.
    MillFault { line: Option<u64>, detail: String },
    /// The operator aborted the job.
    Aborted,
    /// The operator cleared the queue while the job waited in it.
    Cleared,
    /// The link to the mill was lost mid-job (port closed, silent mill).
    LinkLost { line: Option<u64>, detail: String },
    /// The runner's watchdog: nothing from the mill, or no progress, for `ms`.
    Watchdog { ms: u64, detail: String },
    /// A check refused the job.
    Refused { check: Check, message: String },
    /// The daemon stopped (or crashed) while the job was `was`.
    DaemonStopped { was: Stage },
    /// A stage could not do its work (the volume does not load, the journal cannot be
    /// written, …).
    Error { stage: Stage, message: String },
    /// A reason a daemon recorded as plain text.
    Recorded { message: String },
}

impl StopReason {
    pub fn refused(check: Check, message: impl fmt::Display) -> StopReason {
        StopReason::Refused {
            check,
            message: message.to_string(),
        }
    }

    pub fn error(stage: Stage, message: impl fmt::Display) -> StopReason {
        StopReason::Error {
            stage,
            message: message.to_string(),
        }
    }

    /// Why a stream the mill link ran stopped short, with the program line concerned.
    pub fn from_failure(line: Option<u64>, failure: Failure) -> StopReason {
        match failure {
            Failure::Rejected(e) => match line {
                Some(line) => StopReason::MillError {
                    line,
                    error: e.to_string(),
                },
                None => StopReason::MillFault {
                    line,
                    detail: e.to_string(),
                },
            },
            Failure::Alarm(a) => StopReason::Alarm {
                alarm: a.to_string(),
                line,
            },
            Failure::Reset { .. } | Failure::Drift(_) => StopReason::MillFault {
                line,
                detail: failure.to_string(),
            },
            Failure::Watch(t) => StopReason::refused(Check::Watch, t),
            Failure::Aborted => StopReason::Aborted,
            Failure::Program(t) => StopReason::refused(Check::Program, t),
            Failure::NotStarted(t) => StopReason::refused(Check::Link, t),
        }
    }

    /// The stage a job stopped for this reason ends in.
    pub fn stage(&self) -> Stage {
        match self {
            StopReason::Aborted | StopReason::Cleared => Stage::Aborted,
            StopReason::LinkLost { .. } | StopReason::DaemonStopped { .. } => Stage::Interrupted,
            _ => Stage::Failed,
        }
    }

    /// The program line the stop is about (1-based), when there is one.
    pub fn line(&self) -> Option<u64> {
        match self {
            StopReason::MillError { line, .. } => Some(*line),
            StopReason::Alarm { line, .. }
            | StopReason::MillFault { line, .. }
            | StopReason::LinkLost { line, .. } => *line,
            _ => None,
        }
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StopReason::MillError { line, error } => {
                write!(f, "the mill refused line {line}: {error}")
            }
            StopReason::Alarm { alarm, .. } => write!(f, "{alarm} during the job"),
            StopReason::MillFault { detail, .. } => f.write_str(detail),
            StopReason::Aborted => f.write_str("aborted by the operator"),
            StopReason::Cleared => f.write_str("cleared by the operator"),
            StopReason::LinkLost { detail, .. } => write!(f, "mill link lost: {detail}"),
            StopReason::Watchdog { detail, .. } => write!(f, "watchdog: {detail}"),
            StopReason::Refused { check, message } => write!(f, "{check} check: {message}"),
            StopReason::DaemonStopped { was } => {
                write!(f, "the daemon stopped while the job was {was}")
            }
            StopReason::Error { stage, message } => write!(f, "{stage}: {message}"),
            StopReason::Recorded { message } => f.write_str(message),
        }
    }
}

/// A reason as journals hold it: typed, or the text of an older daemon.
#[derive(Deserialize)]
#[serde(untagged)]
enum Stored {
    Typed(StopReason),
    Text(String),
}

/// Reads an optional reason written either way (`#[serde(deserialize_with)]`).
pub fn typed_or_text<'de, D>(d: D) -> Result<Option<StopReason>, D::Error>
where
    D: Deserializer<'de>,
{
    Ok(Option::<Stored>::deserialize(d)?.map(|s| match s {
        Stored::Typed(r) => r,
        Stored::Text(message) => StopReason::Recorded { message },
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Deserialize)]
    struct Holder {
        #[serde(default, deserialize_with = "typed_or_text")]
        reason: Option<StopReason>,
    }

    #[test]
    fn reasons_round_trip_and_old_text_loads() {
        let all = [
            StopReason::MillError {
                line: 7,
                error: "error:22 (feed rate undefined)".into(),
            },
            StopReason::Alarm {
                alarm: "ALARM:2".into(),
                line: Some(3),
            },
            StopReason::Aborted,
            StopReason::LinkLost {
                line: None,
                detail: "the port closed".into(),
            },
            StopReason::refused(Check::Bounds, "line 4: X beyond travel"),
            StopReason::DaemonStopped {
                was: Stage::Streaming,
            },
        ];
        for r in all {
            let text = format!("{{\"reason\":{}}}", serde_json::to_string(&r).unwrap());
            let back: Holder = serde_json::from_str(&text).unwrap();
            assert_eq!(back.reason.as_ref(), Some(&r), "{text}");
        }
        let old: Holder = serde_json::from_str(r#"{"reason":"error:22 at line 7"}"#).unwrap();
        assert_eq!(
            old.reason,
            Some(StopReason::Recorded {
                message: "error:22 at line 7".into()
            })
        );
        let none: Holder = serde_json::from_str(r#"{"reason":null}"#).unwrap();
        assert_eq!(none.reason, None);
    }

    #[test]
    fn each_reason_ends_in_its_stage() {
        assert_eq!(StopReason::Aborted.stage(), Stage::Aborted);
        assert_eq!(StopReason::Cleared.stage(), Stage::Aborted);
        let lost = StopReason::LinkLost {
            line: Some(9),
            detail: "silent".into(),
        };
        assert_eq!((lost.stage(), lost.line()), (Stage::Interrupted, Some(9)));
        let refused = StopReason::refused(Check::Options, "no V");
        assert_eq!(refused.stage(), Stage::Failed);
        assert_eq!(refused.to_string(), "build options check: no V");
    }
}
