//! `isomill bench toolpath`: the CL surface's speed against its target, and the scallop
//! target against run time (estimated by the planner, simulated by the software mill), line
//! count and the deviation the simulated cut measures.
//!
//! The sweep plans a region of interest on the skull's vault (the demo's), streams each
//! program through the protocol's streamer into the in-memory mill, and checks the cut with
//! [`crate::cutcheck`]. Two whole plans are timed phase by phase: the demo's whole
//! depth-map at the command's default settings, and a large deep, steep synthetic surface.
//! Measured, never asserted.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use thiserror::Error;

use super::chart::{Marker, Point, ScatterChart, Series};
use super::cl_surface::{bench_cl_surface, BenchReport};
use super::csv::{num, Table};
use crate::cutcheck::stream::{stream_in_memory, StreamError};
use crate::cutcheck::CutTarget;
use crate::depthmap::DepthMap;
use crate::render::{render, Interpolant, RenderSettings, Search};
use crate::toolpath::{
    met_tolerance, plan, plan_timed, tolerance_for_scallop, Kernel, Stock, Tool, ToolShape,
    ToolpathSettings,
};
use crate::volume::phantom::{build, PhantomKind, PhantomSpec};

/// The target for a 1024² CL surface with a 6 mm ball at 0.1 mm on 2 cores, s.
pub const CL_TARGET_SECONDS: f64 = 0.2;

/// Targets for the whole plans on 2 cores, s: the demo's whole depth-map at the default
/// settings, and the steep surface at [`STEEP_SIZE`].
pub const DEMO_PLAN_TARGET_SECONDS: f64 = 10.0;
pub const STEEP_PLAN_TARGET_SECONDS: f64 = 30.0;
pub const STEEP_SIZE: usize = 1000;

/// A whole plan to time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlanCase {
    /// The demo's phantom and render, the whole depth-map, the command's defaults for
    /// `--tool ball:3` (with the flute the refusal names).
    DemoDepthMap,
    /// A `size`² depth-map at 0.1 mm of a dome 40 mm high whose walls turn vertical, 6 mm
    /// ball, scallop 0.02 mm.
    Steep { size: usize },
}

