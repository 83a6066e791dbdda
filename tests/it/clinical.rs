//! Clinical inputs: DICOM series and NIfTI files written here, read back through
//! `volume::io::load_with`, compared with the analytic volume they were written from.

use std::path::{Path, PathBuf};

use dicom_core::value::{PixelFragmentSequence, C};
use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{FileMetaTableBuilder, InMemDicomObject};
use isomill::volume::io::{load, load_with, VolumeIoError};
use isomill::volume::Volume;
use rand::seq::SliceRandom;
use rand::SeedableRng;

/// A CT-like analytic shape in HU: a bone ball (1000 HU) inside soft tissue (40 HU) inside
/// air (-1000 HU), with a linear ramp along z so flips and swaps cannot go unnoticed.
fn phantom_hu(p: [f64; 3]) -> f64 {
    let r = ((p[0] - 1.0).powi(2) + (p[1] + 2.0).powi(2) + (p[2] - 36.0).powi(2)).sqrt();
    let base = if r < 4.0 {
        1000.0
    } else if r < 7.0 {
        40.0
    } else {
        -1000.0
    };
    base + 3.0 * p[0] - 2.0 * p[1] + 5.0 * p[2]
}

/// How one synthetic series is written.
#[derive(Clone)]
pub(crate) struct SeriesSpec {
    series_uid: String,
    description: String,
    columns: usize,
    rows: usize,
    /// Direction of a row (increasing column index), then of a column (increasing row).
    orientation: [f64; 6],
    /// (row spacing, column spacing): DICOM's order.
    pixel_spacing: [f64; 2],
    positions: Vec<[f64; 3]>,
    slope: f64,
    intercept: f64,
}

impl SeriesSpec {
    pub(crate) fn axial(uid: &str, slices: usize) -> Self {
        let (sz, z0) = (1.25, 30.0);
        SeriesSpec {
            series_uid: uid.to_string(),
            description: format!("synthetic {uid}"),
            columns: 20,
            rows: 16,
            orientation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            pixel_spacing: [0.9, 0.7],
            positions: (0..slices)
                .map(|k| [-6.0, -9.0, z0 + k as f64 * sz])
                .collect(),
            slope: 0.5,
            intercept: -1024.0,
        }
    }

    fn row(&self) -> [f64; 3] {
        [
            self.orientation[0],
            self.orientation[1],
            self.orientation[2],
        ]
    }
    fn col(&self) -> [f64; 3] {
        [
            self.orientation[3],
            self.orientation[4],
            self.orientation[5],
        ]
    }

    /// World position of pixel (column i, row j) of slice k.
    fn world(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        let (r, c, p) = (self.row(), self.col(), self.positions[k]);
        std::array::from_fn(|a| {
            p[a] + i as f64 * self.pixel_spacing[1] * r[a] + j as f64 * self.pixel_spacing[0] * c[a]
        })
    }

    fn stored(&self, hu: f64) -> i16 {
        ((hu - self.intercept) / self.slope).round() as i16
    }
}

fn ds(values: &[f64]) -> PrimitiveValue {
    PrimitiveValue::from(
        values
            .iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join("\\"),
    )
}

