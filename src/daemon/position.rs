//! Whether the mill still knows where it is, and whether a job may be resumed there.
//!
//! GRBL forgets its machine position on a power cycle (it starts at 0,0,0 wherever the
//! tool is), after a hard limit or a reset during motion, and a daemon cannot see what
//! happened to a board it was not connected to. The link therefore keeps an epoch that
//! changes at every event after which the position may be wrong (each connection, a reset
//! nobody asked for, an alarm GRBL marks as losing the position), and the journal keeps the
//! epoch and machine position a job stopped at. A resume is allowed as it is only when
//! neither changed; otherwise the operator must home or set work zero again and confirm.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::link::MillStatus;

/// Two machine positions closer than this on every axis are the same place (GRBL prints
/// three decimals; a step is 0.004 mm or more on GRBL's defaults).
pub const SAME_PLACE_MM: f64 = 0.01;

/// What the link knows about the trustworthiness of the machine position now.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PositionTrust {
    /// Changes whenever the machine position may have been lost.
    pub epoch: u64,
    /// Why the epoch last changed.
    pub lost: Option<String>,
    /// How the position was set again since (homed, work zero set), if it was.
    pub set_by: Option<String>,
    /// When it was set again (ms since the Unix epoch).
    pub set_at_ms: Option<u64>,
}

/// Where the mill was when a job stopped streaming, as the journal keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionRecord {
    /// Machine position of the last status report, when one had a position.
    pub mpos: Option<[f64; 3]>,
    /// The link's [`PositionTrust::epoch`] the job streamed in.
    pub epoch: u64,
    pub at_ms: u64,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum PositionError {
    #[error(
        "job {id}: the mill may have lost its position ({}); resuming could move the tool \
         into the work. Home the mill (`isomill home`), or move the tool to the work origin and \
         set it (`isomill zero`); check the position, then resume with \
         `isomill resume-job {id} --position-confirmed`",
        .reasons.join("; ")
    )]
    Lost { id: u64, reasons: Vec<String> },
    #[error(
        "job {id}: the mill may have lost its position ({}); it was {set_by} since. Check the \
         position, then resume with `isomill resume-job {id} --position-confirmed`",
        .reasons.join("; ")
    )]
    NotConfirmed {
        id: u64,
        reasons: Vec<String>,
        set_by: String,
    },
    #[error("job {id}: the mill is not connected, so its position cannot be checked")]
    NotConnected { id: u64 },
    #[error(
        "the mill may have lost its position since this resume was accepted ({why}); home or \
         zero it and run `isomill resume-job` again"
    )]
    ChangedSince { why: String },
}

fn fmt_pos(p: &[f64; 3]) -> String {
    format!("{:.3},{:.3},{:.3}", p[0], p[1], p[2])
}

/// Why the position the mill reports now may not be the one job `id` stopped at; empty when
/// nothing suggests it moved or was lost.
pub fn doubts(
    id: u64,
    stopped: Option<&PositionRecord>,
    trust: &PositionTrust,
    mill: &MillStatus,
) -> Vec<String> {
    let Some(rec) = stopped else {
        return vec![format!(
            "the journal of job {id} holds no machine position (it stopped before one was recorded)"
        )];
    };
    let mut why = Vec::new();
    if rec.epoch != trust.epoch {
        why.push(format!(
            "since job {id} stopped: {}",
            trust
                .lost
                .as_deref()
                .unwrap_or("the link to the mill was reopened")
        ));
    }
    match (rec.mpos, mill.mpos) {
        (Some(then), Some(now)) => {
            if then
                .iter()
                .zip(&now)
                .any(|(a, b)| (a - b).abs() > SAME_PLACE_MM)
            {
                why.push(format!(
                    "the machine position is {} now, it was {} when job {id} stopped",
                    fmt_pos(&now),
                    fmt_pos(&then)
                ));
            }
        }
        (None, _) => why.push(format!(
            "no machine position was known when job {id} stopped"
        )),
        (_, None) => why.push("the mill reports no machine position now".into()),
    }
    why
}

