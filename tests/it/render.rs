//! The ray caster against analytic truth and against a dense reference of the same
//! interpolant. Test volumes are built here (sampled shapes with partial voluming by
//! supersampling, and seeded noise) so that the tests do not depend on the phantoms.

use glam::DVec3;
use isomill::render::caster::{cast, cast_fixed_unskipped, Ray, Scene};
use isomill::render::kernel::Kernel;
use isomill::render::{render, Interpolant, RenderError, RenderSettings, Search};
use isomill::volume::{Volume, VolumeError};
use rand::{Rng, SeedableRng};

const AIR: f32 = -1000.0;
const BONE: f32 = 1000.0;

/// Samples a solid with partial voluming: each voxel holds the fraction of `ss³` sub-samples
/// (over the voxel's cell, centred on the voxel) that are inside, mapped to air..bone.
fn sampled(
    dims: [usize; 3],
    spacing: [f64; 3],
    origin: [f64; 3],
    ss: usize,
    inside: impl Fn(DVec3) -> bool,
) -> Volume {
    let mut data = Vec::with_capacity(dims.iter().product());
    let sp = DVec3::from_array(spacing);
    let o = DVec3::from_array(origin);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let centre = o + DVec3::new(i as f64, j as f64, k as f64) * sp;
                let mut n = 0;
                for c in 0..ss * ss * ss {
                    let sub = DVec3::new(
                        ((c % ss) as f64 + 0.5) / ss as f64 - 0.5,
                        (((c / ss) % ss) as f64 + 0.5) / ss as f64 - 0.5,
                        ((c / (ss * ss)) as f64 + 0.5) / ss as f64 - 0.5,
                    );
                    if inside(centre + sub * sp) {
                        n += 1;
                    }
                }
                let frac = n as f32 / (ss * ss * ss) as f32;
                data.push(AIR + (BONE - AIR) * frac);
            }
        }
    }
    Volume::new(dims, spacing, origin, data).unwrap()
}

/// A smooth edge: `−1000·tanh(sd/0.8 mm)` of a signed distance (negative inside), whose zero
/// level is exactly the shape's surface.
fn smooth(dims: [usize; 3], spacing: [f64; 3], sd: impl Fn(DVec3) -> f64) -> Volume {
    let mut data = Vec::with_capacity(dims.iter().product());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let p = DVec3::new(
                    i as f64 * spacing[0],
                    j as f64 * spacing[1],
                    k as f64 * spacing[2],
                );
                data.push((-1000.0 * (sd(p) / 0.8).tanh()) as f32);
            }
        }
    }
    Volume::new(dims, spacing, [0.0; 3], data).unwrap()
}

fn settings(iso: f32, view: DVec3) -> RenderSettings {
    RenderSettings {
        iso,
        view,
        threads: Some(2),
        ..RenderSettings::default()
    }
}

/// The first sample at or above iso along the clipped ray, stepping `h` mm from the entry,
/// evaluating the same interpolant without any skipping.
fn dense_first_hit(scene: &Scene, ray: &Ray, h: f64) -> Option<f64> {
    let (tn, tf, _) = scene.clip(ray)?;
    let mut k = 0u64;
    loop {
        let t = tn + k as f64 * h;
        if t > tf {
            return None;
        }
        if scene.value_at(ray.origin + ray.dir * t) >= scene.iso {
            return Some(t);
        }
        k += 1;
    }
}

/// Whether some point within `tol/2` of `t` (sampled finely) is at or above iso, allowing
/// for the change of the field between the samples.
fn genuine(scene: &Scene, ray: &Ray, t: f64, tol: f64) -> bool {
    let n = 20;
    let mut best = f64::NEG_INFINITY;
    for i in 0..=n {
        let s = t - tol / 2.0 + tol * i as f64 / n as f64;
        best = best.max(scene.value_at(ray.origin + ray.dir * s));
    }
    best >= scene.iso - 0.5
}

/// Compares the exact caster with a dense reference on every ray; returns (rays the dense
/// reference hits, rays the caster hits).
fn check_against_dense(scene: &Scene, rays: &[Ray], h: f64, what: &str) -> (usize, usize) {
    let tol = scene.tolerance;
    let (mut dense_hits, mut hits) = (0, 0);
    for (i, ray) in rays.iter().enumerate() {
        let d = dense_first_hit(scene, ray, h);
        let e = cast(scene, ray);
        if let Some(td) = d {
            dense_hits += 1;
            let e = e.unwrap_or_else(|| {
                panic!("{what}: ray {i} missed a hit at {td} that dense sampling finds")
            });
            assert!(
                e.t <= td + tol,
                "{what}: ray {i} hit at {} after the dense first hit {td}",
                e.t
            );
        }
        if let Some(e) = e {
            hits += 1;
            assert!(
                genuine(scene, ray, e.t, tol),
                "{what}: ray {i} false hit at {}",
                e.t
            );
            assert!(
                (e.normal.length() - 1.0).abs() < 1e-9,
                "{what}: normal not unit"
            );
        }
    }
    (dense_hits, hits)
}

#[test]
fn reference_table_of_weights() {
    // Generated by tools/bc_reference.py (exact rational arithmetic).
    let table = include_str!("../data/bc_weights.txt");
    let mut rows = 0;
    for line in table.lines().filter(|l| !l.starts_with('#')) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        assert_eq!(v.len(), 11);
        let k = Kernel::new(Interpolant::Bc { b: v[0], c: v[1] });
        let (w, d) = (k.weights(v[2]), k.dweights(v[2]));
        for i in 0..4 {
            assert!((w[i] - v[3 + i]).abs() < 1e-14, "{line}: w{i} = {}", w[i]);
            assert!((d[i] - v[7 + i]).abs() < 1e-13, "{line}: dw{i} = {}", d[i]);
        }
        rows += 1;
    }
    assert_eq!(rows, 32);
    // The named kernels are the same matrices as their (B, C).
    for (ip, b, c) in [
        (Interpolant::BSpline, 1.0, 0.0),
        (Interpolant::BSplinePrefiltered, 1.0, 0.0),
        (Interpolant::CatmullRom, 0.0, 0.5),
        (Interpolant::Mitchell, 1.0 / 3.0, 1.0 / 3.0),
    ] {
        assert_eq!(Kernel::new(ip).m, Kernel::new(Interpolant::Bc { b, c }).m);
    }
}

