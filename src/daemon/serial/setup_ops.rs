//! Homing and work zero between jobs: one line to the mill, its answer awaited, the G54
//! offset read with `$#` before and after (for the daemon's log and the operator's reply).

use isomill_protocol::{Message, ParamKind};
use tokio::time::Instant;

use super::{alarm_text, error_text, write, Reader, Task, Writer};
use crate::daemon::link::{LinkError, SetupDone, SetupOp};

/// Longest homing cycle waited for: seek the whole travel of each axis group at the seek
/// rate, locate and pull off (GRBL answers `$H` only at the end).
const HOMING_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(180);

/// Why the link refuses `op` with the mill in `state` before asking it: GRBL runs `$H` from
/// Idle or Alarm only, and `G10` only from Idle.
pub(super) fn refusal(op: SetupOp, state: &str) -> Option<LinkError> {
    let ok = match op {
        SetupOp::Home => matches!(state, "Idle" | "Alarm"),
        SetupOp::Zero { .. } => state == "Idle",
    };
    (!ok).then(|| LinkError::Busy(format!("the mill is {state}: {}", needs(op))))
}

fn needs(op: SetupOp) -> &'static str {
    match op {
        SetupOp::Home => "homing needs it Idle or in Alarm",
        SetupOp::Zero { .. } => "setting work zero needs it Idle",
    }
}

/// The line that does `op`; `None` for a zero on no axis.
pub(super) fn line(op: SetupOp) -> Option<String> {
    match op {
        SetupOp::Home => Some("$H".into()),
        SetupOp::Zero { x, y, z } => {
            let words: String = [(x, "X0"), (y, "Y0"), (z, "Z0")]
                .iter()
                .filter(|(on, _)| *on)
                .map(|(_, w)| *w)
                .collect();
            (!words.is_empty()).then(|| format!("G10L20P1{words}"))
        }
    }
}

/// How a line ended: answered, refused by the mill, or the link broke.
enum Answer {
    Ok(Vec<Message>),
    Refused(String),
    Link(String),
}

impl Task {
    /// Sends `line` and waits for its `ok`, an `error:N`, an alarm or a reset.
    async fn exchange(
        &mut self,
        r: &mut Reader,
        w: &mut Writer,
        line: &str,
        timeout: std::time::Duration,
    ) -> Answer {
        if let Err(e) = write(w, format!("{line}\n").as_bytes()).await {
            return Answer::Link(e);
        }
        let deadline = Instant::now() + timeout;
        let mut got = Vec::new();
        loop {
            match self.next_msg(r, deadline).await {
                Err(e) => return Answer::Link(e),
                Ok(None) => {
                    return Answer::Link(format!(
                        "no answer to {line} within {} s",
                        timeout.as_secs()
                    ))
                }
                Ok(Some(Message::Ok)) => return Answer::Ok(got),
                Ok(Some(Message::Error(c))) => {
                    return Answer::Refused(format!("{line} answered {}", error_text(c)))
                }
                Ok(Some(Message::Alarm(c))) => {
                    self.problem(alarm_text(c));
                    self.alarm_seen(c);
                    return Answer::Refused(format!("{line}: {}", alarm_text(c)));
                }
                Ok(Some(Message::Banner { .. })) => {
                    self.position_lost(format!("the mill reset during {line}"));
                    return Answer::Refused(format!("the mill reset during {line}"));
                }
                Ok(Some(Message::Status(s))) => self.publish_status(&s),
                Ok(Some(m)) => got.push(m),
            }
        }
    }

    /// The G54 offset from `$#`.
    async fn read_g54(&mut self, r: &mut Reader, w: &mut Writer) -> Result<[f64; 3], Answer> {
        match self.exchange(r, w, "$#", self.timing.banner_timeout).await {
            Answer::Ok(msgs) => msgs
                .into_iter()
                .find_map(|m| match m {
                    Message::Parameter {
                        kind: ParamKind::Wcs(0),
                        values,
                    } => Some(values),
                    _ => None,
                })
                .ok_or_else(|| Answer::Refused("$# did not report G54".into())),
            other => Err(other),
        }
    }

    /// Runs `op`; the second value is set when the link itself failed (the session ends).
    pub(super) async fn setup_op(
        &mut self,
        r: &mut Reader,
        w: &mut Writer,
        op: SetupOp,
    ) -> (Result<SetupDone, LinkError>, Option<String>) {
        let fail = |a: Answer| match a {
            Answer::Link(e) => (Err(LinkError::NotConnected(Some(e.clone()))), Some(e)),
            Answer::Refused(e) => (Err(LinkError::Refused(e)), None),
            Answer::Ok(_) => (Err(LinkError::Refused("unexpected answer".into())), None),
        };
        let Some(line) = line(op) else {
            return (
                Err(LinkError::Refused("zero: name at least one axis".into())),
                None,
            );
        };
        // Homing from an alarm cannot read `$#` first (it works in Alarm, but a failed read
        // must not keep the operator from homing): the offset before is best effort.
        let before = match self.read_g54(r, w).await {
            Ok(v) => Some(v),
            Err(Answer::Link(e)) => return fail(Answer::Link(e)),
            Err(_) => None,
        };
        let timeout = match op {
            SetupOp::Home => HOMING_TIMEOUT,
            SetupOp::Zero { .. } => self.timing.banner_timeout,
        };
        match self.exchange(r, w, &line, timeout).await {
            Answer::Ok(_) => {}
            other => return fail(other),
        }
        let after = match self.read_g54(r, w).await {
            Ok(v) => Some(v),
            Err(Answer::Link(e)) => return fail(Answer::Link(e)),
            Err(_) => None,
        };
        let how = match op {
            SetupOp::Home => "homed ($H)".to_string(),
            SetupOp::Zero { .. } => format!("work zero set ({line})"),
        };
        tracing::info!(
            "mill: {how}; G54 before {}, after {}",
            fmt_offset(before),
            fmt_offset(after)
        );
        self.position_set(how);
        let mpos = self.status.borrow().mpos;
        (
            Ok(SetupDone {
                g54_before: before,
                g54_after: after,
                mpos,
            }),
            None,
        )
    }
}

fn fmt_offset(o: Option<[f64; 3]>) -> String {
    match o {
        Some([x, y, z]) => format!("{x:.3},{y:.3},{z:.3}"),
        None => "unknown".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_and_refusals() {
        assert_eq!(line(SetupOp::Home).as_deref(), Some("$H"));
        let all = SetupOp::Zero {
            x: true,
            y: true,
            z: true,
        };
        assert_eq!(line(all).as_deref(), Some("G10L20P1X0Y0Z0"));
        let z = SetupOp::Zero {
            x: false,
            y: false,
            z: true,
        };
        assert_eq!(line(z).as_deref(), Some("G10L20P1Z0"));
        let none = SetupOp::Zero {
            x: false,
            y: false,
            z: false,
        };
        assert_eq!(line(none), None);
        assert!(refusal(SetupOp::Home, "Alarm").is_none());
        assert!(refusal(SetupOp::Home, "Hold:0").is_some());
        assert!(refusal(all, "Alarm").is_some());
        assert!(refusal(all, "Run").is_some());
        assert!(refusal(all, "Idle").is_none());
    }
}
