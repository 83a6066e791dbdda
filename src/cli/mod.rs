//! The command line: argument types and dispatch. `anyhow` lives here, at the edge.
//!
//! Output to stdout goes through `out!` and `outln!`, which hand a failed write back as
//! an error instead of panicking as `print!` does: a reader that goes away (`isomill jobs |
//! head -1`) is normal, and `main` ends quietly on a broken pipe ([`is_broken_pipe`]).

/// `print!` returning the write error with `?`.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        write!(std::io::stdout().lock(), $($arg)*)?
    }};
}

/// `println!` returning the write error with `?`.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)?
    }};
}

pub mod bench;
pub mod client;
pub mod demo;
pub mod demo_daemon;
mod demo_job;
pub mod info;
pub mod phantom;
pub mod render;
pub mod serve;
pub mod toolpath;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "isomill",
    version,
    about = "CT iso-surface to a milled surface"
)]
pub struct Cli {
    /// More log output (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write a built-in phantom volume (NRRD) with a known surface.
    Phantom(phantom::PhantomArgs),
    /// Ray-cast the depth-map of an iso-surface.
    Render(render::RenderArgs),
    /// Measure speed against accuracy.
    Bench(bench::BenchArgs),
    /// Run the main job on the built-in default and write everything to `out/`.
    Demo(demo::DemoArgs),
    /// Plan a gouge-free GRBL toolpath from a depth-map EXR.
    Toolpath(Box<toolpath::ToolpathArgs>),
    /// Describe a volume (or DICOM folder): geometry, values, histogram, a suggested iso-value.
    Info(info::InfoArgs),
    /// Run the mill daemon (job queue, journal, API socket).
    Serve(serve::ServeArgs),
    #[command(flatten)]
    Client(client::ClientCommand),
}

/// Whether `e` comes from writing into a closed pipe (the reader went away): not a failure
/// of the command, and nothing to report.
pub fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

pub fn init_tracing(verbose: u8) {
    use tracing_subscriber::EnvFilter;
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Phantom(a) => phantom::run(a),
        Command::Render(a) => render::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Info(a) => info::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Client(c) => client::run(c),
        Command::Toolpath(a) => toolpath::run(*a),
    }
}
