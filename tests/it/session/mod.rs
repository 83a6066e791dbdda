//! The protocol crate's session against the simulated mill, in memory on a virtual clock:
//! the handshake, streaming, hold, resume and abort, the mill's errors, alarms and resets,
//! damaged and lost bytes, a silent or vanished link, setup reads and operations.

mod props;
mod rig;

use std::time::Duration;

use isomill_protocol::session::{Event, Request, StatusGuard, StreamRequest};
use isomill_protocol::{
    AlarmCode, Command, Failure, GrblError, MachineState, MillAlarm, MillError, Problem, SetupOp,
    StatusReport, StreamEvent,
};
use isomill_sim::State;

use rig::{config, moves, Rig};

const LONG: Duration = Duration::from_secs(60);

fn statuses(rig: &Rig) -> Vec<StatusReport> {
    rig.events
        .iter()
        .filter_map(|e| match e {
            Event::Status(s) => Some(*s),
            _ => None,
        })
        .collect()
}

#[test]
fn the_handshake_resets_reads_the_build_and_turns_on_buffer_reports() {
    let mut rig = Rig::connected(config());
    assert_eq!(rig.sent[0], 0x18, "the board is reset first");
    let info = rig.sent_at(b"$I\n", 0).expect("$I");
    let settings = rig.sent_at(b"$$\n", info).expect("$$ after $I");
    // GRBL's default `$10=1` lacks the buffer state: the session sets bit 1.
    rig.sent_at(b"$10=3\n", settings).expect("$10=3 after $$");
    assert_eq!(rig.mill.settings().get(10), Some(3.0));
    assert!(matches!(rig.events[0], Event::PositionLost(_)));
    // Connected, it polls: one report comes and carries the buffer state.
    rig.until("a status report", LONG, |r| !statuses(r).is_empty());
    let st = statuses(&rig);
    assert_eq!(st[0].state, MachineState::Idle);
    assert!(st[0].buffer.is_some(), "{:?}", st[0]);
}

#[test]
fn polling_keeps_at_most_one_status_request_outstanding() {
    let mut rig = Rig::connected(config());
    let start = rig.sent.len();
    // The mill hears nothing from here on: no `?` is answered.
    rig.to_mill = Box::new(|_| Vec::new());
    rig.until("the link declared dead", LONG, |r| r.closed().is_some());
    let polls = rig.sent[start..].iter().filter(|b| **b == b'?').count();
    assert!(polls <= 1, "{polls} polls sent without an answer");
    let why = rig.closed().unwrap_or_default();
    assert!(why.contains("no status report for 10 polls"), "{why}");
}

#[test]
fn executed_lines_are_counted_from_the_planner_blocks_not_the_oks() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(30, 600));
    // Mid-program, more lines are acknowledged than executed (the planner holds them).
    rig.until("lines in the planner", LONG, |r| {
        r.progress(id).is_some_and(|(a, e)| a >= e + 5)
    });
    assert_eq!(rig.finish(id, LONG), StreamEvent::Done);
}

#[test]
fn an_error_fails_the_job_at_its_line_after_a_hold_and_a_reset() {
    let mut rig = Rig::connected(config());
    let mut lines = moves(20, 1200);
    // No feed rate in force: error:22.
    lines.insert(6, "G93 G1 X100".into());
    let start = rig.sent.len();
    let id = rig.stream(&lines);
    let end = rig.finish(id, LONG);
    assert_eq!(
        end,
        StreamEvent::Failed {
            line: Some(7),
            reason: Failure::Rejected(MillError::Grbl(GrblError::UndefinedFeedRate)),
        }
    );
    let hold = rig.sent_at(b"!", start).expect("a feed hold");
    rig.sent_at(&[0x18], hold).expect("a reset after the hold");
    assert_ne!(rig.mill.state(), State::Run);
    assert!(
        rig.mill.position()[0] < 20.0,
        "the rest of the program did not run"
    );
}

#[test]
fn an_alarm_fails_the_job_at_once_and_loses_the_position() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(20, 600));
    rig.until("motion", LONG, |r| r.mill.state() == State::Run);
    let before = rig.events.len();
    rig.mill.raise_alarm(AlarmCode::HardLimit.code());
    match rig.finish(id, LONG) {
        StreamEvent::Failed { reason, .. } => assert_eq!(
            reason,
            Failure::Alarm(MillAlarm::Grbl(AlarmCode::HardLimit))
        ),
        other => panic!("{other:?}"),
    }
    assert!(rig.events[before..]
        .iter()
        .any(|e| matches!(e, Event::PositionLost(_))));
    assert!(rig.events[before..]
        .iter()
        .any(|e| matches!(e, Event::Problem(Problem::Stream(Failure::Alarm(_))))));
}

