//! The mould's depth-map: the filled surface over the defect and a margin beyond its edge
//! (where the plate overlaps the bone), cropped to that region, and optionally mirrored in
//! depth for the counter-form of a two-part press tool.
//!
//! Cropping moves the frame's origin to the region's corner and keeps pixel size and axes,
//! so the crop is an ordinary depth-map: the toolpath planner's placement (highest point of
//! what is milled at the stock top) and its gouge checks apply to it unchanged, with the
//! pixels outside the region masked out (left at the stock top).

use crate::depthmap::{DepthMap, Extras};
use crate::toolpath::Mask;

use super::{region, FillError};

/// Default plate overlap beyond the defect's edge, mm.
pub const DEFAULT_MARGIN_MM: f64 = 5.0;

/// A parsed `--region defect[:MARGIN]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionSpec {
    pub margin_mm: f64,
}

impl std::str::FromStr for RegionSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let t = s.trim();
        let margin = match t.strip_prefix("defect") {
            Some("") => DEFAULT_MARGIN_MM,
            Some(rest) => match rest.strip_prefix(':').map(|m| m.trim().parse::<f64>()) {
                Some(Ok(m)) if m.is_finite() && m >= 0.0 => m,
                _ => return Err(format!("`{s}`: want defect or defect:MARGIN (mm, ≥ 0)")),
            },
            None => return Err(format!("`{s}`: want defect or defect:MARGIN (mm, ≥ 0)")),
        };
        Ok(RegionSpec { margin_mm: margin })
    }
}

/// The region's depth-map and its mask, from a filled map and the extras read with it.
pub fn region_map(
    dm: &DepthMap,
    extras: &Extras,
    spec: RegionSpec,
) -> Result<(DepthMap, Mask), FillError> {
    let set = region(dm, extras, spec.margin_mm).ok_or_else(|| {
        FillError::Setting(format!(
            "--region defect: the depth-map has no `{}` channel (not written by `isomill fill`)",
            super::attr::DEFECT_CHANNEL
        ))
    })?;
    let w = dm.width;
    let (mut c0, mut c1, mut r0, mut r1) = (usize::MAX, 0, usize::MAX, 0);
    for (i, _) in set.data.iter().enumerate().filter(|(_, &s)| s) {
        let (c, r) = (i % w, i / w);
        c0 = c0.min(c);
        c1 = c1.max(c);
        r0 = r0.min(r);
        r1 = r1.max(r);
    }
    if c0 == usize::MAX {
        return Err(FillError::Setting(
            "--region defect: the defect channel marks no pixel".into(),
        ));
    }
    let (cw, ch) = (c1 - c0 + 1, r1 - r0 + 1);
    let mut out = DepthMap {
        width: cw,
        height: ch,
        z: Vec::with_capacity(cw * ch),
        normal: Vec::with_capacity(cw * ch),
        cap: Vec::new(),
        origin: dm.origin
            + dm.right * (c0 as f64 * dm.pixel_size)
            + dm.down * (r0 as f64 * dm.pixel_size),
        ..dm.clone()
    };
    let mut mask = Vec::with_capacity(cw * ch);
    for r in r0..=r1 {
        for c in c0..=c1 {
            let i = r * w + c;
            out.z.push(dm.z[i]);
            out.normal.push(dm.normal[i]);
            if !dm.cap.is_empty() {
                out.cap.push(dm.is_cap(i));
            }
            mask.push(set.data[i]);
        }
    }
    if !out.z.iter().zip(&mask).any(|(z, &m)| m && z.is_finite()) {
        return Err(FillError::Setting(
            "--region defect: no pixel of the region has a depth".into(),
        ));
    }
    Ok((
        out,
        Mask {
            width: cw,
            height: ch,
            data: mask,
        },
    ))
}

/// The counter-form: every depth negated (the surface mirrored about the image plane, so
/// after placement the stock top is the mirror plane) and the normals mirrored with it.
pub fn negative(dm: &DepthMap) -> DepthMap {
    let v = dm.view;
    let mut out = dm.clone();
    for (z, n) in out.z.iter_mut().zip(out.normal.iter_mut()) {
        if z.is_finite() {
            *z = -*z;
            let d = n[0] as f64 * v.x + n[1] as f64 * v.y + n[2] as f64 * v.z;
            // Tangential part flips, the part along the view stays.
            *n = [
                (2.0 * d * v.x) as f32 - n[0],
                (2.0 * d * v.y) as f32 - n[1],
                (2.0 * d * v.z) as f32 - n[2],
            ];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fill::{extras, fill, tests::plane_map, FillSettings, PixelSet};

    #[test]
    fn region_spec_parses() {
        assert_eq!("defect".parse::<RegionSpec>().unwrap().margin_mm, 5.0);
        assert_eq!("defect:2.5".parse::<RegionSpec>().unwrap().margin_mm, 2.5);
        for bad in ["defect:", "defect:-1", "mask", "defect2"] {
            assert!(bad.parse::<RegionSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn region_is_cropped_with_its_frame_and_negative_mirrors() {
        let dm = plane_map(40, 30);
        let mut d = PixelSet {
            width: 40,
            height: 30,
            data: vec![false; 1200],
        };
        for r in 10..14 {
            for c in 20..25 {
                d.data[r * 40 + c] = true;
            }
        }
        let (f, rep) = fill(&dm, &d, &FillSettings::default()).unwrap();
        let e = extras(&rep, &d, None);
        let (crop, mask) = region_map(&f, &e, RegionSpec { margin_mm: 1.0 }).unwrap();
        // 1 mm is 2 pixels each side.
        assert_eq!((crop.width, crop.height), (9, 8));
        assert_eq!(
            mask.data.iter().filter(|&&m| m).count(),
            mask.data.len() - 12
        );
        for (c, r) in [(0, 0), (4, 3), (8, 7)] {
            let a = crop.world_hit(c, r).unwrap();
            let b = f.world_hit(c + 18, r + 8).unwrap();
            assert!((a - b).length() < 1e-9);
        }
        let n = negative(&crop);
        assert_eq!(n.z[5], -crop.z[5]);
        let v = crop.view.as_vec3();
        let (a, b) = (
            glam::Vec3::from(crop.normal[5]),
            glam::Vec3::from(n.normal[5]),
        );
        assert!(
            (a.dot(v) - b.dot(v)).abs() < 1e-6 && ((a + b) - 2.0 * a.dot(v) * v).length() < 1e-6
        );
        assert!(region_map(&dm, &Extras::default(), RegionSpec { margin_mm: 1.0 }).is_err());
    }
}