/// How far the paper's B-spline (control points = voxels) moves a sphere's iso-surface inwards
/// at the point of outward normal `n`: evaluating the spline convolves the data with the cubic
/// B-spline, whose variance is `s²/3` along an axis of spacing `s`. To second order a blur of
/// covariance Σ moves a level set along its normal by `tr(Σ·H)/2`, with `H = (I − n nᵀ)/r` the
/// Hessian of a sphere's signed distance: `(tr Σ − nᵀΣn) / 2r`.
fn bspline_shrink(spacing: [f64; 3], r: f64, n: DVec3) -> f64 {
    let var = DVec3::from_array(spacing.map(|s| s * s / 3.0));
    (var.x + var.y + var.z - (n * n).dot(var)) / (2.0 * r)
}

/// Worst depth error (mm, against the analytic sphere of radius `r − shrink(n)` at the point of
/// normal `n`) and worst normal error (degrees) over the pixels whose ray meets the sphere at
/// least 1 mm inside its silhouette.
fn sphere_errors(
    vol: &Volume,
    c: DVec3,
    r: f64,
    view: DVec3,
    ip: Interpolant,
    shrink: impl Fn(DVec3) -> f64,
) -> (f64, f64, usize) {
    let mut s = settings(0.0, view);
    s.interpolant = ip;
    let (map, stats) = render(vol, &s, None).unwrap();
    assert_eq!(stats.rays as usize, map.width * map.height);
    let (mut worst, mut worst_normal, mut checked) = (0.0f64, 0.0f64, 0);
    for row in 0..map.height {
        for col in 0..map.width {
            let p0 = map.origin
                + map.right * (col as f64 * map.pixel_size)
                + map.down * (row as f64 * map.pixel_size);
            let off = (p0 - c) - map.view * (p0 - c).dot(map.view);
            if off.length() > r - 1.0 {
                continue;
            }
            let hit = map
                .world_hit(col, row)
                .expect("a ray through the sphere hits");
            let radial = (hit - c).normalize();
            worst = worst.max(((hit - c).length() - (r - shrink(radial))).abs());
            let n = DVec3::from_array(map.normal[map.index(col, row)].map(|v| v as f64));
            worst_normal = worst_normal.max(n.angle_between(radial).to_degrees());
            checked += 1;
        }
    }
    (worst, worst_normal, checked)
}

/// A sphere of radius 11 mm on an anisotropic grid, against the analytic sphere.
///
/// Smooth edge (tanh, 0.8 mm): the prefiltered B-spline is 4th-order accurate on smooth data,
/// so the depth error stays below 0.03 mm and the normals within 3° (measured: 0.014 mm, 1.6°);
/// refinement adds at most tolerance/2 = 0.5 µm. The paper's B-spline smooths: against the
/// sphere shrunk by [`bspline_shrink`] it meets the same bounds (measured: 0.014 mm, 1.5°);
/// against the sphere itself its error is mostly that shrink (measured 0.037 mm), within the
/// other cubics' bound.
///
/// Partial-volume edge (4³ supersampled box filter): the edge is a ramp only one voxel wide
/// sampled once per voxel, so aliasing moves the 50 % level by up to ~0.07 voxel whatever the
/// interpolant (measured 0.068 mm for 4³ and 0.063 mm for 8³ supersampling): bound 0.1 mm.
#[test]
fn sphere_matches_analytic_truth() {
    let spacing = [0.8, 1.0, 0.9];
    let c = DVec3::new(16.3, 17.1, 15.6);
    let r = 11.0;
    let soft = smooth([41, 35, 36], spacing, |p| (p - c).length() - r);
    let hard = sampled([41, 35, 36], spacing, [0.0; 3], 4, |p| {
        (p - c).length() <= r
    });
    let none = |_: DVec3| 0.0;
    let paper = |n: DVec3| bspline_shrink(spacing, r, n);
    for view in [DVec3::NEG_Z, DVec3::X, DVec3::new(0.4, -0.3, -0.8)] {
        let pre = Interpolant::BSplinePrefiltered;
        let (depth, normal, n) = sphere_errors(&soft, c, r, view, pre, none);
        assert!(n > 150, "{view}: only {n} pixels checked");
        assert!(depth < 0.03, "{view}: smooth depth error {depth} mm");
        assert!(normal < 3.0, "{view}: smooth normal error {normal} deg");
        let (depth, _, _) = sphere_errors(&hard, c, r, view, pre, none);
        assert!(depth < 0.1, "{view}: partial-volume depth error {depth} mm");
        let bs = Interpolant::BSpline;
        let (depth, normal, _) = sphere_errors(&soft, c, r, view, bs, paper);
        assert!(
            depth < 0.03,
            "{view} bspline: depth {depth} mm from the shrunk sphere"
        );
        assert!(
            normal < 3.0,
            "{view} bspline: smooth normal error {normal} deg"
        );
        let (depth, _, _) = sphere_errors(&hard, c, r, view, bs, paper);
        assert!(
            depth < 0.1,
            "{view} bspline: partial-volume depth error {depth} mm"
        );
        for ip in [
            Interpolant::BSpline,
            Interpolant::CatmullRom,
            Interpolant::Mitchell,
            Interpolant::Trilinear,
        ] {
            let (depth, _, _) = sphere_errors(&soft, c, r, view, ip, none);
            assert!(depth < 0.06, "{view} {ip}: smooth depth error {depth} mm");
        }
    }
}

