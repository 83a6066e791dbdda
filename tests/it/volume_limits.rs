//! Every reader refuses a volume over the voxel cap before allocating, and NIfTI headers are
//! taken at their word only where the word is right.

use std::io::{Read, Write};
use std::path::Path;

use isomill::volume::io::{load, load_opts, VolumeIoError};
use isomill::volume::limits::LoadOptions;

fn capped(max_voxels: u64) -> LoadOptions<'static> {
    LoadOptions {
        max_voxels,
        ..LoadOptions::default()
    }
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(bytes).unwrap();
    enc.finish().unwrap()
}

fn assert_too_large(e: VolumeIoError, file: &str, field: &str, voxels: &str) {
    let msg = e.to_string();
    assert!(matches!(e, VolumeIoError::TooLarge { .. }), "{msg}");
    assert!(msg.contains(file), "{msg}");
    assert!(msg.contains(field), "{msg}");
    assert!(msg.contains(&format!("{voxels} voxels")), "{msg}");
    assert!(msg.contains("cap"), "{msg}");
}

#[test]
fn a_small_gzip_nrrd_declaring_1200_cubed_is_refused_naming_the_size() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("zeros.nrrd");
    let mut bytes = b"NRRD0004\ntype: float\ndimension: 3\nsizes: 1200 1200 1200\n\
        encoding: gzip\nendian: little\n\n"
        .to_vec();
    bytes.extend(gzip(&vec![0u8; 1 << 20]));
    std::fs::write(&path, bytes).unwrap();
    let e = load_opts(&path, &capped(512 * 512 * 512)).unwrap_err();
    assert_too_large(e, "zeros.nrrd", "sizes", "1728000000");
    assert!(e_bytes(&path).contains("6.4 GiB"));
}

fn e_bytes(path: &Path) -> String {
    load_opts(path, &capped(1000)).unwrap_err().to_string()
}

#[test]
fn every_reader_checks_the_cap() {
    let dir = tempfile::tempdir().unwrap();
    let v = isomill::volume::Volume::filled([10, 10, 11], [1.0; 3], [0.0; 3], 5.0).unwrap();
    for name in ["v.nrrd", "v.nhdr", "v.mha", "v.mhd"] {
        let p = dir.path().join(name);
        isomill::volume::io::save(&p, &v).unwrap();
        let field = if name.starts_with("v.n") {
            "sizes"
        } else {
            "DimSize"
        };
        assert_too_large(
            load_opts(&p, &capped(1000)).unwrap_err(),
            name,
            field,
            "1100",
        );
        assert_eq!(load_opts(&p, &capped(1100)).unwrap(), v);
    }
    let nii = dir.path().join("v.nii");
    crate::clinical::write_nifti(
        &nii,
        [10, 10, 11],
        vec![3; 1100],
        &nifti::NiftiHeader::default(),
    );
    assert_too_large(
        load_opts(&nii, &capped(1000)).unwrap_err(),
        "v.nii",
        "dim",
        "1100",
    );
    assert_eq!(load_opts(&nii, &capped(1100)).unwrap().dims(), [10, 10, 11]);

    let series = dir.path().join("series");
    std::fs::create_dir(&series).unwrap();
    let spec = crate::clinical::SeriesSpec::axial("1.2.826.0.1.3680043.10.9.2", 4);
    crate::clinical::write_series(&spec, &series, 1);
    assert_too_large(
        load_opts(&series, &capped(1000)).unwrap_err(),
        "series",
        "Rows × Columns × slices",
        "1280",
    );
    assert_eq!(
        load_opts(&series, &capped(1280)).unwrap().dims(),
        [20, 16, 4]
    );
}

#[test]
fn info_takes_a_voxel_cap() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.nrrd");
    let v = isomill::volume::Volume::filled([10, 10, 11], [1.0; 3], [0.0; 3], 5.0).unwrap();
    isomill::volume::io::save(&p, &v).unwrap();
    let run = |cap: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_isomill"))
            .args(["info", "--max-voxels", cap])
            .arg(&p)
            .output()
            .unwrap()
    };
    let out = run("1000");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("1100 voxels") && err.contains("cap"), "{err}");
    assert!(run("1100").status.success());
}

/// A small NIfTI-1 file (int16, 4×3×2, values 0..24) as bytes.
fn nifti_bytes(dir: &Path) -> Vec<u8> {
    let p = dir.join("src.nii");
    crate::clinical::write_nifti(
        &p,
        [4, 3, 2],
        (0..24).collect(),
        &nifti::NiftiHeader::default(),
    );
    std::fs::read(p).unwrap()
}

