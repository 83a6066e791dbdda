//! `isomill demo`: the main job on the built-in skull phantom, everything written to one
//! directory. [`run`] is the job, one stage after another, each taking what the ones before
//! it produced and announcing itself as it starts.
//!
//! The phantom: the skull at 0.8 mm isotropic voxels, scanner blur of 0.5 mm (sigma) and
//! light seeded noise (10 HU, seed 7), so the demo shows a CT-like surface and is the same on
//! every run. Rendered down −z with the B-spline and the exact search to 1 µm.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _};

use crate::depthmap::DepthMap;
use crate::render::{render, Interpolant, RenderSettings, RenderStats, Search};
use crate::volume::phantom::{build, Phantom, PhantomKind, PhantomSpec};

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output directory (created if missing).
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Instead: fill the skull phantom's hole and cut the prosthesis mould (Fig. 2).
    #[arg(long)]
    pub prosthesis: bool,
}

pub fn demo_spec() -> PhantomSpec {
    PhantomSpec {
        kind: PhantomKind::Skull,
        spacing: [0.8; 3],
        noise_hu: 10.0,
        blur_mm: 0.5,
        seed: 7,
    }
}

/// The demo's stages, in the order [`run`] runs them, with what each does (printed as it
/// starts, so the screen is never blank).
pub const STAGES: [(&str, &str); 7] = [
    (
        "phantom",
        "building the skull phantom (0.8 mm voxels, blur, seeded noise)",
    ),
    (
        "render",
        "ray-casting its depth-map (B-spline, exact search to 1 µm)",
    ),
    ("images", "writing depth.exr and the two shadings"),
    ("toolpath", "rendering the job's window and planning job.nc"),
    (
        "cut",
        "milling job.nc on the simulated mill through the daemon",
    ),
    ("verify", "comparing the cut with the depth-map"),
    ("charts", "running the quick render and toolpath benches"),
];