/// The paper's cubic B-spline written out independently of the renderer: the voxel values are
/// the control points (edge voxels repeated outside the grid) and the weights are those of the
/// uniform cubic B-spline, `((1−t)³, 3t³−6t²+4, −3t³+3t²+3t+1, t³) / 6`.
fn paper_bspline(vol: &Volume, p: DVec3) -> f64 {
    let dims = vol.dims();
    let x = (p - DVec3::from_array(vol.origin())) / DVec3::from_array(vol.spacing());
    let mut taps = [[0.0f64; 4]; 3];
    let mut base = [0isize; 3];
    for a in 0..3 {
        let f = x[a].floor();
        let t = x[a] - f;
        base[a] = f as isize - 1;
        let u = 1.0 - t;
        taps[a] = [
            u * u * u / 6.0,
            (3.0 * t * t * t - 6.0 * t * t + 4.0) / 6.0,
            (-3.0 * t * t * t + 3.0 * t * t + 3.0 * t + 1.0) / 6.0,
            t * t * t / 6.0,
        ];
    }
    let at = |a: usize, k: usize| (base[a] + k as isize).clamp(0, dims[a] as isize - 1) as usize;
    let mut v = 0.0;
    for k in 0..4 {
        for j in 0..4 {
            for i in 0..4 {
                let w = taps[0][i] * taps[1][j] * taps[2][k];
                v += w * vol.get(at(0, i), at(1, j), at(2, k)) as f64;
            }
        }
    }
    v
}

/// `bspline` is the paper's B-spline: on a partial-volumed ellipsoid at CT spacing
/// (1 × 1 × 2.3 mm) the renderer's hits and the first crossing of [`paper_bspline`] along the
/// same rays agree to under 1 µm at the 99th percentile. The prefiltered spline, a different
/// function, does not.
#[test]
fn bspline_is_the_paper_spline_with_voxels_as_control_points() {
    let spacing = [1.0, 1.0, 2.3];
    let c = DVec3::new(13.2, 11.7, 15.1);
    let axes = DVec3::new(9.0, 7.0, 11.0);
    let vol = sampled([27, 24, 14], spacing, [0.0; 3], 4, |q| {
        ((q - c) / axes).length_squared() <= 1.0
    });
    let (lo, hi) = vol.bounds();
    // The independent first crossing: 0.02 mm steps from the box entry, then bisection.
    let crossing = |o: DVec3, d: DVec3| -> Option<f64> {
        let (mut tn, mut tf) = (0.0f64, f64::INFINITY);
        for a in 0..3 {
            if d[a] == 0.0 {
                continue;
            }
            let (t1, t2) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
            tn = tn.max(t1.min(t2));
            tf = tf.min(t1.max(t2));
        }
        let f = |t: f64| paper_bspline(&vol, o + d * t);
        let h = 0.02;
        let mut t = tn;
        while t <= tf {
            if f(t) >= 0.0 {
                let (mut a, mut b) = ((t - h).max(tn), t);
                if f(a) >= 0.0 {
                    return Some(a);
                }
                for _ in 0..60 {
                    let m = 0.5 * (a + b);
                    if f(m) >= 0.0 {
                        b = m;
                    } else {
                        a = m;
                    }
                }
                return Some(b);
            }
            t += h;
        }
        None
    };
    for ip in [Interpolant::BSpline, Interpolant::BSplinePrefiltered] {
        for view in [DVec3::NEG_Z, DVec3::new(0.3, -0.5, -0.8)] {
            let mut s = settings(0.0, view);
            s.interpolant = ip;
            s.pixel_mm = Some(0.7);
            let (map, _) = render(&vol, &s, None).unwrap();
            let mut diffs = Vec::new();
            for row in 0..map.height {
                for col in 0..map.width {
                    let z = map.z[map.index(col, row)];
                    let o = map.origin
                        + map.right * (col as f64 * map.pixel_size)
                        + map.down * (row as f64 * map.pixel_size);
                    if let (true, Some(t)) = (z.is_finite(), crossing(o, map.view)) {
                        diffs.push((z as f64 - t).abs());
                    }
                }
            }
            assert!(diffs.len() > 300, "{ip} {view}: {} hits", diffs.len());
            diffs.sort_by(f64::total_cmp);
            let p99 = diffs[diffs.len() * 99 / 100];
            println!("{ip} {view}: p99 {p99} mm over {} hits", diffs.len());
            if ip == Interpolant::BSpline {
                assert!(p99 < 0.001, "{view}: p99 {p99} mm from the paper's spline");
            } else {
                assert!(
                    p99 > 0.01,
                    "{view}: the prefiltered spline is another function"
                );
            }
        }
    }
}

/// An oblique plane (smooth edge) seen from an oblique direction: hits lie on the plane and
/// normals match, away from the box faces, where clamped taps distort the field. Bounds as
/// for the smooth sphere, without curvature.
#[test]
fn oblique_plane_matches_analytic_truth() {
    let n = DVec3::new(0.3, -0.45, 0.84).normalize();
    let d0 = n.dot(DVec3::new(12.0, 12.0, 10.0));
    let vol = smooth([25, 25, 21], [1.0; 3], |p| n.dot(p) - d0);
    for ip in [
        Interpolant::BSpline,
        Interpolant::BSplinePrefiltered,
        Interpolant::CatmullRom,
        Interpolant::Mitchell,
    ] {
        let mut s = settings(0.0, DVec3::new(-0.2, 0.3, -1.0));
        s.interpolant = ip;
        let (map, _) = render(&vol, &s, None).unwrap();
        let (mut checked, mut worst, mut worst_normal) = (0, 0.0f64, 0.0f64);
        for row in 0..map.height {
            for col in 0..map.width {
                let Some(hit) = map.world_hit(col, row) else {
                    continue;
                };
                let inner = (0..3).all(|a| hit[a] > 3.0 && hit[a] < [24.0, 24.0, 20.0][a] - 3.0);
                if !inner {
                    continue;
                }
                worst = worst.max((n.dot(hit) - d0).abs());
                let nn = DVec3::from_array(map.normal[map.index(col, row)].map(|v| v as f64));
                worst_normal = worst_normal.max(nn.angle_between(n).to_degrees());
                checked += 1;
            }
        }
        assert!(checked > 100, "{ip}: {checked}");
        // A plane has no curvature, so the paper's B-spline does not move it.
        let bspline = matches!(ip, Interpolant::BSpline | Interpolant::BSplinePrefiltered);
        let (bound, nbound) = if bspline { (0.03, 3.0) } else { (0.06, 10.0) };
        assert!(worst < bound, "{ip}: plane error {worst} mm");
        assert!(
            worst_normal < nbound,
            "{ip}: normal error {worst_normal} deg"
        );
    }
}

