//! `isomill bench shading`: how far each shading method's normals are from the analytic
//! normal of the spline, and what each costs.
//!
//! The z-buffer methods are those of Appendix A of Carr, Gee, Prager and Dalton, "Quantitative
//! visualisation of surfaces from volumetric data" (`zbuffer`, its Fig. 10), isomill's
//! variant (`zbuffer-isomill`) and plain central differences (`zbuffer-central`, its Fig.
//! 9(a)). Each phantom is rendered once with the default B-spline; the reference of every
//! pixel is the analytic gradient of the spline at its hit, evaluated in f64 by the renderer.
//! `gradient` shading uses those normals as stored (f32), so its row against the spline only
//! measures storage; its row against the phantom's true surface (the second reference, from
//! the analytic shape's depths a hundredth of a pixel apart) shows what the spline itself
//! costs.
//!
//! Pixels are split into the cases where methods fail differently: `smooth` (the pixel and its
//! four neighbours hit, no depth jump between them), `edge` (a neighbour misses or lies more
//! than two voxels deeper or nearer: occluding edges and silhouettes). The phantoms add thin
//! bone (`plates`) and noise (`skull+noise20`). Time is the whole [`shade`] of the image with
//! that method, median of the repeats.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use glam::DVec3;

use crate::depthmap::DepthMap;
use crate::render::shade::{shade, zbuffer_normal, DepthSlopes, ShadeOptions, Shading};
use crate::render::{render, RenderSettings};
use crate::volume::phantom::{build, Phantom, PhantomKind, Shape};

use super::chart::{self, Marker, Point, ScatterChart, Series};
use super::csv::{num, Table};
use super::plan::{PhantomCase, CT_SPACING, NOISE_HU};
use super::truth::{pixel_ray, TruthParams};
use super::BenchError;

/// The methods compared, in table order.
pub const METHODS: [Shading; 4] = [
    Shading::Gradient,
    Shading::ZBuffer,
    Shading::ZBufferIsomill,
    Shading::ZBufferCentral,
];

/// Pixel classes.
pub const CLASSES: [&str; 2] = ["smooth", "edge"];

#[derive(Debug, Clone, PartialEq)]
pub struct ShadingPlan {
    pub name: &'static str,
    pub phantoms: Vec<PhantomCase>,
    pub view: DVec3,
    pub repeats: usize,
    pub panel: (u32, u32),
}

impl ShadingPlan {
    pub fn full() -> Self {
        let s = CT_SPACING;
        ShadingPlan {
            name: "full",
            phantoms: vec![
                PhantomCase::new(PhantomKind::Sphere, s, 0.0, 11),
                PhantomCase::new(PhantomKind::Skull, s, 0.0, 21),
                PhantomCase::new(PhantomKind::Plates, s, 0.0, 31),
                PhantomCase::new(PhantomKind::Skull, s, NOISE_HU, 22),
            ],
            // Oblique, so that surfaces are seen at every slope and occlude one another.
            view: DVec3::new(0.35, -0.5, -0.8).normalize(),
            repeats: 3,
            panel: (700, 500),
        }
    }

    pub fn quick() -> Self {
        let s = [2.0, 2.0, 4.6];
        ShadingPlan {
            name: "quick",
            phantoms: vec![
                PhantomCase::new(PhantomKind::Sphere, s, 0.0, 11),
                PhantomCase::new(PhantomKind::Skull, s, NOISE_HU, 22),
            ],
            repeats: 1,
            panel: (520, 380),
            ..Self::full()
        }
    }
}

/// Angular errors of one method on one class of pixels of one phantom, degrees.
#[derive(Debug, Clone, PartialEq)]
pub struct ShadingRun {
    pub phantom: String,
    pub class: &'static str,
    pub method: Shading,
    /// Pixels compared with the spline gradient.
    pub pixels: usize,
    pub mean_deg: f64,
    pub p50_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
    /// Pixels where the true surface's normal could be measured, and the error against it.
    pub truth_pixels: usize,
    pub truth_p50_deg: f64,
    pub truth_p95_deg: f64,
    /// Shading the whole image with this method (median), s.
    pub seconds: f64,
}

