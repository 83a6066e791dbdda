//! The thin-plate spline: the radial basis function interpolant of Carr, Fright and Beatson,
//! "Interpolation with radial basis functions for medical imaging" (the reference \[Carr97\] of
//! Carr, Gee, Prager and Dalton, "Quantitative visualisation of surfaces from volumetric
//! data", for its prosthesis fit).
//!
//! `f(p) = a₀ + a₁x + a₂y + Σᵢ wᵢ φ(|p − pᵢ|)` with `φ(r) = r² ln r`, the function of least
//! bending energy `∬ f_xx² + 2f_xy² + f_yy²` through the samples. The weights solve the dense
//! saddle-point system `[K + λI, P; Pᵀ, 0] [w; a] = [z; 0]`, with `K_ij = φ(|pᵢ − pⱼ|)` in
//! millimetres and `P` the rows `(1, xᵢ, yᵢ)`; `λ ≥ 0` trades closeness to the samples for
//! smoothness (λ = 0: exact through every sample). The system is solved by LU with partial
//! pivoting, its trailing updates in parallel row by row (the same arithmetic for any thread
//! count). Coordinates are centred on the samples' centroid before the solve, which leaves
//! the spline unchanged and keeps `P` well scaled.

use rayon::prelude::*;

use super::FillError;

/// The TPS kernel `r² ln r`, continuous at 0.
#[inline]
pub fn kernel(r2: f64) -> f64 {
    if r2 <= 0.0 {
        0.0
    } else {
        0.5 * r2 * r2.ln()
    }
}

/// A fitted thin-plate spline over image-plane points (mm).
#[derive(Debug, Clone)]
pub struct Tps {
    centre: [f64; 2],
    /// Centres relative to `centre`.
    points: Vec<[f64; 2]>,
    weights: Vec<f64>,
    affine: [f64; 3],
}

