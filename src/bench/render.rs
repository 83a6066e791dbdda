//! `isomill bench render`: renders phantoms with known surfaces under every setting of the
//! plan and measures accuracy (against the analytic surface), robustness (fixed steps against
//! the exact search) and throughput, and times the searches alone ([`super::stepping`]).
//! Writes `render.csv`, `render.png`, `misses.csv`, `speed.csv`, `views.csv`, `views.png`,
//! `summary.txt` and `render.json` into the output directory, each as soon as its stage ends.
//! The summary and the JSON say the whole run's wall and CPU time, thread count and load
//! average ([`super::cpu::Clock`]).

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use crate::depthmap::DepthMap;
use crate::render::{render, Interpolant, RenderSettings, RenderStats};
use crate::volume::phantom::{build, Phantom, PhantomSpec};

use super::cpu::process_cpu_seconds as cpu_seconds;
use super::misses::{diff_searches, SearchDiff};
use super::plan::{settings, spacing_for, PhantomCase, Plan, SearchCase};
use super::stepping::{time_searches, SearchTiming};
use super::truth::{measure, ErrorStats, TruthParams};
use super::{tables, targets, BenchError};

/// One accuracy render and its comparison with the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderRun {
    pub phantom: String,
    pub noise_hu: f64,
    pub blur_mm: f64,
    pub spacing: [f64; 3],
    pub interpolant: Interpolant,
    pub search: SearchCase,
    pub width: usize,
    pub height: usize,
    pub stats: RenderStats,
    /// Around the `render` call, for comparison with the renderer's own `stats.seconds`
    /// (both medians over the plan's repeats).
    pub wall_seconds: f64,
    /// Process CPU seconds of the render (median over the repeats), when the platform tells.
    pub cpu_seconds: Option<f64>,
    pub errors: ErrorStats,
    pub params: TruthParams,
}

/// One fixed-step search compared with the exact search on the same phantom and interpolant.
#[derive(Debug, Clone, PartialEq)]
pub struct MissRun {
    pub phantom: String,
    pub noise_hu: f64,
    pub interpolant: Interpolant,
    pub step_mm: f64,
    pub tolerance_mm: f64,
    pub surface_mm: f64,
    pub exact_seconds: f64,
    pub fixed_seconds: f64,
    pub diff: SearchDiff,
}

/// Throughput of one interpolant on the big depth-map.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedRun {
    pub interpolant: Interpolant,
    pub search: SearchCase,
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
    pub width: usize,
    pub height: usize,
    pub threads: usize,
    pub repeats: usize,
    pub rays: u64,
    pub hits: u64,
    /// Median over the repeats.
    pub seconds: f64,
    pub rays_per_second: f64,
    /// Process CPU seconds during the render (median), when the platform reports them.
    pub cpu_seconds: Option<f64>,
}

impl SpeedRun {
    /// The rate had every thread had a core to itself: rays × threads / CPU seconds. Only the
    /// render's threads are busy in the process while it runs, so its CPU time is theirs.
    pub fn cpu_bound_rays_per_second(&self) -> Option<f64> {
        self.timed_cpu()
            .map(|c| self.rays as f64 * self.threads as f64 / c)
    }

    /// Share of `threads` cores the render actually got (1: an idle machine).
    pub fn core_share(&self) -> Option<f64> {
        self.timed_cpu()
            .filter(|_| self.seconds > 0.0)
            .map(|c| c / (self.seconds * self.threads as f64))
    }

