//! GRBL's motion planner and a continuous-time stepper: 15 blocks, trapezoidal acceleration,
//! junction-deviation corner speeds, feed hold and overrides.
//!
//! Speeds are mm/s, accelerations mm/s², times s. The planner is replanned (a backward pass
//! from a full stop after the last block, then a forward pass from the executing block's
//! present speed) whenever blocks, overrides or the hold state change; with at most 15
//! blocks this costs nothing and removes GRBL's incremental bookkeeping.
//!
//! The arithmetic (axis limits, junction speeds, the replanning pass) is
//! [`isomill_protocol::motion`], which the host's run-time estimate runs too, so the two
//! cannot drift apart; this module adds the queue, the stepper, holds and overrides.

use std::collections::VecDeque;

pub use isomill_protocol::motion::PLANNER_BLOCKS;
use isomill_protocol::motion::{
    junction_speed_sqr, plan_entries, Limits, Segment, Straight, MIN_FEED_MM_MIN,
};

use crate::settings::Settings;

/// What a block is for; decides its override and its status state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionKind {
    /// G0: the rapid override applies; a rapid through material is a crash.
    Rapid,
    /// G1/G2/G3 (and probing): the feed override applies.
    Feed,
    /// `$J=`: no overrides, cancellable.
    Jog,
    /// Homing cycle moves (system motion, no overrides).
    Homing,
}

/// One planned straight move.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    pub start: [f64; 3],
    pub target: [f64; 3],
    pub unit: [f64; 3],
    pub length: f64,
    pub kind: MotionKind,
    /// Programmed speed before overrides, mm/s (already capped by the axis rates).
    pub programmed: f64,
    /// Axis-limited maximum speed (the rapid rate along this direction), mm/s.
    pub rapid: f64,
    pub accel: f64,
    /// Junction limit at this block's start, mm/s squared.
    pub max_junction_sqr: f64,
    /// Spindle speed while this block runs (for `FS:`).
    pub rpm: f64,
    /// Line number (`N`), if any.
    pub line: Option<u32>,
    /// Unique id, for per-block bookkeeping (crash counting).
    pub id: u64,
    nominal: f64,
    entry: f64,
}

impl Block {
    /// Planned nominal speed after overrides, mm/s.
    pub fn nominal(&self) -> f64 {
        self.nominal
    }
    /// Planned entry speed, mm/s.
    pub fn entry(&self) -> f64 {
        self.entry
    }
}

/// A move executed by the stepper, handed back for material removal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    /// The block's id (unique over the planner's life).
    pub block: u64,
    pub from: [f64; 3],
    pub to: [f64; 3],
    pub kind: MotionKind,
}

/// The planner settings of the mill.
fn limits(settings: &Settings) -> Limits {
    Limits {
        max_rate: [0, 1, 2].map(|i| settings.max_rate(i)),
        accel: [0, 1, 2].map(|i| settings.accel(i)),
        junction_deviation: settings.junction_deviation(),
    }
}

/// The planner plus the executing (stepper) state.
#[derive(Debug, Clone)]
pub struct Planner {
    blocks: VecDeque<Block>,
    /// End of the last queued block (where the next one starts).
    end: [f64; 3],
    prev_unit: [f64; 3],
    prev_nominal: f64,
    /// Distance travelled into the front block, mm.
    s: f64,
    /// Present speed, mm/s.
    v: f64,
    /// Decelerating to a stop (feed hold or cancel).
    hold: bool,
    /// Where the last emitted piece ended (material removal is done in pieces).
    cut_from: [f64; 3],
    pub feed_ovr: u8,
    pub rapid_ovr: u8,
    next_id: u64,
}

impl Planner {
    /// An empty planner at machine position `pos`.
    pub fn new(pos: [f64; 3]) -> Self {
        Planner {
            blocks: VecDeque::new(),
            end: pos,
            prev_unit: [0.0; 3],
            prev_nominal: 0.0,
            s: 0.0,
            v: 0.0,
            hold: false,
            cut_from: pos,
            feed_ovr: 100,
            rapid_ovr: 100,
            next_id: 0,
        }
    }

