//! The machine (travel envelope, rates, accelerations) and a run-time estimate with GRBL's
//! planner model: trapezoidal speed profiles, junction speeds from the junction deviation
//! `v² = a·δ·sin(θ/2)/(1 − sin(θ/2))` (acceleration along the junction vector), per-axis
//! rate and acceleration limits, a 15-block look-ahead.
//!
//! The arithmetic is [`isomill_protocol::motion`], the same code the simulated mill's
//! stepper runs, so the estimate is the simulator's run time when the sender never lets
//! the planner starve. Not modelled: moves shorter than one step (GRBL drops them), arcs
//! (not used by the planner), overrides.

use isomill_protocol::motion::{trapezoid_time, Limits, Lookahead, PLANNER_BLOCKS};
use isomill_protocol::Aabb;
use serde::Serialize;

/// Where the tool may go, in work coordinates (mm): GRBL's `−$13x … 0` less the work
/// offset for a machine homed at the positive end ([`Aabb::from_grbl`]).
pub type MachineEnvelope = Aabb;

/// Machine limits for the run-time estimate and the bounds check.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Machine {
    #[serde(serialize_with = "super::placement::serialize_box")]
    pub envelope: MachineEnvelope,
    /// `$110…$112`, mm/min (also the rapid rate).
    pub max_rate: [f64; 3],
    /// `$120…$122`, mm/s².
    pub accel: [f64; 3],
    /// `$11`, mm.
    pub junction_deviation: f64,
}

impl Default for Machine {
    /// GRBL 1.1h defaults, with no travel limit.
    fn default() -> Machine {
        Machine {
            envelope: MachineEnvelope::unlimited(),
            max_rate: [500.0; 3],
            accel: [10.0; 3],
            junction_deviation: 0.01,
        }
    }
}

/// One executable step of a program.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Step {
    /// Straight move to `to`; `feed` mm/min, or `None` for a rapid (G0).
    Line { to: [f64; 3], feed: Option<f64> },
    /// Dwell, seconds.
    Dwell(f64),
    /// Program pause (M0): the planner empties, the operator resumes.
    Pause,
}

impl Machine {
    /// The planner's view of these limits.
    pub fn limits(&self) -> Limits {
        Limits {
            max_rate: self.max_rate,
            accel: self.accel,
            junction_deviation: self.junction_deviation,
        }
    }
}

/// Estimated run time in seconds of `steps` starting from `start`, dwells included, pauses
/// counted as zero. The planner empties (speed 0) at every dwell and pause, and sees
/// [`PLANNER_BLOCKS`] blocks ahead, as when a sender keeps GRBL's planner full. Axes a step
/// leaves unset (NaN, before the program first sets them) keep their value from `start`.
pub fn estimate(steps: &[Step], start: [f64; 3], m: &Machine) -> f64 {
    let mut la = Lookahead::new(m.limits(), PLANNER_BLOCKS);
    let mut pos = start;
    for s in steps {
        match *s {
            Step::Line { to, feed } => {
                // An axis the program has not set yet (NaN in `to`) stays where it is, as
                // on the mill.
                let to = [0, 1, 2].map(|i| if to[i].is_nan() { pos[i] } else { to[i] });
                la.push(pos, to, feed);
                pos = to;
            }
            Step::Dwell(t) => la.wait(t),
            Step::Pause => la.drain(),
        }
    }
    la.finish()
}

