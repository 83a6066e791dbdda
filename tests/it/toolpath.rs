//! Toolpath planning: no gouge on the emitted G-code (read back and densely sampled against an
//! independent bilinear target), GRBL-safe compact output, bounds refusal, bad input.

use glam::DVec3;
use isomill::depthmap::DepthMap;
use isomill::toolpath::check::check_bounds;
use isomill::toolpath::{
    plan, stock_under, Direction, MachineEnvelope, Mask, Miss, Program, RoughSettings, Step,
    Stepover, Stock, Tool, ToolChange, ToolShape, ToolpathError, ToolpathSettings,
};
use rand::{Rng, SeedableRng};

/// Float slack of the comparisons, mm: coordinates are printed on a 1 µm grid and re-read,
/// sums of a few f64 terms of size ~10 mm; 1e-7 is far above that error and far below any
/// real gouge.
const EPS: f64 = 1e-7;

/// The target surface rebuilt from the depth-map and the reported placement, independently of
/// the library: hits at z0 − s·Z, misses at `miss`, bilinear between pixel centres, `miss`
/// outside.
struct Target<'a> {
    dm: &'a DepthMap,
    x0: f64,
    y0: f64,
    z0: f64,
    s: f64,
    miss: f64,
}

impl Target<'_> {
    fn node(&self, c: usize, r: usize) -> f64 {
        let z = self.dm.z[r * self.dm.width + c];
        if z.is_finite() {
            self.z0 - self.s * z as f64
        } else {
            self.miss
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let g = self.s * self.dm.pixel_size;
        let (u, v) = ((x - self.x0) / g, (self.y0 - y) / g);
        let (wm, hm) = ((self.dm.width - 1) as f64, (self.dm.height - 1) as f64);
        if u < 0.0 || v < 0.0 || u > wm || v > hm {
            return self.miss;
        }
        let (c, r) = (
            (u.floor() as usize).min(self.dm.width - 2),
            (v.floor() as usize).min(self.dm.height - 2),
        );
        let (fu, fv) = (u - c as f64, v - r as f64);
        let a = self.node(c, r) * (1.0 - fu) + self.node(c + 1, r) * fu;
        let b = self.node(c, r + 1) * (1.0 - fu) + self.node(c + 1, r + 1) * fu;
        let s = a * (1.0 - fv) + b * fv;
        if u == 0.0 || v == 0.0 || u == wm || v == hm {
            s.max(self.miss)
        } else {
            s
        }
    }
}

/// Every move of every file, sampled every `step` mm; at each tool position the target is
/// sampled on a `step` grid under the tool. Returns the number of tool positions checked.
fn assert_no_gouge(p: &Program, t: &Target<'_>, tools: &[(ToolShape, f64)], step: f64) -> usize {
    let mut checked = 0;
    for f in &p.files {
        // The tool in use: a section per pause; files of a separate pair use one tool each.
        let mut section = if f.label == "finish" {
            tools.len() - 1
        } else {
            0
        };
        let mut pos = [f64::NAN; 3];
        for &(line, s) in &f.steps {
            let to = match s {
                Step::Pause => {
                    section += 1;
                    continue;
                }
                Step::Dwell(_) => continue,
                Step::Line { to, .. } => to,
            };
            let (tool, allowance) = tools[section.min(tools.len() - 1)];
            let next = [0, 1, 2].map(|a| if to[a].is_nan() { pos[a] } else { to[a] });
            if pos.iter().chain(&next).any(|v| v.is_nan()) {
                pos = next;
                continue;
            }
            let len = ((next[0] - pos[0]).powi(2) + (next[1] - pos[1]).powi(2)).sqrt();
            let n = (len / step).ceil().max(1.0) as usize;
            let rr = tool.radius();
            let k = (rr / step).ceil() as i64;
            for i in 0..=n {
                let frac = i as f64 / n as f64;
                let p = [0, 1, 2].map(|a| pos[a] + frac * (next[a] - pos[a]));
                checked += 1;
                for a in -k..=k {
                    for b in -k..=k {
                        let (dx, dy) = (a as f64 * step, b as f64 * step);
                        let rho = dx.hypot(dy);
                        if rho > rr {
                            continue;
                        }
                        let bottom = p[2] + tool.profile(rho);
                        let target = t.at(p[0] + dx, p[1] + dy) + allowance;
                        assert!(
                            bottom >= target - EPS,
                            "{}: gouge by {:.6} mm at line {line}, tool at {p:?}, offset ({dx}, {dy})",
                            f.label,
                            target - bottom
                        );
                    }
                }
            }
            pos = next;
        }
    }
    checked
}

