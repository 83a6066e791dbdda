//! The API listeners: a Unix socket (file mode and group from the config) and an optional
//! TCP port on which nothing is served before a valid token.
//!
//! TCP clients are not trusted to be polite: one that has not shown the token within
//! `auth_timeout` is closed, at most `max_connections` are served at once (a client beyond
//! is told so and closed, so file descriptors are left for the Unix socket and the mill),
//! an accept that fails (e.g. out of file descriptors) is retried after a growing pause
//! instead of in a busy loop, and the log lines of these paths are rate-limited.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use serde::Serialize;
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, UnixListener};
use tokio::sync::{broadcast, mpsc, watch, Semaphore};
use tokio::time::Instant;
use tracing::Instrument as _;

use super::api::{
    constant_time_eq, parse_request, read_line_limited, Answer, Event, Reply, Request,
    RequestError, Subscribed, MAX_REQUEST,
};
use super::{Daemon, DaemonError};

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DaemonError + '_ {
    move |error| DaemonError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// Resolves a group given as a number or a name from /etc/group.
fn group_id(group: &str) -> Result<u32, DaemonError> {
    if let Ok(gid) = group.parse::<u32>() {
        return Ok(gid);
    }
    let etc = Path::new("/etc/group");
    let text = std::fs::read_to_string(etc).map_err(io_err(etc))?;
    text.lines()
        .filter_map(|l| {
            let mut f = l.split(':');
            let name = f.next()?;
            let gid = f.nth(1)?.parse::<u32>().ok()?;
            (name == group).then_some(gid)
        })
        .next()
        .ok_or_else(|| {
            DaemonError::Setup(format!(
                "api.socket_group: no group `{group}` in /etc/group"
            ))
        })
}

/// Binds the Unix socket. A leftover socket file from a crash is replaced, but only when
/// nothing answers on it: two daemons must never share a mill.
pub async fn bind_unix(
    path: &Path,
    mode: u32,
    group: Option<&str>,
) -> Result<UnixListener, DaemonError> {
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        use std::os::unix::fs::FileTypeExt;
        if !meta.file_type().is_socket() {
            return Err(DaemonError::Setup(format!(
                "{} exists and is not a socket; refusing to replace it",
                path.display()
            )));
        }
        if tokio::net::UnixStream::connect(path).await.is_ok() {
            return Err(DaemonError::Setup(format!(
                "{}: another daemon is listening",
                path.display()
            )));
        }
        std::fs::remove_file(path).map_err(io_err(path))?;
    }
    let listener = UnixListener::bind(path).map_err(io_err(path))?;
    // Bound with the umask's mode first; narrowed at once, before anything is accepted.
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).map_err(io_err(path))?;
    if let Some(g) = group {
        std::os::unix::fs::chown(path, None, Some(group_id(g)?)).map_err(io_err(path))?;
    }
    Ok(listener)
}

/// The bound listeners: binding happens before any job can start, so a daemon that cannot
/// serve never touches the mill.
pub struct Listeners {
    unix: UnixListener,
    socket: PathBuf,
    tcp: Option<(TcpListener, TcpPolicy)>,
}

/// What a TCP client must do and how many may be served at once.
#[derive(Clone)]
struct TcpPolicy {
    auth: Auth,
    slots: Arc<Semaphore>,
    max: usize,
}

/// The token a connection must present first, and by when.
#[derive(Clone)]
pub struct Auth {
    pub token: Arc<String>,
    pub timeout: Duration,
}

/// File descriptors kept for everything but TCP clients (the Unix socket's clients, the
/// mill link, journals, input files) when the TCP cap is fitted to the process's limit.
const RESERVED_FDS: u64 = 64;

/// The TCP cap actually applied: the configured one, lowered so that TCP clients alone can
/// never use up the file descriptors the rest of the daemon needs.
fn fitted_cap(configured: usize, nofile: Option<u64>) -> usize {
    match nofile {
        Some(limit) => {
            let room = limit.saturating_sub(RESERVED_FDS).max(1);
            configured.min(usize::try_from(room).unwrap_or(usize::MAX))
        }
        None => configured,
    }
}