#[test]
fn hold_stops_the_mill_and_resume_finishes_the_program() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(10, 600));
    rig.until("motion", LONG, |r| r.mill.state() == State::Run);
    rig.request(Request::Command(Command::Hold));
    rig.until("the mill held", LONG, |r| {
        statuses(r)
            .last()
            .is_some_and(|s| s.state == MachineState::Hold(0))
    });
    let held_at = rig.mill.position();
    rig.run_until(Duration::from_secs(2), |_| false);
    assert_eq!(rig.mill.position(), held_at, "held means no motion");
    assert_eq!(rig.outcome(id), None);
    rig.request(Request::Command(Command::Resume));
    assert_eq!(rig.finish(id, LONG), StreamEvent::Done);
    assert_eq!(rig.mill.position(), [10.0, 0.0, 0.0]);
}

#[test]
fn abort_holds_waits_and_resets() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(20, 600));
    rig.until("motion", LONG, |r| r.mill.state() == State::Run);
    let start = rig.sent.len();
    rig.request(Request::Command(Command::Abort));
    assert_eq!(
        rig.finish(id, LONG),
        StreamEvent::Failed {
            line: None,
            reason: Failure::Aborted
        }
    );
    let hold = rig.sent_at(b"!", start).expect("a feed hold");
    rig.sent_at(&[0x18], hold).expect("a reset after the hold");
    // A reset after the mill stopped raises no alarm: the position is kept.
    assert_ne!(rig.mill.state(), State::Alarm);
}

#[test]
fn feed_override_bytes_reach_the_mill() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(10, 600));
    rig.request(Request::Command(Command::FeedOverride(-30)));
    rig.until("the override in a report", LONG, |r| {
        statuses(r)
            .iter()
            .any(|s| s.overrides.is_some_and(|o| o.0 == 70))
    });
    assert_eq!(rig.finish(id, LONG), StreamEvent::Done);
}

#[test]
fn a_withheld_ok_keeps_the_job_open_and_reports_coming() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(5, 3000));
    // The wire loses every `ok`: the mill runs the lines, the session never hears of them.
    rig.from_mill = Box::new(|b| {
        String::from_utf8_lossy(&b)
            .replace("ok\r\n", "")
            .into_bytes()
    });
    rig.run_until(Duration::from_secs(5), |_| false);
    assert_eq!(rig.outcome(id), None, "no completion without the answers");
    assert_eq!(rig.progress(id).map(|p| p.0).unwrap_or(0), 0);
    assert!(rig.closed().is_none(), "reports still come: the link lives");
}

#[test]
fn a_corrupted_status_report_is_skipped() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(10, 1200));
    let mut hit = 0;
    rig.from_mill = Box::new(move |mut b| {
        if let Some(i) = b.iter().position(|c| *c == b'|') {
            hit += 1;
            if hit % 3 == 0 {
                b[i] = b'#';
            }
        }
        b
    });
    assert_eq!(rig.finish(id, LONG), StreamEvent::Done);
    assert!(rig
        .events
        .iter()
        .any(|e| matches!(e, Event::Log(_, t) if t.contains("garbage"))));
}

