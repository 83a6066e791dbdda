//! A line's execution that waits for the machine: planner room, an empty planner, a
//! dwell, a probe, M0, the end of homing. Its `ok` goes out when every step is done.

use std::collections::VecDeque;

use crate::machine::{Machine, State};
use crate::planner::MotionKind;
use crate::report;
use isomill_protocol::Message;

/// A step of a line's execution that waits for the machine.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Step {
    /// Wait until the planner has drained and motion stopped.
    Sync,
    /// Wait `seconds` (armed when reached).
    Dwell { seconds: f64, until: Option<f64> },
    /// Wait until this time (the line's processing time), without waiting for motion.
    Until(f64),
    /// Write EEPROM: interrupts are off from when this step is reached until `until`.
    Eeprom { until: Option<f64> },
    /// Queue straight moves as planner blocks free up.
    Moves(VecDeque<PendingMove>),
    /// A probe cycle starts (the planner is empty): a probe already triggered is ALARM:4.
    ProbeStart,
    /// A probing move has been queued; resolve it when motion ends.
    Probe { no_error: bool },
    /// M0: hold until cycle start.
    Pause { armed: bool },
    /// Homing finished: set the position and go idle.
    HomingDone { position: [f64; 3] },
    /// Jog queued: switch to Jog once queued.
    Message(String),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PendingMove {
    pub target: [f64; 3],
    pub kind: MotionKind,
    /// mm/min (already resolved from inverse time).
    pub feed: f64,
    pub line: Option<u32>,
}

/// The line being executed: steps still to do, then its response.
#[derive(Debug, Clone)]
pub(crate) struct Pending {
    pub steps: VecDeque<Step>,
    /// The answer once all steps are done (None: withheld by a fault).
    pub response: Option<String>,
}

impl Machine {
    /// Work on the pending line's steps; answer it when they are done.
    pub(crate) fn run_pending(&mut self) {
        enum Act {
            Wait,
            Pop,
            Respond,
            Move(PendingMove),
            Probe(bool),
            Pause,
            Home([f64; 3]),
            Message(String),
            Eeprom(f64),
            ProbeStart,
        }
        let mut guard = 0u32;
        loop {
            guard += 1;
            if guard > 1_000_000 {
                return;
            }
            let Some(p) = &mut self.pending else {
                return;
            };
            let busy = !self.planner.is_empty() || matches!(self.state, State::Hold | State::Door);
            let act = match p.steps.front_mut() {
                None => Act::Respond,
                Some(Step::Sync) => {
                    if busy {
                        Act::Wait
                    } else {
                        Act::Pop
                    }
                }
                Some(Step::Dwell { seconds, until }) => {
                    if busy {
                        Act::Wait
                    } else {
                        match until {
                            None => {
                                *until = Some(self.now + *seconds);
                                if *seconds > 0.0 {
                                    Act::Wait
                                } else {
                                    Act::Pop
                                }
                            }
                            Some(u) if *u > self.now => Act::Wait,
                            Some(_) => Act::Pop,
                        }
                    }
                }
                Some(Step::Until(t)) => {
                    if *t > self.now {
                        Act::Wait
                    } else {
                        Act::Pop
                    }
                }
                Some(Step::Eeprom { until }) => match until {
                    None => {
                        let t = self.now + crate::exec::EEPROM_WRITE_S;
                        *until = Some(t);
                        Act::Eeprom(t)
                    }
                    Some(t) if *t > self.now => Act::Wait,
                    Some(_) => Act::Pop,
                },
                Some(Step::Moves(moves)) => match moves.front().copied() {
                    None => Act::Pop,
                    Some(_) if self.planner.is_full() && self.state != State::Check => Act::Wait,
                    Some(mv) => {
                        moves.pop_front();
                        Act::Move(mv)
                    }
                },
                Some(Step::ProbeStart) => {
                    if self.planner.is_empty() {
                        Act::ProbeStart
                    } else {
                        Act::Wait
                    }
                }
                Some(Step::Probe { no_error }) => {
                    if self.planner.is_empty() {
                        Act::Probe(*no_error)
                    } else {
                        Act::Wait
                    }
                }
                Some(Step::Pause { armed }) => {
                    if *armed {
                        Act::Wait
                    } else if self.planner.is_empty() {
                        *armed = true;
                        Act::Pause
                    } else {
                        Act::Wait
                    }
                }
                Some(Step::HomingDone { position }) => {
                    if self.planner.is_empty() {
                        Act::Home(*position)
                    } else {
                        Act::Wait
                    }
                }
                Some(Step::Message(m)) => {
                    if busy {
                        Act::Wait
                    } else {
                        Act::Message(m.clone())
                    }
                }
            };
            match act {
                Act::Wait => return,
                Act::Eeprom(t) => {
                    self.eeprom_until = t;
                    return;
                }
                Act::Pop => self.pop_step(),
                Act::Respond => {
                    let resp = self.pending.take().and_then(|p| p.response);
                    if let Some(r) = resp {
                        self.push_response(&r);
                    }
                    return;
                }
                Act::Move(mv) => {
                    if self.state == State::Check {
                        continue;
                    }
                    let rpm = self.rpm;
                    let was_stopped = self.planner.stopped();
                    self.planner
                        .push(mv.target, mv.kind, mv.feed, rpm, mv.line, &self.settings);
                    if was_stopped && !self.planner.stopped() {
                        self.cycle_t0 = self.now;
                    }
                    match mv.kind {
                        MotionKind::Jog => {
                            if self.state == State::Idle {
                                self.state = State::Jog;
                            }
                        }
                        MotionKind::Homing => self.state = State::Home,
                        _ => {
                            if self.state == State::Idle && !self.planner.is_empty() {
                                self.state = State::Run;
                            }
                        }
                    }
                }
                Act::ProbeStart => {
                    self.pop_step();
                    let invert = self.settings.get(6).unwrap_or(0.0) != 0.0;
                    if self.pins.probe_triggered(invert) {
                        // GRBL's `mc_probe_cycle` refuses to start: no motion, no `[PRB:]`.
                        if let Some(p) = &mut self.pending {
                            p.steps.clear();
                        }
                        self.parser_pos = self.step_position();
                        self.state = State::Alarm;
                        self.push_line("ALARM:4");
                    }
                }
                Act::Probe(no_error) => {
                    self.pop_step();
                    // The probe never makes contact during the move here.
                    let pos = self.step_position();
                    if no_error {
                        self.probe = (pos, false);
                    }
                    self.parser_pos = pos;
                    if !no_error {
                        self.state = State::Alarm;
                        self.push_line("ALARM:5");
                    }
                    let (pp, ok) = self.probe;
                    let inches = self.settings.report_inches();
                    let probe = Message::Probe {
                        position: report::in_units(pp, inches),
                        success: ok,
                    };
                    self.push_line(&report::line(&probe, inches));
                }
                Act::Pause => {
                    self.state = State::Hold;
                    self.planner.start_hold();
                    return;
                }
                Act::Home(pos) => {
                    self.pop_step();
                    self.planner.set_position(pos);
                    self.parser_pos = pos;
                    self.state = State::Idle;
                }
                Act::Message(m) => {
                    self.pop_step();
                    self.push_line(&m);
                }
            }
        }
    }

    fn pop_step(&mut self) {
        if let Some(p) = &mut self.pending {
            p.steps.pop_front();
        }
    }
}