/// The slice object of `spec`'s slice `k` (without the file meta group).
fn slice_object(spec: &SeriesSpec, k: usize, instance: usize) -> InMemDicomObject {
    let mut pixels = Vec::with_capacity(spec.rows * spec.columns);
    for j in 0..spec.rows {
        for i in 0..spec.columns {
            pixels.push(spec.stored(phantom_hu(spec.world(i, j, k))) as u16);
        }
    }
    let sop = format!("{}.{}", spec.series_uid, k + 1);
    InMemDicomObject::from_element_iter([
        DataElement::new(
            tags::SOP_CLASS_UID,
            VR::UI,
            PrimitiveValue::from(uids::CT_IMAGE_STORAGE),
        ),
        DataElement::new(
            tags::SOP_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from(sop.as_str()),
        ),
        DataElement::new(tags::MODALITY, VR::CS, PrimitiveValue::from("CT")),
        DataElement::new(
            tags::SERIES_DESCRIPTION,
            VR::LO,
            PrimitiveValue::from(spec.description.as_str()),
        ),
        DataElement::new(
            tags::STUDY_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from("1.2.826.0.1.3680043.10.1"),
        ),
        DataElement::new(
            tags::SERIES_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from(spec.series_uid.as_str()),
        ),
        DataElement::new(
            tags::INSTANCE_NUMBER,
            VR::IS,
            PrimitiveValue::from(format!("{instance}")),
        ),
        DataElement::new(tags::IMAGE_POSITION_PATIENT, VR::DS, ds(&spec.positions[k])),
        DataElement::new(
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            ds(&spec.orientation),
        ),
        DataElement::new(tags::SAMPLES_PER_PIXEL, VR::US, PrimitiveValue::from(1u16)),
        DataElement::new(
            tags::PHOTOMETRIC_INTERPRETATION,
            VR::CS,
            PrimitiveValue::from("MONOCHROME2"),
        ),
        DataElement::new(tags::ROWS, VR::US, PrimitiveValue::from(spec.rows as u16)),
        DataElement::new(
            tags::COLUMNS,
            VR::US,
            PrimitiveValue::from(spec.columns as u16),
        ),
        DataElement::new(tags::PIXEL_SPACING, VR::DS, ds(&spec.pixel_spacing)),
        DataElement::new(tags::BITS_ALLOCATED, VR::US, PrimitiveValue::from(16u16)),
        DataElement::new(tags::BITS_STORED, VR::US, PrimitiveValue::from(16u16)),
        DataElement::new(tags::HIGH_BIT, VR::US, PrimitiveValue::from(15u16)),
        DataElement::new(
            tags::PIXEL_REPRESENTATION,
            VR::US,
            PrimitiveValue::from(1u16),
        ),
        DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, ds(&[spec.intercept])),
        DataElement::new(tags::RESCALE_SLOPE, VR::DS, ds(&[spec.slope])),
        DataElement::new(
            tags::PIXEL_DATA,
            VR::OW,
            PrimitiveValue::U16(C::from_vec(pixels)),
        ),
    ])
}

fn write_object(obj: InMemDicomObject, ts: &str, path: &Path) {
    obj.with_meta(FileMetaTableBuilder::new().transfer_syntax(ts))
        .unwrap()
        .write_to_file(path)
        .unwrap();
}

/// Writes every slice of `spec` into `dir` under shuffled, meaningless names, with Instance
/// Numbers that run against the slice order. Returns the file of each slice, in slice order.
pub(crate) fn write_series(spec: &SeriesSpec, dir: &Path, seed: u64) -> Vec<PathBuf> {
    let n = spec.positions.len();
    let mut names: Vec<usize> = (0..n).collect();
    names.shuffle(&mut rand_pcg::Pcg64::seed_from_u64(seed));
    (0..n)
        .map(|k| {
            let path = dir.join(format!("IM{:04}_{seed}", names[k] * 7 + 3));
            write_object(
                slice_object(spec, k, n - k),
                uids::EXPLICIT_VR_LITTLE_ENDIAN,
                &path,
            );
            path
        })
        .collect()
}

/// Every voxel of `v` against the analytic phantom at the voxel's world position, within
/// half a rescale step (the int16 quantisation) plus f32 rounding.
fn assert_matches_phantom(v: &Volume, slope: f64) {
    let [nx, ny, nz] = v.dims();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let p = v.voxel_to_world(i as f64, j as f64, k as f64);
                let want = phantom_hu([p.x, p.y, p.z]);
                let got = v.get(i, j, k) as f64;
                assert!(
                    (got - want).abs() <= slope / 2.0 + 1e-3,
                    "voxel {i},{j},{k} at {p}: {got} vs {want}"
                );
            }
        }
    }
}

fn close(a: [f64; 3], b: [f64; 3]) -> bool {
    (0..3).all(|i| (a[i] - b[i]).abs() < 1e-9)
}

