//! `isomill bench`.

use std::path::PathBuf;

use anyhow::Context as _;

use crate::bench::plan::Plan;

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Debug, clap::Subcommand)]
pub enum BenchWhat {
    /// Depth error against time for every interpolant and search on phantoms with known
    /// surfaces, fixed-step misses, and throughput. Writes render.csv, render.png,
    /// misses.csv, speed.csv and summary.txt. Build with --release for real figures.
    Render(RenderBenchArgs),
    /// Angular error of each shading method's normals (gradient, zbuffer, zbuffer-isomill,
    /// zbuffer-central) against the analytic spline gradient and the true surface, on smooth
    /// pixels and at occluding edges, thin bone and noise, beside the time each takes.
    /// Writes shading.csv, shading.png and shading.txt.
    Shading(ShadingBenchArgs),
    /// The CL surface's speed (1024² at 0.1 mm, 6 mm ball) against 0.2 s, and the scallop
    /// target against run time (estimated, simulated), lines and measured deviation. Writes
    /// toolpath.csv and toolpath.png.
    Toolpath(ToolpathBenchArgs),
    /// Streaming efficiency at 115 200 baud on the paced simulator: wall time against
    /// max(link-limited, motion-limited) for short-segment rasters (link-limited, router at
    /// 0.2 mm, motion-limited); a virtual paced cable, the daemon's link, the streamer
    /// alone, send-response. Writes stream.csv. About a minute and a half.
    Stream(StreamBenchArgs),
    /// Defect fill time against error on virtual defects of the skull phantom's vault
    /// (20, 40, 60 mm discs at 0.25 mm pixels), for each method and TPS sample budget.
    /// Writes fill.csv and fill.png.
    Fill(FillBenchArgs),
}

#[derive(Debug, clap::Args)]
pub struct FillBenchArgs {
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// One 40 mm defect at 0.5 mm pixels (seconds).
    #[arg(long)]
    pub quick: bool,
}

#[derive(Debug, clap::Args)]
pub struct StreamBenchArgs {
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// Shorter rasters (about 20 s in all).
    #[arg(long)]
    pub quick: bool,
}

#[derive(Debug, clap::Args)]
pub struct ShadingBenchArgs {
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// Coarse voxels, two phantoms, one repeat: seconds.
    #[arg(long)]
    pub quick: bool,
}

#[derive(Debug, clap::Args)]
pub struct ToolpathBenchArgs {
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// A small plan (256² CL surface, two scallops on a small window) that runs in seconds.
    #[arg(long)]
    pub quick: bool,
}

#[derive(Debug, clap::Args)]
pub struct RenderBenchArgs {
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// A small plan (coarse voxels, two interpolants, two searches, small images) that runs
    /// every stage in seconds; its figures are not the targets' cases.
    #[arg(long)]
    pub quick: bool,
    /// Pixel size of the accuracy renders, mm (default: the smallest voxel spacing).
    #[arg(long, value_name = "MM", value_parser = super::args::positive_mm)]
    pub pixel_mm: Option<f64>,
    /// Print render.json (figures, wall and CPU time, threads, load average) on stdout
    /// instead of the summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.what {
        BenchWhat::Render(a) => render(a),
        BenchWhat::Shading(a) => shading(a),
        BenchWhat::Toolpath(a) => toolpath(a),
        BenchWhat::Stream(a) => stream(a),
        BenchWhat::Fill(a) => fill(a),
    }
}

fn fill(args: FillBenchArgs) -> anyhow::Result<()> {
    use crate::bench::fill::{run, FillPlan};
    let plan = if args.quick {
        FillPlan::quick()
    } else {
        FillPlan::full()
    };
    let (_rows, summary) = run(&plan, &args.out, &mut std::io::stderr())
        .with_context(|| format!("bench fill into {}", args.out.display()))?;
    out!("{summary}");
    outln!("files in {}", args.out.display());
    Ok(())
}

fn stream(args: StreamBenchArgs) -> anyhow::Result<()> {
    use crate::bench::stream::{run, StreamPlan};
    let plan = if args.quick {
        StreamPlan::quick()
    } else {
        StreamPlan::full()
    };
    let (_rows, summary) = run(&plan, &args.out, &mut std::io::stderr())
        .with_context(|| format!("bench stream into {}", args.out.display()))?;
    print_summary(&summary, &args.out)
}

