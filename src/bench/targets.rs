//! The performance targets, checked against what the bench measured, and the printed summary.
//! A failed target is reported, never turned into an error: the figures are the result.
//!
//! The speed target ("the exact search reaches 1 µm at least 20× faster than `fixed:0.05`",
//! the paper's fixed-step search refined by bisection) is checked three ways, each labelled:
//! the whole render (which includes the coefficient and bound precomputation both searches
//! share), the search alone with the same empty-space skipping for both, and the search alone
//! against the paper's fixed stepping along the whole ray without skipping
//! ([`super::stepping`]).
//!
//! The accuracy target compares RMS depth errors; the summary also prints the signed mean
//! error, so that a systematic offset (a bias of the truth frame, or the inward shift of a
//! blurred curved surface) can be told from the phase-dependent reconstruction error of the
//! partial-volumed edge, which is what dominates at CT spacings.

use std::fmt::{self, Write as _};

use crate::render::{Interpolant, Search};

use super::plan::{BLUR_MM, FINE_TOL_MM};
use super::render::{BenchReport, RenderRun, SpeedRun};
use super::stepping::{SearchTiming, SUBSET_STRIDE};
use super::views::ViewRun;

pub const SPEEDUP_TARGET: f64 = 20.0;
pub const RAYS_PER_SECOND_TARGET: f64 = 2.0e6;
pub const BSPLINE_RMS_RATIO_TARGET: f64 = 0.6;
/// An oblique view's rays per second, at least this share of the axis view's.
pub const OBLIQUE_SHARE_TARGET: f64 = 0.5;
/// The throughput target's case: a 512×512 depth-map on 2 cores.
const TARGET_IMAGE: [usize; 2] = [512, 512];
const TARGET_THREADS: usize = 2;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Pass,
    Fail,
    /// The plan did not measure the target's case (e.g. `--quick`).
    Skip,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub verdict: Verdict,
    pub target: String,
    pub case: String,
    pub detail: String,
}

impl fmt::Display for Check {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = match self.verdict {
            Verdict::Pass => "PASS",
            Verdict::Fail => "FAIL",
            Verdict::Skip => "SKIP",
        };
        write!(f, "{v} {} [{}]: {}", self.target, self.case, self.detail)
    }
}

fn verdict(ok: bool) -> Verdict {
    if ok {
        Verdict::Pass
    } else {
        Verdict::Fail
    }
}

fn distinct_phantoms(runs: &[RenderRun]) -> Vec<&str> {
    let mut out: Vec<&str> = Vec::new();
    for r in runs {
        if !out.contains(&r.phantom.as_str()) {
            out.push(&r.phantom);
        }
    }
    out
}

fn find<'a>(
    runs: &'a [RenderRun],
    phantom: &str,
    interp: Interpolant,
    search: Search,
    tol: f64,
) -> Option<&'a RenderRun> {
    runs.iter().find(|r| {
        r.phantom == phantom
            && r.interpolant == interp
            && r.search.search == search
            && r.search.tolerance_mm == tol
    })
}

/// Exact search to 1 µm against fixed 0.05 mm steps bisected to 1 µm, B-spline, per phantom:
/// whole renders (precomputation included), both with the same skipping.
pub fn check_exact_speedup(runs: &[RenderRun]) -> Vec<Check> {
    let target = format!(
        "exact search to 1 µm ≥ {SPEEDUP_TARGET}× faster than fixed:0.05 (whole render incl. shared precompute, same skipping, wall)"
    );
    let mut out = Vec::new();
    for ph in distinct_phantoms(runs) {
        let exact = find(runs, ph, Interpolant::BSpline, Search::Exact, FINE_TOL_MM);
        let fixed = find(
            runs,
            ph,
            Interpolant::BSpline,
            Search::Fixed { step_mm: 0.05 },
            FINE_TOL_MM,
        );
        let case = format!("{ph}, bspline");
        out.push(match (exact, fixed) {
            (Some(e), Some(f)) => {
                let ratio = f.stats.seconds / e.stats.seconds;
                Check {
                    verdict: verdict(ratio >= SPEEDUP_TARGET),
                    target: target.clone(),
                    case,
                    detail: format!(
                        "{ratio:.1}× ({:.4} s vs {:.4} s)",
                        e.stats.seconds, f.stats.seconds
                    ),
                }
            }
            _ => Check {
                verdict: Verdict::Skip,
                target: target.clone(),
                case,
                detail: "the plan has no exact 0.001 / fixed:0.05 pair".into(),
            },
        });
    }
    out
}

