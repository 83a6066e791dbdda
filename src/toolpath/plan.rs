//! The entry point: check what the inputs decide ([`super::preflight`]), place, roughing
//! from the cover grid, finishing from the exact samples, link, write, read back and check.

use std::time::Instant;

use super::check::check_bounds;
use super::cls::{cl_grid, pad_for, Cells, Cover};
use super::gcode::read_program;
use super::motion::{estimate, Step};
use super::placement::{height_grid, resolve, validate_depthmap, HeightGrid, Placement};
use super::preflight::{
    check_fits, check_stock_box, check_travel, split, tolerance_for_scallop, validate_settings,
    worst_scallop, Split, RETRACT_ROOM,
};
use super::program::{Ctx, Section};
use super::raster::{
    dilate_mask, line_indices, sample_runs, scallop_height, slope_across, stepover_for, Axis,
    ExactSampler, Lines, Linker, Pass, Sample, SampleStats,
};
use super::rough::rough_passes;
use super::tool::Tool;
use super::{
    Bounds, Budget, Direction, FileSummary, GcodeFile, Program, Stepover, Summary, Timing,
    ToolChange, ToolpathError, ToolpathSettings,
};
use crate::depthmap::DepthMap;
use rayon::prelude::*;

/// Validates the depth-map and settings and builds the placed target surface.
pub fn target_surface(
    dm: &DepthMap,
    s: &ToolpathSettings,
) -> Result<(Placement, HeightGrid), ToolpathError> {
    validate_depthmap(dm)?;
    let pl = resolve(dm, &s.stock, s.scale, s.placement)?;
    let hg = height_grid(dm, &pl, &s.stock, s.miss, s.floor_margin, s.mask.as_ref())?;
    Ok((pl, hg))
}

/// The deepest cut below `top` of the passes, if any.
fn deepest(passes: &[Pass], top: f64) -> Option<f64> {
    let low = passes
        .iter()
        .flat_map(|p| p.points.iter())
        .fold(f64::INFINITY, |a, p| a.min(p[2]));
    low.is_finite().then_some(top - low)
}

/// A flute that reaches the lowest point of the target (mm, rounded up to 0.1 mm): no pass
/// goes below it, since a tip never sits below the target under its axis.
fn flute_reaching(hg: &HeightGrid, top: f64) -> f64 {
    let low = hg.h.iter().fold(hg.outside, |a, &z| a.min(z));
    ((top - low) * 10.0).ceil() / 10.0
}

fn check_flute(
    which: &'static str,
    t: &Tool,
    depth: Option<f64>,
    needed: f64,
) -> Result<(), ToolpathError> {
    match depth {
        Some(depth) if depth > t.flute_length => Err(ToolpathError::FluteTooShort {
            which,
            depth,
            flute: t.flute_length,
            needed: needed.max((depth * 10.0).ceil() / 10.0),
        }),
        _ => Ok(()),
    }
}

struct Finish {
    passes: Vec<Pass>,
    stepover_x: Option<f64>,
    stepover_y: Option<f64>,
    scallop: f64,
    stats: SampleStats,
}

