//! The whole loop: phantom → render → toolpath → simulated cut (through the protocol's
//! streamer) → verification against the depth-map's target, plus bad inputs to
//! `isomill toolpath`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use isomill::cli::toolpath::{plan_file, ToolpathArgs};
use isomill::cutcheck::stream::{stream_in_memory, stream_port};
use isomill::cutcheck::CutTarget;
use isomill::depthmap::DepthMap;
use isomill::render::{render, Interpolant, RenderSettings, Search};
use isomill::toolpath::{
    default_stock, plan, Anchor, Direction, Miss, Stock, Tool, ToolChange, ToolShape,
    ToolpathError, ToolpathSettings,
};
use isomill::volume::phantom::{build, PhantomKind, PhantomSpec};
use isomill_sim::{Machine, MachineConfig, Sim, SimConfig};

/// The simulator's height-field cell, mm: also the bound on the largest gouge.
const CELL: f64 = 0.05;

/// The skull phantom seen down −z at `pixel` mm, cropped to the world XY window
/// `x0..x1`, `y0..y1` (mm).
fn skull_window(pixel: f64, x: (f64, f64), y: (f64, f64)) -> DepthMap {
    let p = build(&PhantomSpec {
        kind: PhantomKind::Skull,
        spacing: [1.0; 3],
        noise_hu: 10.0,
        blur_mm: 0.5,
        seed: 7,
    });
    // A centred render just wide enough for the window, then the crop.
    let half = |a: (f64, f64)| a.0.abs().max(a.1.abs());
    let side = |a: (f64, f64)| (2.0 * half(a) / pixel).ceil() as usize + 3;
    let settings = RenderSettings {
        iso: p.iso,
        interpolant: Interpolant::BSpline,
        search: Search::Exact,
        tolerance_mm: 0.001,
        pixel_mm: Some(pixel),
        size: Some([side(x), side(y)]),
        ..RenderSettings::default()
    };
    let (full, _) = render(&p.volume, &settings, None).unwrap();
    let dm = full.crop(x, y).expect("the window lies in the render");
    assert_eq!(dm.hits(), dm.width * dm.height, "the window is all skull");
    dm
}

/// The region of interest on the top of the vault: beside the sagittal crest (|x| < 20),
/// behind the coronal groove (y ≈ 8 at the top), clear of the defect (x 30, y −25, r 12);
/// slopes 20° to 36°.
fn skull_top() -> DepthMap {
    skull_window(0.2, (22.0, 37.0), (14.0, 29.0))
}

fn stock_under(dm: &DepthMap) -> Stock {
    default_stock(dm).unwrap()
}

fn sim_config(st: &Stock, tool: &str) -> MachineConfig {
    MachineConfig {
        stock: Some(*st),
        cell: CELL,
        tool: tool.parse().unwrap(),
        ..MachineConfig::default()
    }
}