fn target<'a>(p: &Program, dm: &'a DepthMap, miss: f64) -> Target<'a> {
    let pl = p.summary.placement;
    Target {
        dm,
        x0: pl.x0,
        y0: pl.y0,
        z0: pl.z0,
        s: pl.scale,
        miss,
    }
}

fn assert_grbl_safe(p: &Program) {
    for f in &p.files {
        let text = &f.text;
        assert!(text.starts_with('('), "header comment first");
        assert!(text.contains("\nG21G90G94G17\n"));
        assert!(text.contains("\nM3S"));
        assert!(text.contains("\nG4P"));
        assert!(text.ends_with("\nM5\nM30\n"), "footer");
        for l in text.lines() {
            assert!(l.len() <= 79, "line too long: {l}");
            assert!(!l.contains(' ') || l.starts_with('('), "space in `{l}`");
            if !l.starts_with('(') {
                for bad in ["M6", "G64", "G8", "G41", "G42"] {
                    assert!(!l.contains(bad), "`{l}` contains {bad}");
                }
                // No more decimals than the quantum.
                for num in l
                    .split(|c: char| c.is_ascii_alphabetic())
                    .filter(|s| !s.is_empty())
                {
                    let dec = num.split_once('.').map_or(0, |(_, d)| d.len());
                    assert!(dec as u32 <= p.summary.budget.decimals, "`{l}`");
                    assert!(
                        !num.contains('.') || !num.ends_with('0'),
                        "trailing zero in `{l}`"
                    );
                }
            }
        }
    }
}

fn random_relief(seed: u64, w: usize, h: usize) -> DepthMap {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let noise: Vec<f32> = (0..w * h).map(|_| rng.random_range(-0.3..0.3)).collect();
    DepthMap::looking_down(w, h, 0.25, |c, r| {
        2.0 + (c as f32 * 0.4).sin() * 0.8 + (r as f32 * 0.3).cos() * 0.5 + noise[r * w + c]
    })
}

#[test]
fn random_surface_ball_zigzag_never_gouges() {
    let dm = random_relief(1, 28, 24);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    s.tolerance = 0.05;
    s.max_slope_deg = 45.0;
    let p = plan(&dm, &s).unwrap();
    assert!(p.summary.scallop_within_budget);
    assert_grbl_safe(&p);
    let miss = s.stock.min[2] + s.floor_margin;
    let n = assert_no_gouge(&p, &target(&p, &dm, miss), &[(s.tool.shape, 0.0)], 0.08);
    assert!(n > 1000);
    // The error budget adds up and the reported scallop respects its share.
    let b = p.summary.budget;
    assert!(b.scallop_target + b.simplify + b.quantum <= b.tolerance + 1e-12);
    assert!(p.summary.predicted_scallop <= b.scallop_target + 1e-12);
    // The highest point sits at the stock top (auto placement, default top).
    let top = (0..dm.width * dm.height)
        .map(|i| p.summary.placement.z0 - dm.z[i] as f64)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((top - s.stock.top()).abs() < 1e-9);
    let json = serde_json::to_string(&p.summary).unwrap();
    assert!(json.contains("\"placement\":{\"x0\":"));
    // Lines are at least a pixel apart: a budget finer than that is reported as not met,
    // or refused (before any sampling) with the tolerance that is met.
    s.tolerance = 0.005;
    let p = plan(&dm, &s).unwrap();
    assert!(!p.summary.scallop_within_budget);
    assert!(p.summary.predicted_scallop > p.summary.budget.scallop_target);
    s.scallop_required = true;
    let Err(ToolpathError::ScallopNotMet { needed, .. }) = plan(&dm, &s) else {
        panic!("not refused")
    };
    s.tolerance = needed;
    assert!(plan(&dm, &s).unwrap().summary.scallop_within_budget);
    // The tolerance that is met on every slope up to the cap is met here.
    s.tolerance = isomill::toolpath::met_tolerance(&dm, &s).unwrap();
    assert!(s.tolerance >= needed - 1e-12);
    assert!(plan(&dm, &s).unwrap().summary.scallop_within_budget);
}

