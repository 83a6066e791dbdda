//! Volume files: NRRD and MetaImage round trips, hand-written headers, flips, bad input and
//! corruption.

use std::path::{Path, PathBuf};

use isomill::volume::io::{load, save, VolumeIoError};
use isomill::volume::nrrd::{self, Encoding, SampleType};
use isomill::volume::{metaimage, Volume};
use proptest::prelude::*;

const TYPES: [SampleType; 7] = [
    SampleType::Int8,
    SampleType::Uint8,
    SampleType::Int16,
    SampleType::Uint16,
    SampleType::Int32,
    SampleType::Float32,
    SampleType::Float64,
];

/// Values the type holds exactly (and f32 holds exactly, since volumes are f32).
fn value_in(t: SampleType) -> BoxedStrategy<f32> {
    match t {
        SampleType::Int8 => (-128i32..=127).prop_map(|v| v as f32).boxed(),
        SampleType::Uint8 => (0i32..=255).prop_map(|v| v as f32).boxed(),
        SampleType::Int16 => (-32768i32..=32767).prop_map(|v| v as f32).boxed(),
        SampleType::Uint16 => (0i32..=65535).prop_map(|v| v as f32).boxed(),
        SampleType::Int32 => (-(1i32 << 24)..=(1 << 24)).prop_map(|v| v as f32).boxed(),
        SampleType::Float32 | SampleType::Float64 => any::<u32>()
            .prop_map(f32::from_bits)
            .prop_filter("finite", |v| v.is_finite())
            .boxed(),
    }
}

fn volume_of(t: SampleType) -> impl Strategy<Value = Volume> {
    (
        [1usize..=5, 1usize..=5, 1usize..=5],
        [0.01f64..20.0, 0.01f64..20.0, 0.01f64..20.0],
        [-500.0f64..500.0, -500.0f64..500.0, -500.0f64..500.0],
    )
        .prop_flat_map(move |(dims, spacing, origin)| {
            let n = dims.iter().product::<usize>();
            proptest::collection::vec(value_in(t), n)
                .prop_map(move |data| Volume::new(dims, spacing, origin, data).unwrap())
        })
}

fn any_type() -> impl Strategy<Value = SampleType> {
    (0..TYPES.len()).prop_map(|i| TYPES[i])
}

fn typed_volume() -> impl Strategy<Value = (SampleType, Volume)> {
    any_type().prop_flat_map(|t| (Just(t), volume_of(t)))
}

fn assert_same(a: &Volume, b: &Volume) {
    assert_eq!(a.dims(), b.dims());
    assert_eq!(a.spacing(), b.spacing());
    assert_eq!(a.origin(), b.origin());
    // Bitwise, so -0.0 and 0.0 are told apart too.
    let bits = |v: &Volume| v.data().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(a), bits(b));
}

fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn nrrd_round_trip((t, vol) in typed_volume(), gzip: bool, big: bool, detached: bool) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(if detached { "v.nhdr" } else { "v.nrrd" });
        let o = nrrd::WriteOptions {
            sample: t,
            encoding: if gzip { Encoding::Gzip } else { Encoding::Raw },
            big_endian: big,
        };
        nrrd::write(&p, &vol, o).unwrap();
        assert_same(&nrrd::read(&p).unwrap(), &vol);
        assert_same(&load(&p).unwrap(), &vol);
        // Temp files are renamed away: only the header (and data file) remain.
        let files = std::fs::read_dir(dir.path()).unwrap().count();
        prop_assert_eq!(files, if detached { 2 } else { 1 });
    }

    #[test]
    fn metaimage_round_trip((t, vol) in typed_volume(), compressed: bool, big: bool, detached: bool) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(if detached { "v.mhd" } else { "v.mha" });
        let o = metaimage::WriteOptions { sample: t, compressed, big_endian: big };
        metaimage::write(&p, &vol, o).unwrap();
        assert_same(&metaimage::read(&p).unwrap(), &vol);
        assert_same(&load(&p).unwrap(), &vol);
        let files = std::fs::read_dir(dir.path()).unwrap().count();
        prop_assert_eq!(files, if detached { 2 } else { 1 });
    }

    #[test]
    fn integer_writes_round_and_saturate(
        t in any_type(),
        values in proptest::collection::vec(-3.0e6f32..3.0e6, 1..20),
        mha: bool,
    ) {
        let (lo, hi) = match t {
            SampleType::Int8 => (-128.0, 127.0),
            SampleType::Uint8 => (0.0, 255.0),
            SampleType::Int16 => (-32768.0, 32767.0),
            SampleType::Uint16 => (0.0, 65535.0),
            SampleType::Int32 => (i32::MIN as f32, i32::MAX as f32),
            SampleType::Float32 | SampleType::Float64 => (f32::MIN, f32::MAX),
        };
        let is_int = !matches!(t, SampleType::Float32 | SampleType::Float64);
        let vol = Volume::new([values.len(), 1, 1], [1.0; 3], [0.0; 3], values.clone()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let back = if mha {
            let p = dir.path().join("s.mha");
            metaimage::write(&p, &vol, metaimage::WriteOptions { sample: t, compressed: false, big_endian: false }).unwrap();
            load(&p).unwrap()
        } else {
            let p = dir.path().join("s.nrrd");
            nrrd::write(&p, &vol, nrrd::WriteOptions { sample: t, encoding: Encoding::Raw, big_endian: true }).unwrap();
            load(&p).unwrap()
        };
        for (&v, &b) in values.iter().zip(back.data()) {
            let want = if is_int { v.round().clamp(lo, hi) } else { v };
            prop_assert_eq!(b, want, "written {} as {:?}", v, t);
        }
    }
}

#[test]
fn save_picks_format_by_extension_and_is_lossless() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.37 - 3.1).collect();
    let vol = Volume::new([2, 3, 4], [0.5, 0.7, 1.25], [-1.0, 2.0, 3.5], data).unwrap();
    for name in ["a.nrrd", "b.nhdr", "c.mha", "d.mhd"] {
        let p = dir.path().join(name);
        save(&p, &vol).unwrap();
        assert_same(&load(&p).unwrap(), &vol);
    }
    let head = std::fs::read(dir.path().join("a.nrrd")).unwrap();
    assert!(head.starts_with(b"NRRD0004\n"));
    let head = std::fs::read_to_string(dir.path().join("d.mhd")).unwrap();
    assert!(head.contains("ElementDataFile = d.zraw"), "{head}");
    assert!(matches!(
        save(&dir.path().join("e.vtk"), &vol),
        Err(VolumeIoError::UnknownFormat { .. })
    ));
}

