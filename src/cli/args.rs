//! The value parsers of every subcommand's flags: numbers, directions, sizes, boxes, tool
//! specs and the small enumerations. Each returns a message clap prints after the flag's
//! name, so a message says what was wrong with the value and what would be accepted, and
//! never names the flag itself (clap does).

use std::path::Path;

use anyhow::bail;
use glam::DVec3;

use crate::toolpath::{Anchor, Direction, Miss, Stock, ToolChange, ToolShape};

/// Largest accepted image side and pixel count: beyond these the maps would not fit in memory
/// on ordinary machines, and a clear refusal beats an allocation failure.
pub const MAX_SIDE: usize = 65_536;
pub const MAX_PIXELS: usize = 1 << 28;

/// The contact slope (degrees) above which `--direction xy` adds a Y pass.
pub const XY_CONTACT_DEG: f64 = 45.0;

/// An image size in pixels (`--size WxH`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSize {
    pub width: usize,
    pub height: usize,
}

/// A parsed `--rough` value.
#[derive(Debug, Clone, PartialEq)]
pub struct RoughSpec {
    pub shape: ToolShape,
    pub stepdown: f64,
    pub allowance: f64,
    pub stepover: Option<f64>,
}

/// A finite number.
pub fn finite(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("`{s}` is not a finite number"))
}

/// A finite number accepted by `ok`, or `want` (what would pass) in the message.
fn number_where(s: &str, ok: impl Fn(f64) -> bool, want: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if ok(v) {
        Ok(v)
    } else {
        Err(format!("`{s}`: {want}"))
    }
}

/// A positive number (feeds, speeds, counts of mm without a unit in the message).
pub fn positive(s: &str) -> Result<f64, String> {
    number_where(s, |v| v > 0.0, "must be a positive number")
}

/// A positive number of mm.
pub fn positive_mm(s: &str) -> Result<f64, String> {
    number_where(s, |v| v > 0.0, "must be a positive number of mm")
}

/// An iso-value: any finite number that fits the volume's `f32` samples.
pub fn iso(s: &str) -> Result<f32, String> {
    number_where(s, |v| v.abs() <= f32::MAX as f64, "is out of range").map(|v| v as f32)
}

pub fn unit_interval(s: &str) -> Result<f64, String> {
    number_where(s, |v| (0.0..=1.0).contains(&v), "must lie in [0, 1]")
}

pub fn theta_max(s: &str) -> Result<f64, String> {
    number_where(
        s,
        |v| v > 0.0 && v < 90.0,
        "must lie strictly between 0 and 90 degrees",
    )
}

pub fn delta_theta_max(s: &str) -> Result<f64, String> {
    number_where(s, |v| v > 0.0 && v <= 180.0, "must lie in (0, 180] degrees")
}

pub fn threads(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "`{s}`: must be a whole number of threads, at least 1"
        )),
    }
}

/// `+x -x +y -y +z -z`, a bare axis (`x` = `+x`), or `a,b,c`, as a unit vector. The grammar
/// lives in the renderer's camera module; here it is only normalised.
pub fn direction(s: &str) -> Result<DVec3, String> {
    crate::render::parse_direction(s).map(DVec3::normalize)
}