/// Walls, a spike, a hole and misses (floored): a flat tool, both raster directions.
fn walls(w: usize, h: usize) -> DepthMap {
    DepthMap::looking_down(w, h, 0.25, |c, r| {
        if (c, r) == (w / 2, h / 2) {
            0.0 // spike up to the top
        } else if (c, r) == (w / 4, h / 3) {
            6.0 // narrow hole
        } else if c < 3 || r > h - 3 {
            f32::INFINITY // miss: floor
        } else if c > 2 * w / 3 {
            1.0 // high plateau: a wall at 2w/3
        } else {
            4.0
        }
    })
}

#[test]
fn walls_spikes_holes_flat_and_both_directions() {
    let dm = walls(30, 26);
    // The exact CL reaches 7.2 mm deep into the floored corner, where the cover grid stayed
    // at the walls' height: a flute longer than that.
    let mut tool = Tool::new("flat:1.5".parse().unwrap());
    tool.flute_length = 8.0;
    let mut s = ToolpathSettings::new(stock_under(&dm, 10.0).unwrap(), tool);
    s.direction = Direction::Both { contact_deg: 40.0 };
    s.stepover = Stepover::Given(0.5);
    let p = plan(&dm, &s).unwrap();
    assert!(
        p.summary.stepover_y.is_some(),
        "second pass over the steep parts"
    );
    assert_grbl_safe(&p);
    let miss = s.stock.min[2] + s.floor_margin;
    assert_no_gouge(&p, &target(&p, &dm, miss), &[(s.tool.shape, 0.0)], 0.08);
}

/// Roughing with a 2 mm flat in 1.5 mm steps, leaving 0.3 mm.
fn rough_flat2() -> RoughSettings {
    RoughSettings {
        tool: Tool::new("flat:2".parse().unwrap()),
        stepdown: 1.5,
        allowance: 0.3,
        stepover: None,
    }
}

#[test]
fn wide_bull_one_way_with_roughing_pause() {
    let dm = walls(26, 22);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 10.0).unwrap(),
        Tool::new("bull:3,0.5".parse().unwrap()),
    );
    s.zigzag = false;
    s.direction = Direction::Y;
    s.rough = Some(rough_flat2());
    let p = plan(&dm, &s).unwrap();
    assert_eq!(p.files.len(), 1);
    assert!(p.files[0].text.contains("\nM0\n") && p.files[0].text.contains("(MSG,Change tool"));
    assert!(p.summary.roughing_levels >= 3 && p.summary.roughing_passes > 0);
    assert_grbl_safe(&p);
    let miss = s.stock.min[2] + s.floor_margin;
    let t = target(&p, &dm, miss);
    // Roughing must keep the allowance: check it with the grown tool and a raised target.
    let rough = ToolShape::Flat { d: 2.0 }.grown(0.3);
    assert_no_gouge(&p, &t, &[(rough, 0.3), (s.tool.shape, 0.0)], 0.1);
    // And the plain rough tool never comes closer than the allowance vertically.
    assert_no_gouge(
        &p,
        &t,
        &[
            (ToolShape::Flat { d: 2.0 }, 0.3 - 1e-6),
            (s.tool.shape, 0.0),
        ],
        0.1,
    );
}

