//! The entry point: validate, place, compute CL surfaces, raster, link, write, check.

use super::check::check_bounds;
use super::cls::{cl_grid, pad_for, Cells, ClGrid, Cover};
use super::gcode::read_program;
use super::motion::{estimate, Step};
use super::placement::{height_grid, resolve, validate_depthmap, HeightGrid, Placement};
use super::program::{Ctx, Section};
use super::raster::{
    dilate_mask, line_indices, runs, sample_runs, scallop_height, slope_across, stepover_for, Axis,
    ExactSampler, Lines, Linker, Pass, Sample, SampleStats,
};
use super::rough::rough_passes;
use super::tight::tight_cl;
use super::tool::Tool;
use super::{
    Bounds, Budget, Direction, FileSummary, GcodeFile, Program, Stepover, Summary, ToolChange,
    ToolpathError, ToolpathSettings,
};
use crate::depthmap::DepthMap;
use rayon::prelude::*;

fn positive(name: &str, v: f64) -> Result<(), ToolpathError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ToolpathError::Setting(format!(
            "{name} must be finite and > 0, got {v}"
        )))
    }
}

fn validate_settings(s: &ToolpathSettings) -> Result<(), ToolpathError> {
    s.tool.validate()?;
    positive("tolerance", s.tolerance)?;
    for (name, v) in [("link_max", s.link_max), ("floor_margin", s.floor_margin)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(ToolpathError::Setting(format!(
                "{name} must be finite and ≥ 0, got {v}"
            )));
        }
    }
    if !(0.0..0.9).contains(&s.simplify_share) {
        return Err(ToolpathError::Setting(format!(
            "simplify_share must be in [0, 0.9), got {}",
            s.simplify_share
        )));
    }
    if !(s.max_slope_deg > 0.0 && s.max_slope_deg < 89.0) {
        return Err(ToolpathError::Setting(format!(
            "max_slope_deg must be in (0, 89), got {}",
            s.max_slope_deg
        )));
    }
    if let Direction::Both { contact_deg } = s.direction {
        if !(contact_deg > 0.0 && contact_deg < 89.0) {
            return Err(ToolpathError::Setting(format!(
                "contact angle must be in (0, 89) degrees, got {contact_deg}"
            )));
        }
    }
    if let Stepover::Given(v) = s.stepover {
        positive("stepover", v)?;
    }
    if !(1..=8).contains(&s.refine) {
        return Err(ToolpathError::Setting(format!(
            "refine must be 1…8, got {}",
            s.refine
        )));
    }
    if !(s.dwell.is_finite() && s.dwell >= 0.0) {
        return Err(ToolpathError::Setting(format!(
            "dwell must be ≥ 0, got {}",
            s.dwell
        )));
    }
    if let Some(r) = &s.rough {
        r.tool.validate()?;
        positive("rough stepdown", r.stepdown)?;
        if !(r.allowance.is_finite() && r.allowance >= 0.0) {
            return Err(ToolpathError::Setting(format!(
                "rough allowance must be ≥ 0, got {}",
                r.allowance
            )));
        }
        if let Some(v) = r.stepover {
            positive("rough stepover", v)?;
        }
        let depth = s.stock.max[2] - s.stock.min[2];
        if depth / r.stepdown > 10_000.0 {
            return Err(ToolpathError::Setting(format!(
                "rough stepdown {} gives more than 10000 levels in {depth} mm of stock",
                r.stepdown
            )));
        }
        if r.stepdown > r.tool.flute_length {
            return Err(ToolpathError::Setting(format!(
                "rough stepdown {} exceeds the flute length {}",
                r.stepdown, r.tool.flute_length
            )));
        }
    }
    for (a, (&lo, &hi)) in s
        .machine
        .envelope
        .min
        .iter()
        .zip(&s.machine.envelope.max)
        .enumerate()
    {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return Err(ToolpathError::Setting(format!(
                "machine envelope axis {a}: min {lo} > max {hi}"
            )));
        }
    }
    for a in 0..3 {
        positive("machine max rate", s.machine.max_rate[a])?;
        positive("machine acceleration", s.machine.accel[a])?;
    }
    positive("junction deviation", s.machine.junction_deviation)?;
    Ok(())
}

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