/// The acceptance check: 3 mm ball, 0.02 mm scallop target, on the skull's top.
#[test]
fn skull_top_cut_matches_its_depth_map() {
    let dm = skull_top();
    let st = stock_under(&dm);
    let scallop = 0.02;
    let mut tool = Tool::new(ToolShape::Ball { d: 3.0 });
    tool.flute_length = 25.0;
    let mut s = ToolpathSettings::new(st, tool);
    // A tolerance of 0.04 with a quarter for simplification and the 0.01 quantum leaves
    // exactly the 0.02 scallop target (what `--scallop 0.02` chooses).
    s.tolerance = 0.04;
    s.simplify_share = 0.25;
    // The default settings: exact finishing samples at refine 1 (the cover grid left 0.3 mm
    // p95 of extra material here at refine 1 and needed refine 6 to pass).
    assert_eq!(s.refine, 1);
    let prog = plan(&dm, &s).unwrap();
    assert!((prog.summary.budget.scallop_target - scallop).abs() < 1e-12);
    assert!(prog.summary.scallop_within_budget);
    let text = &prog.files[0].text;

    let mut m = Machine::new(sim_config(&st, "ball:3"));
    let run = stream_in_memory(&mut m, text).unwrap();
    assert_eq!(run.lines_acked as u64, m.lines_received());
    assert!(run.lines_acked > 1000, "{} lines", run.lines_acked);
    let stats = m.cut_stats().unwrap();
    assert_eq!(
        stats.crashes, 0,
        "a rapid cut material: {:?}",
        stats.first_crash
    );
    let sim_t = run.sim_seconds.unwrap();
    // The planner's estimate models the same GRBL planner: it must be in the sim's range.
    let est = prog.summary.estimated_seconds;
    assert!(
        (sim_t - est).abs() < 0.25 * sim_t,
        "simulated {sim_t:.1} s, estimated {est:.1} s"
    );

    let b = prog.summary.budget;
    eprintln!(
        "skull top CL: {} samples, cl_eps {} mm, largest lift {:.5} mm (forced {:.5})",
        b.cl_samples, b.cl_eps, b.cl_max_lift, b.cl_max_forced_lift
    );
    let target = CutTarget::new(&dm, &s).unwrap();
    let cut = m.stock().unwrap();
    let (check, _) = target.check(cut, s.tolerance);
    eprintln!(
        "skull top: {} lines, sim {sim_t:.0} s (est {est:.0} s), max gouge {:.5} mm, \
         excess p95 {:.4} mm reachable ({:.0} % of cells), {:.4} mm everywhere",
        run.lines_acked,
        check.all.max_gouge,
        check.reachable.excess_p95,
        100.0 * check.reachable_fraction,
        check.all.excess_p95,
    );
    assert!(
        check.all.cells_compared > 50_000,
        "{}",
        check.all.cells_compared
    );
    assert!(
        check.all.max_gouge <= CELL,
        "gouge {} at {:?}",
        check.all.max_gouge,
        check.all.max_gouge_at
    );
    assert!(
        check.reachable_fraction > 0.5,
        "{}",
        check.reachable_fraction
    );
    assert!(
        check.reachable.excess_p95 <= scallop + s.tolerance,
        "excess p95 {} > scallop {scallop} + tolerance {}",
        check.reachable.excess_p95,
        s.tolerance
    );
}

/// A dome as a depth-map (depth grows away from the centre).
fn dome(w: usize, ps: f64, radius: f64) -> DepthMap {
    let c = (w - 1) as f64 * ps / 2.0;
    DepthMap::looking_down(w, w, ps, |i, j| {
        let (x, y) = (i as f64 * ps - c, j as f64 * ps - c);
        let r2 = x * x + y * y;
        (radius - (radius * radius - r2.min(radius * radius)).sqrt()) as f32
    })
}

/// The full wire path: G-code over the sim's pseudo-terminal.
#[test]
fn dome_cut_over_the_pty_matches() {
    let _g = super::common::pty_lock();
    let dm = dome(41, 0.25, 30.0);
    let st = stock_under(&dm);
    let mut s = ToolpathSettings::new(st, Tool::new(ToolShape::Ball { d: 3.0 }));
    s.tolerance = 0.04;
    // The default refine 1 with exact finishing samples (the cover grid needed refine 6).
    let prog = plan(&dm, &s).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = SimConfig::new(dir.path().join("mill"));
    cfg.time_scale = 0.0;
    cfg.machine = sim_config(&st, "ball:3");
    let (sim, _pts) = Sim::spawn(cfg).unwrap();
    let run = stream_port(sim.link(), &prog.files[0].text, Duration::from_secs(120)).unwrap();
    assert_eq!(run.lines_acked as u64, sim.lines_received());
    assert_eq!(sim.rx_dropped(), 0);
    let cut = sim.stock().unwrap();
    assert_eq!(sim.stats().unwrap().crashes, 0);
    sim.stop().unwrap();
    let target = CutTarget::new(&dm, &s).unwrap();
    let (check, _) = target.check(&cut, s.tolerance);
    assert!(check.all.max_gouge <= CELL, "{:?}", check.all);
    assert!(
        check.reachable.excess_p95 <= prog.summary.budget.scallop_target + s.tolerance,
        "{:?}",
        check.reachable
    );
}

