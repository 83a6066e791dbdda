//! What the render bench runs: phantoms, interpolants, searches, image sizes. The full plan is
//! the one whose figures are quoted; `quick` keeps one of everything so a test can run the
//! whole pipeline end to end in seconds.

use crate::render::{Interpolant, RenderSettings, Search};
use crate::volume::phantom::{PhantomKind, PhantomSpec};

/// The paper's CT voxels: 1 × 1 mm in-plane, 2.3 mm slices.
pub const CT_SPACING: [f64; 3] = [1.0, 1.0, 2.3];
/// Seeded Gaussian noise of the "noisy" phantoms, HU. Air/bone contrast is 2000 HU, so this is
/// a clean-ish clinical scan: enough to roughen the surface, far too little to cross the iso
/// by itself in soft tissue.
pub const NOISE_HU: f64 = 20.0;
/// Scanner point-spread, Gaussian sigma, mm (≈ 1.2 mm FWHM, a head CT's in-plane resolution).
pub const BLUR_MM: f64 = 0.5;
/// Root tolerance of the searches that are compared for accuracy, mm (1 µm).
pub const FINE_TOL_MM: f64 = 0.001;

/// A phantom to build, with the name it carries in tables.
#[derive(Debug, Clone, PartialEq)]
pub struct PhantomCase {
    pub label: String,
    pub spec: PhantomSpec,
}

impl PhantomCase {
    pub fn new(kind: PhantomKind, spacing: [f64; 3], noise_hu: f64, seed: u64) -> Self {
        let label = if noise_hu > 0.0 {
            format!("{kind}+noise{noise_hu}")
        } else {
            kind.to_string()
        };
        PhantomCase {
            label,
            spec: PhantomSpec {
                kind,
                spacing,
                noise_hu,
                blur_mm: BLUR_MM,
                seed,
            },
        }
    }
}

/// A search with the root tolerance it refines to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchCase {
    pub search: Search,
    pub tolerance_mm: f64,
}

impl SearchCase {
    pub const fn exact(tolerance_mm: f64) -> Self {
        SearchCase {
            search: Search::Exact,
            tolerance_mm,
        }
    }

    pub const fn fixed(step_mm: f64) -> Self {
        SearchCase {
            search: Search::Fixed { step_mm },
            tolerance_mm: FINE_TOL_MM,
        }
    }

    /// Short name for chart points: `exact 0.01`, `fixed 0.5`.
    pub fn label(&self) -> String {
        match self.search {
            Search::Exact => format!("exact {}", self.tolerance_mm),
            Search::Fixed { step_mm } => format!("fixed {step_mm}"),
        }
    }
}

/// Fixed-step searches against the exact one, on phantoms where stepping can skip a surface.
#[derive(Debug, Clone, PartialEq)]
pub struct MissesPlan {
    pub phantoms: Vec<PhantomCase>,
    pub interpolants: Vec<Interpolant>,
    pub steps_mm: Vec<f64>,
}

/// Throughput: one big depth-map per interpolant.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedPlan {
    pub kind: PhantomKind,
    /// Grid size to aim for; the spacing is derived from the phantom's extent.
    pub target_dims: [usize; 3],
    pub image: [usize; 2],
    pub threads: usize,
    /// Renders per interpolant; the median time is reported.
    pub repeats: usize,
    pub interpolants: Vec<Interpolant>,
    pub search: SearchCase,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub name: &'static str,
    pub phantoms: Vec<PhantomCase>,
    pub interpolants: Vec<Interpolant>,
    pub searches: Vec<SearchCase>,
    /// Pixel size of the accuracy renders; `None`: the renderer's default (smallest spacing).
    pub pixel_mm: Option<f64>,
    /// Renders per accuracy setting; the median time is reported (the errors are the same
    /// every time: renders are deterministic).
    pub repeats: usize,
    pub misses: MissesPlan,
    pub speed: SpeedPlan,
    pub views: super::views::ViewsPlan,
    /// Size of one chart panel, px.
    pub panel: (u32, u32),
}

