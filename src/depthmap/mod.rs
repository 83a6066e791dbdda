//! The depth-map: the contract between rendering, shading, toolpaths and users.
//!
//! # Frame
//! The image plane is spanned by two orthonormal world vectors, `right` (along a row, column
//! index `c` growing) and `down` (along a column, row index `r` growing), with
//! `right × down = view`, the unit ray direction. `origin` is the world position of the centre
//! of pixel (0, 0), the top-left one, on the image plane, and `pixel_size` (mm) is the spacing
//! of pixel centres along both axes. Every ray is parallel to `view` (orthographic camera), so
//! the surface point seen by pixel (c, r) is
//!
//! ```text
//! world = origin + c·ps·right + r·ps·down + Z·view
//! ```
//!
//! with `Z` the distance in mm from the image plane to the surface along the ray (see
//! [`DepthMap::world_hit`]). `Z = +inf` marks a ray that misses the surface.
//!
//! # Entry caps
//! A ray that is already in material (value at or above the iso-value) where it enters the
//! volume has no crossing to find: the renderer reports the entry point on the volume's face,
//! with the face's outward normal, so the image is closed there by a flat cap that is not the
//! surface (the scan was cut through bone, or the iso-value is below the background). Such
//! pixels are flagged in [`DepthMap::cap`]; shading draws them as any hit, while `toolpath`
//! treats them as unknown and leaves the stock there uncut (they are outside its cutting
//! mask), and a depth-map whose hits are all caps is refused.
//!
//! # File form
//! OpenEXR, one layer, scan lines, ZIP compression (lossless), 32-bit float channels (and the
//! optional `CAP` flags):
//!
//! | channel | meaning |
//! |---|---|
//! | `Z` | depth (mm), `+inf` where the ray misses |
//! | `N.X`, `N.Y`, `N.Z` | unit normal in world axes, out of the material; zero at misses |
//! | `CAP` | 32-bit unsigned, optional: 1 at an entry cap (see above), 0 elsewhere; written only when some pixel is a cap, and a file without it has none |
//!
//! Header attributes (in the layer header; a reader also finds them in the image header):
//!
//! | attribute | type | meaning |
//! |---|---|---|
//! | `isomill:pixelSize` | f32 | pixel size, mm, > 0 |
//! | `isomill:origin` | v3f | world centre of pixel (0, 0) on the image plane |
//! | `isomill:right` | v3f | unit world vector along a row |
//! | `isomill:down` | v3f | unit world vector down a column |
//! | `isomill:view` | v3f | unit ray direction, = right × down |
//! | `isomill:iso` | f32 | iso-value of the surface |
//! | `isomill:interpolant` | text | interpolant name (e.g. `bspline`) |
//! | `isomill:tolerance` | f32 | root tolerance along the ray, mm |
//!
//! The file keeps attributes in single precision: the in-memory `f64` frame is rounded to
//! `f32` on writing (the origin of a 500 mm scene to ~30 nm), so a read-back map equals the
//! written one up to that rounding, and exactly when the frame values are `f32` numbers.
//!
//! Reading validates everything a later stage relies on (see [`DepthMapError`]), so a file
//! without the `isomill:` attributes, with NaN depths or with a broken frame is refused with
//! the file, the attribute or channel, and the pixel named. Writing applies the same checks,
//! so isomill never writes a file it would refuse to read.

mod crop;
mod file;

use std::path::{Path, PathBuf};

use glam::DVec3;
use thiserror::Error;

/// A rendered depth-map with its frame. Pixels are row-major, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub width: usize,
    pub height: usize,
    /// Depth per pixel, mm; `f32::INFINITY` where the ray misses.
    pub z: Vec<f32>,
    /// Unit normal per pixel in world axes; zero where the ray misses.
    pub normal: Vec<[f32; 3]>,
    /// Per pixel, whether the hit is an entry cap on the volume's face rather than the surface
    /// (module doc); empty when no pixel is one.
    pub cap: Vec<bool>,
    /// Pixel size, mm.
    pub pixel_size: f64,
    /// World position of the centre of pixel (0, 0) on the image plane.
    pub origin: DVec3,
    pub right: DVec3,
    pub down: DVec3,
    pub view: DVec3,
    pub iso: f32,
    pub interpolant: String,
    pub tolerance: f32,
}

