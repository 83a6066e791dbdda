//! Executing parsed lines: G-code blocks (via the protocol crate's parser and validator)
//! and `$` system commands. Arcs become chords with GRBL's segment count.

use std::collections::VecDeque;

use isomill_protocol::{
    parse_jog, parse_preparsed, parse_system_line, system_gate, Action, FeedMode, HomeSlot,
    Message, Motion, ParamKind, Plane, ProgramFlow, RestoreKind, SystemCommand, SystemGate,
    ValidBlock, Validated,
};

use crate::machine::{Machine, Pending, PendingMove, State, Step};
use crate::planner::MotionKind;
use crate::report;

/// A line's outcome: `Ok` answers `ok`, `Err(n)` answers `error:n`, `Err(SILENT)` nothing
/// (the line ended in a critical alarm).
pub(crate) type Outcome = Result<(), u8>;
pub(crate) const SILENT: u8 = 0;

/// How long an EEPROM write keeps interrupts off (a few changed bytes at ~3.4 ms each).
pub const EEPROM_WRITE_S: f64 = 0.02;

/// GRBL keeps arc segment counts in 16 bits.
const MAX_ARC_SEGMENTS: f64 = 65_535.0;
/// GRBL's `ARC_ANGULAR_TRAVEL_EPSILON`.
const ARC_EPS: f64 = 5e-7;

/// Arc chords exactly as GRBL's `mc_arc` places them (end points, last = target).
pub fn arc_points(
    start: [f64; 3],
    target: [f64; 3],
    center_offset: [f64; 3],
    radius: f64,
    plane: Plane,
    clockwise: bool,
    tolerance: f64,
) -> Vec<[f64; 3]> {
    let (a0, a1, al) = plane.axes();
    let c0 = start[a0] + center_offset[a0];
    let c1 = start[a1] + center_offset[a1];
    let (r0, r1) = (-center_offset[a0], -center_offset[a1]);
    let (t0, t1) = (target[a0] - c0, target[a1] - c1);
    let mut travel = (r0 * t1 - r1 * t0).atan2(r0 * t0 + r1 * t1);
    if clockwise {
        if travel >= -ARC_EPS {
            travel -= 2.0 * std::f64::consts::PI;
        }
    } else if travel <= ARC_EPS {
        travel += 2.0 * std::f64::consts::PI;
    }
    let seg =
        ((0.5 * travel * radius).abs() / (tolerance * (2.0 * radius - tolerance)).sqrt()).floor();
    let segments = if seg.is_finite() {
        seg.clamp(0.0, MAX_ARC_SEGMENTS) as usize
    } else {
        0
    };
    let mut pts = Vec::with_capacity(segments.max(1));
    if segments > 0 {
        let dtheta = travel / segments as f64;
        let dlin = (target[al] - start[al]) / segments as f64;
        for i in 1..segments {
            let th = dtheta * i as f64;
            let (s, c) = th.sin_cos();
            let mut p = start;
            p[a0] = c0 + r0 * c - r1 * s;
            p[a1] = c1 + r0 * s + r1 * c;
            p[al] = start[al] + dlin * i as f64;
            pts.push(p);
        }
    }
    pts.push(target);
    pts
}