/// Which class a hit pixel falls in: `None` for a miss.
pub fn classify(map: &DepthMap, c: usize, r: usize, jump_mm: f64) -> Option<&'static str> {
    let z = map.z[map.index(c, r)];
    if !z.is_finite() {
        return None;
    }
    let neighbours = [
        c.checked_sub(1).map(|c| (c, r)),
        (c + 1 < map.width).then_some((c + 1, r)),
        r.checked_sub(1).map(|r| (c, r)),
        (r + 1 < map.height).then_some((c, r + 1)),
    ];
    let edge = neighbours.iter().any(|n| match n {
        None => true,
        Some((c, r)) => {
            let zn = map.z[map.index(*c, *r)];
            !zn.is_finite() || (zn - z).abs() as f64 > jump_mm
        }
    });
    Some(if edge { "edge" } else { "smooth" })
}

/// The normal of pixel (c, r) by `method`; `None` for a miss or no normal.
pub fn method_normal(map: &DepthMap, c: usize, r: usize, method: Shading) -> Option<DVec3> {
    let opts = ShadeOptions::default();
    let slopes = match method {
        Shading::Gradient => {
            let n = DVec3::from_array(map.normal[map.index(c, r)].map(f64::from));
            return (n.length() > 0.0).then(|| n.normalize());
        }
        Shading::ZBuffer => DepthSlopes::Paper,
        Shading::ZBufferIsomill => DepthSlopes::Isomill,
        Shading::ZBufferCentral => DepthSlopes::Central,
    };
    zbuffer_normal(map, c, r, slopes, &opts.zbuffer)
}

/// The true surface's normal seen at pixel (c, r), from the shape's exact depths at four
/// points `h` pixels around it; `None` where a probe misses or crosses a jump.
fn truth_normal(map: &DepthMap, shape: &dyn Shape, c: usize, r: usize) -> Option<DVec3> {
    let h = 0.01 * map.pixel_size;
    let (o, d) = pixel_ray(map, c, r);
    let depth = |du: f64, dv: f64| shape.first_hit(o + map.right * du + map.down * dv, d);
    let (l, rt) = (depth(-h, 0.0)?, depth(h, 0.0)?);
    let (u, dn) = (depth(0.0, -h)?, depth(0.0, h)?);
    let (sx, sy) = ((rt - l) / (2.0 * h), (dn - u) / (2.0 * h));
    // A probe across an occluding edge gives a huge slope: no normal there.
    (sx.abs() < 50.0 && sy.abs() < 50.0).then(|| (map.right * sx + map.down * sy - d).normalize())
}

/// Mean, median, 95th percentile and maximum of a list (NaN for an empty one).
fn stats(mut v: Vec<f64>) -> (f64, f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (mean, q(0.5), q(0.95), v[v.len() - 1])
}

fn angle(a: DVec3, b: DVec3) -> f64 {
    a.angle_between(b).to_degrees()
}

/// Every method on every class of one rendered phantom.
pub fn measure(
    label: &str,
    map: &DepthMap,
    shape: &dyn Shape,
    jump_mm: f64,
    repeats: usize,
) -> Vec<ShadingRun> {
    let mut out = Vec::new();
    for method in METHODS {
        let opts = ShadeOptions {
            shading: method,
            ..ShadeOptions::default()
        };
        let mut times: Vec<f64> = (0..repeats.max(1))
            .map(|_| {
                let t0 = Instant::now();
                std::hint::black_box(shade(map, &opts).expect("valid shading options"));
                t0.elapsed().as_secs_f64()
            })
            .collect();
        times.sort_by(f64::total_cmp);
        let seconds = times[times.len() / 2];
        for class in CLASSES {
            let (mut spline, mut truth) = (Vec::new(), Vec::new());
            for r in 0..map.height {
                for c in 0..map.width {
                    if classify(map, c, r, jump_mm) != Some(class) {
                        continue;
                    }
                    let Some(n) = method_normal(map, c, r, method) else {
                        continue;
                    };
                    if let Some(g) = method_normal(map, c, r, Shading::Gradient) {
                        spline.push(angle(n, g));
                    }
                    if let Some(t) = truth_normal(map, shape, c, r) {
                        truth.push(angle(n, t));
                    }
                }
            }
            let pixels = spline.len();
            let truth_pixels = truth.len();
            let (mean_deg, p50_deg, p95_deg, max_deg) = stats(spline);
            let (_, truth_p50_deg, truth_p95_deg, _) = stats(truth);
            out.push(ShadingRun {
                phantom: label.to_string(),
                class,
                method,
                pixels,
                mean_deg,
                p50_deg,
                p95_deg,
                max_deg,
                truth_pixels,
                truth_p50_deg,
                truth_p95_deg,
                seconds,
            });
        }
    }
    out
}

