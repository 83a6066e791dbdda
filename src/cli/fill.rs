//! `isomill fill`: a defect in a depth-map filled from its rim (the prosthesis surface).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;

use crate::depthmap::DepthMap;
use crate::fill::{self, defect, picture, DefectSpec, FillReport, FillSettings, Method, Smoothing};

#[derive(Debug, clap::Args)]
pub struct FillArgs {
    /// The bone's depth-map (OpenEXR from `isomill render`).
    pub depth: PathBuf,
    /// The defect: circle:X,Y,R or polygon:X,Y;X,Y;… in image-plane mm (column × pixel,
    /// row × pixel from the top-left pixel's centre), or a mask PNG of the map's size.
    #[arg(long, value_name = "SPEC", value_parser = parse_spec, allow_hyphen_values = true)]
    pub defect: DefectSpec,
    /// Output depth-map (OpenEXR), the defect filled.
    #[arg(long, value_name = "FILLED.exr")]
    pub out: PathBuf,
    /// Width of the support ring around the defect, mm.
    #[arg(long, value_name = "MM", default_value_t = 10.0, value_parser = positive)]
    pub support: f64,
    /// Fit: tps (thin-plate spline on the block-averaged ring) or grid (discrete
    /// thin-plate problem on the pixels).
    #[arg(long, value_name = "METHOD", default_value = "tps")]
    pub method: Method,
    /// TPS regularisation λ, mm² (0: through the ring's block means), or auto: as much as
    /// the ring's estimated noise (none for a clean rim).
    #[arg(long, value_name = "S|auto", default_value = "auto")]
    pub smoothing: Smoothing,
    /// Most TPS samples (the ring is block-averaged down to this many).
    #[arg(long, value_name = "N", default_value_t = fill::DEFAULT_MAX_POINTS)]
    pub max_points: usize,
    /// Also write the bone with the defect and support overlaid (PNG) and the filled
    /// surface beside it (NAME.filled.png).
    #[arg(long, value_name = "PNG")]
    pub shade: Option<PathBuf>,
    /// Fill a defect that touches the image edge (no rim on that side).
    #[arg(long)]
    pub allow_open: bool,
    /// Print the fit report as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_spec(s: &str) -> Result<DefectSpec, String> {
    s.parse().map_err(|e: fill::FillError| e.to_string())
}

fn positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("`{s}` is not a positive number")),
    }
}

impl FillArgs {
    pub fn settings(&self) -> FillSettings {
        FillSettings {
            support_mm: self.support,
            method: self.method,
            smoothing: self.smoothing,
            max_points: self.max_points,
            allow_open: self.allow_open,
        }
    }
}

/// Reads, fills and writes `out` (with `--shade`, the pictures too); the report and the
/// seconds the fit took.
pub fn fill_file(args: &FillArgs) -> anyhow::Result<(FillReport, f64)> {
    let dm = DepthMap::read_exr(&args.depth)
        .with_context(|| format!("reading the depth-map {}", args.depth.display()))?;
    let mask = defect::rasterise(&args.defect, dm.width, dm.height, dm.pixel_size)?;
    let s = args.settings();
    let t = Instant::now();
    let (filled, report) =
        fill::fill(&dm, &mask, &s).with_context(|| format!("filling {}", args.depth.display()))?;
    let seconds = t.elapsed().as_secs_f64();
    filled
        .write_exr_with(&fill::extras(&report, &mask, Some(&args.defect)), &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(png) = &args.shade {
        let ring = fill::support_ring(&dm, &mask, s.support_mm);
        picture::write(&dm, &filled, &mask, &ring, png)
            .with_context(|| format!("writing {}", png.display()))?;
    }
    Ok((report, seconds))
}

pub fn run(args: FillArgs) -> anyhow::Result<()> {
    let (r, seconds) = fill_file(&args)?;
    if args.json {
        let mut v = serde_json::to_value(&r)?;
        v["seconds"] = seconds.into();
        outln!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    outln!("wrote {}", args.out.display());
    if let Some(png) = &args.shade {
        outln!(
            "wrote {} and {}",
            png.display(),
            picture::filled_path(png).display()
        );
    }
    outln!(
        "{}: {} defect pixels from {} ring pixels ({} mm), {} samples (block {} px), \
         smoothing λ {:.3e} (rim noise {:.4} mm), {:.3} s",
        r.method.name(),
        r.defect_pixels,
        r.ring_pixels,
        r.support_mm,
        r.fit_points,
        r.stride,
        r.smoothing,
        r.rim_noise_mm,
        seconds
    );
    outln!(
        "rim residual: RMS {:.4} mm, max {:.4} mm",
        r.rim_rms_mm,
        r.rim_max_mm
    );
    Ok(())
}
