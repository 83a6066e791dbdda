//! Rays per second against view angle: the same volume, pixel size and thread count, the
//! view turned from the axis view `−y` towards the oblique direction `(+x + z)/√2` with an
//! explicit up vector `+z`, so that every view but the first takes the renderer's oblique
//! path (the 3-D walk and the degree-9 polynomial) instead of the column walk.
//!
//! Written to `views.csv` and `views.png`; [`super::targets::check_views`] compares each
//! oblique view's rate with the axis view's, measured in the same run.

use std::io::Write;
use std::path::Path;

use glam::DVec3;

use crate::render::{Interpolant, RenderSettings, Search};
use crate::volume::phantom::{build, PhantomKind, PhantomSpec};

use super::chart::{self, Marker, Point, ScatterChart, Series};
use super::csv::{num, Table};
use super::plan::{BLUR_MM, FINE_TOL_MM, NOISE_HU};
use super::render::{median, render_one};
use super::BenchError;

/// A head-CT-like case: the skull phantom at a clinical spacing, blurred and noisy.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewsPlan {
    pub spacing: [f64; 3],
    pub iso: f32,
    pub pixel_mm: f64,
    pub threads: usize,
    pub repeats: usize,
    pub interpolant: Interpolant,
    /// Degrees from the axis view; the first must be 0 (the reference).
    pub angles_deg: Vec<f64>,
}

impl ViewsPlan {
    pub fn full() -> Self {
        ViewsPlan {
            spacing: [0.96, 0.96, 1.5],
            iso: 400.0,
            pixel_mm: 0.478,
            threads: 2,
            repeats: 3,
            interpolant: Interpolant::Bc { b: 1.0, c: 0.0 },
            angles_deg: vec![0.0, 2.0, 5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 90.0],
        }
    }

    pub fn quick() -> Self {
        ViewsPlan {
            spacing: [2.0, 2.0, 3.0],
            pixel_mm: 1.0,
            repeats: 1,
            angles_deg: vec![0.0, 30.0],
            ..ViewsPlan::full()
        }
    }
}

/// The view at `angle_deg` from `−y`, turned towards `(+x + z)/√2`.
pub fn view_at(angle_deg: f64) -> DVec3 {
    let a = angle_deg.to_radians();
    DVec3::NEG_Y * a.cos() + DVec3::new(1.0, 0.0, 1.0).normalize() * a.sin()
}

/// One view's throughput.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewRun {
    pub angle_deg: f64,
    pub view: DVec3,
    pub width: usize,
    pub height: usize,
    pub rays: u64,
    pub hits: u64,
    /// Median wall seconds of the whole render (as `RenderStats::seconds`).
    pub seconds: f64,
    pub rays_per_second: f64,
    /// Process CPU seconds per render (median), when the platform reports them.
    pub cpu_seconds: Option<f64>,
}

impl ViewRun {
    /// Rays per CPU-second: the rate on an otherwise idle machine, per core.
    pub fn rays_per_cpu_second(&self) -> Option<f64> {
        self.cpu_seconds
            .filter(|&c| c > 0.0)
            .map(|c| self.rays as f64 / c)
    }
}

/// Renders the plan's phantom from every angle of the plan.
pub fn sweep(plan: &ViewsPlan, log: &mut dyn Write) -> Result<Vec<ViewRun>, BenchError> {
    let phantom = build(&PhantomSpec {
        kind: PhantomKind::Skull,
        spacing: plan.spacing,
        noise_hu: NOISE_HU,
        blur_mm: BLUR_MM,
        seed: 22,
    });
    let mut out = Vec::new();
    for &angle in &plan.angles_deg {
        let view = view_at(angle);
        let s = RenderSettings {
            iso: plan.iso,
            view,
            up: Some(DVec3::Z),
            pixel_mm: Some(plan.pixel_mm),
            interpolant: plan.interpolant,
            search: Search::Exact,
            tolerance_mm: FINE_TOL_MM,
            threads: Some(plan.threads),
            ..RenderSettings::default()
        };
        let (mut secs, mut cpu) = (Vec::new(), Vec::new());
        let mut last = None;
        for _ in 0..plan.repeats.max(1) {
            let (map, stats, _, c) = render_one(&phantom, &s, || format!("view at {angle}°"))?;
            cpu.extend(c);
            secs.push(stats.seconds);
            last = Some((map.width, map.height, stats));
        }
        let (width, height, stats) = last.expect("at least one repeat");
        let seconds = median(secs);
        let cpu_seconds = (cpu.len() == plan.repeats.max(1)).then(|| median(cpu));
        let run = ViewRun {
            angle_deg: angle,
            view,
            width,
            height,
            rays: stats.rays,
            hits: stats.hits,
            seconds,
            rays_per_second: stats.rays as f64 / seconds,
            cpu_seconds,
        };
        let _ = writeln!(
            log,
            "view {angle:>4}° {:>4}x{:<4} {:.4} s wall, {:.2} M rays/s, {} M rays per CPU-s",
            width,
            height,
            seconds,
            run.rays_per_second / 1e6,
            run.rays_per_cpu_second()
                .map_or("-".into(), |r| format!("{:.2}", r / 1e6))
        );
        out.push(run);
    }
    Ok(out)
}

