//! `isomill render`: volume in, depth-map (OpenEXR) and optionally a shaded PNG out.
//!
//! With `--json`, stdout carries exactly one JSON object (the run's figures and output
//! paths) and nothing else; otherwise a short summary goes to stderr. A progress bar is drawn
//! on stderr only when stderr is a terminal.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};
use glam::DVec3;

use crate::depthmap::DepthMap;
use crate::render::shade::{self, ShadeOptions, Shading, ZBufferParams};
use crate::render::{Interpolant, RenderSettings, RenderStats, Search};

/// Largest accepted image side and pixel count: beyond these the maps would not fit in memory
/// on ordinary machines, and a clear refusal beats an allocation failure.
const MAX_SIDE: usize = 65_536;
const MAX_PIXELS: usize = 1 << 28;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSize {
    pub width: usize,
    pub height: usize,
}

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Volume: .nrrd, .nhdr, .mha, .mhd, .nii, .nii.gz, or a folder holding a DICOM series.
    pub volume: PathBuf,
    /// The DICOM series to read when the folder holds several.
    #[arg(long, value_name = "UID")]
    pub series: Option<String>,
    /// Refuse volumes of more voxels than this (default: sized to the machine's memory,
    /// see `volume::limits`).
    #[arg(long, value_name = "N")]
    pub max_voxels: Option<u64>,
    /// Region of interest in world mm: the volume is cropped to it before anything else.
    #[arg(long, value_name = "X0,Y0,Z0:X1,Y1,Z1", allow_hyphen_values = true,
          value_parser = crate::volume::crop::parse_roi)]
    pub roi: Option<(DVec3, DVec3)>,
    /// Iso-value of the surface, in the volume's units (e.g. HU).
    #[arg(long, value_name = "VALUE", value_parser = parse_iso, allow_negative_numbers = true)]
    pub iso: f32,
    /// Interpolant: bspline (the paper's cubic B-spline, voxels as control points),
    /// bspline-prefiltered (cubic-reproducing), catmull-rom, mitchell, bc:B,C or trilinear.
    #[arg(long = "interp", value_name = "NAME", default_value = "bspline")]
    pub interpolant: Interpolant,
    /// Root tolerance along the ray, mm.
    #[arg(long, value_name = "MM", default_value = "0.001", value_parser = parse_positive_mm, allow_negative_numbers = true)]
    pub tolerance: f64,
    /// Crossing search: exact, or fixed:MM (fixed steps then bisection).
    #[arg(long, value_name = "exact|fixed:MM", default_value = "exact")]
    pub search: Search,
    /// Output depth-map (OpenEXR).
    #[arg(long, value_name = "DEPTH.exr")]
    pub out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N", value_parser = parse_threads)]
    pub threads: Option<usize>,
    /// Print one JSON object with the figures on stdout.
    #[arg(long)]
    pub json: bool,
    // Boxed groups keep `cli::Command` small (clippy::large_enum_variant). They come last
    // because a group's help heading carries over to the flags after it.
    #[command(flatten)]
    pub camera: Box<CameraArgs>,
    #[command(flatten)]
    pub shade: Box<ShadeArgs>,
}

#[derive(Debug, clap::Args)]
#[command(next_help_heading = "Camera")]
pub struct CameraArgs {
    /// Ray direction: +x -x +y -y +z -z, x (= +x), or a,b,c.
    #[arg(long, value_name = "DIR", default_value = "-z", value_parser = parse_dir, allow_hyphen_values = true)]
    pub view: DVec3,
    /// Up direction of the image (default: chosen by the renderer for the view).
    #[arg(long, value_name = "DIR", value_parser = parse_dir, allow_hyphen_values = true)]
    pub up: Option<DVec3>,
    /// Pixel size in mm (default: the smallest voxel spacing).
    #[arg(long, value_name = "MM", value_parser = parse_positive_mm, allow_negative_numbers = true)]
    pub pixel: Option<f64>,
    /// Image size in pixels, WxH (default: fits the volume).
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    pub size: Option<ImageSize>,
}