#[test]
fn axial_series_with_shuffled_names_equals_the_volume_it_came_from() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.1", 12);
    write_series(&spec, dir.path(), 1);
    // Neither a directory index nor hidden files are slices.
    std::fs::write(dir.path().join("DICOMDIR"), b"not a slice").unwrap();
    std::fs::write(dir.path().join(".DS_Store"), b"junk").unwrap();
    let v = load(dir.path()).unwrap();
    assert_eq!(v.dims(), [20, 16, 12]);
    // Pixel Spacing is (row spacing, column spacing): x steps by the second value.
    assert!(close(v.spacing(), [0.7, 0.9, 1.25]), "{:?}", v.spacing());
    assert!(close(v.origin(), [-6.0, -9.0, 30.0]), "{:?}", v.origin());

    // The same analytic volume built directly, quantised as the files were.
    let mut expect = Vec::new();
    for k in 0..12 {
        for j in 0..16 {
            for i in 0..20 {
                let hu = phantom_hu(spec.world(i, j, k));
                expect.push((spec.stored(hu) as f64 * spec.slope + spec.intercept) as f32);
            }
        }
    }
    let written = Volume::new([20, 16, 12], [0.7, 0.9, 1.25], [-6.0, -9.0, 30.0], expect).unwrap();
    assert_eq!(v.data(), written.data());
    assert_matches_phantom(&v, spec.slope);
}

#[test]
fn uneven_gap_is_refused_naming_the_gap_and_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.2", 8);
    for p in &mut spec.positions[5..] {
        p[2] += 0.2;
    }
    let files = write_series(&spec, dir.path(), 2);
    let e = load(dir.path()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, VolumeIoError::SeriesGeometry { .. }), "{msg}");
    assert!(
        msg.contains("uneven slice spacing") && msg.contains("1.4500"),
        "{msg}"
    );
    for f in &files[4..6] {
        let name = f.file_name().unwrap().to_string_lossy();
        assert!(msg.contains(&*name), "{msg} should name {name}");
    }
}

#[test]
fn missing_slice_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.3", 10);
    let files = write_series(&spec, dir.path(), 3);
    std::fs::remove_file(&files[6]).unwrap();
    let msg = load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("1 slice(s) missing"), "{msg}");
    assert!(msg.contains("2.5000"), "{msg}");
}

#[test]
fn two_series_are_refused_and_listed_unless_one_is_chosen() {
    let dir = tempfile::tempdir().unwrap();
    let a = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.40", 6);
    let mut b = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.41", 9);
    b.description = "bone kernel".into();
    write_series(&a, dir.path(), 40);
    write_series(&b, dir.path(), 41);
    let e = load(dir.path()).unwrap_err();
    let msg = e.to_string();
    match &e {
        VolumeIoError::SeriesChoice { series, .. } => {
            assert_eq!(series.len(), 2);
            assert_eq!(series[1].slices, 9);
            assert_eq!(series[1].description, "bone kernel");
        }
        other => panic!("wrong error {other}"),
    }
    assert!(msg.contains("--series"), "{msg}");
    assert!(
        msg.contains(&a.series_uid) && msg.contains(&b.series_uid),
        "{msg}"
    );
    assert!(
        msg.contains("6 slices") && msg.contains("\"bone kernel\"  9 slices"),
        "{msg}"
    );

    let v = load_with(dir.path(), Some(&b.series_uid)).unwrap();
    assert_eq!(v.dims(), [20, 16, 9]);
    assert_matches_phantom(&v, b.slope);
    let msg = load_with(dir.path(), Some("1.2.3"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("no series with UID 1.2.3") && msg.contains(&a.series_uid),
        "{msg}"
    );
}

#[test]
fn corrupt_and_foreign_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.5", 6);
    let files = write_series(&spec, dir.path(), 5);
    // Truncated in the middle of the pixel data: the header still reads.
    let bytes = std::fs::read(&files[2]).unwrap();
    std::fs::write(&files[2], &bytes[..bytes.len() - 200]).unwrap();
    let e = load(dir.path()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, VolumeIoError::Dicom { .. }), "{msg}");
    assert!(msg.contains(&*files[2].to_string_lossy()), "{msg}");

    // Garbage that is not DICOM at all.
    std::fs::write(&files[2], &bytes).unwrap();
    let junk = dir.path().join("notes.txt");
    std::fs::write(&junk, b"scanned on tuesday").unwrap();
    let msg = load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("notes.txt") && msg.contains("DICOM"), "{msg}");
}

