//! The cover grid's speed and excess on a seeded random surface, for `isomill bench
//! toolpath` (measured, never asserted).

use super::cpu::process_cpu_seconds;
use crate::toolpath::cls::{
    cl_grid_with, lift32, pad_for, sampled_drop, uses_f32, Cells, Cover, Kernel,
};
use crate::toolpath::placement::HeightGrid;
use crate::toolpath::ToolShape;
use serde::Serialize;

/// What [`bench_cl_surface`] measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub size: usize,
    pub pixel_mm: f64,
    pub tool: String,
    pub kernel: String,
    pub threads: usize,
    /// Wall time of the CL computation.
    pub seconds: f64,
    /// Process CPU time (all threads) over the same span, from /proc (Linux; else `None`):
    /// on a loaded machine, `cpu_seconds / threads` is the time on idle cores.
    pub cpu_seconds: Option<f64>,
    pub mean_cl: f64,
    /// CL minus a dense-sampled drop-cutter (a lower bound of the exact one, 4 samples per
    /// pixel) at 200 seeded random nodes: an upper estimate of the conservative excess, mm.
    pub excess_mean: f64,
    pub excess_max: f64,
    /// The smallest such difference: negative would be a gouge (never seen).
    pub excess_min: f64,
    /// [`Kernel::Scan32`]'s stated margin `M` (values at most `2·M` above the exact f64 cell-max
    /// result, never below), mm, and the largest difference measured against that f64 result
    /// (the f64 scan, run after the timing). `None` where the kernel ran in f64 (exact).
    pub margin_mm: Option<f64>,
    pub over_f64_max: Option<f64>,
    pub over_f64_min: Option<f64>,
}

/// Times the CL surface of a `size`×`size` seeded random height grid at `pixel_mm` (no
/// assertion: for `isomill bench toolpath`).
pub fn bench_cl_surface(
    size: usize,
    pixel_mm: f64,
    tool: &ToolShape,
    kernel: Kernel,
) -> BenchReport {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    let n = size.max(2);
    let mut h = vec![0.0; n * n];
    let (fa, fb) = (rng.random_range(0.01..0.05), rng.random_range(0.01..0.05));
    for r in 0..n {
        for c in 0..n {
            h[r * n + c] = 3.0 * ((c as f64 * fa).sin() * (r as f64 * fb).cos())
                + 0.05 * rng.random_range(-1.0..1.0);
        }
    }
    let hg = HeightGrid {
        width: n,
        height: n,
        spacing: pixel_mm,
        x0: 0.0,
        y0: 0.0,
        h,
        outside: -4.0,
    };
    let cover = Cover {
        ax: 0,
        ay: 0,
        slack: 0.0,
    };
    let c0 = process_cpu_seconds();
    let t0 = std::time::Instant::now();
    let cells = Cells::new(&hg, pad_for(tool, pixel_mm, cover));
    let cl = cl_grid_with(&hg, &cells, tool, cover, kernel);
    let seconds = t0.elapsed().as_secs_f64();
    let cpu_seconds = c0.zip(process_cpu_seconds()).map(|(a, b)| b - a);
    let narrow = uses_f32(tool, pixel_mm, cover, kernel)
        .then(|| lift32(&cells, tool, cover))
        .flatten();
    let (over_f64_max, over_f64_min) = match narrow {
        Some(_) => {
            let exact = cl_grid_with(&hg, &cells, tool, cover, Kernel::Scan);
            let d = cl.z.iter().zip(&exact.z).map(|(a, b)| a - b);
            let (lo, hi) = d.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
            (Some(hi), Some(lo))
        }
        None => (None, None),
    };
    let (mut sum, mut max, mut min) = (0.0, f64::NEG_INFINITY, f64::INFINITY);
    let probes = 200;
    for _ in 0..probes {
        let (c, r) = (rng.random_range(0..n), rng.random_range(0..n));
        let (x, y) = hg.node_xy(c as f64, r as f64);
        let lb = sampled_drop(&hg, tool, x, y, 4);
        let d = cl.at(c, r) - lb;
        sum += d;
        max = f64::max(max, d);
        min = f64::min(min, d);
    }
    BenchReport {
        excess_mean: sum / probes as f64,
        excess_max: max,
        excess_min: min,
        margin_mm: narrow,
        over_f64_max,
        over_f64_min,
        size: n,
        pixel_mm,
        tool: tool.to_string(),
        kernel: format!("{kernel:?}"),
        threads: rayon::current_num_threads(),
        seconds,
        cpu_seconds,
        mean_cl: cl.z.iter().sum::<f64>() / cl.z.len() as f64,
    }
}