/// One accuracy render: indices into the plan's lists.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunCase {
    pub phantom: usize,
    pub interpolant: Interpolant,
    pub search: SearchCase,
}

fn all_interpolants() -> Vec<Interpolant> {
    vec![
        Interpolant::Trilinear,
        Interpolant::BSpline,
        Interpolant::CatmullRom,
        Interpolant::Mitchell,
        Interpolant::BSplinePrefiltered,
    ]
}

impl Plan {
    pub fn full() -> Self {
        let s = CT_SPACING;
        Plan {
            name: "full",
            phantoms: vec![
                PhantomCase::new(PhantomKind::Sphere, s, 0.0, 11),
                PhantomCase::new(PhantomKind::Sphere, s, NOISE_HU, 12),
                PhantomCase::new(PhantomKind::Skull, s, 0.0, 21),
                PhantomCase::new(PhantomKind::Skull, s, NOISE_HU, 22),
            ],
            interpolants: all_interpolants(),
            searches: vec![
                SearchCase::exact(0.01),
                SearchCase::exact(FINE_TOL_MM),
                SearchCase::fixed(0.5),
                SearchCase::fixed(0.2),
                SearchCase::fixed(0.05),
            ],
            pixel_mm: None,
            repeats: 3,
            misses: MissesPlan {
                phantoms: vec![
                    PhantomCase::new(PhantomKind::Plates, s, 0.0, 31),
                    PhantomCase::new(PhantomKind::Skull, s, NOISE_HU, 22),
                ],
                interpolants: all_interpolants(),
                steps_mm: vec![0.5, 0.2, 0.05],
            },
            speed: SpeedPlan {
                kind: PhantomKind::Skull,
                target_dims: [256, 256, 128],
                image: [512, 512],
                threads: 2,
                repeats: 3,
                interpolants: all_interpolants(),
                search: SearchCase::exact(FINE_TOL_MM),
            },
            views: super::views::ViewsPlan::full(),
            panel: (900, 640),
        }
    }

    /// Coarse voxels, two interpolants, two searches: every stage and file, in seconds.
    pub fn quick() -> Self {
        let s = [2.0, 2.0, 4.6];
        let two = vec![Interpolant::Trilinear, Interpolant::BSpline];
        Plan {
            name: "quick",
            phantoms: vec![
                PhantomCase::new(PhantomKind::Sphere, s, 0.0, 11),
                PhantomCase::new(PhantomKind::Skull, s, NOISE_HU, 22),
            ],
            interpolants: two.clone(),
            searches: vec![SearchCase::exact(FINE_TOL_MM), SearchCase::fixed(0.5)],
            pixel_mm: None,
            repeats: 1,
            misses: MissesPlan {
                phantoms: vec![
                    PhantomCase::new(PhantomKind::Plates, s, 0.0, 31),
                    PhantomCase::new(PhantomKind::Skull, s, NOISE_HU, 22),
                ],
                interpolants: vec![Interpolant::BSpline],
                steps_mm: vec![0.5],
            },
            speed: SpeedPlan {
                kind: PhantomKind::Skull,
                target_dims: [48, 48, 24],
                image: [64, 64],
                threads: 2,
                repeats: 1,
                interpolants: two,
                search: SearchCase::exact(FINE_TOL_MM),
            },
            views: super::views::ViewsPlan::quick(),
            panel: (520, 380),
        }
    }

    /// Every accuracy render, phantom-major so each phantom is built once.
    pub fn runs(&self) -> Vec<RunCase> {
        let mut out = Vec::new();
        for phantom in 0..self.phantoms.len() {
            for &interpolant in &self.interpolants {
                for &search in &self.searches {
                    out.push(RunCase {
                        phantom,
                        interpolant,
                        search,
                    });
                }
            }
        }
        out
    }
}