#[test]
fn separate_programs_and_estimates() {
    let dm = random_relief(4, 20, 18);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:1.5".parse().unwrap()),
    );
    s.tool_change = ToolChange::Separate;
    s.rough = Some(RoughSettings {
        tool: Tool::new("flat:2".parse().unwrap()),
        stepdown: 1.0,
        allowance: 0.2,
        stepover: Some(0.75),
    });
    let p = plan(&dm, &s).unwrap();
    let labels: Vec<&str> = p.files.iter().map(|f| f.label.as_str()).collect();
    assert_eq!(labels, ["rough", "finish"]);
    let dir = tempfile::tempdir().unwrap();
    let paths = p.write_files(&dir.path().join("job")).unwrap();
    assert_eq!(
        paths,
        [
            dir.path().join("job.rough.nc"),
            dir.path().join("job.finish.nc")
        ]
    );
    assert_eq!(std::fs::read_to_string(&paths[1]).unwrap(), p.files[1].text);
    assert_grbl_safe(&p);
    assert!(p.summary.files.iter().all(|f| f.estimated_seconds > 0.0));
    let total: f64 = p.summary.files.iter().map(|f| f.estimated_seconds).sum();
    assert!((total - p.summary.estimated_seconds).abs() < 1e-9);
    assert_eq!(
        p.summary.bytes,
        p.files.iter().map(|f| f.text.len()).sum::<usize>()
    );
    let miss = s.stock.min[2] + s.floor_margin;
    assert_no_gouge(
        &p,
        &target(&p, &dm, miss),
        &[
            (ToolShape::Flat { d: 2.0 }.grown(0.2), 0.2),
            (s.tool.shape, 0.0),
        ],
        0.1,
    );
}

#[test]
fn mask_and_kept_misses_are_not_cut() {
    let dm = walls(24, 20);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 10.0).unwrap(),
        Tool::new("ball:1".parse().unwrap()),
    );
    s.tool.flute_length = 10.0;
    s.miss = Miss::Keep;
    let mut data = vec![true; 24 * 20];
    for r in 0..20 {
        for c in 0..8 {
            data[r * 24 + c] = false;
        }
    }
    s.mask = Some(Mask {
        width: 24,
        height: 20,
        data,
    });
    let p = plan(&dm, &s).unwrap();
    // Kept and masked pixels are at the stock top: the target check with miss = top covers
    // misses; masked pixels are checked separately: no feed below the top over them.
    let t = target(&p, &dm, s.stock.top());
    assert_no_gouge(&p, &t, &[(s.tool.shape, 0.0)], 0.1);
    let limit_x = p.summary.placement.x0 + 7.0 * 0.25 - 0.5;
    for &(_, st) in &p.files[0].steps {
        if let Step::Line { to, feed: Some(_) } = st {
            if to[0] < limit_x {
                assert!(
                    to[2] >= s.stock.top() - 1e-9,
                    "cut in the masked region at {to:?}"
                );
            }
        }
    }
}