/// Prints stage `k`'s start line.
fn starting(k: usize) -> anyhow::Result<()> {
    let (name, what) = STAGES[k];
    outln!("[{}/{}] {name}: {what} …", k + 1, STAGES.len());
    Ok(())
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    if args.prosthesis {
        return super::demo_prosthesis::run(&args.out);
    }
    let out = args.out;
    std::fs::create_dir_all(&out)
        .with_context(|| format!("creating the output directory {}", out.display()))?;
    outln!(
        "isomill demo: a skull phantom from CT-like data to a verified simulated cut, into {}",
        out.display()
    );
    let mut summary = Vec::new();
    let t0 = Instant::now();

    starting(0)?;
    let phantom = stage_phantom(&mut summary);
    starting(1)?;
    let (depth, _stats) = stage_render(&phantom, &mut summary)?;
    starting(2)?;
    stage_images(&depth, &out, &mut summary)?;
    starting(3)?;
    let job = super::demo_job::stage_toolpath(&phantom, &out, &mut summary)?;
    starting(4)?;
    let cut = super::demo_job::stage_cut(&job, &out, &mut summary)?;
    starting(5)?;
    super::demo_job::stage_verify(&job, &cut, &out, &mut summary)?;
    starting(6)?;
    stage_charts(&out, &mut summary)?;

    outln!(
        "isomill demo → {} ({:.1} s)",
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    for line in &summary {
        outln!("  {line}");
    }
    Ok(())
}

fn stage_phantom(summary: &mut Vec<String>) -> Phantom {
    let spec = demo_spec();
    let t0 = Instant::now();
    let p = build(&spec);
    let d = p.volume.dims();
    summary.push(format!(
        "phantom: {} {}x{}x{} voxels at {:?} mm, blur {} mm, noise {} HU (seed {}), iso {} ({:.2} s)",
        spec.kind,
        d[0],
        d[1],
        d[2],
        spec.spacing,
        spec.blur_mm,
        spec.noise_hu,
        spec.seed,
        p.iso,
        t0.elapsed().as_secs_f64()
    ));
    p
}

pub fn demo_settings(iso: f32) -> RenderSettings {
    RenderSettings {
        iso,
        interpolant: Interpolant::BSpline,
        search: Search::Exact,
        tolerance_mm: 0.001,
        ..RenderSettings::default()
    }
}

fn stage_render(p: &Phantom, summary: &mut Vec<String>) -> anyhow::Result<(DepthMap, RenderStats)> {
    let settings = demo_settings(p.iso);
    let (dm, stats) = render(&p.volume, &settings, None).context("rendering the depth-map")?;
    if stats.hits == 0 {
        bail!(
            "the render hit nothing: iso {} misses the phantom",
            settings.iso
        );
    }
    let rate = if stats.seconds > 0.0 {
        format!("{:.2} M rays/s", stats.rays as f64 / stats.seconds / 1e6)
    } else {
        "rate not measured".into()
    };
    summary.push(format!(
        "render: {}x{} px at {} mm, {} rays, {} hits, {:.3} s, {rate} ({}, {}, tolerance {} mm, view {})",
        dm.width,
        dm.height,
        dm.pixel_size,
        stats.rays,
        stats.hits,
        stats.seconds,
        settings.interpolant,
        settings.search,
        settings.tolerance_mm,
        settings.view
    ));
    Ok((dm, stats))
}

fn stage_images(dm: &DepthMap, out: &Path, summary: &mut Vec<String>) -> anyhow::Result<()> {
    let path = out.join("depth.exr");
    write_depth_exr(dm, &path)?;
    summary.push(format!("depth-map: {}", path.display()));
    for p in write_shadings(dm, out)? {
        summary.push(format!("shaded: {}", p.display()));
    }
    Ok(())
}

fn write_depth_exr(dm: &DepthMap, path: &Path) -> anyhow::Result<()> {
    dm.write_exr(path)
        .with_context(|| format!("writing {}", path.display()))
}

/// Both shadings the paper compares: from the analytic normals, and from depths alone.
fn write_shadings(dm: &DepthMap, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    use crate::render::shade::{write_shaded_png, ShadeOptions, Shading};
    let mut out = Vec::new();
    for (shading, name) in [
        (Shading::Gradient, "shaded-gradient.png"),
        (Shading::ZBuffer, "shaded-zbuffer.png"),
    ] {
        let path = dir.join(name);
        let opts = ShadeOptions {
            shading,
            ..ShadeOptions::default()
        };
        write_shaded_png(dm, &opts, &path)
            .with_context(|| format!("writing {}", path.display()))?;
        out.push(path);
    }
    Ok(out)
}

/// The speed/accuracy charts, from the benches' quick plans (seconds, not the targets'
/// cases: `isomill bench render` and `bench toolpath` without `--quick` give those).
fn stage_charts(out: &Path, summary: &mut Vec<String>) -> anyhow::Result<()> {
    let dir = out.join("charts");
    let mut log = Vec::new();
    let t0 = Instant::now();
    let (_, render_summary) =
        crate::bench::render::run(&crate::bench::plan::Plan::quick(), &dir, &mut log)
            .context("the quick render bench")?;
    let toolpath_summary = crate::bench::toolpath::run(
        &crate::bench::toolpath::ToolpathPlan::quick(),
        &dir,
        &mut log,
    )
    .context("the quick toolpath bench")?;
    log.extend_from_slice(render_summary.as_bytes());
    log.extend_from_slice(toolpath_summary.as_bytes());
    let log_path = dir.join("bench.log");
    crate::fsutil::write_atomic(&log_path, |w| std::io::Write::write_all(w, &log))
        .with_context(|| format!("writing {}", log_path.display()))?;
    summary.push(format!(
        "charts: {} (depth error against render time), {} (scallop target against run time \
         and deviation), quick plans, {:.1} s; tables and log beside them",
        dir.join("render.png").display(),
        dir.join("toolpath.png").display(),
        t0.elapsed().as_secs_f64()
    ));
    let failed = failed_targets(&render_summary, &toolpath_summary);
    if failed.is_empty() {
        summary.push("charts: no figure judged against a target failed it".into());
    }
    for line in failed {
        summary.push(format!("charts: TARGET NOT MET: {line}"));
    }
    Ok(())
}

/// The lines of the benches' summaries that report a target not met.
fn failed_targets(render: &str, toolpath: &str) -> Vec<String> {
    render
        .lines()
        .chain(toolpath.lines())
        .filter(|l| {
            let l = l.to_ascii_lowercase();
            l.contains("not met") || l.contains("fail")
        })
        .map(|l| l.trim().to_string())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_names_are_unique() {
        let mut names: Vec<&str> = STAGES.iter().map(|s| s.0).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), STAGES.len());
    }

    #[test]
    fn a_failed_target_reaches_the_summary() {
        let render = "depth error: fine\nspeed: 1.2 M rays/s, target 1 M: met\n";
        let toolpath = "CL surface 1024×1024: 0.3 s, target 0.2 s: NOT met; tight 0.1 s\n";
        assert_eq!(
            failed_targets(render, toolpath),
            ["CL surface 1024×1024: 0.3 s, target 0.2 s: NOT met; tight 0.1 s"]
        );
        assert!(failed_targets(render, "all met\n").is_empty());
    }

    #[test]
    fn demo_settings_are_the_documented_ones() {
        let s = demo_settings(500.0);
        assert_eq!(s.interpolant, Interpolant::BSpline);
        assert_eq!(s.search, Search::Exact);
        assert_eq!(s.view, glam::DVec3::NEG_Z);
        assert_eq!(s.tolerance_mm, 0.001);
        let p = demo_spec();
        assert_eq!(p.kind, PhantomKind::Skull);
        assert!(p.spacing.iter().all(|&v| (0.5..=1.0).contains(&v)));
    }
}
