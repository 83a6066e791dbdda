//! `isomill-sim`: the software GRBL 1.1h mill. Only argument parsing lives here.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use isomill_sim::app::{self, ServeOptions};

#[derive(Parser)]
#[command(
    name = "isomill-sim",
    version,
    about = "A software GRBL 1.1h mill on a pseudo-terminal that cuts a virtual stock"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: Serve,
}

#[derive(Subcommand)]
enum Command {
    /// Compare a cut surface with a target height field (same frame).
    Verify {
        /// The cut surface: the EXR height field the mill writes with --cut-out.
        cut: PathBuf,
        /// The target: a height field in the same machine frame (an EXR as --cut-out writes),
        /// or a depth-map of `isomill render` with --placement.
        target: PathBuf,
        /// Where the toolpath put a depth-map TARGET: X0,Y0,Z0,SCALE, the `placement:` line
        /// of `isomill toolpath`.
        #[arg(long, value_name = "X0,Y0,Z0,SCALE", allow_hyphen_values = true, value_parser = parse_placement)]
        placement: Option<[f64; 4]>,
        /// Deviation allowed either way, mm.
        #[arg(long, default_value_t = 0.05)]
        tolerance: f64,
        /// Write a deviation map (blue gouge, white exact, red excess).
        #[arg(long)]
        png: Option<PathBuf>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args)]
struct Serve {
    /// Publish the pty here (a symlink, removed on exit).
    #[arg(long)]
    link: Option<PathBuf>,
    /// Serial speed the link is paced at (10 bits a byte); 0 = unpaced.
    #[arg(long, default_value_t = 115_200)]
    baud: u32,
    /// Simulated seconds per wall second; 0 = as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// flat:D, ball:D or bull:D,r (mm).
    #[arg(long, default_value = "ball:6")]
    tool: String,
    /// Stock box X0,Y0,Z0:X1,Y1,Z1 in machine mm (no stock: nothing is cut).
    #[arg(long, allow_hyphen_values = true)]
    stock: Option<String>,
    /// Height-field cell size, mm.
    #[arg(long, default_value_t = 0.05)]
    cell: f64,
    /// Write the cut surface (EXR) here on exit.
    #[arg(long)]
    cut_out: Option<PathBuf>,
    /// Fault script, e.g. drop-rx=0.001,error@120=20,seed=7 (see the faults module).
    #[arg(long)]
    faults: Option<String>,
    /// A file of $n=value lines applied at power-up.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Exit after this many seconds idle, once a line was received.
    #[arg(long)]
    exit_when_idle: Option<f64>,
    /// Build options as `$I` reports them, e.g. VM (mist coolant) or V+ (a door pin);
    /// default V, GRBL's default build.
    #[arg(long)]
    options: Option<String>,
    /// Switches at power-up: X,Y,Z (limit closed), P (probe touching), door (open).
    #[arg(long)]
    pins: Option<String>,
    /// GRBL's time to parse and plan a G-code line, ms [default: 4 at a real clock, 0 in
    /// fast mode].
    #[arg(long)]
    block_time: Option<f64>,
}

fn parse_placement(s: &str) -> Result<[f64; 4], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().ok().filter(|x| x.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| format!("`{s}`: want four numbers X0,Y0,Z0,SCALE"))?;
    match v[..] {
        [x0, y0, z0, scale] if scale > 0.0 => Ok([x0, y0, z0, scale]),
        _ => Err(format!("`{s}`: want X0,Y0,Z0,SCALE with SCALE > 0")),
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Verify {
            cut,
            target,
            tolerance,
            png,
            json,
            placement,
        }) => {
            let out = app::verify(&cut, &target, tolerance, png.as_deref(), json, placement)?;
            println!("{out}");
        }
        None => {
            let s = cli.serve;
            let Some(link) = s.link else {
                anyhow::bail!("--link PATH is required (or use the verify subcommand)");
            };
            app::serve(&ServeOptions {
                link,
                baud: s.baud,
                time_scale: s.time_scale,
                tool: s.tool,
                stock: s.stock,
                cell: s.cell,
                cut_out: s.cut_out,
                faults: s.faults,
                settings: s.settings,
                exit_when_idle: s.exit_when_idle,
                options: s.options,
                pins: s.pins,
                block_time_ms: s.block_time,
            })?;
        }
    }
    Ok(())
}