/// Whether job `id`, stopped at `stopped`, may be resumed now. A doubt needs the position set
/// again after the job stopped (homing or work zero) and the operator's confirmation.
pub fn check_resume(
    id: u64,
    stopped: Option<&PositionRecord>,
    trust: &PositionTrust,
    mill: &MillStatus,
    confirmed: bool,
) -> Result<(), PositionError> {
    if !mill.connected {
        return Err(PositionError::NotConnected { id });
    }
    let reasons = doubts(id, stopped, trust, mill);
    if reasons.is_empty() {
        return Ok(());
    }
    let set_after_stop = match (trust.set_at_ms, stopped) {
        (Some(set), Some(rec)) => set >= rec.at_ms,
        (Some(_), None) => true,
        (None, _) => false,
    };
    let set_by = trust.set_by.clone().filter(|_| set_after_stop);
    match (set_by, confirmed) {
        (None, _) => Err(PositionError::Lost { id, reasons }),
        (Some(set_by), false) => Err(PositionError::NotConfirmed {
            id,
            reasons,
            set_by,
        }),
        (Some(_), true) => Ok(()),
    }
}

/// Just before a resumed job streams: the position must not have been lost since its resume
/// was accepted in epoch `accepted`.
pub fn check_before_stream(
    accepted: Option<u64>,
    trust: &PositionTrust,
) -> Result<(), PositionError> {
    match accepted {
        Some(e) if e == trust.epoch => Ok(()),
        Some(_) => Err(PositionError::ChangedSince {
            why: trust
                .lost
                .clone()
                .unwrap_or_else(|| "the link to the mill was reopened".into()),
        }),
        None => Err(PositionError::ChangedSince {
            why: "the journal holds no record of the position check".into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mill(mpos: [f64; 3]) -> MillStatus {
        MillStatus {
            connected: true,
            state: Some(isomill_protocol::MachineState::Idle),
            mpos: Some(mpos),
            feed_override: Some(100),
            last_problem: None,
        }
    }

    fn rec(epoch: u64, mpos: [f64; 3]) -> PositionRecord {
        PositionRecord {
            mpos: Some(mpos),
            epoch,
            at_ms: 1000,
        }
    }

    fn trust(epoch: u64, set_at_ms: Option<u64>) -> PositionTrust {
        PositionTrust {
            epoch,
            lost: Some("the mill reset by itself".into()),
            set_by: set_at_ms.map(|_| "homed ($H)".into()),
            set_at_ms,
        }
    }

    const AT: [f64; 3] = [-43.0, -39.0, -11.0];

    #[test]
    fn same_epoch_and_place_resumes_without_confirmation() {
        let r = rec(7, AT);
        assert_eq!(
            check_resume(1, Some(&r), &trust(7, None), &mill(AT), false),
            Ok(())
        );
    }

    #[test]
    fn a_new_epoch_needs_homing_then_confirmation() {
        let r = rec(7, AT);
        let err = check_resume(1, Some(&r), &trust(8, None), &mill(AT), true).unwrap_err();
        assert!(matches!(err, PositionError::Lost { .. }), "{err}");
        let text = err.to_string();
        assert!(text.contains("reset by itself"), "{text}");
        assert!(text.contains("isomill home") && text.contains("--position-confirmed"));
        // Homed before the job stopped does not count.
        let early = trust(8, Some(500));
        assert!(matches!(
            check_resume(1, Some(&r), &early, &mill(AT), true),
            Err(PositionError::Lost { .. })
        ));
        let homed = trust(8, Some(2000));
        assert!(matches!(
            check_resume(1, Some(&r), &homed, &mill(AT), false),
            Err(PositionError::NotConfirmed { .. })
        ));
        assert_eq!(check_resume(1, Some(&r), &homed, &mill(AT), true), Ok(()));
    }

    #[test]
    fn a_moved_or_unknown_position_is_a_doubt() {
        let r = rec(7, AT);
        let why = doubts(1, Some(&r), &trust(7, None), &mill([0.0; 3]));
        assert_eq!(why.len(), 1);
        assert!(why[0].contains("0.000,0.000,0.000"), "{why:?}");
        assert!(why[0].contains("-43.000,-39.000,-11.000"), "{why:?}");
        assert!(!doubts(1, None, &trust(7, None), &mill(AT)).is_empty());
        let mut off = mill(AT);
        off.connected = false;
        assert_eq!(
            check_resume(1, Some(&r), &trust(7, None), &off, true),
            Err(PositionError::NotConnected { id: 1 })
        );
    }

    #[test]
    fn a_loss_after_acceptance_stops_the_stream() {
        assert_eq!(check_before_stream(Some(3), &trust(3, None)), Ok(()));
        assert!(check_before_stream(Some(3), &trust(4, None)).is_err());
        assert!(check_before_stream(None, &trust(3, None)).is_err());
    }
}
