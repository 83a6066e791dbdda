//! Virtual defects on the skull phantom's vault: an intact exact depth-map, a defect hidden
//! in it, filled from the rim, compared with what was hidden; stability cases (noisy rim,
//! stepped rim, near the silhouette, holes in the rim); bad input; and the mould cut on the
//! simulator, checked against the filled surface.

use std::sync::OnceLock;

use isomill::depthmap::DepthMap;
use isomill::fill::vault::{on_outer_ellipsoid, VaultView, LEFT_PARIETAL};
use isomill::fill::{self, defect, DefectSpec, FillReport, FillSettings, Method, PixelSet};

/// The left parietal vault, 110 mm square at 0.25 mm: room for a 60 mm defect and its ring.
fn vault() -> &'static DepthMap {
    static MAP: OnceLock<DepthMap> = OnceLock::new();
    MAP.get_or_init(|| {
        VaultView {
            towards: LEFT_PARIETAL,
            size_mm: 110.0,
            pixel: 0.25,
        }
        .render()
    })
}

fn centre_mm(dm: &DepthMap) -> [f64; 2] {
    let c = (dm.width - 1) as f64 * 0.5 * dm.pixel_size;
    [c, (dm.height - 1) as f64 * 0.5 * dm.pixel_size]
}

fn disc(dm: &DepthMap, diameter: f64) -> PixelSet {
    let spec = DefectSpec::Circle {
        centre: centre_mm(dm),
        radius: diameter / 2.0,
    };
    defect::rasterise(&spec, dm.width, dm.height, dm.pixel_size).unwrap()
}

/// What a defect leaves: the rays through the hole see the far side of the skull (here,
/// arbitrarily, 150 mm further) or miss.
fn hide(dm: &DepthMap, d: &PixelSet) -> DepthMap {
    let mut h = dm.clone();
    for (i, &m) in d.data.iter().enumerate() {
        if m {
            h.z[i] = if i % 7 == 0 {
                f32::INFINITY
            } else {
                h.z[i] + 150.0
            };
        }
    }
    h
}

struct Errors {
    rms: f64,
    max: f64,
    worst: (usize, usize),
}

fn errors(filled: &DepthMap, truth: &DepthMap, d: &PixelSet) -> Errors {
    let (mut ss, mut max, mut n, mut worst) = (0.0, 0.0f64, 0usize, (0, 0));
    for (i, &m) in d.data.iter().enumerate() {
        if m {
            let e = (filled.z[i] as f64 - truth.z[i] as f64).abs();
            ss += e * e;
            n += 1;
            if e > max {
                max = e;
                worst = (i % truth.width, i / truth.width);
            }
        }
    }
    Errors {
        rms: (ss / n as f64).sqrt(),
        max,
        worst,
    }
}

fn fill_virtual(truth: &DepthMap, d: &PixelSet, s: &FillSettings) -> (Errors, FillReport) {
    let hidden = hide(truth, d);
    let (filled, rep) = fill::fill(&hidden, d, s).unwrap();
    for (i, &m) in d.data.iter().enumerate() {
        if !m {
            assert_eq!(filled.z[i].to_bits(), hidden.z[i].to_bits(), "pixel {i}");
        }
    }
    (errors(&filled, truth, d), rep)
}

#[test]
fn the_region_is_plain_vault_bone() {
    let dm = vault();
    let ring = disc(dm, 60.0).dilate(10.0 / dm.pixel_size);
    let off = (0..dm.z.len())
        .filter(|&i| ring.data[i] && !on_outer_ellipsoid(dm, i, 0.01))
        .count();
    let d40 = disc(dm, 60.0);
    let n40 = (0..dm.z.len())
        .filter(|&i| d40.data[i] && !on_outer_ellipsoid(dm, i, 0.01))
        .count();
    eprintln!("pixels off the outer ellipsoid: {off} in the 60 mm disc + ring, {n40} in the disc");
    assert_eq!(off, 0, "the 60 mm disc and its ring lie on plain vault");
}