#[test]
fn same_output_on_one_and_two_threads() {
    let dm = random_relief(9, 40, 30);
    let s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    let run = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(|| plan(&dm, &s).unwrap().files[0].text.clone())
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn refuses_paths_outside_travel_and_stock() {
    let dm = random_relief(2, 20, 16);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    s.machine.envelope = MachineEnvelope {
        min: [-100.0, -100.0, -100.0],
        max: [100.0, 100.0, 3.0],
    };
    // The default retract height stays inside the travel when there is room for it.
    let p = plan(&dm, &s).unwrap();
    assert!(
        (p.summary.safe_z - 3.0).abs() < 1e-9,
        "{}",
        p.summary.safe_z
    );
    // Without room above the stock top the refusal comes before planning.
    s.machine.envelope.max[2] = 0.5;
    assert!(matches!(
        plan(&dm, &s),
        Err(ToolpathError::StockOutsideTravel { axis: 'Z', .. })
    ));
    // The check of the written program, on its own: a lower travel top is caught on a line.
    let env = MachineEnvelope {
        min: [-100.0; 3],
        max: [100.0, 100.0, 2.0],
    };
    match check_bounds(&p.files[0].text, &s.stock, &env) {
        Err(ToolpathError::OutOfBounds {
            limit,
            axis,
            value,
            line,
            ..
        }) => {
            assert_eq!((limit, axis), ("machine travel", 'Z'));
            assert!(value > 2.0 && line > 1);
        }
        other => panic!("expected a travel refusal, got {other:?}"),
    }
    let narrow = Stock::new([0.0, 0.0, -8.0], [3.0, 10.0, 0.0]).unwrap();
    let e = check_bounds(&p.files[0].text, &narrow, &MachineEnvelope::unlimited()).unwrap_err();
    assert!(
        matches!(
            e,
            ToolpathError::OutOfBounds {
                limit: "stock",
                axis: 'X',
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("line"), "{e}");
    // A stock narrower than the image (anchored at its lower-left corner).
    let mut s = ToolpathSettings::new(
        Stock::new([0.0, 0.0, -8.0], [3.0, 10.0, 0.0]).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    s.placement = isomill::toolpath::PlacementMode::Auto {
        anchor: isomill::toolpath::Anchor::LowerLeft,
        top: None,
    };
    let e = plan(&dm, &s).unwrap_err();
    assert!(
        matches!(e, ToolpathError::SurfaceOutsideStock { axis: 'X', .. }),
        "{e}"
    );
}

#[test]
fn bad_input_gets_typed_errors() {
    let good = random_relief(3, 12, 10);
    let s = ToolpathSettings::new(
        stock_under(&good, 8.0).unwrap(),
        Tool::new("ball:1".parse().unwrap()),
    );
    let mut dm = good.clone();
    dm.width = 0;
    dm.height = 0;
    dm.z.clear();
    assert_eq!(plan(&dm, &s).unwrap_err(), ToolpathError::Empty);
    let dm = DepthMap::looking_down(12, 10, 0.25, |_, _| f32::INFINITY);
    assert_eq!(plan(&dm, &s).unwrap_err(), ToolpathError::AllMiss);
    let mut dm = good.clone();
    dm.z[3 * 12 + 5] = f32::NAN;
    assert_eq!(
        plan(&dm, &s).unwrap_err(),
        ToolpathError::NanDepth { column: 5, row: 3 }
    );
    let mut bad = s.clone();
    bad.mask = Some(Mask {
        width: 11,
        height: 10,
        data: vec![true; 110],
    });
    assert!(matches!(
        plan(&good, &bad),
        Err(ToolpathError::MaskSize { .. })
    ));
    let mut bad = s.clone();
    bad.tool = Tool::new("ball:50".parse().unwrap());
    assert!(matches!(
        plan(&good, &bad),
        Err(ToolpathError::ToolTooBig { .. })
    ));
    let mut dm = good.clone();
    dm.view = DVec3::Z;
    assert!(matches!(plan(&dm, &s), Err(ToolpathError::Frame(_))));
    let mut dm = good.clone();
    dm.pixel_size = 0.0;
    assert!(matches!(plan(&dm, &s), Err(ToolpathError::Frame(_))));
    let mut bad = s.clone();
    bad.tool.flute_length = 0.5;
    assert!(matches!(
        plan(&good, &bad),
        Err(ToolpathError::FluteTooShort { .. })
    ));
    let mut bad = s.clone();
    bad.tolerance = -1.0;
    assert!(matches!(plan(&good, &bad), Err(ToolpathError::Setting(_))));
}

#[test]
fn the_gouge_check_has_teeth() {
    let dm = random_relief(5, 16, 14);
    let s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    let mut p = plan(&dm, &s).unwrap();
    let t = target(&p, &dm, s.stock.min[2] + s.floor_margin);
    assert_no_gouge(&p, &t, &[(s.tool.shape, 0.0)], 0.1);
    // Lowering the path by a few microns must be caught somewhere (the CL touches the target).
    for (_, st) in &mut p.files[0].steps {
        if let Step::Line { to, feed: Some(_) } = st {
            to[2] -= 0.005;
        }
    }
    let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        assert_no_gouge(&p, &t, &[(s.tool.shape, 0.0)], 0.1);
    }));
    assert!(caught.is_err(), "a lowered path went unnoticed");
}

#[test]
fn same_tool_for_roughing_and_finishing_needs_no_stop() {
    let dm = random_relief(6, 18, 16);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    s.rough = Some(RoughSettings {
        tool: s.tool.clone(),
        stepdown: 1.0,
        allowance: 0.2,
        stepover: None,
    });
    let p = plan(&dm, &s).unwrap();
    assert_eq!(p.files.len(), 1);
    let text = &p.files[0].text;
    assert!(!text.contains("\nM0\n"));
    assert_eq!(text.matches("\nM3S").count(), 1);
    assert!(p.summary.roughing_passes > 0);
    assert_grbl_safe(&p);
}

#[test]
fn random_placements_scales_and_tools_never_gouge() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(42);
    let tools = ["ball:1.5", "flat:1", "bull:2,0.3", "ball:3"];
    for (i, spec) in tools.iter().enumerate() {
        let dm = random_relief(100 + i as u64, 18 + i * 3, 14 + i * 2);
        let scale = rng.random_range(0.8..1.6);
        let (x0, y0, z0) = (
            rng.random_range(-1.0..1.0),
            rng.random_range(10.0..12.0),
            rng.random_range(1.0..2.0),
        );
        let stock = Stock::new([-20.0, -20.0, -12.0], [40.0, 40.0, 0.0]).unwrap();
        let mut s = ToolpathSettings::new(stock, Tool::new(spec.parse().unwrap()));
        s.tool.flute_length = 20.0;
        s.scale = scale;
        s.placement = isomill::toolpath::PlacementMode::Fixed { x0, y0, z0 };
        s.zigzag = i % 2 == 0;
        s.direction = [
            Direction::X,
            Direction::Y,
            Direction::Both { contact_deg: 30.0 },
        ][i % 3];
        let p = plan(&dm, &s).unwrap();
        let pl = p.summary.placement;
        assert_eq!((pl.x0, pl.y0, pl.z0, pl.scale), (x0, y0, z0, scale));
        // The target from the given placement, not from the report.
        let t = Target {
            dm: &dm,
            x0,
            y0,
            z0,
            s: scale,
            miss: s.stock.min[2] + s.floor_margin,
        };
        assert_grbl_safe(&p);
        let n = assert_no_gouge(&p, &t, &[(s.tool.shape, 0.0)], 0.1);
        assert!(n > 200, "{spec}: only {n} tool positions checked");
    }
}