/// Thin tilted plates, 0.3 to 3 voxels thick: the exact search finds every first hit that a
/// dense reference (0.004 mm steps, no skipping) finds, and no false ones, for every kernel.
#[test]
fn thin_plates_no_missed_first_hit() {
    let normal = DVec3::new(0.15, 0.25, 1.0).normalize();
    let plates = [
        (0.3, 4.0),
        (0.6, 8.0),
        (1.0, 12.0),
        (2.0, 17.0),
        (3.0, 23.0),
    ];
    let vol = sampled([28, 28, 30], [1.0; 3], [0.0; 3], 5, |p| {
        let h = normal.dot(p - DVec3::new(14.0, 14.0, 0.0));
        plates.iter().any(|&(th, at)| (h - at).abs() <= th / 2.0)
    });
    // Looking up from below, so the thinnest plate is met first.
    let view = DVec3::new(0.05, -0.1, 1.0).normalize();
    let mut fixed_coarse_misses = 0;
    for ip in [
        Interpolant::BSpline,
        Interpolant::BSplinePrefiltered,
        Interpolant::CatmullRom,
        Interpolant::Mitchell,
        Interpolant::Trilinear,
    ] {
        // Thin plates only reach −1000 + 2000·0.3 = −400 HU, so look for a low iso.
        let iso = -800.0;
        let scene = Scene::new(&vol, ip, iso, Search::Exact, 0.001);
        let mut rays = Vec::new();
        for i in 0..26 {
            for j in 0..26 {
                rays.push(Ray {
                    origin: DVec3::new(1.0 + i as f64 * 1.03, 1.0 + j as f64 * 0.97, -10.0),
                    dir: view,
                });
            }
        }
        let (dense, hits) = check_against_dense(&scene, &rays, 0.004, &format!("plates {ip}"));
        assert!(dense > 500, "{ip}: the plates must be seen ({dense})");
        assert!(hits >= dense);
        // The coarse fixed-step baseline does miss some first hits here (which is why the
        // exact search exists): the test volume does hold features it can step over.
        let coarse = Scene::new(&vol, ip, iso, Search::Fixed { step_mm: 3.0 }, 0.001);
        for ray in &rays {
            let (e, f) = (cast(&scene, ray), cast(&coarse, ray));
            if let (Some(e), f) = (e, f) {
                if f.is_none_or(|f| f.t > e.t + 0.01) {
                    fixed_coarse_misses += 1;
                }
            }
        }
    }
    assert!(fixed_coarse_misses > 0);
}

/// Seeded noise on a smooth blob: many crossings per ray, all first hits found.
#[test]
fn noisy_data_no_missed_first_hit() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(20261213);
    let dims = [20usize, 18, 16];
    let mut data = Vec::new();
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let r = ((i as f64 - 10.0).powi(2)
                    + (j as f64 - 9.0).powi(2)
                    + (k as f64 - 8.0).powi(2))
                .sqrt();
                let base = 600.0 - 90.0 * r;
                data.push((base + rng.random_range(-400.0..400.0)) as f32);
            }
        }
    }
    let vol = Volume::new(dims, [1.0, 1.1, 0.9], [-3.0, 2.0, 1.0], data).unwrap();
    let mut rays = Vec::new();
    for _ in 0..500 {
        let dir = DVec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if dir.length() < 0.1 {
            continue;
        }
        let dir = dir.normalize();
        let target = DVec3::new(
            rng.random_range(-3.0..16.0),
            rng.random_range(2.0..21.0),
            rng.random_range(1.0..14.5),
        );
        rays.push(Ray {
            origin: target - dir * 40.0,
            dir,
        });
    }
    for ip in [
        Interpolant::BSpline,
        Interpolant::BSplinePrefiltered,
        Interpolant::CatmullRom,
        Interpolant::Mitchell,
        Interpolant::Bc { b: 0.0, c: 1.0 },
    ] {
        let scene = Scene::new(&vol, ip, 100.0, Search::Exact, 0.001);
        let (dense, _) = check_against_dense(&scene, &rays, 0.004, &format!("noise {ip}"));
        assert!(dense > 100, "{ip}: {dense}");
    }
}

