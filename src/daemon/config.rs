//! The daemon's configuration file (`isomill.toml`), checked into a typed [`Settings`].
//!
//! Parsing is two steps on purpose: serde refuses unknown fields and wrong types (with the
//! line), then `validate` checks meaning field by field, so every error names the file and
//! the dotted field it is about.
//!
//! ```toml
//! [serial]
//! port = "/dev/ttyUSB0"        # or the simulator's pty link
//! baud = 115200                # 9600 … 1000000, GRBL's usual rates
//!
//! [machine]
//! travel_mm = [300, 200, 80]   # $130, $131, $132 (checked against the mill's $$)
//! safe_z_mm = 5
//! require_soft_limits = true   # default: jobs run only with the mill's $20=1
//!
//! [tools.ball3]
//! shape = "ball:3"             # flat:D, ball:D, bull:D,r (mm)
//! feed_mm_min = 800
//! plunge_mm_min = 200
//! rpm = 12000
//!
//! [storage]
//! data_dir = "/var/lib/isomill"
//! input_dirs = ["/srv/ct"]     # volumes and G-code may only come from here
//! max_voxels = 268435456       # optional; default: a quarter of the memory / 4 bytes
//!
//! [api]
//! socket = "/run/isomill/api.sock"
//! socket_mode = 0o660          # default 0o600
//! socket_group = "isomill"     # optional
//!
//! [api.tcp]                    # optional; loopback unless allow_remote = true
//! listen = "127.0.0.1:7878"
//! token_file = "/etc/isomill/token"   # or token = "…" (16+ characters)
//! auth_timeout_ms = 5000       # optional: a client that has not shown the token is closed
//! max_connections = 64         # optional: TCP clients served at once; more are refused
//!
//! [timing]                     # all optional, milliseconds
//! status_poll_ms = 200
//! banner_timeout_ms = 5000
//! watchdog_ms = 10000
//! dead_after_polls = 10
//! reconnect_min_ms = 500
//! reconnect_max_ms = 30000
//! link_wait_ms = 60000         # a job ready to stream waits this long for the mill link
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use thiserror::Error;

use super::tool::{ToolError, ToolSpec};

/// Baud rates a GRBL board is built for; anything else is almost certainly a typo.
pub const BAUDS: [u32; 9] = [
    9600, 19200, 38400, 57600, 115200, 230400, 250000, 500000, 1000000,
];

/// Shortest accepted TCP token: a guessable token on a network port is no protection.
pub const MIN_TOKEN_LEN: usize = 16;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{file}: {error}")]
    Read {
        file: PathBuf,
        error: std::io::Error,
    },
    #[error("{file}: line {line}: {message}")]
    Syntax {
        file: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{file}: {field}: {message}")]
    Field {
        file: PathBuf,
        field: String,
        message: String,
    },
}

