//! Rate limits for log lines that can repeat: an error met in a loop (a full disk, no file
//! descriptors left) must not fill the disk with the same line.
//!
//! A [`RateLimit`] lets `burst` events through per `window` and counts the rest; the next
//! event let through reports how many were held back, so nothing goes unsaid. It can live in
//! a `static` next to the log call it guards.

use std::sync::Mutex;
use std::time::{Duration, Instant};

#[derive(Debug)]
struct Window {
    start: Option<Instant>,
    passed: u32,
    suppressed: u64,
}

#[derive(Debug)]
pub struct RateLimit {
    burst: u32,
    window: Duration,
    state: Mutex<Window>,
}

/// Whether to log an event now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Permit {
    /// Log it, and say that `suppressed` like it were left out before it (when not 0).
    Log { suppressed: u64 },
    /// Leave it out.
    Quiet,
}

impl RateLimit {
    pub const fn new(burst: u32, window: Duration) -> RateLimit {
        RateLimit {
            burst,
            window,
            state: Mutex::new(Window {
                start: None,
                passed: 0,
                suppressed: 0,
            }),
        }
    }

    /// The limit for daemon log lines: a few a second.
    pub const fn per_second() -> RateLimit {
        RateLimit::new(3, Duration::from_secs(1))
    }

    pub fn check(&self) -> Permit {
        self.check_at(Instant::now())
    }

    pub fn check_at(&self, now: Instant) -> Permit {
        // A poisoned lock only means another logger panicked: the counts are still usable.
        let mut w = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let expired = w
            .start
            .is_none_or(|s| now.saturating_duration_since(s) >= self.window);
        if expired {
            w.start = Some(now);
            w.passed = 0;
        }
        if w.passed < self.burst {
            w.passed += 1;
            Permit::Log {
                suppressed: std::mem::take(&mut w.suppressed),
            }
        } else {
            w.suppressed += 1;
            Permit::Quiet
        }
    }
}

/// Logs at `error` level through `limit`, noting how many lines it held back.
#[macro_export]
macro_rules! limited_error {
    ($limit:expr, $($arg:tt)+) => {
        match $limit.check() {
            $crate::daemon::ratelimit::Permit::Log { suppressed: 0 } => tracing::error!($($arg)+),
            $crate::daemon::ratelimit::Permit::Log { suppressed } => {
                tracing::error!("{} ({suppressed} similar lines left out)", format_args!($($arg)+))
            }
            $crate::daemon::ratelimit::Permit::Quiet => {}
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_per_window_then_the_count_of_the_rest() {
        let l = RateLimit::new(3, Duration::from_secs(1));
        let t0 = Instant::now();
        let first: Vec<Permit> = (0..1000).map(|_| l.check_at(t0)).collect();
        assert_eq!(
            first.iter().filter(|p| **p != Permit::Quiet).count(),
            3,
            "a thousand events in one instant log three lines"
        );
        assert_eq!(l.check_at(t0 + Duration::from_millis(999)), Permit::Quiet);
        assert_eq!(
            l.check_at(t0 + Duration::from_secs(1)),
            Permit::Log { suppressed: 998 }
        );
        assert_eq!(
            l.check_at(t0 + Duration::from_secs(1)),
            Permit::Log { suppressed: 0 }
        );
    }
}