/// Rays along the six axis directions take the column walk and the cached column reduction:
/// they too must find every first hit dense sampling finds, on noisy data, from origins on
/// and between voxel planes, outside and inside the box; and the fixed-step search on them
/// must equal the unskipped fixed stepping exactly.
#[test]
fn axis_rays_no_missed_first_hit() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(77);
    let dims = [14usize, 12, 11];
    let mut data = Vec::new();
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let r = ((i as f64 - 7.0).powi(2)
                    + (j as f64 - 6.0).powi(2)
                    + (k as f64 - 5.0).powi(2))
                .sqrt();
                data.push((500.0 - 100.0 * r + rng.random_range(-450.0..450.0)) as f32);
            }
        }
    }
    let spacing = [1.0, 0.8, 2.3];
    let vol = Volume::new(dims, spacing, [2.0, -1.0, 0.5], data).unwrap();
    let lo = DVec3::new(2.0, -1.0, 0.5);
    let hi = lo + DVec3::new(13.0 * 1.0, 11.0 * 0.8, 10.0 * 2.3);
    let mut rays = Vec::new();
    for m in 0..3 {
        for sign in [1.0, -1.0] {
            let mut dir = DVec3::ZERO;
            dir[m] = sign;
            for q in 0..120 {
                let mut p = DVec3::new(
                    rng.random_range(lo.x..hi.x),
                    rng.random_range(lo.y..hi.y),
                    rng.random_range(lo.z..hi.z),
                );
                // Every third ray exactly on voxel planes of the fixed axes.
                if q % 3 == 0 {
                    for a in 0..3 {
                        let k = ((p[a] - lo[a]) / spacing[a]).round();
                        p[a] = lo[a] + k * spacing[a];
                    }
                }
                // Half start outside the box, half inside.
                let origin = if q % 2 == 0 { p - dir * 40.0 } else { p };
                rays.push(Ray { origin, dir });
            }
        }
    }
    for ip in [
        Interpolant::BSpline,
        Interpolant::BSplinePrefiltered,
        Interpolant::Trilinear,
        Interpolant::CatmullRom,
        Interpolant::Bc { b: 0.0, c: 1.0 },
    ] {
        let mut scene = Scene::new(&vol, ip, 150.0, Search::Exact, 0.001);
        let (dense, hits) = check_against_dense(&scene, &rays, 0.004, &format!("axis {ip}"));
        assert!(dense > 200 && hits >= dense, "{ip}: {dense} {hits}");
        scene.search = Search::Fixed { step_mm: 0.2 };
        for (i, ray) in rays.iter().enumerate() {
            let want = cast_fixed_unskipped(&scene, ray, 0.2);
            assert_eq!(cast(&scene, ray).map(|h| h.t), want, "{ip} ray {i}");
        }
    }
}

/// The fixed-step search skips only proven-empty space, so it returns exactly what plain
/// marching on the same lattice (entry + k·step, then bisection) returns.
#[test]
fn fixed_search_equals_plain_marching() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(99);
    let dims = [16usize, 15, 14];
    let data: Vec<f32> = (0..dims.iter().product::<usize>())
        .map(|i| {
            let (x, y) = ((i % 16) as f32, ((i / 16) % 15) as f32);
            -300.0 + 40.0 * (x + y) + rng.random_range(-300.0..300.0f32)
        })
        .collect();
    let vol = Volume::new(dims, [1.0, 0.8, 1.2], [0.0; 3], data).unwrap();
    let (step, tol) = (0.3, 0.001);
    let scene = Scene::new(
        &vol,
        Interpolant::Mitchell,
        400.0,
        Search::Fixed { step_mm: step },
        tol,
    );
    let mut hits = 0;
    for i in 0..400 {
        let dir = DVec3::new(0.2 + 0.001 * i as f64, -0.3, -1.0).normalize();
        let origin = DVec3::new((i % 20) as f64 * 0.8, (i / 20) as f64 * 0.6, 30.0);
        let ray = Ray { origin, dir };
        let got = cast(&scene, &ray).map(|h| h.t);
        let want = scene.clip(&ray).and_then(|(tn, tf, _)| {
            let at = |t: f64| scene.value_at(origin + dir * t);
            let mut k = 0;
            loop {
                let t = tn + k as f64 * step;
                if t > tf {
                    return None;
                }
                if at(t) >= scene.iso {
                    if k == 0 {
                        return Some(tn);
                    }
                    let (mut lo, mut hi) = (t - step, t);
                    while hi - lo > tol {
                        let m = 0.5 * (lo + hi);
                        if at(m) >= scene.iso {
                            hi = m;
                        } else {
                            lo = m;
                        }
                    }
                    return Some(0.5 * (lo + hi));
                }
                k += 1;
            }
        });
        assert_eq!(got, want, "ray {i}");
        hits += got.is_some() as usize;
    }
    assert!(hits > 50 && hits < 400, "{hits}");
}

/// Rays nearly tangent to a sphere: hits agree with the dense reference, no false hits, and
/// rays clearly outside the sphere miss.
#[test]
fn grazing_rays() {
    let c = DVec3::new(12.0, 12.0, 12.0);
    let r = 8.0;
    let vol = sampled([25, 25, 25], [1.0; 3], [0.0; 3], 4, |p| {
        (p - c).length() <= r
    });
    let scene = Scene::new(&vol, Interpolant::BSpline, 0.0, Search::Exact, 0.001);
    let dir = DVec3::new(1.0, 0.02, 0.0).normalize();
    let mut rays = Vec::new();
    for i in 0..200 {
        // Offsets from the centre line, 7.5 to 8.5 mm.
        let b = r - 0.5 + i as f64 * 0.005;
        rays.push(Ray {
            origin: DVec3::new(-5.0, c.y - 0.02 * 17.0, c.z + b),
            dir,
        });
    }
    let (dense, hits) = check_against_dense(&scene, &rays, 0.002, "grazing");
    assert!(dense > 50 && hits < rays.len(), "{dense} {hits}");
    // Far outside: nothing.
    let far = Ray {
        origin: DVec3::new(-5.0, 12.0, c.z + r + 2.5),
        dir: DVec3::X,
    };
    assert!(cast(&scene, &far).is_none());
}

#[test]
fn rays_starting_inside_report_the_entry_face() {
    let vol = Volume::filled([6, 5, 4], [1.0, 0.5, 2.0], [1.0, 2.0, 3.0], BONE).unwrap();
    for (view, face) in [
        (DVec3::NEG_Z, DVec3::Z),
        (DVec3::X, DVec3::NEG_X),
        (DVec3::NEG_Y, DVec3::Y),
    ] {
        for search in [Search::Exact, Search::Fixed { step_mm: 0.1 }] {
            let mut s = settings(0.0, view);
            s.search = search;
            let (map, stats) = render(&vol, &s, None).unwrap();
            assert_eq!(stats.hits, stats.rays);
            for (i, &z) in map.z.iter().enumerate() {
                assert!(z.abs() < 1e-6, "{view} {search}: z = {z}");
                let n = DVec3::from_array(map.normal[i].map(|v| v as f64));
                assert!((n - face).length() < 1e-6, "{view}: normal {n}");
            }
        }
    }
    // An oblique view: every depth is the distance to the box along the ray, ≥ 0.
    let (map, stats) = render(&vol, &settings(0.0, DVec3::new(1.0, 1.0, -1.0)), None).unwrap();
    assert!(stats.hits > 0);
    let (lo, hi) = vol.bounds();
    for r in 0..map.height {
        for c in 0..map.width {
            if let Some(p) = map.world_hit(c, r) {
                assert!(map.z[map.index(c, r)] >= 0.0);
                let on_face =
                    (0..3).any(|a| (p[a] - lo[a]).abs() < 1e-4 || (p[a] - hi[a]).abs() < 1e-4);
                assert!(on_face, "{p} is not on the box");
            }
        }
    }
}

