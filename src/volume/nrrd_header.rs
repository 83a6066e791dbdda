//! NRRD header text: parsing the `field: description` lines and interpreting the fields
//! that give the volume's geometry, type and encoding.

use std::collections::HashMap;
use std::path::Path;

use super::io::{field_err, header_err, VolumeIoError};
use super::limits::LoadOptions;
use super::orient;
use super::rawdata::{self, Compression, Scalar};

/// Headers longer than this are refused (real ones are a few hundred bytes).
pub(super) const HEADER_LIMIT: u64 = 1 << 20;

/// One `field: description` line.
pub(super) struct Field {
    pub value: String,
    pub line: usize,
}

pub(super) struct Header {
    pub fields: HashMap<String, Field>,
    /// Byte offset just past the blank line that ends the header, if there is one.
    pub data_offset: Option<u64>,
}

/// Field names have a few historical spellings; map them to one.
fn canonical(name: &str) -> String {
    let lower = name.trim().to_ascii_lowercase();
    match lower.as_str() {
        "datafile" => "data file".into(),
        "byteskip" => "byte skip".into(),
        "lineskip" => "line skip".into(),
        "centerings" => "centers".into(),
        _ => lower,
    }
}

pub(super) fn parse_header(path: &Path, buf: &[u8], eof: bool) -> Result<Header, VolumeIoError> {
    let mut it = rawdata::lines(buf, eof).enumerate();
    let magic = it
        .next()
        .map(|(_, (l, _))| String::from_utf8_lossy(l).into_owned())
        .unwrap_or_default();
    let version_ok = magic
        .strip_prefix("NRRD000")
        .is_some_and(|v| matches!(v, "1" | "2" | "3" | "4" | "5"))
        || magic == "NRRD00.01";
    if !version_ok {
        let shown: String = magic.chars().take(40).collect();
        return Err(header_err(
            path,
            1,
            format!("not a NRRD file: expected magic NRRD0001..NRRD0005, found `{shown}`"),
        ));
    }
    let mut fields: HashMap<String, Field> = HashMap::new();
    let mut data_offset = None;
    for (index, (raw, end)) in it {
        let line = index + 1;
        if raw.is_empty() {
            data_offset = Some(end as u64);
            break;
        }
        let text = std::str::from_utf8(raw)
            .map_err(|_| header_err(path, line, "header line is not text (UTF-8)"))?;
        if text.starts_with('#') {
            continue;
        }
        // `key:=value` pairs carry no geometry; a `:=` inside a field's value does not count.
        if text.find(":=").is_some_and(|kv| !text[..kv].contains(": ")) {
            continue;
        }
        let Some(colon) = text.find(':') else {
            return Err(header_err(
                path,
                line,
                format!("expected `field: value`, found `{}`", shorten(text)),
            ));
        };
        let name = canonical(&text[..colon]);
        let value = text[colon + 1..].trim().to_string();
        if let Some(first) = fields.get(&name) {
            return Err(header_err(
                path,
                line,
                format!("field `{name}` given twice (first on line {})", first.line),
            ));
        }
        fields.insert(name, Field { value, line });
    }
    if data_offset.is_none() && !eof {
        return Err(header_err(
            path,
            1,
            format!("no blank line ends the header within its first {HEADER_LIMIT} bytes"),
        ));
    }
    Ok(Header {
        fields,
        data_offset,
    })
}

pub(super) fn shorten(s: &str) -> String {
    if s.chars().count() > 60 {
        format!("{}…", s.chars().take(60).collect::<String>())
    } else {
        s.to_string()
    }
}

/// The NRRD type names (the spec allows many spellings of each C type).
fn parse_type(desc: &str) -> Option<Scalar> {
    let norm = desc
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
        .to_ascii_lowercase();
    Some(match norm.as_str() {
        "signed char" | "int8" | "int8_t" => Scalar::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => Scalar::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            Scalar::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => Scalar::U16,
        "int" | "signed int" | "int32" | "int32_t" => Scalar::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => Scalar::U32,
        "longlong"
        | "long long"
        | "long long int"
        | "signed long long"
        | "signed long long int"
        | "int64"
        | "int64_t" => Scalar::I64,
        "ulonglong" | "unsigned long long" | "unsigned long long int" | "uint64" | "uint64_t" => {
            Scalar::U64
        }
        "float" => Scalar::F32,
        "double" => Scalar::F64,
        _ => return None,
    })
}

/// Parses `(a,b,c) (d,e,f) none …`: each entry a 3-vector or `none`.
fn parse_vectors(desc: &str) -> Result<Vec<Option<[f64; 3]>>, String> {
    let mut out = Vec::new();
    let mut rest = desc.trim_start();
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix("none") {
            out.push(None);
            rest = after.trim_start();
            continue;
        }
        let Some(inner) = rest.strip_prefix('(') else {
            return Err(format!(
                "expected `(x,y,z)` or `none`, found `{}`",
                shorten(rest)
            ));
        };
        let Some(close) = inner.find(')') else {
            return Err("a vector has no closing `)`".into());
        };
        let comps: Vec<&str> = inner[..close].split(',').map(str::trim).collect();
        if comps.len() != 3 {
            return Err(format!(
                "vector `({})` has {} components, 3 expected",
                &inner[..close],
                comps.len()
            ));
        }
        let mut v = [0.0; 3];
        for (slot, c) in v.iter_mut().zip(&comps) {
            *slot = c
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("`{c}` is not a finite number"))?;
        }
        out.push(Some(v));
        rest = inner[close + 1..].trim_start();
    }
    Ok(out)
}

