//! The whole daemon on a thread of its own (its own runtime), for programs that embed it —
//! the demo — and for tests. Dropping the handle stops the daemon and joins the thread, so
//! nothing is left serving.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use tokio::sync::watch;

use super::client::{Client, ClientError};
use super::config::Settings;
use super::link::MillLink;
use super::server;
use super::DaemonError;

pub struct Background {
    shutdown: watch::Sender<bool>,
    thread: Option<JoinHandle<Result<(), DaemonError>>>,
    pub socket: PathBuf,
    /// The TCP address bound, when the API has one.
    pub tcp: Option<SocketAddr>,
}

impl Background {
    /// Opens the daemon on the link `make_link` builds (inside the daemon's runtime: a serial
    /// link spawns tasks on it), binds its listeners and returns once they accept, or with
    /// the reason the daemon could not start.
    pub fn start<F>(settings: Settings, make_link: F) -> Result<Background, DaemonError>
    where
        F: FnOnce() -> Arc<dyn MillLink> + Send + 'static,
    {
        let socket = settings.api.socket.clone();
        let (shutdown, rx) = watch::channel(false);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("isomill-daemon".into())
            .spawn(move || {
                let rt = tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(2)
                    .thread_name("isomill-daemon-rt")
                    .enable_all()
                    .build()
                    .map_err(|e| DaemonError::Setup(format!("async runtime: {e}")))?;
                rt.block_on(async move {
                    let (d, l) = match super::start(settings, make_link()).await {
                        Ok(v) => v,
                        Err(e) => {
                            // The caller learns why from the thread's result.
                            let _ = ready_tx.send(None);
                            return Err(e);
                        }
                    };
                    let _ = ready_tx.send(Some(l.tcp_addr()));
                    server::run(d, l, rx).await
                })
            })
            .map_err(|e| DaemonError::Setup(format!("daemon thread: {e}")))?;
        match ready_rx.recv() {
            Ok(Some(tcp)) => Ok(Background {
                shutdown,
                thread: Some(thread),
                socket,
                tcp,
            }),
            _ => Err(match thread.join() {
                Ok(Err(e)) => e,
                Ok(Ok(())) => DaemonError::Setup("the daemon stopped while starting".into()),
                Err(_) => DaemonError::Task("the daemon thread panicked".into()),
            }),
        }
    }

    /// A client on the Unix socket that gives up on a reply after `timeout`.
    pub fn client(&self, timeout: Duration) -> Result<Client, ClientError> {
        let mut c = Client::unix(&self.socket)?;
        c.set_timeout(Some(timeout))?;
        Ok(c)
    }

    /// Shuts the daemon down and waits for its thread; returns how the daemon ended.
    pub fn stop(mut self) -> Result<(), DaemonError> {
        self.finish()
    }

    fn finish(&mut self) -> Result<(), DaemonError> {
        let _ = self.shutdown.send(true);
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| DaemonError::Task("the daemon thread panicked".into()))?,
            None => Ok(()),
        }
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        if let Err(e) = self.finish() {
            tracing::error!("daemon: {e}");
        }
    }
}