fn print_summary(summary: &str, out: &std::path::Path) -> anyhow::Result<()> {
    out!("{summary}");
    outln!("files in {}", out.display());
    Ok(())
}

fn shading(args: ShadingBenchArgs) -> anyhow::Result<()> {
    use crate::bench::shading::{run, ShadingPlan};
    let plan = if args.quick {
        ShadingPlan::quick()
    } else {
        ShadingPlan::full()
    };
    let (_runs, summary) = run(&plan, &args.out, &mut std::io::stderr())
        .with_context(|| format!("bench shading into {}", args.out.display()))?;
    print_summary(&summary, &args.out)
}

fn toolpath(args: ToolpathBenchArgs) -> anyhow::Result<()> {
    use crate::bench::toolpath::{run, ToolpathPlan};
    let plan = if args.quick {
        ToolpathPlan::quick()
    } else {
        ToolpathPlan::full()
    };
    if cfg!(debug_assertions) && !args.quick {
        eprintln!("warning: a debug build; run the full bench with --release for real figures");
    }
    let summary = run(&plan, &args.out, &mut std::io::stderr())
        .with_context(|| format!("bench toolpath into {}", args.out.display()))?;
    out!("{summary}");
    outln!("files in {}", args.out.display());
    Ok(())
}

fn render(args: RenderBenchArgs) -> anyhow::Result<()> {
    let mut plan = if args.quick {
        Plan::quick()
    } else {
        Plan::full()
    };
    if args.pixel_mm.is_some() {
        plan.pixel_mm = args.pixel_mm;
    }
    if cfg!(debug_assertions) && !args.quick {
        eprintln!("warning: a debug build; run the full bench with --release for real figures");
    }
    let mut log = std::io::stderr();
    let (_report, summary) = crate::bench::render::run(&plan, &args.out, &mut log)
        .with_context(|| format!("bench render into {}", args.out.display()))?;
    if args.json {
        let path = args.out.join("render.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        out!("{text}");
    } else {
        out!("{summary}");
        outln!("files in {}", args.out.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn parse(args: &[&str]) -> Result<RenderBenchArgs, clap::Error> {
        let cli = Cli::try_parse_from(args)?;
        match cli.command {
            Command::Bench(BenchArgs {
                what: BenchWhat::Render(a),
            }) => Ok(a),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn parses_render_bench_flags() {
        let a = parse(&["isomill", "bench", "render"]).unwrap();
        assert_eq!(a.out, PathBuf::from("out/bench"));
        assert!(!a.quick && a.pixel_mm.is_none() && !a.json);
        let a = parse(&[
            "isomill",
            "bench",
            "render",
            "--quick",
            "--out",
            "d",
            "--pixel-mm",
            "0.5",
            "--json",
        ])
        .unwrap();
        assert_eq!(
            (a.out, a.quick, a.pixel_mm, a.json),
            (PathBuf::from("d"), true, Some(0.5), true)
        );
    }

    #[test]
    fn parses_toolpath_bench_flags() {
        let cli =
            Cli::try_parse_from(["isomill", "bench", "toolpath", "--quick", "--out", "d"]).unwrap();
        match cli.command {
            Command::Bench(BenchArgs {
                what: BenchWhat::Toolpath(a),
            }) => assert_eq!((a.out, a.quick), (PathBuf::from("d"), true)),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn parses_stream_bench_flags() {
        let cli = Cli::try_parse_from(["isomill", "bench", "stream", "--quick"]).unwrap();
        match cli.command {
            Command::Bench(BenchArgs {
                what: BenchWhat::Stream(a),
            }) => assert_eq!((a.out, a.quick), (PathBuf::from("out/bench"), true)),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn refuses_a_bad_pixel_size_by_name() {
        for bad in [
            "--pixel-mm=0",
            "--pixel-mm=-1",
            "--pixel-mm=nan",
            "--pixel-mm=x",
        ] {
            let e = parse(&["isomill", "bench", "render", bad]).unwrap_err();
            assert!(e.to_string().contains("--pixel-mm"), "{bad}: {e}");
        }
    }
}
