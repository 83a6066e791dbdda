//! A new user's first commands: every refusal names the flag that fixes it and leaves no
//! output behind, errors say each thing once and without a backtrace, and the results that
//! would be silently wrong (no surface, flat caps) are caught.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use isomill::depthmap::DepthMap;
use isomill::volume::phantom::{build, PhantomKind, PhantomSpec};

fn isomill(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_isomill"))
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .env_remove("ISOMILL_SOCKET")
        .output()
        .unwrap()
}

/// The failure's stderr; panics if the command succeeded.
fn refused(args: &[&str]) -> String {
    let out = isomill(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} succeeded: {err}");
    assert!(!err.contains("backtrace"), "{args:?}: {err}");
    err
}

/// A sphere phantom (air −1000, bone 1000) at 4 mm voxels.
fn sphere(dir: &Path) -> PathBuf {
    let mut spec = PhantomSpec::default_for(PhantomKind::Sphere);
    spec.spacing = [4.0; 3];
    let path = dir.join("sphere.nrrd");
    isomill::volume::io::save(&path, &build(&spec).volume).unwrap();
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn no_files(dir: &Path, names: &[&str]) {
    for n in names {
        assert!(!dir.join(n).exists(), "{n} was written by a refused run");
    }
}

#[test]
fn render_refusals_name_the_flag_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let vol = sphere(dir.path());
    let (v, exr) = (s(&vol), dir.path().join("d.exr"));
    let e = refused(&["render", v, "--iso", "5000", "--out", s(&exr)]);
    assert!(
        e.contains("--iso 5000") && e.contains("-1000") && e.contains("to 1000"),
        "{e}"
    );
    let e = refused(&["render", v, "--iso", "-3000", "--out", s(&exr)]);
    assert!(e.contains("--iso -3000") && e.contains("flat cap"), "{e}");
    let e = refused(&[
        "render",
        v,
        "--iso",
        "500",
        "--roi",
        "-48,-48,-48:-40,-40,-40",
        "--out",
        s(&exr),
    ]);
    assert!(e.contains("--iso 500") && e.contains("--roi"), "{e}");
    let png = dir.path().join("d.png");
    let e = refused(&["render", v, "--iso", "0", "--out", s(&png)]);
    assert!(e.contains("--out") && e.contains(".exr"), "{e}");
    let missing = dir.path().join("missing/d.exr");
    let e = refused(&["render", v, "--iso", "0", "--out", s(&missing)]);
    assert!(e.contains("--out") && e.contains("does not exist"), "{e}");
    let e = refused(&[
        "render",
        v,
        "--iso",
        "0",
        "--out",
        s(&exr),
        "--shade",
        s(&dir.path().join("s.exr")),
    ]);
    assert!(e.contains("--shade") && e.contains(".png"), "{e}");
    no_files(dir.path(), &["d.exr", "d.png", "missing", "s.exr"]);
}

#[test]
fn other_refusals_name_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let e = refused(&["phantom", "sphere", "--out", s(&dir.path().join("p.raw"))]);
    assert!(e.contains("--out") && e.contains(".nrrd"), "{e}");
    let e = refused(&[
        "toolpath",
        "d.exr",
        "--tool",
        "ball:3",
        "--out",
        s(&dir.path().join("job.gcode")),
    ]);
    assert!(e.contains("--out") && e.contains(".nc"), "{e}");
    no_files(dir.path(), &["p.raw", "job.gcode", "job.nc"]);
}

#[test]
fn errors_say_each_thing_once() {
    let dir = tempfile::tempdir().unwrap();
    let nope = dir.path().join("nope.exr");
    let e = refused(&[
        "toolpath",
        s(&nope),
        "--tool",
        "ball:3",
        "--out",
        s(&dir.path().join("j.nc")),
    ]);
    assert_eq!(e.matches("os error 2").count(), 1, "{e}");
    assert_eq!(e.matches("nope.exr").count(), 1, "{e}");
    let e = refused(&["status", "--socket", s(&dir.path().join("api.sock"))]);
    assert!(e.contains("isomill serve") && e.contains("--socket"), "{e}");
    let e = refused(&["serve", "--config", s(&dir.path().join("isomill.toml"))]);
    assert!(
        e.contains("--config") && e.contains("[serial] port") && e.contains("README.md"),
        "{e}"
    );
}

#[test]
fn info_suggests_an_iso_value_for_a_phantom() {
    let dir = tempfile::tempdir().unwrap();
    let vol = sphere(dir.path());
    let out = isomill(&["info", s(&vol), "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let iso = v["suggested_iso"]["value"].as_f64().expect("a suggestion");
    assert!((-1000.0..1000.0).contains(&iso), "{iso}");
}

#[test]
fn entry_caps_are_flagged_and_left_uncut() {
    let dir = tempfile::tempdir().unwrap();
    let vol = sphere(dir.path());
    let exr = dir.path().join("cut-through.exr");
    // The box's top (z 10) cuts through the sphere: rays over its middle start in bone.
    let out = isomill(&[
        "render",
        s(&vol),
        "--iso",
        "0",
        "--roi",
        "-60,-60,-60:60,60,10",
        "--out",
        s(&exr),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("entry caps"), "{err}");
    let dm = DepthMap::read_exr(&exr).unwrap();
    let (hits, caps) = (dm.hits(), dm.caps());
    assert!(caps > 0 && caps < hits, "{caps} caps of {hits} hits");
    let centre = dm.index(dm.width / 2, dm.height / 2);
    assert!(dm.is_cap(centre));
    assert!((0..dm.z.len()).all(|i| !dm.is_cap(i) || dm.z[i].is_finite()));

    let mut s_ = isomill::toolpath::ToolpathSettings::new(
        isomill::toolpath::default_stock(&dm).unwrap(),
        isomill::toolpath::Tool::new(isomill::toolpath::ToolShape::Ball { d: 3.0 }),
    );
    isomill::cli::toolpath::mask_out_caps(&mut s_, &dm);
    let mask = s_.mask.unwrap();
    assert!((0..dm.z.len()).all(|i| mask.data[i] != dm.is_cap(i)));

    // A depth-map of caps only holds no surface: toolpath refuses it and writes nothing.
    let mut all_caps = dm.clone();
    for i in 0..all_caps.z.len() {
        if all_caps.z[i].is_finite() && !all_caps.is_cap(i) {
            all_caps.z[i] = f32::INFINITY;
            all_caps.normal[i] = [0.0; 3];
        }
    }
    let caps_only = dir.path().join("caps.exr");
    all_caps.write_exr(&caps_only).unwrap();
    let job = dir.path().join("job.nc");
    let e = refused(&[
        "toolpath",
        s(&caps_only),
        "--tool",
        "ball:3",
        "--out",
        s(&job),
    ]);
    assert!(e.contains("caps.exr") && e.contains("entry cap"), "{e}");
    no_files(dir.path(), &["job.nc"]);
}