fn render_phantom(p: &Phantom, view: DVec3, label: &str) -> Result<DepthMap, BenchError> {
    let s = RenderSettings {
        iso: p.iso,
        view,
        ..RenderSettings::default()
    };
    render(&p.volume, &s, None)
        .map(|(m, _)| m)
        .map_err(|source| BenchError::Render {
            what: format!("shading {label}"),
            source,
        })
}

pub fn table(runs: &[ShadingRun]) -> Result<Table, BenchError> {
    let mut t = Table::new(
        "shading.csv",
        &[
            "phantom",
            "class",
            "method",
            "pixels",
            "mean_deg",
            "p50_deg",
            "p95_deg",
            "max_deg",
            "truth_pixels",
            "truth_p50_deg",
            "truth_p95_deg",
            "seconds",
        ],
    );
    for r in runs {
        t.push(vec![
            r.phantom.clone(),
            r.class.into(),
            r.method.to_string(),
            r.pixels.to_string(),
            num(r.mean_deg, 4),
            num(r.p50_deg, 4),
            num(r.p95_deg, 4),
            num(r.max_deg, 4),
            r.truth_pixels.to_string(),
            num(r.truth_p50_deg, 4),
            num(r.truth_p95_deg, 4),
            num(r.seconds, 5),
        ])?;
    }
    Ok(t)
}