#[test]
fn a_dropped_byte_in_a_line_is_caught_by_the_guard() {
    struct OnTheLine;
    impl StatusGuard for OnTheLine {
        fn check(&self, r: &StatusReport, _: u64, _: u64, _: usize) -> Option<String> {
            let isomill_protocol::Position::Machine(p) = r.position else {
                return None;
            };
            (p[1].abs() > 0.01).then(|| format!("off the path at Y{:.3}", p[1]))
        }
    }
    let mut rig = Rig::connected(config());
    let lines: Vec<String> = (1..=10).map(|i| format!("G1X{i}Y0F600")).collect();
    // The `0` after `Y` of line 3 is lost on the wire: `Y` takes the next word's value.
    let mut count = 0;
    rig.to_mill = Box::new(move |b| {
        let mut out = Vec::new();
        for line in b.split_inclusive(|c| *c == b'\n') {
            if line.starts_with(b"G1X") {
                count += 1;
                if count == 3 {
                    out.extend(String::from_utf8_lossy(line).replace("Y0F", "Y").bytes());
                    continue;
                }
            }
            out.extend_from_slice(line);
        }
        out
    });
    let id = rig.request(Request::Stream(StreamRequest {
        lines: lines
            .iter()
            .enumerate()
            .map(|(i, t)| (i as u64 + 1, t.clone()))
            .collect(),
        done_before: 0,
        guard: Some(Box::new(OnTheLine)),
    }));
    match rig.finish(id, LONG) {
        StreamEvent::Failed {
            reason: Failure::Watch(why),
            ..
        } => assert!(why.contains("off the path"), "{why}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_disconnect_interrupts_the_job_and_ends_the_session() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(10, 600));
    rig.until("motion", LONG, |r| r.mill.state() == State::Run);
    rig.sess
        .handle_disconnect("the port closed (end of file)", rig.now);
    rig.run_until(Duration::from_millis(1), |_| false);
    match rig.outcome(id) {
        Some(StreamEvent::LinkLost { reason, .. }) => {
            assert!(reason.contains("end of file"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    assert!(rig.closed().is_some());
    assert!(rig.sess.is_closed() && rig.sess.poll_timeout().is_none());
}

#[test]
fn a_silent_mill_mid_job_is_held_and_the_job_interrupted() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(20, 600));
    rig.until("motion", LONG, |r| r.mill.state() == State::Run);
    rig.from_mill = Box::new(|_| Vec::new());
    let start = rig.sent.len();
    match rig.finish(id, LONG) {
        StreamEvent::LinkLost { line, reason } => {
            assert!(reason.contains("link dead"), "{reason}");
            assert!(line.is_some());
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(rig.sent.last(), Some(&b'!'), "held as it gave up");
    assert!(rig.sent_at(b"!", start).is_some());
    assert!(rig.closed().is_some_and(|w| w.contains("link dead")));
}

#[test]
fn a_reset_of_the_mill_mid_job_fails_it_and_loses_the_position() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&moves(20, 600));
    rig.until("motion", LONG, |r| r.mill.state() == State::Run);
    let before = rig.events.len();
    rig.mill.reboot();
    match rig.finish(id, LONG) {
        StreamEvent::Failed {
            reason: Failure::Reset { .. },
            line,
        } => assert!(line.is_some()),
        other => panic!("{other:?}"),
    }
    assert!(rig.events[before..]
        .iter()
        .any(|e| matches!(e, Event::PositionLost(w) if w.contains("reset"))));
}

#[test]
fn a_reset_of_an_idle_mill_is_a_problem_and_a_new_epoch() {
    let mut rig = Rig::connected(config());
    rig.until("a report", LONG, |r| !statuses(r).is_empty());
    let before = rig.events.len();
    rig.mill.reboot();
    rig.until("the reset seen", LONG, |r| {
        r.events[before..]
            .iter()
            .any(|e| matches!(e, Event::Problem(Problem::ResetByItself)))
    });
    assert!(rig.events[before..]
        .iter()
        .any(|e| matches!(e, Event::PositionLost(_))));
    assert!(rig.closed().is_none(), "the session goes on");
}

#[test]
fn requests_made_during_the_handshake_wait_for_it() {
    let mut rig = Rig::new(config());
    let id = rig.stream(&moves(3, 3000));
    assert_eq!(rig.finish(id, LONG), StreamEvent::Done);
    let connected = rig
        .events
        .iter()
        .position(|e| matches!(e, Event::Connected { .. }));
    let first = rig
        .events
        .iter()
        .position(|e| matches!(e, Event::Stream(..)));
    assert!(connected < first);
}

#[test]
fn the_setup_read_cross_checks_the_work_offset() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&["G10L2P1X-10Y-20Z-5".to_string(), "G54".to_string()]);
    assert_eq!(rig.finish(id, LONG), StreamEvent::Done);
    let id = rig.request(Request::ReadSetup);
    rig.until("the setup", LONG, |r| {
        r.events
            .iter()
            .any(|e| matches!(e, Event::SetupRead(i, _) if *i == id))
    });
    let setup = rig.events.iter().find_map(|e| match e {
        Event::SetupRead(i, r) if *i == id => Some(r.clone()),
        _ => None,
    });
    let setup = setup.unwrap_or(Err("none".into())).unwrap();
    assert_eq!(setup.wcs[0], [-10.0, -20.0, -5.0]);
    assert_eq!(setup.wco, [-10.0, -20.0, -5.0]);
    assert_eq!(setup.options, "V");
}

#[test]
fn work_zero_reads_g54_before_and_after_and_sets_the_position() {
    let mut rig = Rig::connected(config());
    let id = rig.stream(&["G1X7Y3F3000".to_string()]);
    assert_eq!(rig.finish(id, LONG), StreamEvent::Done);
    let id = rig.request(Request::Operate(SetupOp::Zero {
        x: true,
        y: true,
        z: false,
    }));
    rig.until("the answer", LONG, |r| {
        r.events
            .iter()
            .any(|e| matches!(e, Event::Operated(i, _) if *i == id))
    });
    let done = rig.events.iter().find_map(|e| match e {
        Event::Operated(i, r) if *i == id => Some(r.clone()),
        _ => None,
    });
    let done = done.expect("an answer").expect("work zero set");
    assert_eq!(done.g54_before, Some([0.0; 3]));
    assert_eq!(done.g54_after, Some([7.0, 3.0, 0.0]));
    assert!(rig
        .events
        .iter()
        .any(|e| matches!(e, Event::PositionSet(h) if h.contains("G10L20P1X0Y0"))));
}

#[test]
fn homing_refused_by_the_mill_is_an_answer_not_a_dead_link() {
    // GRBL refuses `$H` with error:5 unless `$22` enables homing.
    let mut rig = Rig::connected(config());
    let id = rig.request(Request::Operate(SetupOp::Home));
    rig.until("the answer", LONG, |r| {
        r.events
            .iter()
            .any(|e| matches!(e, Event::Operated(i, _) if *i == id))
    });
    let err = rig.events.iter().find_map(|e| match e {
        Event::Operated(i, Err(e)) if *i == id => Some(e.clone()),
        _ => None,
    });
    match err {
        Some(isomill_protocol::session::OpError::Refused(t)) => {
            assert!(t.contains("error:5"), "{t}")
        }
        other => panic!("{other:?}"),
    }
    assert!(rig.closed().is_none());
}