    /// Number of queued blocks (the executing one included).
    pub fn len(&self) -> usize {
        self.blocks.len()
    }
    /// No blocks queued.
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }
    /// All 15 blocks in use.
    pub fn is_full(&self) -> bool {
        self.blocks.len() >= PLANNER_BLOCKS
    }
    /// Free blocks, as `Bf:` reports them.
    pub fn available(&self) -> usize {
        PLANNER_BLOCKS - self.blocks.len().min(PLANNER_BLOCKS)
    }
    /// The executing block.
    pub fn front(&self) -> Option<&Block> {
        self.blocks.front()
    }
    /// Present speed, mm/s.
    pub fn speed(&self) -> f64 {
        self.v
    }
    /// True while decelerating for a hold or cancel, or stopped in one.
    pub fn holding(&self) -> bool {
        self.hold
    }
    /// Position where the next queued block will start.
    pub fn end(&self) -> [f64; 3] {
        self.end
    }

    /// Present tool position.
    pub fn position(&self) -> [f64; 3] {
        match self.blocks.front() {
            Some(b) => [
                b.start[0] + b.unit[0] * self.s,
                b.start[1] + b.unit[1] * self.s,
                b.start[2] + b.unit[2] * self.s,
            ],
            None => self.end,
        }
    }

    /// Queue a straight move to `target` at `feed_mm_min` (ignored for rapids, which use
    /// the axis maximum rates). Zero-length moves are dropped like GRBL does. The caller
    /// checks `is_full` first.
    pub fn push(
        &mut self,
        target: [f64; 3],
        kind: MotionKind,
        feed_mm_min: f64,
        rpm: f64,
        line: Option<u32>,
        settings: &Settings,
    ) {
        let start = self.end;
        // GRBL plans in whole steps: moves under one step on every axis vanish.
        let steps_any = (0..3).any(|i| {
            (target[i] * settings.steps_per_mm(i)).round()
                != (start[i] * settings.steps_per_mm(i)).round()
        });
        let limits = limits(settings);
        let Some(m) = Straight::new(start, target, &limits).filter(|_| steps_any) else {
            self.end = target;
            return;
        };
        let (length, unit, rapid, accel) = (m.length, m.unit, m.rapid, m.accel);
        let programmed = match kind {
            MotionKind::Rapid => rapid,
            _ => (feed_mm_min / 60.0).min(rapid),
        };
        let max_junction_sqr = if self.blocks.is_empty() || kind == MotionKind::Homing {
            0.0
        } else {
            junction_speed_sqr(self.prev_unit, unit, &limits)
        };
        self.blocks.push_back(Block {
            start,
            target,
            unit,
            length,
            kind,
            programmed,
            rapid,
            accel,
            max_junction_sqr,
            rpm,
            line,
            id: self.next_id,
            nominal: 0.0,
            entry: 0.0,
        });
        self.next_id += 1;
        self.prev_unit = unit;
        self.end = target;
        self.replan();
        self.prev_nominal = self.blocks.back().map_or(0.0, |b| b.nominal);
    }

    fn nominal_of(&self, b: &Block) -> f64 {
        let v = match b.kind {
            MotionKind::Rapid => b.rapid * self.rapid_ovr as f64 / 100.0,
            MotionKind::Feed => (b.programmed * self.feed_ovr as f64 / 100.0).min(b.rapid),
            MotionKind::Jog | MotionKind::Homing => b.programmed,
        };
        v.max(MIN_FEED_MM_MIN / 60.0)
    }

    /// Recompute nominal and entry speeds of every block.
    pub fn replan(&mut self) {
        let n = self.blocks.len();
        if n == 0 {
            return;
        }
        let noms: Vec<f64> = self.blocks.iter().map(|b| self.nominal_of(b)).collect();
        for (i, b) in self.blocks.iter_mut().enumerate() {
            b.nominal = noms[i];
        }
        let segments: Vec<Segment> = self
            .blocks
            .iter()
            .zip(&noms)
            .map(|(b, &nominal)| Segment {
                length: b.length,
                accel: b.accel,
                nominal,
                max_junction_sqr: b.max_junction_sqr,
            })
            .collect();
        let mut entry = Vec::with_capacity(n);
        plan_entries(&segments, self.v, self.s, &mut entry);
        if self.hold {
            for e in entry.iter_mut().skip(1) {
                *e = 0.0;
            }
        }
        for (b, e) in self.blocks.iter_mut().zip(entry) {
            b.entry = e;
        }
    }

    /// Start decelerating to a stop (feed hold, jog cancel).
    pub fn start_hold(&mut self) {
        self.hold = true;
        self.replan();
    }

    /// Leave a completed hold and go on (cycle start).
    pub fn resume(&mut self) {
        self.hold = false;
        self.replan();
    }

    /// Stopped (no motion in progress): nothing queued, or held at zero speed.
    pub fn stopped(&self) -> bool {
        self.blocks.is_empty() || (self.hold && self.v == 0.0)
    }

    /// Drop every queued block, keeping the present position (after a completed hold or
    /// on reset).
    pub fn flush(&mut self) -> Option<Piece> {
        let piece = self.emit(MotionKind::Feed);
        let pos = self.position();
        self.blocks.clear();
        self.end = pos;
        self.s = 0.0;
        self.v = 0.0;
        self.hold = false;
        self.prev_unit = [0.0; 3];
        self.prev_nominal = 0.0;
        piece
    }

    /// Make the present position the new origin of the path (homing sets position).
    pub fn set_position(&mut self, pos: [f64; 3]) {
        self.blocks.clear();
        self.end = pos;
        self.cut_from = pos;
        self.s = 0.0;
        self.v = 0.0;
    }

    fn emit(&mut self, kind: MotionKind) -> Option<Piece> {
        let to = self.position();
        if to == self.cut_from {
            return None;
        }
        let p = Piece {
            block: self.blocks.front().map_or(u64::MAX, |b| b.id),
            from: self.cut_from,
            to,
            kind: self.blocks.front().map_or(kind, |b| b.kind),
        };
        self.cut_from = to;
        Some(p)
    }

    /// Time until the motion stops if nothing else happens (a bound for fast mode).
    pub fn time_to_next_block_end(&self) -> Option<f64> {
        let b = self.blocks.front()?;
        if self.stopped() {
            return None;
        }
        let rem = (b.length - self.s).max(0.0);
        // A bound on the mean speed over the rest of the block: at least the present
        // speed, or half the peak of a triangle from rest (an overestimate of the time by
        // at most about 2×; the stepper stops at the block end anyway).
        let mean = self
            .v
            .max(0.5 * b.nominal.min((b.accel * rem).sqrt()))
            .max(1e-9);
        Some((rem / mean).max(1e-6))
    }

    /// Advance the stepper by up to `dt` seconds, appending executed pieces (one per
    /// finished block, and long blocks in pieces of at most `piece_len` mm). Stops early
    /// when a block finishes, so the caller can refill the planner at the right moment.
    /// Returns the time consumed.
    pub fn step(&mut self, dt0: f64, piece_len: f64, out: &mut Vec<Piece>) -> f64 {
        let mut dt = dt0;
        let mut done = 0;
        let mut guard = 0;
        while dt > 0.0 && !self.blocks.is_empty() {
            guard += 1;
            if guard > 10_000 {
                break;
            }
            if self.hold && self.v == 0.0 {
                break;
            }
            let b = &self.blocks[0];
            let (len, a, vn) = (b.length, b.accel, b.nominal);
            let vx = self.blocks.get(1).map_or(0.0, |n| n.entry);
            let rem = (len - self.s).max(0.0);
            let v = self.v;
            // Choose the phase and how long it lasts.
            let (acc, t_phase) = if self.hold {
                // Decelerate to zero; may cross into the next block.
                let t_stop = v / a;
                let d_stop = v * v / (2.0 * a);
                if d_stop <= rem {
                    (-a, t_stop)
                } else {
                    let disc = (v * v - 2.0 * a * rem).max(0.0);
                    (-a, (v - disc.sqrt()) / a)
                }
            } else {
                let v_curve = (vx * vx + 2.0 * a * rem).sqrt();
                if v > vn + 1e-9 && v_curve > vn {
                    // Above nominal after an override cut: ramp down to it.
                    (-a, ((v - vn) / a).min(rem / vn.max(1e-9)))
                } else if v + 1e-9 >= v_curve {
                    // On the deceleration curve to the exit speed.
                    (-a, ((v - vx) / a).max(0.0))
                } else if v + 1e-9 < vn {
                    // Accelerate until nominal or the deceleration curve.
                    let sigma = ((vx * vx - v * v) + 2.0 * a * rem) / (4.0 * a);
                    let v_meet = (v * v + 2.0 * a * sigma.max(0.0)).sqrt();
                    (a, ((v_meet.min(vn) - v) / a).max(0.0))
                } else {
                    // Cruise until the deceleration point.
                    let s_dec = rem - (vn * vn - vx * vx).max(0.0) / (2.0 * a);
                    (0.0, (s_dec.max(0.0) / vn.max(1e-9)).max(0.0))
                }
            };
            let mut t = t_phase.min(dt);
            let mut ds = v * t + 0.5 * acc * t * t;
            let mut nv = (v + acc * t).max(0.0);
            if t_phase <= 0.0 && !self.hold {
                // Degenerate phase (rounding): finish the block at the curve's speed.
                ds = rem;
                nv = vx;
                t = 0.0;
            }
            if ds >= rem - 1e-12 || (t == t_phase && !self.hold && acc < 0.0 && nv <= vx + 1e-9) {
                // Block finished.
                let took = if ds > 0.0 && ds > rem {
                    t * rem / ds
                } else {
                    t
                };
                self.s = len;
                if let Some(p) = self.emit(MotionKind::Feed) {
                    out.push(p);
                }
                self.blocks.pop_front();
                self.s = 0.0;
                self.v = if self.blocks.is_empty() {
                    0.0
                } else if self.hold {
                    nv
                } else {
                    self.blocks[0].entry.max(nv.min(self.blocks[0].entry))
                };
                done += 1;
                dt -= took.max(0.0);
                break;
            }
            self.s += ds.max(0.0);
            self.v = nv;
            dt -= t;
            if self.hold && nv <= 1e-9 {
                self.v = 0.0;
            }
            if self.s_since_cut() > piece_len {
                if let Some(p) = self.emit(MotionKind::Feed) {
                    out.push(p);
                }
            }
        }
        if self.blocks.is_empty() {
            self.v = 0.0;
        } else if self.hold && self.v == 0.0 {
            if let Some(p) = self.emit(MotionKind::Feed) {
                out.push(p);
            }
        }
        if (self.blocks.is_empty() && done == 0) || (self.hold && self.v == 0.0) {
            // Nothing more can happen: the whole interval passed.
            return dt0;
        }
        // A finished block (the last one included) ends the call at its exact end time, so
        // the caller's clock records when motion stopped and refills the planner then.
        (dt0 - dt).max(0.0)
    }

    fn s_since_cut(&self) -> f64 {
        let p = self.position();
        let d: f64 = (0..3).map(|i| (p[i] - self.cut_from[i]).powi(2)).sum();
        d.sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(p: &mut Planner, dt: f64, t_max: f64) -> (f64, Vec<Piece>, f64) {
        let mut out = Vec::new();
        let mut t = 0.0;
        let mut vmax = 0.0f64;
        while !p.is_empty() && t < t_max {
            let mut left = dt;
            while left > 1e-12 && !p.is_empty() {
                let used = p.step(left, 1.0, &mut out);
                left -= used;
            }
            vmax = vmax.max(p.speed());
            t += dt;
        }
        (t, out, vmax)
    }

    #[test]
    fn single_move_takes_trapezoid_time() {
        let s = Settings::default();
        let mut p = Planner::new([0.0; 3]);
        // 10 mm at 300 mm/min = 5 mm/s, a = 10 mm/s²: ramps of 0.5 s and 1.25 mm each.
        p.push([10.0, 0.0, 0.0], MotionKind::Feed, 300.0, 0.0, None, &s);
        let (t, pieces, vmax) = run(&mut p, 0.001, 100.0);
        let want = 0.5 + 0.5 + (10.0 - 2.5) / 5.0;
        assert!((t - want).abs() < 0.01, "{t} vs {want}");
        assert!((vmax - 5.0).abs() < 1e-6);
        assert_eq!(pieces.last().unwrap().to, [10.0, 0.0, 0.0]);
    }

    #[test]
    fn a_long_step_returns_when_motion_ends() {
        // Two blocks, one call each with a long interval: each call stops at its block's
        // end, the last one included, so the caller's clock knows when motion stopped.
        let s = Settings::default();
        let mut p = Planner::new([0.0; 3]);
        p.push([10.0, 0.0, 0.0], MotionKind::Feed, 300.0, 0.0, None, &s);
        p.push([10.0, 10.0, 0.0], MotionKind::Feed, 300.0, 0.0, None, &s);
        let mut out = Vec::new();
        let mut t = 0.0;
        let mut calls = 0;
        while !p.is_empty() {
            t += p.step(100.0, 100.0, &mut out);
            calls += 1;
        }
        assert_eq!(calls, 2);
        let j = p_entry_90(&s);
        let want = isomill_protocol::motion::trapezoid_time(10.0, 0.0, j, 5.0, 10.0) * 2.0;
        assert!((t - want).abs() < 1e-9, "{t} vs {want}");
        assert_eq!(
            p.step(1.0, 1.0, &mut out),
            1.0,
            "nothing queued: the interval passes"
        );
    }

    /// The junction speed of a 90° corner in XY at 300 mm/min.
    fn p_entry_90(s: &Settings) -> f64 {
        let mut p = Planner::new([0.0; 3]);
        p.push([10.0, 0.0, 0.0], MotionKind::Feed, 300.0, 0.0, None, s);
        p.push([10.0, 10.0, 0.0], MotionKind::Feed, 300.0, 0.0, None, s);
        p.blocks[1].entry
    }

    #[test]
    fn triangle_when_too_short() {
        let s = Settings::default();
        let mut p = Planner::new([0.0; 3]);
        p.push([1.0, 0.0, 0.0], MotionKind::Feed, 3000.0, 0.0, None, &s);
        let (t, _, vmax) = run(&mut p, 0.0005, 100.0);
        // Accelerate 0.5 mm, decelerate 0.5 mm at 10 mm/s²: peak sqrt(10), time 2·sqrt(0.1).
        assert!((vmax - 10f64.sqrt()).abs() < 0.01, "{vmax}");
        assert!((t - 2.0 * 0.1f64.sqrt()).abs() < 0.01, "{t}");
    }

    #[test]
    fn junction_speed_follows_grbl_formula() {
        let s = Settings::default();
        let mut p = Planner::new([0.0; 3]);
        p.push([100.0, 0.0, 0.0], MotionKind::Feed, 6000.0, 0.0, None, &s);
        p.push([100.0, 100.0, 0.0], MotionKind::Feed, 6000.0, 0.0, None, &s);
        // 90°: sin(45°)=0.7071; a along (−1,1)/√2 = 10·√2 … limited to 10/0.7071.
        let sin = 0.5f64.sqrt();
        let ja = 10.0 / sin;
        let want = (ja * 0.01 * sin / (1.0 - sin)).sqrt();
        assert!((p.blocks[1].max_junction_sqr.sqrt() - want).abs() < 1e-9);
        assert!((p.blocks[1].entry - want).abs() < 1e-9);
        // Straight continuation: no limit from the junction.
        p.push([100.0, 200.0, 0.0], MotionKind::Feed, 6000.0, 0.0, None, &s);
        assert!(p.blocks[2].max_junction_sqr.is_infinite());
    }

    #[test]
    fn hold_stops_within_braking_distance() {
        let s = Settings::default();
        let mut p = Planner::new([0.0; 3]);
        p.push([50.0, 0.0, 0.0], MotionKind::Feed, 300.0, 0.0, None, &s);
        let mut out = Vec::new();
        for _ in 0..2000 {
            p.step(0.001, 1.0, &mut out);
        }
        let x0 = p.position()[0];
        assert!((p.speed() - 5.0).abs() < 1e-9);
        p.start_hold();
        for _ in 0..2000 {
            p.step(0.001, 1.0, &mut out);
        }
        assert_eq!(p.speed(), 0.0);
        assert!((p.position()[0] - x0 - 1.25).abs() < 0.01);
        p.resume();
        let (_, _, _) = run(&mut p, 0.001, 100.0);
        assert_eq!(p.position(), [50.0, 0.0, 0.0]);
    }
}
