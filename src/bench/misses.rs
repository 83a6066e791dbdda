//! A fixed-step search against the exact one, ray by ray: which surfaces does stepping skip?
//!
//! Both depth-maps come from the same volume, view and interpolant, so any disagreement is
//! the search's. A ray the exact search hits and the fixed one misses stepped over a thin
//! feature; one where the fixed search lands more than `surface_mm` deeper stepped through a
//! wall to a later surface.

use thiserror::Error;

use crate::depthmap::DepthMap;

#[derive(Debug, Error, PartialEq)]
#[error("depth-maps differ in size: reference {reference:?}, candidate {candidate:?}")]
pub struct SizeMismatch {
    pub reference: [usize; 2],
    pub candidate: [usize; 2],
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct SearchDiff {
    pub rays: usize,
    pub reference_hits: usize,
    pub candidate_hits: usize,
    /// Reference hits, candidate misses.
    pub missed: usize,
    /// Both hit, candidate deeper by more than `surface_mm`.
    pub later_surface: usize,
    /// Both hit, candidate shallower by more than `surface_mm` (the reference skipped one).
    pub earlier_surface: usize,
    /// Candidate hits, reference misses.
    pub extra_hits: usize,
    /// Largest |Δz| among rays that agree on the surface, mm (NaN if none agree).
    pub max_agree_diff_mm: f64,
}

impl SearchDiff {
    /// Share of the reference's hits the candidate did not find on the same surface.
    pub fn lost_fraction(&self) -> f64 {
        if self.reference_hits == 0 {
            return f64::NAN;
        }
        (self.missed + self.later_surface) as f64 / self.reference_hits as f64
    }
}

pub fn diff_searches(
    reference: &DepthMap,
    candidate: &DepthMap,
    surface_mm: f64,
) -> Result<SearchDiff, SizeMismatch> {
    if (reference.width, reference.height) != (candidate.width, candidate.height) {
        return Err(SizeMismatch {
            reference: [reference.width, reference.height],
            candidate: [candidate.width, candidate.height],
        });
    }
    let mut d = SearchDiff {
        rays: reference.z.len(),
        max_agree_diff_mm: f64::NAN,
        ..SearchDiff::default()
    };
    let mut max_agree: Option<f64> = None;
    for (&a, &b) in reference.z.iter().zip(&candidate.z) {
        let (ha, hb) = (a.is_finite(), b.is_finite());
        d.reference_hits += ha as usize;
        d.candidate_hits += hb as usize;
        match (ha, hb) {
            (true, false) => d.missed += 1,
            (false, true) => d.extra_hits += 1,
            (false, false) => {}
            (true, true) => {
                let dz = b as f64 - a as f64;
                if dz > surface_mm {
                    d.later_surface += 1;
                } else if dz < -surface_mm {
                    d.earlier_surface += 1;
                } else {
                    max_agree = Some(max_agree.map_or(dz.abs(), |m| m.max(dz.abs())));
                }
            }
        }
    }
    if let Some(m) = max_agree {
        d.max_agree_diff_mm = m;
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn map(z: Vec<f32>) -> DepthMap {
        let n = z.len();
        DepthMap {
            width: n,
            height: 1,
            z,
            normal: vec![[0.0; 3]; n],
            cap: Vec::new(),
            pixel_size: 1.0,
            origin: DVec3::ZERO,
            right: DVec3::X,
            down: DVec3::NEG_Y,
            view: DVec3::NEG_Z,
            iso: 0.0,
            interpolant: "t".into(),
            tolerance: 0.001,
        }
    }

    #[test]
    fn classifies_every_disagreement() {
        let inf = f32::INFINITY;
        let exact = map(vec![10.0, 10.0, 10.0, inf, 10.0, inf, 20.0]);
        let fixed = map(vec![10.0005, inf, 15.0, 12.0, 10.002, inf, 14.0]);
        let d = diff_searches(&exact, &fixed, 4.6).unwrap();
        assert_eq!(d.rays, 7);
        assert_eq!((d.reference_hits, d.candidate_hits), (5, 5));
        assert_eq!(d.missed, 1);
        assert_eq!(d.later_surface, 1);
        assert_eq!(d.earlier_surface, 1);
        assert_eq!(d.extra_hits, 1);
        assert!((d.max_agree_diff_mm - 0.002).abs() < 1e-5);
        assert!((d.lost_fraction() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn refuses_maps_of_different_size() {
        let e = diff_searches(&map(vec![1.0; 3]), &map(vec![1.0; 4]), 1.0).unwrap_err();
        assert_eq!(e.candidate, [4, 1]);
    }
}