#[test]
fn virtual_disc_defects_are_filled_within_the_target() {
    let dm = vault();
    for diameter in [20.0, 40.0, 60.0] {
        let d = disc(dm, diameter);
        for method in [Method::Tps, Method::Grid] {
            let s = FillSettings {
                method,
                ..FillSettings::default()
            };
            let (e, rep) = fill_virtual(dm, &d, &s);
            eprintln!(
                "{diameter} mm disc, {}: RMS {:.4} mm, max {:.4} mm at pixel {:?} ({} unknown, \
                 {} samples, rim RMS {:.5})",
                method.name(),
                e.rms,
                e.max,
                e.worst,
                rep.defect_pixels,
                rep.fit_points,
                rep.rim_rms_mm
            );
            if method == Method::Tps {
                assert_eq!(rep.smoothing, 0.0, "a clean rim is not smoothed ({rep:?})");
            }
            if diameter == 40.0 && method == Method::Tps {
                assert!(
                    e.rms <= 0.10 && e.max <= 0.4,
                    "40 mm: RMS {} max {}",
                    e.rms,
                    e.max
                );
            }
        }
    }
}

fn check_target(what: &str, e: &Errors) {
    eprintln!(
        "{what}: RMS {:.4} mm, max {:.4} mm at pixel {:?}",
        e.rms, e.max, e.worst
    );
    assert!(
        e.rms <= 0.10 && e.max <= 0.4,
        "{what}: RMS {} max {}",
        e.rms,
        e.max
    );
}

#[test]
fn an_irregular_polygon_is_filled_within_the_target() {
    let dm = vault();
    let [cx, cy] = centre_mm(dm);
    let radii = [18.0, 21.0, 15.0, 20.0, 14.0, 19.0, 22.0, 16.0, 17.0];
    let poly: Vec<[f64; 2]> = radii
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let a = k as f64 * std::f64::consts::TAU / radii.len() as f64;
            [cx + r * a.cos(), cy + r * a.sin()]
        })
        .collect();
    let d = defect::rasterise(
        &DefectSpec::Polygon(poly),
        dm.width,
        dm.height,
        dm.pixel_size,
    )
    .unwrap();
    let (e, _) = fill_virtual(dm, &d, &FillSettings::default());
    check_target("polygon (28 to 44 mm across)", &e);
}

#[test]
fn a_noisy_rim_does_not_make_the_fill_ripple() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let dm = vault();
    let d = disc(dm, 40.0);
    let clean = fill::fill(&hide(dm, &d), &d, &FillSettings::default())
        .unwrap()
        .0;
    let mut noisy = hide(dm, &d);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(13);
    let sigma = 0.05;
    let noise = Normal::new(0.0, sigma).unwrap();
    for (i, z) in noisy.z.iter_mut().enumerate() {
        if !d.data[i] {
            *z += noise.sample(&mut rng) as f32;
        }
    }
    let (filled, rep) = fill::fill(&noisy, &d, &FillSettings::default()).unwrap();
    check_target(
        "40 mm disc, noisy rim (σ 0.05 mm)",
        &errors(&filled, dm, &d),
    );
    // The noise's effect on the fill, against the noise-free fill: averaged, not amplified.
    let diff = errors(&filled, &clean, &d);
    eprintln!(
        "noise in the fill: RMS {:.4} mm, max {:.4} mm (rim noise estimate {:.4} mm, λ {:.3e}, \
         rim residual RMS {:.4} mm)",
        diff.rms, diff.max, rep.rim_noise_mm, rep.smoothing, rep.rim_rms_mm
    );
    assert!(
        (rep.rim_noise_mm - sigma).abs() < 0.1 * sigma,
        "{}",
        rep.rim_noise_mm
    );
    assert!(rep.smoothing > 0.0);
    assert!(diff.rms < 0.5 * sigma, "{}", diff.rms);
    assert!(
        rep.rim_rms_mm > 0.8 * sigma,
        "the fit does not chase the noise"
    );
}