impl Tps {
    /// Fits samples `(x, y) → z`, `smoothing` = λ (mm², ≥ 0).
    pub fn fit(xy: &[[f64; 2]], z: &[f64], smoothing: f64) -> Result<Tps, FillError> {
        let n = xy.len();
        if n < 3 || z.len() != n {
            return Err(FillError::Solve(format!(
                "a thin-plate spline needs at least 3 samples, got {n}"
            )));
        }
        let inv = 1.0 / n as f64;
        let centre = xy
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0] * inv, a[1] + p[1] * inv]);
        let points: Vec<[f64; 2]> = xy
            .iter()
            .map(|p| [p[0] - centre[0], p[1] - centre[1]])
            .collect();
        let m = n + 3;
        let mut a = vec![0.0; m * m];
        a.par_chunks_mut(m).enumerate().for_each(|(i, row)| {
            if i < n {
                let p = points[i];
                for (j, q) in points.iter().enumerate() {
                    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                    row[j] = kernel(dx * dx + dy * dy);
                }
                row[i] += smoothing;
                row[n] = 1.0;
                row[n + 1] = p[0];
                row[n + 2] = p[1];
            } else {
                let k = i - n;
                for (j, q) in points.iter().enumerate() {
                    row[j] = [1.0, q[0], q[1]][k];
                }
            }
        });
        let mut b: Vec<f64> = z.to_vec();
        b.extend([0.0; 3]);
        solve_lu(&mut a, &mut b, m)?;
        Ok(Tps {
            centre,
            points,
            weights: b[..n].to_vec(),
            affine: [b[n], b[n + 1], b[n + 2]],
        })
    }

    /// The spline's value at (x, y).
    pub fn value(&self, x: f64, y: f64) -> f64 {
        self.value_grad(x, y).0
    }

    /// Value and analytic gradient `(∂f/∂x, ∂f/∂y)` at (x, y):
    /// `∇φ(|p − pᵢ|) = (p − pᵢ)(2 ln r + 1)`.
    pub fn value_grad(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        let (x, y) = (x - self.centre[0], y - self.centre[1]);
        let [a0, a1, a2] = self.affine;
        let (mut v, mut gx, mut gy) = (a0 + a1 * x + a2 * y, a1, a2);
        for (q, &w) in self.points.iter().zip(&self.weights) {
            let (dx, dy) = (x - q[0], y - q[1]);
            let r2 = dx * dx + dy * dy;
            if r2 > 0.0 {
                let l = r2.ln();
                v += w * 0.5 * r2 * l;
                let g = w * (l + 1.0);
                gx += g * dx;
                gy += g * dy;
            }
        }
        (v, [gx, gy])
    }

    /// RMS distance of the fit from its samples, `λ·|wᵢ|` (the first block row of the
    /// system), for the λ it was fitted with.
    pub fn sample_residual_rms(&self, lambda: f64) -> f64 {
        let n = self.weights.len().max(1) as f64;
        lambda * (self.weights.iter().map(|w| w * w).sum::<f64>() / n).sqrt()
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Solves `a x = b` in place (`b` becomes `x`) for a dense row-major `m × m` matrix by LU
/// with partial pivoting.
pub fn solve_lu(a: &mut [f64], b: &mut [f64], m: usize) -> Result<(), FillError> {
    let scale = a.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    for k in 0..m {
        let (p, pv) = (k..m)
            .map(|i| (i, a[i * m + k].abs()))
            .fold((k, -1.0), |best, c| if c.1 > best.1 { c } else { best });
        if pv.is_nan() || pv <= scale * 1e-14 {
            return Err(FillError::Solve(format!(
                "singular system at column {k} of {m} (samples collinear or repeated?)"
            )));
        }
        if p != k {
            for j in 0..m {
                a.swap(k * m + j, p * m + j);
            }
            b.swap(k, p);
        }
        let (top, bottom) = a.split_at_mut((k + 1) * m);
        let pivot_row = &top[k * m..];
        let d = pivot_row[k];
        let factors: Vec<f64> = bottom
            .par_chunks_mut(m)
            .map(|row| {
                let l = row[k] / d;
                if l != 0.0 {
                    for (x, &u) in row[k + 1..].iter_mut().zip(&pivot_row[k + 1..]) {
                        *x -= l * u;
                    }
                }
                row[k] = l;
                l
            })
            .collect();
        let bk = b[k];
        for (bi, l) in b[k + 1..].iter_mut().zip(factors) {
            *bi -= l * bk;
        }
    }
    for k in (0..m).rev() {
        let s: f64 = (k + 1..m).map(|j| a[k * m + j] * b[j]).sum();
        b[k] = (b[k] - s) / a[k * m + k];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice() -> Vec<[f64; 2]> {
        let mut v = Vec::new();
        for i in 0..7 {
            for j in 0..6 {
                // A jittered lattice: no three samples conspire to make the system singular.
                v.push([
                    i as f64 * 3.0 + 0.3 * ((i * 7 + j * 3) % 5) as f64,
                    j as f64 * 2.5 + 0.2 * ((i * 2 + j * 5) % 7) as f64,
                ]);
            }
        }
        v
    }

    #[test]
    fn reproduces_planes_exactly() {
        let xy = lattice();
        let z: Vec<f64> = xy.iter().map(|p| 4.0 + 0.3 * p[0] - 0.7 * p[1]).collect();
        for lambda in [0.0, 5.0] {
            let t = Tps::fit(&xy, &z, lambda).unwrap();
            assert!(t.weights.iter().all(|w| w.abs() < 1e-9), "{:?}", t.weights);
            for (x, y) in [(1.5, 2.0), (30.0, -4.0), (10.0, 10.0)] {
                let (v, g) = t.value_grad(x, y);
                assert!((v - (4.0 + 0.3 * x - 0.7 * y)).abs() < 1e-9);
                assert!((g[0] - 0.3).abs() < 1e-9 && (g[1] + 0.7).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn reproduces_its_own_kernel() {
        // A TPS whose weights satisfy the three moment conditions (Σw = Σwx = Σwy = 0),
        // sampled at its own centres and elsewhere, is fitted back exactly everywhere.
        let pts = [[1.1, 1.3], [11.1, 1.3], [1.1, 11.3], [11.1, 11.3]];
        let truth = Tps {
            centre: [0.0, 0.0],
            points: pts.to_vec(),
            weights: vec![0.01, -0.01, -0.01, 0.01],
            affine: [2.0, 0.1, -0.05],
        };
        let mut xy = lattice();
        xy.extend(pts);
        let z: Vec<f64> = xy.iter().map(|p| truth.value(p[0], p[1])).collect();
        let fit = Tps::fit(&xy, &z, 0.0).unwrap();
        for i in 0..50 {
            let (x, y) = (0.37 * i as f64, 0.23 * i as f64);
            assert!(
                (fit.value(x, y) - truth.value(x, y)).abs() < 1e-7,
                "at ({x}, {y})"
            );
        }
    }

    #[test]
    fn exact_through_samples_without_smoothing_and_near_with() {
        let xy = lattice();
        let z: Vec<f64> = xy
            .iter()
            .map(|p| (p[0] * 0.3).sin() + 0.05 * p[1] * p[1])
            .collect();
        let t = Tps::fit(&xy, &z, 0.0).unwrap();
        for (p, zi) in xy.iter().zip(&z) {
            assert!((t.value(p[0], p[1]) - zi).abs() < 1e-9);
        }
        let s = Tps::fit(&xy, &z, 50.0).unwrap();
        let off = xy
            .iter()
            .zip(&z)
            .map(|(p, zi)| (s.value(p[0], p[1]) - zi).abs())
            .fold(0.0, f64::max);
        assert!(off > 1e-3, "smoothing leaves the samples ({off})");
    }

    #[test]
    fn gradient_is_the_derivative() {
        let xy = lattice();
        let z: Vec<f64> = xy.iter().map(|p| (p[0] * 0.2).cos() * p[1]).collect();
        let t = Tps::fit(&xy, &z, 0.0).unwrap();
        let h = 1e-5;
        for (x, y) in [(4.1, 3.3), (9.7, 8.2), (0.0, 0.0)] {
            let (_, g) = t.value_grad(x, y);
            let gx = (t.value(x + h, y) - t.value(x - h, y)) / (2.0 * h);
            let gy = (t.value(x, y + h) - t.value(x, y - h)) / (2.0 * h);
            assert!((g[0] - gx).abs() < 1e-5 && (g[1] - gy).abs() < 1e-5);
        }
    }

    #[test]
    fn collinear_samples_are_refused() {
        let xy: Vec<[f64; 2]> = (0..5).map(|i| [i as f64, 2.0 * i as f64]).collect();
        let z = vec![1.0; 5];
        assert!(matches!(Tps::fit(&xy, &z, 0.0), Err(FillError::Solve(_))));
    }
}