impl ConfigError {
    /// The dotted field an error is about, if it is about one.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Field { field, .. } => Some(field),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub serial: SerialSettings,
    pub machine: MachineSettings,
    pub tools: BTreeMap<String, ToolSpec>,
    pub storage: StorageSettings,
    pub api: ApiSettings,
    pub timing: Timing,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SerialSettings {
    pub port: PathBuf,
    pub baud: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MachineSettings {
    /// Maximum travel per axis, mm (GRBL `$130`, `$131`, `$132`).
    pub travel_mm: [f64; 3],
    /// Height above the stock top used for rapids, mm.
    pub safe_z_mm: f64,
    /// Jobs run only on a mill that reports soft limits on (`$20=1`): GRBL then refuses a
    /// target beyond its travel before moving, the last guard against a line damaged on the
    /// wire.
    pub require_soft_limits: bool,
}

impl MachineSettings {
    /// Where the tool may go: GRBL's `−$13x … 0`, with the work origin taken at machine zero.
    pub fn envelope(&self) -> crate::toolpath::MachineEnvelope {
        crate::toolpath::MachineEnvelope::from_grbl(self.travel_mm, [0.0; 3])
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct StorageSettings {
    /// Where job directories and the queue state live.
    pub data_dir: PathBuf,
    /// Directories input volumes and G-code files may come from (canonical paths).
    pub input_dirs: Vec<PathBuf>,
    /// Largest volume a render job may load, in voxels (see `volume::limits`).
    pub max_voxels: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ApiSettings {
    pub socket: PathBuf,
    /// Permission bits of the socket file.
    pub socket_mode: u32,
    /// Group given to the socket file (numeric gid or a name from /etc/group).
    pub socket_group: Option<String>,
    pub tcp: Option<TcpSettings>,
}

#[derive(Clone, PartialEq)]
pub struct TcpSettings {
    pub listen: SocketAddr,
    pub token: String,
    /// How long a client may take to present the token before it is closed.
    pub auth_timeout: Duration,
    /// TCP clients served at once; a client beyond is refused at once.
    pub max_connections: usize,
}

impl fmt::Debug for TcpSettings {
    // The token must never reach a log line.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TcpSettings")
            .field("listen", &self.listen)
            .field("token", &"<redacted>")
            .field("auth_timeout", &self.auth_timeout)
            .field("max_connections", &self.max_connections)
            .finish()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Timing {
    pub status_poll: Duration,
    /// How long to wait for the `Grbl 1.1x` banner after opening or resetting.
    pub banner_timeout: Duration,
    /// No progress and no status for this long while streaming: hold and fail.
    pub watchdog: Duration,
    /// Missing this many status polls in a row means the link is dead.
    pub dead_after_polls: u32,
    pub reconnect_min: Duration,
    pub reconnect_max: Duration,
    /// How long a job ready to stream waits for the mill link to come up (just after start,
    /// during a reconnect) before it fails.
    pub link_wait: Duration,
}

// ---- the file as written -------------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    serial: RawSerial,
    machine: RawMachine,
    #[serde(default)]
    tools: BTreeMap<String, RawTool>,
    storage: RawStorage,
    api: RawApi,
    #[serde(default)]
    timing: RawTiming,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSerial {
    port: PathBuf,
    #[serde(default = "default_baud")]
    baud: i64,
}

fn default_baud() -> i64 {
    115200
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMachine {
    travel_mm: Vec<f64>,
    safe_z_mm: f64,
    #[serde(default = "default_true")]
    require_soft_limits: bool,
}

fn default_true() -> bool {
    true
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTool {
    shape: String,
    feed_mm_min: f64,
    plunge_mm_min: f64,
    rpm: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStorage {
    data_dir: PathBuf,
    #[serde(default)]
    input_dirs: Vec<PathBuf>,
    max_voxels: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawApi {
    socket: PathBuf,
    #[serde(default = "default_mode")]
    socket_mode: i64,
    socket_group: Option<String>,
    tcp: Option<RawTcp>,
}

fn default_mode() -> i64 {
    0o600
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTcp {
    listen: String,
    #[serde(default)]
    allow_remote: bool,
    token: Option<String>,
    token_file: Option<PathBuf>,
    auth_timeout_ms: Option<i64>,
    max_connections: Option<i64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTiming {
    status_poll_ms: Option<i64>,
    banner_timeout_ms: Option<i64>,
    watchdog_ms: Option<i64>,
    dead_after_polls: Option<i64>,
    reconnect_min_ms: Option<i64>,
    reconnect_max_ms: Option<i64>,
    link_wait_ms: Option<i64>,
}

// ---- loading and checking ------------------------------------------------------------

/// Reads and checks a configuration file. Relative paths inside are taken relative to the
/// file's directory, so a config works wherever the daemon is started from.
pub fn load(path: &Path) -> Result<Settings, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
        file: path.to_path_buf(),
        error,
    })?;
    let base = path.parent().unwrap_or(Path::new("."));
    parse(&text, path, base)
}

/// Parses `text` as if read from `file`; relative paths are resolved against `base`.
pub fn parse(text: &str, file: &Path, base: &Path) -> Result<Settings, ConfigError> {
    let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::Syntax {
        file: file.to_path_buf(),
        line: e.span().map(|s| line_of(text, s.start)).unwrap_or(0),
        message: e.message().trim().to_string(),
    })?;
    validate(raw, file, base)
}

fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

struct Checker<'a> {
    file: &'a Path,
    base: &'a Path,
}

impl Checker<'_> {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> ConfigError {
        ConfigError::Field {
            file: self.file.to_path_buf(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn abs(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base.join(p)
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number > 0, got {v}")))
        }
    }

    fn millis(
        &self,
        field: &str,
        v: Option<i64>,
        default: u64,
        range: (u64, u64),
    ) -> Result<Duration, ConfigError> {
        let ms = match v {
            None => default,
            Some(v) if v >= range.0 as i64 && v <= range.1 as i64 => v as u64,
            Some(v) => {
                return Err(self.err(
                    field,
                    format!("must be between {} and {} ms, got {v}", range.0, range.1),
                ))
            }
        };
        Ok(Duration::from_millis(ms))
    }
}

fn validate(raw: RawConfig, file: &Path, base: &Path) -> Result<Settings, ConfigError> {
    let c = Checker { file, base };

    if raw.serial.port.as_os_str().is_empty() {
        return Err(c.err("serial.port", "must not be empty"));
    }
    let baud = u32::try_from(raw.serial.baud)
        .ok()
        .filter(|b| BAUDS.contains(b))
        .ok_or_else(|| {
            let list: Vec<String> = BAUDS.iter().map(|b| b.to_string()).collect();
            c.err(
                "serial.baud",
                format!(
                    "must be one of {}, got {}",
                    list.join(", "),
                    raw.serial.baud
                ),
            )
        })?;

    let travel: [f64; 3] = raw.machine.travel_mm.as_slice().try_into().map_err(|_| {
        c.err(
            "machine.travel_mm",
            format!(
                "must list 3 numbers (X, Y, Z as in $130..$132), got {}",
                raw.machine.travel_mm.len()
            ),
        )
    })?;
    for (axis, v) in ["x", "y", "z"].iter().zip(travel) {
        c.positive(&format!("machine.travel_mm.{axis}"), v)?;
    }
    let safe_z = c.positive("machine.safe_z_mm", raw.machine.safe_z_mm)?;
    if safe_z >= travel[2] {
        return Err(c.err(
            "machine.safe_z_mm",
            format!(
                "{safe_z} mm must be less than the Z travel {} mm",
                travel[2]
            ),
        ));
    }

    let mut tools = BTreeMap::new();
    for (name, t) in raw.tools {
        let field = |f: &str| format!("tools.{name}.{f}");
        if !name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
        {
            return Err(c.err(
                format!("tools.{name}"),
                "tool names use letters, digits, - and _",
            ));
        }
        let spec =
            ToolSpec::new(&t.shape, t.feed_mm_min, t.plunge_mm_min, t.rpm).map_err(
                |e| match e {
                    ToolError::Shape(m) => c.err(field("shape"), m),
                    ToolError::Field { field: f, message } => c.err(field(f), message),
                },
            )?;
        tools.insert(name, spec);
    }

    if raw.storage.data_dir.as_os_str().is_empty() {
        return Err(c.err("storage.data_dir", "must not be empty"));
    }
    let data_dir = c.abs(&raw.storage.data_dir);
    let mut input_dirs = Vec::new();
    for (i, d) in raw.storage.input_dirs.iter().enumerate() {
        // Canonical now, so later prefix checks compare like with like.
        let canon = std::fs::canonicalize(c.abs(d)).map_err(|e| {
            c.err(
                format!("storage.input_dirs[{i}]"),
                format!("{}: {e}", d.display()),
            )
        })?;
        if !canon.is_dir() {
            return Err(c.err(
                format!("storage.input_dirs[{i}]"),
                format!("{} is not a directory", d.display()),
            ));
        }
        input_dirs.push(canon);
    }
    let max_voxels = match raw.storage.max_voxels {
        None => crate::volume::limits::default_max_voxels(),
        Some(n) if n >= 1 => n as u64,
        Some(n) => return Err(c.err("storage.max_voxels", format!("must be at least 1, got {n}"))),
    };

    if raw.api.socket.as_os_str().is_empty() {
        return Err(c.err("api.socket", "must not be empty"));
    }
    let socket_mode = u32::try_from(raw.api.socket_mode)
        .ok()
        .filter(|m| *m <= 0o777 && m & 0o600 == 0o600 && m & 0o007 == 0)
        .ok_or_else(|| {
            c.err(
                "api.socket_mode",
                format!(
                    "must give the owner read+write and others nothing (e.g. 0o600, 0o660), got {:#o}",
                    raw.api.socket_mode
                ),
            )
        })?;
    if let Some(g) = &raw.api.socket_group {
        if g.is_empty() {
            return Err(c.err("api.socket_group", "must not be empty"));
        }
    }
    let tcp = raw.api.tcp.map(|t| check_tcp(&c, t)).transpose()?;

    let t = &raw.timing;
    let status_poll = c.millis("timing.status_poll_ms", t.status_poll_ms, 200, (10, 5000))?;
    let banner_timeout = c.millis(
        "timing.banner_timeout_ms",
        t.banner_timeout_ms,
        5000,
        (100, 60_000),
    )?;
    let watchdog = c.millis("timing.watchdog_ms", t.watchdog_ms, 10_000, (500, 600_000))?;
    if watchdog <= status_poll * 2 {
        return Err(c.err(
            "timing.watchdog_ms",
            "must be more than twice timing.status_poll_ms",
        ));
    }
    let dead_after_polls = match t.dead_after_polls {
        None => 10,
        Some(n) if (2..=1000).contains(&n) => n as u32,
        Some(n) => {
            return Err(c.err(
                "timing.dead_after_polls",
                format!("must be between 2 and 1000, got {n}"),
            ))
        }
    };
    let reconnect_min = c.millis(
        "timing.reconnect_min_ms",
        t.reconnect_min_ms,
        500,
        (10, 60_000),
    )?;
    let reconnect_max = c.millis(
        "timing.reconnect_max_ms",
        t.reconnect_max_ms,
        30_000,
        (10, 600_000),
    )?;
    if reconnect_max < reconnect_min {
        return Err(c.err(
            "timing.reconnect_max_ms",
            "must not be less than timing.reconnect_min_ms",
        ));
    }
    let link_wait = c.millis(
        "timing.link_wait_ms",
        t.link_wait_ms,
        60_000,
        (0, 3_600_000),
    )?;

    Ok(Settings {
        serial: SerialSettings {
            port: c.abs(&raw.serial.port),
            baud,
        },
        machine: MachineSettings {
            travel_mm: travel,
            safe_z_mm: safe_z,
            require_soft_limits: raw.machine.require_soft_limits,
        },
        tools,
        storage: StorageSettings {
            data_dir,
            input_dirs,
            max_voxels,
        },
        api: ApiSettings {
            socket: c.abs(&raw.api.socket),
            socket_mode,
            socket_group: raw.api.socket_group,
            tcp,
        },
        timing: Timing {
            status_poll,
            banner_timeout,
            watchdog,
            dead_after_polls,
            reconnect_min,
            reconnect_max,
            link_wait,
        },
    })
}

fn check_tcp(c: &Checker<'_>, t: RawTcp) -> Result<TcpSettings, ConfigError> {
    let listen: SocketAddr = t.listen.parse().map_err(|_| {
        c.err(
            "api.tcp.listen",
            format!(
                "`{}` is not an IP:port address (e.g. 127.0.0.1:7878)",
                t.listen
            ),
        )
    })?;
    if !listen.ip().is_loopback() && !t.allow_remote {
        return Err(c.err(
            "api.tcp.listen",
            format!(
                "{} is not a loopback address; set api.tcp.allow_remote = true to listen on a network",
                listen.ip()
            ),
        ));
    }
    let token = match (t.token, t.token_file) {
        (Some(_), Some(_)) => {
            return Err(c.err("api.tcp.token", "give token or token_file, not both"))
        }
        (None, None) => {
            return Err(c.err(
                "api.tcp.token",
                "a TCP listener requires a token (token or token_file)",
            ))
        }
        (Some(tok), None) => tok,
        (None, Some(p)) => std::fs::read_to_string(c.abs(&p))
            .map_err(|e| c.err("api.tcp.token_file", format!("{}: {e}", p.display())))?
            .trim()
            .to_string(),
    };
    if token.chars().count() < MIN_TOKEN_LEN || token.chars().any(|ch| ch.is_whitespace()) {
        return Err(c.err(
            "api.tcp.token",
            format!("must be at least {MIN_TOKEN_LEN} characters without spaces"),
        ));
    }
    let auth_timeout = c.millis(
        "api.tcp.auth_timeout_ms",
        t.auth_timeout_ms,
        5000,
        (10, 600_000),
    )?;
    let max_connections = match t.max_connections {
        None => 64,
        Some(n) if (1..=10_000).contains(&n) => n as usize,
        Some(n) => {
            return Err(c.err(
                "api.tcp.max_connections",
                format!("must be between 1 and 10000, got {n}"),
            ))
        }
    };
    Ok(TcpSettings {
        listen,
        token,
        auth_timeout,
        max_connections,
    })
}
