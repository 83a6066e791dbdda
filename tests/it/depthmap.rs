//! The depth-map file: EXR round trip, refusal of incomplete files, atomic writes.

use std::path::Path;

use exr::prelude::*;
use glam::DVec3;
use isomill::depthmap::{attr, DepthMap, DepthMapError};

/// A small map with hits, misses and tilted normals. Frame values are f32 numbers so the
/// round trip through the file's f32 attributes is exact.
fn sample_map() -> DepthMap {
    let (width, height) = (7, 5);
    let mut z = Vec::new();
    let mut normal = Vec::new();
    for r in 0..height {
        for c in 0..width {
            if (c + r) % 4 == 0 {
                z.push(f32::INFINITY);
                normal.push([0.0, 0.0, 0.0]);
            } else {
                // Depths with many significant bits, to catch any lossy step.
                z.push(10.0 + 0.123_456_79 * c as f32 - 0.987_654_3 * r as f32);
                let n = DVec3::new(0.1 * c as f64, -0.07 * r as f64, 1.0).normalize();
                normal.push([n.x as f32, n.y as f32, n.z as f32]);
            }
        }
    }
    // A right-handed frame: right = +x, down = -y, so view = right × down = -z.
    DepthMap {
        width,
        height,
        z,
        normal,
        cap: Vec::new(),
        pixel_size: 0.25,
        origin: DVec3::new(-12.5, 40.125, 300.0),
        right: DVec3::X,
        down: DVec3::NEG_Y,
        view: DVec3::NEG_Z,
        iso: 312.5,
        interpolant: "bc:0.5,0.25".into(),
        tolerance: 0.001,
    }
}

fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

#[test]
fn round_trip_is_bitwise() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.exr");
    let map = sample_map();
    map.write_exr(&path).unwrap();
    let back = DepthMap::read_exr(&path).unwrap();

    assert_eq!((back.width, back.height), (map.width, map.height));
    for (i, (a, b)) in map.z.iter().zip(&back.z).enumerate() {
        assert_eq!(a.to_bits(), b.to_bits(), "Z at {i}");
    }
    assert!(back.z.contains(&f32::INFINITY));
    for (i, (a, b)) in map.normal.iter().zip(&back.normal).enumerate() {
        for k in 0..3 {
            assert_eq!(a[k].to_bits(), b[k].to_bits(), "normal {k} at {i}");
        }
    }
    assert_eq!(back.pixel_size.to_bits(), map.pixel_size.to_bits());
    assert_eq!(back.origin, map.origin);
    assert_eq!(back.right, map.right);
    assert_eq!(back.down, map.down);
    assert_eq!(back.view, map.view);
    assert_eq!(back.iso.to_bits(), map.iso.to_bits());
    assert_eq!(back.interpolant, map.interpolant);
    assert_eq!(back.tolerance.to_bits(), map.tolerance.to_bits());
    assert_eq!(back, map);
    assert!(temp_files(dir.path()).is_empty());
}

#[test]
fn f64_frame_is_rounded_to_f32() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.exr");
    let mut map = sample_map();
    map.origin = DVec3::new(0.1, -1.0 / 3.0, 123.456_789_012);
    map.pixel_size = 0.1;
    map.write_exr(&path).unwrap();
    let back = DepthMap::read_exr(&path).unwrap();
    let r = |v: f64| v as f32 as f64;
    assert_eq!(back.pixel_size, r(0.1));
    assert_eq!(
        back.origin,
        DVec3::new(r(0.1), r(-1.0 / 3.0), r(123.456_789_012))
    );
}

#[test]
fn world_hit_follows_the_frame_formula() {
    let map = sample_map();
    let (c, r) = (3, 2);
    let z = map.z[map.index(c, r)] as f64;
    let expect = DVec3::new(-12.5 + 3.0 * 0.25, 40.125 - 2.0 * 0.25, 300.0 - z);
    assert!((map.world_hit(c, r).unwrap() - expect).length() < 1e-12);
    assert_eq!(map.world_hit(0, 0), None);
}

/// Writes an EXR with the map's channels and all isomill attributes except `skip`.
fn write_without(path: &Path, skip: &str) {
    write_raw(path, &sample_map(), skip);
}