/// Pauses after failed accepts: doubling from the first to the last, reset by a success.
const ACCEPT_BACKOFF_MIN: Duration = Duration::from_millis(10);
const ACCEPT_BACKOFF_MAX: Duration = Duration::from_secs(1);

#[derive(Default)]
struct Backoff {
    next: Option<Duration>,
    until: Option<Instant>,
}

impl Backoff {
    fn failed(&mut self) {
        let d = self
            .next
            .map_or(ACCEPT_BACKOFF_MIN, |d| (d * 2).min(ACCEPT_BACKOFF_MAX));
        self.next = Some(d);
        self.until = Some(Instant::now() + d);
    }
    fn succeeded(&mut self) {
        *self = Backoff::default();
    }
    async fn wait(&self) {
        if let Some(t) = self.until {
            tokio::time::sleep_until(t).await;
        }
    }
}

impl Listeners {
    pub async fn bind(api: &super::config::ApiSettings) -> Result<Listeners, DaemonError> {
        let unix = bind_unix(&api.socket, api.socket_mode, api.socket_group.as_deref()).await?;
        let tcp = match &api.tcp {
            Some(t) => match TcpListener::bind(t.listen).await {
                Ok(l) => {
                    let nofile = rustix::process::getrlimit(rustix::process::Resource::Nofile);
                    let max = fitted_cap(t.max_connections, nofile.current);
                    if max < t.max_connections {
                        tracing::warn!(
                            "api.tcp.max_connections {} lowered to {max}: the file descriptor limit is {} ({RESERVED_FDS} kept for the rest)",
                            t.max_connections,
                            nofile.current.unwrap_or_default()
                        );
                    }
                    Some((
                        l,
                        TcpPolicy {
                            auth: Auth {
                                token: Arc::new(t.token.clone()),
                                timeout: t.auth_timeout,
                            },
                            slots: Arc::new(Semaphore::new(max)),
                            max,
                        },
                    ))
                }
                Err(e) => {
                    remove_socket(&api.socket);
                    return Err(DaemonError::Setup(format!(
                        "api.tcp.listen {}: {e}",
                        t.listen
                    )));
                }
            },
            None => None,
        };
        Ok(Listeners {
            unix,
            socket: api.socket.clone(),
            tcp,
        })
    }

    /// The TCP address actually bound (port 0 in the config picks a free one).
    pub fn tcp_addr(&self) -> Option<std::net::SocketAddr> {
        self.tcp.as_ref().and_then(|(l, _)| l.local_addr().ok())
    }
}

/// How long a shutdown waits for connections still answering a request.
const CONNECTIONS_GRACE: Duration = Duration::from_secs(5);