fn args(depth: &Path, out: &Path, tool: &str) -> ToolpathArgs {
    ToolpathArgs {
        depth: depth.to_path_buf(),
        tool: tool.parse().unwrap(),
        rough: None,
        scallop: None,
        stepover: None,
        direction: Direction::X,
        tolerance: None,
        stock: None,
        anchor: Anchor::Centre,
        top: None,
        miss: Miss::Floor(None),
        mask: None,
        region: None,
        negative: false,
        flute: None,
        feed: None,
        plunge: None,
        rpm: None,
        tool_change: ToolChange::Pause,
        travel: None,
        out: out.to_path_buf(),
        json: false,
    }
}

fn err_text(e: anyhow::Error) -> String {
    format!("{e:#}")
}

#[test]
fn bad_inputs_to_toolpath_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| -> PathBuf { dir.path().join(n) };
    let out = d("job.nc");

    // A good map works through the command and writes the job.
    let good = dome(21, 0.5, 30.0);
    good.write_exr(&d("good.exr")).unwrap();
    let (prog, written) = plan_file(&args(&d("good.exr"), &out, "ball:3")).unwrap();
    assert_eq!(written, std::slice::from_ref(&out));
    assert_eq!(std::fs::read_to_string(&out).unwrap(), prog.files[0].text);

    // Empty, all-miss and NaN depth-maps (through the library: the EXR writer refuses NaN).
    let st = Stock::new([0.0, 0.0, -5.0], [10.0, 10.0, 0.0]).unwrap();
    let s = ToolpathSettings::new(st, Tool::new(ToolShape::Ball { d: 3.0 }));
    let mut empty = good.clone();
    (empty.width, empty.height, empty.z, empty.normal) = (0, 0, vec![], vec![]);
    assert_eq!(plan(&empty, &s).unwrap_err(), ToolpathError::Empty);
    let mut miss = good.clone();
    miss.z.iter_mut().for_each(|z| *z = f32::INFINITY);
    assert_eq!(plan(&miss, &s).unwrap_err(), ToolpathError::AllMiss);
    miss.write_exr(&d("miss.exr")).unwrap();
    let e = err_text(plan_file(&args(&d("miss.exr"), &out, "ball:3")).unwrap_err());
    assert!(e.contains("no hit"), "{e}");
    let mut nan = good.clone();
    nan.z[2 * 21 + 5] = f32::NAN;
    let e = plan(&nan, &s).unwrap_err();
    assert_eq!(e, ToolpathError::NanDepth { column: 5, row: 2 });
    assert!(e.to_string().contains("column 5, row 2"), "{e}");

    // A mask of the wrong size names the file and both sizes.
    let mask = d("mask.png");
    isomill::image::write_png_gray8(&mask, 20, 21, &vec![255; 20 * 21]).unwrap();
    let mut a = args(&d("good.exr"), &out, "ball:3");
    a.mask = Some(mask);
    let e = err_text(plan_file(&a).unwrap_err());
    assert!(
        e.contains("mask.png") && e.contains("20×21") && e.contains("21×21"),
        "{e}"
    );

    // A tool wider than the stock.
    let mut a = args(&d("good.exr"), &out, "ball:12");
    a.stock = Some("0,0,-5:10,10,0".parse().unwrap());
    let e = err_text(plan_file(&a).unwrap_err());
    assert!(e.contains("wider than the stock"), "{e}");

    // An EXR without isomill's attributes.
    let plain = d("plain.exr");
    exr::prelude::write_rgb_file(&plain, 4, 4, |_, _| (0.5f32, 0.5f32, 0.5f32)).unwrap();
    let e = err_text(plan_file(&args(&plain, &out, "ball:3")).unwrap_err());
    assert!(e.contains("plain.exr"), "{e}");

    // Nothing was written by the failures: the job is still the good one.
    assert_eq!(std::fs::read_to_string(&out).unwrap(), prog.files[0].text);
}