#[test]
fn flipped_orientation_maps_to_positive_axes() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.6", 10);
    // Rows run towards -x, so the slice normal is -z: both x and z come out flipped.
    spec.orientation = [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    for p in &mut spec.positions {
        p[0] = 8.0;
    }
    write_series(&spec, dir.path(), 6);
    let v = load(dir.path()).unwrap();
    assert_eq!(v.dims(), [20, 16, 10]);
    assert!(close(v.spacing(), [0.7, 0.9, 1.25]));
    // The first voxel is the corner with the smallest coordinates.
    assert!(
        close(v.origin(), [8.0 - 19.0 * 0.7, -9.0, 30.0]),
        "{:?}",
        v.origin()
    );
    assert_matches_phantom(&v, spec.slope);
}

#[test]
fn coronal_stack_is_reordered_onto_the_patient_axes() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.7", 7);
    // Rows along +x, columns down -z: slices are stacked along +y.
    spec.orientation = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0];
    spec.positions = (0..7)
        .map(|k| [-6.0, -6.0 + k as f64 * 1.5, 48.0])
        .collect();
    write_series(&spec, dir.path(), 7);
    let v = load(dir.path()).unwrap();
    assert_eq!(v.dims(), [20, 7, 16]);
    assert!(close(v.spacing(), [0.7, 1.5, 0.9]), "{:?}", v.spacing());
    assert!(
        close(v.origin(), [-6.0, -6.0, 48.0 - 15.0 * 0.9]),
        "{:?}",
        v.origin()
    );
    assert_matches_phantom(&v, spec.slope);
}

#[test]
fn oblique_series_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.8", 4);
    let (s, c) = 5f64.to_radians().sin_cos();
    spec.orientation = [c, s, 0.0, -s, c, 0.0];
    write_series(&spec, dir.path(), 8);
    let msg = load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("oblique") && msg.contains("5.000°"), "{msg}");
}

#[test]
fn unsupported_transfer_syntax_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.9", 3);
    let files = write_series(&spec, dir.path(), 9);
    // Re-write one slice as JPEG 2000 (a fragment that no decoder here can read).
    let mut obj = slice_object(&spec, 1, 2);
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OB,
        PixelFragmentSequence::new(Vec::<u32>::new(), vec![vec![0xFF, 0x4F, 0xFF, 0x51]]),
    ));
    write_object(obj, "1.2.840.10008.1.2.4.90", &files[1]);
    let e = load(dir.path()).unwrap_err();
    let msg = e.to_string();
    match &e {
        VolumeIoError::UnsupportedTransferSyntax {
            path, uid, name, ..
        } => {
            assert_eq!(path, &files[1]);
            assert_eq!(uid, "1.2.840.10008.1.2.4.90");
            assert_eq!(name, "JPEG 2000 Lossless");
        }
        other => panic!("wrong error {other}"),
    }
    assert!(msg.contains("not supported"), "{msg}");
}

// ---------------------------------------------------------------- NIfTI

/// NIfTI stores geometry as f32.
fn close_f32(a: [f64; 3], b: [f64; 3]) -> bool {
    (0..3).all(|i| (a[i] - b[i]).abs() < 1e-5 * (1.0 + b[i].abs()))
}

