//! How much the thin-plate spline smooths: given, or by the discrepancy principle (the fit
//! leaves the samples by as much as their noise, no more). The noise is estimated from the
//! ring itself: on a smooth surface a pixel minus the mean of its 8 neighbours is noise with
//! variance `σ²·(1 + 1/8)` (the surface's own curvature adds `~h²κ`, microns at 0.25 mm
//! pixels), and a block mean of `k` pixels has `σ/√k` of it. The spread is taken from the
//! median absolute deviation (× 1.4826 for a normal), so a step in the rim (a saw's bevel)
//! or a crest, which touch few pixels, is not mistaken for noise. Below [`NOISE_FLOOR_MM`] the
//! samples are taken as exact and λ = 0: the rule costs one pass over the ring then, and a
//! handful of extra solves (bisection on log λ) only for a noisy rim.

use super::defect::PixelSet;
use super::tps::Tps;
use super::FillError;
use crate::depthmap::DepthMap;

/// Rim noise below which the block means are interpolated exactly, mm (a tenth of the
/// paper's 50 µm machining tolerance, so the rule never smooths away real shape).
pub const NOISE_FLOOR_MM: f64 = 0.005;

/// Bisection steps on log₁₀ λ over [`LOG_LAMBDA`]: about 0.05 decade.
const STEPS: usize = 8;
const LOG_LAMBDA: (f64, f64) = (-4.0, 4.0);

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Smoothing {
    /// The discrepancy principle with the ring's own noise estimate.
    Auto,
    /// λ, mm².
    Given(f64),
}

impl std::str::FromStr for Smoothing {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.trim().eq_ignore_ascii_case("auto") {
            return Ok(Smoothing::Auto);
        }
        match s.trim().parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => Ok(Smoothing::Given(v)),
            _ => Err(format!("`{s}`: want auto or a number ≥ 0 (λ, mm²)")),
        }
    }
}

/// The ring's pixel noise σ, mm (from the median deviation of pixel minus its 8-neighbour
/// mean), over ring pixels whose neighbours are all valid and outside the defect.
pub fn rim_noise(dm: &DepthMap, ring: &PixelSet, defect: &PixelSet) -> f64 {
    let w = dm.width;
    let mut dev = Vec::new();
    for (i, _) in ring.data.iter().enumerate().filter(|(_, &r)| r) {
        let (c, r) = (i % w, i / w);
        if c == 0 || r == 0 || c + 1 >= w || r + 1 >= dm.height {
            continue;
        }
        let mut sum = 0.0;
        let mut ok = true;
        for dr in [-1isize, 0, 1] {
            for dc in [-1isize, 0, 1] {
                if dr == 0 && dc == 0 {
                    continue;
                }
                let j = ((r as isize + dr) as usize) * w + (c as isize + dc) as usize;
                ok &= dm.z[j].is_finite() && !defect.data[j];
                sum += dm.z[j] as f64;
            }
        }
        if ok {
            dev.push((dm.z[i] as f64 - sum / 8.0).abs());
        }
    }
    if dev.is_empty() {
        return 0.0;
    }
    let mid = dev.len() / 2;
    let (_, median, _) = dev.select_nth_unstable_by(mid, f64::total_cmp);
    1.4826 * *median / (1.0 + 1.0 / 8.0f64).sqrt()
}

/// The fit for `rule`: λ and the spline. `target` is the noise of one sample (block mean).
pub fn fit(
    xy: &[[f64; 2]],
    z: &[f64],
    rule: Smoothing,
    target: f64,
) -> Result<(f64, Tps), FillError> {
    let lambda = match rule {
        Smoothing::Given(l) => l,
        Smoothing::Auto if target < NOISE_FLOOR_MM => 0.0,
        Smoothing::Auto => {
            // The samples' residual λ·|w| grows with λ; find where its RMS meets the noise.
            let (mut lo, mut hi) = LOG_LAMBDA;
            for _ in 0..STEPS {
                let mid = 0.5 * (lo + hi);
                let t = Tps::fit(xy, z, 10f64.powf(mid))?;
                if t.sample_residual_rms(10f64.powf(mid)) > target {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            10f64.powf(lo)
        }
    };
    Ok((lambda, Tps::fit(xy, z, lambda)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fill::tests::plane_map;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn parses_auto_and_numbers() {
        assert_eq!("auto".parse::<Smoothing>(), Ok(Smoothing::Auto));
        assert_eq!("2.5".parse::<Smoothing>(), Ok(Smoothing::Given(2.5)));
        assert!("-1".parse::<Smoothing>().is_err() && "lots".parse::<Smoothing>().is_err());
    }

    #[test]
    fn the_noise_estimate_finds_the_added_noise() {
        let mut dm = plane_map(80, 80);
        let none = PixelSet {
            width: 80,
            height: 80,
            data: vec![false; 6400],
        };
        let all = PixelSet {
            data: vec![true; 6400],
            ..none.clone()
        };
        assert!(rim_noise(&dm, &all, &none) < 1e-5, "a plane has no noise");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let n = Normal::new(0.0, 0.02).unwrap();
        dm.z.iter_mut()
            .for_each(|z| *z += n.sample(&mut rng) as f32);
        let e = rim_noise(&dm, &all, &none);
        assert!((e - 0.02).abs() < 0.002, "{e}");
    }

    #[test]
    fn the_rule_smooths_only_noisy_samples_and_to_their_noise() {
        let xy: Vec<[f64; 2]> = (0..150)
            .map(|i| {
                [
                    (i % 15) as f64 * 2.0 + 0.1 * (i % 7) as f64,
                    (i / 15) as f64 * 2.0,
                ]
            })
            .collect();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let n = Normal::new(0.0, 0.05).unwrap();
        let z: Vec<f64> = xy
            .iter()
            .map(|p| 0.01 * p[0] * p[1] + n.sample(&mut rng))
            .collect();
        let (l0, _) = fit(&xy, &z, Smoothing::Auto, 0.001).unwrap();
        assert_eq!(l0, 0.0);
        let (l, t) = fit(&xy, &z, Smoothing::Auto, 0.05).unwrap();
        let r = t.sample_residual_rms(l);
        assert!(l > 0.0 && (r - 0.05).abs() < 0.01, "λ {l}, residual {r}");
    }
}