#[test]
fn refined_grid_is_the_same_target_and_tighter() {
    let dm = random_relief(11, 20, 16);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    let coarse = plan(&dm, &s).unwrap();
    s.refine = 3;
    let fine = plan(&dm, &s).unwrap();
    let (a, b) = (
        coarse.summary.budget.cl_cell_excess_bound,
        fine.summary.budget.cl_cell_excess_bound,
    );
    // A sub-cell m times smaller spans at most (|S_u| + |S_v|)·g/m ≤ 2·spread/m.
    assert!(b <= 2.0 * a / 3.0 + 1e-9, "excess bound {a} -> {b}");
    let t = target(&fine, &dm, s.stock.min[2] + s.floor_margin);
    assert_no_gouge(&fine, &t, &[(s.tool.shape, 0.0)], 0.08);
    assert_grbl_safe(&fine);
    s.refine = 0;
    assert!(matches!(plan(&dm, &s), Err(ToolpathError::Setting(_))));
}

/// Mean clearance (tool bottom minus target, at the closest point under the tool on a 0.1 mm
/// grid) at the ends of the feed moves below the stock top.
fn mean_clearance(p: &Program, t: &Target<'_>, tool: ToolShape, top: f64) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    let mut pos = [f64::NAN; 3];
    let rr = tool.radius();
    for &(_, st) in &p.files[0].steps {
        let Step::Line { to, feed } = st else {
            continue;
        };
        let next = [0, 1, 2].map(|a| if to[a].is_nan() { pos[a] } else { to[a] });
        if feed.is_some() && !pos.iter().any(|v| v.is_nan()) && next[2] < top {
            let mut best = f64::INFINITY;
            for a in -10..=10 {
                for b in -10..=10 {
                    let (dx, dy) = (a as f64 * 0.1, b as f64 * 0.1);
                    let rho = dx.hypot(dy);
                    if rho <= rr {
                        let gap = next[2] + tool.profile(rho) - t.at(next[0] + dx, next[1] + dy);
                        best = best.min(gap);
                    }
                }
            }
            sum += best;
            n += 1;
        }
        pos = next;
    }
    sum / n as f64
}

