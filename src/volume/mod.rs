//! The volume model: f32 samples on a regular, axis-aligned grid in millimetres.

pub mod crop;
pub mod dicom;
pub mod io;
pub mod limits;
pub mod metaimage;
mod metaimage_header;
pub mod nifti;
pub mod nrrd;
mod nrrd_header;
mod orient;
pub mod phantom;
mod rawdata;
pub mod stats;

use glam::DVec3;
use thiserror::Error;

/// Why a set of dimensions, spacing, origin and samples is not a volume.
#[derive(Debug, Error, PartialEq)]
pub enum VolumeError {
    #[error("dimension {axis} is zero")]
    ZeroDimension { axis: usize },
    #[error("{len} samples do not match dimensions {dims:?} ({expected} expected)")]
    SampleCount {
        dims: [usize; 3],
        expected: usize,
        len: usize,
    },
    #[error("spacing along axis {axis} is {value}: it must be finite and positive")]
    BadSpacing { axis: usize, value: f64 },
    #[error("origin along axis {axis} is {value}: it must be finite")]
    BadOrigin { axis: usize, value: f64 },
    #[error("sample {index} (voxel {voxel:?}) is {value}: NaN and infinite samples are refused")]
    NonFinite {
        index: usize,
        voxel: [usize; 3],
        value: f32,
    },
}

/// A scalar volume. Samples are stored x fastest, then y, then z. The world position (mm) of
/// voxel (i, j, k)'s centre is `origin + (i·sx, j·sy, k·sz)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    dims: [usize; 3],
    spacing: [f64; 3],
    origin: [f64; 3],
    data: Vec<f32>,
}

impl Volume {
    /// Checks every invariant before building: non-zero dimensions, matching sample count,
    /// finite positive spacing, finite origin, finite samples.
    pub fn new(
        dims: [usize; 3],
        spacing: [f64; 3],
        origin: [f64; 3],
        data: Vec<f32>,
    ) -> Result<Self, VolumeError> {
        for (axis, &d) in dims.iter().enumerate() {
            if d == 0 {
                return Err(VolumeError::ZeroDimension { axis });
            }
        }
        let expected = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
            .unwrap_or(usize::MAX);
        if data.len() != expected {
            return Err(VolumeError::SampleCount {
                dims,
                expected,
                len: data.len(),
            });
        }
        for (axis, &s) in spacing.iter().enumerate() {
            if !(s.is_finite() && s > 0.0) {
                return Err(VolumeError::BadSpacing { axis, value: s });
            }
        }
        for (axis, &o) in origin.iter().enumerate() {
            if !o.is_finite() {
                return Err(VolumeError::BadOrigin { axis, value: o });
            }
        }
        if let Some(index) = data.iter().position(|v| !v.is_finite()) {
            let voxel = [
                index % dims[0],
                (index / dims[0]) % dims[1],
                index / (dims[0] * dims[1]),
            ];
            return Err(VolumeError::NonFinite {
                index,
                voxel,
                value: data[index],
            });
        }
        Ok(Volume {
            dims,
            spacing,
            origin,
            data,
        })
    }

    /// A volume filled with one value.
    pub fn filled(
        dims: [usize; 3],
        spacing: [f64; 3],
        origin: [f64; 3],
        value: f32,
    ) -> Result<Self, VolumeError> {
        let n = dims.iter().product();
        Self::new(dims, spacing, origin, vec![value; n])
    }

    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    pub fn spacing(&self) -> [f64; 3] {
        self.spacing
    }
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }
    pub fn len(&self) -> usize {
        self.data.len()
    }
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Linear index of voxel (i, j, k); no bounds check beyond the slice's own.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[self.index(i, j, k)]
    }

    /// The sample at a possibly out-of-range voxel, clamped to the nearest edge voxel.
    #[inline]
    pub fn get_clamped(&self, i: isize, j: isize, k: isize) -> f32 {
        let c = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
        self.get(c(i, self.dims[0]), c(j, self.dims[1]), c(k, self.dims[2]))
    }

    /// World position (mm) of voxel (i, j, k)'s centre.
    pub fn voxel_to_world(&self, i: f64, j: f64, k: f64) -> DVec3 {
        DVec3::new(
            self.origin[0] + i * self.spacing[0],
            self.origin[1] + j * self.spacing[1],
            self.origin[2] + k * self.spacing[2],
        )
    }

    /// Continuous voxel coordinates of a world position: voxel centres sit at whole numbers.
    pub fn world_to_voxel(&self, p: DVec3) -> DVec3 {
        DVec3::new(
            (p.x - self.origin[0]) / self.spacing[0],
            (p.y - self.origin[1]) / self.spacing[1],
            (p.z - self.origin[2]) / self.spacing[2],
        )
    }

    /// The box spanned by the voxel centres, in world mm: (min corner, max corner).
    pub fn bounds(&self) -> (DVec3, DVec3) {
        let lo = self.voxel_to_world(0.0, 0.0, 0.0);
        let hi = self.voxel_to_world(
            (self.dims[0] - 1) as f64,
            (self.dims[1] - 1) as f64,
            (self.dims[2] - 1) as f64,
        );
        (lo, hi)
    }

    /// Smallest and largest sample.
    pub fn value_range(&self) -> (f32, f32) {
        self.data
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_nan_and_names_the_voxel() {
        let mut d = vec![0.0; 8];
        d[5] = f32::NAN;
        let e = Volume::new([2, 2, 2], [1.0; 3], [0.0; 3], d).unwrap_err();
        match e {
            VolumeError::NonFinite { index, voxel, .. } => {
                assert_eq!(index, 5);
                assert_eq!(voxel, [1, 0, 1]);
            }
            other => panic!("wrong error {other:?}"),
        }
    }

    #[test]
    fn refuses_bad_spacing_and_count() {
        assert!(matches!(
            Volume::new([2, 1, 1], [1.0, 0.0, 1.0], [0.0; 3], vec![0.0; 2]),
            Err(VolumeError::BadSpacing { axis: 1, .. })
        ));
        assert!(matches!(
            Volume::new([2, 1, 1], [1.0; 3], [0.0; 3], vec![0.0; 3]),
            Err(VolumeError::SampleCount { .. })
        ));
        assert!(matches!(
            Volume::new([0, 1, 1], [1.0; 3], [0.0; 3], vec![]),
            Err(VolumeError::ZeroDimension { axis: 0 })
        ));
    }

    #[test]
    fn world_mapping_round_trips() {
        let v = Volume::filled([3, 4, 5], [0.5, 1.0, 2.3], [10.0, -2.0, 1.0], 0.0).unwrap();
        let p = v.voxel_to_world(2.0, 3.0, 4.0);
        assert_eq!(p, DVec3::new(11.0, 1.0, 1.0 + 4.0 * 2.3));
        let q = v.world_to_voxel(p);
        assert!((q - DVec3::new(2.0, 3.0, 4.0)).length() < 1e-12);
        assert_eq!(v.get_clamped(-1, 7, 2), v.get(0, 3, 2));
    }
}
