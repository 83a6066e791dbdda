//! GRBL 1.1's planner arithmetic, with no clock: axis-limited speeds and accelerations,
//! junction-deviation corner speeds, the backward/forward replanning pass over the queued
//! blocks, trapezoid times, and a run-time estimator with GRBL's 15-block look-ahead.
//!
//! The simulated mill's stepper and the host's run-time estimate both use this module, so
//! a program's estimated time and the time the simulator takes to run it come from one
//! model. Speeds are mm/s, accelerations mm/s², lengths mm, times s.

use std::collections::VecDeque;

/// Usable planner blocks of GRBL 1.1h on an Uno (`$I` reports `[OPT:V,15,128]`).
pub const PLANNER_BLOCKS: usize = 15;

/// GRBL's minimum feed, mm/min: nothing moves slower.
pub const MIN_FEED_MM_MIN: f64 = 1.0;

/// Zero accelerations are legal settings; this floor keeps the motion finite.
const MIN_ACCEL: f64 = 1e-3;

/// Cosines beyond these count as a reversal (stop) or a straight continuation (no limit).
const COS_REVERSAL: f64 = 0.999_999;

/// The machine settings the planner uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// `$110…$112`, mm/min (also the rapid rate).
    pub max_rate: [f64; 3],
    /// `$120…$122`, mm/s².
    pub accel: [f64; 3],
    /// `$11`, mm.
    pub junction_deviation: f64,
}

/// The largest value along `unit` whose axis components stay within `max`
/// (GRBL's `limit_value_by_axis_maximum`).
pub fn limit_by_axes(max: [f64; 3], unit: [f64; 3]) -> f64 {
    let mut v = f64::INFINITY;
    for i in 0..3 {
        if unit[i].abs() > 1e-12 {
            v = v.min(max[i] / unit[i].abs());
        }
    }
    v
}

/// A straight move's geometry and its axis-limited speed and acceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Straight {
    pub length: f64,
    pub unit: [f64; 3],
    /// The rapid rate along this direction, mm/s.
    pub rapid: f64,
    pub accel: f64,
}

impl Straight {
    /// From `start` to `target`; `None` for a move of no (or no finite) length.
    pub fn new(start: [f64; 3], target: [f64; 3], limits: &Limits) -> Option<Straight> {
        let d = [
            target[0] - start[0],
            target[1] - start[1],
            target[2] - start[2],
        ];
        let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if !length.is_finite() || length <= 0.0 {
            return None;
        }
        let unit = [d[0] / length, d[1] / length, d[2] / length];
        let rates = limits.max_rate.map(|r| r / 60.0);
        Some(Straight {
            length,
            unit,
            rapid: limit_by_axes(rates, unit).max(MIN_FEED_MM_MIN / 60.0),
            accel: limit_by_axes(limits.accel, unit).max(MIN_ACCEL),
        })
    }

    /// Speed for a feed of `feed_mm_min` (`None`: a rapid), capped by the axis rates.
    pub fn speed(&self, feed_mm_min: Option<f64>) -> f64 {
        feed_mm_min
            .map_or(self.rapid, |f| (f / 60.0).min(self.rapid))
            .max(MIN_FEED_MM_MIN / 60.0)
    }
}

/// Squared junction speed limit between a move along `prev` and one along `unit`:
/// `v² = a·δ·s/(1 − s)` with `s = sin(θ/2)` and `a` the acceleration limit along the
/// junction vector `unit − prev`, as GRBL 1.1 computes it.
pub fn junction_speed_sqr(prev: [f64; 3], unit: [f64; 3], limits: &Limits) -> f64 {
    let cos = -(0..3).map(|i| prev[i] * unit[i]).sum::<f64>();
    if cos > COS_REVERSAL {
        return 0.0;
    }
    if cos < -COS_REVERSAL {
        return f64::INFINITY;
    }
    let mut ju = [unit[0] - prev[0], unit[1] - prev[1], unit[2] - prev[2]];
    let n = (ju[0] * ju[0] + ju[1] * ju[1] + ju[2] * ju[2]).sqrt();
    ju.iter_mut().for_each(|c| *c /= n);
    let a = limit_by_axes(limits.accel, ju);
    let sin = (0.5 * (1.0 - cos)).sqrt();
    (a * limits.junction_deviation * sin / (1.0 - sin)).max(0.0)
}

