//! Seeded, scriptable fault injection.
//!
//! Grammar of `--faults SPEC`: comma-separated items, in any order.
//!
//! | item | meaning |
//! |---|---|
//! | `drop-rx=P` / `drop-tx=P` | lose each received / sent byte with probability P |
//! | `corrupt-rx=P` / `corrupt-tx=P` | flip one random bit of each byte with probability P |
//! | `delay-ok=DUR` | hold every `ok` / `error:N` back by DUR (simulated time) |
//! | `withhold-ok@K` | never answer line K (it is still executed) |
//! | `error@K=N` | answer line K with `error:N` instead of executing it |
//! | `alarm@K=N` | raise `ALARM:N` when line K arrives (the line is then refused like GRBL in alarm) |
//! | `alarm-at=DUR:N` | raise `ALARM:N` at simulated time DUR |
//! | `disconnect@K` or `disconnect@K=DUR` | on line K close the port, come back after DUR (default 500ms) on a new pty behind the same link path |
//! | `stall@K` or `stall@K=DUR` | from line K stop answering and reading (for DUR, default until the next connection) |
//! | `reset@K` | spontaneous reset on line K: the mill reboots (banner, buffers flushed) |
//! | `door@K` or `door@K=DUR` | on line K the safety door opens (the switch, in a build with `+`; else the 0x84 command), closing after DUR (default: it stays open) |
//! | `seed=S` | RNG seed (u64, default 0) |
//!
//! Lines are counted from 1 as the mill takes them from its RX buffer, over the whole run.
//! DUR is a number with unit `ms` or `s` (`5ms`, `12.5s`).

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// A fault spec item that could not be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid fault item {item:?}: {why}")]
pub struct FaultParseError {
    pub item: String,
    pub why: String,
}

/// The parsed fault script.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultSpec {
    pub drop_rx: f64,
    pub drop_tx: f64,
    pub corrupt_rx: f64,
    pub corrupt_tx: f64,
    pub delay_ok: f64,
    pub withhold_ok: Vec<u64>,
    pub error_at: Vec<(u64, u8)>,
    pub alarm_at_line: Vec<(u64, u8)>,
    pub alarm_at_time: Vec<(f64, u8)>,
    pub disconnect_at: Vec<(u64, f64)>,
    pub stall_at: Vec<(u64, Option<f64>)>,
    pub reset_at: Vec<u64>,
    pub door_at: Vec<(u64, Option<f64>)>,
    pub seed: u64,
}

fn parse_dur(s: &str) -> Option<f64> {
    let (num, mul) = if let Some(v) = s.strip_suffix("ms") {
        (v, 1e-3)
    } else if let Some(v) = s.strip_suffix('s') {
        (v, 1.0)
    } else {
        return None;
    };
    let v: f64 = num.trim().parse().ok()?;
    (v.is_finite() && v >= 0.0).then_some(v * mul)
}