/// The searches alone (CPU time, one thread): against fixed steps with the same skipping, and
/// against the paper's fixed stepping without skipping (on every 8th pixel each way).
pub fn check_search_speedup(timings: &[SearchTiming]) -> Vec<Check> {
    let mut out = Vec::new();
    for t in timings {
        let r = t.same_skipping_ratio();
        out.push(Check {
            verdict: verdict(r >= SPEEDUP_TARGET),
            target: format!(
                "exact search to 1 µm ≥ {SPEEDUP_TARGET}× faster than fixed:0.05 (search only, same skipping, CPU)"
            ),
            case: format!("{}, bspline, {} rays", t.phantom, t.rays),
            detail: format!(
                "{r:.1}× ({:.4} s vs {:.4} s)",
                t.exact.0, t.fixed_skipped.0
            ),
        });
        let r = t.paper_ratio();
        out.push(Check {
            verdict: verdict(r >= SPEEDUP_TARGET),
            target: format!(
                "exact search to 1 µm ≥ {SPEEDUP_TARGET}× faster than fixed:0.05 (search only, paper's fixed stepping without skipping, CPU)"
            ),
            case: format!(
                "{}, bspline, every {SUBSET_STRIDE}th pixel: {} rays",
                t.phantom, t.subset_rays
            ),
            detail: format!(
                "{r:.0}× ({:.6} s vs {:.4} s; hits {} vs {})",
                t.exact_subset.0, t.fixed_unskipped_subset.0, t.subset_hits.0, t.subset_hits.1
            ),
        });
    }
    out
}

/// Rays per second of each interpolant on the big depth-map.
pub fn check_throughput(speed: &[SpeedRun]) -> Vec<Check> {
    let target = format!(
        "≥ {} M rays/s, 512×512 depth-map of a ~256×256×128 volume on 2 threads",
        RAYS_PER_SECOND_TARGET / 1e6
    );
    speed
        .iter()
        .map(|s| {
            let case = format!(
                "{}, {}x{}, {}x{}x{} voxels, {} threads",
                s.interpolant, s.width, s.height, s.dims[0], s.dims[1], s.dims[2], s.threads
            );
            let measured = format!("{:.2} M rays/s, {}", s.rays_per_second / 1e6, cpu_note(s));
            let is_case = [s.width, s.height] == TARGET_IMAGE && s.threads == TARGET_THREADS;
            Check {
                verdict: if is_case {
                    verdict(s.rays_per_second >= RAYS_PER_SECOND_TARGET)
                } else {
                    Verdict::Skip
                },
                target: target.clone(),
                case,
                detail: if is_case {
                    measured
                } else {
                    format!("{measured} (not the target's image size or thread count)")
                },
            }
        })
        .collect()
}

/// B-spline against tri-linear RMS depth error, exact search to 1 µm, per phantom.
pub fn check_bspline_accuracy(runs: &[RenderRun]) -> Vec<Check> {
    let target = format!("B-spline RMS error ≤ {BSPLINE_RMS_RATIO_TARGET}× tri-linear's");
    let mut out = Vec::new();
    for ph in distinct_phantoms(runs) {
        let b = find(runs, ph, Interpolant::BSpline, Search::Exact, FINE_TOL_MM);
        let t = find(runs, ph, Interpolant::Trilinear, Search::Exact, FINE_TOL_MM);
        let case = format!("{ph}, exact 0.001");
        out.push(match (b, t) {
            (Some(b), Some(t)) => {
                let ratio = b.errors.rms_mm / t.errors.rms_mm;
                Check {
                    // NaN (no compared pixels) fails: an unmeasured error is no pass.
                    verdict: verdict(ratio <= BSPLINE_RMS_RATIO_TARGET),
                    target: target.clone(),
                    case,
                    detail: format!(
                        "{ratio:.2}× ({:.4} mm vs {:.4} mm)",
                        b.errors.rms_mm, t.errors.rms_mm
                    ),
                }
            }
            _ => Check {
                verdict: Verdict::Skip,
                target: target.clone(),
                case,
                detail: "the plan has no bspline / trilinear exact 0.001 pair".into(),
            },
        });
    }
    out
}

/// How much of its cores a render got, and the rate it would have had with all of them.
pub fn cpu_note(s: &SpeedRun) -> String {
    match (s.cpu_bound_rays_per_second(), s.core_share(), s.cpu_seconds) {
        (Some(r), Some(share), _) => format!(
            "got {:.0}% of {} cores; {:.2} M rays/s with them to itself, from CPU time",
            100.0 * share,
            s.threads,
            r / 1e6
        ),
        (_, _, Some(_)) => "too short to read its CPU share".into(),
        _ => "no CPU time on this platform".into(),
    }
}