/// Writes int16 samples (x fastest) with the `nifti` crate's writer, then sets
/// scl_slope/scl_inter in the header bytes: the writer always stores slope 1, intercept 0.
pub(crate) fn write_nifti(
    path: &Path,
    dims: [usize; 3],
    stored: Vec<i16>,
    header: &nifti::NiftiHeader,
) {
    use ndarray::ShapeBuilder;
    use std::io::{Read, Write};
    let arr = ndarray::Array3::from_shape_vec((dims[0], dims[1], dims[2]).f(), stored).unwrap();
    nifti::writer::WriterOptions::new(path)
        .reference_header(header)
        .write_nifti(&arr)
        .unwrap();
    let gz = path.to_string_lossy().ends_with(".gz");
    let mut bytes = std::fs::read(path).unwrap();
    if gz {
        let mut raw = Vec::new();
        flate2::read::GzDecoder::new(&bytes[..])
            .read_to_end(&mut raw)
            .unwrap();
        bytes = raw;
    }
    // NIfTI-1 header: scl_slope at byte 112, scl_inter at 116 (little-endian here).
    bytes[112..116].copy_from_slice(&header.scl_slope.to_le_bytes());
    bytes[116..120].copy_from_slice(&header.scl_inter.to_le_bytes());
    if gz {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&bytes).unwrap();
        bytes = enc.finish().unwrap();
    }
    std::fs::write(path, bytes).unwrap();
}

/// Samples the phantom at the LPS position of each stored voxel, given the voxel → LPS map.
fn nifti_samples(
    dims: [usize; 3],
    slope: f32,
    inter: f32,
    lps: impl Fn(usize, usize, usize) -> [f64; 3],
) -> Vec<i16> {
    let mut out = Vec::new();
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let hu = phantom_hu(lps(i, j, k));
                let s = if slope == 0.0 { 1.0 } else { slope as f64 };
                out.push(((hu - inter as f64) / s).round() as i16);
            }
        }
    }
    out
}

fn sform_header(slope: f32, inter: f32) -> nifti::NiftiHeader {
    nifti::NiftiHeader {
        sform_code: 1,
        qform_code: 0,
        // RAS with x and y running right-to-left and anterior-to-posterior: +x, +y in LPS.
        srow_x: [-0.8, 0.0, 0.0, 10.0],
        srow_y: [0.0, -0.6, 0.0, 12.0],
        srow_z: [0.0, 0.0, 1.5, 25.0],
        pixdim: [1.0, 0.8, 0.6, 1.5, 1.0, 1.0, 1.0, 1.0],
        xyzt_units: 2,
        scl_slope: slope,
        scl_inter: inter,
        ..Default::default()
    }
}

#[test]
fn nifti_sform_round_trip_with_scaling() {
    let dims = [20, 25, 16];
    for name in ["ct.nii", "ct.nii.gz"] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        let h = sform_header(0.5, -1024.0);
        let lps = |i: usize, j: usize, k: usize| {
            [
                -10.0 + 0.8 * i as f64,
                -12.0 + 0.6 * j as f64,
                25.0 + 1.5 * k as f64,
            ]
        };
        write_nifti(&path, dims, nifti_samples(dims, 0.5, -1024.0, lps), &h);
        let v = load(&path).unwrap();
        assert_eq!(v.dims(), dims);
        assert!(close_f32(v.spacing(), [0.8, 0.6, 1.5]), "{:?}", v.spacing());
        assert!(
            close_f32(v.origin(), [-10.0, -12.0, 25.0]),
            "{:?}",
            v.origin()
        );
        assert_matches_phantom(&v, 0.5);
    }
}

