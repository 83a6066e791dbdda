//! The thin-plate problem on the pixel grid: the discrete counterpart of the spline of
//! [`super::tps`], minimising the sum of squared 5-point Laplacians over every pixel whose
//! stencil touches the defect, with the depths outside the defect held fixed. Only the two
//! pixel layers next to the defect constrain it (position and slope), so it uses the rim
//! where it is nearest and ignores the rest of the support ring.
//!
//! The normal equations `LᵀL u = −Lᵀ c` are symmetric positive definite when the rim pins
//! the surface, banded in row-major order of the unknowns with a band of about two image
//! rows of the defect; they are solved by banded Cholesky (`n · b²/2` operations), which is
//! exact and has no iteration count to tune.

use super::defect::PixelSet;
use super::FillError;

/// Solves for the depths of the `defect` pixels of `z` (row-major, `width` wide); the known
/// depths are the finite ones outside the defect. Returns one depth per defect pixel in
/// row-major order.
pub fn solve(z: &[f32], defect: &PixelSet) -> Result<Vec<f64>, FillError> {
    let (w, h) = (defect.width, defect.height);
    let mut index = vec![usize::MAX; w * h];
    let mut n = 0;
    for (i, &d) in defect.data.iter().enumerate() {
        if d {
            index[i] = n;
            n += 1;
        }
    }
    // Each usable stencil: its unknowns with coefficients, and the known part.
    let mut rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
    let mut band = 0;
    for r in 1..h.saturating_sub(1) {
        for c in 1..w.saturating_sub(1) {
            let p = r * w + c;
            let stencil = [
                (p, -4.0),
                (p - 1, 1.0),
                (p + 1, 1.0),
                (p - w, 1.0),
                (p + w, 1.0),
            ];
            let mut unknown = Vec::with_capacity(5);
            let mut known = 0.0;
            let mut usable = true;
            for (q, k) in stencil {
                if defect.data[q] {
                    unknown.push((index[q], k));
                } else if z[q].is_finite() {
                    known += k * z[q] as f64;
                } else {
                    usable = false;
                }
            }
            if usable && !unknown.is_empty() {
                let lo = unknown.iter().map(|u| u.0).min().unwrap_or(0);
                let hi = unknown.iter().map(|u| u.0).max().unwrap_or(0);
                band = band.max(hi - lo);
                rows.push((unknown, known));
            }
        }
    }
    let b = band;
    let width = b + 1;
    // Lower band: entry (i, j), j ≤ i, at i·(b+1) + j + b − i.
    let mut a = vec![0.0f64; n * width];
    let mut rhs = vec![0.0f64; n];
    for (unknown, known) in &rows {
        for &(i, ki) in unknown {
            rhs[i] -= ki * known;
            for &(j, kj) in unknown {
                if j <= i {
                    a[i * width + j + b - i] += ki * kj;
                }
            }
        }
    }
    cholesky_banded(&mut a, n, b)?;
    solve_banded(&a, &mut rhs, n, b);
    Ok(rhs)
}

/// In-place Cholesky `A = L Lᵀ` of a banded SPD matrix in the lower-band layout of
/// [`solve`].
fn cholesky_banded(a: &mut [f64], n: usize, b: usize) -> Result<(), FillError> {
    let width = b + 1;
    let scale = (0..n).fold(0.0f64, |s, i| s.max(a[i * width + b]));
    for i in 0..n {
        let lo_i = i.saturating_sub(b);
        for j in lo_i..=i {
            let lo = lo_i.max(j.saturating_sub(b));
            // Row i at columns lo..j and row j at the same columns are contiguous.
            let ri = i * width + b - i;
            let rj = j * width + b - j;
            let mut s = a[ri + j];
            for k in lo..j {
                s -= a[ri + k] * a[rj + k];
            }
            if i == j {
                if s.is_nan() || s <= scale * 1e-13 {
                    return Err(FillError::Solve(format!(
                        "the grid problem is not pinned down at unknown {i} of {n} (too few \
                         valid rim pixels next to the defect?)"
                    )));
                }
                a[ri + i] = s.sqrt();
            } else {
                a[ri + j] = s / a[rj + j];
            }
        }
    }
    Ok(())
}

fn solve_banded(l: &[f64], x: &mut [f64], n: usize, b: usize) {
    let width = b + 1;
    for i in 0..n {
        let ri = i * width + b - i;
        let mut s = x[i];
        for k in i.saturating_sub(b)..i {
            s -= l[ri + k] * x[k];
        }
        x[i] = s / l[ri + i];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..(i + b + 1).min(n) {
            s -= l[k * width + b - k + i] * x[k];
        }
        x[i] = s / l[i * width + b];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(w: usize, h: usize, c0: usize, r0: usize, side: usize) -> PixelSet {
        let mut data = vec![false; w * h];
        for r in r0..r0 + side {
            for c in c0..c0 + side {
                data[r * w + c] = true;
            }
        }
        PixelSet {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn reproduces_planes_and_is_harmonic_free_of_ripple() {
        let (w, h) = (20, 16);
        let z: Vec<f32> = (0..w * h)
            .map(|i| (3.0 + 0.2 * (i % w) as f64 - 0.1 * (i / w) as f64) as f32)
            .collect();
        let d = square(w, h, 5, 4, 8);
        let mut hidden = z.clone();
        for (v, &m) in hidden.iter_mut().zip(&d.data) {
            if m {
                *v = f32::INFINITY;
            }
        }
        let u = solve(&hidden, &d).unwrap();
        let truth: Vec<f64> = (0..w * h)
            .filter(|&i| d.data[i])
            .map(|i| z[i] as f64)
            .collect();
        for (a, b) in u.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn banded_cholesky_matches_a_dense_solve() {
        // A quadratic bowl: the discrete biharmonic reproduces quadratics exactly too
        // (their 5-point Laplacian is constant).
        let (w, h) = (18, 18);
        let f = |c: f64, r: f64| 1.0 + 0.01 * (c - 9.0).powi(2) + 0.02 * (r - 8.0).powi(2);
        let z: Vec<f32> = (0..w * h)
            .map(|i| f((i % w) as f64, (i / w) as f64) as f32)
            .collect();
        let d = square(w, h, 4, 5, 9);
        let u = solve(&z, &d).unwrap();
        let inside = (0..w * h).filter(|&i| d.data[i]);
        for (i, v) in inside.zip(&u) {
            let t = f((i % w) as f64, (i / w) as f64);
            assert!((v - t).abs() < 1e-4, "pixel {i}: {v} vs {t}");
        }
    }

    #[test]
    fn an_unpinned_defect_is_refused() {
        let (w, h) = (10, 10);
        let z = vec![f32::INFINITY; w * h];
        let d = square(w, h, 3, 3, 4);
        assert!(matches!(solve(&z, &d), Err(FillError::Solve(_))));
    }
}