/// Each oblique view's rate against the axis view's (the sweep's first), same run, same
/// volume and pixel size: wall, and per CPU-second where the platform reports it.
pub fn check_views(views: &[ViewRun]) -> Vec<Check> {
    let target = format!(
        "oblique views ≥ {OBLIQUE_SHARE_TARGET}× the axis view's rays/s (same volume and pixel size)"
    );
    let Some(axis) = views.first().filter(|v| v.angle_deg == 0.0) else {
        return Vec::new();
    };
    views[1..]
        .iter()
        .map(|v| {
            let wall = v.rays_per_second / axis.rays_per_second;
            let cpu = v
                .rays_per_cpu_second()
                .zip(axis.rays_per_cpu_second())
                .map(|(a, b)| a / b);
            Check {
                verdict: verdict(wall >= OBLIQUE_SHARE_TARGET),
                target: target.clone(),
                case: format!("{}° from -y", v.angle_deg),
                detail: format!(
                    "{wall:.2}× wall ({:.2} vs {:.2} M rays/s){}",
                    v.rays_per_second / 1e6,
                    axis.rays_per_second / 1e6,
                    cpu.map_or(String::new(), |c| format!(", {c:.2}× per CPU-second"))
                ),
            }
        })
        .collect()
}

pub fn check_all(report: &BenchReport) -> Vec<Check> {
    let mut v = check_exact_speedup(&report.renders);
    v.extend(check_search_speedup(&report.searches));
    v.extend(check_throughput(&report.speed));
    v.extend(check_bspline_accuracy(&report.renders));
    v.extend(check_views(&report.views));
    v
}

