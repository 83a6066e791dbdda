//! `isomill demo`: the main job on the built-in skull phantom, everything written to one
//! directory. The job is a list of stages run in order over shared state (render, toolpath,
//! simulated milling, verification), each one touching only what it adds.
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

/// What the stages pass along.
pub struct Demo {
    pub out: PathBuf,
    pub phantom: Option<Phantom>,
    pub depth: Option<(DepthMap, RenderStats)>,
    /// Summary lines, printed at the end.
    pub summary: Vec<String>,
    /// The milling job (toolpath stage).
    pub job: Option<super::demo_job::Job>,
    /// The simulated cut and its simulated run time, s (cut stage).
    pub cut: Option<(isomill_sim::stock::HeightField, f64)>,
}

impl Demo {
    pub(crate) fn phantom(&self) -> anyhow::Result<&Phantom> {
        self.phantom
            .as_ref()
            .context("no phantom: the `phantom` stage must run first")
    }
    fn depth(&self) -> anyhow::Result<&DepthMap> {
        self.depth
            .as_ref()
            .map(|d| &d.0)
            .context("no depth-map: the `render` stage must run first")
    }
}

pub type Stage = (&'static str, fn(&mut Demo) -> anyhow::Result<()>);

/// The demo's stages, in order.
pub const STAGES: &[Stage] = &[
    ("phantom", stage_phantom),
    ("render", stage_render),
    ("depth-map", stage_depth_exr),
    ("shading", stage_shading),
    ("toolpath", super::demo_job::stage_toolpath),
    ("cut", super::demo_job::stage_cut),
    ("verify", super::demo_job::stage_verify),
    ("charts", stage_charts),
];

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output directory {}", args.out.display()))?;
    let mut demo = Demo {
        out: args.out,
        phantom: None,
        depth: None,
        summary: Vec::new(),
        job: None,
        cut: None,
    };
    for (name, stage) in STAGES {
        let t0 = Instant::now();
        stage(&mut demo).with_context(|| format!("demo stage `{name}`"))?;
        tracing::info!(
            stage = name,
            seconds = t0.elapsed().as_secs_f64(),
            "demo stage done"
        );
    }
    outln!("isomill demo → {}", demo.out.display());
    for line in &demo.summary {
        outln!("  {line}");
    }
    Ok(())
}

fn stage_phantom(demo: &mut Demo) -> anyhow::Result<()> {
    let spec = demo_spec();
    let t0 = Instant::now();
    let p = build(&spec);
    let d = p.volume.dims();
    demo.summary.push(format!(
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
    demo.phantom = Some(p);
    Ok(())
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

fn stage_render(demo: &mut Demo) -> anyhow::Result<()> {
    let p = demo.phantom()?;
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
    demo.summary.push(format!(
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
    demo.depth = Some((dm, stats));
    Ok(())
}

fn stage_depth_exr(demo: &mut Demo) -> anyhow::Result<()> {
    let path = demo.out.join("depth.exr");
    write_depth_exr(demo.depth()?, &path)?;
    demo.summary.push(format!("depth-map: {}", path.display()));
    Ok(())
}

fn stage_shading(demo: &mut Demo) -> anyhow::Result<()> {
    let written = write_shadings(demo.depth()?, &demo.out)?;
    for p in written {
        demo.summary.push(format!("shaded: {}", p.display()));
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
fn stage_charts(demo: &mut Demo) -> anyhow::Result<()> {
    let dir = demo.out.join("charts");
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
    demo.summary.push(format!(
        "charts: {} (depth error against render time), {} (scallop target against run time \
         and deviation), quick plans, {:.1} s; tables and log beside them",
        dir.join("render.png").display(),
        dir.join("toolpath.png").display(),
        t0.elapsed().as_secs_f64()
    ));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_are_unique_and_ordered() {
        let names: Vec<&str> = STAGES.iter().map(|s| s.0).collect();
        assert_eq!(
            names,
            [
                "phantom",
                "render",
                "depth-map",
                "shading",
                "toolpath",
                "cut",
                "verify",
                "charts"
            ]
        );
    }

    #[test]
    fn stages_refuse_missing_inputs_clearly() {
        let mut demo = Demo {
            out: PathBuf::from("unused"),
            phantom: None,
            depth: None,
            summary: Vec::new(),
            job: None,
            cut: None,
        };
        let e = stage_render(&mut demo).unwrap_err();
        assert!(e.to_string().contains("`phantom` stage"), "{e}");
        let e = stage_shading(&mut demo).unwrap_err();
        assert!(e.to_string().contains("`render` stage"), "{e}");
        let e = super::super::demo_job::stage_toolpath(&mut demo).unwrap_err();
        assert!(e.to_string().contains("`phantom` stage"), "{e}");
        let e = super::super::demo_job::stage_cut(&mut demo).unwrap_err();
        assert!(e.to_string().contains("`toolpath` stage"), "{e}");
        let e = super::super::demo_job::stage_verify(&mut demo).unwrap_err();
        assert!(e.to_string().contains("`toolpath` stage"), "{e}");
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
