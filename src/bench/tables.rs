//! The bench's files: one CSV row per run, and the time-against-error chart.

use std::path::Path;

use super::chart::{self, Marker, Point, ScatterChart, Series};
use super::csv::{num, Table};
use super::render::{MissRun, RenderRun, SpeedRun};
use super::BenchError;

pub const RENDER_COLUMNS: &[&str] = &[
    "phantom",
    "noise",
    "interpolant",
    "search",
    "tolerance",
    "width",
    "height",
    "rays",
    "hits",
    "seconds",
    "rays_per_second",
    "rms_error_mm",
    "max_error_mm",
    "p95_error_mm",
    "missed_vs_truth",
    "false_hits",
    "wrong_surface",
    "compared_px",
    "rim_excluded_px",
    "rim_mm",
    "mean_error_mm",
    "spacing_mm",
    "blur_mm",
    "wall_seconds",
];

fn spacing_str(s: [f64; 3]) -> String {
    format!("{}x{}x{}", num(s[0], 4), num(s[1], 4), num(s[2], 4))
}

fn rate(rays: u64, seconds: f64) -> f64 {
    if seconds > 0.0 {
        rays as f64 / seconds
    } else {
        f64::NAN
    }
}

/// `render.csv`. Depth statistics leave out the silhouette rim (`rim_excluded_px` pixels
/// within `rim_mm` of a truth silhouette or depth jump) and the topology failures, which are
/// counted in their own columns.
pub fn render_table(runs: &[RenderRun]) -> Result<Table, BenchError> {
    let mut t = Table::new("render.csv", RENDER_COLUMNS);
    for r in runs {
        let e = &r.errors;
        t.push(vec![
            r.phantom.clone(),
            num(r.noise_hu, 4),
            r.interpolant.to_string(),
            r.search.search.to_string(),
            num(r.search.tolerance_mm, 4),
            r.width.to_string(),
            r.height.to_string(),
            r.stats.rays.to_string(),
            r.stats.hits.to_string(),
            num(r.stats.seconds, 5),
            num(rate(r.stats.rays, r.stats.seconds), 4),
            num(e.rms_mm, 5),
            num(e.max_mm, 5),
            num(e.p95_mm, 5),
            e.missed_vs_truth.to_string(),
            e.false_hits.to_string(),
            e.wrong_surface.to_string(),
            e.compared.to_string(),
            e.rim_excluded.to_string(),
            num(r.params.rim_mm, 4),
            num(e.mean_mm, 5),
            spacing_str(r.spacing),
            num(r.blur_mm, 4),
            num(r.wall_seconds, 5),
        ])?;
    }
    Ok(t)
}

pub fn misses_table(runs: &[MissRun]) -> Result<Table, BenchError> {
    let mut t = Table::new(
        "misses.csv",
        &[
            "phantom",
            "noise",
            "interpolant",
            "search",
            "tolerance",
            "rays",
            "exact_hits",
            "fixed_hits",
            "missed",
            "later_surface",
            "earlier_surface",
            "extra_hits",
            "lost_fraction",
            "surface_mm",
            "max_agree_diff_mm",
            "exact_seconds",
            "fixed_seconds",
        ],
    );
    for m in runs {
        let d = &m.diff;
        t.push(vec![
            m.phantom.clone(),
            num(m.noise_hu, 4),
            m.interpolant.to_string(),
            format!("fixed:{}", m.step_mm),
            num(m.tolerance_mm, 4),
            d.rays.to_string(),
            d.reference_hits.to_string(),
            d.candidate_hits.to_string(),
            d.missed.to_string(),
            d.later_surface.to_string(),
            d.earlier_surface.to_string(),
            d.extra_hits.to_string(),
            num(d.lost_fraction(), 4),
            num(m.surface_mm, 4),
            num(d.max_agree_diff_mm, 4),
            num(m.exact_seconds, 5),
            num(m.fixed_seconds, 5),
        ])?;
    }
    Ok(t)
}

pub fn speed_table(runs: &[SpeedRun]) -> Result<Table, BenchError> {
    let mut t = Table::new(
        "speed.csv",
        &[
            "interpolant",
            "search",
            "tolerance",
            "dims",
            "spacing_mm",
            "width",
            "height",
            "threads",
            "repeats",
            "rays",
            "hits",
            "seconds_median",
            "rays_per_second",
            "cpu_seconds_median",
            "cpu_bound_rays_per_second",
            "core_share",
        ],
    );
    for s in runs {
        t.push(vec![
            s.interpolant.to_string(),
            s.search.search.to_string(),
            num(s.search.tolerance_mm, 4),
            format!("{}x{}x{}", s.dims[0], s.dims[1], s.dims[2]),
            spacing_str(s.spacing),
            s.width.to_string(),
            s.height.to_string(),
            s.threads.to_string(),
            s.repeats.to_string(),
            s.rays.to_string(),
            s.hits.to_string(),
            num(s.seconds, 5),
            num(s.rays_per_second, 4),
            num(s.cpu_seconds.unwrap_or(f64::NAN), 4),
            num(s.cpu_bound_rays_per_second().unwrap_or(f64::NAN), 4),
            num(s.core_share().unwrap_or(f64::NAN), 3),
        ])?;
    }
    Ok(t)
}

/// First-appearance order of the distinct keys.
fn distinct<T: PartialEq + Clone>(items: impl Iterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for i in items {
        if !out.contains(&i) {
            out.push(i);
        }
    }
    out
}

