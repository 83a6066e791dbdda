//! Exact depth-maps of the skull phantom's vault, for virtual defects: a defect is hidden in
//! an intact map, filled, and compared with what was hidden (how cranioplasty studies
//! measure implant design). The depths are the phantom solid's own ray intersections
//! (no volume, no sampling error), so the comparison measures the fill alone.

use glam::DVec3;

use crate::depthmap::DepthMap;
use crate::volume::phantom::skull;

/// A view of the vault: looking at the outer surface point in direction `towards` from the
/// skull's centre, along its inward normal, `size_mm` square at `pixel` mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VaultView {
    pub towards: DVec3,
    pub size_mm: f64,
    pub pixel: f64,
}

/// The upper left-back vault: clear of the crest, the groove, the phantom's own hole and
/// the orbits by more than 30 mm, so a 40 mm defect with a 10 mm ring sees plain bone.
pub const LEFT_PARIETAL: DVec3 = DVec3::new(-1.25, -0.75, 1.0);

impl VaultView {
    /// The outer surface point the view is centred on, and the outward normal there.
    pub fn centre(&self) -> (DVec3, DVec3) {
        let a = skull::OUTER_RADII;
        let d = self.towards.normalize();
        let t = 1.0 / ((d / a).length());
        let p = d * t;
        let n = (p / (a * a)).normalize();
        (p, n)
    }

    /// The exact depth-map (depths from the solid; normals from the depths' slopes).
    pub fn render(&self) -> DepthMap {
        let (p, n) = self.centre();
        let view = -n;
        // Looking straight down, the image's rows run along x (as the renders do).
        let right = DVec3::Z.cross(view).try_normalize().unwrap_or(DVec3::X);
        let down = view.cross(right);
        let side = (self.size_mm / self.pixel).round() as usize + 1;
        let half = (side - 1) as f64 * 0.5 * self.pixel;
        let standoff = 40.0;
        let origin = p - view * standoff - right * half - down * half;
        let shape = skull::shape();
        let z: Vec<f32> = (0..side * side)
            .map(|i| {
                let (c, r) = ((i % side) as f64, (i / side) as f64);
                let o = origin + right * (c * self.pixel) + down * (r * self.pixel);
                shape
                    .spans(o, view)
                    .iter()
                    .find(|s| s.1 > 0.0)
                    .map_or(f32::INFINITY, |s| s.0.max(0.0) as f32)
            })
            .collect();
        let mut dm = DepthMap {
            width: side,
            height: side,
            normal: vec![[0.0; 3]; z.len()],
            z,
            cap: Vec::new(),
            pixel_size: self.pixel,
            origin,
            right,
            down,
            view,
            iso: 0.0,
            interpolant: "exact".into(),
            tolerance: 0.0,
        };
        let normals: Vec<[f32; 3]> = (0..dm.z.len())
            .map(|i| {
                if dm.z[i].is_finite() {
                    super::normal_from_gradient(&dm, super::grid_slope(&dm, i))
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        dm.normal = normals;
        dm
    }
}

/// Whether the hit of pixel `i` lies on the vault's outer ellipsoid (within `tol` mm):
/// the region a virtual defect is judged on should be plain bone, not crest or groove.
pub fn on_outer_ellipsoid(dm: &DepthMap, i: usize, tol: f64) -> bool {
    dm.world_hit(i % dm.width, i / dm.width).is_some_and(|p| {
        let a = skull::OUTER_RADII;
        // First-order distance from the level set |p/a| = 1.
        let g = (p / (a * a)) * 2.0;
        let f = (p / a).length_squared() - 1.0;
        (f / g.length()).abs() <= tol
    })
}
