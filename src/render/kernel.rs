//! One-dimensional reconstruction kernels: the Mitchell–Netravali BC-spline family and the
//! linear (tent) kernel, as cubic polynomial weights over four taps.
//!
//! For a sample position `x = i + t` with `t ∈ [0, 1)`, the value is
//! `w0(t)·c[i-1] + w1(t)·c[i] + w2(t)·c[i+1] + w3(t)·c[i+2]` where the weights are the kernel
//! `k` evaluated at distances `t+1, t, 1-t, 2-t`. Expanding the two cubic pieces of the BC
//! kernel in `t` gives `w = M·[1, t, t², t³]` with (all over 6)
//!
//! ```text
//! w0:  B        -3B-6C     3B+12C        -B-6C
//! w1:  6-2B      0        -18+12B+6C     12-9B-6C
//! w2:  B         3B+6C     18-15B-12C   -12+9B+6C
//! w3:  0         0        -6C            B+6C
//! ```
//!
//! Every column but the first sums to zero and the first to 6, so the weights form a
//! partition of unity for any B, C, and the derivative weights sum to zero.
//!
//! The default B-spline (B=1, C=0, `bspline`) is the one of Carr, Gee, Prager and Dalton,
//! "Quantitative visualisation of surfaces from volumetric data" (Sec. 3): the voxel values
//! themselves are its control points, so the spline does not pass through them, stays inside
//! the convex hull of the 64 voxels of its support (weights non-negative, summing to one) and
//! smooths partial-volume ripples. It reproduces linear functions only.
//!
//! `bspline-prefiltered` departs from the paper: each axis is prefiltered with the 3-tap
//! `[−1/6, 4/3, −1/6]` first, i.e. `c = s − δ²s/6`. For a cubic polynomial `p` the central
//! second difference equals `p''` exactly, and the uniform cubic B-spline with coefficients
//! `p − p''/6` reproduces `p` exactly; hence the prefiltered B-spline reproduces cubics and has
//! 4th-order approximation, while keeping the B-spline's smoothness (C²). Its coefficients can
//! leave the data's range, so the convex-hull property holds on them, not on the voxels.
//! `isomill bench render` charts both against the analytic surface.

use crate::render::Interpolant;

/// A 4-tap piecewise-cubic kernel in matrix form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kernel {
    /// `w[i](t) = Σ_j m[i][j]·t^j`.
    pub m: [[f64; 4]; 4],
    /// Whether the samples are prefiltered with `[−1/6, 4/3, −1/6]` per axis.
    pub prefilter: bool,
    /// First and last tap (of 0..4) that can have a non-zero weight: the support of a cell.
    pub taps: (usize, usize),
    /// An upper bound of `Σ_i |w_i(t)|` over `t ∈ [0, 1]` (1 for non-negative kernels).
    pub abs_sum: f64,
    /// Whether every weight is non-negative and `w0, w1` decrease while `w2, w3` increase on
    /// [0, 1] (B-spline, tent): then a weight's maximum over a sub-range sits at its end.
    pub monotone: bool,
}

impl Kernel {
    pub fn new(interpolant: Interpolant) -> Kernel {
        match interpolant.bc() {
            None => {
                let m = [
                    [0.0; 4],
                    [1.0, -1.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0, 0.0],
                    [0.0; 4],
                ];
                Kernel::from_matrix(m, false, (1, 2))
            }
            Some((b, c)) => {
                let s = 1.0 / 6.0;
                let m = [
                    [
                        b * s,
                        (-3.0 * b - 6.0 * c) * s,
                        (3.0 * b + 12.0 * c) * s,
                        (-b - 6.0 * c) * s,
                    ],
                    [
                        (6.0 - 2.0 * b) * s,
                        0.0,
                        (-18.0 + 12.0 * b + 6.0 * c) * s,
                        (12.0 - 9.0 * b - 6.0 * c) * s,
                    ],
                    [
                        b * s,
                        (3.0 * b + 6.0 * c) * s,
                        (18.0 - 15.0 * b - 12.0 * c) * s,
                        (-12.0 + 9.0 * b + 6.0 * c) * s,
                    ],
                    [0.0, 0.0, -6.0 * c * s, (b + 6.0 * c) * s],
                ];
                let prefilter = matches!(interpolant, Interpolant::BSplinePrefiltered);
                Kernel::from_matrix(m, prefilter, (0, 3))
            }
        }
    }

    fn from_matrix(m: [[f64; 4]; 4], prefilter: bool, taps: (usize, usize)) -> Kernel {
        let mut k = Kernel {
            m,
            prefilter,
            taps,
            abs_sum: 1.0,
            monotone: false,
        };
        k.abs_sum = k.abs_sum_bound();
        k.monotone = k.nonnegative() && k.monotone_weights();
        k
    }

    /// The four weights at `t`.
    #[inline]
    pub fn weights(&self, t: f64) -> [f64; 4] {
        let m = &self.m;
        let f = |r: &[f64; 4]| ((r[3] * t + r[2]) * t + r[1]) * t + r[0];
        [f(&m[0]), f(&m[1]), f(&m[2]), f(&m[3])]
    }