/// Render settings of a bench render: view down −z (the CT's slice axis, the coarse one, so
/// the 2.3 mm spacing lies along the depth being measured).
pub fn settings(
    iso: f32,
    interpolant: Interpolant,
    search: SearchCase,
    pixel_mm: Option<f64>,
) -> RenderSettings {
    RenderSettings {
        iso,
        interpolant,
        search: search.search,
        tolerance_mm: search.tolerance_mm,
        pixel_mm,
        ..RenderSettings::default()
    }
}

/// Anisotropic spacing that gives about `target` voxels across a phantom whose voxel-centre
/// box spans `extent` mm.
pub fn spacing_for(extent: [f64; 3], target: [usize; 3]) -> [f64; 3] {
    let mut s = [1.0; 3];
    for a in 0..3 {
        s[a] = extent[a] / (target[a].max(2) - 1) as f64;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_grid_covers_every_setting() {
        let p = Plan::full();
        let runs = p.runs();
        assert_eq!(runs.len(), 4 * 5 * 5);
        let names: Vec<String> = p.interpolants.iter().map(|i| i.to_string()).collect();
        assert_eq!(
            names,
            [
                "trilinear",
                "bspline",
                "catmull-rom",
                "mitchell",
                "bspline-prefiltered"
            ]
        );
        let searches: Vec<(String, f64)> = p
            .searches
            .iter()
            .map(|s| (s.search.to_string(), s.tolerance_mm))
            .collect();
        assert_eq!(
            searches,
            [
                ("exact".to_string(), 0.01),
                ("exact".to_string(), 0.001),
                ("fixed:0.5".to_string(), 0.001),
                ("fixed:0.2".to_string(), 0.001),
                ("fixed:0.05".to_string(), 0.001),
            ]
        );
        for c in &p.phantoms {
            assert_eq!(c.spec.spacing, CT_SPACING);
            assert!(c.spec.blur_mm > 0.0);
        }
        assert_eq!(
            p.phantoms.iter().filter(|c| c.spec.noise_hu > 0.0).count(),
            2
        );
        // No two noisy phantoms share a seed by accident of copy-paste.
        let mut seeds: Vec<u64> = p.phantoms.iter().map(|c| c.spec.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), 4);
        // Phantom-major: a phantom's runs are contiguous.
        assert!(runs.windows(2).all(|w| w[0].phantom <= w[1].phantom));
    }

    #[test]
    fn quick_plan_is_small_but_complete() {
        let q = Plan::quick();
        assert_eq!(q.runs().len(), 8);
        assert!(!q.misses.phantoms.is_empty() && !q.speed.interpolants.is_empty());
        assert!(q.speed.image[0] * q.speed.image[1] < 10_000);
    }

    #[test]
    fn labels_and_settings() {
        assert_eq!(SearchCase::exact(0.01).label(), "exact 0.01");
        assert_eq!(SearchCase::fixed(0.05).label(), "fixed 0.05");
        let c = PhantomCase::new(PhantomKind::Skull, CT_SPACING, 20.0, 1);
        assert_eq!(c.label, "skull+noise20");
        let s = settings(
            400.0,
            Interpolant::Mitchell,
            SearchCase::fixed(0.2),
            Some(0.5),
        );
        assert_eq!(s.search, Search::Fixed { step_mm: 0.2 });
        assert_eq!(
            (s.iso, s.tolerance_mm, s.pixel_mm),
            (400.0, 0.001, Some(0.5))
        );
        assert_eq!(s.view, glam::DVec3::NEG_Z);
    }

    #[test]
    fn spacing_hits_the_target_grid() {
        let s = spacing_for([255.0, 204.0, 190.5], [256, 256, 128]);
        assert_eq!(s[0], 1.0);
        assert!((s[1] - 0.8).abs() < 1e-12);
        assert!((s[2] - 1.5).abs() < 1e-12);
    }
}