    /// CPU time long enough to mean something: the kernel counts it in 10 ms ticks.
    fn timed_cpu(&self) -> Option<f64> {
        self.cpu_seconds
            .filter(|&c| c >= super::cpu::MIN_MEANINGFUL_SECONDS)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    pub plan: &'static str,
    pub renders: Vec<RenderRun>,
    pub misses: Vec<MissRun>,
    pub speed: Vec<SpeedRun>,
    /// The searches timed alone, per accuracy phantom.
    pub searches: Vec<SearchTiming>,
    /// Throughput against view angle.
    pub views: Vec<super::views::ViewRun>,
}

/// One render, with its wall time around the call and the process CPU time it took.
pub(super) fn render_one(
    phantom: &Phantom,
    s: &RenderSettings,
    what: impl Fn() -> String,
) -> Result<(DepthMap, RenderStats, f64, Option<f64>), BenchError> {
    let (t0, c0) = (Instant::now(), cpu_seconds());
    let (dm, stats) = render(&phantom.volume, s, None).map_err(|source| BenchError::Render {
        what: what(),
        source,
    })?;
    let cpu = c0.zip(cpu_seconds()).map(|(a, b)| b - a);
    Ok((dm, stats, t0.elapsed().as_secs_f64(), cpu))
}

fn build_logged(case: &PhantomCase, log: &mut dyn Write) -> Phantom {
    let t0 = Instant::now();
    let p = build(&case.spec);
    let _ = writeln!(
        log,
        "built {} ({:?} voxels at {:?} mm) in {:.2} s",
        case.label,
        p.volume.dims(),
        case.spec.spacing,
        t0.elapsed().as_secs_f64()
    );
    p
}

/// Every (phantom, interpolant, search) of the plan against the phantom's true surface, and
/// the searches timed alone on each phantom.
pub fn accuracy(
    plan: &Plan,
    log: &mut dyn Write,
) -> Result<(Vec<RenderRun>, Vec<SearchTiming>), BenchError> {
    let runs = plan.runs();
    let mut out = Vec::with_capacity(runs.len());
    let mut timings = Vec::new();
    let mut built: Option<(usize, Phantom)> = None;
    for (k, case) in runs.iter().enumerate() {
        let pc = &plan.phantoms[case.phantom];
        if built.as_ref().map(|b| b.0) != Some(case.phantom) {
            drop(built.take()); // free the previous volume before building the next
            let phantom = build_logged(pc, log);
            let t = time_searches(&pc.label, &phantom, plan.pixel_mm, plan.repeats)?;
            let _ = writeln!(
                log,
                "search only {:<18} exact {:.4} s, fixed:0.05 {:.4} s (same skipping); on {} rays exact {:.5} s, unskipped fixed:0.05 {:.4} s (CPU)",
                pc.label, t.exact.0, t.fixed_skipped.0, t.subset_rays, t.exact_subset.0, t.fixed_unskipped_subset.0
            );
            timings.push(t);
            built = Some((case.phantom, phantom));
        }
        let phantom = &built.as_ref().expect("built above").1;
        let s = settings(phantom.iso, case.interpolant, case.search, plan.pixel_mm);
        let what = || format!("{} {} {}", pc.label, case.interpolant, case.search.label());
        let (dm, mut stats, wall, cpu) = render_one(phantom, &s, what)?;
        let (mut secs, mut walls, mut cpus) = (vec![stats.seconds], vec![wall], vec![cpu]);
        for _ in 1..plan.repeats.max(1) {
            let (_, again, wall, cpu) = render_one(phantom, &s, what)?;
            secs.push(again.seconds);
            walls.push(wall);
            cpus.push(cpu);
        }
        stats.seconds = median(secs);
        let wall = median(walls);
        let cpu_seconds = cpus.into_iter().collect::<Option<Vec<f64>>>().map(median);
        let params = TruthParams::for_volume(&phantom.volume);
        let errors = measure(&dm, phantom.shape.as_ref(), &params);
        let _ = writeln!(
            log,
            "[{}/{}] {:<18} {:<19} {:<12} {:>8.3} s  rms {:.4} max {:.4} mm  missed {} false {}",
            k + 1,
            runs.len(),
            pc.label,
            case.interpolant.to_string(),
            case.search.label(),
            stats.seconds,
            errors.rms_mm,
            errors.max_mm,
            errors.missed_vs_truth,
            errors.false_hits
        );
        out.push(RenderRun {
            phantom: pc.label.clone(),
            noise_hu: pc.spec.noise_hu,
            blur_mm: pc.spec.blur_mm,
            spacing: pc.spec.spacing,
            interpolant: case.interpolant,
            search: case.search,
            width: dm.width,
            height: dm.height,
            stats,
            wall_seconds: wall,
            cpu_seconds,
            errors,
            params,
        });
    }
    Ok((out, timings))
}

/// Fixed-step searches against the exact search (same tolerance) on the misses phantoms.
pub fn misses(plan: &Plan, log: &mut dyn Write) -> Result<Vec<MissRun>, BenchError> {
    let mp = &plan.misses;
    let mut out = Vec::new();
    for pc in &mp.phantoms {
        let phantom = build_logged(pc, log);
        let surface_mm = TruthParams::for_spacing(pc.spec.spacing).wrong_surface_mm;
        for &interp in &mp.interpolants {
            let exact = SearchCase::exact(super::plan::FINE_TOL_MM);
            let s = settings(phantom.iso, interp, exact, plan.pixel_mm);
            let (reference, ref_stats, _, _) =
                render_one(&phantom, &s, || format!("{} {interp} exact", pc.label))?;
            for &step in &mp.steps_mm {
                let fixed = SearchCase::fixed(step);
                let s = settings(phantom.iso, interp, fixed, plan.pixel_mm);
                let (dm, stats, _, _) = render_one(&phantom, &s, || {
                    format!("{} {interp} fixed:{step}", pc.label)
                })?;
                let diff = diff_searches(&reference, &dm, surface_mm).map_err(|source| {
                    BenchError::Size {
                        what: format!("{} {interp} fixed:{step}", pc.label),
                        source,
                    }
                })?;
                let _ = writeln!(
                    log,
                    "misses {:<18} {:<19} fixed {:<5}: missed {} later {} of {} hits",
                    pc.label,
                    interp.to_string(),
                    step,
                    diff.missed,
                    diff.later_surface,
                    diff.reference_hits
                );
                out.push(MissRun {
                    phantom: pc.label.clone(),
                    noise_hu: pc.spec.noise_hu,
                    interpolant: interp,
                    step_mm: step,
                    tolerance_mm: fixed.tolerance_mm,
                    surface_mm,
                    exact_seconds: ref_stats.seconds,
                    fixed_seconds: stats.seconds,
                    diff,
                });
            }
        }
    }
    Ok(out)
}

/// Median of a non-empty list.
pub(super) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The big depth-map: the phantom at a spacing chosen for the target grid size, an image of
/// the plan's size framing the phantom's x–y extent, a fixed thread count.
pub fn speed(plan: &Plan, log: &mut dyn Write) -> Result<Vec<SpeedRun>, BenchError> {
    let sp = &plan.speed;
    // The phantoms have a fixed size in mm: a coarse probe tells it, cheaply.
    let probe = build(&PhantomSpec {
        kind: sp.kind,
        spacing: [4.0; 3],
        noise_hu: 0.0,
        blur_mm: 0.0,
        seed: 0,
    });
    let (lo, hi) = probe.volume.bounds();
    let ext = hi - lo;
    drop(probe);
    let spacing = spacing_for([ext.x, ext.y, ext.z], sp.target_dims);
    let case = PhantomCase {
        label: format!("{}-speed", sp.kind),
        spec: PhantomSpec {
            kind: sp.kind,
            spacing,
            noise_hu: 0.0,
            blur_mm: 0.0,
            seed: 0,
        },
    };
    let phantom = build_logged(&case, log);
    let [w, h] = sp.image;
    let pixel = (ext.x / (w.max(2) - 1) as f64).max(ext.y / (h.max(2) - 1) as f64);
    let mut out = Vec::new();
    for &interp in &sp.interpolants {
        let s = RenderSettings {
            size: Some(sp.image),
            threads: Some(sp.threads),
            ..settings(phantom.iso, interp, sp.search, Some(pixel))
        };
        let mut times = Vec::new();
        let mut cpu = Vec::new();
        let mut last = RenderStats::default();
        let mut dims = [0; 2];
        for _ in 0..sp.repeats.max(1) {
            let (dm, stats, _, c) = render_one(&phantom, &s, || format!("speed {interp}"))?;
            cpu.extend(c);
            times.push(stats.seconds);
            dims = [dm.width, dm.height];
            last = stats;
        }
        let seconds = median(times);
        let cpu_seconds = (cpu.len() == sp.repeats.max(1)).then(|| median(cpu));
        let run = SpeedRun {
            interpolant: interp,
            search: sp.search,
            dims: phantom.volume.dims(),
            spacing,
            width: dims[0],
            height: dims[1],
            threads: sp.threads,
            repeats: sp.repeats.max(1),
            rays: last.rays,
            hits: last.hits,
            seconds,
            rays_per_second: last.rays as f64 / seconds,
            cpu_seconds,
        };
        let _ = writeln!(
            log,
            "speed {:<19} {}x{} on {:?}: {:.3} s, {:.2} M rays/s ({})",
            interp.to_string(),
            run.width,
            run.height,
            run.dims,
            seconds,
            run.rays_per_second / 1e6,
            super::targets::cpu_note(&run)
        );
        out.push(run);
    }
    Ok(out)
}

/// Runs the whole bench into `out`; progress goes to `log`, the summary is returned (and
/// written to `summary.txt`).
pub fn run(
    plan: &Plan,
    out: &Path,
    log: &mut dyn Write,
) -> Result<(BenchReport, String), BenchError> {
    std::fs::create_dir_all(out).map_err(|source| BenchError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let clock = super::cpu::Clock::start();
    let (renders, searches) = accuracy(plan, log)?;
    tables::render_table(&renders)?.write(&out.join("render.csv"))?;
    tables::render_chart(&renders, plan.panel, &out.join("render.png"))?;
    let misses = misses(plan, log)?;
    tables::misses_table(&misses)?.write(&out.join("misses.csv"))?;
    let speed = speed(plan, log)?;
    tables::speed_table(&speed)?.write(&out.join("speed.csv"))?;
    let views = super::views::run(&plan.views, out, log)?;
    let report = BenchReport {
        plan: plan.name,
        renders,
        misses,
        speed,
        searches,
        views,
    };
    let clock = clock.stop();
    let summary = format!(
        "{}\nwhole bench: {}\n",
        targets::summary(&report),
        clock.describe()
    );
    let path = out.join("summary.txt");
    crate::fsutil::write_atomic(&path, |w| w.write_all(summary.as_bytes()))
        .map_err(|source| BenchError::Io { path, source })?;
    let json = report_json(&report, &clock);
    let path = out.join("render.json");
    crate::fsutil::write_atomic(&path, |w| {
        serde_json::to_writer_pretty(&mut *w, &json)?;
        w.write_all(b"\n")
    })
    .map_err(|source| BenchError::Io { path, source })?;
    Ok((report, summary))
}

/// `render.json`: the machine's state around the run ([`super::cpu::Clock`]) and, per
/// render, its wall and CPU seconds beside its errors.
pub fn report_json(report: &BenchReport, clock: &super::cpu::Clock) -> serde_json::Value {
    use serde_json::json;
    let renders: Vec<_> = report
        .renders
        .iter()
        .map(|r| {
            json!({
                "phantom": r.phantom,
                "interpolant": r.interpolant.to_string(),
                "search": r.search.search.to_string(),
                "tolerance_mm": r.search.tolerance_mm,
                "rays": r.stats.rays,
                "seconds": r.stats.seconds,
                "wall_seconds": r.wall_seconds,
                "cpu_seconds": r.cpu_seconds,
                "rms_error_mm": finite(r.errors.rms_mm),
                "max_error_mm": finite(r.errors.max_mm),
                "p95_error_mm": finite(r.errors.p95_mm),
            })
        })
        .collect();
    let speed: Vec<_> = report
        .speed
        .iter()
        .map(|s| {
            json!({
                "interpolant": s.interpolant.to_string(),
                "width": s.width,
                "height": s.height,
                "dims": s.dims,
                "threads": s.threads,
                "rays": s.rays,
                "seconds": s.seconds,
                "rays_per_second": s.rays_per_second,
                "cpu_seconds": s.cpu_seconds,
                "core_share": s.core_share(),
            })
        })
        .collect();
    json!({
        "plan": report.plan,
        "clock": clock,
        "busy": clock.busy(),
        "renders": renders,
        "speed": speed,
    })
}

/// JSON has no NaN: an unmeasured figure is null.
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// A made-up run for the table, chart and target tests.
#[cfg(test)]
pub(crate) fn sample_run(
    phantom: &str,
    interpolant: Interpolant,
    search: SearchCase,
    seconds: f64,
    rms: f64,
) -> RenderRun {
    RenderRun {
        phantom: phantom.into(),
        noise_hu: 0.0,
        blur_mm: super::plan::BLUR_MM,
        spacing: [1.0, 1.0, 2.3],
        interpolant,
        search,
        width: 10,
        height: 10,
        stats: RenderStats {
            rays: 100,
            hits: 50,
            seconds,
            estimated_bytes: 0,
        },
        wall_seconds: seconds,
        cpu_seconds: None,
        errors: ErrorStats {
            compared: 40,
            rms_mm: rms,
            max_mm: 3.0 * rms,
            p95_mm: 2.0 * rms,
            ..ErrorStats::default()
        },
        params: TruthParams::for_spacing([1.0, 1.0, 2.3]),
    }
}

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
