//! The demo's milling stages: toolpath, simulated cut (a job of the daemon, which streams it
//! to the sim's pseudo-terminal at a fast clock), verification against the depth-map.
//!
//! The job is a region of interest on the top of the vault, beside the sagittal crest, behind
//! the coronal groove and clear of the defect (world x 20…40, y 12…32 mm; slopes 20°–40°),
//! rendered at 0.2 mm pixels: the whole skull is 135 mm tall and would take hours on the
//! simulated mill. A 3 mm ball with a 0.02 mm scallop target (tolerance 0.04 mm); the
//! finishing samples come from the exact CL bounds at the default node grid (`refine` 1), so
//! the CL surface's extra material on these slopes stays far below the scallop (see
//! `tests/it/e2e.rs`).
//!
//! The program is planned in GRBL's machine space, where the daemon checks it: a mill homed
//! at the positive end of every axis, work origin at machine zero, so the stock sits at
//! negative X, Y and Z with its top `MACHINE.safe_z_mm` below Z 0 (the daemon's convention for
//! its own render jobs, `daemon::planning::stock_box`).

use std::time::Instant;

use anyhow::{bail, Context as _};

use std::path::Path;

use super::demo::demo_settings;
use super::toolpath::hms;
use crate::cutcheck::CutTarget;
use crate::daemon::config::MachineSettings;
use crate::daemon::job::PlacementSpec;
use crate::daemon::planning::stock_box;
use crate::depthmap::DepthMap;
use crate::render::render;
use crate::toolpath::{plan, Program, Stock, Tool, ToolShape, ToolpathSettings};

/// World XY window of the job, mm.
pub const ROI_X: (f64, f64) = (20.0, 40.0);
pub const ROI_Y: (f64, f64) = (12.0, 32.0);
pub const ROI_PIXEL_MM: f64 = 0.2;
/// The simulated mill's height-field cell, mm.
pub const CELL_MM: f64 = 0.05;

/// The simulated mill's travel (`$130…$132`, the sim's defaults) and the rapid clearance
/// above the stock.
pub const MACHINE: MachineSettings = MachineSettings {
    travel_mm: [200.0, 200.0, 200.0],
    safe_z_mm: 5.0,
    // The simulated mill runs without homing, and GRBL allows soft limits only with it.
    require_soft_limits: false,
};

/// What the toolpath stage hands on.
pub struct Job {
    pub depth: DepthMap,
    pub settings: ToolpathSettings,
    pub program: Program,
    pub render_seconds: f64,
}

/// What the cut stage hands on: the simulated cut and its starvation-free run time, s.
pub struct Cut {
    pub field: isomill_sim::stock::HeightField,
    pub run_seconds: f64,
}

/// The job's settings: stock under the region (its XY extent, 3 mm below the lowest point).
pub fn job_settings(dm: &DepthMap) -> anyhow::Result<ToolpathSettings> {
    let stock = crate::toolpath::default_stock(dm)?;
    let stock = Stock::new(stock.min, stock.max)?;
    let mut tool = Tool::new(ToolShape::Ball { d: 3.0 });
    tool.flute_length = 25.0;
    let mut s = ToolpathSettings::new(stock, tool);
    let (t, share) = super::toolpath::split_for_scallop(0.02, None)?;
    s.tolerance = t;
    s.simplify_share = share;
    s.refine = 1;
    Ok(s)
}

/// Moves the job's stock (and with it the part) into machine space, keeping its size, and
/// bounds the planner by the machine's travel as the daemon will.
pub fn to_machine(s: &mut ToolpathSettings, m: &MachineSettings) -> anyhow::Result<()> {
    let st = &s.stock;
    let size = [0, 1, 2].map(|a| st.max[a] - st.min[a]);
    let placed = PlacementSpec {
        stock_mm: size,
        margin_mm: 0.0,
        scale: 1.0,
    };
    s.stock = stock_box(&placed, m)?;
    s.safe_z = Some(s.stock.top() + m.safe_z_mm);
    s.machine.envelope = m.envelope();
    Ok(())
}

pub fn stage_toolpath(
    p: &crate::volume::phantom::Phantom,
    out: &Path,
    summary: &mut Vec<String>,
) -> anyhow::Result<Job> {
    let half = |a: (f64, f64)| a.0.abs().max(a.1.abs());
    let side = |a: (f64, f64)| (2.0 * half(a) / ROI_PIXEL_MM).ceil() as usize + 3;
    let mut rs = demo_settings(p.iso);
    rs.pixel_mm = Some(ROI_PIXEL_MM);
    rs.size = Some([side(ROI_X), side(ROI_Y)]);
    let (full, stats) = render(&p.volume, &rs, None).context("rendering the job's region")?;
    let dm = full
        .crop(ROI_X, ROI_Y)
        .context("the job's window is outside the render")?;
    let mut s = job_settings(&dm)?;
    to_machine(&mut s, &MACHINE)?;
    let t0 = Instant::now();
    let program = plan(&dm, &s).context("planning the job")?;
    let path = out.join("job.nc");
    let written = program
        .write_files(&path.with_extension(""))
        .with_context(|| format!("writing {}", path.display()))?;
    let sum = &program.summary;
    summary.push(format!(
        "toolpath: {} ({}x{} px at {} mm, x {:?} y {:?} mm; ball 3 mm, scallop {:.3} mm, \
         tolerance {} mm, refine {}): {} lines, {} bytes, estimated {}, planned in {:.2} s",
        written
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        dm.width,
        dm.height,
        ROI_PIXEL_MM,
        ROI_X,
        ROI_Y,
        sum.budget.scallop_target,
        s.tolerance,
        s.refine,
        sum.lines,
        sum.bytes,
        hms(sum.estimated_seconds),
        t0.elapsed().as_secs_f64()
    ));
    Ok(Job {
        depth: dm,
        settings: s,
        program,
        render_seconds: stats.seconds,
    })
}