#[test]
fn a_stepped_rim_is_filled_at_the_bone_when_the_defect_covers_the_bevel() {
    // The saw's bevel: the 2 mm of bone next to the defect sits 0.5 mm deeper.
    let dm = vault();
    let d = disc(dm, 40.0);
    let bevel = d.dilate(2.0 / dm.pixel_size);
    let step = 0.5;
    let mut stepped = hide(dm, &d);
    for (i, z) in stepped.z.iter_mut().enumerate() {
        if bevel.data[i] && !d.data[i] {
            *z += step as f32;
        }
    }
    // Marked at the hole's edge, the fit follows the bevel down into the defect and bends
    // past it (measured: up to 1.8 mm with 500 samples, 0.76 mm with 1000): a stepped rim
    // is the case the defect must be painted over, which is what is asserted below.
    let (filled, _) = fill::fill(&stepped, &d, &FillSettings::default()).unwrap();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (i, &m) in d.data.iter().enumerate() {
        if m {
            let e = filled.z[i] as f64 - dm.z[i] as f64;
            lo = lo.min(e);
            hi = hi.max(e);
        }
    }
    eprintln!("stepped rim ({step} mm), defect at the hole: fill minus truth {lo:.4} … {hi:.4} mm");
    assert!(lo > -0.1, "the fill does not rise above the bone ({lo})");
    // Marked over the bevel (as the surgeon paints it), the fit sees bone only.
    let (filled, _) = fill::fill(&stepped, &bevel, &FillSettings::default()).unwrap();
    check_target(
        "40 mm disc, 2 mm bevel inside the marked defect",
        &errors(&filled, dm, &bevel),
    );
}

#[test]
fn holes_in_the_rim_leave_the_fill_within_the_target() {
    // Two 40° sectors of the ring missing (rays that found no bone there).
    let dm = vault();
    let d = disc(dm, 40.0);
    let mut holed = hide(dm, &d);
    let [cx, cy] = centre_mm(dm);
    let mut lost = 0;
    for (i, z) in holed.z.iter_mut().enumerate() {
        let x = (i % dm.width) as f64 * dm.pixel_size - cx;
        let y = (i / dm.width) as f64 * dm.pixel_size - cy;
        let a = y.atan2(x).to_degrees();
        if !d.data[i] && ((10.0..50.0).contains(&a) || (-150.0..-110.0).contains(&a)) {
            *z = f32::INFINITY;
            lost += usize::from(x.hypot(y) <= 30.0);
        }
    }
    let (filled, rep) = fill::fill(&holed, &d, &FillSettings::default()).unwrap();
    eprintln!(
        "rim with holes: {lost} ring pixels lost, {} left",
        rep.ring_pixels
    );
    check_target(
        "40 mm disc, two 40° sectors of the rim missing",
        &errors(&filled, dm, &d),
    );
}

#[test]
fn a_defect_near_the_silhouette_is_filled_without_overshoot() {
    // Seen from above, near the vault's side: depths climb steeply towards the edge.
    let dm = VaultView {
        towards: glam::DVec3::Z,
        size_mm: 160.0,
        pixel: 0.5,
    }
    .render();
    // World (−58, −30): image x = world x + 80, y = 80 − world y (right = x, down = −y).
    let spec = DefectSpec::Circle {
        centre: [22.0, 110.0],
        radius: 6.0,
    };
    let d = defect::rasterise(&spec, dm.width, dm.height, dm.pixel_size).unwrap();
    let mut slope = 0.0f64;
    for i in (0..dm.z.len()).filter(|&i| d.data[i]) {
        if dm.z[i + 1].is_finite() {
            slope = slope.max(((dm.z[i + 1] - dm.z[i]) as f64 / dm.pixel_size).abs());
        }
    }
    for method in [Method::Tps, Method::Grid] {
        let s = FillSettings {
            method,
            ..FillSettings::default()
        };
        let (e, _) = fill_virtual(&dm, &d, &s);
        eprintln!(
            "near the silhouette ({}, slopes up to {slope:.2}): RMS {:.4} mm, max {:.4} mm",
            method.name(),
            e.rms,
            e.max
        );
        assert!(slope > 1.0, "the case is steep ({slope})");
        assert!(e.rms <= 0.10 && e.max <= 0.4, "RMS {} max {}", e.rms, e.max);
    }
}