/// Writes `map` with the exr crate directly, bypassing the checks of `write_exr`, leaving out
/// the attribute or channel named `skip`.
fn write_raw(path: &Path, map: &DepthMap, skip: &str) {
    let col = |k: usize| map.normal.iter().map(|n| n[k]).collect::<Vec<f32>>();
    let channels = [
        ("Z", map.z.clone()),
        ("N.X", col(0)),
        ("N.Y", col(1)),
        ("N.Z", col(2)),
    ]
    .into_iter()
    .filter(|(name, _)| *name != skip)
    .map(|(name, v)| AnyChannel::new(name, FlatSamples::F32(v)))
    .collect::<Vec<_>>();
    let channels = SmallVec::from_vec(channels);
    let mut attributes = LayerAttributes::default();
    let v3 = |v: DVec3| AttributeValue::FloatVec3((v.x as f32, v.y as f32, v.z as f32));
    let all = [
        (attr::PIXEL_SIZE, AttributeValue::F32(map.pixel_size as f32)),
        (attr::ORIGIN, v3(map.origin)),
        (attr::RIGHT, v3(map.right)),
        (attr::DOWN, v3(map.down)),
        (attr::VIEW, v3(map.view)),
        (attr::ISO, AttributeValue::F32(map.iso)),
        (
            attr::INTERPOLANT,
            AttributeValue::Text(Text::from("bspline")),
        ),
        (attr::TOLERANCE, AttributeValue::F32(map.tolerance)),
    ];
    for (name, value) in all {
        if name != skip {
            attributes.other.insert(Text::from(name), value);
        }
    }
    let layer = Layer::new(
        (map.width, map.height),
        attributes,
        Encoding::UNCOMPRESSED,
        AnyChannels::sort(channels),
    );
    Image::from_layer(layer).write().to_file(path).unwrap();
}

#[test]
fn missing_attribute_is_named() {
    let dir = tempfile::tempdir().unwrap();
    for name in [
        attr::PIXEL_SIZE,
        attr::ORIGIN,
        attr::RIGHT,
        attr::DOWN,
        attr::VIEW,
        attr::ISO,
        attr::INTERPOLANT,
        attr::TOLERANCE,
    ] {
        let path = dir.path().join("m.exr");
        write_without(&path, name);
        let err = DepthMap::read_exr(&path).unwrap_err();
        match &err {
            DepthMapError::MissingAttribute { name: n, path: p } => {
                assert_eq!(*n, name);
                assert_eq!(p, &path);
            }
            other => panic!("{name}: expected a missing attribute, got {other}"),
        }
        let msg = err.to_string();
        assert!(msg.contains(name) && msg.contains("m.exr"), "{msg}");
    }
    // The hand-written file with everything present is accepted (the writer above is sound).
    let path = dir.path().join("full.exr");
    write_without(&path, "");
    DepthMap::read_exr(&path).unwrap();
}

#[test]
fn missing_channel_is_named() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["Z", "N.X", "N.Y", "N.Z"] {
        let path = dir.path().join("c.exr");
        write_raw(&path, &sample_map(), name);
        let err = DepthMap::read_exr(&path).unwrap_err();
        assert!(
            matches!(&err, DepthMapError::MissingChannel { name: n, .. } if *n == name),
            "{name}: {err}"
        );
    }
}

#[test]
fn nan_depth_in_a_file_is_refused_naming_the_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.exr");
    let mut map = sample_map();
    let i = map.index(5, 1);
    map.z[i] = f32::NAN;
    write_raw(&path, &map, "");
    let err = DepthMap::read_exr(&path).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            DepthMapError::BadPixel {
                column: 5,
                row: 1,
                name: "Z",
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("nan.exr") && msg.contains("column 5") && msg.contains("row 1"),
        "{msg}"
    );
}

#[test]
fn plain_exr_without_isomill_attributes_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plain.exr");
    let ch = AnyChannel::new("Z", FlatSamples::F32(vec![1.0; 4]));
    let layer = Layer::new(
        (2, 2),
        LayerAttributes::default(),
        Encoding::UNCOMPRESSED,
        AnyChannels::sort(SmallVec::from_vec(vec![ch])),
    );
    Image::from_layer(layer).write().to_file(&path).unwrap();
    let msg = DepthMap::read_exr(&path).unwrap_err().to_string();
    assert!(
        msg.contains("isomill:pixelSize") && msg.contains("plain.exr"),
        "{msg}"
    );
}