fn le16(values: &[i16]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn zlib(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

#[test]
fn detached_nrrd_headers() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    let samples: Vec<i16> = (0..8).map(|i| i * 100 - 300).collect();
    let want: Vec<f32> = samples.iter().map(|&v| v as f32).collect();

    // Relative data file with a 5-byte preamble skipped.
    let mut raw = b"JUNK!".to_vec();
    raw.extend(le16(&samples));
    write_file(dir.path(), "sub/d.raw", &raw);
    let h = "NRRD0005\n# hand written\ntype: signed short\ndimension: 3\nsizes: 2 2 2\n\
             spacings: 0.5 1 2\nendian: little\nencoding: raw\ndatafile: sub/d.raw\nbyte skip: 5\n";
    let v = load(&write_file(dir.path(), "a.nhdr", h.as_bytes())).unwrap();
    assert_eq!(v.data(), &want[..]);
    assert_eq!(v.spacing(), [0.5, 1.0, 2.0]);
    assert_eq!(v.origin(), [0.0; 3]);

    // byte skip -1: the data are the last bytes of the file.
    let h = h.replace("byte skip: 5", "byte skip: -1");
    assert_eq!(
        load(&write_file(dir.path(), "b.nhdr", h.as_bytes()))
            .unwrap()
            .data(),
        &want[..]
    );

    // Line skip over a text preamble, then big-endian data.
    let mut raw = b"line one\nline two\n".to_vec();
    raw.extend(samples.iter().flat_map(|v| v.to_be_bytes()));
    write_file(dir.path(), "sub/e.raw", &raw);
    let h = "NRRD0004\ntype: int16_t\ndimension: 3\nsizes: 2 2 2\nendian: big\n\
             encoding: raw\ndata file: sub/e.raw\nline skip: 2\n";
    assert_eq!(
        load(&write_file(dir.path(), "c.nhdr", h.as_bytes()))
            .unwrap()
            .data(),
        &want[..]
    );

    // gzip: byte skip counts decompressed bytes.
    let mut plain = vec![7u8; 3];
    plain.extend(le16(&samples));
    write_file(dir.path(), "sub/f.raw.gz", &gzip(&plain));
    let h = "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 2 2\nendian: little\n\
             encoding: gz\ndata file: sub/f.raw.gz\nbyte skip: 3\n";
    assert_eq!(
        load(&write_file(dir.path(), "d.nhdr", h.as_bytes()))
            .unwrap()
            .data(),
        &want[..]
    );
}

#[test]
fn detached_metaimage_headers() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    let samples: Vec<u16> = (0..12).map(|i| i * 1000 + 7).collect();
    let want: Vec<f32> = samples.iter().map(|&v| v as f32).collect();
    let mut raw = vec![0xAA; 16];
    raw.extend(samples.iter().flat_map(|v| v.to_be_bytes()));
    write_file(dir.path(), "sub/img.raw", &raw);
    let h = "ObjectType = Image\nNDims = 3\nDimSize = 3 2 2\nElementType = MET_USHORT\n\
             ElementSize = 1.5 1.5 3\nOrigin = 1 2 3\nElementByteOrderMSB = True\n\
             HeaderSize = 16\nElementDataFile = sub/img.raw\n";
    let v = load(&write_file(dir.path(), "a.mhd", h.as_bytes())).unwrap();
    assert_eq!(v.data(), &want[..]);
    assert_eq!(v.spacing(), [1.5, 1.5, 3.0]);
    assert_eq!(v.origin(), [1.0, 2.0, 3.0]);

    let h = h.replace("HeaderSize = 16", "HeaderSize = -1");
    assert_eq!(
        load(&write_file(dir.path(), "b.mhd", h.as_bytes()))
            .unwrap()
            .data(),
        &want[..]
    );

    // Compressed, with and without CompressedDataSize; ElementSpacing wins over ElementSize.
    let z = zlib(
        &samples
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<_>>(),
    );
    write_file(dir.path(), "sub/img.zraw", &z);
    let h = format!(
        "NDims = 3\nDimSize = 3 2 2\nElementType = MET_USHORT\nElementSpacing = 1 2 3\n\
         ElementSize = 9 9 9\nCompressedData = True\nCompressedDataSize = {}\n\
         BinaryDataByteOrderMSB = False\nElementDataFile = sub/img.zraw\n",
        z.len()
    );
    let v = load(&write_file(dir.path(), "c.mhd", h.as_bytes())).unwrap();
    assert_eq!(v.data(), &want[..]);
    assert_eq!(v.spacing(), [1.0, 2.0, 3.0]);
    let h = h.replace(&format!("CompressedDataSize = {}\n", z.len()), "");
    assert_eq!(
        load(&write_file(dir.path(), "d.mhd", h.as_bytes()))
            .unwrap()
            .data(),
        &want[..]
    );
}