    /// The derivatives of the four weights with respect to `t`.
    #[inline]
    pub fn dweights(&self, t: f64) -> [f64; 4] {
        let m = &self.m;
        let f = |r: &[f64; 4]| (3.0 * r[3] * t + 2.0 * r[2]) * t + r[1];
        [f(&m[0]), f(&m[1]), f(&m[2]), f(&m[3])]
    }

    /// The weights as cubics in `s` when `t = a + b·s`: `out[i][j]` is the coefficient of
    /// `s^j` in `w_i(a + b·s)`. This is what makes the tricubic a polynomial along a ray.
    #[inline]
    pub fn weights_along(&self, a: f64, b: f64) -> [[f64; 4]; 4] {
        // Powers of (a + b s) in the s basis.
        let a2 = a * a;
        let b2 = b * b;
        let p = [
            [1.0, 0.0, 0.0, 0.0],
            [a, b, 0.0, 0.0],
            [a2, 2.0 * a * b, b2, 0.0],
            [a2 * a, 3.0 * a2 * b, 3.0 * a * b2, b2 * b],
        ];
        let mut out = [[0.0; 4]; 4];
        for (o, row) in out.iter_mut().zip(self.m.iter()) {
            for (j, pj) in p.iter().enumerate() {
                let r = row[j];
                for q in 0..4 {
                    o[q] += r * pj[q];
                }
            }
        }
        out
    }

    /// A rigorous upper bound of `max_{t∈[0,1]} Σ_i |w_i(t)|`: the maximum over a dense grid of
    /// `t` plus the largest change possible between grid points, `L·h/2`, where `L` bounds the
    /// derivative of the sum (`Σ_i Σ_j j·|m_ij|`).
    fn abs_sum_bound(&self) -> f64 {
        const N: usize = 65536;
        let mut best: f64 = 0.0;
        for s in 0..=N {
            let w = self.weights(s as f64 / N as f64);
            best = best.max(w.iter().map(|v| v.abs()).sum());
        }
        let lip: f64 = self
            .m
            .iter()
            .map(|r| r[1].abs() + 2.0 * r[2].abs() + 3.0 * r[3].abs())
            .sum();
        let bound = best + lip * 0.5 / N as f64;
        // Non-negative kernels sum to exactly 1; the margin would only blur the bounds.
        if self.nonnegative() {
            1.0
        } else {
            bound
        }
    }

    /// Whether `w0, w1` are non-increasing and `w2, w3` non-decreasing on [0, 1], decided
    /// from the Bernstein coefficients of the derivatives (degree 2; sufficient condition).
    fn monotone_weights(&self) -> bool {
        self.m.iter().enumerate().all(|(i, r)| {
            // w' = r1 + 2 r2 t + 3 r3 t²; Bernstein coefficients on [0, 1].
            let b = [r[1], r[1] + r[2], r[1] + 2.0 * r[2] + 3.0 * r[3]];
            if i < 2 {
                b.iter().all(|&v| v <= 1e-15)
            } else {
                b.iter().all(|&v| v >= -1e-15)
            }
        })
    }

    /// Whether every weight is non-negative on [0, 1], decided exactly for cubics by checking
    /// the Bernstein coefficients (a sufficient condition; all the non-negative kernels used
    /// here, tent and B-spline, pass it).
    fn nonnegative(&self) -> bool {
        self.m.iter().all(|r| {
            // Monomial to Bernstein (degree 3) on [0, 1].
            let b0 = r[0];
            let b1 = r[0] + r[1] / 3.0;
            let b2 = r[0] + 2.0 * r[1] / 3.0 + r[2] / 3.0;
            let b3 = r[0] + r[1] + r[2] + r[3];
            [b0, b1, b2, b3].iter().all(|&v| v >= -1e-15)
        })
    }
}

/// Prefilters one line of samples in place with `[−1/6, 4/3, −1/6]`, edges clamped.
pub fn prefilter_line(line: &mut [f32], scratch: &mut Vec<f32>) {
    scratch.clear();
    scratch.extend_from_slice(line);
    prefilter_row(line, scratch);
}

