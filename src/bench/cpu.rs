//! Process CPU time, to tell a slow renderer from a busy machine: on a shared host the
//! wall-clock rate of a 2-thread render says as much about the neighbours as about the code.
//!
//! Read from `/proc/self/stat` (user + system time of every thread, exited ones included) in
//! clock ticks; Linux fixes the tick the kernel reports there (USER_HZ) at 100 per second on
//! the architectures it ships for. Elsewhere there is no figure (`None`), never a made-up one.
//!
//! [`Clock`] brackets a whole bench with wall and CPU time, the worker-thread count and the
//! load average (`/proc/loadavg`) at both ends, so that a figure taken on a busy machine says
//! so.

/// User + system CPU seconds this process has used so far, if the platform tells.
pub fn process_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    parse_stat(&text)
}

const USER_HZ: f64 = 100.0;

/// Below this a CPU-time figure is mostly tick rounding (±10 ms).
pub const MIN_MEANINGFUL_SECONDS: f64 = 0.1;

/// utime and stime are fields 14 and 15; the command name (field 2) is parenthesised and may
/// hold spaces, so counting starts after its closing parenthesis (at field 3).
fn parse_stat(text: &str) -> Option<f64> {
    let rest = &text[text.rfind(')')? + 1..];
    let mut fields = rest.split_ascii_whitespace().skip(11);
    let utime: u64 = fields.next()?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some((utime + stime) as f64 / USER_HZ)
}

/// The 1, 5 and 15 minute load averages, if the platform tells.
pub fn load_average() -> Option<[f64; 3]> {
    parse_loadavg(&std::fs::read_to_string("/proc/loadavg").ok()?)
}

fn parse_loadavg(text: &str) -> Option<[f64; 3]> {
    let mut it = text.split_ascii_whitespace().map(|t| t.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// Wall and CPU time of a stretch of work, with the machine's state around it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Clock {
    pub wall_seconds: f64,
    pub cpu_seconds: Option<f64>,
    /// Worker threads of the renders that use the default pool.
    pub threads: usize,
    /// Cores the machine offers this process.
    pub cores: usize,
    pub load_average_start: Option<[f64; 3]>,
    pub load_average_end: Option<[f64; 3]>,
}

/// A running [`Clock`].
pub struct Started {
    wall: std::time::Instant,
    cpu: Option<f64>,
    load: Option<[f64; 3]>,
}

impl Clock {
    pub fn start() -> Started {
        Started {
            wall: std::time::Instant::now(),
            cpu: process_cpu_seconds(),
            load: load_average(),
        }
    }

    /// Whether the 1-minute load average ever exceeded the cores: other work competed.
    pub fn busy(&self) -> bool {
        [self.load_average_start, self.load_average_end]
            .iter()
            .flatten()
            .any(|l| l[0] > self.cores as f64)
    }

    /// One line for the text output.
    pub fn describe(&self) -> String {
        let load = |l: Option<[f64; 3]>| {
            l.map_or("unknown".into(), |l| {
                format!("{:.2} {:.2} {:.2}", l[0], l[1], l[2])
            })
        };
        let cpu = self
            .cpu_seconds
            .map_or("unknown".into(), |c| format!("{c:.2} s"));
        format!(
            "wall {:.2} s, CPU {cpu}, {} worker threads on {} cores; load average {} at the start, {} at the end{}",
            self.wall_seconds,
            self.threads,
            self.cores,
            load(self.load_average_start),
            load(self.load_average_end),
            if self.busy() {
                " (busy machine: other work shared the cores, times are inflated)"
            } else {
                ""
            }
        )
    }
}

impl Started {
    pub fn stop(self) -> Clock {
        let cpu = match (self.cpu, process_cpu_seconds()) {
            (Some(a), Some(b)) => Some(b - a),
            _ => None,
        };
        Clock {
            wall_seconds: self.wall.elapsed().as_secs_f64(),
            cpu_seconds: cpu,
            threads: rayon::current_num_threads(),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            load_average_start: self.load,
            load_average_end: load_average(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn load_average_and_clock() {
        assert_eq!(
            parse_loadavg("3.48 2.46 1.77 5/160 1705\n"),
            Some([3.48, 2.46, 1.77])
        );
        assert_eq!(parse_loadavg("3.48 x"), None);
        let mut c = Clock::start().stop();
        assert!(c.wall_seconds >= 0.0 && c.threads >= 1 && c.cores >= 1);
        c.cores = 2;
        c.load_average_start = Some([1.0, 1.0, 1.0]);
        c.load_average_end = Some([1.5, 1.0, 1.0]);
        assert!(!c.busy() && !c.describe().contains("busy"));
        c.load_average_end = Some([3.5, 1.0, 1.0]);
        assert!(c.busy());
        let d = c.describe();
        assert!(
            d.contains("load average 1.00 1.00 1.00 at the start, 3.50"),
            "{d}"
        );
        assert!(d.contains("busy machine"), "{d}");
    }

    #[test]
    fn parses_user_and_system_ticks() {
        let line = "4242 (my (odd) name) R 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 3 0 100";
        assert_eq!(parse_stat(line), Some(3.0));
        assert_eq!(parse_stat("garbage"), None);
        assert_eq!(parse_stat("1 (x) R 1 2"), None);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn own_cpu_time_is_readable_and_does_not_go_back() {
        let a = process_cpu_seconds().unwrap();
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        let b = process_cpu_seconds().unwrap();
        assert!(b >= a && a >= 0.0);
    }
}