/// Space names of the spec that describe three spatial axes.
const SPACES_3D: [&str; 9] = [
    "right-anterior-superior",
    "ras",
    "left-anterior-superior",
    "las",
    "left-posterior-superior",
    "lps",
    "scanner-xyz",
    "3d-right-handed",
    "3d-left-handed",
];

/// What the header says about the samples and where they sit in the world.
pub(super) struct Geometry {
    pub dims: [usize; 3],
    pub scalar: Scalar,
    pub compression: Compression,
    pub big_endian: bool,
    pub spacing: [f64; 3],
    pub flip: [bool; 3],
    pub origin: [f64; 3],
}

/// Reads and parses the header of `path` (a `.nrrd` or `.nhdr`).
pub(super) fn read_header(path: &Path, opts: &LoadOptions<'_>) -> Result<Header, VolumeIoError> {
    let prefix = rawdata::read_prefix(path, HEADER_LIMIT + 1, opts)?;
    let eof = prefix.len() as u64 <= HEADER_LIMIT;
    parse_header(path, &prefix, eof)
}

/// Interprets the fields every 3-D scalar NRRD needs; the data location is left to the caller.
pub(super) fn geometry(path: &Path, header: &Header) -> Result<Geometry, VolumeIoError> {
    let get = |name: &str| header.fields.get(name);
    let need = |name: &str| {
        get(name).ok_or_else(|| field_err(path, name, None, "required field is missing"))
    };

    let f = need("dimension")?;
    match f.value.parse::<i64>() {
        Ok(3) => {}
        Ok(n) => {
            return Err(field_err(
                path,
                "dimension",
                Some(f.line),
                format!("only 3-D volumes are supported, this file has dimension {n}"),
            ))
        }
        Err(_) => {
            return Err(field_err(
                path,
                "dimension",
                Some(f.line),
                format!("`{}` is not an integer", shorten(&f.value)),
            ))
        }
    }

    let f = need("type")?;
    let scalar = match f.value.to_ascii_lowercase().as_str() {
        "block" => {
            return Err(field_err(
                path,
                "type",
                Some(f.line),
                "type `block` is not a scalar volume",
            ))
        }
        _ => parse_type(&f.value).ok_or_else(|| {
            field_err(
                path,
                "type",
                Some(f.line),
                format!("unknown type `{}`", shorten(&f.value)),
            )
        })?,
    };

    let f = need("sizes")?;
    let dims = parse_sizes(&f.value).map_err(|m| field_err(path, "sizes", Some(f.line), m))?;

    let f = need("encoding")?;
    let compression = match f.value.to_ascii_lowercase().as_str() {
        "raw" => Compression::None,
        "gzip" | "gz" => Compression::Gzip,
        e @ ("txt" | "text" | "ascii" | "hex" | "bzip2" | "bz2") => {
            return Err(field_err(
                path,
                "encoding",
                Some(f.line),
                format!("encoding `{e}` is not supported (only raw and gzip)"),
            ))
        }
        _ => {
            return Err(field_err(
                path,
                "encoding",
                Some(f.line),
                format!("unknown encoding `{}`", shorten(&f.value)),
            ))
        }
    };

    let big_endian = match get("endian") {
        Some(f) => match f.value.to_ascii_lowercase().as_str() {
            "little" => false,
            "big" => true,
            _ => {
                return Err(field_err(
                    path,
                    "endian",
                    Some(f.line),
                    format!("`{}` is neither `little` nor `big`", shorten(&f.value)),
                ))
            }
        },
        None if scalar.size() > 1 => {
            return Err(field_err(
                path,
                "endian",
                None,
                "required field is missing (the type has more than one byte)",
            ))
        }
        None => false,
    };

    if let Some(f) = get("space") {
        let name = f.value.to_ascii_lowercase();
        if !SPACES_3D.contains(&name.as_str()) {
            return Err(field_err(
                path,
                "space",
                Some(f.line),
                format!(
                    "space `{}` is not a 3-D space (expected e.g. left-posterior-superior)",
                    shorten(&f.value)
                ),
            ));
        }
    }
    if let Some(f) = get("space dimension") {
        if f.value.trim() != "3" {
            return Err(field_err(
                path,
                "space dimension",
                Some(f.line),
                format!("space dimension `{}` is not 3", shorten(&f.value)),
            ));
        }
    }

    if let Some(f) = get("kinds") {
        for (axis, kind) in f.value.split_whitespace().enumerate() {
            // Spatial (or time) axes only: anything else is a channel of a non-scalar image.
            let k = kind.to_ascii_lowercase();
            if !matches!(k.as_str(), "domain" | "space" | "time" | "???" | "none") {
                return Err(field_err(
                    path,
                    "kinds",
                    Some(f.line),
                    format!("axis {axis} has kind `{kind}`: only scalar volumes with three domain axes are supported"),
                ));
            }
        }
    }
    let (spacing, flip) = if let Some(f) = get("space directions") {
        let err = |m: String| field_err(path, "space directions", Some(f.line), m);
        let vs = parse_vectors(&f.value).map_err(err)?;
        if vs.len() != 3 {
            return Err(err(format!("{} entries, 3 expected", vs.len())));
        }
        let mut m = [[0.0; 3]; 3];
        for (axis, v) in vs.iter().enumerate() {
            m[axis] = v.ok_or_else(|| {
                err(format!(
                    "axis {axis} is `none`: all three axes must be spatial"
                ))
            })?;
        }
        orient::axis_aligned(m).map_err(err)?
    } else if let Some(f) = get("spacings") {
        let s =
            parse_spacings(&f.value).map_err(|m| field_err(path, "spacings", Some(f.line), m))?;
        (s, [false; 3])
    } else {
        tracing::warn!(path = %path.display(), "no `space directions` or `spacings`: assuming 1 mm voxels");
        ([1.0; 3], [false; 3])
    };

    let origin = match get("space origin") {
        Some(f) => {
            let err = |m: String| field_err(path, "space origin", Some(f.line), m);
            match parse_vectors(&f.value).map_err(err)?.as_slice() {
                [Some(v)] => *v,
                _ => return Err(err("expected one vector `(x,y,z)`".into())),
            }
        }
        None => [0.0; 3],
    };

    Ok(Geometry {
        dims,
        scalar,
        compression,
        big_endian,
        spacing,
        flip,
        origin,
    })
}