#[test]
fn nan_depth_is_refused_naming_the_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.exr");
    let mut map = sample_map();
    let i = map.index(4, 3);
    map.z[i] = f32::NAN;
    // The writer refuses it too, and leaves no file behind.
    let err = map.write_exr(&path).unwrap_err();
    assert!(
        matches!(
            err,
            DepthMapError::BadPixel {
                column: 4,
                row: 3,
                name: "Z",
                ..
            }
        ),
        "{err}"
    );
    assert!(!path.exists());
    assert!(temp_files(dir.path()).is_empty());
}

#[test]
fn broken_frame_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.exr");
    let mut map = sample_map();
    map.view = DVec3::Z; // right × down is -z
    let msg = map.write_exr(&path).unwrap_err().to_string();
    assert!(msg.contains("isomill:view"), "{msg}");
    let mut map = sample_map();
    map.right = DVec3::new(2.0, 0.0, 0.0);
    let msg = map.write_exr(&path).unwrap_err().to_string();
    assert!(
        msg.contains("isomill:right") && msg.contains("unit"),
        "{msg}"
    );
    let mut map = sample_map();
    map.normal.pop();
    let msg = map.write_exr(&path).unwrap_err().to_string();
    assert!(msg.contains("samples"), "{msg}");
    assert!(!path.exists());
}

#[test]
fn not_an_exr_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("junk.exr");
    std::fs::write(&path, b"this is not an OpenEXR file").unwrap();
    let msg = DepthMap::read_exr(&path).unwrap_err().to_string();
    assert!(msg.contains("junk.exr"), "{msg}");
    let missing = dir.path().join("absent.exr");
    let err = DepthMap::read_exr(&missing).unwrap_err();
    assert!(matches!(err, DepthMapError::Io { .. }), "{err}");
    assert!(err.to_string().contains("absent.exr"));
}

#[test]
fn failed_write_leaves_no_temporary_and_keeps_the_old_file() {
    let dir = tempfile::tempdir().unwrap();
    // The final rename fails because the target is a non-empty directory: the temporary
    // file has been fully written by then, so this exercises the clean-up path.
    let target = dir.path().join("busy.exr");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("keep"), b"x").unwrap();
    let err = sample_map().write_exr(&target).unwrap_err();
    assert!(err.to_string().contains("busy.exr"), "{err}");
    assert!(
        temp_files(dir.path()).is_empty(),
        "{:?}",
        temp_files(dir.path())
    );
    assert!(target.join("keep").exists());

    // Overwriting an existing map replaces it whole.
    let path = dir.path().join("d.exr");
    std::fs::write(&path, b"old").unwrap();
    sample_map().write_exr(&path).unwrap();
    assert_eq!(DepthMap::read_exr(&path).unwrap(), sample_map());
    assert!(temp_files(dir.path()).is_empty());
}

#[test]
fn entry_cap_flags_round_trip_and_must_be_hits() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("caps.exr");
    let (w, h) = (3, 2);
    let map = isomill::depthmap::DepthMap {
        width: w,
        height: h,
        z: vec![0.0, 1.0, f32::INFINITY, 2.0, 0.0, 0.0],
        normal: vec![[0.0, 0.0, 1.0]; w * h],
        cap: vec![true, false, false, false, true, true],
        pixel_size: 0.5,
        origin: glam::DVec3::ZERO,
        right: glam::DVec3::X,
        down: glam::DVec3::NEG_Y,
        view: glam::DVec3::NEG_Z,
        iso: 0.0,
        interpolant: "bspline".into(),
        tolerance: 0.001,
    };
    map.write_exr(&path).unwrap();
    let back = isomill::depthmap::DepthMap::read_exr(&path).unwrap();
    assert_eq!(back, map);
    assert_eq!(back.caps(), 3);
    let mut bad = map.clone();
    bad.cap[2] = true;
    let e = bad.write_exr(&path).unwrap_err().to_string();
    assert!(e.contains("CAP") && e.contains("column 2, row 0"), "{e}");
    // A map without caps writes no CAP channel and reads back with none.
    let mut plain = map;
    plain.cap = Vec::new();
    plain.write_exr(&path).unwrap();
    assert_eq!(
        isomill::depthmap::DepthMap::read_exr(&path).unwrap().caps(),
        0
    );
}
