//! `isomill toolpath`: a depth-map EXR to GRBL G-code.
//!
//! Every flag value is parsed by clap's value parsers, so a bad value is refused with the
//! flag's name; the combination is checked by the planner, whose errors name the setting.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};

use super::args;
pub use super::args::RoughSpec;
use super::progress::Progress;
use crate::depthmap::DepthMap;
use crate::fill::mould::{self, RegionSpec};
use crate::toolpath::{
    met_tolerance, plan, Anchor, Direction, MachineEnvelope, Mask, Miss, PlacementMode, Program,
    RoughSettings, Stepover, Stock, Tool, ToolChange, ToolShape, ToolpathError, ToolpathSettings,
};

#[derive(Debug, clap::Args)]
pub struct ToolpathArgs {
    /// The depth-map (OpenEXR written by `isomill render`).
    pub depth: PathBuf,
    /// Finishing tool: flat:D, ball:D or bull:D,R (mm).
    #[arg(long, value_name = "SHAPE", value_parser = args::tool_shape)]
    pub tool: ToolShape,
    /// Roughing first: SHAPE,step=MM,leave=MM,stepover=MM, each after SHAPE optional (defaults
    /// step 2, leave 0.3).
    #[arg(long, value_name = "SPEC", value_parser = args::rough)]
    pub rough: Option<RoughSpec>,
    /// Scallop target, mm (sets the tolerance split; with --tolerance, the rest goes to
    /// simplification).
    #[arg(long, value_name = "MM", value_parser = args::positive, allow_hyphen_values = true)]
    pub scallop: Option<f64>,
    /// Fixed finishing stepover, mm (instead of one from the scallop).
    #[arg(long, value_name = "MM", value_parser = args::positive, allow_hyphen_values = true)]
    pub stepover: Option<f64>,
    /// Finishing raster direction: x, y, or xy (Y again where the slope exceeds 45°).
    #[arg(long, value_name = "DIR", value_parser = args::raster_direction, default_value = "x")]
    pub direction: Direction,
    /// Total form-error budget, mm (default 0.02, or the smallest the depth-map's pixel size
    /// meets with the tool when that is larger; or derived from --scallop).
    #[arg(long, value_name = "MM", value_parser = args::positive, allow_hyphen_values = true)]
    pub tolerance: Option<f64>,
    /// Stock box X0,Y0,Z0:X1,Y1,Z1 (default: the image's extent at X,Y ≥ 0, top at Z 0,
    /// deep enough for the surface plus 3 mm; with --travel, that size at the travel's upper
    /// X,Y corner, its top 5 mm below the top of the Z travel).
    #[arg(long, value_name = "BOX", value_parser = args::stock, allow_hyphen_values = true)]
    pub stock: Option<Stock>,
    /// Where the image goes on the stock: centre, lower-left, lower-right, upper-left,
    /// upper-right.
    #[arg(long, value_name = "ANCHOR", value_parser = args::anchor, default_value = "centre")]
    pub anchor: Anchor,
    /// Height of the surface's highest point, mm (default: the stock top).
    #[arg(long, value_name = "Z", value_parser = args::finite, allow_hyphen_values = true)]
    pub top: Option<f64>,
    /// Missed pixels: floor (cut down to 1 mm above the stock bottom), floor:Z, or keep.
    #[arg(long, value_name = "MODE", value_parser = args::miss, default_value = "floor")]
    pub miss: Miss,
    /// Cutting mask: 8-bit grey or RGB PNG of the depth-map's size, non-zero = cut.
    #[arg(long, value_name = "PNG")]
    pub mask: Option<PathBuf>,
    /// Mill only a filled defect and MARGIN mm beyond it (default 5): the mould of a
    /// depth-map written by `isomill fill`, cropped to that region.
    #[arg(long, value_name = "defect[:MARGIN]", conflicts_with = "mask")]
    pub region: Option<RegionSpec>,
    /// Mill the counter-form: the surface mirrored in depth about the stock top.
    #[arg(long)]
    pub negative: bool,
    /// Flute length of the tools, mm (default 3 × diameter): no pass cuts deeper below the
    /// stock top.
    #[arg(long, value_name = "MM", value_parser = args::positive, allow_hyphen_values = true)]
    pub flute: Option<f64>,
    /// Cutting feed, mm/min.
    #[arg(long, value_name = "MM/MIN", value_parser = args::positive, allow_hyphen_values = true)]
    pub feed: Option<f64>,
    /// Plunge feed, mm/min.
    #[arg(long, value_name = "MM/MIN", value_parser = args::positive, allow_hyphen_values = true)]
    pub plunge: Option<f64>,
    /// Spindle speed.
    #[arg(long, value_name = "N", value_parser = args::positive, allow_hyphen_values = true)]
    pub rpm: Option<f64>,
    /// With roughing by another tool: one program with an M0 pause, or two files.
    #[arg(long, value_name = "MODE", value_parser = args::tool_change, default_value = "pause")]
    pub tool_change: ToolChange,
    /// Machine travel ($130,$131,$132), mm: the program must stay within −travel … 0.
    #[arg(long, value_name = "X,Y,Z", value_parser = args::positive_xyz)]
    pub travel: Option<[f64; 3]>,
    /// Output G-code (`JOB.nc`; with separate tool changes `JOB.rough.nc`, `JOB.finish.nc`).
    #[arg(long, value_name = "JOB.nc")]
    pub out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The tolerance and simplification share that give scallop target `scallop`: with a given
/// tolerance the share is what is left; otherwise the smallest tolerance with the default
/// share whose quantum is consistent.
pub fn split_for_scallop(scallop: f64, tolerance: Option<f64>) -> anyhow::Result<(f64, f64)> {
    let decimals = |t: f64| {
        let mut d = 0;
        while 10f64.powi(-d) > t / 2.0 && d < 6 {
            d += 1;
        }
        d
    };
    match tolerance {
        Some(t) => {
            let q = 10f64.powi(-decimals(t));
            let share = (t - scallop - q) / t;
            if !(0.0..0.9).contains(&share) {
                bail!(
                    "--scallop {scallop} does not fit in --tolerance {t}: the scallop plus the \
                     Z quantum {q} must be between 10 % of the tolerance and all of it"
                );
            }
            Ok((t, share))
        }
        None => {
            let share = 0.25;
            Ok((
                crate::toolpath::tolerance_for_scallop(scallop, share),
                share,
            ))
        }
    }
}

/// Reads a cutting mask PNG (8-bit grey, grey+alpha, RGB or RGBA; non-zero = cut).
pub fn read_mask(path: &Path, width: usize, height: usize) -> anyhow::Result<Mask> {
    let data = crate::image::read_mask_png(path, width, height)
        .map_err(|m| anyhow::anyhow!("--mask {}: {m}", path.display()))?;
    Ok(Mask {
        width,
        height,
        data,
    })
}

/// The retract clearance above the stock that the planner's default safe Z keeps, mm.
const CLEARANCE_MM: f64 = 5.0;

/// The default stock inside a machine's travel (GRBL machine space, homed at the positive
/// end of every axis): the size of [`crate::toolpath::default_stock`], at the travel's upper corner in X and
/// Y, its top the retract clearance below the top of the Z travel.
fn stock_in_travel(size: [f64; 3], env: &MachineEnvelope) -> anyhow::Result<Stock> {
    let top = env.max[2] - CLEARANCE_MM;
    Ok(Stock::new(
        [env.max[0] - size[0], env.max[1] - size[1], top - size[2]],
        [env.max[0], env.max[1], top],
    )?)
}

/// Maps the flags onto settings for `dm`.
pub fn settings(args: &ToolpathArgs, dm: &DepthMap) -> anyhow::Result<ToolpathSettings> {
    let envelope = args.travel.map(|t| MachineEnvelope::from_grbl(t, [0.0; 3]));
    let stock = match (args.stock, &envelope) {
        (Some(s), _) => s,
        (None, None) => crate::toolpath::default_stock(dm)?,
        (None, Some(env)) => {
            let d = crate::toolpath::default_stock(dm)?;
            stock_in_travel([0, 1, 2].map(|a| d.max[a] - d.min[a]), env)?
        }
    };
    let mut tool = Tool::new(args.tool);
    if let Some(v) = args.feed {
        tool.feed = v;
    }
    if let Some(v) = args.plunge {
        tool.plunge = v;
    }
    if let Some(v) = args.rpm {
        tool.spindle = v;
    }
    if let Some(v) = args.flute {
        tool.flute_length = v;
    }
    let mut s = ToolpathSettings::new(stock, tool.clone());
    s.placement = PlacementMode::Auto {
        anchor: args.anchor,
        top: args.top,
    };
    s.miss = args.miss;
    s.direction = args.direction;
    s.tool_change = args.tool_change;
    match (args.scallop, args.tolerance) {
        (Some(sc), t) => {
            let (t, share) = split_for_scallop(sc, t)?;
            s.tolerance = t;
            s.simplify_share = share;
        }
        (None, Some(t)) => s.tolerance = t,
        (None, None) => {}
    }
    if let Some(v) = args.stepover {
        s.stepover = Stepover::Given(v);
    }
    if let Some(r) = &args.rough {
        let mut rt = Tool::new(r.shape);
        rt.feed = tool.feed;
        rt.plunge = tool.plunge;
        rt.spindle = tool.spindle;
        if let Some(v) = args.flute {
            rt.flute_length = v;
        }
        s.rough = Some(RoughSettings {
            tool: rt,
            stepdown: r.stepdown,
            allowance: r.allowance,
            stepover: r.stepover,
        });
    }
    if let Some(env) = envelope {
        s.machine.envelope = env;
    }
    if let Some(p) = &args.mask {
        s.mask = Some(read_mask(p, dm.width, dm.height)?);
    }
    s.scallop_required = true;
    if args.tolerance.is_none() && args.scallop.is_none() {
        // The default tolerance, or the smallest one this pixel size can meet.
        let met = met_tolerance(dm, &s).map_err(|e| refusal(e, args, &s))?;
        s.tolerance = s.tolerance.max(met);
    }
    Ok(s)
}

/// The depth-map to mill: the file, or with `--region` its filled defect and margin (and
/// the region's mask), mirrored with `--negative`.
pub fn milled_map(args: &ToolpathArgs) -> anyhow::Result<(DepthMap, Option<Mask>)> {
    let (dm, extras) = DepthMap::read_exr_with(&args.depth)
        .with_context(|| format!("reading the depth-map {}", args.depth.display()))?;
    let (dm, mask) = match args.region {
        Some(spec) => {
            let (m, mask) = mould::region_map(&dm, &extras, spec)
                .with_context(|| format!("{}", args.depth.display()))?;
            (m, Some(mask))
        }
        None => (dm, None),
    };
    Ok((
        if args.negative {
            mould::negative(&dm)
        } else {
            dm
        },
        mask,
    ))
}

/// Refuses a depth-map with nothing to cut: no hit, or only entry caps (flat faces of the
/// volume where the rays started inside material, not the surface).
pub fn check_has_surface(dm: &DepthMap, path: &Path) -> anyhow::Result<()> {
    if let Some(why) = super::render::empty_surface_warning(dm) {
        bail!(
            "{}: nothing to cut: {why}; render it again before planning",
            path.display()
        );
    }
    Ok(())
}

/// Leaves the entry caps uncut: they are where the scan was cut through material, not the
/// surface, so they go outside the cutting mask (the stock top is kept there).
pub fn mask_out_caps(s: &mut ToolpathSettings, dm: &DepthMap) {
    if dm.caps() == 0 {
        return;
    }
    let mask = s.mask.get_or_insert_with(|| Mask {
        width: dm.width,
        height: dm.height,
        data: vec![true; dm.width * dm.height],
    });
    for (i, cut) in mask.data.iter_mut().enumerate() {
        *cut &= !dm.is_cap(i);
    }
}

/// A planner refusal with the flag that fixes it and a value that would pass.
fn refusal(e: ToolpathError, args: &ToolpathArgs, s: &ToolpathSettings) -> anyhow::Error {
    let r4 = |v: f64| (v * 1e4).ceil() / 1e4;
    let fix = match &e {
        ToolpathError::FluteTooShort { needed, .. } => {
            format!("pass --flute {needed} (or longer)")
        }
        ToolpathError::ToolTooBig { diameter, .. } => format!(
            "pass a --stock at least {diameter} mm wide in X and Y, or a smaller tool \
             (--tool, --rough)"
        ),
        ToolpathError::ScallopNotMet {
            predicted, needed, ..
        } => match args.scallop {
            Some(_) => format!(
                "pass --scallop {} (or more), or a --tolerance of at least {}",
                r4(*predicted),
                r4(*needed)
            ),
            None => format!("pass --tolerance {} (or more)", r4(*needed)),
        },
        ToolpathError::StockOutsideTravel { size, .. } => {
            let env = &s.machine.envelope;
            let travel = format!(
                "--travel {},{},{} (or more)",
                size[0].ceil(),
                size[1].ceil(),
                (size[2] + CLEARANCE_MM).ceil()
            );
            match stock_in_travel(*size, env) {
                Ok(st) if (0..3).all(|a| st.min[a] >= env.min[a]) => format!(
                    "pass --stock {} (the same size inside the travel), or {travel}",
                    stock_flag(&st)
                ),
                _ => format!("pass {travel}"),
            }
        }
        ToolpathError::SurfaceOutsideStock { axis, lo, hi, .. } => {
            let mut st = s.stock;
            let a = "XYZ".find(*axis).unwrap_or(2);
            // A millimetre under the surface's lowest point, or beyond its extent.
            st.min[a] = st.min[a].min(if a == 2 { lo - 1.0 } else { *lo }.floor());
            if a < 2 {
                st.max[a] = st.max[a].max(hi.ceil());
            }
            format!("pass --stock {} (or a larger one)", stock_flag(&st))
        }
        ToolpathError::OutOfBounds { limit, .. } if *limit == "machine travel" => {
            "pass a --travel that holds the program, or move the --stock".to_string()
        }
        ToolpathError::MaskSize { depthmap, .. } => {
            format!("pass a --mask of {}×{} pixels", depthmap.0, depthmap.1)
        }
        _ => return anyhow::Error::new(e),
    };
    anyhow::anyhow!("{e}: {fix}")
}

/// `X0,Y0,Z0:X1,Y1,Z1` of a stock, as `--stock` takes it.
fn stock_flag(st: &Stock) -> String {
    let corner = |c: &[f64; 3]| {
        c.map(|x| format!("{}", (x * 1e3).round() / 1e3 + 0.0))
            .join(",")
    };
    format!("{}:{}", corner(&st.min), corner(&st.max))
}

/// Reads, plans and writes; returns the program (for callers that go on).
pub fn plan_file(args: &ToolpathArgs) -> anyhow::Result<(Program, Vec<PathBuf>)> {
    plan_file_with_progress(args, &Progress::new())
}

/// [`plan_file`], telling `progress` what is being done so the terminal is never silent.
pub fn plan_file_with_progress(
    args: &ToolpathArgs,
    progress: &Progress,
) -> anyhow::Result<(Program, Vec<PathBuf>)> {
    args::check_output("--out", &args.out, &["nc"], "GRBL G-code (JOB.nc)")?;
    progress.stage(format!("reading {}", args.depth.display()));
    let (dm, region) = milled_map(args)?;
    check_has_surface(&dm, &args.depth)?;
    let mut s = settings(args, &dm)?;
    if region.is_some() {
        s.mask = region;
    }
    mask_out_caps(&mut s, &dm);
    progress.stage(format!(
        "planning {} ({}x{} px)",
        args.depth.display(),
        dm.width,
        dm.height
    ));
    let prog = plan(&dm, &s)
        .map_err(|e| refusal(e, args, &s))
        .with_context(|| format!("planning {}", args.depth.display()))?;
    progress.stage(format!("writing {}", args.out.display()));
    let base = args.out.with_extension("");
    let written = prog
        .write_files(&base)
        .with_context(|| format!("writing {}", args.out.display()))?;
    progress.finish();
    Ok((prog, written))
}

pub fn run(args: ToolpathArgs) -> anyhow::Result<()> {
    let (prog, written) = plan_file(&args)?;
    let s = &prog.summary;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(s)?);
        return Ok(());
    }
    let p = &s.placement;
    for w in &written {
        outln!("wrote {}", w.display());
    }
    outln!(
        "placement: x0 {:.4} y0 {:.4} z0 {:.4} scale {}",
        p.x0,
        p.y0,
        p.z0,
        p.scale
    );
    outln!(
        "{} lines, {} bytes, estimated run time {}",
        s.lines,
        s.bytes,
        hms(s.estimated_seconds)
    );
    outln!(
        "bounds: X {:.3} … {:.3}, Y {:.3} … {:.3}, Z {:.3} … {:.3}",
        s.bounds.min[0],
        s.bounds.max[0],
        s.bounds.min[1],
        s.bounds.max[1],
        s.bounds.min[2],
        s.bounds.max[2]
    );
    if args.tolerance.is_none() && args.scallop.is_none() {
        let default = ToolpathSettings::new(s.stock, Tool::new(args.tool)).tolerance;
        if s.budget.tolerance > default {
            outln!(
                "tolerance {:.4} mm instead of the default {default} mm: the lines of this \
                 tool cannot be closer than a pixel (--tolerance, --scallop)",
                s.budget.tolerance
            );
        }
    }
    outln!(
        "predicted scallop {:.4} mm (target {:.4} mm{}), tolerance {:.4} mm",
        s.predicted_scallop,
        s.budget.scallop_target,
        if s.scallop_within_budget {
            ""
        } else {
            ", NOT MET: the stepover is limited by the pixel or given"
        },
        s.budget.tolerance
    );
    let b = &s.budget;
    {
        outln!(
            "budget: scallop {:.4} + simplification {:.4} + CL {:.4} + rounding {:.4} mm; \
             {} exact CL samples, largest move lift {:.4} mm{}",
            b.scallop_target,
            b.simplify,
            b.cl_eps,
            b.quantum,
            b.cl_samples,
            b.cl_max_lift,
            if b.cl_max_forced_lift > 0.0 {
                format!(" (beyond the CL share: {:.4} mm)", b.cl_max_forced_lift)
            } else {
                String::new()
            }
        );
    }
    Ok(())
}

