//! Streamer tests against a model of GRBL's serial side: a 128-byte RX buffer that drops
//! bytes when full, realtime bytes picked off on arrival, one answer per consumed line.

use crate::message::Message;
use crate::program::{Program, SendKind};
use crate::realtime::{classify_rx_byte, Realtime, RxByte};
use crate::status::{MachineState, StatusReport};
use crate::streamer::{
    Event, HaltReason, Phase, StreamMode, Streamer, StreamerConfig, BARRIER, MIN_RX_BUFFER,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use std::collections::VecDeque;
use std::time::Duration;

const T0: Duration = Duration::ZERO;

/// The mill side: bytes in its RX buffer, lines it has taken, realtime bytes it saw.
struct Mill {
    rx: VecDeque<u8>,
    capacity: usize,
    dropped: usize,
    lines: Vec<Vec<u8>>,
    realtime: Vec<Realtime>,
}

impl Mill {
    fn new(capacity: usize) -> Mill {
        Mill {
            rx: VecDeque::new(),
            capacity,
            dropped: 0,
            lines: Vec::new(),
            realtime: Vec::new(),
        }
    }

    fn receive(&mut self, bytes: &[u8]) {
        for &b in bytes {
            match classify_rx_byte(b) {
                RxByte::Realtime(r) => self.realtime.push(r),
                RxByte::Discarded => {}
                RxByte::Buffered(b) => {
                    if self.rx.len() < self.capacity {
                        self.rx.push_back(b);
                    } else {
                        self.dropped += 1;
                    }
                }
            }
        }
    }

    /// Takes one complete line out of the RX buffer.
    fn take_line(&mut self) -> Option<Vec<u8>> {
        let nl = self.rx.iter().position(|&b| b == b'\n')?;
        let line: Vec<u8> = self.rx.drain(..=nl).collect();
        self.lines.push(line.clone());
        Some(line)
    }
}

fn drain_events(s: &mut Streamer) -> Vec<Event> {
    std::iter::from_fn(|| s.poll_event()).collect()
}

fn idle() -> Vec<u8> {
    Message::Status(StatusReport::new(MachineState::Idle, [0.0; 3])).to_wire()
}

fn status(state: MachineState) -> Vec<u8> {
    Message::Status(StatusReport::new(state, [0.0; 3])).to_wire()
}

/// Runs `program` against the model with answers and pushes at random, returns
/// (events, mill, max bytes in flight seen, largest budget).
fn run(
    program: &Program,
    cfg: StreamerConfig,
    seed: u64,
    reject_every: Option<usize>,
) -> (Vec<Event>, Mill, usize) {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut s = Streamer::new(program.clone(), cfg).unwrap();
    let mut mill = Mill::new(crate::streamer::DEFAULT_RX_BUFFER);
    let mut answers: VecDeque<Vec<u8>> = VecDeque::new();
    let mut events = Vec::new();
    let mut max_in_flight = 0;
    let mut consumed = 0usize;
    s.start(T0);
    for step in 0..200_000u64 {
        let now = Duration::from_millis(step);
        let mut before = s.in_flight_bytes();
        while let Some(bytes) = s.poll_transmit() {
            mill.receive(&bytes);
            max_in_flight = max_in_flight.max(s.in_flight_bytes());
            if s.in_flight_bytes() > before {
                // A line went out: it must fit the budget known at that moment.
                assert!(s.in_flight_bytes() <= s.budget(), "budget exceeded");
                assert_eq!(s.in_flight_bytes() - before, bytes.len());
            } else {
                assert!(bytes.iter().all(|&b| Realtime::from_byte(b).is_some()));
            }
            before = s.in_flight_bytes();
        }
        match rng.random_range(0..8) {
            0 | 1 => {
                if let Some(line) = mill.take_line() {
                    consumed += 1;
                    let reject = reject_every.is_some_and(|k| consumed % k == 0) && line != BARRIER;
                    answers.push_back(if reject {
                        b"error:20\r\n".to_vec()
                    } else {
                        b"ok\r\n".to_vec()
                    });
                }
            }
            2 | 3 => {
                if let Some(a) = answers.pop_front() {
                    // Split the answer at a random point to exercise framing.
                    let cut = rng.random_range(0..=a.len());
                    s.handle_bytes(&a[..cut], now);
                    s.handle_bytes(&a[cut..], now);
                }
            }
            4 => {
                // Push messages never count as answers.
                let push: &[u8] = match rng.random_range(0..4) {
                    0 => b"[MSG:Pgm End]\r\n",
                    1 => b"<Run|MPos:1.000,2.000,3.000|Bf:3,40|FS:500,0>\r\n",
                    2 => b">G20:ok\r\n",
                    _ => b"$0=10\r\n",
                };
                s.handle_bytes(push, now);
            }
            5 => {
                if mill.rx.is_empty() && answers.is_empty() {
                    s.handle_bytes(&idle(), now);
                }
            }
            6 => {
                // Holds come and go; realtime bytes must never count against the budget.
                if s.is_paused() {
                    s.resume();
                } else if rng.random_bool(0.2) {
                    s.hold();
                }
            }
            _ => {
                if rng.random_bool(0.05) {
                    let rx = rng.random_range(MIN_RX_BUFFER..=128);
                    s.handle_bytes(format!("[OPT:V,15,{rx}]\r\n").as_bytes(), now);
                }
            }
        }
        s.handle_timeout(now);
        events.extend(drain_events(&mut s));
        if matches!(s.phase(), Phase::Complete) {
            break;
        }
        if matches!(s.phase(), Phase::Halted(_)) && mill.rx.is_empty() && answers.is_empty() {
            break;
        }
    }
    (events, mill, max_in_flight)
}

fn program_strategy() -> impl Strategy<Value = Vec<String>> {
    let line = prop_oneof![
        8 => "[GXYZF0-9. ]{1,40}".prop_map(|s| format!("G1{s}")),
        2 => "[0-9]{1,70}".prop_map(|s| format!("G0 X{s} (comment)")),
        1 => Just("G10 L2 P1 X0".to_string()),
        1 => Just("$110=500".to_string()),
        1 => Just("(only a comment)".to_string()),
        1 => Just(String::new()),
    ];
    proptest::collection::vec(line, 0..60)
}

fn check_run(lines: &[String], cfg: StreamerConfig, seed: u64, reject_every: Option<usize>) {
    let program = Program::from_lines(lines.iter().enumerate().map(|(i, l)| (i + 1, l))).unwrap();
    let (events, mill, max_in_flight) = run(&program, cfg, seed, reject_every);
    assert_eq!(mill.dropped, 0, "mill RX buffer overflowed");
    assert!(max_in_flight <= crate::streamer::DEFAULT_RX_BUFFER);
    // Holds and resumes reached the mill as realtime bytes.
    assert!(mill.realtime.iter().all(|r| matches!(
        r,
        Realtime::StatusQuery | Realtime::FeedHold | Realtime::CycleStart
    )));
    if cfg.mode == StreamMode::SendResponse {
        assert!(max_in_flight <= crate::preparse::MAX_LINE_CHARS + 1);
    }
    // Lines reach the mill in order and byte-exact; barriers precede exclusive lines.
    let sent: Vec<&Vec<u8>> = mill
        .lines
        .iter()
        .filter(|l| l.as_slice() != BARRIER)
        .collect();
    let halted = events.iter().any(|e| matches!(e, Event::Halted(_)));
    if !halted {
        assert_eq!(sent.len(), program.len());
    }
    for (got, want) in sent.iter().zip(program.lines.iter()) {
        assert_eq!(got.as_slice(), want.bytes.as_slice());
    }
    let mut pos = 0;
    for (i, l) in mill.lines.iter().enumerate() {
        if l.as_slice() == BARRIER {
            continue;
        }
        if program.lines[pos].kind == SendKind::Exclusive {
            assert!(i > 0 && mill.lines[i - 1].as_slice() == BARRIER);
        }
        pos += 1;
    }
    // Every sent line is answered exactly once, in order.
    let answered: Vec<usize> = events
        .iter()
        .filter_map(|e| match e {
            Event::LineAcked { line } | Event::LineRejected { line, .. } => Some(*line),
            _ => None,
        })
        .collect();
    let expected: Vec<usize> = program.lines[..sent.len()]
        .iter()
        .map(|l| l.source_line)
        .collect();
    assert_eq!(answered, expected);
    assert!(!events
        .iter()
        .any(|e| matches!(e, Event::UnexpectedResponse(_) | Event::Garbled(_))));
    let complete = events
        .iter()
        .filter(|e| **e == Event::ProgramComplete)
        .count();
    assert_eq!(complete, usize::from(!halted));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn character_counting_never_overflows_and_acks_each_line_once(
        lines in program_strategy(), seed in any::<u64>(), budget in MIN_RX_BUFFER..=128usize
    ) {
        let cfg = StreamerConfig { rx_buffer_size: budget, ..StreamerConfig::default() };
        check_run(&lines, cfg, seed, None);
    }

    #[test]
    fn errors_are_reported_once_and_streaming_can_continue(
        lines in program_strategy(), seed in any::<u64>(), k in 2usize..6
    ) {
        let cfg = StreamerConfig { stop_on_error: false, ..StreamerConfig::default() };
        check_run(&lines, cfg, seed, Some(k));
    }

    #[test]
    fn stop_on_error_halts_and_still_reports_in_flight(
        lines in program_strategy(), seed in any::<u64>(), k in 2usize..6
    ) {
        check_run(&lines, StreamerConfig::default(), seed, Some(k));
    }

    #[test]
    fn send_response_keeps_one_line_in_flight(lines in program_strategy(), seed in any::<u64>()) {
        let cfg = StreamerConfig { mode: StreamMode::SendResponse, ..StreamerConfig::default() };
        check_run(&lines, cfg, seed, None);
    }
}

#[test]
fn fills_the_buffer_then_waits_for_ok() {
    // 10 lines of 21 bytes: 6 fit in 128 (126), the 7th must wait for an ok.
    let text: String = (0..10).map(|i| format!("G1X{i:015}F1\n")).collect();
    let program = Program::from_text(&text).unwrap();
    assert_eq!(program.lines[0].bytes.len(), 21);
    let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
    s.start(T0);
    assert_eq!(s.poll_transmit(), Some(vec![b'?']));
    let mut n = 0;
    while let Some(b) = s.poll_transmit() {
        assert_eq!(b.len(), 21);
        n += 1;
    }
    assert_eq!(n, 6);
    assert_eq!(s.in_flight_bytes(), 126);
    s.handle_bytes(b"<Run|MPos:0.000,0.000,0.000|FS:0,0>\r\n[MSG:x]\r\n", T0);
    assert_eq!(s.poll_transmit(), None, "push messages must not free space");
    s.handle_bytes(b"ok\r\n", T0);
    assert!(s.poll_transmit().is_some());
    assert_eq!(s.poll_transmit(), None);
    let ev = drain_events(&mut s);
    assert!(ev.contains(&Event::LineAcked { line: 1 }));
}

#[test]
fn exclusive_line_waits_for_barrier() {
    let program = Program::from_text("G1X1F100\n$110=500\nG1X2").unwrap();
    let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
    s.start(T0);
    assert_eq!(s.poll_transmit(), Some(b"?".to_vec()));
    assert_eq!(s.poll_transmit(), Some(b"G1X1F100\n".to_vec()));
    assert_eq!(s.poll_transmit(), None);
    s.handle_bytes(b"ok\r\n", T0);
    assert_eq!(s.poll_transmit(), Some(BARRIER.to_vec()));
    assert_eq!(s.poll_transmit(), None);
    s.handle_bytes(b"ok\r\n", T0);
    assert_eq!(s.poll_transmit(), Some(b"$110=500\n".to_vec()));
    assert_eq!(s.poll_transmit(), None);
    s.handle_bytes(b"ok\r\n", T0);
    assert_eq!(s.poll_transmit(), Some(b"G1X2\n".to_vec()));
    s.handle_bytes(b"ok\r\n", T0);
    // Last ok: a `?` goes out at once; Idle completes.
    assert_eq!(s.poll_transmit(), Some(b"?".to_vec()));
    s.handle_bytes(&status(MachineState::Run), T0);
    assert_eq!(s.phase(), &Phase::Streaming);
    s.handle_bytes(&idle(), T0);
    assert_eq!(s.phase(), &Phase::Complete);
    let ev = drain_events(&mut s);
    let acked: Vec<&Event> = ev
        .iter()
        .filter(|e| matches!(e, Event::LineAcked { .. }))
        .collect();
    assert_eq!(acked.len(), 3, "the barrier is not a line: {ev:?}");
    assert_eq!(ev.last(), Some(&Event::ProgramComplete));
}

#[test]
fn error_halts_and_reports_line_number() {
    let program = Program::from_text("G0X1\n\nG0X1e3\nG0X2").unwrap();
    let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
    s.start(T0);
    while s.poll_transmit().is_some() {}
    s.handle_bytes(b"ok\r\nerror:20\r\n", T0);
    let ev = drain_events(&mut s);
    assert!(ev.contains(&Event::LineRejected { line: 3, code: 20 }));
    assert!(ev.contains(&Event::Halted(HaltReason::Rejected { line: 3, code: 20 })));
    // Line 4 was in flight: its answer still comes through.
    s.handle_bytes(b"ok\r\n", T0);
    assert_eq!(drain_events(&mut s), vec![Event::LineAcked { line: 4 }]);
}

#[test]
fn abort_holds_then_resets_and_reports() {
    let program = Program::from_text("G1X1F100\nG1X2\nG1X3").unwrap();
    let cfg = StreamerConfig {
        rx_buffer_size: MIN_RX_BUFFER,
        ..StreamerConfig::default()
    };
    let mut s = Streamer::new(program, cfg).unwrap();
    s.start(T0);
    while s.poll_transmit().is_some() {}
    let report = s.abort();
    assert_eq!(report.in_flight, vec![1, 2, 3]);
    assert_eq!(report.next_unsent, None);
    assert_eq!(s.poll_transmit(), Some(b"!?".to_vec()));
    s.handle_bytes(b"ok\r\n", T0);
    s.handle_bytes(&status(MachineState::Hold(1)), T0);
    // Still decelerating: the next `?` waits for the status interval.
    assert_eq!(s.poll_transmit(), None);
    s.handle_timeout(T0 + Duration::from_millis(200));
    assert_eq!(s.poll_transmit(), Some(b"?".to_vec()));
    s.handle_bytes(&status(MachineState::Hold(0)), T0);
    assert_eq!(s.poll_transmit(), Some(vec![0x18]));
    s.handle_bytes(b"\r\nGrbl 1.1h ['$' for help]\r\n", T0);
    let ev = drain_events(&mut s);
    assert!(ev.contains(&Event::LineAcked { line: 1 }));
    assert!(ev.contains(&Event::ResetSeen));
    assert_eq!(
        ev.last(),
        Some(&Event::Aborted {
            unacked: vec![2, 3]
        })
    );
    assert_eq!(s.phase(), &Phase::Aborted);
}

#[test]
fn unexpected_reset_and_alarm_halt() {
    let program = Program::from_text("G1X1F100\nG1X2\nG1X3").unwrap();
    let mut s = Streamer::new(program.clone(), StreamerConfig::default()).unwrap();
    s.start(T0);
    while s.poll_transmit().is_some() {}
    s.handle_bytes(b"ALARM:1\r\n", T0);
    let ev = drain_events(&mut s);
    assert!(ev.contains(&Event::Alarm { code: 1 }));
    assert!(ev.contains(&Event::Halted(HaltReason::Alarm(1))));
    let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
    s.start(T0);
    while s.poll_transmit().is_some() {}
    s.handle_bytes(
        b"ok\r\nGrbl 1.1h ['$' for help]\r\n[MSG:'$H'|'$X' to unlock]\r\n",
        T0,
    );
    let ev = drain_events(&mut s);
    // Messages after the banner in the same read are not lost.
    assert_eq!(
        ev.last(),
        Some(&Event::Feedback(Message::Feedback(
            "'$H'|'$X' to unlock".into()
        )))
    );
    assert!(ev.contains(&Event::Halted(HaltReason::Reset {
        unacked: vec![2, 3]
    })));
    assert_eq!(s.in_flight_bytes(), 0);
}

#[test]
fn hold_pauses_lines_but_not_realtime() {
    let program = Program::from_text("G1X1F100\nG1X2").unwrap();
    let cfg = StreamerConfig {
        mode: StreamMode::SendResponse,
        ..StreamerConfig::default()
    };
    let mut s = Streamer::new(program, cfg).unwrap();
    s.start(T0);
    assert_eq!(s.poll_transmit(), Some(b"?".to_vec()));
    assert_eq!(s.poll_transmit(), Some(b"G1X1F100\n".to_vec()));
    s.hold();
    assert_eq!(s.poll_transmit(), Some(b"!".to_vec()));
    s.handle_bytes(b"ok\r\n", T0);
    assert_eq!(s.poll_transmit(), None);
    s.resume();
    assert_eq!(s.poll_transmit(), Some(b"~".to_vec()));
    assert_eq!(s.poll_transmit(), Some(b"G1X2\n".to_vec()));
}

#[test]
fn status_polling_follows_the_clock_and_opt_sets_budget() {
    let program = Program::from_text("G0X1").unwrap();
    let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
    s.start(T0);
    assert_eq!(s.poll_timeout(), Some(Duration::from_millis(200)));
    let _ = s.poll_transmit();
    s.handle_timeout(Duration::from_millis(100));
    assert_eq!(s.poll_transmit(), Some(b"G0X1\n".to_vec()));
    s.handle_timeout(Duration::from_millis(200));
    assert_eq!(s.poll_transmit(), Some(b"?".to_vec()));
    assert_eq!(s.poll_timeout(), Some(Duration::from_millis(400)));
    s.handle_bytes(b"[OPT:V,15,100]\r\n", T0);
    assert_eq!(s.budget(), 100);
    s.handle_bytes(b"[OPT:V,15,10]\r\n", T0);
    assert_eq!(s.budget(), MIN_RX_BUFFER);
    assert!(Streamer::new(
        Program::default(),
        StreamerConfig {
            rx_buffer_size: 50,
            ..StreamerConfig::default()
        }
    )
    .is_err());
}

#[test]
fn random_program_with_fixed_seed_completes() {
    let mut rng = Pcg64::seed_from_u64(7);
    let lines: Vec<String> = (0..500)
        .map(|_| {
            format!(
                "G1X{:.3}Y{:.3}F1000",
                rng.random::<f64>() * 100.0,
                rng.random::<f64>()
            )
        })
        .collect();
    check_run(&lines, StreamerConfig::default(), 11, None);
}

#[test]
fn unlock_from_alarm_passes_the_refused_barrier() {
    let program = Program::from_text("$X").unwrap();
    let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
    s.start(T0);
    assert_eq!(s.poll_transmit(), Some(b"?".to_vec()));
    assert_eq!(s.poll_transmit(), Some(BARRIER.to_vec()));
    s.handle_bytes(b"error:9\r\n", T0);
    assert_eq!(s.poll_transmit(), Some(b"$X\n".to_vec()));
    s.handle_bytes(b"[MSG:Caution: Unlocked]\r\nok\r\n", T0);
    assert_eq!(s.poll_transmit(), Some(b"?".to_vec()));
    s.handle_bytes(&idle(), T0);
    let ev = drain_events(&mut s);
    assert!(ev.contains(&Event::LineAcked { line: 1 }));
    assert_eq!(ev.last(), Some(&Event::ProgramComplete));
    // Any other refusal of the barrier halts before the line is sent.
    let program = Program::from_text("G10 L2 P1 X0").unwrap();
    let mut s = Streamer::new(program, StreamerConfig::default()).unwrap();
    s.start(T0);
    let _ = s.poll_transmit();
    assert_eq!(s.poll_transmit(), Some(BARRIER.to_vec()));
    s.handle_bytes(b"error:8\r\n", T0);
    assert_eq!(s.poll_transmit(), None);
    assert!(drain_events(&mut s).contains(&Event::Halted(HaltReason::BarrierRejected(8))));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Abort at a random moment: nothing is sent after it, the reset comes only once the
    /// mill reports a stopped state, and every sent line is either answered or listed as
    /// unanswered, exactly once.
    #[test]
    fn abort_accounts_for_every_sent_line(
        lines in program_strategy(), seed in any::<u64>(), abort_at in 0u64..400
    ) {
        let program =
            Program::from_lines(lines.iter().enumerate().map(|(i, l)| (i + 1, l))).unwrap();
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut s = Streamer::new(program.clone(), StreamerConfig::default()).unwrap();
        let mut mill = Mill::new(crate::streamer::DEFAULT_RX_BUFFER);
        let mut answers: VecDeque<Vec<u8>> = VecDeque::new();
        let mut events = Vec::new();
        let mut held = false;
        let mut decelerating = 0;
        let mut reported: Vec<MachineState> = Vec::new();
        let mut sent_after_abort = 0;
        let mut aborted = false;
        s.start(T0);
        for step in 0..20_000u64 {
            let now = Duration::from_millis(step);
            if step == abort_at {
                s.abort();
                aborted = true;
            }
            while let Some(bytes) = s.poll_transmit() {
                if aborted && bytes.last() == Some(&b'\n') {
                    sent_after_abort += 1;
                }
                let before = mill.realtime.len();
                mill.receive(&bytes);
                for &r in &mill.realtime[before..] {
                    match r {
                        Realtime::FeedHold => {
                            held = true;
                            decelerating = 2;
                        }
                        Realtime::SoftReset => {
                            // Only reset a machine reported stopped after the hold.
                            let n = reported.len();
                            let stopped = reported.last() == Some(&MachineState::Hold(0))
                                || (n >= 2 && reported[n - 2..] == [MachineState::Idle; 2]);
                            prop_assert!(stopped, "reset after {:?}", reported);
                            mill.rx.clear();
                            answers.clear();
                            answers.push_back(b"\r\nGrbl 1.1h ['$' for help]\r\n".to_vec());
                        }
                        _ => {}
                    }
                }
            }
            match rng.random_range(0..4) {
                0 => {
                    if let Some(line) = mill.take_line() {
                        answers.push_back(b"ok\r\n".to_vec());
                        let _ = line;
                    }
                }
                1 | 2 => {
                    if let Some(a) = answers.pop_front() {
                        s.handle_bytes(&a, now);
                    }
                }
                _ => {
                    let st = if held && decelerating > 0 {
                        decelerating -= 1;
                        MachineState::Hold(1)
                    } else if held {
                        MachineState::Hold(0)
                    } else if mill.rx.is_empty() && answers.is_empty() {
                        MachineState::Idle
                    } else {
                        MachineState::Run
                    };
                    if aborted {
                        reported.push(st);
                    }
                    s.handle_bytes(&status(st), now);
                }
            }
            s.handle_timeout(now);
            events.extend(drain_events(&mut s));
            if matches!(s.phase(), Phase::Aborted | Phase::Complete) {
                break;
            }
        }
        prop_assert_eq!(sent_after_abort, 0);
        let mut seen: Vec<usize> = events
            .iter()
            .flat_map(|e| match e {
                Event::LineAcked { line } | Event::LineRejected { line, .. } => vec![*line],
                Event::Aborted { unacked } => unacked.clone(),
                _ => vec![],
            })
            .collect();
        let sent: Vec<usize> = mill
            .lines
            .iter()
            .filter(|l| l.as_slice() != BARRIER)
            .zip(program.lines.iter())
            .map(|(_, p)| p.source_line)
            .collect();
        if matches!(s.phase(), Phase::Aborted) {
            seen.sort_unstable();
            let mut all = sent.clone();
            // Lines still in the mill's RX buffer at the reset were sent but never taken.
            let in_rx = s.progress().0 - sent.len();
            all.extend(program.lines[sent.len()..sent.len() + in_rx].iter().map(|l| l.source_line));
            all.sort_unstable();
            prop_assert_eq!(seen, all);
        } else {
            prop_assert!(matches!(s.phase(), Phase::Complete), "ended in {:?}", s.phase());
        }
    }
}