#[test]
fn empty_volume_misses_everywhere() {
    let vol = Volume::filled([10, 9, 8], [1.0; 3], [0.0; 3], AIR).unwrap();
    for search in [Search::Exact, Search::Fixed { step_mm: 0.5 }] {
        let mut s = settings(0.0, DVec3::new(0.3, 0.2, -1.0));
        s.search = search;
        let (map, stats) = render(&vol, &s, None).unwrap();
        assert_eq!(stats.hits, 0);
        assert!(map.z.iter().all(|z| *z == f32::INFINITY));
        assert!(map.normal.iter().all(|n| *n == [0.0; 3]));
    }
}

#[test]
fn one_voxel_volume() {
    for value in [BONE, AIR] {
        let vol = Volume::filled([1, 1, 1], [0.7; 3], [5.0, 6.0, 7.0], value).unwrap();
        for ip in [
            Interpolant::BSpline,
            Interpolant::Trilinear,
            Interpolant::CatmullRom,
        ] {
            for view in [DVec3::NEG_Z, DVec3::new(1.0, 2.0, 3.0)] {
                let mut s = settings(0.0, view);
                s.interpolant = ip;
                let (map, stats) = render(&vol, &s, None).unwrap();
                assert_eq!((map.width, map.height), (1, 1));
                assert_eq!(stats.hits, (value == BONE) as u64, "{ip} {view}");
                if value == BONE {
                    assert_eq!(map.z[0], 0.0);
                    let p = map.world_hit(0, 0).unwrap();
                    assert!((p - DVec3::new(5.0, 6.0, 7.0)).length() < 1e-6);
                }
            }
        }
    }
    // A flat (1-voxel thick) slab seen edge-on and face-on.
    let vol = Volume::filled([5, 4, 1], [1.0; 3], [0.0; 3], BONE).unwrap();
    for view in [DVec3::NEG_Z, DVec3::X] {
        let (map, stats) = render(&vol, &settings(0.0, view), None).unwrap();
        assert_eq!(stats.hits, stats.rays);
        assert!(map.z.iter().all(|z| *z == 0.0));
    }
}

#[test]
fn nan_in_the_volume_is_refused() {
    let mut d = vec![0.0f32; 27];
    d[13] = f32::NAN;
    assert!(matches!(
        Volume::new([3, 3, 3], [1.0; 3], [0.0; 3], d),
        Err(VolumeError::NonFinite {
            voxel: [1, 1, 1],
            ..
        })
    ));
}

#[test]
fn bitwise_identical_for_any_thread_count() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let data: Vec<f32> = (0..30 * 26 * 22)
        .map(|_| rng.random_range(-1000.0..1000.0))
        .collect();
    let vol = Volume::new([30, 26, 22], [0.9, 1.0, 1.2], [0.0; 3], data).unwrap();
    for search in [Search::Exact, Search::Fixed { step_mm: 0.2 }] {
        let mut s = settings(200.0, DVec3::new(0.3, -0.5, -0.7));
        s.search = search;
        s.pixel_mm = Some(0.37);
        s.threads = Some(1);
        let (a, _) = render(&vol, &s, None).unwrap();
        s.threads = Some(2);
        let seen = std::sync::atomic::AtomicU64::new(0);
        let progress = |n: u64| {
            seen.fetch_max(n, std::sync::atomic::Ordering::Relaxed);
        };
        let (b, stats) = render(&vol, &s, Some(&progress)).unwrap();
        assert!(a == b, "{search}: 1 and 2 threads differ");
        assert!(stats.hits > 0);
        assert_eq!(
            seen.into_inner(),
            stats.rays,
            "progress reaches the ray count"
        );
    }
}

/// right × down = view, and a small sphere at a known, asymmetric position appears at the
/// pixel the frame predicts, nearest to the viewer at its centre minus r·view. The 0.2 mm
/// radius bound holds for the prefiltered B-spline; the paper's (the default) shrinks this
/// 2 mm sphere by [`bspline_shrink`] (1/6 mm at 1 mm voxels) and meets the same bound around
/// the shrunk radius.
#[test]
fn frame_contract_and_known_point() {
    let p = DVec3::new(6.0, 13.0, 9.0);
    let r = 2.0;
    let vol = sampled([24, 20, 16], [1.0; 3], [-2.0, 1.0, 0.5], 4, |q| {
        (q - p).length() <= r
    });
    for (ip, shrink) in [
        (Interpolant::BSplinePrefiltered, 0.0),
        (Interpolant::BSpline, bspline_shrink([1.0; 3], r, DVec3::X)),
    ] {
        for view in [
            DVec3::NEG_Z,
            DVec3::Z,
            DVec3::X,
            DVec3::NEG_Y,
            DVec3::new(0.5, -0.4, -0.7),
        ] {
            let mut s = settings(0.0, view);
            s.interpolant = ip;
            let (map, _) = render(&vol, &s, None).unwrap();
            assert!((map.right.cross(map.down) - map.view).length() < 1e-12);
            assert!((map.view - view.normalize()).length() < 1e-12);
            let (mut best, mut at) = (f32::INFINITY, (0, 0));
            for row in 0..map.height {
                for col in 0..map.width {
                    let z = map.z[map.index(col, row)];
                    assert!(z >= 0.0);
                    if z < best {
                        best = z;
                        at = (col, row);
                    }
                }
            }
            let rel = p - map.origin;
            let want = (
                rel.dot(map.right) / map.pixel_size,
                rel.dot(map.down) / map.pixel_size,
            );
            assert!(
                (at.0 as f64 - want.0).abs() <= 1.0 && (at.1 as f64 - want.1).abs() <= 1.0,
                "{ip} {view}: nearest pixel {at:?}, expected {want:?}"
            );
            // The nearest pixel may sit up to half a pixel off the centre line.
            let hit = map.world_hit(at.0, at.1).unwrap();
            let rs = r - shrink;
            assert!(((hit - p).length() - rs).abs() < 0.2, "{ip} {view}: {hit}");
            assert!(
                (hit - (p - map.view * rs)).length() < 0.9,
                "{ip} {view}: {hit}"
            );
        }
    }
    // For −z the image is not mirrored: +x goes right, +y goes up (row decreases).
    let (map, _) = render(&vol, &settings(0.0, DVec3::NEG_Z), None).unwrap();
    assert_eq!(map.right, DVec3::X);
    assert_eq!(map.down, DVec3::NEG_Y);
}

