//! Keeps a repeated log line from flooding the log.
//!
//! A loop that fails the same way again and again (an accept meeting "too many open files",
//! a client reconnecting in a tight loop) would otherwise write millions of identical lines
//! and fill the disk. Each kind of line has a key; at most [`RateLimiter::burst`] lines per
//! key are let through per window, and the first line let through after a quiet spell says
//! how many were left out meanwhile, so nothing goes unnoticed.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Lines per key and window of the daemon's shared limiter.
pub const LOG_BURST: u32 = 3;
pub const LOG_WINDOW: Duration = Duration::from_secs(1);

#[derive(Debug)]
struct Slot {
    window_start: Instant,
    in_window: u32,
    suppressed: u64,
}

#[derive(Debug)]
pub struct RateLimiter {
    window: Duration,
    burst: u32,
    slots: Mutex<HashMap<String, Slot>>,
}

/// Whether a line may be written now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Write it; `suppressed` lines of this key were left out before it.
    Write {
        suppressed: u64,
    },
    Drop,
}

impl RateLimiter {
    pub fn new(burst: u32, window: Duration) -> RateLimiter {
        RateLimiter {
            window,
            burst: burst.max(1),
            slots: Mutex::new(HashMap::new()),
        }
    }

    pub fn burst(&self) -> u32 {
        self.burst
    }

    pub fn check(&self, key: &str) -> Verdict {
        self.check_at(key, Instant::now())
    }

    /// [`RateLimiter::check`] at a given instant (tests drive the clock).
    pub fn check_at(&self, key: &str, now: Instant) -> Verdict {
        // A poisoned map only means a panic elsewhere while it was held: keep limiting.
        let mut slots = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        if slots.len() > 10_000 {
            // Keys come from code, not from clients; this only bounds a mistake.
            slots.retain(|_, s| now.duration_since(s.window_start) < self.window);
        }
        let slot = slots.entry(key.to_string()).or_insert(Slot {
            window_start: now,
            in_window: 0,
            suppressed: 0,
        });
        if now.duration_since(slot.window_start) >= self.window {
            slot.window_start = now;
            slot.in_window = 0;
        }
        if slot.in_window < self.burst {
            slot.in_window += 1;
            let suppressed = std::mem::take(&mut slot.suppressed);
            Verdict::Write { suppressed }
        } else {
            slot.suppressed += 1;
            Verdict::Drop
        }
    }
}

/// The limiter the daemon's log lines share.
pub fn log_limiter() -> &'static RateLimiter {
    static L: OnceLock<RateLimiter> = OnceLock::new();
    L.get_or_init(|| RateLimiter::new(LOG_BURST, LOG_WINDOW))
}

/// A `tracing` event at `$level` through [`log_limiter`] under `$key`; the first line let
/// through after others were left out says how many.
#[macro_export]
macro_rules! log_limited {
    ($level:ident, $key:expr, $($arg:tt)+) => {
        match $crate::daemon::ratelimit::log_limiter().check($key) {
            $crate::daemon::ratelimit::Verdict::Write { suppressed: 0 } => {
                tracing::$level!($($arg)+)
            }
            $crate::daemon::ratelimit::Verdict::Write { suppressed } => {
                tracing::$level!("{} ({suppressed} more like it left out)", format_args!($($arg)+))
            }
            $crate::daemon::ratelimit::Verdict::Drop => {}
        }
    };
}

/// `tracing::error!` through [`log_limiter`] under `key`.
#[macro_export]
macro_rules! error_limited {
    ($key:expr, $($arg:tt)+) => { $crate::log_limited!(error, $key, $($arg)+) };
}

/// `tracing::warn!` through [`log_limiter`] under `key`.
#[macro_export]
macro_rules! warn_limited {
    ($key:expr, $($arg:tt)+) => { $crate::log_limited!(warn, $key, $($arg)+) };
}

/// `tracing::info!` through [`log_limiter`] under `key`.
#[macro_export]
macro_rules! info_limited {
    ($key:expr, $($arg:tt)+) => { $crate::log_limited!(info, $key, $($arg)+) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_per_window_then_the_count_of_what_was_left_out() {
        let l = RateLimiter::new(3, Duration::from_secs(1));
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut written = 0;
        for i in 0..1000u64 {
            if let Verdict::Write { .. } = l.check_at("accept", at(i / 10)) {
                written += 1;
            }
        }
        // 1000 attempts within 100 ms: the burst only.
        assert_eq!(written, 3);
        // Another key is not affected.
        assert_eq!(
            l.check_at("other", at(50)),
            Verdict::Write { suppressed: 0 }
        );
        // The next window lets lines through again, the first one counting the drops.
        assert_eq!(
            l.check_at("accept", at(1000)),
            Verdict::Write { suppressed: 997 }
        );
        assert_eq!(
            l.check_at("accept", at(1001)),
            Verdict::Write { suppressed: 0 }
        );
        assert_eq!(
            l.check_at("accept", at(1002)),
            Verdict::Write { suppressed: 0 }
        );
        assert_eq!(l.check_at("accept", at(1003)), Verdict::Drop);
        // Over ten seconds of a tight loop: at most burst × seconds lines.
        let l = RateLimiter::new(3, Duration::from_secs(1));
        let n = (0..100_000u64)
            .filter(|i| matches!(l.check_at("k", at(i / 10)), Verdict::Write { .. }))
            .count();
        assert_eq!(n, 30);
    }
}
