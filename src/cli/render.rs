//! `isomill render`: volume in, depth-map (OpenEXR) and optionally a shaded PNG out.
//!
//! With `--json`, stdout carries exactly one JSON object (the run's figures and output
//! paths) and nothing else; otherwise a short summary goes to stderr. A progress bar is drawn
//! on stderr only when stderr is a terminal.

use std::path::PathBuf;

use anyhow::{bail, Context};
use glam::DVec3;

use super::args::{self, ImageSize};
use super::progress::Progress;
use crate::depthmap::DepthMap;
use crate::render::shade::{self, ShadeOptions, Shading, ZBufferParams};
use crate::render::{Interpolant, RenderSettings, RenderStats, Search};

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
    #[arg(long, value_name = "VALUE", value_parser = args::iso, allow_negative_numbers = true)]
    pub iso: f32,
    /// Interpolant: bspline (the paper's cubic B-spline, voxels as control points),
    /// bspline-prefiltered (cubic-reproducing), catmull-rom, mitchell, bc:B,C or trilinear.
    #[arg(long = "interp", value_name = "NAME", default_value = "bspline")]
    pub interpolant: Interpolant,
    /// Root tolerance along the ray, mm.
    #[arg(long, value_name = "MM", default_value = "0.001", value_parser = args::positive_mm, allow_negative_numbers = true)]
    pub tolerance: f64,
    /// Crossing search: exact, or fixed:MM (fixed steps then bisection).
    #[arg(long, value_name = "exact|fixed:MM", default_value = "exact")]
    pub search: Search,
    /// Output depth-map (OpenEXR).
    #[arg(long, value_name = "DEPTH.exr")]
    pub out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N", value_parser = args::threads)]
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
    #[arg(long, value_name = "DIR", default_value = "-z", value_parser = args::direction, allow_hyphen_values = true)]
    pub view: DVec3,
    /// Up direction of the image (default: chosen by the renderer for the view).
    #[arg(long, value_name = "DIR", value_parser = args::direction, allow_hyphen_values = true)]
    pub up: Option<DVec3>,
    /// Pixel size in mm (default: the smallest voxel spacing).
    #[arg(long, value_name = "MM", value_parser = args::positive_mm, allow_negative_numbers = true)]
    pub pixel: Option<f64>,
    /// Image size in pixels, WxH (default: fits the volume).
    #[arg(long, value_name = "WxH", value_parser = args::size)]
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
    #[arg(long, value_name = "DIR", value_parser = args::direction, allow_hyphen_values = true)]
    pub light: Option<DVec3>,
    /// Ambient light in [0, 1].
    #[arg(long, value_name = "A", default_value = "0.1", value_parser = args::unit_interval)]
    pub ambient: f64,
    /// z-buffer shading: one-sided angles steeper than this cross a discontinuity (degrees).
    #[arg(long, value_name = "DEG", default_value = "65", value_parser = args::theta_max)]
    pub theta_max: f64,
    /// z-buffer shading: angle jumps below this count as smooth (degrees).
    #[arg(long, value_name = "DEG", default_value = "20", value_parser = args::delta_theta_max)]
    pub delta_theta_max: f64,
}

/// Checks that need more than one flag, and the output paths.
fn check_combination(args: &RenderArgs) -> anyhow::Result<()> {
    args::check_output("--out", &args.out, &["exr"], "an OpenEXR depth-map")?;
    if let Some(png) = &args.shade.png {
        args::check_output("--shade", png, &["png"], "a PNG image")?;
    }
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

fn rays_per_second(stats: &RenderStats) -> Option<f64> {
    (stats.seconds > 0.0).then(|| stats.rays as f64 / stats.seconds)
}

/// Refuses an iso-value the volume (after `--roi`) cannot cross: above its largest value
/// no ray hits, and at or below its smallest every ray "hits" where it enters the volume, a
/// flat cap rather than a surface.
fn check_iso(iso: f32, volume: &crate::volume::Volume, roi: bool) -> anyhow::Result<()> {
    let (lo, hi) = volume.value_range();
    if iso > lo && iso <= hi {
        return Ok(());
    }
    let whose = if roi {
        "the --roi box's values"
    } else {
        "the volume's values"
    };
    let what = if iso > hi {
        "no ray would hit"
    } else {
        "every ray would start inside material, giving a flat cap at the volume's face"
    };
    bail!(
        "--iso {iso}: outside {whose}, which run from {lo} to {hi}, so {what}; choose a value \
         in between (`isomill info` suggests one)"
    )
}

/// The warning for a depth-map that holds no surface, or `None` when it does.
pub fn empty_surface_warning(map: &DepthMap) -> Option<String> {
    let (hits, caps) = (map.hits(), map.caps());
    if hits == 0 {
        Some(format!(
            "no hit: no ray met the surface at iso {}, so the depth-map is empty (try another --iso, \
             --view or --roi)",
            map.iso
        ))
    } else if caps == hits {
        Some(format!(
            "every hit ({hits}) is an entry cap at the volume's face, not the surface at iso \
             {}: the rays start inside material (try a higher --iso or another --view)",
            map.iso
        ))
    } else {
        None
    }
}

pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    check_combination(&args)?;
    let settings = args.settings();
    let shade_opts = args.shade_options();
    let progress = Progress::new();

    let opts = crate::volume::limits::LoadOptions {
        series: args.series.as_deref(),
        max_voxels: args
            .max_voxels
            .unwrap_or_else(crate::volume::limits::default_max_voxels),
        ..Default::default()
    };
    progress.stage(format!("loading {}", args.volume.display()));
    let volume = crate::volume::io::load_opts(&args.volume, &opts).context("loading the volume")?;
    // The crop comes first, so nothing after it pays for the whole scan.
    let volume = crate::volume::crop::apply_roi(volume, args.roi).context("--roi")?;
    check_iso(args.iso, &volume, args.roi.is_some())?;

    match crate::render::camera::Camera::new(&volume, &settings) {
        Ok(cam) => progress.counted(
            "rendering (coefficients, then rays)",
            (cam.width * cam.height) as u64,
            "rays",
        ),
        Err(_) => progress.stage("rendering"),
    }
    let report = |n: u64| progress.set(n);
    let (map, stats) =
        crate::render::render(&volume, &settings, Some(&report)).context("rendering")?;

    let summary = write_outputs(&args, &shade_opts, &map, &stats, &progress)?;
    progress.finish();
    if let Some(w) = empty_surface_warning(&map) {
        eprintln!("warning: {w}");
    } else if map.caps() > 0 {
        eprintln!(
            "note: {} of {} hits are entry caps at the volume's face (rays that start inside \
             material); they are flagged in the depth-map and `toolpath` leaves them uncut",
            map.caps(),
            map.hits()
        );
    }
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
    progress: &Progress,
) -> anyhow::Result<serde_json::Value> {
    progress.counted(format!("writing {}", args.out.display()), 100, "%");
    map.write_exr_with_progress(&args.out, &mut |f| progress.set((f * 100.0) as u64))
        .context("writing the depth-map (--out)")?;
    if let Some(png) = &args.shade.png {
        progress.stage(format!("shading {}", png.display()));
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
        "caps": map.caps(),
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
            cap: Vec::new(),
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
        let v = write_outputs(&a, &a.shade_options(), &map, &stats, &Progress::new()).unwrap();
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