/// What a later stage adds to a depth-map file beyond the file form (e.g. the fill's
/// attributes and defect mask), kept in name order on reading.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Extras {
    pub floats: Vec<(String, f32)>,
    pub texts: Vec<(String, String)>,
    /// One sample per pixel, row-major.
    pub channels: Vec<(String, Vec<f32>)>,
}

impl Extras {
    pub fn float(&self, name: &str) -> Option<f32> {
        self.floats.iter().find(|(k, _)| k == name).map(|(_, v)| *v)
    }

    pub fn text(&self, name: &str) -> Option<&str> {
        self.texts
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    pub fn channel(&self, name: &str) -> Option<&[f32]> {
        self.channels
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_slice())
    }
}

/// Attribute names of the file form (module doc).
pub mod attr {
    pub const PIXEL_SIZE: &str = "isomill:pixelSize";
    pub const ORIGIN: &str = "isomill:origin";
    pub const RIGHT: &str = "isomill:right";
    pub const DOWN: &str = "isomill:down";
    pub const VIEW: &str = "isomill:view";
    pub const ISO: &str = "isomill:iso";
    pub const INTERPOLANT: &str = "isomill:interpolant";
    pub const TOLERANCE: &str = "isomill:tolerance";
}

/// Channel names of the file form.
pub mod channel {
    pub const Z: &str = "Z";
    pub const NX: &str = "N.X";
    pub const NY: &str = "N.Y";
    pub const NZ: &str = "N.Z";
    pub const CAP: &str = "CAP";
}

/// How far a stored unit vector may be from length 1, or right × down from view. The file
/// rounds to f32 (relative error ~6e-8), so this only lets rounding through.
pub const UNIT_TOLERANCE: f64 = 1e-4;

/// How far a hit's normal may be from unit length. Looser than [`UNIT_TOLERANCE`] because
/// normals are stored per pixel in f32 after the renderer's own arithmetic.
pub const NORMAL_TOLERANCE: f32 = 1e-3;