/// Serves until `shutdown` turns true, then waits for the connections to end (each holds a
/// clone of a channel's sender, so the receiver sees the channel close once the last one
/// has gone); removes the socket file.
///
/// Each connection runs in a span `api` with its `peer`: the TCP address, or `unix` with a
/// number `conn` counted from the start.
pub async fn serve(
    d: Arc<Daemon>,
    listeners: Listeners,
    mut shutdown: watch::Receiver<bool>,
) -> Result<(), DaemonError> {
    let Listeners { unix, socket, tcp } = listeners;
    tracing::info!("listening on {}", socket.display());
    let (mut unix_backoff, mut tcp_backoff) = (Backoff::default(), Backoff::default());
    let (alive, mut all_ended) = mpsc::channel::<()>(1);
    let mut unix_count = 0u64;
    let result = loop {
        tokio::select! {
            r = async { unix_backoff.wait().await; unix.accept().await } => match r {
                Ok((s, _)) => {
                    unix_backoff.succeeded();
                    unix_count += 1;
                    let span = tracing::info_span!("api", peer = "unix", conn = unix_count);
                    let (d, shutdown, alive) = (d.clone(), shutdown.clone(), alive.clone());
                    tokio::spawn(
                        async move {
                            connection(d, s, None, shutdown).await;
                            drop(alive);
                        }
                        .instrument(span),
                    );
                }
                Err(e) => {
                    unix_backoff.failed();
                    crate::warn_limited!("unix accept", "unix accept: {e}");
                }
            },
            r = async {
                match &tcp {
                    Some((l, _)) => { tcp_backoff.wait().await; l.accept().await }
                    None => std::future::pending().await,
                }
            } => match (r, &tcp) {
                (Ok((s, peer)), Some((_, policy))) => {
                    tcp_backoff.succeeded();
                    match policy.slots.clone().try_acquire_owned() {
                        Ok(permit) => {
                            crate::info_limited!("tcp connection", "tcp connection from {peer}");
                            let span = tracing::info_span!("api", peer = %peer);
                            let (d, auth) = (d.clone(), policy.auth.clone());
                            let (shutdown, alive) = (shutdown.clone(), alive.clone());
                            tokio::spawn(
                                async move {
                                    connection(d, s, Some(auth), shutdown).await;
                                    drop((permit, alive));
                                }
                                .instrument(span),
                            );
                        }
                        Err(_) => {
                            crate::warn_limited!(
                                "tcp refused",
                                "tcp connection from {peer} refused: {} clients already",
                                policy.max
                            );
                            refuse(s, policy.max);
                        }
                    }
                }
                (Ok(_), None) => {}
                (Err(e), _) => {
                    tcp_backoff.failed();
                    crate::warn_limited!("tcp accept", "tcp accept: {e}");
                }
            },
            r = shutdown.changed() => {
                if r.is_err() || *shutdown.borrow() { break Ok(()); }
            }
        }
    };
    remove_socket(&socket);
    drop(alive);
    if tokio::time::timeout(CONNECTIONS_GRACE, all_ended.recv())
        .await
        .is_err()
    {
        tracing::warn!(
            "connections still answering after {} ms; left to end with the runtime",
            CONNECTIONS_GRACE.as_millis()
        );
    }
    result
}

/// Tells a client over the cap why and closes, without waiting on it: a client that does
/// not read loses the message, not a task.
fn refuse(s: tokio::net::TcpStream, max: usize) {
    let reply = Reply::error(format!(
        "too many connections ({max} TCP clients already): try again later"
    ));
    if let Ok(mut line) = serde_json::to_string(&reply) {
        line.push('\n');
        let _ = s.try_write(line.as_bytes());
    }
}

fn remove_socket(path: &Path) {
    if let Err(e) = std::fs::remove_file(path) {
        tracing::warn!("{}: {e}", path.display());
    }
}

async fn send<W: AsyncWrite + Unpin, T: Serialize>(w: &mut W, v: &T) -> std::io::Result<()> {
    let mut line = serde_json::to_string(v).map_err(std::io::Error::other)?;
    line.push('\n');
    w.write_all(line.as_bytes()).await?;
    w.flush().await
}

/// One client. `auth`: the secret this connection must present first, and within how long
/// (TCP), or `None` (Unix socket: the file mode is the access control).
pub async fn connection<S>(
    d: Arc<Daemon>,
    stream: S,
    auth: Option<Auth>,
    mut shutdown: watch::Receiver<bool>,
) where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let (r, mut w) = tokio::io::split(stream);
    let mut r = BufReader::new(r);
    let mut authed = auth.is_none();
    let token = auth.as_ref().map(|a| a.token.clone());
    let deadline = auth
        .as_ref()
        .map(|a| (Instant::now() + a.timeout, a.timeout));
    loop {
        let late = async {
            match deadline {
                Some((t, _)) if !authed => tokio::time::sleep_until(t).await,
                _ => std::future::pending().await,
            }
        };
        let line = tokio::select! {
            l = read_line_limited(&mut r, MAX_REQUEST) => l,
            _ = late => {
                let ms = deadline.map(|(_, d)| d.as_millis()).unwrap_or_default();
                let msg = format!("unauthorized: no valid token within {ms} ms");
                let _ = tokio::time::timeout(Duration::from_secs(1), send(&mut w, &Reply::error(msg))).await;
                return;
            }
            _ = shutdown.changed() => return,
        };
        let line = match line {
            Ok(Ok(Some(l))) => l,
            Ok(Ok(None)) | Err(_) => return,
            Ok(Err(e)) => {
                // The rest of an oversize line cannot be framed: answer and close.
                let _ = send(&mut w, &Reply::error(e)).await;
                return;
            }
        };
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let parsed = parse_request(&line);
        if !authed {
            let presented = match &parsed {
                Ok((Some(t), _)) => Some(t.as_bytes()),
                _ => None,
            };
            let good = match (&token, presented) {
                (Some(want), Some(got)) => constant_time_eq(want.as_bytes(), got),
                _ => false,
            };
            if !good {
                let _ = send(&mut w, &Reply::error(RequestError::Unauthorized)).await;
                return;
            }
            authed = true;
        }
        let reply = match parsed {
            Err(e) => Reply::error(e),
            Ok((_, Request::Subscribe)) => {
                let rx = d.subscribe();
                let ok = Reply::Ok(Answer::Subscribed(Subscribed { subscribed: true }));
                let _ = send(&mut w, &ok).await;
                subscription(&d, rx, &mut r, &mut w, &mut shutdown).await;
                return;
            }
            Ok((_, req)) => d.handle(req).await,
        };
        if send(&mut w, &reply).await.is_err() {
            return;
        }
    }
}