/// Finishing passes. Each raster direction first settles its line spacing and checks the
/// scallop and the flute from the cover grid (milliseconds), and only then samples the
/// exact CL along its lines (the bulk of the work).
fn finishing(
    hg: &HeightGrid,
    s: &ToolpathSettings,
    slack: f64,
    sp: &Split,
    linker: &Linker<'_>,
    timing: &mut Timing,
) -> Result<Finish, ToolpathError> {
    let shape = s.tool.shape;
    let top = s.stock.top();
    let g = hg.spacing;
    let cap = s.max_slope_deg.to_radians();
    let max_gap = (s.link_max / g).floor() as usize;
    let (nw, nh) = (hg.width, hg.height);
    let needed_flute = flute_reaching(hg, top);
    let mut out = Finish {
        passes: Vec::new(),
        stepover_x: None,
        stepover_y: None,
        scallop: 0.0,
        stats: SampleStats::default(),
    };
    let step_for = |alpha: f64| match s.stepover {
        Stepover::Given(v) => v,
        Stepover::Scallop => stepover_for(&shape, sp.scallop, alpha),
    };
    let mut pass = |axis: Axis,
                    region: Option<&[bool]>,
                    cap: f64,
                    out: &mut Finish|
     -> Result<usize, ToolpathError> {
        let cover = match axis {
            Axis::X => Cover {
                ax: 1,
                ay: 0,
                slack,
            },
            Axis::Y => Cover {
                ax: 0,
                ay: 1,
                slack,
            },
        };
        let t0 = Instant::now();
        let cl = cl_grid(hg, &shape, cover);
        timing.cl_grid += t0.elapsed().as_secs_f64();
        let inside = |i: usize| region.is_none_or(|m| m[i]);
        let slope = slope_across(hg, axis);
        let alpha = (0..nw * nh)
            .filter(|&i| inside(i) && cl.z[i] < top)
            .fold(0.0f64, |a, i| a.max(slope[i]))
            .min(cap);
        let k = ((step_for(alpha) / g + 1e-9).floor() as usize).max(1);
        let scallop = scallop_height(&shape, k as f64 * g, alpha);
        if s.scallop_required && scallop > sp.scallop + 1e-12 {
            return Err(ToolpathError::ScallopNotMet {
                predicted: scallop,
                target: sp.scallop,
                tolerance: s.tolerance,
                spacing: k as f64 * g,
                needed: tolerance_for_scallop(scallop, s.simplify_share),
            });
        }
        let (count, len) = match axis {
            Axis::X => (nh, nw),
            Axis::Y => (nw, nh),
        };
        let indices = line_indices(count, k);
        // The grid bounds the exact CL from above and a sample lies within the CL share
        // above the exact CL (unless a move beside a cliff lifts it): a grid node deeper
        // than the flute plus that share is a cut the target needs and the flute cannot
        // make. Shallower grids are checked again on the samples.
        let node = |line: usize, t: usize| match axis {
            Axis::X => line * nw + t,
            Axis::Y => t * nw + line,
        };
        let lowest = indices
            .iter()
            .flat_map(|&l| (0..len).map(move |t| node(l, t)))
            .filter(|&i| inside(i) && cl.z[i] < top - 1e-9)
            .fold(f64::INFINITY, |a, i| a.min(cl.z[i]));
        if lowest.is_finite() {
            check_flute(
                "finishing",
                &s.tool,
                Some(top - lowest - sp.cl_eps),
                needed_flute,
            )?;
        }
        let lines = Lines {
            hg,
            axis,
            spacing: k,
            zigzag: s.zigzag,
            max_gap,
            tol: sp.simplify,
        };
        let sampler = ExactSampler {
            hg,
            tool: shape,
            axis,
            slack,
            eps: sp.cl_eps / 4.0,
            lift: sp.cl_eps / 4.0,
            max_depth: 4,
            grid: Some(&cl),
            top,
        };
        let t1 = Instant::now();
        // Lines are independent and collected in order: the same result on any number of
        // threads.
        let sampled: Vec<((usize, Vec<Sample>), SampleStats)> = indices
            .into_par_iter()
            .map(|line| {
                let (v, st) = sampler.line(line, |c, r| inside(r * nw + c));
                ((line, v), st)
            })
            .collect();
        timing.sampling += t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        let mut lines_samples = Vec::with_capacity(sampled.len());
        for (l, st) in sampled {
            out.stats.add(&st);
            lines_samples.push(l);
        }
        out.passes
            .extend(linker.assemble(sample_runs(&lines, &lines_samples)));
        timing.simplify_link += t2.elapsed().as_secs_f64();
        out.scallop = out.scallop.max(scallop);
        Ok(k)
    };
    match s.direction {
        Direction::X => {
            let k = pass(Axis::X, None, cap, &mut out)?;
            out.stepover_x = Some(k as f64 * g);
        }
        Direction::Y => {
            let k = pass(Axis::Y, None, cap, &mut out)?;
            out.stepover_y = Some(k as f64 * g);
        }
        Direction::Both { contact_deg } => {
            let contact = contact_deg.to_radians();
            let k = pass(Axis::X, None, contact.min(cap), &mut out)?;
            out.stepover_x = Some(k as f64 * g);
            let slope = slope_across(hg, Axis::X);
            let steep: Vec<bool> = slope.iter().map(|&a| a > contact).collect();
            if steep.iter().any(|&b| b) {
                let region = dilate_mask(&steep, nw, nh, k);
                let ky = pass(Axis::Y, Some(&region), cap, &mut out)?;
                out.stepover_y = Some(ky as f64 * g);
            }
        }
    }
    check_flute(
        "finishing",
        &s.tool,
        deepest(&out.passes, top),
        needed_flute,
    )?;
    Ok(out)
}