/// One panel per phantom; per interpolant, RMS (dots, labelled with the search) and max
/// (crosses) against render time. Runs without any compared pixel have no error to draw and
/// are left out (they are still in `render.csv`).
pub fn render_charts(runs: &[RenderRun]) -> Vec<ScatterChart> {
    let phantoms = distinct(runs.iter().map(|r| r.phantom.clone()));
    let interps = distinct(runs.iter().map(|r| r.interpolant.to_string()));
    let mut charts = Vec::new();
    for ph in &phantoms {
        let mut series = Vec::new();
        for (ci, name) in interps.iter().enumerate() {
            let of = || {
                runs.iter().filter(|r| {
                    &r.phantom == ph
                        && &r.interpolant.to_string() == name
                        && r.errors.rms_mm.is_finite()
                })
            };
            let rms: Vec<Point> = of()
                .map(|r| Point {
                    x: r.stats.seconds,
                    y: r.errors.rms_mm,
                    label: Some(r.search.label()),
                })
                .collect();
            let max: Vec<Point> = of()
                .map(|r| Point {
                    x: r.stats.seconds,
                    y: r.errors.max_mm,
                    label: None,
                })
                .collect();
            if rms.is_empty() {
                continue;
            }
            series.push(Series {
                label: format!("{name} RMS"),
                color: ci,
                marker: Marker::Dot,
                points: rms,
            });
            series.push(Series {
                label: format!("{name} max"),
                color: ci,
                marker: Marker::Cross,
                points: max,
            });
        }
        if series.is_empty() {
            continue;
        }
        let rim = runs
            .iter()
            .find(|r| &r.phantom == ph)
            .map_or(0.0, |r| r.params.rim_mm);
        charts.push(ScatterChart {
            title: format!(
                "{ph}: depth error vs time (silhouette rim {} mm excluded)",
                num(rim, 3)
            ),
            x_label: "render time, s".into(),
            y_label: "depth error vs true surface, mm".into(),
            series,
        });
    }
    charts
}

pub fn render_chart(runs: &[RenderRun], panel: (u32, u32), path: &Path) -> Result<(), BenchError> {
    let charts = render_charts(runs);
    let cols = if charts.len() > 1 { 2 } else { 1 };
    chart::write_png(path, &charts, cols, panel)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::plan::{Plan, SearchCase};
    use crate::bench::render::sample_run;

    /// Every setting of the full plan on two phantoms, errors falling with time like a real
    /// sweep would.
    fn sweep() -> Vec<RenderRun> {
        let plan = Plan::full();
        let mut runs = Vec::new();
        for ph in ["sphere", "skull+noise20"] {
            for (i, interp) in plan.interpolants.iter().enumerate() {
                for (j, s) in plan.searches.iter().enumerate() {
                    let secs = 0.02 * (1.0 + i as f64) * 3f64.powi(j as i32);
                    let rms = 0.05 / (1.0 + i as f64) / (1.0 + j as f64);
                    runs.push(sample_run(ph, *interp, *s, secs, rms));
                }
            }
        }
        runs
    }

    #[test]
    fn render_table_has_a_row_per_run_and_quotes_bc() {
        let mut runs = sweep();
        let bc = crate::render::Interpolant::Bc { b: 1.0, c: 0.0 };
        runs.push(sample_run("sphere", bc, SearchCase::exact(0.01), 0.1, 0.01));
        let t = render_table(&runs).unwrap();
        assert_eq!(t.rows().len(), runs.len());
        assert_eq!(
            t.header()[..4],
            ["phantom", "noise", "interpolant", "search"]
        );
        let csv = t.to_csv();
        assert!(csv.contains(",\"bc:1,0\",exact,0.01,"), "{}", &csv[..400]);
        // Every line has the header's field count once quoted commas are accounted for.
        let fields = RENDER_COLUMNS.len();
        for line in csv.lines() {
            let commas = line.matches(',').count() - line.matches("\"bc:1,0\"").count();
            assert_eq!(commas + 1, fields, "{line}");
        }
    }

    #[test]
    fn chart_has_a_panel_per_phantom_and_a_series_pair_per_interpolant() {
        let mut runs = sweep();
        // A run that compared nothing has no error to draw.
        runs[0].errors.rms_mm = f64::NAN;
        let charts = render_charts(&runs);
        assert_eq!(charts.len(), 2);
        assert_eq!(charts[0].series.len(), 10);
        assert_eq!(charts[0].series[0].points.len(), 4);
        assert_eq!(charts[1].series[0].points.len(), 5);
        assert_eq!(
            charts[0].series[0].points[0].label.as_deref(),
            Some("exact 0.001")
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("render.png");
        render_chart(&runs, (900, 640), &p).unwrap();
        assert!(std::fs::metadata(&p).unwrap().len() > 10_000);
    }

    #[test]
    fn misses_and_speed_tables_take_their_runs() {
        assert_eq!(misses_table(&[]).unwrap().rows().len(), 0);
        let s = SpeedRun {
            interpolant: crate::render::Interpolant::Bc { b: 1.0, c: 0.0 },
            search: SearchCase::exact(0.001),
            dims: [256, 256, 128],
            spacing: [0.8, 0.8, 1.5],
            width: 512,
            height: 512,
            threads: 2,
            repeats: 3,
            rays: 262_144,
            hits: 100_000,
            seconds: 0.4,
            rays_per_second: 655_360.0,
            cpu_seconds: Some(0.4),
        };
        let t = speed_table(std::slice::from_ref(&s)).unwrap();
        assert!(t
            .to_csv()
            .contains("\"bc:1,0\",exact,0.001,256x256x128,0.8x0.8x1.5,512,512,2,3"));
    }
}