#[test]
fn exact_samples_cut_closest_and_never_gouge() {
    // A smooth tilted wave at 0.1 mm pixels: the cover grid leaves slope·pixel extra here.
    let dm = DepthMap::looking_down(40, 34, 0.1, |c, r| {
        3.0 + 0.04 * c as f32 + 0.3 * ((c as f32 * 0.15).sin() + (r as f32 * 0.2).cos())
    });
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    s.tolerance = 0.01;
    let exact = plan(&dm, &s).unwrap();
    let b = exact.summary.budget;
    assert!(b.cl_eps > 0.0 && b.cl_samples >= 40 * 34 / 2, "{b:?}");
    assert!(
        b.scallop_target + b.simplify + b.cl_eps + b.quantum <= s.tolerance + 1e-12,
        "{b:?}"
    );
    let t = target(&exact, &dm, s.stock.min[2] + s.floor_margin);
    assert_no_gouge(&exact, &t, &[(s.tool.shape, 0.0)], 0.05);
    let ce = mean_clearance(&exact, &t, s.tool.shape, s.stock.top());
    // The vertices sit on the CL surface within the budget's CL share plus the Z quantum;
    // the clearance is measured on a 0.1 mm grid, so it can only read high. Measured here:
    // 0.011 mm, where finishing on the cover grid left 0.080 (and its tighter variant 0.104).
    assert!((-1e-7..0.02).contains(&ce), "exact {ce}");
}

/// A bowl 10 mm deep at 0.5 mm pixels (slopes to about 60°) as an EXR in `dir`.
fn bowl_exr(dir: &std::path::Path) -> std::path::PathBuf {
    let dm = DepthMap::looking_down(25, 25, 0.5, |c, r| {
        let d2 = (c as f32 - 12.0).powi(2) + (r as f32 - 12.0).powi(2);
        10.0 - 10.0 * (d2 / 288.0).min(1.0)
    });
    let p = dir.join("bowl.exr");
    dm.write_exr(&p).unwrap();
    p
}