#[test]
fn bad_settings_name_the_field() {
    let vol = Volume::filled([4, 4, 4], [1.0; 3], [0.0; 3], AIR).unwrap();
    let field_of = |s: RenderSettings| match render(&vol, &s, None) {
        Err(RenderError::Setting { field, .. }) => field,
        Err(e @ RenderError::Memory(_)) => panic!("{e}"),
        Ok(_) => "accepted",
    };
    let base = settings(0.0, DVec3::NEG_Z);
    let cases: Vec<(RenderSettings, &str)> = vec![
        (
            RenderSettings {
                pixel_mm: Some(0.0),
                ..base.clone()
            },
            "pixel_mm",
        ),
        (
            RenderSettings {
                pixel_mm: Some(-1.0),
                ..base.clone()
            },
            "pixel_mm",
        ),
        (
            RenderSettings {
                pixel_mm: Some(1e-4),
                ..base.clone()
            },
            "pixel_mm",
        ),
        (
            RenderSettings {
                view: DVec3::ZERO,
                ..base.clone()
            },
            "view",
        ),
        (
            RenderSettings {
                view: DVec3::new(f64::NAN, 0.0, 1.0),
                ..base.clone()
            },
            "view",
        ),
        (
            RenderSettings {
                up: Some(DVec3::new(0.0, 0.0, 3.0)),
                ..base.clone()
            },
            "up",
        ),
        (
            RenderSettings {
                up: Some(DVec3::ZERO),
                ..base.clone()
            },
            "up",
        ),
        (
            RenderSettings {
                tolerance_mm: 0.0,
                ..base.clone()
            },
            "tolerance_mm",
        ),
        (
            RenderSettings {
                tolerance_mm: -1.0,
                ..base.clone()
            },
            "tolerance_mm",
        ),
        (
            RenderSettings {
                iso: f32::NAN,
                ..base.clone()
            },
            "iso",
        ),
        (
            RenderSettings {
                iso: f32::INFINITY,
                ..base.clone()
            },
            "iso",
        ),
        (
            RenderSettings {
                size: Some([16385, 10]),
                ..base.clone()
            },
            "size",
        ),
        (
            RenderSettings {
                size: Some([0, 10]),
                ..base.clone()
            },
            "size",
        ),
        (
            RenderSettings {
                threads: Some(0),
                ..base.clone()
            },
            "threads",
        ),
        (
            RenderSettings {
                threads: Some(100_000),
                ..base.clone()
            },
            "threads",
        ),
        (
            RenderSettings {
                search: Search::Fixed { step_mm: 0.0 },
                ..base.clone()
            },
            "search",
        ),
    ];
    for (s, want) in cases {
        assert_eq!(field_of(s.clone()), want, "{s:?}");
    }
    assert_eq!(field_of(base), "accepted");
}

/// A longer randomised comparison with the dense reference (run with `--ignored`): random
/// smooth-plus-noise volumes, spacings, directions, interpolants and tolerances.
#[test]
#[ignore]
fn stress_against_dense_reference() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(424242);
    for case in 0..36 {
        let dims = [
            rng.random_range(2..14),
            rng.random_range(1..13),
            rng.random_range(2..12),
        ];
        let spacing = [
            rng.random_range(0.5..1.5),
            rng.random_range(0.5..1.5),
            rng.random_range(0.5..1.5),
        ];
        let noise = rng.random_range(0.0..600.0);
        let data: Vec<f32> = (0..dims.iter().product::<usize>())
            .map(|i| {
                let x = (i % dims[0]) as f64;
                (300.0 * (0.9 * x).sin() + rng.random_range(-1.0..1.0) * noise) as f32
            })
            .collect();
        let vol = Volume::new(dims, spacing, [0.0; 3], data).unwrap();
        let ip = [
            Interpolant::BSpline,
            Interpolant::CatmullRom,
            Interpolant::Mitchell,
            Interpolant::Trilinear,
            Interpolant::BSplinePrefiltered,
            Interpolant::Bc { b: 0.1, c: 0.9 },
        ][case % 6];
        let tol = [0.001, 0.01, 0.0001][case % 3];
        let scene = Scene::new(
            &vol,
            ip,
            rng.random_range(-100.0..250.0),
            Search::Exact,
            tol,
        );
        let centre = DVec3::new(
            (dims[0] - 1) as f64 * spacing[0] / 2.0,
            (dims[1] - 1) as f64 * spacing[1] / 2.0,
            (dims[2] - 1) as f64 * spacing[2] / 2.0,
        );
        let mut rays = Vec::new();
        for _ in 0..400 {
            let mut dir = DVec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            // Some rays along axes, as in axis views.
            if rng.random::<f64>() < 0.3 {
                let a = rng.random_range(0..3);
                dir = DVec3::ZERO;
                dir[a] = if rng.random::<bool>() { 1.0 } else { -1.0 };
            }
            if dir.length() < 0.1 {
                continue;
            }
            let dir = dir.normalize();
            let jitter = DVec3::new(
                rng.random_range(-1.2..1.2),
                rng.random_range(-1.2..1.2),
                rng.random_range(-1.2..1.2),
            ) * centre;
            rays.push(Ray {
                origin: centre + jitter - dir * 30.0,
                dir,
            });
        }
        let (dense, hits) =
            check_against_dense(&scene, &rays, 0.002, &format!("stress case {case} {ip}"));
        println!("case {case} {ip} tol {tol}: dense {dense} hits {hits}");
    }
}