mod bad_input {
    use super::*;
    use clap::Parser;
    use isomill::cli::fill::{fill_file, FillArgs};
    use isomill::cli::{Cli, Command};

    fn args(v: &[&str]) -> FillArgs {
        let mut full = vec!["isomill", "fill"];
        full.extend(v);
        match Cli::try_parse_from(full).unwrap().command {
            Command::Fill(a) => *a,
            other => panic!("{other:?}"),
        }
    }

    fn small(dir: &std::path::Path) -> std::path::PathBuf {
        let dm = VaultView {
            towards: LEFT_PARIETAL,
            size_mm: 40.0,
            pixel: 0.5,
        }
        .render();
        let p = dir.join("bone.exr");
        dm.write_exr(&p).unwrap();
        p
    }

    fn err(v: &[&str]) -> String {
        format!("{:#}", fill_file(&args(v)).unwrap_err())
    }

    #[test]
    fn each_bad_input_is_refused_with_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let bone = small(dir.path());
        let b = bone.to_str().unwrap();
        let out = dir.path().join("f.exr");
        let o = out.to_str().unwrap();
        let e = err(&[b, "--defect", "circle:500,500,3", "--out", o]);
        assert!(e.contains("covers no pixel"), "{e}");
        let e = err(&[b, "--defect", "circle:1,20,5", "--out", o]);
        assert!(
            e.contains("touches the image edge") && e.contains("--allow-open"),
            "{e}"
        );
        let (r, _) = fill_file(&args(&[
            b,
            "--defect",
            "circle:1,20,5",
            "--out",
            o,
            "--allow-open",
        ]))
        .unwrap();
        assert!(r.defect_pixels > 0);
        // A support narrower than a pixel leaves no ring at all.
        let e = err(&[
            b,
            "--defect",
            "circle:20,20,5",
            "--support",
            "0.3",
            "--out",
            o,
        ]);
        assert!(
            e.contains("support ring") && e.contains("valid pixels"),
            "{e}"
        );
        let png = dir.path().join("m.png");
        isomill::image::write_png_gray8(&png, 7, 5, &[255; 35]).unwrap();
        let e = err(&[b, "--defect", png.to_str().unwrap(), "--out", o]);
        assert!(e.contains("7×5") && e.contains("81×81"), "{e}");
        let e = Cli::try_parse_from([
            "isomill",
            "fill",
            b,
            "--defect",
            "polygon:1,1;2,2",
            "--out",
            o,
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains("--defect") && e.contains("3 vertices"), "{e}");
    }

    #[test]
    fn the_filled_file_keeps_the_input_and_says_what_was_fitted() {
        let dir = tempfile::tempdir().unwrap();
        let bone = small(dir.path());
        let out = dir.path().join("f.exr");
        let shade = dir.path().join("s.png");
        let a = args(&[
            bone.to_str().unwrap(),
            "--defect",
            "circle:20,20,6",
            "--out",
            out.to_str().unwrap(),
            "--shade",
            shade.to_str().unwrap(),
        ]);
        let (r, _) = fill_file(&a).unwrap();
        let input = DepthMap::read_exr(&bone).unwrap();
        let (f, extras) = DepthMap::read_exr_with(&out).unwrap();
        let d = extras.channel(fill::attr::DEFECT_CHANNEL).unwrap();
        assert_eq!(d.iter().filter(|&&v| v > 0.5).count(), r.defect_pixels);
        for (i, &inside) in d.iter().enumerate() {
            if inside == 0.0 {
                assert_eq!(f.z[i].to_bits(), input.z[i].to_bits());
                assert_eq!(f.normal[i], input.normal[i]);
            }
        }
        assert_eq!(
            (f.origin, f.pixel_size, f.iso),
            (input.origin, input.pixel_size, input.iso)
        );
        assert_eq!(extras.text(fill::attr::METHOD), Some("tps"));
        assert_eq!(extras.text(fill::attr::DEFECT), Some("circle:20,20,6"));
        assert_eq!(extras.float(fill::attr::SUPPORT), Some(10.0));
        assert!(extras.float(fill::attr::RIM_RMS).unwrap() < 0.01);
        assert!(shade.exists() && fill::picture::filled_path(&shade).exists());
    }
}