/// `isomill toolpath DEPTH --out OUT ARGS…` in process: the written files, or the error
/// with its causes.
fn toolpath_cli(
    depth: &std::path::Path,
    out: &std::path::Path,
    args: &[&str],
) -> Result<Program, String> {
    use clap::Parser;
    let mut v = vec![
        "isomill".to_string(),
        "toolpath".into(),
        depth.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    v.extend(args.iter().map(|s| s.to_string()));
    let cli = isomill::cli::Cli::try_parse_from(v).map_err(|e| e.to_string())?;
    let isomill::cli::Command::Toolpath(a) = cli.command else {
        panic!("not a toolpath command")
    };
    isomill::cli::toolpath::plan_file(&a)
        .map(|(p, _)| p)
        .map_err(|e| format!("{e:#}"))
}

/// The number after `flag` in `msg`.
fn value_after(msg: &str, flag: &str) -> String {
    let at = msg
        .find(flag)
        .unwrap_or_else(|| panic!("no {flag} in: {msg}"))
        + flag.len();
    msg[at..]
        .trim_start()
        .split(|c: char| c.is_whitespace() || c == ')')
        .next()
        .unwrap()
        .to_string()
}

#[test]
fn refusals_come_first_name_their_flag_and_the_value_that_passes() {
    let dir = tempfile::tempdir().unwrap();
    let depth = bowl_exr(dir.path());
    let out = dir.path().join("job.nc");
    let refused = |args: &[&str], flag: &str| -> String {
        let e = toolpath_cli(&depth, &out, args).expect_err("refused");
        assert!(e.contains(flag), "{args:?}: no {flag} in: {e}");
        assert!(!out.exists(), "{args:?}: an output file after a refusal");
        e
    };
    let passes = |args: &[&str]| -> Program {
        let p = toolpath_cli(&depth, &out, args).unwrap_or_else(|e| panic!("{args:?}: {e}"));
        assert!(out.exists());
        std::fs::remove_file(&out).unwrap();
        p
    };
    // The flute (3 × 2 mm) against a bowl 10 mm deep, and the flute that passes.
    let e = refused(&["--tool", "ball:2"], "--flute");
    let flute = value_after(&e, "--flute");
    let ok = ["--tool", "ball:2", "--flute", &flute];
    let p = passes(&ok);
    // The default tolerance is one the pixel meets.
    assert!(p.summary.scallop_within_budget);
    assert!(p.summary.budget.tolerance > 0.02);
    // A tolerance finer than the pixel allows, and the one that passes.
    let e = refused(&[&ok[..], &["--tolerance", "0.02"]].concat(), "--tolerance");
    let t = value_after(&e, "--tolerance");
    assert!(
        passes(&[&ok[..], &["--tolerance", &t]].concat())
            .summary
            .scallop_within_budget
    );
    // A tool wider than the stock.
    refused(
        &[&ok[..], &["--stock", "0,0,-12:1,12,0"]].concat(),
        "--stock",
    );
    // A stock too shallow for the surface, and the stock that passes.
    let e = refused(
        &[&ok[..], &["--stock", "0,0,-5:12,12,0"]].concat(),
        "--stock",
    );
    let st = value_after(&e, "--stock");
    passes(&[&ok[..], &["--stock", &st]].concat());
    // A travel too small for the stock, and the stock or travel that passes.
    let e = refused(&[&ok[..], &["--travel", "300,200,8"]].concat(), "--travel");
    let tr = value_after(&e, "--travel");
    passes(&[&ok[..], &["--travel", &tr]].concat());
    // The README's machine with the default stock.
    let p = passes(&[&ok[..], &["--travel", "300,200,80"]].concat());
    let b = p.summary.bounds;
    assert!(
        b.max.iter().all(|&v| v <= 1e-9) && b.min[2] >= -80.0,
        "{b:?}"
    );
    // A mask of the wrong size.
    let mask = dir.path().join("m.png");
    isomill::image::write_png_gray8(&mask, 3, 2, &[1; 6]).unwrap();
    refused(
        &[&ok[..], &["--mask", mask.to_str().unwrap()]].concat(),
        "--mask",
    );
}

#[test]
fn header_comments_are_for_people() {
    let dm = random_relief(4, 16, 14);
    let mut s = ToolpathSettings::new(
        stock_under(&dm, 8.0).unwrap(),
        Tool::new("ball:2".parse().unwrap()),
    );
    s.rough = Some(rough_flat2());
    let p = plan(&dm, &s).unwrap();
    let header: Vec<&str> = p.files[0]
        .text
        .lines()
        .take_while(|l| l.starts_with('('))
        .collect();
    let text = header.join("\n");
    for want in [
        "roughing and finishing",
        "stock X 0 to",
        "missed pixels are cut down to Z -7",
        "finishing tool ball:2 with a 6 mm flute",
        "roughing tool flat:2",
        "form tolerance",
        "retracts to Z",
    ] {
        assert!(text.contains(want), "no `{want}` in:\n{text}");
    }
    // No Rust debug output: no `Floor(`, `Some(`, `Scallop`, `X {`.
    for bad in ["Floor", "Some", "None", "Scallop", "Pause", "{", "="] {
        assert!(!text.contains(bad), "`{bad}` in:\n{text}");
    }
    // Every header line is whole (the emitter truncates at 79 characters).
    assert!(
        header.iter().all(|l| l.len() < 79 && l.ends_with(')')),
        "{text}"
    );
}