pub fn views_table(runs: &[ViewRun]) -> Result<Table, BenchError> {
    let mut t = Table::new(
        "views.csv",
        &[
            "angle_deg",
            "view",
            "width",
            "height",
            "rays",
            "hits",
            "seconds_median",
            "rays_per_second",
            "cpu_seconds_median",
            "rays_per_cpu_second",
        ],
    );
    for r in runs {
        t.push(vec![
            num(r.angle_deg, 3),
            format!("{:.4} {:.4} {:.4}", r.view.x, r.view.y, r.view.z),
            r.width.to_string(),
            r.height.to_string(),
            r.rays.to_string(),
            r.hits.to_string(),
            num(r.seconds, 5),
            num(r.rays_per_second, 4),
            num(r.cpu_seconds.unwrap_or(f64::NAN), 4),
            num(r.rays_per_cpu_second().unwrap_or(f64::NAN), 4),
        ])?;
    }
    Ok(t)
}

/// The chart's axes are logarithmic, so the axis view (0°) is drawn at 1°.
pub fn views_chart(runs: &[ViewRun]) -> ScatterChart {
    let x = |r: &ViewRun| r.angle_deg.max(1.0);
    let wall = runs
        .iter()
        .map(|r| Point {
            x: x(r),
            y: r.rays_per_second,
            label: None,
        })
        .collect();
    let cpu = runs
        .iter()
        .filter_map(|r| {
            r.rays_per_cpu_second().map(|y| Point {
                x: x(r),
                y,
                label: None,
            })
        })
        .collect();
    ScatterChart {
        title: "rays per second against view angle (skull, whole render)".into(),
        x_label: "degrees from the -y axis view (the axis view drawn at 1)".into(),
        y_label: "rays per second".into(),
        series: vec![
            Series {
                label: "wall".into(),
                color: 0,
                marker: Marker::Dot,
                points: wall,
            },
            Series {
                label: "per CPU-second".into(),
                color: 1,
                marker: Marker::Ring,
                points: cpu,
            },
        ],
    }
}

/// Runs the sweep and writes `views.csv` and `views.png` into `out`.
pub fn run(plan: &ViewsPlan, out: &Path, log: &mut dyn Write) -> Result<Vec<ViewRun>, BenchError> {
    let runs = sweep(plan, log)?;
    views_table(&runs)?.write(&out.join("views.csv"))?;
    chart::write_png(&out.join("views.png"), &[views_chart(&runs)], 1, (900, 640))?;
    Ok(runs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_turn_from_the_axis_view() {
        assert!((view_at(0.0) - DVec3::NEG_Y).length() < 1e-12);
        let v = view_at(90.0);
        assert!((v - DVec3::new(1.0, 0.0, 1.0).normalize()).length() < 1e-12);
        for a in [5.0, 30.0, 60.0] {
            let v = view_at(a);
            assert!((v.length() - 1.0).abs() < 1e-12);
            assert!((v.angle_between(DVec3::NEG_Y).to_degrees() - a).abs() < 1e-9);
        }
        assert_eq!(ViewsPlan::full().angles_deg[0], 0.0);
        assert_eq!(ViewsPlan::quick().angles_deg[0], 0.0);
    }

    #[test]
    fn table_and_chart_hold_every_view() {
        let run = |a: f64, rps: f64| ViewRun {
            angle_deg: a,
            view: view_at(a),
            width: 10,
            height: 10,
            rays: 100,
            hits: 40,
            seconds: 100.0 / rps,
            rays_per_second: rps,
            cpu_seconds: Some(200.0 / rps),
        };
        let runs = [run(0.0, 2e6), run(30.0, 1e6)];
        let t = views_table(&runs).unwrap();
        assert_eq!(t.rows().len(), 2);
        let c = views_chart(&runs);
        assert_eq!(c.series[0].points[0].x, 1.0);
        assert_eq!(c.series[1].points[1].y, 5e5);
    }
}