/// Streams events until the client closes its side or the daemon stops. The current status
/// goes first so a watcher never starts blank.
async fn subscription<R, W>(
    d: &Daemon,
    mut rx: broadcast::Receiver<Event>,
    r: &mut BufReader<R>,
    w: &mut W,
    shutdown: &mut watch::Receiver<bool>,
) where
    R: AsyncRead + Unpin,
    W: AsyncWrite + Unpin,
{
    if let Ok(st) = d.status().await {
        let first = match st.active {
            Some(job) => Event::Job { job },
            None => Event::Mill { mill: st.mill },
        };
        if send(w, &first).await.is_err() {
            return;
        }
    }
    let mut sink = [0u8; 256];
    loop {
        let ev = tokio::select! {
            ev = rx.recv() => ev,
            n = tokio::io::AsyncReadExt::read(r, &mut sink) => match n {
                Ok(0) | Err(_) => return,
                Ok(_) => continue,
            },
            _ = shutdown.changed() => return,
        };
        let ev = match ev {
            Ok(ev) => ev,
            Err(broadcast::error::RecvError::Lagged(n)) => Event::Lagged { missed: n },
            Err(broadcast::error::RecvError::Closed) => return,
        };
        if send(w, &ev).await.is_err() {
            return;
        }
    }
}

/// Forwards every mill status change to subscribers until `shutdown`.
async fn forward_mill(d: Arc<Daemon>, mut shutdown: watch::Receiver<bool>) {
    let mut rx = d.link.status();
    loop {
        tokio::select! {
            r = rx.changed() => {
                if r.is_err() { return; }
                let mill = rx.borrow_and_update().clone();
                d.publish(Event::Mill { mill });
            }
            _ = shutdown.changed() => return,
        }
    }
}

/// Runs the whole daemon (API, queue runner, status events) until `shutdown` turns true,
/// then gives the runner time to record an interrupted job.
pub async fn run(
    d: Arc<Daemon>,
    listeners: Listeners,
    shutdown: watch::Receiver<bool>,
) -> Result<(), DaemonError> {
    let runner = tokio::spawn(super::runner::run_queue(d.clone(), shutdown.clone()));
    let fwd = tokio::spawn(forward_mill(d.clone(), shutdown.clone()));
    let served = serve(d.clone(), listeners, shutdown).await;
    if tokio::time::timeout(super::runner::SHUTDOWN_GRACE, runner)
        .await
        .is_err()
    {
        tracing::error!("the job runner did not stop in time");
    }
    fwd.abort();
    served
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tcp_cap_leaves_descriptors_for_the_rest() {
        assert_eq!(fitted_cap(1000, Some(256)), 192);
        assert_eq!(fitted_cap(64, Some(256)), 64);
        assert_eq!(fitted_cap(64, Some(10)), 1);
        assert_eq!(fitted_cap(64, None), 64);
    }
}