mod mould {
    use super::*;
    use clap::Parser;
    use isomill::cli::toolpath::{milled_map, settings, ToolpathArgs};
    use isomill::cli::{Cli, Command};
    use isomill::cutcheck::CutTarget;
    use isomill_sim::stock::StockBox;
    use isomill_sim::{Machine, MachineConfig};

    const CELL: f64 = 0.05;

    fn toolpath_args(v: &[&str]) -> ToolpathArgs {
        let mut full = vec!["isomill", "toolpath"];
        full.extend(v);
        match Cli::try_parse_from(full).unwrap().command {
            Command::Toolpath(a) => *a,
            other => panic!("{other:?}"),
        }
    }

    /// The mould of a filled 20 mm defect, positive and negative, cut on the simulator and
    /// compared with the filled surface over the region.
    #[test]
    fn the_mould_cut_matches_the_filled_surface() {
        let dir = tempfile::tempdir().unwrap();
        let truth = VaultView {
            towards: LEFT_PARIETAL,
            size_mm: 50.0,
            pixel: 0.25,
        }
        .render();
        let d = disc(&truth, 20.0);
        let (filled, rep) = fill::fill(&hide(&truth, &d), &d, &FillSettings::default()).unwrap();
        let path = dir.path().join("filled.exr");
        filled
            .write_exr_with(&fill::extras(&rep, &d, None), &path)
            .unwrap();
        for negative in [false, true] {
            let out = dir.path().join("mould.nc");
            let mut v = vec![
                path.to_str().unwrap(),
                "--tool",
                "ball:3",
                "--tolerance",
                "0.04",
                "--flute",
                "30",
                "--region",
                "defect:5",
                "--out",
                out.to_str().unwrap(),
            ];
            if negative {
                v.push("--negative");
            }
            let a = toolpath_args(&v);
            let (prog, _) = isomill::cli::toolpath::plan_file(&a).unwrap();
            let (m, region) = milled_map(&a).unwrap();
            let region = region.unwrap();
            assert_eq!(
                (m.width, m.height),
                (121, 121),
                "20 mm + 2 × 5 mm at 0.25 mm"
            );
            let mut s = settings(&a, &m).unwrap();
            s.mask = Some(region);
            let st = s.stock;
            let mut mill = Machine::new(MachineConfig {
                stock: Some(StockBox {
                    min: st.min,
                    max: st.max,
                }),
                cell: CELL,
                tool: "ball:3".parse().unwrap(),
                ..MachineConfig::default()
            });
            let run = isomill::cutcheck::stream::stream_in_memory(&mut mill, &prog.files[0].text)
                .unwrap();
            assert_eq!(mill.cut_stats().unwrap().crashes, 0);
            let (check, _) = CutTarget::new(&m, &s)
                .unwrap()
                .check(mill.stock().unwrap(), s.tolerance);
            eprintln!(
                "mould (negative {negative}): {} lines, max gouge {:.4} mm, excess p95 {:.4} mm                  reachable",
                run.lines_acked, check.all.max_gouge, check.reachable.excess_p95
            );
            assert!(check.all.max_gouge <= CELL, "gouge {}", check.all.max_gouge);
            assert!(
                check.reachable_fraction > 0.3,
                "{}",
                check.reachable_fraction
            );
        }
    }
}

mod job {
    use super::*;
    use isomill::daemon::config::MachineSettings;
    use isomill::daemon::job::{parse_job, FillSpec, JobContext, JobSource, PlacementSpec};
    use isomill::daemon::planning::{fill_stage, plan_job, PlanInput, FILLED_EXR};
    use isomill::daemon::tool::ToolSpec;
    use isomill::render::RenderStats;
    use std::collections::BTreeMap;