/// What the replanning pass needs of a queued block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub length: f64,
    pub accel: f64,
    /// Nominal (cruise) speed, overrides applied.
    pub nominal: f64,
    /// Junction limit at the block's start, squared.
    pub max_junction_sqr: f64,
}

/// Entry speeds of queued blocks: a backward pass from a full stop after the last one, then
/// a forward pass from the executing (first) block's present speed `v` at `s` mm into it.
/// Entry `i ≥ 1` is capped by its junction and both blocks' nominal speeds; entry 0 is `v`.
pub fn plan_entries(blocks: &[Segment], v: f64, s: f64, entry: &mut Vec<f64>) {
    let n = blocks.len();
    entry.clear();
    entry.resize(n, 0.0);
    if n == 0 {
        return;
    }
    let mut exit = 0.0f64;
    for i in (1..n).rev() {
        let b = &blocks[i];
        let cap = b
            .max_junction_sqr
            .sqrt()
            .min(b.nominal)
            .min(blocks[i - 1].nominal);
        let e = cap.min((exit * exit + 2.0 * b.accel * b.length).sqrt());
        entry[i] = e;
        exit = e;
    }
    entry[0] = v;
    let f = &blocks[0];
    let mut reach = (v * v + 2.0 * f.accel * (f.length - s).max(0.0)).sqrt();
    for (e, b) in entry.iter_mut().zip(blocks).skip(1) {
        *e = e.min(reach);
        reach = (*e * *e + 2.0 * b.accel * b.length).sqrt();
    }
}

/// Time of one block: accelerate from `v0`, cruise at most at `vn`, decelerate to `v1`.
pub fn trapezoid_time(len: f64, v0: f64, v1: f64, vn: f64, a: f64) -> f64 {
    let d_acc = (vn * vn - v0 * v0) / (2.0 * a);
    let d_dec = (vn * vn - v1 * v1) / (2.0 * a);
    if d_acc + d_dec <= len {
        (vn - v0) / a + (vn - v1) / a + (len - d_acc - d_dec) / vn
    } else {
        // Triangle: the peak speed where both ramps meet.
        let vp = ((2.0 * a * len + v0 * v0 + v1 * v1) / 2.0).sqrt();
        (vp - v0).max(0.0) / a + (vp - v1).max(0.0) / a
    }
}

/// Run time of a move sequence on a mill whose sender never lets the planner starve: a
/// new block arrives the moment the executing one finishes and frees its slot, so the
/// planner always sees the next `depth` blocks and nothing beyond them. This is what the
/// simulated mill does when its RX buffer always holds the next line.
#[derive(Debug, Clone)]
pub struct Lookahead {
    limits: Limits,
    depth: usize,
    window: VecDeque<Segment>,
    prev_unit: [f64; 3],
    /// Speed at the start of the front block.
    v: f64,
    time: f64,
    scratch_segments: Vec<Segment>,
    scratch_entry: Vec<f64>,
}

impl Lookahead {
    /// An empty planner of `depth` blocks (at least 1), at rest.
    pub fn new(limits: Limits, depth: usize) -> Lookahead {
        Lookahead {
            limits,
            depth: depth.max(1),
            window: VecDeque::new(),
            prev_unit: [0.0; 3],
            v: 0.0,
            time: 0.0,
            scratch_segments: Vec::new(),
            scratch_entry: Vec::new(),
        }
    }

    /// Queue a straight move; `feed_mm_min` `None` is a rapid. Moves of no length vanish.
    pub fn push(&mut self, start: [f64; 3], target: [f64; 3], feed_mm_min: Option<f64>) {
        let Some(m) = Straight::new(start, target, &self.limits) else {
            return;
        };
        if self.window.len() >= self.depth {
            self.execute_front();
        }
        let max_junction_sqr = if self.window.is_empty() {
            0.0
        } else {
            junction_speed_sqr(self.prev_unit, m.unit, &self.limits)
        };
        self.window.push_back(Segment {
            length: m.length,
            accel: m.accel,
            nominal: m.speed(feed_mm_min),
            max_junction_sqr,
        });
        self.prev_unit = m.unit;
    }