#[derive(Debug, clap::Args)]
#[command(next_help_heading = "Shaded image")]
pub struct ShadeArgs {
    /// Also write a shaded 8-bit grey PNG here.
    #[arg(long = "shade", value_name = "PNG")]
    pub png: Option<PathBuf>,
    /// Shading of the PNG: gradient (analytic normals), zbuffer (depths, the paper's
    /// discontinuity handling), zbuffer-isomill (depths, isomill's variant of it) or
    /// zbuffer-central (depths, plain central differences).
    #[arg(long, value_name = "NAME", default_value = "gradient")]
    pub shading: Shading,
    /// Direction towards the light (default: towards the viewer).
    #[arg(long, value_name = "DIR", value_parser = parse_dir, allow_hyphen_values = true)]
    pub light: Option<DVec3>,
    /// Ambient light in [0, 1].
    #[arg(long, value_name = "A", default_value = "0.1", value_parser = parse_unit_interval)]
    pub ambient: f64,
    /// z-buffer shading: one-sided angles steeper than this cross a discontinuity (degrees).
    #[arg(long, value_name = "DEG", default_value = "65", value_parser = parse_theta_max)]
    pub theta_max: f64,
    /// z-buffer shading: angle jumps below this count as smooth (degrees).
    #[arg(long, value_name = "DEG", default_value = "20", value_parser = parse_delta_theta_max)]
    pub delta_theta_max: f64,
}

/// Parses `+x -x +y -y +z -z`, a bare axis (`x` = `+x`), or `a,b,c`; returns a unit vector.
/// The grammar lives in the renderer's camera module; the CLI only normalises.
pub fn parse_dir(s: &str) -> Result<DVec3, String> {
    crate::render::parse_direction(s).map(DVec3::normalize)
}