/// Decimals so that the quantum is at most half the tolerance.
fn decimals_for(tol: f64) -> u32 {
    let mut d = 0;
    while 10f64.powi(-(d as i32)) > tol / 2.0 && d < 6 {
        d += 1;
    }
    d
}

fn check_fits(which: &'static str, t: &Tool, s: &ToolpathSettings) -> Result<(), ToolpathError> {
    let (w, d) = (
        s.stock.max[0] - s.stock.min[0],
        s.stock.max[1] - s.stock.min[1],
    );
    if t.shape.diameter() > w.min(d) {
        return Err(ToolpathError::ToolTooBig {
            which,
            diameter: t.shape.diameter(),
            width: w,
            depth: d,
        });
    }
    Ok(())
}

fn check_flute(
    which: &'static str,
    t: &Tool,
    passes: &[Pass],
    top: f64,
) -> Result<(), ToolpathError> {
    let low = passes
        .iter()
        .flat_map(|p| p.points.iter())
        .fold(f64::INFINITY, |a, p| a.min(p[2]));
    if low.is_finite() && top - low > t.flute_length {
        return Err(ToolpathError::FluteTooShort {
            which,
            depth: top - low,
            flute: t.flute_length,
        });
    }
    Ok(())
}

struct Finish {
    passes: Vec<Pass>,
    tight_allowance: f64,
    stepover_x: Option<f64>,
    stepover_y: Option<f64>,
    scallop: f64,
    stats: SampleStats,
}

/// Finishing passes; `cl_eps` is the share of the tolerance for the exact CL samples.
fn finishing(
    hg: &HeightGrid,
    s: &ToolpathSettings,
    slack: f64,
    budget: (f64, f64, f64),
    linker: &Linker<'_>,
) -> Finish {
    let (scallop_target, simplify, cl_eps) = budget;
    let shape = s.tool.shape;
    let top = s.stock.top();
    let g = hg.spacing;
    let cap = s.max_slope_deg.to_radians();
    let max_gap = (s.link_max / g).floor() as usize;
    let (nw, nh) = (hg.width, hg.height);
    let mut out = Finish {
        passes: Vec::new(),
        tight_allowance: 0.0,
        stepover_x: None,
        stepover_y: None,
        scallop: 0.0,
        stats: SampleStats::default(),
    };
    let step_for = |alpha: f64| match s.stepover {
        Stepover::Given(v) => v,
        Stepover::Scallop => stepover_for(&shape, scallop_target, alpha),
    };
    let pass = |axis: Axis, region: Option<&[bool]>, cap: f64, out: &mut Finish| {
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
        let mut cl = cl_grid(hg, &shape, cover);
        if s.tight && !s.exact {
            let (t, shift) = tight_cl(hg, &shape, cover);
            for (a, b) in cl.z.iter_mut().zip(&t.z) {
                *a = a.min(*b);
            }
            out.tight_allowance = shift;
        }
        let inside = |i: usize| region.is_none_or(|m| m[i]);
        let slope = slope_across(hg, axis);
        let alpha = (0..nw * nh)
            .filter(|&i| inside(i) && cl.z[i] < top)
            .fold(0.0f64, |a, i| a.max(slope[i]))
            .min(cap);
        let k = ((step_for(alpha) / g + 1e-9).floor() as usize).max(1);
        let lines = Lines {
            hg,
            axis,
            spacing: k,
            zigzag: s.zigzag,
            max_gap,
            tol: simplify,
        };
        let r = if s.exact {
            let sampler = ExactSampler {
                hg,
                tool: shape,
                axis,
                slack,
                eps: cl_eps / 4.0,
                lift: cl_eps / 4.0,
                max_depth: 4,
                grid: Some(&cl),
                top,
            };
            let count = match axis {
                Axis::X => nh,
                Axis::Y => nw,
            };
            // Lines are independent and collected in order: the same result on any number
            // of threads.
            let sampled: Vec<((usize, Vec<Sample>), SampleStats)> = line_indices(count, k)
                .into_par_iter()
                .map(|line| {
                    let (v, st) = sampler.line(line, |c, r| inside(r * nw + c));
                    ((line, v), st)
                })
                .collect();
            let mut lines_samples = Vec::with_capacity(sampled.len());
            for (l, st) in sampled {
                out.stats.add(&st);
                lines_samples.push(l);
            }
            sample_runs(&lines, &lines_samples)
        } else {
            runs(&lines, |c, r| {
                let i = r * nw + c;
                (cl.z[i], inside(i) && cl.z[i] < top - 1e-9)
            })
        };
        out.passes.extend(linker.assemble(r));
        out.scallop = out.scallop.max(scallop_height(&shape, k as f64 * g, alpha));
        (k, cl)
    };
    match s.direction {
        Direction::X => {
            let (k, _) = pass(Axis::X, None, cap, &mut out);
            out.stepover_x = Some(k as f64 * g);
        }
        Direction::Y => {
            let (k, _) = pass(Axis::Y, None, cap, &mut out);
            out.stepover_y = Some(k as f64 * g);
        }
        Direction::Both { contact_deg } => {
            let contact = contact_deg.to_radians();
            let (k, _): (usize, ClGrid) = pass(Axis::X, None, contact.min(cap), &mut out);
            out.stepover_x = Some(k as f64 * g);
            let slope = slope_across(hg, Axis::X);
            let steep: Vec<bool> = slope.iter().map(|&a| a > contact).collect();
            if steep.iter().any(|&b| b) {
                let region = dilate_mask(&steep, nw, nh, k);
                let (ky, _) = pass(Axis::Y, Some(&region), cap, &mut out);
                out.stepover_y = Some(ky as f64 * g);
            }
        }
    }
    out
}