#[derive(Debug, Error)]
pub enum ToolpathBenchError {
    #[error("bench toolpath: render: {0}")]
    Render(#[from] crate::render::RenderError),
    #[error("bench toolpath: the window {0} is not all skull")]
    Window(String),
    #[error("bench toolpath: planning at scallop {scallop} mm: {source}")]
    Plan {
        scallop: f64,
        source: crate::toolpath::ToolpathError,
    },
    #[error("bench toolpath: simulated cut at scallop {scallop} mm: {source}")]
    Stream { scallop: f64, source: StreamError },
    #[error(transparent)]
    Csv(#[from] super::csv::CsvError),
    #[error(transparent)]
    Chart(#[from] super::chart::ChartError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolpathPlan {
    pub cl_size: usize,
    pub scallops: Vec<f64>,
    pub window_x: (f64, f64),
    pub window_y: (f64, f64),
    pub pixel_mm: f64,
    pub voxel_mm: f64,
    pub refine: usize,
    pub plans: Vec<PlanCase>,
}

impl ToolpathPlan {
    pub fn full() -> ToolpathPlan {
        ToolpathPlan {
            cl_size: 1024,
            scallops: vec![0.005, 0.01, 0.02, 0.05, 0.1],
            window_x: (22.0, 37.0),
            window_y: (14.0, 29.0),
            pixel_mm: 0.2,
            voxel_mm: 1.0,
            refine: 1,
            plans: vec![PlanCase::DemoDepthMap, PlanCase::Steep { size: STEEP_SIZE }],
        }
    }

    /// Seconds in a debug build; not the target's case.
    pub fn quick() -> ToolpathPlan {
        ToolpathPlan {
            cl_size: 256,
            scallops: vec![0.02, 0.1],
            window_x: (24.0, 30.0),
            window_y: (16.0, 22.0),
            pixel_mm: 0.25,
            voxel_mm: 2.0,
            refine: 1,
            plans: Vec::new(),
        }
    }
}

/// The skull phantom seen down −z at `pixel` mm through a centred render just wide enough for
/// the world window, cropped to it.
pub fn skull_window(
    spec: &PhantomSpec,
    rs: &RenderSettings,
    x: (f64, f64),
    y: (f64, f64),
) -> Result<(DepthMap, f64), ToolpathBenchError> {
    let p = build(spec);
    let pixel = rs.pixel_mm.unwrap_or(0.2);
    let half = |a: (f64, f64)| a.0.abs().max(a.1.abs());
    let side = |a: (f64, f64)| (2.0 * half(a) / pixel).ceil() as usize + 3;
    let rs = RenderSettings {
        iso: p.iso,
        pixel_mm: Some(pixel),
        size: Some([side(x), side(y)]),
        ..rs.clone()
    };
    let (full, stats) = render(&p.volume, &rs, None)?;
    let what = format!("x {x:?} y {y:?}");
    let dm = full
        .crop(x, y)
        .ok_or_else(|| ToolpathBenchError::Window(what.clone()))?;
    if dm.hits() != dm.width * dm.height {
        return Err(ToolpathBenchError::Window(what));
    }
    Ok((dm, stats.seconds))
}

/// Settings for a region: stock from its XY extent, 3 mm below the lowest point; a 3 mm ball.
pub fn region_settings(
    dm: &DepthMap,
    refine: usize,
) -> Result<ToolpathSettings, crate::toolpath::ToolpathError> {
    let stock = crate::toolpath::default_stock(dm)?;
    let mut tool = Tool::new(ToolShape::Ball { d: 3.0 });
    tool.flute_length = 25.0;
    let mut s = ToolpathSettings::new(stock, tool);
    s.refine = refine;
    Ok(s)
}

/// The f32 kernel's stated margin and the excess over the exact f64 result it measured.
fn margin_note(r: &BenchReport) -> String {
    match (r.margin_mm, r.over_f64_min, r.over_f64_max) {
        (Some(m), Some(lo), Some(hi)) => format!(
            "; f32 kernel: {lo:.1e}..{hi:.1e} mm over the f64 result (bound 0..{:.1e})",
            2.0 * m
        ),
        _ => "; exact f64 kernel".into(),
    }
}

/// One sweep point: scallop target, estimated s, simulated s, lines, excess p95 where the
/// tool reaches, excess p95 everywhere.
type Row = (f64, f64, f64, f64, f64, f64);

/// Runs the plan, writing toolpath.csv and toolpath.png into `out`; returns the summary text.
pub fn run(
    p: &ToolpathPlan,
    out: &Path,
    log: &mut dyn Write,
) -> Result<String, ToolpathBenchError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ToolpathBenchError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    let mut summary = String::new();
    let ball6 = ToolShape::Ball { d: 6.0 };
    let cl = bench_cl_surface(p.cl_size, 0.1, &ball6, Kernel::Auto);
    summary += &format!(
        "CL surface {n}×{n}, ball 6 mm, 0.1 mm pixels, {} threads: {:.3} s (cpu {}), target {} s: {}{}\n",
        cl.threads,
        cl.seconds,
        cl.cpu_seconds.map_or("n/a".into(), |c| format!("{c:.3} s")),
        CL_TARGET_SECONDS,
        if p.cl_size < 1024 {
            "not the target's size"
        } else if cl.seconds <= CL_TARGET_SECONDS {
            "met"
        } else {
            "NOT met"
        },
        margin_note(&cl),
        n = cl.size,
    );
    // The finishing tool of the sweep at its pixel size, for comparison.
    let ball3 = ToolShape::Ball { d: 3.0 };
    let cl3 = bench_cl_surface(p.cl_size, 0.2, &ball3, Kernel::Auto);
    summary += &format!(
        "CL surface {n}×{n}, ball 3 mm, 0.2 mm pixels, {} threads: {:.3} s (cpu {}){}\n",
        cl3.threads,
        cl3.seconds,
        cl3.cpu_seconds
            .map_or("n/a".into(), |c| format!("{c:.3} s")),
        margin_note(&cl3),
        n = cl3.size,
    );
    let _ = writeln!(log, "{}", summary.trim_end());
    let spec = PhantomSpec {
        kind: PhantomKind::Skull,
        spacing: [p.voxel_mm; 3],
        noise_hu: 10.0,
        blur_mm: 0.5,
        seed: 7,
    };
    let rs = RenderSettings {
        interpolant: Interpolant::BSpline,
        search: Search::Exact,
        tolerance_mm: 0.001,
        pixel_mm: Some(p.pixel_mm),
        ..RenderSettings::default()
    };
    let (dm, _) = skull_window(&spec, &rs, p.window_x, p.window_y)?;
    let mut table = Table::new(
        "toolpath",
        &[
            "scallop_mm",
            "tolerance_mm",
            "refine",
            "lines",
            "bytes",
            "estimated_s",
            "simulated_s",
            "plan_s",
            "sim_wall_s",
            "max_gouge_mm",
            "excess_p95_reach_mm",
            "excess_p95_all_mm",
            "reach_fraction",
        ],
    );
    let mut rows: Vec<Row> = Vec::new();
    for &sc in &p.scallops {
        let mut s = region_settings(&dm, p.refine).map_err(|source| ToolpathBenchError::Plan {
            scallop: sc,
            source,
        })?;
        s.tolerance = tolerance_for_scallop(sc, s.simplify_share);
        let t0 = Instant::now();
        let prog = plan(&dm, &s).map_err(|source| ToolpathBenchError::Plan {
            scallop: sc,
            source,
        })?;
        let plan_s = t0.elapsed().as_secs_f64();
        let mut m = isomill_sim::Machine::new(isomill_sim::MachineConfig {
            stock: Some(s.stock),
            cell: 0.05,
            tool: isomill_sim::tool::Tool::Ball { d: 3.0 },
            ..isomill_sim::MachineConfig::default()
        });
        let run = stream_in_memory(&mut m, &prog.files[0].text).map_err(|source| {
            ToolpathBenchError::Stream {
                scallop: sc,
                source,
            }
        })?;
        let target = CutTarget::new(&dm, &s).map_err(|source| ToolpathBenchError::Plan {
            scallop: sc,
            source,
        })?;
        let (check, _) = match m.stock() {
            Some(cut) => target.check(cut, s.tolerance),
            None => continue,
        };
        let sum = &prog.summary;
        let sim_s = run.sim_seconds.unwrap_or(f64::NAN);
        let row = vec![
            num(sum.budget.scallop_target, 4),
            num(s.tolerance, 4),
            s.refine.to_string(),
            sum.lines.to_string(),
            sum.bytes.to_string(),
            num(sum.estimated_seconds, 4),
            num(sim_s, 4),
            num(plan_s, 3),
            num(run.wall_seconds, 3),
            num(check.all.max_gouge, 3),
            num(check.reachable.excess_p95, 3),
            num(check.all.excess_p95, 3),
            num(check.reachable_fraction, 3),
        ];
        let _ = writeln!(log, "{}", row.join(","));
        table.push(row)?;
        rows.push((
            sum.budget.scallop_target,
            sum.estimated_seconds,
            sim_s,
            sum.lines as f64,
            check.reachable.excess_p95,
            check.all.excess_p95,
        ));
    }
    table.write(&out.join("toolpath.csv"))?;
    let pts = |f: &dyn Fn(&Row) -> f64| -> Vec<Point> {
        rows.iter()
            .map(|r| Point {
                x: r.0,
                y: f(r),
                label: None,
            })
            .collect()
    };
    let series = |label: &str, color, marker, points| Series {
        label: label.into(),
        color,
        marker,
        points,
    };
    let charts = [
        ScatterChart {
            title: "run time".into(),
            x_label: "scallop target, mm".into(),
            y_label: "run time, s".into(),
            series: vec![
                series("estimated", 0, Marker::Dot, pts(&|r| r.1)),
                series("simulated", 1, Marker::Cross, pts(&|r| r.2)),
            ],
        },
        ScatterChart {
            title: "program size".into(),
            x_label: "scallop target, mm".into(),
            y_label: "G-code lines".into(),
            series: vec![series("lines", 2, Marker::Dot, pts(&|r| r.3))],
        },
        ScatterChart {
            title: "measured deviation (simulated cut)".into(),
            x_label: "scallop target, mm".into(),
            y_label: "excess p95, mm".into(),
            series: vec![
                series("where the tool reaches", 3, Marker::Dot, pts(&|r| r.4)),
                series("everywhere", 4, Marker::Ring, pts(&|r| r.5)),
                series("scallop target", 5, Marker::Triangle, pts(&|r| r.0)),
            ],
        },
    ];
    super::chart::write_png(&out.join("toolpath.png"), &charts, 3, (520, 400))?;
    summary += &format!(
        "sweep: skull window x {:?} y {:?} mm at {} mm pixels, ball 3 mm, refine {}, sim cell \
         0.05 mm: {} scallop targets → toolpath.csv, toolpath.png\n",
        p.window_x,
        p.window_y,
        p.pixel_mm,
        p.refine,
        rows.len()
    );
    if !p.plans.is_empty() {
        let plans = plan_cases(&p.plans, out, log)?;
        summary += &plans;
    }
    Ok(summary)
}

/// The demo's whole depth-map and settings as `isomill toolpath DEPTH --tool ball:3` picks
/// them: default stock, a tolerance met at the pixel, and the flute its refusal names.
fn demo_case() -> Result<(DepthMap, ToolpathSettings), ToolpathBenchError> {
    let spec = crate::cli::demo::demo_spec();
    let p = build(&spec);
    let (dm, _) = render(&p.volume, &crate::cli::demo::demo_settings(p.iso), None)?;
    let setting = |source| ToolpathBenchError::Plan {
        scallop: f64::NAN,
        source,
    };
    let stock = crate::toolpath::default_stock(&dm).map_err(setting)?;
    let mut s = ToolpathSettings::new(stock, Tool::new(ToolShape::Ball { d: 3.0 }));
    s.scallop_required = true;
    s.tolerance = s.tolerance.max(met_tolerance(&dm, &s).map_err(setting)?);
    // The refusal comes before any sampling: it costs the checks and the cover grid.
    s.tool.flute_length = match plan(&dm, &s) {
        Err(crate::toolpath::ToolpathError::FluteTooShort { needed, .. }) => needed,
        _ => s.tool.flute_length,
    };
    Ok((dm, s))
}

/// A dome 40 mm high over a disc of 0.45 of the side, its walls vertical at the rim, on a
/// flat floor (every pixel a hit); a 6 mm ball at scallop 0.02 mm.
pub fn steep_case(size: usize) -> (DepthMap, ToolpathSettings) {
    let n = size.max(8);
    let ps = 0.1;
    let h = 40.0f64;
    let mut dm = DepthMap::looking_down(n, n, ps, |c, r| {
        let (c, r) = (c as f64 / n as f64, r as f64 / n as f64);
        let d = ((c - 0.5).powi(2) + (r - 0.5).powi(2)).sqrt() / 0.45;
        let height = if d < 1.0 {
            h * (1.0 - d * d).sqrt()
        } else {
            0.0
        };
        (h - height) as f32
    });
    dm.iso = 0.0;
    dm.tolerance = 0.0;
    let e = (n - 1) as f64 * ps;
    let stock = Stock {
        min: [0.0, 0.0, -h - 3.0],
        max: [e, e, 0.0],
    };
    let mut tool = Tool::new(ToolShape::Ball { d: 6.0 });
    tool.flute_length = h + 5.0;
    let mut s = ToolpathSettings::new(stock, tool);
    s.scallop_required = true;
    s.tolerance = tolerance_for_scallop(0.02, s.simplify_share);
    (dm, s)
}

/// Plans each case, timing its phases; writes toolpath_plans.csv; returns the summary lines.
fn plan_cases(
    cases: &[PlanCase],
    out: &Path,
    log: &mut dyn Write,
) -> Result<String, ToolpathBenchError> {
    let mut table = Table::new(
        "toolpath_plans",
        &[
            "case",
            "width",
            "height",
            "tolerance_mm",
            "samples",
            "lines",
            "threads",
            "total_s",
            "cpu_s",
            "target_s",
            "roughing_s",
            "cl_grid_s",
            "sampling_s",
            "point_cpu_s",
            "move_cpu_s",
            "simplify_link_s",
            "write_check_s",
        ],
    );
    let mut summary = String::new();
    for &case in cases {
        let (name, target, (dm, s)) = match case {
            PlanCase::DemoDepthMap => ("demo depth-map", DEMO_PLAN_TARGET_SECONDS, demo_case()?),
            PlanCase::Steep { size } => ("steep dome", STEEP_PLAN_TARGET_SECONDS, steep_case(size)),
        };
        let c0 = super::cpu::process_cpu_seconds();
        let (prog, t) = plan_timed(&dm, &s).map_err(|source| ToolpathBenchError::Plan {
            scallop: s.tolerance,
            source,
        })?;
        let cpu = c0
            .zip(super::cpu::process_cpu_seconds())
            .map(|(a, b)| b - a);
        let sum = &prog.summary;
        let row = vec![
            name.to_string(),
            dm.width.to_string(),
            dm.height.to_string(),
            num(s.tolerance, 4),
            sum.budget.cl_samples.to_string(),
            sum.lines.to_string(),
            rayon::current_num_threads().to_string(),
            num(t.total, 3),
            cpu.map_or("".into(), |c| num(c, 3)),
            num(t.target, 3),
            num(t.roughing, 3),
            num(t.cl_grid, 3),
            num(t.sampling, 3),
            num(t.point_cpu, 3),
            num(t.move_cpu, 3),
            num(t.simplify_link, 3),
            num(t.write_check, 3),
        ];
        let _ = writeln!(log, "{}", row.join(","));
        table.push(row)?;
        summary += &format!(
            "plan {name} {}×{} (tolerance {:.4} mm, {} samples): {:.2} s wall, cpu {} on {} \
             threads, target {target} s on 2 cores: {}; cover grid {:.2} s, sampling {:.2} s \
             (point bounds {:.2} s cpu, move proofs {:.2} s cpu), simplify and link {:.2} s, \
             write and check {:.2} s\n",
            dm.width,
            dm.height,
            s.tolerance,
            sum.budget.cl_samples,
            t.total,
            cpu.map_or("n/a".into(), |c| format!("{c:.2} s")),
            rayon::current_num_threads(),
            if t.total <= target { "met" } else { "NOT met" },
            t.cl_grid,
            t.sampling,
            t.point_cpu,
            t.move_cpu,
            t.simplify_link,
            t.write_check,
        );
    }
    table.write(&out.join("toolpath_plans.csv"))?;
    Ok(summary)
}