    /// Run everything queued to a stop (a dwell, a pause or the program's end).
    pub fn drain(&mut self) {
        while !self.window.is_empty() {
            self.execute_front();
        }
    }

    /// Add time spent standing still (a dwell).
    pub fn wait(&mut self, seconds: f64) {
        self.drain();
        if seconds.is_finite() && seconds > 0.0 {
            self.time += seconds;
        }
    }

    /// Seconds so far, the queued blocks run to a stop.
    pub fn finish(mut self) -> f64 {
        self.drain();
        self.time
    }

    /// Plan the window as it stands, then run its front block to the next block's entry.
    fn execute_front(&mut self) {
        self.scratch_segments.clear();
        self.scratch_segments.extend(self.window.iter().copied());
        plan_entries(&self.scratch_segments, self.v, 0.0, &mut self.scratch_entry);
        let Some(f) = self.window.pop_front() else {
            return;
        };
        let exit = self.scratch_entry.get(1).copied().unwrap_or(0.0);
        self.time += trapezoid_time(f.length, self.v, exit, f.nominal, f.accel);
        self.v = exit;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRBL: Limits = Limits {
        max_rate: [500.0; 3],
        accel: [10.0; 3],
        junction_deviation: 0.01,
    };

    #[test]
    fn junction_uses_the_acceleration_along_the_junction_vector() {
        // 90° in XY: the junction vector is (−1, 1)/√2, along which X and Y allow 10·√2.
        let v2 = junction_speed_sqr([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], &GRBL);
        let s = 0.5f64.sqrt();
        let want = 10.0 / s * 0.01 * s / (1.0 - s);
        assert!((v2 - want).abs() < 1e-12, "{v2} vs {want}");
        assert_eq!(
            junction_speed_sqr([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], &GRBL),
            0.0
        );
        assert!(junction_speed_sqr([1.0, 0.0, 0.0], [1.0, 0.0, 0.0], &GRBL).is_infinite());
    }

    #[test]
    fn straight_chain_runs_as_one_move_and_a_short_window_slows_it() {
        // 40 collinear 1 mm moves at 8.33 mm/s: stopping takes 3.47 mm.
        let run = |depth: usize| {
            let mut la = Lookahead::new(GRBL, depth);
            for i in 0..40 {
                la.push(
                    [i as f64, 0.0, 0.0],
                    [i as f64 + 1.0, 0.0, 0.0],
                    Some(500.0),
                );
            }
            la.finish()
        };
        let v = 500.0 / 60.0;
        let one = trapezoid_time(40.0, 0.0, 0.0, v, 10.0);
        assert!((run(40) - one).abs() < 1e-9, "{} vs {one}", run(40));
        assert!((run(15) - one).abs() < 1e-9, "15 mm of look-ahead suffice");
        // Two blocks see 2 mm ahead: the speed never exceeds sqrt(2·a·2 mm) < 8.33.
        assert!(run(2) > one + 0.5, "{} vs {one}", run(2));
    }

    #[test]
    fn entries_respect_junction_nominal_and_braking() {
        let seg = |length: f64, nominal: f64, j: f64| Segment {
            length,
            accel: 10.0,
            nominal,
            max_junction_sqr: j,
        };
        let mut e = Vec::new();
        plan_entries(
            &[
                seg(10.0, 5.0, 0.0),
                seg(10.0, 3.0, 4.0),
                seg(0.2, 5.0, 100.0),
            ],
            0.0,
            0.0,
            &mut e,
        );
        assert_eq!(e[0], 0.0);
        assert!((e[1] - 2.0).abs() < 1e-12, "junction 2 mm/s: {e:?}");
        // The last block must stop within 0.2 mm: sqrt(2·10·0.2) = 2.
        assert!((e[2] - 2.0).abs() < 1e-12, "{e:?}");
    }
}