/// Where an `M7` word starts in pre-parsed text (uppercase, no spaces), if any.
fn m7_word(text: &str) -> Option<usize> {
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'M' {
            let start = i + 1;
            let mut j = start;
            while j < b.len() && (b[j].is_ascii_digit() || b[j] == b'.') {
                j += 1;
            }
            if text[start..j].parse::<f64>().ok() == Some(7.0) {
                return Some(i);
            }
            i = j.max(i + 1);
        } else {
            i += 1;
        }
    }
    None
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Machine {
    /// Outside the soft-limit envelope (`−$13x … 0` on each axis)?
    pub(crate) fn outside_travel(&self, p: [f64; 3]) -> bool {
        (0..3).any(|i| p[i] > 0.0 || p[i] < -self.settings.max_travel(i))
    }

    /// Parse, validate and execute one G-code line (pre-parsed text).
    pub(crate) fn exec_gcode_text(&mut self, text: &str) -> Outcome {
        if !self.options.mist() {
            if let Some(at) = m7_word(text) {
                // A build without mist coolant fails on the word itself (error:20), after
                // whatever the words before it fail with.
                parse_preparsed(&text[..at]).map_err(|e| e.code())?;
                return Err(20);
            }
        }
        let block = parse_preparsed(text).map_err(|e| e.code())?;
        let v = block
            .validate(&self.modal, &self.offsets, self.parser_pos)
            .map_err(|e| e.code())?;
        match v {
            Validated::Block(vb) => self.exec_block(vb),
            // A plain line never validates as a jog.
            Validated::Jog(_) => Err(20),
        }
    }

    fn exec_block(&mut self, vb: ValidBlock) -> Outcome {
        let old = self.modal;
        let check = self.state == State::Check;
        let line = vb.line_number.and_then(|n| u32::try_from(n).ok());
        let mut steps: VecDeque<Step> = VecDeque::new();
        // Soft limits: every target this block moves to.
        if self.settings.soft_limits() {
            let mut targets = Vec::new();
            if let Some(Action::GoHome { via, target, .. }) = vb.action {
                targets.extend(via);
                targets.push(target);
            }
            if let Some(m) = vb.motion {
                targets.push(m.target());
            }
            if targets.iter().any(|&t| self.outside_travel(t)) {
                self.soft_limit();
                return Err(SILENT);
            }
        }
        let spindle_change = vb.modal.spindle != old.spindle
            || (vb.modal.spindle_speed != old.spindle_speed
                && old.spindle != isomill_protocol::Spindle::Off);
        let coolant_change = vb.modal.coolant != old.coolant;
        if (spindle_change || coolant_change) && !check {
            steps.push_back(Step::Sync);
            // `spindle_set_state` / `coolant_set_state`: `Ov:` and `A:` in the next report.
            self.counters.ovr = 0;
        }
        self.modal = vb.modal;
        self.update_rpm();
        if let Some(Action::Dwell { seconds }) = vb.action {
            if !check {
                steps.push_back(Step::Dwell {
                    seconds,
                    until: None,
                });
            }
        }
        // GRBL's default build empties the planner before an offset changes
        // (`FORCE_BUFFER_SYNC_DURING_WCO_CHANGE`) and before an EEPROM write
        // (`FORCE_BUFFER_SYNC_DURING_EEPROM_WRITE`): such a line answers once motion is over.
        let wco_change = vb.modal.wcs != old.wcs
            || vb.modal.tool_length_offset != old.tool_length_offset
            || matches!(
                vb.action,
                Some(Action::SetCoordinateOffset { .. } | Action::ResetCoordinateOffset)
            )
            || matches!(vb.action, Some(Action::SetCoordinateData { index, .. })
                if index == usize::from(vb.modal.wcs));
        let eeprom = matches!(
            vb.action,
            Some(Action::SetCoordinateData { .. } | Action::SetHome { .. })
        );
        if !check
            && ((wco_change && self.options.sync_wco()) || (eeprom && self.options.sync_eeprom()))
        {
            steps.push_back(Step::Sync);
        }
        if eeprom {
            steps.push_back(Step::Eeprom { until: None });
        }
        if vb.modal.wcs != old.wcs || vb.modal.tool_length_offset != old.tool_length_offset {
            self.wco_changed();
        }
        let mut moves: VecDeque<PendingMove> = VecDeque::new();
        let rapid = |t: [f64; 3]| PendingMove {
            target: t,
            kind: MotionKind::Rapid,
            feed: 0.0,
            line,
        };
        match vb.action {
            Some(Action::SetCoordinateData { index, values }) => {
                self.offsets.wcs[index] = values;
                if index == usize::from(self.modal.wcs) {
                    self.wco_changed();
                }
            }
            Some(Action::GoHome { via, target, .. }) => {
                if let Some(v) = via {
                    moves.push_back(rapid(v));
                }
                moves.push_back(rapid(target));
                self.parser_pos = target;
            }
            Some(Action::SetHome { slot }) => match slot {
                HomeSlot::G28 => self.offsets.g28 = self.parser_pos,
                HomeSlot::G30 => self.offsets.g30 = self.parser_pos,
            },
            Some(Action::SetCoordinateOffset { offset }) => {
                self.offsets.g92 = offset;
                self.wco_changed();
            }
            Some(Action::ResetCoordinateOffset) => {
                self.offsets.g92 = [0.0; 3];
                self.wco_changed();
            }
            Some(Action::Dwell { .. }) | None => {}
        }
        let inverse = vb.modal.feed_mode == FeedMode::InverseTime;
        let start = self.parser_pos;
        let mut probe = None;
        match vb.motion {
            Some(Motion::Rapid { target }) => moves.push_back(rapid(target)),
            Some(Motion::Linear { target }) => {
                let feed = if inverse {
                    dist(start, target) * vb.feed_rate
                } else {
                    vb.feed_rate
                };
                moves.push_back(PendingMove {
                    target,
                    kind: MotionKind::Feed,
                    feed,
                    line,
                });
            }
            Some(Motion::Arc {
                target,
                center,
                radius,
                clockwise,
                plane,
            }) => {
                let pts = arc_points(
                    start,
                    target,
                    center,
                    radius,
                    plane,
                    clockwise,
                    self.settings.arc_tolerance(),
                );
                let n = pts.len() as f64;
                let mut prev = start;
                for p in pts {
                    let feed = if inverse {
                        dist(prev, p) * vb.feed_rate * n
                    } else {
                        vb.feed_rate
                    };
                    moves.push_back(PendingMove {
                        target: p,
                        kind: MotionKind::Feed,
                        feed,
                        line,
                    });
                    prev = p;
                }
            }
            Some(Motion::Probe {
                target, no_error, ..
            }) if !check => {
                let feed = if inverse {
                    dist(start, target) * vb.feed_rate
                } else {
                    vb.feed_rate
                };
                steps.push_back(Step::Sync);
                steps.push_back(Step::ProbeStart);
                steps.push_back(Step::Moves(
                    [PendingMove {
                        target,
                        kind: MotionKind::Feed,
                        feed,
                        line,
                    }]
                    .into(),
                ));
                probe = Some(no_error);
            }
            Some(Motion::Probe { .. }) | None => {}
        }
        if let Some(m) = vb.motion {
            self.parser_pos = m.target();
        }
        if !moves.is_empty() && !check {
            steps.push_back(Step::Moves(moves));
        }
        if let Some(no_error) = probe {
            steps.push_back(Step::Probe { no_error });
        }
        match vb.program_flow {
            Some(ProgramFlow::Pause) if !check => {
                steps.push_back(Step::Pause { armed: false });
            }
            Some(ProgramFlow::End | ProgramFlow::EndRewind) => {
                if !check {
                    steps.push_back(Step::Sync);
                    self.planner.feed_ovr = 100;
                    self.planner.rapid_ovr = 100;
                    self.spindle_ovr = 100;
                    self.update_rpm();
                    self.wco_changed();
                }
                steps.push_back(Step::Message(report::msg("Pgm End")));
            }
            _ => {}
        }
        if !steps.is_empty() {
            self.pending = Some(Pending {
                steps,
                response: None,
            });
        }
        Ok(())
    }

    /// A `$` line.
    pub(crate) fn exec_system(&mut self, text: &str) -> Outcome {
        let st = self.state;
        let gate_ok = match system_gate(text) {
            SystemGate::Any => true,
            SystemGate::NotCycleOrHold => !matches!(st, State::Run | State::Hold),
            SystemGate::IdleOrJog => matches!(st, State::Idle | State::Jog),
            SystemGate::IdleOrAlarm => matches!(st, State::Idle | State::Alarm),
        };
        if !gate_ok {
            return Err(8);
        }
        let cmd = parse_system_line(text).map_err(|e| e.code())?;
        let inches = self.settings.report_inches();
        match cmd {
            SystemCommand::Help => self.push_line(report::HELP),
            SystemCommand::PrintSettings => {
                for l in self.settings.report_lines() {
                    self.push_line(&l);
                }
            }
            SystemCommand::PrintParameters => {
                let param = |kind, v| Message::Parameter {
                    kind,
                    values: report::in_units(v, inches),
                };
                let o = &self.offsets;
                let mut lines: Vec<Message> = (0..6u8)
                    .map(|i| param(ParamKind::Wcs(i), o.wcs[usize::from(i)]))
                    .collect();
                lines.push(param(ParamKind::G28, o.g28));
                lines.push(param(ParamKind::G30, o.g30));
                lines.push(param(ParamKind::G92, o.g92));
                let tlo = report::in_units([0.0, 0.0, self.modal.tool_length_offset], inches);
                lines.push(Message::ToolLengthOffset(tlo[2]));
                let (pp, ok) = self.probe;
                lines.push(Message::Probe {
                    position: report::in_units(pp, inches),
                    success: ok,
                });
                for m in &lines {
                    let l = report::line(m, inches);
                    self.push_line(&l);
                }
            }
            SystemCommand::PrintParserState => {
                let l = self.modal.to_gc_report(None);
                self.push_line(&l);
            }
            SystemCommand::ToggleCheckMode => {
                if st == State::Check {
                    self.push_line(&report::msg("Disabled"));
                    self.after_response = Some(AfterResponse::Reset);
                } else {
                    if st != State::Idle {
                        return Err(8);
                    }
                    self.state = State::Check;
                    self.push_line(&report::msg("Enabled"));
                }
            }
            SystemCommand::Unlock => {
                if st == State::Alarm {
                    self.push_line(&report::msg("Caution: Unlocked"));
                    self.state = State::Idle;
                }
            }
            SystemCommand::Home => {
                if !self.settings.homing() {
                    return Err(5);
                }
                self.start_homing();
            }
            SystemCommand::Sleep => {
                self.after_response = Some(AfterResponse::Sleep);
            }
            SystemCommand::PrintBuildInfo => {
                let l = format!("[VER:{}:{}]", report::VERSION, self.build_info);
                self.push_line(&l);
                let l = self
                    .options
                    .report_line(crate::planner::PLANNER_BLOCKS, crate::link::RX_BUFFER_SIZE);
                self.push_line(&l);
            }
            SystemCommand::SetBuildInfo(s) => {
                self.build_info = s;
                self.eeprom_write();
            }
            SystemCommand::PrintStartupLines => {
                for i in 0..2 {
                    let l = format!("$N{i}={}", self.startup[i]);
                    self.push_line(&l);
                }
            }
            SystemCommand::SetStartupLine { index, line } => {
                if st != State::Idle {
                    return Err(8);
                }
                // GRBL runs the line through the parser (executing it) before storing.
                self.exec_gcode_text(&line)?;
                if let Some(slot) = self.startup.get_mut(usize::from(index)) {
                    *slot = line;
                }
                self.eeprom_write();
            }
            SystemCommand::Restore(kind) => {
                match kind {
                    RestoreKind::Settings => self.settings = self.defaults.clone(),
                    RestoreKind::Parameters => {
                        self.offsets.wcs = [[0.0; 3]; 6];
                        self.offsets.g28 = [0.0; 3];
                        self.offsets.g30 = [0.0; 3];
                    }
                    RestoreKind::All => {
                        self.settings = self.defaults.clone();
                        self.offsets.wcs = [[0.0; 3]; 6];
                        self.offsets.g28 = [0.0; 3];
                        self.offsets.g30 = [0.0; 3];
                        self.startup = [String::new(), String::new()];
                        self.build_info.clear();
                    }
                }
                self.push_line(&report::msg("Restoring defaults"));
                self.after_response = Some(AfterResponse::Reset);
            }
            SystemCommand::Jog(body) => return self.exec_jog(&body),
            SystemCommand::SetSetting { id, value } => {
                self.settings
                    .set(u16::from(id), value)
                    .map_err(|e| e.code())?;
                self.eeprom_write();
            }
        }
        Ok(())
    }

    /// An EEPROM write once the planner is empty (a `$N` line may have queued motion):
    /// interrupts off while it is written, the `ok` waits, arriving bytes are lost.
    fn eeprom_write(&mut self) {
        let mut steps = Vec::new();
        if self.options.sync_eeprom() {
            steps.push(Step::Sync);
        }
        steps.push(Step::Eeprom { until: None });
        match &mut self.pending {
            Some(p) => p.steps.extend(steps),
            None => {
                self.pending = Some(Pending {
                    steps: steps.into(),
                    response: None,
                })
            }
        }
    }

    fn exec_jog(&mut self, body: &str) -> Outcome {
        let block = parse_jog(body).map_err(|e| e.code())?;
        let v = block
            .validate(&self.modal, &self.offsets, self.parser_pos)
            .map_err(|e| e.code())?;
        let Validated::Jog(mut j) = v else {
            return Err(16);
        };
        if !block.has_axis_words() {
            // GRBL's jog target is the block's zero-initialised target unless an axis
            // word fills it in: a jog without one goes to machine zero.
            j.target = [0.0; 3];
        }
        if self.settings.soft_limits() && self.outside_travel(j.target) {
            return Err(15);
        }
        let line = j.line_number.and_then(|n| u32::try_from(n).ok());
        self.parser_pos = j.target;
        self.pending = Some(Pending {
            steps: [Step::Moves(
                [PendingMove {
                    target: j.target,
                    kind: MotionKind::Jog,
                    feed: j.feed_rate,
                    line,
                }]
                .into(),
            )]
            .into(),
            response: None,
        });
        Ok(())
    }

    /// `$H`: Z first, then X and Y; each group seeks its switches, pulls off, locates
    /// slowly and pulls off again. Switches sit at the ends of travel: 0, or −max travel
    /// for axes whose `$23` bit is set.
    fn start_homing(&mut self) {
        let seek = self.settings.homing_seek();
        let feed = self.settings.homing_feed();
        let pull = self.settings.homing_pulloff();
        let mask = self.settings.homing_dir_mask();
        let mut pos = self.planner.position();
        let mut moves = VecDeque::new();
        for group in [&[2usize][..], &[0, 1][..]] {
            let mut sw = pos;
            let mut off = pos;
            for &i in group {
                let neg = mask & (1 << i) != 0;
                sw[i] = if neg {
                    -self.settings.max_travel(i)
                } else {
                    0.0
                };
                off[i] = if neg { sw[i] + pull } else { sw[i] - pull };
            }
            for (t, f) in [(sw, seek), (off, seek), (sw, feed), (off, seek)] {
                moves.push_back(PendingMove {
                    target: t,
                    kind: MotionKind::Homing,
                    feed: f,
                    line: None,
                });
            }
            pos = off;
        }
        self.state = State::Home;
        self.pending = Some(Pending {
            steps: [Step::Moves(moves), Step::HomingDone { position: pos }].into(),
            response: None,
        });
    }
}

/// Something a `$` command does once its `ok` is out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum AfterResponse {
    Reset,
    Sleep,
}