/// The smallest tolerance (with the settings' simplification share) whose scallop share
/// the node spacing of `dm` meets on every slope up to the cap: a default that is met.
pub fn met_tolerance(dm: &DepthMap, s: &ToolpathSettings) -> Result<f64, ToolpathError> {
    validate_settings(s)?;
    let (_, hg) = target_surface(dm, s)?;
    let hg = hg.refined(s.refine);
    Ok(tolerance_for_scallop(
        worst_scallop(&hg, s),
        s.simplify_share,
    ))
}

/// Plans the whole job: roughing (optional) and finishing, written, read back and checked.
pub fn plan(dm: &DepthMap, s: &ToolpathSettings) -> Result<Program, ToolpathError> {
    plan_timed(dm, s).map(|(p, _)| p)
}

/// [`plan`], with where the time went.
pub fn plan_timed(dm: &DepthMap, s: &ToolpathSettings) -> Result<(Program, Timing), ToolpathError> {
    let t_start = Instant::now();
    let mut timing = Timing::default();
    validate_settings(s)?;
    let (pl, hg) = target_surface(dm, s)?;
    let nodes = ((dm.width - 1) * s.refine + 1) * ((dm.height - 1) * s.refine + 1);
    if nodes > 64 << 20 {
        return Err(ToolpathError::Setting(format!(
            "refine {} makes {nodes} nodes (limit {})",
            s.refine,
            64 << 20
        )));
    }
    check_fits("finishing", &s.tool, s)?;
    if let Some(r) = &s.rough {
        check_fits("roughing", &r.tool, s)?;
    }
    check_travel(s)?;
    check_stock_box(&hg, s)?;
    let hg = hg.refined(s.refine);
    timing.target = t_start.elapsed().as_secs_f64();
    let top = s.stock.top();
    let sp = split(s.tolerance, s.simplify_share);
    // X/Y round to nearest: the written point is within √2·q/2 of the planned one.
    let slack = sp.quantum * std::f64::consts::SQRT_2 / 2.0;
    if sp.scallop <= 0.0 {
        return Err(ToolpathError::Setting(format!(
            "tolerance {} leaves no room for the scallop",
            s.tolerance
        )));
    }
    let cover_all = Cover {
        ax: 1,
        ay: 1,
        slack,
    };
    let big = s
        .rough
        .as_ref()
        .map_or(s.tool.shape, |r| r.tool.shape.grown(r.allowance));
    let cells = Cells::new(&hg, pad_for(&big, hg.spacing, cover_all));
    let linker = Linker {
        hg: &hg,
        cells: &cells,
        tool: s.tool.shape,
        offset: 0.0,
        slack,
        max_len: s.link_max,
    };
    // Roughing first: it is grid work (seconds at most), so its refusals come before the
    // finishing samples.
    let t_rough = Instant::now();
    let (rough, levels) = match &s.rough {
        None => (Vec::new(), 0),
        Some(r) => {
            let grown = r.tool.shape.grown(r.allowance);
            let cl = cl_grid(
                &hg,
                &grown,
                Cover {
                    ax: 1,
                    ay: 0,
                    slack,
                },
            );
            let k = ((r.stepover.unwrap_or(0.4 * r.tool.shape.diameter()) / hg.spacing + 1e-9)
                .floor() as usize)
                .max(1);
            let lines = Lines {
                hg: &hg,
                axis: Axis::X,
                spacing: k,
                zigzag: s.zigzag,
                max_gap: (s.link_max / hg.spacing).floor() as usize,
                tol: sp.simplify,
            };
            let rl = Linker {
                tool: grown,
                offset: r.allowance,
                ..linker
            };
            let out = rough_passes(&lines, &cl, r.allowance, top, r.stepdown, &rl);
            check_flute(
                "roughing",
                &r.tool,
                deepest(&out.0, top),
                flute_reaching(&hg, top),
            )?;
            out
        }
    };
    timing.roughing = t_rough.elapsed().as_secs_f64();
    let fin = finishing(&hg, s, slack, &sp, &linker, &mut timing)?;
    timing.point_cpu = fin.stats.point_seconds;
    timing.move_cpu = fin.stats.move_seconds;
    let t_write = Instant::now();
    let highest = fin
        .passes
        .iter()
        .chain(&rough)
        .flat_map(|p| p.points.iter())
        .fold(top, |a, p| a.max(p[2]));
    let env_top = s.machine.envelope.max[2];
    let safe_z = match s.safe_z {
        Some(z) if z.is_finite() && z > highest => z,
        Some(z) => {
            return Err(ToolpathError::Setting(format!(
                "safe Z {z} is not above the highest point {highest:.4} of stock and path"
            )))
        }
        // 5 mm above everything, or as high as the travel allows when that still clears it.
        None if highest + 5.0 > env_top && env_top >= highest + RETRACT_ROOM => env_top,
        None => highest + 5.0,
    };
    let budget = Budget {
        tolerance: s.tolerance,
        scallop_target: sp.scallop,
        simplify: sp.simplify,
        quantum: sp.quantum,
        decimals: sp.decimals,
        refine: s.refine,
        cl_cell_excess_bound: cells.max_spread,
        cl_eps: sp.cl_eps,
        cl_max_lift: fin.stats.max_lift,
        cl_max_forced_lift: fin.stats.max_forced_lift,
        cl_samples: fin.stats.samples,
    };
    let ctx = Ctx {
        s,
        pl: &pl,
        dm,
        budget: &budget,
        safe_z,
        stepover_x: fin.stepover_x,
        stepover_y: fin.stepover_y,
        scallop: fin.scallop,
    };
    let mut sections: Vec<Section<'_>> = Vec::new();
    if let Some(r) = &s.rough {
        if !rough.is_empty() {
            sections.push((&r.tool, &rough));
        }
    }
    sections.push((&s.tool, &fin.passes));
    let groups: Vec<(String, Vec<Section<'_>>)> = if sections.len() == 2
        && (sections[0].0 == sections[1].0 || s.tool_change == ToolChange::Pause)
    {
        vec![("all".into(), sections)]
    } else if sections.len() == 2 {
        vec![
            ("rough".into(), vec![sections[0]]),
            ("finish".into(), vec![sections[1]]),
        ]
    } else {
        vec![("all".into(), sections)]
    };
    let mut files = Vec::new();
    let mut fsum = Vec::new();
    for (label, secs) in groups {
        let text = ctx.write(&label, &secs);
        let steps = read_program(&text)?;
        check_bounds(&text, &s.stock, &s.machine.envelope)?;
        let (plain, bounds) = resolved(&steps);
        let start = match plain.first() {
            Some(Step::Line { to, .. }) => *to,
            _ => [0.0; 3],
        };
        fsum.push(FileSummary {
            label: label.clone(),
            lines: text.lines().count(),
            bytes: text.len(),
            estimated_seconds: estimate(&plain, start, &s.machine),
            bounds,
        });
        files.push(GcodeFile { label, text, steps });
    }
    let mut bounds = fsum[0].bounds;
    for f in &fsum[1..] {
        for a in 0..3 {
            bounds.min[a] = bounds.min[a].min(f.bounds.min[a]);
            bounds.max[a] = bounds.max[a].max(f.bounds.max[a]);
        }
    }
    let summary = Summary {
        placement: pl,
        stock: s.stock,
        lines: fsum.iter().map(|f| f.lines).sum(),
        bytes: fsum.iter().map(|f| f.bytes).sum(),
        estimated_seconds: fsum.iter().map(|f| f.estimated_seconds).sum(),
        files: fsum,
        bounds,
        predicted_scallop: fin.scallop,
        scallop_within_budget: fin.scallop <= sp.scallop + 1e-12,
        stepover_x: fin.stepover_x,
        stepover_y: fin.stepover_y,
        budget,
        safe_z,
        finishing_passes: fin.passes.len(),
        roughing_passes: rough.len(),
        roughing_levels: levels,
    };
    timing.write_check = t_write.elapsed().as_secs_f64();
    timing.total = t_start.elapsed().as_secs_f64();
    Ok((Program { files, summary }, timing))
}

/// Steps with unknown leading axes filled from the first known value, and their bounds.
fn resolved(steps: &[(usize, Step)]) -> (Vec<Step>, Bounds) {
    let mut first = [0.0; 3];
    for a in 0..3 {
        if let Some(v) = steps.iter().find_map(|(_, s)| match s {
            Step::Line { to, .. } if !to[a].is_nan() => Some(to[a]),
            _ => None,
        }) {
            first[a] = v;
        }
    }
    let mut b = Bounds {
        min: [f64::INFINITY; 3],
        max: [f64::NEG_INFINITY; 3],
    };
    let plain = steps
        .iter()
        .map(|&(_, s)| match s {
            Step::Line { mut to, feed } => {
                for a in 0..3 {
                    if to[a].is_nan() {
                        to[a] = first[a];
                    }
                    b.min[a] = b.min[a].min(to[a]);
                    b.max[a] = b.max[a].max(to[a]);
                }
                Step::Line { to, feed }
            }
            other => other,
        })
        .collect();
    (plain, b)
}