impl std::str::FromStr for FaultSpec {
    type Err = FaultParseError;
    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let mut f = FaultSpec::default();
        for raw in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let err = |why: &str| FaultParseError {
                item: raw.to_string(),
                why: why.to_string(),
            };
            let prob = |v: &str| -> Result<f64, FaultParseError> {
                match v.parse::<f64>() {
                    Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
                    _ => Err(err("probability must be a number in 0..=1")),
                }
            };
            let line = |v: &str| -> Result<u64, FaultParseError> {
                match v.parse::<u64>() {
                    Ok(k) if k >= 1 => Ok(k),
                    _ => Err(err("line number must be an integer ≥ 1")),
                }
            };
            let code = |v: &str| -> Result<u8, FaultParseError> {
                v.parse::<u8>()
                    .map_err(|_| err("code must be an integer 0..=255"))
            };
            let dur =
                |v: &str| parse_dur(v).ok_or_else(|| err("duration must be like 5ms or 2.5s"));
            if let Some((key, val)) = raw.split_once('=').filter(|(k, _)| !k.contains('@')) {
                match key {
                    "drop-rx" => f.drop_rx = prob(val)?,
                    "drop-tx" => f.drop_tx = prob(val)?,
                    "corrupt-rx" => f.corrupt_rx = prob(val)?,
                    "corrupt-tx" => f.corrupt_tx = prob(val)?,
                    "delay-ok" => f.delay_ok = dur(val)?,
                    "seed" => f.seed = val.parse().map_err(|_| err("seed must be a u64"))?,
                    "alarm-at" => {
                        let (t, n) = val
                            .split_once(':')
                            .ok_or_else(|| err("expected alarm-at=DUR:N"))?;
                        f.alarm_at_time.push((dur(t)?, code(n)?));
                    }
                    _ => return Err(err("unknown item")),
                }
                continue;
            }
            let (key, rest) = raw.split_once('@').ok_or_else(|| err("unknown item"))?;
            let (k, val) = match rest.split_once('=') {
                Some((k, v)) => (line(k)?, Some(v)),
                None => (line(rest)?, None),
            };
            match (key, val) {
                ("withhold-ok", None) => f.withhold_ok.push(k),
                ("error", Some(v)) => f.error_at.push((k, code(v)?)),
                ("alarm", Some(v)) => f.alarm_at_line.push((k, code(v)?)),
                ("disconnect", v) => f
                    .disconnect_at
                    .push((k, v.map(dur).transpose()?.unwrap_or(0.5))),
                ("stall", v) => f.stall_at.push((k, v.map(dur).transpose()?)),
                ("reset", None) => f.reset_at.push(k),
                ("door", v) => f.door_at.push((k, v.map(dur).transpose()?)),
                ("error" | "alarm", None) => return Err(err("needs =N")),
                _ => return Err(err("unknown item or unexpected value")),
            }
        }
        Ok(f)
    }
}

/// What a line-triggered fault asks the mill or the server to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LineFault {
    Error(u8),
    Alarm(u8),
    WithholdOk,
    Disconnect(f64),
    Stall(Option<f64>),
    Reset,
    /// The door opens (closing after this many seconds, if given).
    Door(Option<f64>),
}

/// A logged fault, for tests and reports.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultEvent {
    /// Simulated time, s.
    pub time: f64,
    /// Line count at the time.
    pub line: u64,
    pub what: String,
}

/// The fault script plus its RNG and log.
#[derive(Debug, Clone)]
pub struct Faults {
    pub spec: FaultSpec,
    rng: Pcg64,
    pub log: Vec<FaultEvent>,
    fired_alarm_times: Vec<bool>,
}

impl Faults {
    pub fn new(spec: FaultSpec) -> Self {
        let n = spec.alarm_at_time.len();
        Faults {
            rng: Pcg64::seed_from_u64(spec.seed),
            spec,
            log: Vec::new(),
            fired_alarm_times: vec![false; n],
        }
    }

    /// No faults at all (the fast path).
    pub fn is_empty(&self) -> bool {
        self.spec
            == FaultSpec {
                seed: self.spec.seed,
                ..FaultSpec::default()
            }
    }

    fn mangle(&mut self, bytes: &[u8], drop: f64, corrupt: f64, dir: &str, now: f64) -> Vec<u8> {
        if drop == 0.0 && corrupt == 0.0 {
            return bytes.to_vec();
        }
        let mut out = Vec::with_capacity(bytes.len());
        for &b in bytes {
            if drop > 0.0 && self.rng.random_bool(drop) {
                self.log.push(FaultEvent {
                    time: now,
                    line: 0,
                    what: format!("drop-{dir} {b:#04x}"),
                });
                continue;
            }
            if corrupt > 0.0 && self.rng.random_bool(corrupt) {
                let c = b ^ (1 << self.rng.random_range(0..8));
                self.log.push(FaultEvent {
                    time: now,
                    line: 0,
                    what: format!("corrupt-{dir} {b:#04x}->{c:#04x}"),
                });
                out.push(c);
                continue;
            }
            out.push(b);
        }
        out
    }

    /// Bytes from the sender, after drop/corrupt.
    pub fn rx(&mut self, bytes: &[u8], now: f64) -> Vec<u8> {
        let (d, c) = (self.spec.drop_rx, self.spec.corrupt_rx);
        self.mangle(bytes, d, c, "rx", now)
    }

    /// Bytes to the sender, after drop/corrupt.
    pub fn tx(&mut self, bytes: &[u8], now: f64) -> Vec<u8> {
        let (d, c) = (self.spec.drop_tx, self.spec.corrupt_tx);
        self.mangle(bytes, d, c, "tx", now)
    }