/// One panel per phantom and class: per method, the p50 (dot) and p95 (cross) angular error
/// against the spline gradient, over the time the method takes. Errors of 0 (the gradient
/// against itself) sit at the axis floor.
pub fn charts(runs: &[ShadingRun]) -> Vec<ScatterChart> {
    let mut keys: Vec<(String, &'static str)> = Vec::new();
    for r in runs {
        let k = (r.phantom.clone(), r.class);
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys.iter()
        .filter_map(|(ph, class)| {
            let mut series = Vec::new();
            for (ci, m) in METHODS.iter().enumerate() {
                let Some(r) = runs.iter().find(|r| {
                    &r.phantom == ph && r.class == *class && r.method == *m && r.pixels > 0
                }) else {
                    continue;
                };
                for (marker, y, what) in [
                    (Marker::Dot, r.p50_deg, "p50"),
                    (Marker::Cross, r.p95_deg, "p95"),
                ] {
                    series.push(Series {
                        label: format!("{m} {what}"),
                        color: ci,
                        marker,
                        points: vec![Point {
                            x: r.seconds,
                            y,
                            label: None,
                        }],
                    });
                }
            }
            (!series.is_empty()).then(|| ScatterChart {
                title: format!("{ph}, {class} pixels: normal error vs shading time"),
                x_label: "shading time, s".into(),
                y_label: "angle to the spline gradient, degrees".into(),
                series,
            })
        })
        .collect()
}

/// The printed table.
pub fn summary(plan: &ShadingPlan, runs: &[ShadingRun]) -> String {
    let mut s = format!(
        "isomill bench shading ({} plan): angle between each method's normal and the analytic \
         B-spline gradient at the hit (and the true surface's normal), degrees; view {:.2}; \
         time to shade the whole image.\n\n{:<15} {:<7} {:<16} {:>7} {:>8} {:>8} {:>8} {:>8} \
         {:>9} {:>9} {:>9}\n",
        plan.name,
        plan.view,
        "phantom",
        "class",
        "method",
        "pixels",
        "mean",
        "p50",
        "p95",
        "max",
        "true p50",
        "true p95",
        "seconds"
    );
    for r in runs {
        s.push_str(&format!(
            "{:<15} {:<7} {:<16} {:>7} {:>8.3} {:>8.3} {:>8.3} {:>8.2} {:>9.3} {:>9.3} {:>9.5}\n",
            r.phantom,
            r.class,
            r.method.to_string(),
            r.pixels,
            r.mean_deg,
            r.p50_deg,
            r.p95_deg,
            r.max_deg,
            r.truth_p50_deg,
            r.truth_p95_deg,
            r.seconds
        ));
    }
    s
}

/// Runs the plan into `out` (`shading.csv`, `shading.png`, `shading.txt`); returns the
/// runs and the summary, which ends with the whole run's clock.
pub fn run(
    plan: &ShadingPlan,
    out: &Path,
    log: &mut dyn Write,
) -> Result<(Vec<ShadingRun>, String), BenchError> {
    std::fs::create_dir_all(out).map_err(|source| BenchError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let clock = super::cpu::Clock::start();
    let mut runs = Vec::new();
    for pc in &plan.phantoms {
        let p = build(&pc.spec);
        let map = render_phantom(&p, plan.view, &pc.label)?;
        let jump = TruthParams::for_spacing(pc.spec.spacing).jump_mm;
        let got = measure(&pc.label, &map, p.shape.as_ref(), jump, plan.repeats);
        let _ = writeln!(
            log,
            "shading {}: {}x{} px, {} runs",
            pc.label,
            map.width,
            map.height,
            got.len()
        );
        runs.extend(got);
    }
    table(&runs)?.write(&out.join("shading.csv"))?;
    let panels = charts(&runs);
    chart::write_png(&out.join("shading.png"), &panels, 2, plan.panel)?;
    let summary = format!(
        "{}\nwhole bench: {}\n",
        summary(plan, &runs),
        clock.stop().describe()
    );
    let path = out.join("shading.txt");
    crate::fsutil::write_atomic(&path, |w| w.write_all(summary.as_bytes()))
        .map_err(|source| BenchError::Io { path, source })?;
    Ok((runs, summary))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A depth-map of a tilted plane with a step, seen down −z, with exact normals.
    fn plane_with_step() -> DepthMap {
        let (w, h) = (12, 8);
        let slope: f64 = 0.3;
        let mut z = Vec::new();
        for _r in 0..h {
            for c in 0..w {
                let base = 10.0 + slope * c as f64 * 0.5;
                z.push((if c >= 6 { base + 5.0 } else { base }) as f32);
            }
        }
        // Surface z = 10 + slope·u (+5 past the step), seen along −z: n ∝ slope·right − view.
        let n = (DVec3::X * slope - DVec3::NEG_Z).normalize();
        DepthMap {
            width: w,
            height: h,
            z,
            normal: vec![n.as_vec3().to_array(); w * h],
            cap: Vec::new(),
            pixel_size: 0.5,
            origin: DVec3::ZERO,
            right: DVec3::X,
            down: DVec3::NEG_Y,
            view: DVec3::NEG_Z,
            iso: 0.0,
            interpolant: "bspline".into(),
            tolerance: 0.001,
        }
    }

    #[test]
    fn classes_and_method_normals() {
        let m = plane_with_step();
        assert_eq!(classify(&m, 2, 3, 1.0), Some("smooth"));
        assert_eq!(classify(&m, 5, 3, 1.0), Some("edge"));
        assert_eq!(classify(&m, 6, 3, 1.0), Some("edge"));
        assert_eq!(classify(&m, 0, 3, 1.0), Some("edge"), "the image border");
        let g = method_normal(&m, 3, 3, Shading::Gradient).unwrap();
        for method in METHODS {
            // On the smooth part every method finds the plane's normal.
            let n = method_normal(&m, 3, 3, method).unwrap();
            assert!(angle(n, g) < 1e-3, "{method}: {}", angle(n, g));
        }
        // At the step the central difference is fooled; the paper's cases are not.
        let central = method_normal(&m, 5, 3, Shading::ZBufferCentral).unwrap();
        let paper = method_normal(&m, 5, 3, Shading::ZBuffer).unwrap();
        assert!(angle(central, g) > 45.0);
        assert!(angle(paper, g) < 1e-3);
    }

    #[test]
    fn measure_reports_every_method_and_class() {
        let m = plane_with_step();
        struct Plane;
        impl Shape for Plane {
            fn inside(&self, _: DVec3) -> bool {
                false
            }
            fn first_hit(&self, o: DVec3, d: DVec3) -> Option<f64> {
                // z = 10 + 0.3·x below the image plane, along −z.
                let depth = 10.0 + 0.3 * o.x;
                (d == DVec3::NEG_Z).then_some(o.z + depth)
            }
        }
        let runs = measure("plane", &m, &Plane, 1.0, 1);
        assert_eq!(runs.len(), METHODS.len() * CLASSES.len());
        let find = |method, class| {
            runs.iter()
                .find(|r| r.method == method && r.class == class)
                .unwrap()
        };
        let g = find(Shading::Gradient, "smooth");
        assert!(g.max_deg < 1e-3 && g.pixels > 0);
        assert!(g.truth_p95_deg < 0.01, "{}", g.truth_p95_deg);
        assert!(find(Shading::ZBufferCentral, "edge").p95_deg > 45.0);
        assert!(find(Shading::ZBuffer, "edge").p50_deg < 1e-3);
        let text = summary(&ShadingPlan::quick(), &runs);
        assert!(
            text.contains("zbuffer-isomill") && text.contains("edge"),
            "{text}"
        );
        assert_eq!(table(&runs).unwrap().rows().len(), runs.len());
        assert_eq!(charts(&runs).len(), 2);
    }
}
