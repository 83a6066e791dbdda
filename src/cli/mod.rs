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

pub mod args;
pub mod bench;
pub mod client;
pub mod demo;
pub mod demo_daemon;
mod demo_job;
mod demo_prosthesis;
pub mod fill;
pub mod info;
pub mod phantom;
pub mod progress;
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
    /// Fill a defect in a depth-map from its rim (the prosthesis surface).
    Fill(Box<fill::FillArgs>),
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

/// The one-line message for `e`: its chain joined by `: `, without what a cause repeats of
/// the message before it. Library errors often print their source inside their own message
/// (`{path}: {source}`) and contexts often name the file or flag their cause names again, so
/// the plain `{:#}` form says the same thing twice.
pub fn error_message(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let mut text = cause.to_string();
        if let Some(last) = parts.last() {
            if last.contains(text.as_str()) {
                continue;
            }
            // The cause opens with what the message before it ends with (`--roi` then
            // `--roi: …`, `reading a.exr` then `a.exr: …`): say it once.
            let cut = text
                .match_indices(": ")
                .map(|(k, _)| k)
                .filter(|&k| last.ends_with(&text[..k]))
                .last();
            if let Some(k) = cut {
                text = text[k + 2..].to_string();
            }
        }
        parts.push(text);
    }
    parts.join(": ")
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
        Command::Fill(a) => fill::run(*a),
    }
}

#[cfg(test)]
mod tests {
    use super::error_message;
    use anyhow::Context as _;

    #[derive(Debug, thiserror::Error)]
    #[error("{path}: {source}")]
    struct PathError {
        path: String,
        source: std::io::Error,
    }

    #[test]
    fn error_messages_say_each_thing_once() {
        let io = std::io::Error::from(std::io::ErrorKind::NotFound);
        let io_text = io.to_string();
        let e = Err::<(), _>(PathError {
            path: "nope.exr".into(),
            source: io,
        })
        .context("reading the depth-map nope.exr")
        .unwrap_err();
        assert_eq!(
            error_message(&e),
            format!("reading the depth-map nope.exr: {io_text}")
        );
        let e = Err::<(), _>(anyhow::anyhow!("--roi: the box is empty"))
            .context("--roi")
            .unwrap_err();
        assert_eq!(error_message(&e), "--roi: the box is empty");
        let e = Err::<(), _>(anyhow::anyhow!("inner"))
            .context("outer")
            .unwrap_err();
        assert_eq!(error_message(&e), "outer: inner");
    }
}