#[test]
fn nifti_samples_start_at_vox_offset_without_extensions() {
    let dir = tempfile::tempdir().unwrap();
    let plain = nifti_bytes(dir.path());
    let vox = f32::from_le_bytes(plain[108..112].try_into().unwrap());
    assert_eq!(vox, 352.0, "the writer's layout changed");
    assert_eq!(plain[348], 0, "no extension flag expected");
    // 16 bytes of padding between the extender and the samples, vox_offset saying so.
    let mut padded = plain[..352].to_vec();
    padded[108..112].copy_from_slice(&368f32.to_le_bytes());
    padded.extend([0xAB; 16]);
    padded.extend(&plain[352..]);
    let a = dir.path().join("plain.nii");
    let b = dir.path().join("padded.nii");
    std::fs::write(&a, &plain).unwrap();
    std::fs::write(&b, &padded).unwrap();
    let va = load(&a).unwrap();
    assert_eq!(load(&b).unwrap(), va);
    let mut sorted: Vec<f32> = va.data().to_vec();
    sorted.sort_by(f32::total_cmp);
    assert_eq!(sorted, (0..24).map(|v| v as f32).collect::<Vec<_>>());

    // A vox_offset inside the header is refused, naming it.
    let mut bad = plain.clone();
    bad[108..112].copy_from_slice(&100f32.to_le_bytes());
    std::fs::write(&b, &bad).unwrap();
    let msg = load(&b).unwrap_err().to_string();
    assert!(
        msg.contains("padded.nii") && msg.contains("vox_offset"),
        "{msg}"
    );
}

#[test]
fn nifti_with_a_wrong_sizeof_hdr_or_no_gzip_trailer_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let plain = nifti_bytes(dir.path());
    let mut wrong = plain.clone();
    wrong[0..4].copy_from_slice(&12345i32.to_le_bytes());
    let p = dir.path().join("wrong.nii");
    std::fs::write(&p, &wrong).unwrap();
    let msg = load(&p).unwrap_err().to_string();
    assert!(
        msg.contains("wrong.nii") && msg.contains("sizeof_hdr") && msg.contains("12345"),
        "{msg}"
    );

    let gz = gzip(&plain);
    let whole = dir.path().join("whole.nii.gz");
    std::fs::write(&whole, &gz).unwrap();
    assert_eq!(load(&whole).unwrap().dims(), [4, 3, 2]);
    // Without its 8-byte trailer (CRC-32 and length) the stream cannot be trusted.
    let cut = dir.path().join("cut.nii.gz");
    std::fs::write(&cut, &gz[..gz.len() - 8]).unwrap();
    let msg = load(&cut).unwrap_err().to_string();
    assert!(msg.contains("cut.nii.gz") && msg.contains("gzip"), "{msg}");
    // A flipped byte in the trailer's CRC as well.
    let mut crc = gz.clone();
    let n = crc.len();
    crc[n - 8] ^= 0xff;
    std::fs::write(&cut, &crc).unwrap();
    let msg = load(&cut).unwrap_err().to_string();
    assert!(msg.contains("cut.nii.gz") && msg.contains("gzip"), "{msg}");
    let mut sink = Vec::new();
    flate2::read::GzDecoder::new(&gz[..])
        .read_to_end(&mut sink)
        .unwrap();
    assert_eq!(sink, plain);
}

/// A render whose buffers would not fit is refused before it allocates them, with what it
/// would need, buffer by buffer; one that fits reports the same estimate.
#[test]
fn a_render_that_does_not_fit_is_refused_with_the_size_it_needs() {
    use isomill::render::{render_within, RenderError, RenderSettings};
    use isomill::volume::limits::{human_bytes, RenderFootprint};
    let vol = isomill::volume::Volume::filled([40, 30, 20], [1.0; 3], [0.0; 3], 5.0).unwrap();
    let s = RenderSettings {
        iso: 0.0,
        size: Some([300, 200]),
        threads: Some(1),
        ..RenderSettings::default()
    };
    let need = RenderFootprint::new([40, 30, 20], [300, 200]);
    let budget = (need.total() - 1) as u64;
    let e = render_within(&vol, &s, None, Some(budget)).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, RenderError::Memory(_)), "{msg}");
    for part in [
        "40x30x20 voxels".to_string(),
        "300x200 pixels".to_string(),
        format!("would need {}", human_bytes(need.total())),
        format!("samples {}", human_bytes(need.samples)),
        format!("coefficients {}", human_bytes(need.coefficients)),
        format!("skip bounds {}", human_bytes(need.skip)),
        format!("output {}", human_bytes(need.output)),
        format!("more than the {}", human_bytes(budget as u128)),
    ] {
        assert!(msg.contains(&part), "`{part}` not in: {msg}");
    }
    // The output image dominates here: 60 000 pixels against 24 000 voxels.
    assert!(need.output > need.samples + need.coefficients + need.skip);
    let (map, stats) = render_within(&vol, &s, None, Some(budget + 1)).unwrap();
    assert_eq!((map.width, map.height), (300, 200));
    assert_eq!(stats.estimated_bytes, need.total());
}