/// Sizes 3 2 2, value = original linear index; axis 0 runs towards -x with 2 mm steps, axis 2
/// towards -z with 3 mm steps. Every voxel must keep its world position after loading.
fn check_flipped(v: &Volume) {
    assert_eq!(v.dims(), [3, 2, 2]);
    assert_eq!(v.spacing(), [2.0, 1.0, 3.0]);
    assert_eq!(v.origin(), [10.0 - 4.0, 5.0, 0.0 - 3.0]);
    for k in 0..2 {
        for j in 0..2 {
            for i in 0..3 {
                let original = (i + 3 * (j + 2 * k)) as f32;
                let world =
                    glam::DVec3::new(10.0 - 2.0 * i as f64, 5.0 + j as f64, -3.0 * k as f64);
                let at = v.world_to_voxel(world);
                let idx = [at.x.round(), at.y.round(), at.z.round()];
                assert!((at - glam::DVec3::from_array(idx)).length() < 1e-9);
                let got = v.get(idx[0] as usize, idx[1] as usize, idx[2] as usize);
                assert_eq!(got, original, "voxel {i},{j},{k} at world {world}");
            }
        }
    }
}

#[test]
fn negative_directions_are_flipped_into_place() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<u8> = (0..12).collect();
    let mut f = b"NRRD0004\ntype: uchar\ndimension: 3\nspace: left-posterior-superior\n\
                  sizes: 3 2 2\nspace directions: (-2,0,0) (0,1,0) (0,0,-3)\n\
                  kinds: domain domain domain\nencoding: raw\nspace origin: (10,5,0)\n\n"
        .to_vec();
    f.extend(&data);
    check_flipped(&load(&write_file(dir.path(), "f.nrrd", &f)).unwrap());

    let mut f = b"ObjectType = Image\nNDims = 3\nBinaryData = True\n\
                  TransformMatrix = -1 0 0 0 1 0 0 0 -1\nOffset = 10 5 0\n\
                  ElementSpacing = 2 1 3\nDimSize = 3 2 2\nElementType = MET_UCHAR\n\
                  ElementDataFile = LOCAL\n"
        .to_vec();
    f.extend(&data);
    check_flipped(&load(&write_file(dir.path(), "f.mha", &f)).unwrap());
}