    /// Faults due at line `k` (1-based), logged.
    pub fn at_line(&mut self, k: u64, now: f64) -> Vec<LineFault> {
        let s = &self.spec;
        let mut v = Vec::new();
        v.extend(
            s.error_at
                .iter()
                .filter(|e| e.0 == k)
                .map(|e| LineFault::Error(e.1)),
        );
        v.extend(
            s.alarm_at_line
                .iter()
                .filter(|e| e.0 == k)
                .map(|e| LineFault::Alarm(e.1)),
        );
        v.extend(
            s.withhold_ok
                .iter()
                .filter(|&&e| e == k)
                .map(|_| LineFault::WithholdOk),
        );
        v.extend(
            s.disconnect_at
                .iter()
                .filter(|e| e.0 == k)
                .map(|e| LineFault::Disconnect(e.1)),
        );
        v.extend(
            s.stall_at
                .iter()
                .filter(|e| e.0 == k)
                .map(|e| LineFault::Stall(e.1)),
        );
        v.extend(
            s.reset_at
                .iter()
                .filter(|&&e| e == k)
                .map(|_| LineFault::Reset),
        );
        v.extend(
            s.door_at
                .iter()
                .filter(|e| e.0 == k)
                .map(|e| LineFault::Door(e.1)),
        );
        for f in &v {
            self.log.push(FaultEvent {
                time: now,
                line: k,
                what: format!("{f:?}"),
            });
        }
        v
    }

    /// Timed alarms that fall due by `now` (each fires once).
    pub fn timed_alarms(&mut self, now: f64, line: u64) -> Vec<u8> {
        let mut v = Vec::new();
        for (i, &(t, n)) in self.spec.alarm_at_time.iter().enumerate() {
            if !self.fired_alarm_times[i] && now >= t {
                self.fired_alarm_times[i] = true;
                v.push(n);
                self.log.push(FaultEvent {
                    time: now,
                    line,
                    what: format!("alarm-at {t}s: ALARM:{n}"),
                });
            }
        }
        v
    }

    /// The earliest timed alarm not yet fired.
    pub fn next_timed(&self) -> Option<f64> {
        self.spec
            .alarm_at_time
            .iter()
            .zip(&self.fired_alarm_times)
            .filter(|(_, &f)| !f)
            .map(|(&(t, _), _)| t)
            .reduce(f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_documented_example() {
        let f: FaultSpec = "drop-rx=0.001,corrupt-tx=0.0005,delay-ok=5ms,error@120=20,alarm@300=2,alarm-at=12.5s:1,disconnect@500,stall@800,reset@1000,seed=7"
            .parse()
            .unwrap();
        assert_eq!(f.drop_rx, 0.001);
        assert_eq!(f.corrupt_tx, 0.0005);
        assert!((f.delay_ok - 0.005).abs() < 1e-12);
        assert_eq!(f.error_at, vec![(120, 20)]);
        assert_eq!(f.alarm_at_line, vec![(300, 2)]);
        assert_eq!(f.alarm_at_time, vec![(12.5, 1)]);
        assert_eq!(f.disconnect_at, vec![(500, 0.5)]);
        assert_eq!(f.stall_at, vec![(800, None)]);
        assert_eq!(f.reset_at, vec![1000]);
        assert_eq!(f.seed, 7);
        let f: FaultSpec = "door@3,door@9=2s".parse().unwrap();
        assert_eq!(f.door_at, vec![(3, None), (9, Some(2.0))]);
    }

    #[test]
    fn rejects_bad_items() {
        for bad in [
            "drop-rx=2",
            "error@0=20",
            "error@5",
            "delay-ok=5",
            "bogus",
            "alarm-at=3s",
            "door@4=x",
            "stall@x",
        ] {
            assert!(bad.parse::<FaultSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn seeded_drops_repeat() {
        let spec: FaultSpec = "drop-rx=0.3,seed=3".parse().unwrap();
        let data = vec![b'a'; 1000];
        let a = Faults::new(spec.clone()).rx(&data, 0.0);
        let b = Faults::new(spec).rx(&data, 0.0);
        assert_eq!(a, b);
        assert!(a.len() > 600 && a.len() < 800, "{}", a.len());
    }
}
