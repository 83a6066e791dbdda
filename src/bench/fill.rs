//! `isomill bench fill`: the defect fill's time against its error on virtual defects of the
//! skull phantom's vault (exact depth-map, disc hidden, filled, compared with the truth),
//! for each method and TPS sample budget. Writes fill.csv and fill.png.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use crate::depthmap::DepthMap;
use crate::fill::vault::{VaultView, LEFT_PARIETAL};
use crate::fill::{self, defect, DefectSpec, FillSettings, Method};

use super::chart::{self, Marker, Point, ScatterChart, Series};
use super::csv::{num, Table};
use super::BenchError;

#[derive(Debug, Clone, PartialEq)]
pub struct FillPlan {
    pub pixel: f64,
    pub diameters: Vec<f64>,
    /// TPS sample budgets to chart.
    pub max_points: Vec<usize>,
    pub grid: bool,
    /// Timing runs per setting (the fastest is kept).
    pub repeats: usize,
}

impl FillPlan {
    /// The target case (40 mm at 0.25 mm pixels) and its neighbours.
    pub fn full() -> FillPlan {
        FillPlan {
            pixel: 0.25,
            diameters: vec![20.0, 40.0, 60.0],
            max_points: vec![250, 500, 1000, 2000],
            grid: true,
            repeats: 3,
        }
    }

    /// Seconds: one size at 0.5 mm.
    pub fn quick() -> FillPlan {
        FillPlan {
            pixel: 0.5,
            diameters: vec![40.0],
            max_points: vec![250, 1000],
            grid: true,
            repeats: 1,
        }
    }
}

/// One measured setting.
#[derive(Debug, Clone, PartialEq)]
pub struct FillRow {
    pub diameter: f64,
    pub method: Method,
    pub max_points: usize,
    pub samples: usize,
    pub unknowns: usize,
    pub seconds: f64,
    pub rms: f64,
    pub max: f64,
}

fn measure(
    truth: &DepthMap,
    diameter: f64,
    s: &FillSettings,
    repeats: usize,
) -> Result<FillRow, fill::FillError> {
    let c = (truth.width - 1) as f64 * 0.5 * truth.pixel_size;
    let spec = DefectSpec::Circle {
        centre: [c, c],
        radius: diameter / 2.0,
    };
    let d = defect::rasterise(&spec, truth.width, truth.height, truth.pixel_size)?;
    let mut hidden = truth.clone();
    for (z, &m) in hidden.z.iter_mut().zip(&d.data) {
        if m {
            *z = f32::INFINITY;
        }
    }
    let t = Instant::now();
    let (filled, rep) = fill::fill(&hidden, &d, s)?;
    let mut best = t.elapsed().as_secs_f64();
    for _ in 1..repeats {
        let t = Instant::now();
        fill::fill(&hidden, &d, s)?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    let (mut ss, mut max) = (0.0, 0.0f64);
    for (i, &m) in d.data.iter().enumerate() {
        if m {
            let e = filled.z[i] as f64 - truth.z[i] as f64;
            ss += e * e;
            max = max.max(e.abs());
        }
    }
    Ok(FillRow {
        diameter,
        method: s.method,
        max_points: s.max_points,
        samples: rep.fit_points,
        unknowns: rep.defect_pixels,
        seconds: best,
        rms: (ss / rep.defect_pixels as f64).sqrt(),
        max,
    })
}

/// Runs the plan, writes fill.csv and fill.png into `out`; returns the rows and a summary.
pub fn run(
    plan: &FillPlan,
    out: &Path,
    log: &mut dyn Write,
) -> Result<(Vec<FillRow>, String), BenchError> {
    std::fs::create_dir_all(out).map_err(|source| BenchError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let truth = VaultView {
        towards: LEFT_PARIETAL,
        size_mm: 110.0,
        pixel: plan.pixel,
    }
    .render();
    let mut settings: Vec<FillSettings> = plan
        .max_points
        .iter()
        .map(|&m| FillSettings {
            max_points: m,
            ..FillSettings::default()
        })
        .collect();
    if plan.grid {
        settings.push(FillSettings {
            method: Method::Grid,
            ..FillSettings::default()
        });
    }
    let mut rows = Vec::new();
    for &dia in &plan.diameters {
        for s in &settings {
            let row = measure(&truth, dia, s, plan.repeats)?;
            let _ = writeln!(
                log,
                "fill {dia} mm {} (≤{} samples): {:.3} s, RMS {:.4} mm, max {:.4} mm",
                row.method.name(),
                row.max_points,
                row.seconds,
                row.rms,
                row.max
            );
            rows.push(row);
        }
    }
    let mut t = Table::new(
        "fill",
        &[
            "diameter_mm",
            "method",
            "max_points",
            "samples",
            "unknowns",
            "seconds",
            "rms_mm",
            "max_mm",
        ],
    );
    for r in &rows {
        t.push(vec![
            num(r.diameter, 1),
            r.method.name().into(),
            r.max_points.to_string(),
            r.samples.to_string(),
            r.unknowns.to_string(),
            num(r.seconds, 4),
            num(r.rms, 5),
            num(r.max, 5),
        ])?;
    }
    t.write(&out.join("fill.csv"))?;
    let series = |dia: f64, k: usize| {
        let pts = |method: Method| -> Vec<Point> {
            rows.iter()
                .filter(|r| r.diameter == dia && r.method == method)
                .map(|r| Point {
                    x: r.seconds,
                    y: r.rms,
                    label: Some(match method {
                        Method::Tps => format!("tps {}", r.samples),
                        Method::Grid => "grid".into(),
                    }),
                })
                .collect()
        };
        let mut v = vec![Series {
            label: format!("{dia} mm tps"),
            color: k,
            marker: Marker::Dot,
            points: pts(Method::Tps),
        }];
        let g = pts(Method::Grid);
        if !g.is_empty() {
            v.push(Series {
                label: format!("{dia} mm grid"),
                color: k,
                marker: Marker::Cross,
                points: g,
            });
        }
        v
    };
    let chart = ScatterChart {
        title: format!("virtual defects on the vault, {} mm pixels", plan.pixel),
        x_label: "fill time (s)".into(),
        y_label: "RMS error (mm)".into(),
        series: plan
            .diameters
            .iter()
            .enumerate()
            .flat_map(|(k, &d)| series(d, k))
            .collect(),
    };
    chart::write_png(&out.join("fill.png"), &[chart], 1, (900, 600))?;
    let mut summary = String::new();
    for r in &rows {
        summary.push_str(&format!(
            "{:>4} mm {:<4} ≤{:>5} samples ({:>5} used, {:>6} unknowns): {:>7.3} s  RMS {:.4} mm  max {:.4} mm\n",
            r.diameter,
            r.method.name(),
            r.max_points,
            r.samples,
            r.unknowns,
            r.seconds,
            r.rms,
            r.max
        ));
    }
    Ok((rows, summary))
}