/// What a bad file must produce.
enum Want {
    Field(&'static str),
    Header(usize),
    Data,
    Invalid,
    Io,
    /// Over the voxel cap, refused before reading: the field holding the sizes.
    TooLarge(&'static str),
}

fn check_error(path: &Path, err: VolumeIoError, want: &Want) {
    let shown = err.to_string();
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    match (&err, want) {
        (VolumeIoError::Field { field, .. }, Want::Field(f)) => {
            assert_eq!(field, f, "{shown}");
            assert!(shown.contains(f), "{shown}");
        }
        (VolumeIoError::Header { line, .. }, Want::Header(l)) => assert_eq!(line, l, "{shown}"),
        (VolumeIoError::TooLarge { field, .. }, Want::TooLarge(f)) => {
            assert_eq!(field, f, "{shown}");
            assert!(shown.contains("voxels") && shown.contains("cap"), "{shown}");
        }
        (VolumeIoError::Data { .. }, Want::Data)
        | (VolumeIoError::Invalid { .. }, Want::Invalid)
        | (VolumeIoError::Io { .. }, Want::Io) => {}
        _ => panic!("{name}: unexpected error {err:?}"),
    }
    assert!(
        shown.contains(&name) || matches!(want, Want::Data | Want::Io),
        "error does not name the file: {shown}"
    );
}

const NRRD_OK: &str = "NRRD0004\ntype: int16\ndimension: 3\nsizes: 2 2 1\nendian: little\n\
                       encoding: raw\nspacings: 1 1 1\n";

#[test]
fn bad_nrrd_files_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let four = le16(&[1, 2, 3, 4]);
    let cases: Vec<(&str, String, Vec<u8>, Want)> = vec![
        ("ok", NRRD_OK.into(), four.clone(), Want::Invalid), // replaced below
        ("truncated", NRRD_OK.into(), four[..7].to_vec(), Want::Data),
        (
            "excess",
            NRRD_OK.into(),
            [four.clone(), vec![0]].concat(),
            Want::Data,
        ),
        (
            "type",
            NRRD_OK.replace("int16", "half"),
            four.clone(),
            Want::Field("type"),
        ),
        (
            "block",
            NRRD_OK.replace("int16", "block"),
            four.clone(),
            Want::Field("type"),
        ),
        (
            "encoding",
            NRRD_OK.replace("raw", "zstd"),
            four.clone(),
            Want::Field("encoding"),
        ),
        (
            "bzip2",
            NRRD_OK.replace("raw", "bzip2"),
            four.clone(),
            Want::Field("encoding"),
        ),
        (
            "dim4",
            NRRD_OK.replace("dimension: 3", "dimension: 4"),
            four.clone(),
            Want::Field("dimension"),
        ),
        (
            "zero spacing",
            NRRD_OK.replace("spacings: 1 1 1", "spacings: 1 0 1"),
            four.clone(),
            Want::Field("spacings"),
        ),
        (
            "neg spacing",
            NRRD_OK.replace("spacings: 1 1 1", "spacings: 1 1 -2"),
            four.clone(),
            Want::Field("spacings"),
        ),
        (
            "no sizes",
            NRRD_OK.replace("sizes: 2 2 1\n", ""),
            four.clone(),
            Want::Field("sizes"),
        ),
        (
            "zero size",
            NRRD_OK.replace("sizes: 2 2 1", "sizes: 2 0 1"),
            four.clone(),
            Want::Field("sizes"),
        ),
        (
            "no type",
            NRRD_OK.replace("type: int16\n", ""),
            four.clone(),
            Want::Field("type"),
        ),
        (
            "no endian",
            NRRD_OK.replace("endian: little\n", ""),
            four.clone(),
            Want::Field("endian"),
        ),
        (
            "bad endian",
            NRRD_OK.replace("little", "middle"),
            four.clone(),
            Want::Field("endian"),
        ),
        (
            "oblique",
            NRRD_OK.replace(
                "spacings: 1 1 1",
                "space directions: (1,0.5,0) (0,1,0) (0,0,1)",
            ),
            four.clone(),
            Want::Field("space directions"),
        ),
        (
            "swap",
            NRRD_OK.replace(
                "spacings: 1 1 1",
                "space directions: (0,1,0) (1,0,0) (0,0,1)",
            ),
            four.clone(),
            Want::Field("space directions"),
        ),
        (
            "none axis",
            NRRD_OK.replace("spacings: 1 1 1", "space directions: none (0,1,0) (0,0,1)"),
            four.clone(),
            Want::Field("space directions"),
        ),
        (
            "origin",
            format!("{NRRD_OK}space origin: (1,2)\n"),
            four.clone(),
            Want::Field("space origin"),
        ),
        (
            "space",
            format!("{NRRD_OK}space: right-anterior-superior-time\n"),
            four.clone(),
            Want::Field("space"),
        ),
        (
            "list",
            format!("{NRRD_OK}data file: LIST\n"),
            four.clone(),
            Want::Field("data file"),
        ),
        (
            "skip",
            format!("{NRRD_OK}byte skip: -3\n"),
            four.clone(),
            Want::Field("byte skip"),
        ),
        (
            "magic",
            NRRD_OK.replace("NRRD0004", "NRRD0009"),
            four.clone(),
            Want::Header(1),
        ),
        (
            "syntax",
            NRRD_OK.replace("encoding: raw", "encoding raw"),
            four.clone(),
            Want::Header(6),
        ),
        (
            "twice",
            format!("{NRRD_OK}sizes: 1 1 1\n"),
            four.clone(),
            Want::Header(8),
        ),
        (
            "missing data file",
            format!("{NRRD_OK}data file: nowhere.raw\n"),
            vec![],
            Want::Io,
        ),
        (
            "huge",
            NRRD_OK.replace("2 2 1", "100000 100000 100000"),
            four.clone(),
            Want::TooLarge("sizes"),
        ),
        (
            "overflow",
            NRRD_OK.replace("2 2 1", "4294967296 4294967296 4294967296"),
            four.clone(),
            Want::TooLarge("sizes"),
        ),
        (
            "huge gzip",
            NRRD_OK
                .replace("2 2 1", "100000 100000 100000")
                .replace("raw", "gzip"),
            gzip(&four),
            Want::TooLarge("sizes"),
        ),
        (
            "gzip excess",
            NRRD_OK.replace("raw", "gzip"),
            gzip(&[four.clone(), vec![0]].concat()),
            Want::Data,
        ),
        (
            "gzip short",
            NRRD_OK.replace("raw", "gzip"),
            gzip(&four[..6]),
            Want::Data,
        ),
        (
            "gzip corrupt",
            NRRD_OK.replace("raw", "gzip"),
            b"\x1f\x8b\x08\x00garbage-garbage".to_vec(),
            Want::Data,
        ),
        (
            "gzip skip -1",
            format!("{}byte skip: -1\n", NRRD_OK.replace("raw", "gzip")),
            gzip(&four),
            Want::Field("byte skip"),
        ),
        (
            "nan",
            NRRD_OK.replace("int16", "float").replace("2 2 1", "1 1 1"),
            f32::NAN.to_le_bytes().to_vec(),
            Want::Invalid,
        ),
        (
            "inf",
            NRRD_OK.replace("int16", "double").replace("2 2 1", "1 1 1"),
            1e300f64.to_le_bytes().to_vec(),
            Want::Invalid,
        ),
    ];
    for (i, (label, header, data, want)) in cases.into_iter().enumerate() {
        let mut bytes = header.clone().into_bytes();
        bytes.push(b'\n');
        bytes.extend(&data);
        let p = write_file(dir.path(), &format!("case{i}.nrrd"), &bytes);
        let result = load(&p);
        if label == "ok" {
            assert_eq!(result.unwrap().data(), &[1.0, 2.0, 3.0, 4.0]);
            continue;
        }
        match result {
            Ok(v) => panic!("{label}: accepted {v:?}"),
            Err(e) => check_error(&p, e, &want),
        }
    }
}

const MHA_OK: &str = "ObjectType = Image\nNDims = 3\nDimSize = 2 2 1\nElementType = MET_SHORT\n\
                      ElementSpacing = 1 1 1\nBinaryDataByteOrderMSB = False\n";

#[test]
fn bad_metaimage_files_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let four = le16(&[1, 2, 3, 4]);
    let local = "ElementDataFile = LOCAL\n";
    let cases: Vec<(&str, String, Vec<u8>, Want)> = vec![
        (
            "ok",
            format!("{MHA_OK}{local}"),
            four.clone(),
            Want::Invalid,
        ),
        (
            "truncated",
            format!("{MHA_OK}{local}"),
            four[..5].to_vec(),
            Want::Data,
        ),
        (
            "excess",
            format!("{MHA_OK}{local}"),
            [four.clone(), vec![1, 2]].concat(),
            Want::Data,
        ),
        (
            "type",
            format!("{}{local}", MHA_OK.replace("MET_SHORT", "MET_HALF")),
            four.clone(),
            Want::Field("ElementType"),
        ),
        (
            "ndims",
            format!("{}{local}", MHA_OK.replace("NDims = 3", "NDims = 2")),
            four.clone(),
            Want::Field("NDims"),
        ),
        (
            "no ndims",
            format!("{}{local}", MHA_OK.replace("NDims = 3\n", "")),
            four.clone(),
            Want::Field("NDims"),
        ),
        (
            "no dimsize",
            format!("{}{local}", MHA_OK.replace("DimSize = 2 2 1\n", "")),
            four.clone(),
            Want::Field("DimSize"),
        ),
        (
            "channels",
            format!("{MHA_OK}ElementNumberOfChannels = 3\n{local}"),
            four.clone(),
            Want::Field("ElementNumberOfChannels"),
        ),
        (
            "zero spacing",
            format!(
                "{}{local}",
                MHA_OK.replace("ElementSpacing = 1 1 1", "ElementSpacing = 1 1 0")
            ),
            four.clone(),
            Want::Field("ElementSpacing"),
        ),
        (
            "neg spacing",
            format!(
                "{}{local}",
                MHA_OK.replace("ElementSpacing = 1 1 1", "ElementSpacing = -1 1 1")
            ),
            four.clone(),
            Want::Field("ElementSpacing"),
        ),
        (
            "short spacing",
            format!(
                "{}{local}",
                MHA_OK.replace("ElementSpacing = 1 1 1", "ElementSpacing = 1 1")
            ),
            four.clone(),
            Want::Field("ElementSpacing"),
        ),
        (
            "rotated",
            format!("{MHA_OK}TransformMatrix = 0.8 0.6 0 -0.6 0.8 0 0 0 1\n{local}"),
            four.clone(),
            Want::Field("TransformMatrix"),
        ),
        (
            "swap",
            format!("{MHA_OK}Rotation = 0 1 0 1 0 0 0 0 1\n{local}"),
            four.clone(),
            Want::Field("Rotation"),
        ),
        (
            "scaled",
            format!("{MHA_OK}Orientation = 2 0 0 0 1 0 0 0 1\n{local}"),
            four.clone(),
            Want::Field("Orientation"),
        ),
        (
            "origin",
            format!("{MHA_OK}Offset = 1 2 x\n{local}"),
            four.clone(),
            Want::Field("Offset"),
        ),
        (
            "msb",
            format!("{}{local}", MHA_OK.replace("MSB = False", "MSB = Maybe")),
            four.clone(),
            Want::Field("BinaryDataByteOrderMSB"),
        ),
        (
            "ascii",
            format!("{MHA_OK}BinaryData = False\n{local}"),
            four.clone(),
            Want::Field("BinaryData"),
        ),
        (
            "object",
            format!("{}{local}", MHA_OK.replace("= Image", "= Mesh")),
            four.clone(),
            Want::Field("ObjectType"),
        ),
        (
            "no data file",
            MHA_OK.into(),
            vec![],
            Want::Field("ElementDataFile"),
        ),
        (
            "list",
            format!("{MHA_OK}ElementDataFile = LIST\n"),
            vec![],
            Want::Field("ElementDataFile"),
        ),
        (
            "missing file",
            format!("{MHA_OK}ElementDataFile = gone.raw\n"),
            vec![],
            Want::Io,
        ),
        (
            "syntax",
            format!("{MHA_OK}NoEquals\n{local}"),
            four.clone(),
            Want::Header(7),
        ),
        (
            "twice",
            format!("{MHA_OK}NDims = 3\n{local}"),
            four.clone(),
            Want::Header(7),
        ),
        (
            "huge",
            format!("{}{local}", MHA_OK.replace("2 2 1", "100000 100000 100000")),
            four.clone(),
            Want::TooLarge("DimSize"),
        ),
        (
            "huge zlib",
            format!(
                "{}CompressedData = True\n{local}",
                MHA_OK.replace("2 2 1", "100000 100000 100000")
            ),
            zlib(&four),
            Want::TooLarge("DimSize"),
        ),
        (
            "zlib excess",
            format!("{MHA_OK}CompressedData = True\n{local}"),
            zlib(&[four.clone(), vec![9]].concat()),
            Want::Data,
        ),
        (
            "zlib size",
            format!("{MHA_OK}CompressedData = True\nCompressedDataSize = 999\n{local}"),
            zlib(&four),
            Want::Data,
        ),
        (
            "zlib corrupt",
            format!("{MHA_OK}CompressedData = True\n{local}"),
            b"\x78\x9cnot deflate at all".to_vec(),
            Want::Data,
        ),
        (
            "nan",
            format!(
                "{}{local}",
                MHA_OK
                    .replace("MET_SHORT", "MET_FLOAT")
                    .replace("2 2 1", "1 1 1")
            ),
            f32::INFINITY.to_le_bytes().to_vec(),
            Want::Invalid,
        ),
    ];
    for (i, (label, header, data, want)) in cases.into_iter().enumerate() {
        let mut bytes = header.into_bytes();
        bytes.extend(&data);
        let p = write_file(dir.path(), &format!("case{i}.mha"), &bytes);
        let result = load(&p);
        if label == "ok" {
            assert_eq!(result.unwrap().data(), &[1.0, 2.0, 3.0, 4.0]);
            continue;
        }
        match result {
            Ok(v) => panic!("{label}: accepted {v:?}"),
            Err(e) => check_error(&p, e, &want),
        }
    }
}