fn parse_sizes(desc: &str) -> Result<[usize; 3], String> {
    let parts: Vec<&str> = desc.split_whitespace().collect();
    if parts.len() != 3 {
        return Err(format!("{} sizes, 3 expected", parts.len()));
    }
    let mut dims = [0; 3];
    for (axis, (d, p)) in dims.iter_mut().zip(&parts).enumerate() {
        *d = p
            .parse::<usize>()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| format!("size `{p}` of axis {axis} is not a positive integer"))?;
    }
    Ok(dims)
}

fn parse_spacings(desc: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = desc.split_whitespace().collect();
    if parts.len() != 3 {
        return Err(format!("{} spacings, 3 expected", parts.len()));
    }
    let mut s = [0.0; 3];
    for (axis, (v, p)) in s.iter_mut().zip(&parts).enumerate() {
        let x: f64 = p
            .parse()
            .map_err(|_| format!("spacing `{p}` of axis {axis} is not a number"))?;
        if !(x.is_finite() && x > 0.0) {
            return Err(format!(
                "spacing {p} of axis {axis} must be finite and positive"
            ));
        }
        *v = x;
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_spellings() {
        for (s, t) in [
            ("short", Scalar::I16),
            ("signed  short int", Scalar::I16),
            ("int16_t", Scalar::I16),
            ("ushort", Scalar::U16),
            ("UCHAR", Scalar::U8),
            ("signed char", Scalar::I8),
            ("float", Scalar::F32),
            ("double", Scalar::F64),
            ("unsigned long long int", Scalar::U64),
            ("int", Scalar::I32),
        ] {
            assert_eq!(parse_type(s), Some(t), "{s}");
        }
        assert_eq!(parse_type("char"), None);
        assert_eq!(parse_type("half"), None);
    }

    #[test]
    fn vectors() {
        let v = parse_vectors("(1, 0,0) none (0,0,-2.5e0)").unwrap();
        assert_eq!(v, vec![Some([1.0, 0.0, 0.0]), None, Some([0.0, 0.0, -2.5])]);
        assert!(parse_vectors("(1,0) (0,1,0)").is_err());
        assert!(parse_vectors("(1,0,nan)").is_err());
        assert!(parse_vectors("1,0,0").is_err());
    }

    #[test]
    fn header_lines_and_comments() {
        let text = b"NRRD0004\n# c\ntype: short\nk:a:=v:w\nsizes: 1 2 3\ncontent: a:=b\n\nDATA";
        let h = parse_header(Path::new("x.nrrd"), text, true).unwrap();
        assert_eq!(h.fields["type"].value, "short");
        assert_eq!(h.fields["sizes"].line, 5);
        assert_eq!(h.data_offset, Some(text.len() as u64 - 4));
        assert!(!h.fields.contains_key("k"));
        assert_eq!(h.fields["content"].value, "a:=b");
        let e = parse_header(Path::new("x.nrrd"), b"NRRD0004\ntype short\n\n", true);
        assert!(matches!(e, Err(VolumeIoError::Header { line: 2, .. })));
    }
}