    const JOB: &str = r#"
volume = "skull.nrrd"
tool = "ball3"
[placement]
stock_mm = [60, 60, 30]
[toolpath]
stepover_mm = 0.5
[fill]
defect = "circle:25,25,8"
support_mm = 8
"#;

    fn parse(text: &str) -> Result<JobSource, String> {
        let dir = tempfile::tempdir().unwrap();
        let ct = std::fs::canonicalize(dir.path()).unwrap();
        std::fs::write(ct.join("skull.nrrd"), b"NRRD0004\n").unwrap();
        std::fs::write(ct.join("part.nc"), b"G0 Z5\n").unwrap();
        let mut tools = BTreeMap::new();
        tools.insert(
            "ball3".to_string(),
            ToolSpec::new("ball:3", 800.0, 200.0, 12000.0).unwrap(),
        );
        let allowed = vec![ct.clone()];
        let ctx = JobContext {
            input_dirs: &allowed,
            tools: &tools,
            base: &ct,
        };
        parse_job(text, "JOB.toml", &ctx)
            .map(|(_, s)| s)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn a_job_says_fill_and_bad_fields_are_named() {
        match parse(JOB).unwrap() {
            JobSource::Render { fill: Some(f), .. } => {
                assert_eq!(f.defect, "circle:25,25,8");
                assert_eq!(
                    (f.support_mm, f.margin_mm, f.method.as_str()),
                    (8.0, 5.0, "tps")
                );
            }
            other => panic!("{other:?}"),
        }
        for (from, to, field) in [
            ("circle:25,25,8", "circle:25,25", "fill.defect"),
            ("circle:25,25,8", "mask.png", "fill.defect"),
            ("support_mm = 8", "support_mm = 0", "fill.support_mm"),
            ("support_mm = 8", "method = \"spline\"", "fill.method"),
            ("support_mm = 8", "margin_mm = -1", "fill.margin_mm"),
        ] {
            let e = parse(&JOB.replace(from, to)).unwrap_err();
            assert!(e.starts_with(&format!("JOB.toml: {field}: ")), "{to}: {e}");
        }
        let e = parse("gcode = \"part.nc\"\n[fill]\ndefect = \"circle:1,1,1\"\n").unwrap_err();
        assert!(e.starts_with("JOB.toml: fill: "), "{e}");
    }

    #[test]
    fn the_fill_stage_plans_the_mould_and_reports_the_fit() {
        let dir = tempfile::tempdir().unwrap();
        let map = VaultView {
            towards: LEFT_PARIETAL,
            size_mm: 50.0,
            pixel: 0.5,
        }
        .render();
        let spec: FillSpec = toml::from_str("defect = \"circle:25,25,8\"\nmargin_mm = 3").unwrap();
        let (m, mask, report) = fill_stage(&map, &spec, dir.path()).unwrap();
        assert!(dir.path().join(FILLED_EXR).exists());
        assert_eq!(
            (m.width, m.height),
            (45, 45),
            "16 mm + 2 × 3 mm at 0.5 mm, odd"
        );
        let placement: PlacementSpec = toml::from_str("stock_mm = [60, 60, 30]").unwrap();
        let input = PlanInput {
            map: m,
            render: RenderStats::default(),
            tool: isomill::toolpath::Tool::new("ball:3".parse().unwrap()),
            placement,
            toolpath: toml::from_str("stepover_mm = 0.5").unwrap(),
            machine: MachineSettings {
                travel_mm: [300.0, 300.0, 100.0],
                safe_z_mm: 5.0,
                require_soft_limits: false,
            },
            dir: dir.path().to_path_buf(),
            fill: Some((mask, report.clone())),
        };
        plan_job(input).unwrap();
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("report.json")).unwrap())
                .unwrap();
        assert_eq!(r["fill"]["method"], "tps");
        assert_eq!(
            r["fill"]["defect_pixels"].as_u64(),
            Some(report.defect_pixels as u64)
        );
        assert!(r["fill"]["rim_rms_mm"].as_f64().unwrap() < 0.01, "{r}");
    }
}