/// Time of one block: accelerate from `v0`, cruise at most `vn`, decelerate to `v1`.
pub fn trapezoid(len: f64, v0: f64, v1: f64, vn: f64, a: f64) -> f64 {
    trapezoid_time(len, v0, v1, vn, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_move_profiles() {
        let m = Machine::default();
        // 100 mm at 300 mm/min = 5 mm/s, a = 10: ramps 0.5 s each over 1.25 mm.
        let t = estimate(
            &[Step::Line {
                to: [100.0, 0.0, 0.0],
                feed: Some(300.0),
            }],
            [0.0; 3],
            &m,
        );
        let want = 0.5 + 0.5 + (100.0 - 2.5) / 5.0;
        assert!((t - want).abs() < 1e-9, "{t} vs {want}");
        // Too short to cruise: a triangle, 2·sqrt(L/a).
        let t = estimate(
            &[Step::Line {
                to: [0.1, 0.0, 0.0],
                feed: Some(300.0),
            }],
            [0.0; 3],
            &m,
        );
        assert!((t - 2.0 * (0.1f64 / 10.0).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn collinear_blocks_flow_and_corners_slow_down() {
        let m = Machine::default();
        let line = |x: f64, y: f64| Step::Line {
            to: [x, y, 0.0],
            feed: Some(300.0),
        };
        let one = estimate(&[line(20.0, 0.0)], [0.0; 3], &m);
        let two = estimate(&[line(10.0, 0.0), line(20.0, 0.0)], [0.0; 3], &m);
        assert!((one - two).abs() < 1e-9);
        let corner = estimate(&[line(10.0, 0.0), line(10.0, 10.0)], [0.0; 3], &m);
        let stop = estimate(&[line(10.0, 0.0)], [0.0; 3], &m) * 2.0;
        assert!(corner < stop && corner > one, "{corner} {stop} {one}");
        // Dwells add.
        let d = estimate(&[line(20.0, 0.0), Step::Dwell(2.0)], [0.0; 3], &m);
        assert!((d - one - 2.0).abs() < 1e-9);
    }

    /// Run `text` on the in-memory simulated mill with its RX buffer kept full, and return
    /// the simulated seconds until it is Idle again, to within `SIM_DT`.
    fn sim_seconds(text: &str, fast: bool) -> (f64, Machine) {
        use isomill_sim::{MachineConfig, State};
        let mut cfg = MachineConfig::default();
        let mut m = Machine::default();
        if fast {
            for axis in 0..3u16 {
                cfg.settings.set(110 + axis, 5000.0).unwrap();
                cfg.settings.set(120 + axis, 500.0).unwrap();
            }
            // A slower Z, so axis limits differ along the path.
            cfg.settings.set(112, 2000.0).unwrap();
            cfg.settings.set(122, 200.0).unwrap();
            m.max_rate = [5000.0, 5000.0, 2000.0];
            m.accel = [500.0, 500.0, 200.0];
        }
        let mut mill = isomill_sim::Machine::new(cfg);
        mill.poll_output();
        let lines: Vec<String> = text.lines().map(|l| format!("{l}\n")).collect();
        let mut next = 0;
        let mut t = 0.0;
        let mut started = false;
        loop {
            while next < lines.len() && mill.rx_free() >= lines[next].len() {
                mill.handle_bytes(lines[next].as_bytes(), t);
                next += 1;
            }
            mill.poll_output();
            started |= mill.state() == State::Run;
            if next == lines.len() && started && mill.state() == State::Idle && !mill.busy() {
                return (t, m);
            }
            assert!(t < 600.0, "the mill never finished");
            t += SIM_DT;
            mill.advance(t);
        }
    }

    const SIM_DT: f64 = 2e-4;

    fn wavy_raster(seg: f64, rows: usize, per_row: usize) -> String {
        let mut s = String::from("G21G90G94\nG0X-1Y-1Z-1\nG1F3000\n");
        for row in 0..rows {
            let y = -1.0 - row as f64 * 0.5;
            for k in 0..per_row {
                let k = if row % 2 == 0 { k } else { per_row - 1 - k };
                let x = -1.0 - k as f64 * seg;
                let z = -1.0 - 0.2 * (x * 0.7).sin();
                s.push_str(&format!("X{x:.3}Y{y:.3}Z{z:.3}\n"));
            }
        }
        s
    }

    fn steps_of(text: &str) -> Vec<Step> {
        crate::toolpath::gcode::read_program(text)
            .unwrap()
            .into_iter()
            .map(|(_, s)| s)
            .collect()
    }

    /// The estimate and the simulator share one planner model: for programs that keep the
    /// planner full, the estimate is the simulator's run time to within the test's sampling
    /// step `SIM_DT` (0.2 ms), plus 1e-6 relative for the stepper's float arithmetic.
    #[test]
    fn estimate_matches_the_simulated_mill() {
        let mixed = "G21G90G94\nG0X-10Y-10Z-2\nG1X-30F1200\nG1X-30Y-25Z-4\nG1X-10Y-10\n\
                     G4P0.25\nG1X-12Y-10.5F600\nG1X-10Y-10\nG0Z-1\nG0X-40Y-2\nG1Z-6F300\n";
        // A raster with rapids before every axis is set and spaces in its lines.
        let mut spaced = String::from("G21 G90 G94\nG0 Z-1\nG0 X-40 Y-40\nG1 Z-2 F3000\n");
        for row in 0..3 {
            let y = -40.0 + row as f64 * 0.5;
            for k in 0..=120 {
                let k = if row % 2 == 0 { k } else { 120 - k };
                let x = -40.0 + k as f64 * 0.25;
                let z = -2.0 - 0.2 * (x * 0.7).sin();
                spaced.push_str(&format!("G1 X{x:.3} Y{y:.3} Z{z:.3}\n"));
            }
        }
        spaced.push_str("G0 Z-1\n");
        let cases = [
            ("unset axes first, defaults", spaced, false),
            (
                "raster 0.25 mm, GRBL defaults",
                wavy_raster(0.25, 4, 80),
                false,
            ),
            ("raster 0.1 mm, fast mill", wavy_raster(0.1, 6, 150), true),
            ("raster 1 mm, fast mill", wavy_raster(1.0, 5, 30), true),
            ("mixed with a dwell, defaults", mixed.to_string(), false),
            ("mixed with a dwell, fast mill", mixed.to_string(), true),
        ];
        for (name, text, fast) in cases {
            let (sim, m) = sim_seconds(&text, fast);
            let est = estimate(&steps_of(&text), [0.0; 3], &m);
            // The simulator is sampled every SIM_DT, so it reads at most that much late.
            let d = sim - est;
            let float = 1e-6 * sim;
            assert!(
                d >= -float && d <= SIM_DT + float,
                "{name}: estimate {est:.5} s, simulator {sim:.5} s"
            );
        }
    }
}
