//! Shading on hand-made depth-maps with known surfaces.

use glam::DVec3;
use isomill::depthmap::DepthMap;
use isomill::render::shade::{self, ShadeOptions, Shading};

const AMBIENT: f64 = 0.1;

/// A map in the frame right = +x, down = −y, view = −z, origin 0, filled by `surface(u, v)`
/// (in-plane mm) returning the depth and the analytic unit normal, or `None` for a miss.
fn map_of(
    width: usize,
    height: usize,
    ps: f64,
    surface: impl Fn(f64, f64) -> Option<(f64, DVec3)>,
) -> DepthMap {
    let mut z = Vec::new();
    let mut normal = Vec::new();
    for r in 0..height {
        for c in 0..width {
            match surface(c as f64 * ps, r as f64 * ps) {
                Some((d, n)) => {
                    z.push(d as f32);
                    normal.push([n.x as f32, n.y as f32, n.z as f32]);
                }
                None => {
                    z.push(f32::INFINITY);
                    normal.push([0.0; 3]);
                }
            }
        }
    }
    DepthMap {
        width,
        height,
        z,
        normal,
        cap: Vec::new(),
        pixel_size: ps,
        origin: DVec3::ZERO,
        right: DVec3::X,
        down: DVec3::NEG_Y,
        view: DVec3::NEG_Z,
        iso: 0.0,
        interpolant: "test".into(),
        tolerance: 0.0,
    }
}

const R: f64 = 10.0;
const PS: f64 = 0.25;
const N: usize = 101;

/// A sphere of radius R centred under pixel (50, 50) at depth 50: its front cap.
fn sphere() -> DepthMap {
    let (u0, v0, z0) = (50.0 * PS, 50.0 * PS, 50.0);
    map_of(N, N, PS, |u, v| {
        let d2 = (u - u0).powi(2) + (v - v0).powi(2);
        (d2 < R * R).then(|| {
            let z = z0 - (R * R - d2).sqrt();
            let hit = DVec3::new(u, -v, -z);
            let centre = DVec3::new(u0, -v0, -z0);
            (z, (hit - centre) / R)
        })
    })
}

/// Exact Lambert intensity on the sphere at in-plane distance `d` from the apex, light from
/// the viewer: n·l = cos of the angle from the apex = sqrt(R² − d²)/R.
fn sphere_exact(c: usize, r: usize) -> Option<f64> {
    let d2 = ((c as f64 - 50.0) * PS).powi(2) + ((r as f64 - 50.0) * PS).powi(2);
    (d2 < R * R).then(|| AMBIENT + (1.0 - AMBIENT) * (R * R - d2).sqrt() / R)
}

fn opts(shading: Shading) -> ShadeOptions {
    ShadeOptions {
        shading,
        ambient: AMBIENT,
        ..Default::default()
    }
}

#[test]
fn gradient_shading_is_lambert_from_the_viewer() {
    let map = sphere();
    let img = shade::shade(&map, &opts(Shading::Gradient)).unwrap();
    for r in 0..N {
        for c in 0..N {
            let got = img[map.index(c, r)] as f64;
            match sphere_exact(c, r) {
                Some(want) => assert!((got - want).abs() < 1e-5, "({c},{r}): {got} vs {want}"),
                None => assert_eq!(got, 0.0, "miss at ({c},{r})"),
            }
        }
    }
    assert_eq!(img[map.index(50, 50)], 1.0);
}

#[test]
fn zbuffer_matches_the_analytic_normals_on_a_smooth_sphere() {
    let map = sphere();
    let img = shade::shade(&map, &opts(Shading::ZBuffer)).unwrap();
    let mut worst: f64 = 0.0;
    for r in 0..N {
        for c in 0..N {
            let d = ((c as f64 - 50.0).powi(2) + (r as f64 - 50.0).powi(2)).sqrt() * PS;
            let got = img[map.index(c, r)] as f64;
            assert!((0.0..=1.0).contains(&got));
            // Inside 80 % of the radius the surface is under 53° and smooth at this pixel size:
            // central differences, second-order accurate (error ~ h²·z''' ≈ 1e-3 here).
            if d < 0.8 * R {
                worst = worst.max((got - sphere_exact(c, r).unwrap()).abs());
            }
        }
    }
    assert!(worst < 2e-3, "worst intensity error {worst}");
}

#[test]
fn zbuffer_ignores_a_depth_step_that_central_differences_smear() {
    // Two flat planes facing the viewer, the right half 20 mm deeper.
    let map = map_of(40, 10, 0.5, |u, _| {
        Some((if u < 10.0 { 10.0 } else { 30.0 }, DVec3::Z))
    });
    for s in [Shading::ZBuffer, Shading::ZBufferIsomill] {
        let zb = shade::shade(&map, &opts(s)).unwrap();
        assert!(zb.iter().all(|&i| i == 1.0), "{s}: {zb:?}");
    }
    let central = shade::shade(&map, &opts(Shading::ZBufferCentral)).unwrap();
    for r in 0..10 {
        // Columns 19 and 20 straddle the step (u = 9.5 and 10.0).
        for c in [19, 20] {
            assert!(
                central[map.index(c, r)] < 0.2,
                "{}",
                central[map.index(c, r)]
            );
        }
        assert_eq!(central[map.index(5, r)], 1.0);
    }
}