#[test]
fn data_errors_name_the_data_file() {
    let dir = tempfile::tempdir().unwrap();
    write_file(dir.path(), "short.raw", &[1, 2, 3]);
    let h = format!("{NRRD_OK}data file: short.raw\n");
    let p = write_file(dir.path(), "s.nhdr", h.as_bytes());
    let e = load(&p).unwrap_err().to_string();
    assert!(e.contains("short.raw") && e.contains("truncated"), "{e}");
}

/// A valid small file of either format as bytes, for the corruption test.
fn valid_bytes(t: SampleType, compressed: bool, big: bool, mha: bool, vol: &Volume) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join(if mha { "x.mha" } else { "x.nrrd" });
    if mha {
        metaimage::write(
            &p,
            vol,
            metaimage::WriteOptions {
                sample: t,
                compressed,
                big_endian: big,
            },
        )
        .unwrap();
    } else {
        let encoding = if compressed {
            Encoding::Gzip
        } else {
            Encoding::Raw
        };
        nrrd::write(
            &p,
            vol,
            nrrd::WriteOptions {
                sample: t,
                encoding,
                big_endian: big,
            },
        )
        .unwrap();
    }
    std::fs::read(p).unwrap()
}

#[derive(Debug, Clone)]
enum Damage {
    /// Overwrite the byte at this fraction of the header with this byte.
    Header(f64, u8),
    /// Overwrite the byte at this fraction of the whole file.
    Anywhere(f64, u8),
    /// Put a digit into the header (aims at sizes and skips).
    Digit(f64, u8),
    /// Cut the file at this fraction of its length.
    Truncate(f64),
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        (0.0f64..1.0, any::<u8>()).prop_map(|(f, b)| Damage::Header(f, b)),
        (0.0f64..1.0, any::<u8>()).prop_map(|(f, b)| Damage::Anywhere(f, b)),
        (0.0f64..1.0, b'0'..=b'9').prop_map(|(f, b)| Damage::Digit(f, b)),
        (0.0f64..1.0).prop_map(Damage::Truncate),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn corruption_never_panics(
        (t, vol) in typed_volume(),
        compressed: bool,
        big: bool,
        mha: bool,
        damages in proptest::collection::vec(damage(), 1..6),
    ) {
        let mut bytes = valid_bytes(t, compressed, big, mha, &vol);
        let header_len = if mha {
            bytes.windows(6).position(|w| w == b"LOCAL\n").unwrap() + 6
        } else {
            bytes.windows(2).position(|w| w == b"\n\n").unwrap() + 2
        };
        for d in damages {
            let at = |f: f64, n: usize| ((f * n as f64) as usize).min(n.saturating_sub(1));
            match d {
                Damage::Header(f, b) | Damage::Digit(f, b) => {
                    let i = at(f, header_len.min(bytes.len()));
                    if i < bytes.len() { bytes[i] = b; }
                }
                Damage::Anywhere(f, b) => {
                    let i = at(f, bytes.len());
                    if i < bytes.len() { bytes[i] = b; }
                }
                Damage::Truncate(f) => bytes.truncate(at(f, bytes.len())),
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let p = write_file(dir.path(), if mha { "x.mha" } else { "x.nrrd" }, &bytes);
        // Ok or Err are both fine; a panic (or an absurd allocation aborting) fails the test.
        match load(&p) {
            Ok(v) => prop_assert_eq!(v.len(), v.dims().iter().product::<usize>()),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }
}