#[test]
fn nifti_qform_with_flips_and_no_scaling() {
    let dims = [18, 22, 14];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("q.nii.gz");
    // Identity rotation, qfac = -1: in RAS x and y run forwards, z backwards; in LPS all three
    // axes are reversed. Slope 0 means the stored values are used as they are.
    let h = nifti::NiftiHeader {
        sform_code: 0,
        qform_code: 1,
        pixdim: [-1.0, 0.8, 0.6, 1.5, 1.0, 1.0, 1.0, 1.0],
        quatern_x: -5.0,
        quatern_y: 3.0,
        quatern_z: 50.0,
        xyzt_units: 2,
        scl_slope: 0.0,
        scl_inter: 100.0,
        ..Default::default()
    };
    let lps = |i: usize, j: usize, k: usize| {
        [
            5.0 - 0.8 * i as f64,
            -3.0 - 0.6 * j as f64,
            50.0 - 1.5 * k as f64,
        ]
    };
    write_nifti(&path, dims, nifti_samples(dims, 0.0, 0.0, lps), &h);
    let v = load(&path).unwrap();
    assert_eq!(v.dims(), dims);
    assert!(close_f32(v.spacing(), [0.8, 0.6, 1.5]));
    assert!(
        close_f32(
            v.origin(),
            [5.0 - 0.8 * 17.0, -3.0 - 0.6 * 21.0, 50.0 - 1.5 * 13.0]
        ),
        "{:?}",
        v.origin()
    );
    assert_matches_phantom(&v, 1.0);
}

#[test]
fn nifti_prefers_sform_and_refuses_oblique() {
    let dims = [6, 5, 4];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.nii");
    let lps = |i: usize, j: usize, k: usize| {
        [
            -10.0 + 0.8 * i as f64,
            -12.0 + 0.6 * j as f64,
            25.0 + 1.5 * k as f64,
        ]
    };
    let data = nifti_samples(dims, 1.0, 0.0, lps);
    // An oblique qform is ignored when the sform is set.
    let mut h = sform_header(1.0, 0.0);
    h.qform_code = 1;
    h.quatern_b = 0.2;
    write_nifti(&path, dims, data.clone(), &h);
    let v = load(&path).unwrap();
    assert!(close_f32(v.origin(), [-10.0, -12.0, 25.0]));
    assert_matches_phantom(&v, 1.0);

    h.srow_x = [-0.8, 0.1, 0.0, 10.0];
    write_nifti(&path, dims, data, &h);
    let msg = load(&path).unwrap_err().to_string();
    assert!(
        msg.contains("s.nii") && msg.contains("sform") && msg.contains("oblique"),
        "{msg}"
    );
}

#[test]
fn nifti_bad_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.nii");
    std::fs::write(&path, b"this is not a nifti header").unwrap();
    let msg = load(&path).unwrap_err().to_string();
    assert!(msg.contains("bad.nii") && msg.contains("NIfTI"), "{msg}");

    // Two time points: one 3-D volume per file only.
    let path = dir.path().join("4d.nii");
    let arr = ndarray::Array4::<i16>::zeros((3, 3, 3, 2));
    nifti::writer::WriterOptions::new(&path)
        .reference_header(&sform_header(1.0, 0.0))
        .write_nifti(&arr)
        .unwrap();
    let msg = load(&path).unwrap_err().to_string();
    assert!(msg.contains("dim[4] = 2"), "{msg}");
    assert!(matches!(
        isomill::volume::io::save(
            &dir.path().join("x.nii"),
            &Volume::filled([2, 2, 2], [1.0; 3], [0.0; 3], 0.0).unwrap()
        ),
        Err(VolumeIoError::ReadOnlyFormat { .. })
    ));
}

// ---------------------------------------------------------------- isomill info