// ---------------------------------------------------------------------------------------
// Oblique views: the 3-D walk and the degree-9 polynomial, held to the axis views' bounds.
// ---------------------------------------------------------------------------------------

/// Views a few degrees off an axis, and far from every axis, meet the axis views' bounds of
/// [`sphere_matches_analytic_truth`] on the smooth sphere. On the partial-volume sphere the
/// error against the truth is the aliasing of the one-voxel ramp, which depends on how the
/// normal lies to the grid rather than on the search (measured 0.116 mm looking along
/// (1, 1, 1) on the sphere of [`sphere_matches_analytic_truth`], where the visible cap's
/// normals run along the voxel diagonal): there every
/// first hit must be the one a dense reference of the same interpolant finds.
#[test]
fn oblique_sphere_views_match_the_axis_bounds() {
    use isomill::render::camera::Camera;
    // The axis test's grid, the sphere moved by fractions of a voxel.
    let (c, r) = (DVec3::new(15.9, 16.65, 15.95), 10.8);
    let (dims, spacing) = ([41, 35, 36], [0.8, 1.0, 0.9]);
    let soft = smooth(dims, spacing, |p| (p - c).length() - r);
    let hard = sampled(dims, spacing, [0.0; 3], 4, |p| (p - c).length() <= r);
    let scene = Scene::new(
        &hard,
        Interpolant::BSplinePrefiltered,
        0.0,
        Search::Exact,
        0.001,
    );
    for view in [
        DVec3::new(0.035, -1.0, 0.0),
        DVec3::new(1.0, 1.0, 1.0),
        DVec3::new(-0.7, 0.2, 0.5),
        DVec3::new(0.1, 0.6, -1.0),
    ] {
        let (depth, normal, n) =
            sphere_errors(&soft, c, r, view, Interpolant::BSplinePrefiltered, |_| 0.0);
        assert!(n > 150, "{view}: only {n} pixels checked");
        assert!(depth < 0.03, "{view}: smooth depth error {depth} mm");
        assert!(normal < 3.0, "{view}: smooth normal error {normal} deg");
        let cam = Camera::new(&hard, &settings(0.0, view)).unwrap();
        let rays: Vec<Ray> = (0..cam.height)
            .step_by(3)
            .flat_map(|row| (0..cam.width).step_by(3).map(move |col| (col, row)))
            .map(|(col, row)| Ray {
                origin: cam.pixel_centre(col, row),
                dir: cam.view,
            })
            .collect();
        let what = format!("partial-volume sphere from {view}");
        let (dense, hits) = check_against_dense(&scene, &rays, 0.004, &what);
        assert!(dense > 50 && hits >= dense, "{what}: {dense} {hits}");
    }
}

/// An explicit up vector turns the image but not the surface: every hit of an oblique plane,
/// whatever the up, lies on the plane within the axis views' smooth-edge bound.
#[test]
fn oblique_plane_with_explicit_up() {
    let n = DVec3::new(-0.5, 0.2, 0.84).normalize();
    let d0 = n.dot(DVec3::new(12.0, 12.0, 10.0));
    let vol = smooth([25, 25, 21], [1.0; 3], |p| n.dot(p) - d0);
    let view = DVec3::new(0.4, -0.25, -1.0);
    for up in [
        DVec3::X,
        DVec3::new(0.3, 1.0, 0.0),
        DVec3::new(-1.0, -1.0, 0.2),
    ] {
        let mut s = settings(0.0, view);
        s.up = Some(up);
        let (map, _) = render(&vol, &s, None).unwrap();
        assert!(map.right.cross(map.down).dot(view.normalize()) > 1.0 - 1e-12);
        let mut checked = 0;
        for row in 0..map.height {
            for col in 0..map.width {
                let Some(hit) = map.world_hit(col, row) else {
                    continue;
                };
                if (0..3).all(|a| hit[a] > 3.0 && hit[a] < [24.0, 24.0, 20.0][a] - 3.0) {
                    let err = (n.dot(hit) - d0).abs();
                    assert!(err < 0.03, "up {up}: plane error {err} mm");
                    checked += 1;
                }
            }
        }
        assert!(checked > 100, "up {up}: {checked}");
    }
}

/// Oblique views with an explicit up are bit-identical on 1, 2 and 3 threads, for both
/// searches, on noisy data.
#[test]
fn oblique_views_identical_for_any_thread_count() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(606);
    let data: Vec<f32> = (0..28 * 24 * 20)
        .map(|_| rng.random_range(-1000.0..1000.0))
        .collect();
    let vol = Volume::new([28, 24, 20], [1.1, 0.9, 1.4], [0.0; 3], data).unwrap();
    for (view, up) in [
        (DVec3::new(1.0, 1.0, -1.0), DVec3::Z),
        (DVec3::new(0.02, -1.0, 0.01), DVec3::new(0.0, 0.3, 1.0)),
    ] {
        for search in [Search::Exact, Search::Fixed { step_mm: 0.2 }] {
            let mut s = settings(150.0, view);
            s.up = Some(up);
            s.search = search;
            s.pixel_mm = Some(0.41);
            let maps: Vec<_> = [1, 2, 3]
                .into_iter()
                .map(|t| {
                    s.threads = Some(t);
                    render(&vol, &s, None).unwrap()
                })
                .collect();
            assert!(maps[0].1.hits > 0, "{view} {search}");
            for (t, m) in maps.iter().enumerate().skip(1) {
                assert!(
                    m.0 == maps[0].0,
                    "{view} {search}: {} threads differ",
                    t + 1
                );
            }
        }
    }
}