/// Everything that can be wrong with a depth-map file or a depth-map about to be written.
/// Each variant names the file; attribute, channel and pixel variants name those too.
#[derive(Debug, Error)]
pub enum DepthMapError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: OpenEXR: {message}")]
    Exr { path: PathBuf, message: String },
    #[error("{path}: missing attribute `{name}` (not an isomill depth-map?)")]
    MissingAttribute { path: PathBuf, name: &'static str },
    #[error("{path}: attribute `{name}`: {message}")]
    BadAttribute {
        path: PathBuf,
        name: &'static str,
        message: String,
    },
    #[error("{path}: missing channel `{name}`")]
    MissingChannel { path: PathBuf, name: &'static str },
    #[error("{path}: channel `{name}`: {message}")]
    BadChannel {
        path: PathBuf,
        name: &'static str,
        message: String,
    },
    #[error("{path}: channel `{name}`, pixel (column {column}, row {row}): {message}")]
    BadPixel {
        path: PathBuf,
        name: &'static str,
        column: usize,
        row: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    Shape { path: PathBuf, message: String },
}

impl DepthMap {
    #[inline]
    pub fn index(&self, c: usize, r: usize) -> usize {
        r * self.width + c
    }

    /// The world position of pixel (c, r)'s hit, or `None` for a miss.
    pub fn world_hit(&self, c: usize, r: usize) -> Option<DVec3> {
        let z = self.z[self.index(c, r)];
        z.is_finite().then(|| {
            self.origin
                + self.right * (c as f64 * self.pixel_size)
                + self.down * (r as f64 * self.pixel_size)
                + self.view * z as f64
        })
    }

    /// Number of pixels whose ray hit (the surface, or an entry cap).
    pub fn hits(&self) -> usize {
        self.z.iter().filter(|z| z.is_finite()).count()
    }

    /// A synthetic map seen straight down −z from a frame at the world origin (X along rows,
    /// Y up the image), depth `z(c, r)` per pixel and normals up: the fixture of tests and
    /// benchmarks. No frame metadata beyond a name (`synthetic`).
    pub fn looking_down(
        width: usize,
        height: usize,
        pixel_size: f64,
        z: impl Fn(usize, usize) -> f32,
    ) -> DepthMap {
        DepthMap {
            width,
            height,
            z: (0..width * height)
                .map(|i| z(i % width, i / width))
                .collect(),
            normal: vec![[0.0, 0.0, 1.0]; width * height],
            cap: Vec::new(),
            pixel_size,
            origin: DVec3::ZERO,
            right: DVec3::X,
            down: DVec3::NEG_Y,
            view: DVec3::NEG_Z,
            iso: 0.5,
            interpolant: "synthetic".into(),
            tolerance: 1e-4,
        }
    }

    /// Whether pixel `i`'s hit is an entry cap (module doc).
    pub fn is_cap(&self, i: usize) -> bool {
        self.cap.get(i).copied().unwrap_or(false)
    }

    /// Number of hits that are entry caps.
    pub fn caps(&self) -> usize {
        self.cap.iter().filter(|&&c| c).count()
    }

    /// Writes the map as OpenEXR (module doc), atomically: on any error `path` is untouched
    /// and no temporary file is left.
    pub fn write_exr(&self, path: &Path) -> Result<(), DepthMapError> {
        file::write(self, &Extras::default(), path, &mut |_| {})
    }

    /// [`DepthMap::write_exr`] with stage-specific attributes and channels besides the file
    /// form's (each extra channel has one sample per pixel).
    pub fn write_exr_with(&self, extras: &Extras, path: &Path) -> Result<(), DepthMapError> {
        file::write(self, extras, path, &mut |_| {})
    }

    /// [`DepthMap::write_exr`], calling `progress` with the fraction written so far.
    pub fn write_exr_with_progress(
        &self,
        path: &Path,
        progress: &mut dyn FnMut(f64),
    ) -> Result<(), DepthMapError> {
        file::write(self, &Extras::default(), path, progress)
    }

    /// Reads and validates a depth-map written by [`DepthMap::write_exr`] (or any OpenEXR
    /// file following the module's file form).
    pub fn read_exr(path: &Path) -> Result<DepthMap, DepthMapError> {
        file::read(path).map(|(m, _)| m)
    }

    /// [`DepthMap::read_exr`], also returning the `isomill:` attributes (f32 and text) and
    /// the 32-bit channels beyond the file form's.
    pub fn read_exr_with(path: &Path) -> Result<(DepthMap, Extras), DepthMapError> {
        file::read(path)
    }

    /// Checks the invariants of the file form; `path` only labels the errors.
    pub fn validate(&self, path: &Path) -> Result<(), DepthMapError> {
        validate_frame(self, path)?;
        validate_pixels(self, path)
    }
}

fn bad_attr(path: &Path, name: &'static str, message: impl Into<String>) -> DepthMapError {
    DepthMapError::BadAttribute {
        path: path.to_path_buf(),
        name,
        message: message.into(),
    }
}

fn validate_frame(m: &DepthMap, path: &Path) -> Result<(), DepthMapError> {
    if m.width == 0 || m.height == 0 {
        return Err(DepthMapError::Shape {
            path: path.to_path_buf(),
            message: format!("empty image ({} x {})", m.width, m.height),
        });
    }
    if !(m.pixel_size.is_finite() && m.pixel_size > 0.0) {
        return Err(bad_attr(
            path,
            attr::PIXEL_SIZE,
            format!("{} is not a positive number of mm", m.pixel_size),
        ));
    }
    let finite3 = |v: DVec3| v.is_finite();
    if !finite3(m.origin) {
        return Err(bad_attr(
            path,
            attr::ORIGIN,
            format!("{} is not finite", m.origin),
        ));
    }
    for (name, v) in [
        (attr::RIGHT, m.right),
        (attr::DOWN, m.down),
        (attr::VIEW, m.view),
    ] {
        if !finite3(v) || (v.length() - 1.0).abs() > UNIT_TOLERANCE {
            return Err(bad_attr(
                path,
                name,
                format!("{v} is not a unit vector (length {})", v.length()),
            ));
        }
    }
    let cross = m.right.cross(m.down);
    if (cross - m.view).length() > UNIT_TOLERANCE {
        return Err(bad_attr(
            path,
            attr::VIEW,
            format!(
                "{} is not right × down = {cross} (the frame must be right-handed and orthonormal)",
                m.view
            ),
        ));
    }
    if !m.iso.is_finite() {
        return Err(bad_attr(
            path,
            attr::ISO,
            format!("{} is not finite", m.iso),
        ));
    }
    if !(m.tolerance.is_finite() && m.tolerance >= 0.0) {
        return Err(bad_attr(
            path,
            attr::TOLERANCE,
            format!("{} is not a non-negative number of mm", m.tolerance),
        ));
    }
    if m.interpolant.trim().is_empty() {
        return Err(bad_attr(path, attr::INTERPOLANT, "empty"));
    }
    Ok(())
}

fn validate_pixels(m: &DepthMap, path: &Path) -> Result<(), DepthMapError> {
    let n = m
        .width
        .checked_mul(m.height)
        .ok_or_else(|| DepthMapError::Shape {
            path: path.to_path_buf(),
            message: format!("{} x {} pixels overflow", m.width, m.height),
        })?;
    if !(m.cap.is_empty() || m.cap.len() == n) {
        return Err(DepthMapError::BadChannel {
            path: path.to_path_buf(),
            name: channel::CAP,
            message: format!(
                "{} flags for {} x {} pixels",
                m.cap.len(),
                m.width,
                m.height
            ),
        });
    }
    if let Some(i) = (0..m.cap.len()).find(|&i| m.cap[i] && !m.z[i].is_finite()) {
        return Err(DepthMapError::BadPixel {
            path: path.to_path_buf(),
            name: channel::CAP,
            column: i % m.width,
            row: i / m.width,
            message: "flagged as an entry cap but the ray misses".into(),
        });
    }
    for (name, len) in [(channel::Z, m.z.len()), (channel::NX, m.normal.len())] {
        if len != n {
            return Err(DepthMapError::BadChannel {
                path: path.to_path_buf(),
                name,
                message: format!("{len} samples for {} x {} pixels", m.width, m.height),
            });
        }
    }
    let pixel = |i: usize, name: &'static str, message: String| DepthMapError::BadPixel {
        path: path.to_path_buf(),
        name,
        column: i % m.width,
        row: i / m.width,
        message,
    };
    for (i, (&z, n)) in m.z.iter().zip(&m.normal).enumerate() {
        if z.is_nan() || z == f32::NEG_INFINITY {
            return Err(pixel(
                i,
                channel::Z,
                format!("depth {z} (must be finite or +inf)"),
            ));
        }
        for (k, name) in [channel::NX, channel::NY, channel::NZ]
            .into_iter()
            .enumerate()
        {
            if !n[k].is_finite() {
                return Err(pixel(
                    i,
                    name,
                    format!("normal component {} is not finite", n[k]),
                ));
            }
        }
        // A zero normal is allowed at a hit: it means "no usable gradient" (e.g. a tangent
        // ray at a saddle); anything else must be unit.
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if z.is_finite() && len != 0.0 && (len - 1.0).abs() > NORMAL_TOLERANCE {
            return Err(pixel(
                i,
                channel::NX,
                format!(
                    "normal ({}, {}, {}) has length {len}, not 1",
                    n[0], n[1], n[2]
                ),
            ));
        }
    }
    Ok(())
}