fn isomill(args: &[&std::ffi::OsStr]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_isomill"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn info_command_reports_a_dicom_series() {
    let dir = tempfile::tempdir().unwrap();
    let a = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.100", 12);
    let b = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.101", 4);
    write_series(&a, dir.path(), 100);
    write_series(&b, dir.path(), 101);
    let d = dir.path().as_os_str();

    // Two series: refused, both listed, exit status non-zero.
    let out = isomill(&["info".as_ref(), d]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&a.series_uid) && err.contains(&b.series_uid),
        "{err}"
    );

    let out = isomill(&[
        "info".as_ref(),
        d,
        "--series".as_ref(),
        a.series_uid.as_ref(),
        "--json".as_ref(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["dims"], serde_json::json!([20, 16, 12]));
    assert_eq!(j["origin"], serde_json::json!([-6.0, -9.0, 30.0]));
    assert!(j["materials"]["hounsfield"].as_bool().unwrap());
    assert_eq!(j["percentiles"].as_array().unwrap().len(), 7);

    // A region of interest: x centres -6 + 0.7 i in -1..1 are i = 8..10, plus 2 each side.
    let out = isomill(&[
        "info".as_ref(),
        d,
        "--series".as_ref(),
        a.series_uid.as_ref(),
        "--roi".as_ref(),
        "-1,-9,30:1,100,100".as_ref(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("dimensions   7 × 16 × 12"), "{text}");
    assert!(text.contains("suggested bone iso-value"), "{text}");

    let out = isomill(&["info".as_ref(), d, "--roi".as_ref(), "1,2,3".as_ref()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--roi"));
}

// ---------------------------------------------------------------- measurement

fn status_kib(field: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(field))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Load time and peak memory of a 512×512×400 int16 series (warm page cache: the files were
/// just written). Run in release:
/// `cargo test --release --test it clinical::load_speed -- --ignored --nocapture`
#[test]
#[ignore = "measurement, run by hand in release"]
fn load_speed_512x512x400() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.200", 400);
    spec.columns = 512;
    spec.rows = 512;
    spec.pixel_spacing = [0.6, 0.6];
    spec.positions = (0..400).map(|k| [-150.0, -150.0, k as f64 * 0.8]).collect();
    let t = std::time::Instant::now();
    write_series(&spec, dir.path(), 200);
    eprintln!("wrote 400 slices in {:.2} s", t.elapsed().as_secs_f64());
    // Reset the peak-RSS mark so it measures the load alone.
    std::fs::write("/proc/self/clear_refs", "5").unwrap();
    let before = status_kib("VmHWM:").unwrap();
    let t = std::time::Instant::now();
    let v = load(dir.path()).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let peak = status_kib("VmHWM:").unwrap();
    eprintln!(
        "loaded {:?} in {secs:.2} s on {} threads; peak RSS {:.0} MiB (before the load {:.0} MiB; the f32 volume alone is {:.0} MiB)",
        v.dims(),
        rayon::current_num_threads(),
        peak as f64 / 1024.0,
        before as f64 / 1024.0,
        (v.len() * 4) as f64 / (1024.0 * 1024.0)
    );
    assert_eq!(v.dims(), [512, 512, 400]);
    let t = std::time::Instant::now();
    let info = isomill::volume::stats::info(&v);
    eprintln!(
        "isomill info statistics in {:.2} s (suggested iso {:?})",
        t.elapsed().as_secs_f64(),
        info.suggested_iso.map(|s| s.value)
    );
    let k = 45; // z = 36 mm: through the ball's centre
    let p = v.voxel_to_world(251.0, 245.0, k as f64);
    assert!((v.get(251, 245, k) as f64 - phantom_hu([p.x, p.y, p.z])).abs() <= 0.25 + 1e-3);
}

/// RLE Lossless (PS3.5 annex G) of one 16-bit frame: two PackBits segments, high bytes
/// first, written as literal runs only (valid, if not small).
fn rle_frame(pixels: &[u16]) -> Vec<u8> {
    let planes = [
        pixels.iter().map(|p| (p >> 8) as u8).collect::<Vec<u8>>(),
        pixels.iter().map(|p| (p & 0xFF) as u8).collect::<Vec<u8>>(),
    ];
    let segments: Vec<Vec<u8>> = planes
        .iter()
        .map(|plane| {
            let mut seg = Vec::new();
            for run in plane.chunks(128) {
                seg.push((run.len() - 1) as u8);
                seg.extend_from_slice(run);
            }
            if seg.len() % 2 == 1 {
                seg.push(0);
            }
            seg
        })
        .collect();
    let mut header = [0u32; 16];
    header[0] = 2;
    header[1] = 64;
    header[2] = 64 + segments[0].len() as u32;
    let mut out: Vec<u8> = header.iter().flat_map(|v| v.to_le_bytes()).collect();
    for s in &segments {
        out.extend_from_slice(s);
    }
    out
}

#[test]
fn rle_compressed_series_decodes_like_the_uncompressed_one() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.300", 6);
    let files = write_series(&spec, dir.path(), 300);
    let plain = load(dir.path()).unwrap();
    for (k, f) in files.iter().enumerate() {
        let mut obj = slice_object(&spec, k, k + 1);
        let pixels: Vec<u16> = match obj.get(tags::PIXEL_DATA).unwrap().value() {
            dicom_core::value::Value::Primitive(PrimitiveValue::U16(v)) => v.to_vec(),
            _ => unreachable!("written as OW"),
        };
        obj.put(DataElement::new(
            tags::PIXEL_DATA,
            VR::OB,
            PixelFragmentSequence::new(Vec::<u32>::new(), vec![rle_frame(&pixels)]),
        ));
        write_object(obj, uids::RLE_LOSSLESS, f);
    }
    let rle = load(dir.path()).unwrap();
    assert_eq!(rle, plain);
}

#[test]
fn twelve_bit_jpeg_is_refused_naming_file_and_syntax() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.400", 3);
    let files = write_series(&spec, dir.path(), 400);
    // A JPEG Extended stream whose frame header (SOF1) declares 12-bit samples, 20×16.
    let jpeg = vec![
        0xFF, 0xD8, 0xFF, 0xC1, 0x00, 0x0B, 0x0C, 0x00, 0x10, 0x00, 0x14, 0x01, 0x01, 0x11, 0x00,
        0xFF, 0xD9,
    ];
    let mut obj = slice_object(&spec, 2, 1);
    obj.put(DataElement::new(
        tags::BITS_STORED,
        VR::US,
        PrimitiveValue::from(12u16),
    ));
    obj.put(DataElement::new(
        tags::HIGH_BIT,
        VR::US,
        PrimitiveValue::from(11u16),
    ));
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OB,
        PixelFragmentSequence::new(Vec::<u32>::new(), vec![jpeg]),
    ));
    write_object(obj, "1.2.840.10008.1.2.4.51", &files[2]);
    let e = load(dir.path()).unwrap_err();
    match &e {
        VolumeIoError::UnsupportedTransferSyntax {
            path, uid, name, ..
        } => {
            assert_eq!(path, &files[2]);
            assert_eq!(uid, "1.2.840.10008.1.2.4.51");
            assert_eq!(name, "JPEG Extended, 12-bit");
        }
        other => panic!("wrong error {other}"),
    }
}

#[test]
fn implicit_vr_series_reads_like_explicit() {
    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.500", 5);
    let files = write_series(&spec, dir.path(), 500);
    let explicit = load(dir.path()).unwrap();
    for (k, f) in files.iter().enumerate() {
        write_object(
            slice_object(&spec, k, k + 1),
            uids::IMPLICIT_VR_LITTLE_ENDIAN,
            f,
        );
    }
    assert_eq!(load(dir.path()).unwrap(), explicit);
}

#[test]
fn duplicate_positions_and_mixed_geometry_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.600", 5);
    spec.positions[3] = spec.positions[2];
    write_series(&spec, dir.path(), 600);
    let msg = load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("at the same position"), "{msg}");

    let dir = tempfile::tempdir().unwrap();
    let spec = SeriesSpec::axial("1.2.826.0.1.3680043.10.1.601", 5);
    let files = write_series(&spec, dir.path(), 601);
    let mut odd = spec.clone();
    odd.pixel_spacing = [0.9, 0.8];
    write_object(
        slice_object(&odd, 4, 1),
        uids::EXPLICIT_VR_LITTLE_ENDIAN,
        &files[4],
    );
    let msg = load(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("Pixel Spacing differs"), "{msg}");
    assert!(
        msg.contains(&*files[4].file_name().unwrap().to_string_lossy()),
        "{msg}"
    );
}