/// `1h02m03s`-style duration.
pub fn hms(sec: f64) -> String {
    let t = sec.max(0.0).round() as u64;
    let (h, m, s) = (t / 3600, t / 60 % 60, t % 60);
    if h > 0 {
        format!("{h}h{m:02}m{s:02}s")
    } else if m > 0 {
        format!("{m}m{s:02}s")
    } else {
        format!("{:.1}s", sec.max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn parse(extra: &[&str]) -> Result<ToolpathArgs, clap::Error> {
        let mut v = vec!["isomill", "toolpath", "d.exr", "--out", "j.nc"];
        v.extend_from_slice(extra);
        match Cli::try_parse_from(v)?.command {
            Command::Toolpath(a) => Ok(*a),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn parses_every_flag() {
        let a = parse(&[
            "--tool",
            "ball:6",
            "--rough",
            "bull:6,1,step=1.5,leave=0.2",
            "--scallop",
            "0.01",
            "--stepover",
            "0.5",
            "--direction",
            "xy",
            "--tolerance",
            "0.05",
            "--stock",
            "0,0,-20:50,40,0",
            "--anchor",
            "lower-left",
            "--top",
            "-1",
            "--miss",
            "floor:-15",
            "--feed",
            "1200",
            "--plunge",
            "200",
            "--rpm",
            "12000",
            "--tool-change",
            "separate",
            "--travel",
            "300,200,80",
            "--json",
        ])
        .unwrap();
        assert_eq!(a.tool, ToolShape::Ball { d: 6.0 });
        let r = a.rough.unwrap();
        assert_eq!(r.shape, ToolShape::Bull { d: 6.0, r: 1.0 });
        assert_eq!((r.stepdown, r.allowance, r.stepover), (1.5, 0.2, None));
        assert_eq!(
            (a.scallop, a.stepover, a.tolerance),
            (Some(0.01), Some(0.5), Some(0.05))
        );
        assert_eq!(a.direction, Direction::Both { contact_deg: 45.0 });
        assert_eq!(a.stock.unwrap().min, [0.0, 0.0, -20.0]);
        assert_eq!((a.anchor, a.top), (Anchor::LowerLeft, Some(-1.0)));
        assert_eq!(a.miss, Miss::Floor(Some(-15.0)));
        assert_eq!(
            (a.feed, a.plunge, a.rpm),
            (Some(1200.0), Some(200.0), Some(12000.0))
        );
        assert_eq!(a.tool_change, ToolChange::Separate);
        assert_eq!(a.travel, Some([300.0, 200.0, 80.0]));
        assert!(a.json);
        let a = parse(&["--tool", "flat:3"]).unwrap();
        assert_eq!(
            (a.direction, a.anchor, a.miss, a.tool_change),
            (
                Direction::X,
                Anchor::Centre,
                Miss::Floor(None),
                ToolChange::Pause
            )
        );
        assert!(a.rough.is_none() && a.stock.is_none());
    }

    #[test]
    fn a_bad_value_names_its_flag() {
        let cases: &[(&str, &str)] = &[
            ("--tool", "cone:3"),
            ("--tool", "ball:-1"),
            ("--rough", "flat:6,step=0"),
            ("--rough", "flat:6,depth=2"),
            ("--rough", "flat:x"),
            ("--scallop", "0"),
            ("--stepover", "nan"),
            ("--direction", "z"),
            ("--tolerance", "-1"),
            ("--stock", "0,0,0:1,1"),
            ("--anchor", "middle"),
            ("--top", "inf"),
            ("--miss", "drop"),
            ("--feed", "fast"),
            ("--plunge", "0"),
            ("--rpm", "-5"),
            ("--flute", "0"),
            ("--tool-change", "auto"),
            ("--travel", "300,200"),
        ];
        for (flag, value) in cases {
            let mut v = vec![*flag, *value];
            if *flag != "--tool" {
                v.extend(["--tool", "ball:6"]);
            }
            let e = parse(&v).unwrap_err().to_string();
            assert!(e.contains(flag), "{flag} {value}: {e}");
        }
        let e = parse(&[]).unwrap_err().to_string();
        assert!(e.contains("--tool"), "{e}");
    }

    #[test]
    fn scallop_split() {
        // Alone: the smallest consistent tolerance with a quarter for simplification.
        let (t, share) = split_for_scallop(0.02, None).unwrap();
        assert!((t - 0.04).abs() < 1e-12 && share == 0.25);
        // With a tolerance: scallop + quantum + share·t = t.
        let (t, share) = split_for_scallop(0.02, Some(0.05)).unwrap();
        assert!((t * (1.0 - share) - 0.03).abs() < 1e-12);
        let e = split_for_scallop(0.05, Some(0.04)).unwrap_err().to_string();
        assert!(e.contains("--scallop") && e.contains("--tolerance"), "{e}");
    }

    #[test]
    fn mask_reading_checks_size_and_format() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.png");
        crate::image::write_png_gray8(&p, 3, 2, &[0, 1, 0, 255, 0, 0]).unwrap();
        let m = read_mask(&p, 3, 2).unwrap();
        assert_eq!(m.data, [false, true, false, true, false, false]);
        let e = format!("{:#}", read_mask(&p, 4, 2).unwrap_err());
        assert!(
            e.contains("m.png") && e.contains("3×2") && e.contains("4×2"),
            "{e}"
        );
        let q = dir.path().join("c.png");
        crate::image::write_png_rgb8(&q, 2, 1, &[0, 0, 0, 0, 9, 0]).unwrap();
        assert_eq!(read_mask(&q, 2, 1).unwrap().data, [false, true]);
        std::fs::write(dir.path().join("bad.png"), b"nope").unwrap();
        let e = format!(
            "{:#}",
            read_mask(&dir.path().join("bad.png"), 2, 1).unwrap_err()
        );
        assert!(e.contains("bad.png"), "{e}");
    }
}