/// Plans the whole job: roughing (optional) and finishing, written, read back and checked.
pub fn plan(dm: &DepthMap, s: &ToolpathSettings) -> Result<Program, ToolpathError> {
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
    let hg = hg.refined(s.refine);
    check_fits("finishing", &s.tool, s)?;
    if let Some(r) = &s.rough {
        check_fits("roughing", &r.tool, s)?;
    }
    let top = s.stock.top();
    let decimals = decimals_for(s.tolerance);
    let quantum = 10f64.powi(-(decimals as i32));
    // X/Y round to nearest: the written point is within √2·q/2 of the planned one.
    let slack = quantum * std::f64::consts::SQRT_2 / 2.0;
    // The exact CL samples may lie up to ¾ of `cl_eps` above the exact CL surface (point bound
    // plus lifts on both sides of a sample, ¼ each); that share comes out of the
    // simplification's, or out of the scallop's when the simplification has less.
    let cl_eps = if s.exact { 0.05 * s.tolerance } else { 0.0 };
    let simplify = (s.simplify_share * s.tolerance - cl_eps).max(0.0);
    let scallop_target = s.tolerance - simplify - cl_eps - quantum;
    if scallop_target <= 0.0 {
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
    let fin = finishing(&hg, s, slack, (scallop_target, simplify, cl_eps), &linker);
    check_flute("finishing", &s.tool, &fin.passes, top)?;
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
                tol: simplify,
            };
            let rl = Linker {
                tool: grown,
                offset: r.allowance,
                ..linker
            };
            let out = rough_passes(&lines, &cl, r.allowance, top, r.stepdown, &rl);
            check_flute("roughing", &r.tool, &out.0, top)?;
            out
        }
    };
    let highest = fin
        .passes
        .iter()
        .chain(&rough)
        .flat_map(|p| p.points.iter())
        .fold(top, |a, p| a.max(p[2]));
    let safe_z = match s.safe_z {
        Some(z) if z.is_finite() && z > highest => z,
        Some(z) => {
            return Err(ToolpathError::Setting(format!(
                "safe Z {z} is not above the highest point {highest:.4} of stock and path"
            )))
        }
        None => highest + 5.0,
    };
    let budget = Budget {
        tolerance: s.tolerance,
        scallop_target,
        simplify,
        quantum,
        decimals,
        refine: s.refine,
        cl_cell_excess_bound: cells.max_spread,
        tight_allowance: fin.tight_allowance,
        exact: s.exact,
        cl_eps,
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
        scallop_within_budget: fin.scallop <= scallop_target + 1e-12,
        stepover_x: fin.stepover_x,
        stepover_y: fin.stepover_y,
        budget,
        safe_z,
        finishing_passes: fin.passes.len(),
        roughing_passes: rough.len(),
        roughing_levels: levels,
    };
    Ok(Program { files, summary })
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