pub fn stage_cut(job: &Job, out: &Path, summary: &mut Vec<String>) -> anyhow::Result<Cut> {
    let st = &job.settings.stock;
    let mut cfg = isomill_sim::SimConfig::new(out.join("mill.pty"));
    cfg.time_scale = 0.0;
    cfg.machine.stock = Some(*st);
    cfg.machine.cell = CELL_MM;
    cfg.machine.tool = isomill_sim::tool::Tool::Ball {
        d: job.settings.tool.shape.diameter(),
    };
    let cut_path = out.join("cut.exr");
    cfg.cut_out = Some(cut_path.clone());
    // The starvation-free simulated run time: the same program in memory, where the sender
    // is never slower than the mill. Over the pty in fast mode the mill's clock jumps ahead
    // while the sender is still writing, so the planner runs dry and that time is longer.
    let mut m = isomill_sim::Machine::new(cfg.machine.clone());
    let mem = crate::cutcheck::stream::stream_in_memory(&mut m, &job.program.files[0].text)
        .context("streaming job.nc to the in-memory mill")?;
    let run_seconds = mem.sim_seconds.unwrap_or(f64::NAN);
    let (sim, pts) = isomill_sim::Sim::spawn(cfg).context("starting the simulated mill")?;
    let travel = sim.with_machine(|m| [0, 1, 2].map(|a| m.settings().max_travel(a)));
    if travel != MACHINE.travel_mm {
        bail!(
            "the simulated mill's travel is {travel:?} mm, the demo plans for {:?}",
            MACHINE.travel_mm
        );
    }
    let run = super::demo_daemon::run_gcode_job(
        &out.join("job.nc"),
        sim.link(),
        &MACHINE,
        &out.join("daemon"),
    )
    .with_context(|| {
        format!(
            "the daemon's job on the simulated mill at {}",
            pts.display()
        )
    })?;
    let sim_seconds = sim.with_machine(|m| m.now());
    let stats = sim.stats();
    let cut = sim.stock().context("the simulated mill has no stock")?;
    sim.stop().context("stopping the simulated mill")?;
    if let Some(c) = stats.as_ref().filter(|c| c.crashes > 0) {
        bail!(
            "{} rapid moves cut material: {:?}",
            c.crashes,
            c.first_crash
        );
    }
    let stages: Vec<String> = run.stages.iter().map(|s| s.to_string()).collect();
    summary.push(format!(
        "cut: {} (daemon job {}: {}; {} lines acked, {} executed, streamed by its serial link \
         over {}, fast clock: {:.1} s wall; {:.0} mm³ removed; journal in {})",
        cut_path.display(),
        run.job.id,
        stages.join(" → "),
        run.job.acked_line,
        run.job.executed_line,
        pts.display(),
        run.wall_seconds,
        stats.map_or(0.0, |c| c.removed_volume),
        run.data_dir.display()
    ));
    summary.push(format!(
        "clock: the program runs {} on the mill fed without pause (in memory), against {} \
         estimated; the mill's own clock over the pty says {} because at the fast clock the \
         sender cannot keep its planner full, so it waits between moves",
        hms(run_seconds),
        hms(job.program.summary.estimated_seconds),
        hms(sim_seconds)
    ));
    Ok(Cut {
        field: cut,
        run_seconds,
    })
}

pub fn stage_verify(
    job: &Job,
    cut: &Cut,
    out: &Path,
    summary: &mut Vec<String>,
) -> anyhow::Result<()> {
    let (sim_seconds, cut) = (&cut.run_seconds, &cut.field);
    let target = CutTarget::new(&job.depth, &job.settings)?;
    let tol = job.settings.tolerance;
    let (check, dev) = target.check(cut, tol);
    let png = out.join("deviation.png");
    crate::cutcheck::picture::write_png(&png, &dev, cut, &check.all)
        .with_context(|| format!("writing {}", png.display()))?;
    let sum = &job.program.summary;
    let lines = [
        format!(
            "verify: {} (max gouge {:.4} mm, excess p95 {:.4} mm where the tool reaches \
             ({:.0} % of the area), {:.4} mm everywhere; bound scallop + tolerance {:.3} mm)",
            png.display(),
            check.all.max_gouge,
            check.reachable.excess_p95,
            100.0 * check.reachable_fraction,
            check.all.excess_p95,
            sum.budget.scallop_target + tol
        ),
        format!(
            "job: render {:.2} s, {} lines, run time {} simulated ({} estimated), max gouge \
             {:.4} mm, excess p95 {:.4} mm",
            job.render_seconds,
            sum.lines,
            hms(*sim_seconds),
            hms(sum.estimated_seconds),
            check.all.max_gouge,
            check.reachable.excess_p95
        ),
    ];
    summary.extend(lines);
    Ok(())
}