/// Parses `WxH` (both at least 1).
pub fn parse_size(s: &str) -> Result<ImageSize, String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}`: expected WxH, e.g. 640x480"))?;
    let side = |t: &str| {
        t.trim()
            .parse::<usize>()
            .ok()
            .filter(|&n| (1..=MAX_SIDE).contains(&n))
            .ok_or_else(|| {
                format!("`{s}`: `{t}` is not a whole number of pixels in 1..={MAX_SIDE}")
            })
    };
    let (width, height) = (side(w)?, side(h)?);
    if width * height > MAX_PIXELS {
        return Err(format!(
            "`{s}`: {} pixels is more than the {MAX_PIXELS} supported",
            width * height
        ));
    }
    Ok(ImageSize { width, height })
}

fn parse_number(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("`{s}` is not a finite number"))
}

pub fn parse_iso(s: &str) -> Result<f32, String> {
    let v = parse_number(s)?;
    if v.abs() > f32::MAX as f64 {
        return Err(format!("`{s}` is out of range"));
    }
    Ok(v as f32)
}

pub fn parse_positive_mm(s: &str) -> Result<f64, String> {
    let v = parse_number(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("`{s}`: must be a positive number of mm"))
    }
}

pub fn parse_unit_interval(s: &str) -> Result<f64, String> {
    let v = parse_number(s)?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("`{s}`: must lie in [0, 1]"))
    }
}

pub fn parse_theta_max(s: &str) -> Result<f64, String> {
    let v = parse_number(s)?;
    if v > 0.0 && v < 90.0 {
        Ok(v)
    } else {
        Err(format!("`{s}`: must lie strictly between 0 and 90 degrees"))
    }
}

pub fn parse_delta_theta_max(s: &str) -> Result<f64, String> {
    let v = parse_number(s)?;
    if v > 0.0 && v <= 180.0 {
        Ok(v)
    } else {
        Err(format!("`{s}`: must lie in (0, 180] degrees"))
    }
}

pub fn parse_threads(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "`{s}`: must be a whole number of threads, at least 1"
        )),
    }
}

/// Checks that need more than one flag.
fn check_combination(args: &RenderArgs) -> anyhow::Result<()> {
    if let Some(up) = args.camera.up {
        if args.camera.view.cross(up).length() < 1e-6 {
            bail!(
                "--up {up} is parallel to --view {}: it cannot orient the image",
                args.camera.view
            );
        }
    }
    if args.shade.png.as_deref() == Some(args.out.as_path()) {
        bail!(
            "--shade and --out name the same file {}",
            args.out.display()
        );
    }
    Ok(())
}

impl RenderArgs {
    pub fn settings(&self) -> RenderSettings {
        RenderSettings {
            iso: self.iso,
            view: self.camera.view,
            up: self.camera.up,
            pixel_mm: self.camera.pixel,
            size: self.camera.size.map(|s| [s.width, s.height]),
            interpolant: self.interpolant,
            tolerance_mm: self.tolerance,
            search: self.search,
            threads: self.threads,
        }
    }

    pub fn shade_options(&self) -> ShadeOptions {
        ShadeOptions {
            shading: self.shade.shading,
            light: self.shade.light,
            ambient: self.shade.ambient,
            zbuffer: ZBufferParams {
                theta_max_deg: self.shade.theta_max,
                delta_theta_max_deg: self.shade.delta_theta_max,
            },
        }
    }
}

/// A progress bar on stderr when it is a terminal; `None` otherwise (logs and pipes stay
/// clean).
fn progress_bar(size: Option<ImageSize>) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let (bar, template) = match size {
        Some(s) => (
            indicatif::ProgressBar::new((s.width * s.height) as u64),
            "{bar:40} {percent:>3}% {human_pos}/{human_len} rays, {per_sec}, eta {eta}",
        ),
        None => (
            indicatif::ProgressBar::no_length(),
            "{spinner} {human_pos} rays, {per_sec}, {elapsed}",
        ),
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar.enable_steady_tick(Duration::from_millis(200));
    Some(bar)
}

fn rays_per_second(stats: &RenderStats) -> Option<f64> {
    (stats.seconds > 0.0).then(|| stats.rays as f64 / stats.seconds)
}

pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    check_combination(&args)?;
    let settings = args.settings();
    let shade_opts = args.shade_options();

    let opts = crate::volume::limits::LoadOptions {
        series: args.series.as_deref(),
        max_voxels: args
            .max_voxels
            .unwrap_or_else(crate::volume::limits::default_max_voxels),
        ..Default::default()
    };
    let volume = crate::volume::io::load_opts(&args.volume, &opts).context("loading the volume")?;
    // The crop comes first, so nothing after it pays for the whole scan.
    let volume = crate::volume::crop::apply_roi(volume, args.roi).context("--roi")?;

    let bar = progress_bar(args.camera.size);
    let report = |n: u64| {
        if let Some(b) = &bar {
            b.set_position(n);
        }
    };
    let progress: Option<&(dyn Fn(u64) + Sync)> = bar.as_ref().map(|_| &report as _);
    let rendered = crate::render::render(&volume, &settings, progress);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let (map, stats) = rendered.context("rendering")?;

    let summary = write_outputs(&args, &shade_opts, &map, &stats)?;
    if args.json {
        outln!("{summary}");
    } else {
        eprintln!(
            "rendered {} x {} ({} rays, {} hits) in {:.3} s{} with {}, search {}",
            map.width,
            map.height,
            stats.rays,
            stats.hits,
            stats.seconds,
            rays_per_second(&stats).map_or(String::new(), |r| format!(" ({r:.0} rays/s)")),
            args.interpolant,
            args.search,
        );
        eprintln!("  depth-map: {}", args.out.display());
        if let Some(png) = &args.shade.png {
            eprintln!("  shaded ({}): {}", args.shade.shading, png.display());
        }
    }
    Ok(())
}

/// Writes the depth-map and the optional PNG; returns the run's JSON summary.
fn write_outputs(
    args: &RenderArgs,
    shade_opts: &ShadeOptions,
    map: &DepthMap,
    stats: &RenderStats,
) -> anyhow::Result<serde_json::Value> {
    map.write_exr(&args.out)
        .context("writing the depth-map (--out)")?;
    if let Some(png) = &args.shade.png {
        let write = || shade::write_shaded_png(map, shade_opts, png);
        match args.threads {
            Some(n) => rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .context("--threads: starting the thread pool")?
                .install(write),
            None => write(),
        }
        .context("writing the shaded image (--shade)")?;
    }
    Ok(serde_json::json!({
        "width": map.width,
        "height": map.height,
        "rays": stats.rays,
        "hits": stats.hits,
        "seconds": stats.seconds,
        "rays_per_second": rays_per_second(stats),
        "interpolant": args.interpolant.to_string(),
        "search": args.search.to_string(),
        "out": args.out.display().to_string(),
        "shade": args.shade.png.as_ref().map(|p| p.display().to_string()),
        "shading": args.shade.png.as_ref().map(|_| args.shade.shading.to_string()),
        "estimated_bytes": u64::try_from(stats.estimated_bytes).unwrap_or(u64::MAX),
        // Read once the outputs are written, so it covers the whole run.
        "peak_rss_bytes": crate::volume::limits::peak_rss_bytes(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn parse(extra: &[&str]) -> Result<RenderArgs, clap::Error> {
        let mut argv = vec![
            "isomill", "render", "ct.nrrd", "--iso", "300", "--out", "d.exr",
        ];
        argv.extend_from_slice(extra);
        Cli::try_parse_from(argv).map(|cli| match cli.command {
            Command::Render(a) => a,
            other => panic!("parsed as {other:?}"),
        })
    }

    fn parse_err(extra: &[&str]) -> String {
        parse(extra).unwrap_err().to_string()
    }

    #[test]
    fn directions() {
        assert_eq!(parse_dir("+x").unwrap(), DVec3::X);
        assert_eq!(parse_dir("-y").unwrap(), DVec3::NEG_Y);
        assert_eq!(parse_dir("z").unwrap(), DVec3::Z);
        assert_eq!(parse_dir("-Z").unwrap(), DVec3::NEG_Z);
        let v = parse_dir("1, 1, 0").unwrap();
        assert!((v - DVec3::new(1.0, 1.0, 0.0).normalize()).length() < 1e-15);
        assert!(parse_dir("0,0,0").unwrap_err().contains("zero"));
        assert!(parse_dir("1,2").is_err());
        assert!(parse_dir("1,nan,2").unwrap_err().contains("nan"));
        assert!(parse_dir("+w").is_err());
        assert!(parse_dir("").is_err());
    }

    #[test]
    fn sizes() {
        assert_eq!(
            parse_size("640x480").unwrap(),
            ImageSize {
                width: 640,
                height: 480
            }
        );
        assert_eq!(
            parse_size("3X2").unwrap(),
            ImageSize {
                width: 3,
                height: 2
            }
        );
        assert!(parse_size("640").is_err());
        assert!(parse_size("0x10").is_err());
        assert!(parse_size("10x-1").is_err());
        assert!(parse_size("65536x65536").unwrap_err().contains("more than"));
        assert!(parse_size("70000x1").is_err());
    }

    #[test]
    fn numbers() {
        assert_eq!(parse_positive_mm("0.25").unwrap(), 0.25);
        assert!(parse_positive_mm("0").is_err());
        assert!(parse_positive_mm("-1").is_err());
        assert!(parse_positive_mm("inf").is_err());
        assert!(parse_iso("1e40").is_err());
        assert_eq!(parse_iso("-500").unwrap(), -500.0);
        assert!(parse_threads("0").is_err());
        assert_eq!(parse_threads("4").unwrap(), 4);
        assert!(parse_theta_max("90").is_err());
        assert!(parse_delta_theta_max("0").is_err());
        assert!(parse_unit_interval("1.1").is_err());
    }

    #[test]
    fn hyphen_values_are_values() {
        let a = parse(&["--view", "-x", "--up", "-y", "--light", "-1,0,0"]).unwrap();
        assert_eq!(a.camera.view, DVec3::NEG_X);
        assert_eq!(a.camera.up, Some(DVec3::NEG_Y));
        assert_eq!(a.shade.light, Some(DVec3::NEG_X));
        let a = parse(&["--view=-z"]).unwrap();
        assert_eq!(a.camera.view, DVec3::NEG_Z);
        let cli = Cli::try_parse_from([
            "isomill", "render", "ct.nrrd", "--iso", "-500", "--out", "d.exr",
        ])
        .unwrap();
        let Command::Render(a) = cli.command else {
            panic!("not render")
        };
        assert_eq!(a.iso, -500.0);
    }

    #[test]
    fn defaults() {
        let a = parse(&[]).unwrap();
        let s = a.settings();
        assert_eq!(s.view, DVec3::NEG_Z);
        assert_eq!(s.up, None);
        assert_eq!(s.interpolant, Interpolant::BSpline);
        assert_eq!(s.search, Search::Exact);
        assert_eq!(s.tolerance_mm, 0.001);
        assert_eq!(s.iso, 300.0);
        assert_eq!(a.shade.shading, Shading::Gradient);
        assert_eq!(a.shade_options().zbuffer, ZBufferParams::default());
        assert!(!a.json);
    }

    #[test]
    fn all_flags() {
        let a = parse(&[
            "--view",
            "+y",
            "--up",
            "0,0,1",
            "--pixel",
            "0.2",
            "--size",
            "320x240",
            "--interp",
            "catmull-rom",
            "--tolerance",
            "0.01",
            "--search",
            "fixed:0.5",
            "--shade",
            "s.png",
            "--shading",
            "zbuffer",
            "--threads",
            "2",
            "--json",
            "--light",
            "1,1,1",
            "--theta-max",
            "60",
            "--delta-theta-max",
            "15",
            "--ambient",
            "0.2",
        ])
        .unwrap();
        let s = a.settings();
        assert_eq!(s.view, DVec3::Y);
        assert_eq!(s.up, Some(DVec3::Z));
        assert_eq!(s.pixel_mm, Some(0.2));
        assert_eq!(s.size, Some([320, 240]));
        assert_eq!(s.interpolant, Interpolant::CatmullRom);
        assert_eq!(s.search, Search::Fixed { step_mm: 0.5 });
        assert_eq!(s.threads, Some(2));
        let o = a.shade_options();
        assert_eq!(o.shading, Shading::ZBuffer);
        assert_eq!(o.zbuffer.theta_max_deg, 60.0);
        assert_eq!(o.zbuffer.delta_theta_max_deg, 15.0);
        assert_eq!(o.ambient, 0.2);
        assert!(a.json);
        check_combination(&a).unwrap();
    }

    #[test]
    fn bad_values_name_their_flag() {
        for (flag, value) in [
            ("--view", "sideways"),
            ("--up", "0,0,0"),
            ("--pixel", "-1"),
            ("--size", "big"),
            ("--interp", "cubic"),
            ("--tolerance", "0"),
            ("--search", "fixed:-2"),
            ("--shading", "phong"),
            ("--threads", "0"),
            ("--light", "up"),
            ("--theta-max", "95"),
            ("--delta-theta-max", "x"),
            ("--ambient", "2"),
        ] {
            let msg = parse_err(&[flag, value]);
            assert!(msg.contains(flag), "{flag} {value}: {msg}");
            assert!(msg.contains(value), "{flag} {value}: {msg}");
        }
        let msg = Cli::try_parse_from([
            "isomill", "render", "ct.nrrd", "--iso", "bone", "--out", "d.exr",
        ])
        .unwrap_err()
        .to_string();
        assert!(msg.contains("--iso"), "{msg}");
        let msg = Cli::try_parse_from(["isomill", "render", "ct.nrrd", "--iso", "300"])
            .unwrap_err()
            .to_string();
        assert!(msg.contains("--out"), "{msg}");
    }

    #[test]
    fn outputs_and_json_summary() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("d.exr");
        let png = dir.path().join("s.png");
        let (o, p) = (out.to_str().unwrap(), png.to_str().unwrap());
        let a = parse(&["--shade", p, "--shading", "zbuffer", "--threads", "1"]).unwrap();
        let a = RenderArgs {
            out: out.clone(),
            ..a
        };
        let map = DepthMap {
            width: 3,
            height: 2,
            z: vec![1.0, 1.5, f32::INFINITY, 1.0, 1.5, 2.0],
            normal: vec![[0.0, 0.0, 1.0]; 6],
            pixel_size: 0.5,
            origin: DVec3::ZERO,
            right: DVec3::X,
            down: DVec3::NEG_Y,
            view: DVec3::NEG_Z,
            iso: 300.0,
            interpolant: "bspline".into(),
            tolerance: 0.001,
        };
        let stats = RenderStats {
            rays: 6,
            hits: 5,
            seconds: 0.5,
            estimated_bytes: 1234,
        };
        let v = write_outputs(&a, &a.shade_options(), &map, &stats).unwrap();
        assert_eq!(v["width"], 3);
        assert_eq!(v["height"], 2);
        assert_eq!(v["rays"], 6);
        assert_eq!(v["hits"], 5);
        assert_eq!(v["rays_per_second"], 12.0);
        assert_eq!(v["interpolant"], "bspline");
        assert_eq!(v["search"], "exact");
        assert_eq!(v["estimated_bytes"], 1234);
        #[cfg(target_os = "linux")]
        assert!(v["peak_rss_bytes"].as_u64().unwrap() > 0);
        assert_eq!(v["out"], o);
        assert_eq!(v["shade"], p);
        assert_eq!(v["shading"], "zbuffer");
        assert_eq!(DepthMap::read_exr(&out).unwrap(), map);
        assert!(png.exists());
        // One line of JSON: what `--json` prints.
        assert!(!v.to_string().contains('\n'));
    }

    #[test]
    fn contradictory_flags_are_refused() {
        let a = parse(&["--view", "+z", "--up", "0,0,-2"]).unwrap();
        assert!(check_combination(&a)
            .unwrap_err()
            .to_string()
            .contains("--up"));
        let a = parse(&["--shade", "d.exr"]).unwrap();
        assert!(check_combination(&a)
            .unwrap_err()
            .to_string()
            .contains("--shade"));
    }
}