/// [`prefilter_line`] from `src` into `out` (same length), with no copy.
pub fn prefilter_row(out: &mut [f32], s: &[f32]) {
    let n = s.len();
    assert_eq!(out.len(), n, "prefilter_row: lengths differ");
    if n < 2 {
        out.copy_from_slice(s);
        return;
    }
    let f = |l: f32, h: f32, r: f32| (4.0 / 3.0) * h - (l + r) * (1.0 / 6.0);
    out[0] = f(s[0], s[0], s[1]);
    for (o, w) in out[1..n - 1].iter_mut().zip(s.windows(3)) {
        *o = f(w[0], w[1], w[2]);
    }
    out[n - 1] = f(s[n - 2], s[n - 1], s[n - 1]);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all() -> Vec<Interpolant> {
        vec![
            Interpolant::Trilinear,
            Interpolant::BSpline,
            Interpolant::BSplinePrefiltered,
            Interpolant::CatmullRom,
            Interpolant::Mitchell,
            Interpolant::Bc { b: 1.0, c: 0.0 },
            Interpolant::Bc { b: 0.2, c: 0.7 },
        ]
    }

    #[test]
    fn partition_of_unity() {
        for ip in all() {
            let k = Kernel::new(ip);
            for s in 0..=100 {
                let t = s as f64 / 100.0;
                let w: f64 = k.weights(t).iter().sum();
                let d: f64 = k.dweights(t).iter().sum();
                assert!((w - 1.0).abs() < 1e-14, "{ip}: Σw = {w} at {t}");
                assert!(d.abs() < 1e-13, "{ip}: Σw' = {d} at {t}");
            }
        }
    }

    #[test]
    fn derivative_weights_match_finite_differences() {
        for ip in all() {
            let k = Kernel::new(ip);
            for s in 1..100 {
                let t = s as f64 / 100.0;
                let h = 1e-6;
                let (p, m) = (k.weights(t + h), k.weights(t - h));
                let d = k.dweights(t);
                for i in 0..4 {
                    let fd = (p[i] - m[i]) / (2.0 * h);
                    assert!((fd - d[i]).abs() < 1e-8, "{ip} tap {i} at {t}");
                }
            }
        }
    }

    #[test]
    fn weights_along_a_line_compose() {
        let k = Kernel::new(Interpolant::Mitchell);
        let (a, b) = (0.3, -0.25);
        let w = k.weights_along(a, b);
        for s in [0.0, 0.4, 1.0] {
            let direct = k.weights(a + b * s);
            for i in 0..4 {
                let v = ((w[i][3] * s + w[i][2]) * s + w[i][1]) * s + w[i][0];
                assert!((v - direct[i]).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn abs_sum_bounds_and_exactness() {
        assert_eq!(Kernel::new(Interpolant::BSpline).abs_sum, 1.0);
        assert_eq!(Kernel::new(Interpolant::Trilinear).abs_sum, 1.0);
        for ip in [Interpolant::CatmullRom, Interpolant::Mitchell] {
            let k = Kernel::new(ip);
            assert!(k.abs_sum > 1.0, "{ip} has negative lobes");
            // Dense independent check that the bound holds.
            for s in 0..=100_000 {
                let w = k.weights(s as f64 / 100_000.0);
                let a: f64 = w.iter().map(|v| v.abs()).sum();
                assert!(a <= k.abs_sum, "{ip}: {a} > {}", k.abs_sum);
            }
        }
        // Catmull-Rom's absolute weight sum peaks at t = 1/2: 1.25.
        let cr = Kernel::new(Interpolant::CatmullRom).abs_sum;
        assert!((cr - 1.25).abs() < 1e-3, "{cr}");
    }

    #[test]
    fn monotone_kernels() {
        assert!(Kernel::new(Interpolant::BSpline).monotone);
        assert!(Kernel::new(Interpolant::BSplinePrefiltered).monotone);
        assert!(Kernel::new(Interpolant::Bc { b: 1.0, c: 0.0 }).monotone);
        assert!(Kernel::new(Interpolant::Trilinear).monotone);
        assert!(!Kernel::new(Interpolant::CatmullRom).monotone);
        assert!(!Kernel::new(Interpolant::Mitchell).monotone);
        let k = Kernel::new(Interpolant::BSpline);
        for s in 0..100 {
            let (a, b) = (
                k.weights(s as f64 / 100.0),
                k.weights((s + 1) as f64 / 100.0),
            );
            assert!(b[0] <= a[0] && b[1] <= a[1] && b[2] >= a[2] && b[3] >= a[3]);
        }
    }

    #[test]
    fn only_the_prefiltered_bspline_prefilters() {
        assert!(Kernel::new(Interpolant::BSplinePrefiltered).prefilter);
        for ip in all()
            .into_iter()
            .filter(|&i| i != Interpolant::BSplinePrefiltered)
        {
            assert!(!Kernel::new(ip).prefilter, "{ip}");
        }
        // The paper's B-spline is bc:1,0 exactly.
        assert_eq!(
            Kernel::new(Interpolant::BSpline),
            Kernel::new(Interpolant::Bc { b: 1.0, c: 0.0 })
        );
    }

    #[test]
    fn catmull_rom_interpolates() {
        let k = Kernel::new(Interpolant::CatmullRom);
        assert_eq!(k.weights(0.0), [0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn prefilter_clamps_edges() {
        let mut v = vec![1.0f32, 1.0, 4.0, 1.0];
        prefilter_line(&mut v, &mut Vec::new());
        let e = |a: f32, b: f32, c: f32| (4.0 / 3.0) * b - (a + c) * (1.0 / 6.0);
        assert_eq!(
            v,
            vec![
                e(1.0, 1.0, 1.0),
                e(1.0, 1.0, 4.0),
                e(1.0, 4.0, 1.0),
                e(4.0, 1.0, 1.0)
            ]
        );
    }
}
