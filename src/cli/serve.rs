//! `isomill serve`: the daemon in the foreground (run it under a service manager).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use tokio::sync::watch;

use crate::daemon::{self, config, server};

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// The daemon's configuration file.
    #[arg(long, default_value = "isomill.toml")]
    pub config: PathBuf,
}

/// What a config must hold, for a user who has none yet.
pub const CONFIG_NEEDS: &str = "a config needs [serial] port, [machine] travel_mm and \
    safe_z_mm, [storage] data_dir and [api] socket (see the isomill.toml example under \
    \"The daemon\" in README.md)";

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    if !args.config.is_file() {
        anyhow::bail!(
            "--config {}: no such file; {CONFIG_NEEDS}",
            args.config.display()
        );
    }
    let settings = config::load(&args.config)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(serve(settings))
}

async fn serve(settings: config::Settings) -> anyhow::Result<()> {
    let link = daemon::serial_link(&settings);
    let (d, listeners) = daemon::start(settings, link).await?;
    let (tx, rx) = watch::channel(false);
    tokio::spawn(async move {
        wait_for_signal().await;
        tracing::info!("stopping");
        let _ = tx.send(true);
    });
    server::run(d, listeners, rx).await?;
    Ok(())
}

async fn wait_for_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) {
        (Ok(mut term), Ok(mut int)) => {
            tokio::select! {
                _ = term.recv() => {}
                _ = int.recv() => {}
            }
        }
        _ => {
            // Without handlers the default action (exit) applies; Ctrl-C still works.
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