#[test]
fn all_shadings_agree_on_a_tilted_plane() {
    let t = 30f64.to_radians();
    // Depth grows along +u: the outward normal tilts towards +right (see the shade module).
    let normal = DVec3::new(t.sin(), 0.0, t.cos());
    let map = map_of(12, 8, 0.5, |u, _| Some((10.0 + t.tan() * u, normal)));
    let want = AMBIENT + (1.0 - AMBIENT) * t.cos();
    for s in [
        Shading::Gradient,
        Shading::ZBuffer,
        Shading::ZBufferIsomill,
        Shading::ZBufferCentral,
    ] {
        let img = shade::shade(&map, &opts(s)).unwrap();
        for (i, &v) in img.iter().enumerate() {
            assert!(
                (v as f64 - want).abs() < 1e-5,
                "{s} pixel {i}: {v} vs {want}"
            );
        }
    }
}

#[test]
fn normal_signs_follow_the_frame() {
    // Light exactly along the analytic normal gives 1 only if the depth-derived normal tilts
    // the same way; a flipped sign would give cos 60° instead. Checked along both image axes.
    let t = 30f64.to_radians();
    let along_u = DVec3::new(t.sin(), 0.0, t.cos());
    let along_v = DVec3::new(0.0, -t.sin(), t.cos());
    let cases = [
        (
            map_of(9, 7, 0.5, |u, _| Some((10.0 + t.tan() * u, along_u))),
            along_u,
        ),
        (
            map_of(9, 7, 0.5, |_, v| Some((10.0 + t.tan() * v, along_v))),
            along_v,
        ),
    ];
    for (map, n) in cases {
        for s in [
            Shading::Gradient,
            Shading::ZBuffer,
            Shading::ZBufferIsomill,
            Shading::ZBufferCentral,
        ] {
            let o = ShadeOptions {
                light: Some(n),
                ..opts(s)
            };
            let img = shade::shade(&map, &o).unwrap();
            assert!(
                img.iter().all(|&v| (v - 1.0).abs() < 1e-5),
                "{s} {n}: {img:?}"
            );
        }
    }
}

#[test]
fn light_direction_is_settable() {
    let map = map_of(6, 6, 1.0, |_, _| Some((5.0, DVec3::Z)));
    let tilted = DVec3::new(60f64.to_radians().sin(), 0.0, 60f64.to_radians().cos());
    for s in [Shading::Gradient, Shading::ZBuffer] {
        let o = ShadeOptions {
            light: Some(tilted * 3.0), // not unit: normalised by the shader
            ..opts(s)
        };
        let img = shade::shade(&map, &o).unwrap();
        let want = AMBIENT + (1.0 - AMBIENT) * 0.5;
        assert!(
            img.iter().all(|&v| (v as f64 - want).abs() < 1e-6),
            "{s}: {img:?}"
        );
        // Light from behind the surface: ambient only.
        let o = ShadeOptions {
            light: Some(DVec3::NEG_Z),
            ..opts(s)
        };
        let img = shade::shade(&map, &o).unwrap();
        assert!(img.iter().all(|&v| (v as f64 - AMBIENT).abs() < 1e-6));
    }
}

#[test]
fn bad_options_are_named() {
    let map = sphere();
    let o = ShadeOptions {
        ambient: 1.5,
        ..Default::default()
    };
    assert!(shade::shade(&map, &o)
        .unwrap_err()
        .to_string()
        .contains("ambient"));
    let o = ShadeOptions {
        light: Some(DVec3::ZERO),
        ..Default::default()
    };
    assert!(shade::shade(&map, &o)
        .unwrap_err()
        .to_string()
        .contains("light"));
    let mut broken = sphere();
    broken.z.pop();
    assert!(shade::shade(&broken, &ShadeOptions::default()).is_err());
}

#[test]
fn result_does_not_depend_on_thread_count() {
    let map = sphere();
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| shade::shade(&map, &opts(Shading::ZBuffer)).unwrap())
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn png_has_black_misses_and_white_apex() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.png");
    let map = sphere();
    shade::write_shaded_png(&map, &opts(Shading::ZBuffer), &path).unwrap();
    let file = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (N as u32, N as u32));
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    assert_eq!(buf[map.index(0, 0)], 0);
    assert_eq!(buf[map.index(50, 50)], 255);
    let hits_dark = (0..N * N)
        .filter(|&i| map.z[i].is_finite() && buf[i] == 0)
        .count();
    assert_eq!(hits_dark, 0, "ambient keeps every hit above black");
}