/// The text printed at the end of a bench (and saved as `summary.txt`).
pub fn summary(report: &BenchReport) -> String {
    let mut s = String::new();
    let rim = report.renders.first().map_or(0.0, |r| r.params.rim_mm);
    let _ = writeln!(
        s,
        "isomill bench render ({} plan). Phantoms are partial-volumed and blurred (PSF sigma \
         {BLUR_MM} mm); noisy ones carry seeded Gaussian noise. View −z. Depth error is \
         against the analytic surface along each pixel's ray; pixels within {rim} mm (1.5 \
         voxels) of a true silhouette or depth jump are excluded, and missed / false / \
         wrong-surface (> 2 voxels) pixels are counted apart from the depth error; the truth \
         is clipped to the sampled box. `mean` is the signed error (render − truth, + = \
         behind the true surface).",
        report.plan,
        rim = super::csv::num(rim, 3)
    );
    let _ = writeln!(
        s,
        "\n{:<18} {:<19} {:<12} {:>9} {:>8} {:>9} {:>9} {:>9} {:>9} {:>6} {:>6} {:>6}",
        "phantom",
        "interp",
        "search",
        "seconds",
        "Mray/s",
        "rms mm",
        "mean mm",
        "max mm",
        "p95 mm",
        "miss",
        "false",
        "wrong"
    );
    for r in &report.renders {
        let e = &r.errors;
        let mrays = r.stats.rays as f64 / r.stats.seconds / 1e6;
        let _ = writeln!(
            s,
            "{:<18} {:<19} {:<12} {:>9.4} {:>8.3} {:>9.5} {:>+9.5} {:>9.5} {:>9.5} {:>6} {:>6} {:>6}",
            r.phantom,
            r.interpolant.to_string(),
            r.search.label(),
            r.stats.seconds,
            mrays,
            e.rms_mm,
            e.mean_mm,
            e.max_mm,
            e.p95_mm,
            e.missed_vs_truth,
            e.false_hits,
            e.wrong_surface
        );
    }
    if !report.misses.is_empty() {
        let _ = writeln!(
            s,
            "\nfixed steps against the exact search (same interpolant, tolerance 0.001 mm):\n\
             {:<18} {:<19} {:<11} {:>9} {:>8} {:>8} {:>8}",
            "phantom", "interp", "search", "hits", "missed", "later", "lost"
        );
        for m in &report.misses {
            let d = &m.diff;
            let _ = writeln!(
                s,
                "{:<18} {:<19} {:<11} {:>9} {:>8} {:>8} {:>7.3}%",
                m.phantom,
                m.interpolant.to_string(),
                format!("fixed:{}", m.step_mm),
                d.reference_hits,
                d.missed,
                d.later_surface,
                100.0 * d.lost_fraction()
            );
        }
    }
    if !report.speed.is_empty() {
        let _ = writeln!(s, "\nthroughput (median of repeats):");
        for r in &report.speed {
            let _ = writeln!(
                s,
                "{:<19} {}x{} px, {}x{}x{} voxels, {} threads: {:.4} s, {:.2} M rays/s, {} hits ({})",
                r.interpolant.to_string(),
                r.width,
                r.height,
                r.dims[0],
                r.dims[1],
                r.dims[2],
                r.threads,
                r.seconds,
                r.rays_per_second / 1e6,
                r.hits,
                cpu_note(r)
            );
        }
    }
    if !report.views.is_empty() {
        let _ = writeln!(
            s,
            "\nthroughput against view angle (whole render, median of repeats):"
        );
        for v in &report.views {
            let _ = writeln!(
                s,
                "{:>5}° {}x{} px: {:.4} s, {:.2} M rays/s, {} M rays per CPU-second, {} hits",
                v.angle_deg,
                v.width,
                v.height,
                v.seconds,
                v.rays_per_second / 1e6,
                v.rays_per_cpu_second()
                    .map_or("-".into(), |r| format!("{:.2}", r / 1e6)),
                v.hits
            );
        }
    }
    let _ = writeln!(s, "\ntargets:");
    for c in check_all(report) {
        let _ = writeln!(s, "{c}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::plan::SearchCase;

    fn run(
        phantom: &str,
        interp: Interpolant,
        search: SearchCase,
        secs: f64,
        rms: f64,
    ) -> RenderRun {
        crate::bench::render::sample_run(phantom, interp, search, secs, rms)
    }

    fn speed(w: usize, rps: f64) -> SpeedRun {
        SpeedRun {
            interpolant: Interpolant::BSpline,
            search: SearchCase::exact(FINE_TOL_MM),
            dims: [256, 256, 128],
            spacing: [1.0; 3],
            width: w,
            height: w,
            threads: 2,
            repeats: 1,
            rays: (w * w) as u64,
            hits: 0,
            seconds: (w * w) as f64 / rps,
            rays_per_second: rps,
            cpu_seconds: None,
        }
    }

    #[test]
    fn verdicts_follow_the_numbers() {
        let b = Interpolant::BSpline;
        let t = Interpolant::Trilinear;
        let runs = vec![
            run("sphere", b, SearchCase::exact(FINE_TOL_MM), 0.1, 0.03),
            run("sphere", b, SearchCase::fixed(0.05), 2.5, 0.03),
            run("sphere", t, SearchCase::exact(FINE_TOL_MM), 0.05, 0.1),
            run("skull", b, SearchCase::exact(FINE_TOL_MM), 0.1, 0.07),
            run("skull", b, SearchCase::fixed(0.05), 1.0, 0.07),
            run("skull", t, SearchCase::exact(FINE_TOL_MM), 0.05, 0.1),
        ];
        let v: Vec<Verdict> = check_exact_speedup(&runs)
            .iter()
            .map(|c| c.verdict)
            .collect();
        assert_eq!(v, [Verdict::Pass, Verdict::Fail]);
        let v: Vec<Verdict> = check_bspline_accuracy(&runs)
            .iter()
            .map(|c| c.verdict)
            .collect();
        assert_eq!(v, [Verdict::Pass, Verdict::Fail]);
        let v: Vec<Verdict> =
            check_throughput(&[speed(512, 2.5e6), speed(512, 1.5e6), speed(64, 9e6)])
                .iter()
                .map(|c| c.verdict)
                .collect();
        assert_eq!(v, [Verdict::Pass, Verdict::Fail, Verdict::Skip]);
    }

    #[test]
    fn missing_cases_skip_and_nan_fails() {
        let b = Interpolant::BSpline;
        let t = Interpolant::Trilinear;
        let runs = vec![
            run("sphere", b, SearchCase::exact(FINE_TOL_MM), 0.1, f64::NAN),
            run("sphere", t, SearchCase::exact(FINE_TOL_MM), 0.1, 0.1),
        ];
        assert_eq!(check_exact_speedup(&runs)[0].verdict, Verdict::Skip);
        assert_eq!(check_bspline_accuracy(&runs)[0].verdict, Verdict::Fail);
        let report = BenchReport {
            plan: "test",
            renders: runs,
            misses: vec![],
            speed: vec![],
            searches: vec![],
            views: vec![],
        };
        let text = summary(&report);
        assert!(text.contains("SKIP exact search"), "{text}");
        assert!(text.contains("FAIL B-spline"), "{text}");
    }
}