/// `WxH`, both sides in 1..=[`MAX_SIDE`] and at most [`MAX_PIXELS`] in all.
pub fn size(s: &str) -> Result<ImageSize, String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}`: expected WxH, e.g. 640x480"))?;
    let side = |t: &str| {
        t.trim()
            .parse::<usize>()
            .ok()
            .filter(|&n| (1..=MAX_SIDE).contains(&n))
            .ok_or_else(|| {
                format!("`{s}`: `{t}` is not a whole number of pixels in 1..={MAX_SIDE}")
            })
    };
    let (width, height) = (side(w)?, side(h)?);
    if width * height > MAX_PIXELS {
        return Err(format!(
            "`{s}`: {} pixels is more than the {MAX_PIXELS} supported",
            width * height
        ));
    }
    Ok(ImageSize { width, height })
}

/// `X,Y,Z` of three positive numbers (machine travel, mm).
pub fn positive_xyz(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 3 {
        return Err(format!("`{s}`: want X,Y,Z"));
    }
    let mut out = [0.0; 3];
    for (o, x) in out.iter_mut().zip(v) {
        *o = positive(x)?;
    }
    Ok(out)
}

/// `X,Y,Z`, or one value for all three axes, each a positive number of mm (voxel spacing).
pub fn spacing(s: &str) -> Result<[f64; 3], String> {
    let values = s
        .split(',')
        .enumerate()
        .map(|(n, p)| {
            number_where(p, |v| v > 0.0, "must be a positive number of mm")
                .map_err(|e| format!("`{s}`: value {}: {e}", n + 1))
        })
        .collect::<Result<Vec<f64>, String>>()?;
    match values[..] {
        [v] => Ok([v; 3]),
        [x, y, z] => Ok([x, y, z]),
        _ => Err(format!(
            "`{s}`: expected X,Y,Z (three values) or one value, got {}",
            values.len()
        )),
    }
}

/// A tool: `flat:D`, `ball:D` or `bull:D,R` (mm).
pub fn tool_shape(s: &str) -> Result<ToolShape, String> {
    s.parse()
        .map_err(|e: crate::toolpath::ToolError| e.to_string())
}

/// `SHAPE[,step=MM][,leave=MM][,stepover=MM]`, with step 2 and leave 0.3 by default.
pub fn rough(s: &str) -> Result<RoughSpec, String> {
    let mut shape = Vec::new();
    let (mut stepdown, mut allowance, mut stepover) = (2.0, 0.3, None);
    for part in s.split(',') {
        match part.split_once('=') {
            None => shape.push(part),
            Some((k, v)) => {
                let num = |v: &str| {
                    number_where(v, |x| x >= 0.0, "is not a number ≥ 0")
                        .map_err(|_| format!("`{k}={v}` is not a number ≥ 0"))
                };
                match k.trim() {
                    "step" => stepdown = num(v)?,
                    "leave" => allowance = num(v)?,
                    "stepover" => stepover = Some(num(v)?),
                    other => {
                        return Err(format!(
                            "unknown key `{other}` (want step=, leave=, stepover=)"
                        ))
                    }
                }
            }
        }
    }
    if stepdown <= 0.0 {
        return Err("step= must be > 0".into());
    }
    if stepover == Some(0.0) {
        return Err("stepover= must be > 0".into());
    }
    Ok(RoughSpec {
        shape: tool_shape(&shape.join(","))?,
        stepdown,
        allowance,
        stepover,
    })
}

/// A box `X0,Y0,Z0:X1,Y1,Z1` (mm).
pub fn stock(s: &str) -> Result<Stock, String> {
    s.parse()
        .map_err(|e: isomill_protocol::AabbError| e.to_string())
}

pub fn raster_direction(s: &str) -> Result<Direction, String> {
    match s.trim().to_ascii_lowercase().as_str() {
        "x" => Ok(Direction::X),
        "y" => Ok(Direction::Y),
        "xy" => Ok(Direction::Both {
            contact_deg: XY_CONTACT_DEG,
        }),
        _ => Err(format!("`{s}`: want x, y or xy")),
    }
}

pub fn anchor(s: &str) -> Result<Anchor, String> {
    match s.trim().to_ascii_lowercase().replace('_', "-").as_str() {
        "centre" | "center" => Ok(Anchor::Centre),
        "lower-left" => Ok(Anchor::LowerLeft),
        "lower-right" => Ok(Anchor::LowerRight),
        "upper-left" => Ok(Anchor::UpperLeft),
        "upper-right" => Ok(Anchor::UpperRight),
        _ => Err(format!(
            "`{s}`: want centre, lower-left, lower-right, upper-left or upper-right"
        )),
    }
}

pub fn miss(s: &str) -> Result<Miss, String> {
    let t = s.trim().to_ascii_lowercase();
    if t == "keep" {
        return Ok(Miss::Keep);
    }
    if t == "floor" {
        return Ok(Miss::Floor(None));
    }
    match t.strip_prefix("floor:") {
        Some(z) => Ok(Miss::Floor(Some(finite(z)?))),
        None => Err(format!("`{s}`: want floor, floor:Z or keep")),
    }
}

pub fn tool_change(s: &str) -> Result<ToolChange, String> {
    match s.trim().to_ascii_lowercase().as_str() {
        "pause" => Ok(ToolChange::Pause),
        "separate" => Ok(ToolChange::Separate),
        _ => Err(format!("`{s}`: want pause or separate")),
    }
}

/// Checks an output path before any work is done: its name ends in one of `exts` (what is
/// written there, `what`, is in that format whatever the name says), and its directory
/// exists. `flag` names the option in the message.
pub fn check_output(flag: &str, path: &Path, exts: &[&str], what: &str) -> anyhow::Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if !exts.iter().any(|e| ext.as_deref() == Some(*e)) {
        let want: Vec<String> = exts.iter().map(|e| format!(".{e}")).collect();
        bail!(
            "{flag} {}: {what} is written there, so the name must end in {}",
            path.display(),
            want.join(" or ")
        );
    }
    if path.is_dir() {
        bail!(
            "{flag} {}: is a directory; name a file in it",
            path.display()
        );
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        bail!(
            "{flag} {}: the directory {} does not exist (create it first)",
            path.display(),
            dir.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions() {
        assert_eq!(direction("+x").unwrap(), DVec3::X);
        assert_eq!(direction("-y").unwrap(), DVec3::NEG_Y);
        assert_eq!(direction("z").unwrap(), DVec3::Z);
        assert_eq!(direction("-Z").unwrap(), DVec3::NEG_Z);
        let v = direction("1, 1, 0").unwrap();
        assert!((v - DVec3::new(1.0, 1.0, 0.0).normalize()).length() < 1e-15);
        assert!(direction("0,0,0").unwrap_err().contains("zero"));
        assert!(direction("1,2").is_err());
        assert!(direction("1,nan,2").unwrap_err().contains("nan"));
        assert!(direction("+w").is_err());
        assert!(direction("").is_err());
    }

    #[test]
    fn sizes() {
        assert_eq!(
            size("640x480").unwrap(),
            ImageSize {
                width: 640,
                height: 480
            }
        );
        assert_eq!(
            size("3X2").unwrap(),
            ImageSize {
                width: 3,
                height: 2
            }
        );
        assert!(size("640").is_err());
        assert!(size("0x10").is_err());
        assert!(size("10x-1").is_err());
        assert!(size("65536x65536").unwrap_err().contains("more than"));
        assert!(size("70000x1").is_err());
    }

    #[test]
    fn numbers() {
        assert_eq!(positive_mm("0.25").unwrap(), 0.25);
        assert!(positive_mm("0").is_err());
        assert!(positive_mm("-1").is_err());
        assert!(positive_mm("inf").is_err());
        assert!(positive("nan").is_err());
        assert!(iso("1e40").is_err());
        assert_eq!(iso("-500").unwrap(), -500.0);
        assert!(threads("0").is_err());
        assert_eq!(threads("4").unwrap(), 4);
        assert!(theta_max("90").is_err());
        assert!(delta_theta_max("0").is_err());
        assert!(unit_interval("1.1").is_err());
        assert_eq!(positive_xyz("300,200,80").unwrap(), [300.0, 200.0, 80.0]);
        assert!(positive_xyz("300,200").is_err());
        assert!(positive_xyz("300,0,80").is_err());
    }

    #[test]
    fn spacing_forms() {
        assert_eq!(spacing("1,1,2.3").unwrap(), [1.0, 1.0, 2.3]);
        assert_eq!(spacing(" 0.5 , 0.5,1 ").unwrap(), [0.5, 0.5, 1.0]);
        assert_eq!(spacing("0.7").unwrap(), [0.7; 3]);
        for bad in ["1,1", "1,x,1", "1,0,1", "1,-2,1", "1,1,inf", "", "1,2,3,4"] {
            assert!(spacing(bad).is_err(), "{bad}");
        }
        assert!(spacing("1,x,1").unwrap_err().contains("value 2"));
    }

    #[test]
    fn output_paths_are_checked_by_name_and_directory() {
        let dir = tempfile::tempdir().unwrap();
        let ok = dir.path().join("d.exr");
        check_output("--out", &ok, &["exr"], "an OpenEXR depth-map").unwrap();
        check_output("--out", Path::new("d.EXR"), &["exr"], "x").unwrap();
        let e = check_output(
            "--out",
            &dir.path().join("d.png"),
            &["exr"],
            "an OpenEXR depth-map",
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("--out ") && e.contains(".exr"), "{e}");
        let e = check_output("--shade", &dir.path().join("no/s.png"), &["png"], "a PNG")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--shade ") && e.contains("does not exist"),
            "{e}"
        );
        let sub = dir.path().join("sub.png");
        std::fs::create_dir(&sub).unwrap();
        let e = check_output("--shade", &sub, &["png"], "a PNG")
            .unwrap_err()
            .to_string();
        assert!(e.contains("is a directory"), "{e}");
    }

    #[test]
    fn rough_specs() {
        let r = rough("bull:6,1,step=1.5,leave=0.2").unwrap();
        assert_eq!(r.shape, ToolShape::Bull { d: 6.0, r: 1.0 });
        assert_eq!((r.stepdown, r.allowance, r.stepover), (1.5, 0.2, None));
        let r = rough("flat:6").unwrap();
        assert_eq!((r.stepdown, r.allowance), (2.0, 0.3));
        assert!(rough("flat:6,step=0").is_err());
        assert!(rough("flat:6,depth=2").unwrap_err().contains("depth"));
        assert!(rough("flat:6,leave=-1").unwrap_err().contains("leave=-1"));
    }
}
