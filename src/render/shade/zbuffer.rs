//! Slopes of the surface from depths alone ("z-buffer shading"): the algorithm of Fig. 10 and
//! Appendix A of Carr, Gee, Prager and Dalton, "Quantitative visualisation of surfaces from
//! volumetric data", case for case and in its order ([`axis_slope`], `--shading zbuffer`), and
//! isomill's own reading of the cases for comparison ([`axis_slope_isomill`],
//! `--shading zbuffer-isomill`).
//!
//! # Angles
//! Per pixel and per image axis the backward, forward and central differences are expressed
//! as angles (pixels are equally spaced here, `ps` apart):
//!
//! ```text
//! θb = atan((z_c − z_b) / ps)      θf = atan((z_f − z_c) / ps)      θc = atan((z_f − z_b) / 2ps)
//! ```
//!
//! all in (−π/2, π/2): the slope dz/du along the axis, 0 for a surface facing the viewer,
//! positive when the surface recedes in the forward direction. The paper measures its angles in
//! (π/2, 3π/2) ("where π/2 < θb, θf < 3π/2") and uses their tangents as the slopes. `tan` has
//! period π, so a paper angle is `π + θ` with θ ours, and `tan` of both is the same slope;
//! the difference |θb − θf| is the same in both. Its tests `|θ| > θmax` (θmax = 65° "found to
//! produce good results") and `θf·θb < 0` cannot hold literally for angles in (π/2, 3π/2),
//! which are all positive and all above 65°; they are read on the deviation from the flat
//! direction π, which is our θ: "steeper than θmax" is `|θ| > θmax`, "opposite sign" is
//! `θf·θb < 0` on ours.
//!
//! # The nine cases (Fig. 10), tried in order, the first that holds decides
//!
//! | # | condition | slope | paper's choice |
//! |---|---|---|---|
//! | 1 | z(i−1) and z(i+1) undefined | 0 | 0 |
//! | 2 | z(i−1) undefined | tan θf (forward) | printed tan θb, read below |
//! | 3 | z(i+1) undefined | tan θb (backward) | printed tan θf, read below |
//! | 4 | \|θb − θf\| < Δθmax | tan θc (central) | tan θc |
//! | 5 | \|θf\| > θmax, \|θb\| > θmax, θf·θb < 0 | 0 | 0 |
//! | 6 | \|θf\| > θmax, \|θb\| > θmax, θf·θb ≥ 0 | tan θc (central) | tan θc |
//! | 7 | \|θf\| > θmax | tan θb (backward) | tan θb |
//! | 8 | \|θb\| > θmax | tan θf (forward) | tan θf |
//! | 9 | default | tan θc (central) | tan θc |
//!
//! θmax is 65° and Δθmax 20° by default ([`ZBufferParams`]). "Undefined" is a neighbour whose
//! ray missed (a non-finite depth); a neighbour outside the image counts as undefined.
//!
//! Cases 2 and 3 as printed name the undefined side and then use the difference across it:
//! with z(i−1) undefined, θb, which the paper defines from the "backward z_i − z_{i−1}"
//! difference, cannot be evaluated. The paper says the first three cases "deal with the
//! possibility of one or both of the adjacent Z-values being undefined, which occurs when the
//! corresponding ray does not intersect a surface", so they are read as using the one
//! difference that exists: the forward one in case 2 and the backward one in case 3. The
//! conditions are kept as printed, so case numbers match the table. The one-sided difference is
//! used whatever its steepness, as printed.
//!
//! Cases 7 and 8 follow the table's rows: a steep forward difference is taken as a
//! discontinuity in [x_i, x_{i+1}] and the backward difference is used (case 7), and
//! conversely (case 8). The paper's prose numbers them the other way round ("either in the
//! interval [x_{i−1}, x_i] (case 7) or [x_i, x_{i+1}] (case 8)"); the two are exclusive once
//! cases 5 and 6 are past, so only the numbering differs, and the table's numbering is used.
//! Case 4 comes before the steepness tests, as printed and as the text says: below Δθmax "no
//! discontinuity is deemed to have occurred ... regardless of whether the gradients ... exceed
//! the threshold θmax".
//!
//! # The isomill variant (`zbuffer-isomill`)
//! The same angles and thresholds, with other choices and another order:
//!
//! | # | condition (first that holds) | slope used | why |
//! |---|---|---|---|
//! | 1 | neither neighbour is a hit | 0 (flat) | isolated along this axis: no information |
//! | 2 | only one neighbour is a hit, its angle ≤ θmax | that one-sided difference | silhouette of a smooth surface |
//! | 3 | only one neighbour is a hit, its angle > θmax | 0 (flat) | the only neighbour lies across a jump |
//! | 4 | \|θb\| > θmax and \|θf\| > θmax, opposite signs | 0 (flat) | spike or pit: the pixel stands alone |
//! | 5 | \|θb\| > θmax and \|θf\| > θmax, same sign | the one-sided difference of smaller \|θ\| | steep wall seen nearly edge-on |
//! | 6 | only \|θb\| > θmax | forward difference | single discontinuity behind |
//! | 7 | only \|θf\| > θmax | backward difference | single discontinuity ahead |
//! | 8 | \|θb − θf\| < Δθmax | central difference | smooth surface |
//! | 9 | otherwise (\|θb − θf\| ≥ Δθmax, neither steep) | the one-sided difference of smaller \|θ\| (backward on a tie) | small step or crease |
//!
//! It differs from the paper's in testing steepness before the angle jump (a smooth surface
//! seen obliquely, steeper than θmax on both sides, takes the flatter one-sided difference, not
//! the central one), in refusing a steep single neighbour (case 3), in taking the flatter
//! one-sided difference on a steep wall (case 5) and at a crease (case 9).
//!
//! Both return tan θ of the chosen angle, i.e. a depth difference over the pixel distance.

use super::ShadeError;

/// The two thresholds of the case table, in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZBufferParams {
    /// One-sided angles steeper than this cross a discontinuity.
    pub theta_max_deg: f64,
    /// Backward and forward angles closer than this describe a smooth surface.
    pub delta_theta_max_deg: f64,
}

impl Default for ZBufferParams {
    fn default() -> Self {
        ZBufferParams {
            theta_max_deg: 65.0,
            delta_theta_max_deg: 20.0,
        }
    }
}

impl ZBufferParams {
    pub fn validate(&self) -> Result<(), ShadeError> {
        let t = self.theta_max_deg;
        if !(t.is_finite() && t > 0.0 && t < 90.0) {
            return Err(ShadeError::Option {
                field: "theta_max",
                message: format!("{t}° must lie strictly between 0° and 90°"),
            });
        }
        let d = self.delta_theta_max_deg;
        if !(d.is_finite() && d > 0.0 && d <= 180.0) {
            return Err(ShadeError::Option {
                field: "delta_theta_max",
                message: format!("{d}° must lie in (0°, 180°]"),
            });
        }
        Ok(())
    }
}

/// Which case of the paper's Fig. 10 decided a slope (numbered as there).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// 1: both neighbours undefined.
    BothUndefined = 1,
    /// 2: z(i−1) undefined: forward difference.
    BackUndefined = 2,
    /// 3: z(i+1) undefined: backward difference.
    ForwardUndefined = 3,
    /// 4: |θb − θf| < Δθmax: central difference.
    Smooth = 4,
    /// 5: both steeper than θmax with opposite signs (a spike or a pit): 0.
    Spike = 5,
    /// 6: both steeper than θmax with the same sign: central difference.
    Wall = 6,
    /// 7: |θf| > θmax (a discontinuity ahead): backward difference.
    StepAhead = 7,
    /// 8: |θb| > θmax (a discontinuity behind): forward difference.
    StepBehind = 8,
    /// 9: the default: central difference.
    Default = 9,
}

/// A slope (dz per mm along the axis) and the case that chose it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisSlope {
    pub slope: f64,
    pub case: Case,
}

/// The slope at a pixel along one axis by the paper's nine cases, in its order. `z_centre`
/// must be a hit (a miss gives slope 0, case 1); a neighbour is defined when its depth is
/// finite. `pixel` > 0 (mm).
pub fn axis_slope(
    z_back: f32,
    z_centre: f32,
    z_forward: f32,
    pixel: f64,
    params: &ZBufferParams,
) -> AxisSlope {
    let pick = |slope: f64, case: Case| AxisSlope { slope, case };
    if !z_centre.is_finite() {
        return pick(0.0, Case::BothUndefined);
    }
    let zc = z_centre as f64;
    let back = z_back.is_finite().then(|| (zc - z_back as f64) / pixel);
    let forward = z_forward
        .is_finite()
        .then(|| (z_forward as f64 - zc) / pixel);
    let (sb, sf) = match (back, forward) {
        (None, None) => return pick(0.0, Case::BothUndefined),
        (None, Some(f)) => return pick(f, Case::BackUndefined),
        (Some(b), None) => return pick(b, Case::ForwardUndefined),
        (Some(b), Some(f)) => (b, f),
    };
    // tan θc: (z_f − z_b) / 2ps, the mean of the two one-sided slopes.
    let central = 0.5 * (sb + sf);
    let (tb, tf) = (sb.atan(), sf.atan());
    if (tb - tf).abs() < params.delta_theta_max_deg.to_radians() {
        return pick(central, Case::Smooth);
    }
    let theta_max = params.theta_max_deg.to_radians();
    match (tb.abs() > theta_max, tf.abs() > theta_max) {
        (true, true) if tf * tb < 0.0 => pick(0.0, Case::Spike),
        (true, true) => pick(central, Case::Wall),
        (_, true) => pick(sb, Case::StepAhead),
        (true, _) => pick(sf, Case::StepBehind),
        (false, false) => pick(central, Case::Default),
    }
}

/// Which row of the isomill variant's table decided a slope (numbered as in the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IsomillCase {
    /// 1: neither neighbour hit.
    Isolated = 1,
    /// 2: one neighbour, not steep.
    OneSided = 2,
    /// 3: one neighbour, steep.
    OneSidedSteep = 3,
    /// 4: both steep with opposite signs.
    Spike = 4,
    /// 5: both steep with the same sign.
    Wall = 5,
    /// 6: only the backward side steep.
    StepBehind = 6,
    /// 7: only the forward side steep.
    StepAhead = 7,
    /// 8: smooth.
    Smooth = 8,
    /// 9: angle jump without steepness.
    Crease = 9,
}

/// A slope (dz per mm along the axis) and the isomill case that chose it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsomillSlope {
    pub slope: f64,
    pub case: IsomillCase,
}

/// The slope at a pixel along one axis by the isomill variant's nine cases. `z_centre` must be a hit (a miss
/// gives slope 0, case 1); a neighbour is a hit when its depth is finite. `pixel` > 0 (mm).
pub fn axis_slope_isomill(
    z_back: f32,
    z_centre: f32,
    z_forward: f32,
    pixel: f64,
    params: &ZBufferParams,
) -> IsomillSlope {
    let pick = |slope: f64, case: IsomillCase| IsomillSlope { slope, case };
    if !z_centre.is_finite() {
        return pick(0.0, IsomillCase::Isolated);
    }
    let zc = z_centre as f64;
    let back = z_back.is_finite().then(|| (zc - z_back as f64) / pixel);
    let forward = z_forward
        .is_finite()
        .then(|| (z_forward as f64 - zc) / pixel);
    let theta_max = params.theta_max_deg.to_radians();
    let steep = |s: f64| s.atan().abs() > theta_max;

    let (sb, sf) = match (back, forward) {
        (None, None) => return pick(0.0, IsomillCase::Isolated),
        (Some(s), None) | (None, Some(s)) => {
            return if steep(s) {
                pick(0.0, IsomillCase::OneSidedSteep)
            } else {
                pick(s, IsomillCase::OneSided)
            };
        }
        (Some(b), Some(f)) => (b, f),
    };
    let flatter = if sf.abs() < sb.abs() { sf } else { sb };
    match (steep(sb), steep(sf)) {
        (true, true) if sb.signum() != sf.signum() => pick(0.0, IsomillCase::Spike),
        (true, true) => pick(flatter, IsomillCase::Wall),
        (true, false) => pick(sf, IsomillCase::StepBehind),
        (false, true) => pick(sb, IsomillCase::StepAhead),
        (false, false) => {
            let jump = (sb.atan() - sf.atan()).abs();
            if jump < params.delta_theta_max_deg.to_radians() {
                pick(0.5 * (sb + sf), IsomillCase::Smooth)
            } else {
                pick(flatter, IsomillCase::Crease)
            }
        }
    }
}

/// Plain differences, for comparison: central where both neighbours hit, one-sided where
/// only one does, 0 where none does. No discontinuity handling.
pub fn central_slope(z_back: f32, z_centre: f32, z_forward: f32, pixel: f64) -> f64 {
    let (b, c, f) = (z_back as f64, z_centre as f64, z_forward as f64);
    match (z_back.is_finite(), z_forward.is_finite()) {
        _ if !z_centre.is_finite() => 0.0,
        (true, true) => (f - b) / (2.0 * pixel),
        (true, false) => (c - b) / pixel,
        (false, true) => (f - c) / pixel,
        (false, false) => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PS: f64 = 0.5;
    const INF: f32 = f32::INFINITY;

    fn slope(b: f32, c: f32, f: f32) -> AxisSlope {
        axis_slope(b, c, f, PS, &ZBufferParams::default())
    }

    fn slope_isomill(b: f32, c: f32, f: f32) -> IsomillSlope {
        axis_slope_isomill(b, c, f, PS, &ZBufferParams::default())
    }

    /// Depth step for a one-sided angle of `deg` degrees over one pixel.
    fn dz(deg: f64) -> f32 {
        (deg.to_radians().tan() * PS) as f32
    }

    fn tan(deg: f64) -> f64 {
        deg.to_radians().tan()
    }

    fn near(s: AxisSlope, want: f64, case: Case) {
        assert_eq!(s.case, case, "{s:?}");
        assert!((s.slope - want).abs() < 1e-4, "{s:?}, want {want}");
    }

    #[test]
    fn case1_both_undefined_is_flat() {
        assert_eq!(
            slope(INF, 10.0, INF),
            AxisSlope {
                slope: 0.0,
                case: Case::BothUndefined
            }
        );
        // A NaN depth is undefined too.
        assert_eq!(slope(f32::NAN, 10.0, INF).case, Case::BothUndefined);
    }

    #[test]
    fn case2_back_undefined_uses_forward() {
        near(
            slope(INF, 10.0, 10.0 + dz(30.0)),
            tan(30.0),
            Case::BackUndefined,
        );
        // Whatever its steepness.
        near(
            slope(INF, 10.0, 10.0 + dz(80.0)),
            tan(80.0),
            Case::BackUndefined,
        );
    }

    #[test]
    fn case3_forward_undefined_uses_backward() {
        // Backward: z_c − z_b is negative when the back neighbour is deeper.
        near(
            slope(10.0 + dz(40.0), 10.0, INF),
            -tan(40.0),
            Case::ForwardUndefined,
        );
        near(
            slope(10.0 - dz(70.0), 10.0, INF),
            tan(70.0),
            Case::ForwardUndefined,
        );
    }

    #[test]
    fn case4_small_angle_jump_uses_central() {
        let (b, f) = (dz(20.0), dz(30.0));
        let want = (b + f) as f64 / (2.0 * PS);
        near(slope(10.0 - b, 10.0, 10.0 + f), want, Case::Smooth);
        // Regardless of θmax: 70° and 80° differ by less than Δθmax.
        let (b, f) = (dz(70.0), dz(80.0));
        let want = (b + f) as f64 / (2.0 * PS);
        near(slope(10.0 - b, 10.0, 10.0 + f), want, Case::Smooth);
    }

    #[test]
    fn case5_spike_is_flat() {
        // The centre stands far in front of both neighbours ...
        assert_eq!(
            slope(20.0, 10.0, 20.0),
            AxisSlope {
                slope: 0.0,
                case: Case::Spike
            }
        );
        // ... or sits in a deep pit.
        near(slope(10.0, 20.0, 10.0), 0.0, Case::Spike);
    }

    #[test]
    fn case6_steep_same_sign_uses_central() {
        // 67° then 89°: both steeper than θmax, 22° apart.
        let (b, f) = (dz(67.0), dz(89.0));
        let want = (b + f) as f64 / (2.0 * PS);
        near(slope(10.0 - b, 10.0, 10.0 + f), want, Case::Wall);
        near(slope(10.0 + f, 10.0, 10.0 - b), -want, Case::Wall);
    }

    #[test]
    fn case7_steep_forward_uses_backward() {
        let b = dz(-15.0);
        near(slope(10.0 - b, 10.0, 2.0), tan(-15.0), Case::StepAhead);
    }

    #[test]
    fn case8_steep_backward_uses_forward() {
        near(
            slope(40.0, 10.0, 10.0 + dz(10.0)),
            tan(10.0),
            Case::StepBehind,
        );
    }

    #[test]
    fn case9_default_uses_central() {
        // A 55° step from the flat side: a jump over Δθmax, neither side steeper than θmax.
        near(
            slope(10.0, 10.0, 10.0 + dz(55.0)),
            tan(55.0) / 2.0,
            Case::Default,
        );
        // A symmetric ridge: the central difference is flat.
        let d = dz(30.0);
        near(slope(10.0 + d, 10.0, 10.0 + d), 0.0, Case::Default);
    }

    #[test]
    fn thresholds_are_settable() {
        // 55° one-sided after a flat side is the default case, but a step ahead once θmax
        // drops to 50°.
        let p = ZBufferParams {
            theta_max_deg: 50.0,
            ..Default::default()
        };
        let s = axis_slope(10.0, 10.0, 10.0 + dz(55.0), PS, &p);
        near(s, 0.0, Case::StepAhead);
        // A 25° angle jump is smooth once Δθmax rises to 30°.
        let p = ZBufferParams {
            delta_theta_max_deg: 30.0,
            ..Default::default()
        };
        let s = axis_slope(10.0, 10.0, 10.0 + dz(25.0), PS, &p);
        assert_eq!(s.case, Case::Smooth);
        assert_eq!(slope(10.0, 10.0, 10.0 + dz(25.0)).case, Case::Default);
    }

    #[test]
    fn paper_and_isomill_differ_where_documented() {
        // Steep on both sides, smooth: central here, the flatter side in the isomill variant.
        let (b, f) = (dz(70.0), dz(80.0));
        assert_eq!(slope(10.0 - b, 10.0, 10.0 + f).case, Case::Smooth);
        assert_eq!(
            slope_isomill(10.0 - b, 10.0, 10.0 + f).case,
            IsomillCase::Wall
        );
        // A steep single neighbour: used here, refused by the isomill variant.
        assert!(slope(INF, 10.0, 10.0 + dz(80.0)).slope > 5.0);
        assert_eq!(slope_isomill(INF, 10.0, 10.0 + dz(80.0)).slope, 0.0);
    }

    #[test]
    fn isomill_case1_no_neighbour_is_flat() {
        let s = slope_isomill(INF, 10.0, INF);
        assert_eq!(
            s,
            IsomillSlope {
                slope: 0.0,
                case: IsomillCase::Isolated
            }
        );
    }

    #[test]
    fn isomill_case2_single_neighbour_uses_its_difference() {
        let s = slope_isomill(INF, 10.0, 10.0 + dz(30.0));
        assert_eq!(s.case, IsomillCase::OneSided);
        assert!((s.slope - 30f64.to_radians().tan()).abs() < 1e-5, "{s:?}");
        let s = slope_isomill(10.0 + dz(40.0), 10.0, INF);
        assert_eq!(s.case, IsomillCase::OneSided);
        // Backward: z_c − z_b is negative when the back neighbour is deeper.
        assert!((s.slope + 40f64.to_radians().tan()).abs() < 1e-5, "{s:?}");
    }

    #[test]
    fn isomill_case3_single_steep_neighbour_is_flat() {
        let s = slope_isomill(INF, 10.0, 10.0 + dz(80.0));
        assert_eq!(
            s,
            IsomillSlope {
                slope: 0.0,
                case: IsomillCase::OneSidedSteep
            }
        );
        let s = slope_isomill(10.0 - dz(70.0), 10.0, INF);
        assert_eq!(s.case, IsomillCase::OneSidedSteep);
    }

    #[test]
    fn isomill_case4_spike_is_flat() {
        // The centre stands far in front of both neighbours.
        let s = slope_isomill(20.0, 10.0, 20.0);
        assert_eq!(
            s,
            IsomillSlope {
                slope: 0.0,
                case: IsomillCase::Spike
            }
        );
        // ... or sits in a deep pit.
        let s = slope_isomill(10.0, 20.0, 10.0);
        assert_eq!(s.case, IsomillCase::Spike);
    }

    #[test]
    fn isomill_case5_wall_uses_the_flatter_side() {
        let (b, f) = (dz(70.0), dz(80.0));
        let s = slope_isomill(10.0 - b, 10.0, 10.0 + f);
        assert_eq!(s.case, IsomillCase::Wall);
        assert!((s.slope - b as f64 / PS).abs() < 1e-5, "{s:?}");
        let s = slope_isomill(10.0 + f, 10.0, 10.0 - b);
        assert_eq!(s.case, IsomillCase::Wall);
        assert!((s.slope + b as f64 / PS).abs() < 1e-5, "{s:?}");
    }

    #[test]
    fn isomill_case6_step_behind_uses_forward() {
        let f = dz(10.0);
        let s = slope_isomill(40.0, 10.0, 10.0 + f);
        assert_eq!(s.case, IsomillCase::StepBehind);
        assert!((s.slope - f as f64 / PS).abs() < 1e-5, "{s:?}");
    }

    #[test]
    fn isomill_case7_step_ahead_uses_backward() {
        let b = dz(-15.0);
        let s = slope_isomill(10.0 - b, 10.0, 2.0);
        assert_eq!(s.case, IsomillCase::StepAhead);
        assert!((s.slope - b as f64 / PS).abs() < 1e-5, "{s:?}");
    }

    #[test]
    fn isomill_case8_smooth_uses_central() {
        let (b, f) = (dz(20.0), dz(30.0));
        let s = slope_isomill(10.0 - b, 10.0, 10.0 + f);
        assert_eq!(s.case, IsomillCase::Smooth);
        assert!(
            (s.slope - (b + f) as f64 / (2.0 * PS)).abs() < 1e-6,
            "{s:?}"
        );
    }

    #[test]
    fn isomill_case9_crease_uses_the_flatter_side() {
        // A step of 55°: not steep, but a 55° jump from the flat side.
        let s = slope_isomill(10.0, 10.0, 10.0 + dz(55.0));
        assert_eq!(
            s,
            IsomillSlope {
                slope: 0.0,
                case: IsomillCase::Crease
            }
        );
        // A symmetric ridge: the tie goes to the backward side.
        let d = dz(30.0);
        let s = slope_isomill(10.0 + d, 10.0, 10.0 + d);
        assert_eq!(s.case, IsomillCase::Crease);
        assert!((s.slope + d as f64 / PS).abs() < 1e-5, "{s:?}");
    }

    #[test]
    fn isomill_thresholds_are_settable() {
        // 55° one-sided is a crease by default but a step once θmax drops to 50°.
        let p = ZBufferParams {
            theta_max_deg: 50.0,
            ..Default::default()
        };
        let s = axis_slope_isomill(10.0, 10.0, 10.0 + dz(55.0), PS, &p);
        assert_eq!(s.case, IsomillCase::StepAhead);
        // A 25° angle jump is smooth once Δθmax rises to 30°.
        let p = ZBufferParams {
            delta_theta_max_deg: 30.0,
            ..Default::default()
        };
        let s = axis_slope_isomill(10.0, 10.0, 10.0 + dz(25.0), PS, &p);
        assert_eq!(s.case, IsomillCase::Smooth);
        assert_eq!(
            slope_isomill(10.0, 10.0, 10.0 + dz(25.0)).case,
            IsomillCase::Crease
        );
    }

    #[test]
    fn params_are_validated() {
        for t in [0.0, 90.0, -5.0, f64::NAN] {
            let p = ZBufferParams {
                theta_max_deg: t,
                ..Default::default()
            };
            let e = p.validate().unwrap_err().to_string();
            assert!(e.contains("theta_max"), "{e}");
        }
        let p = ZBufferParams {
            delta_theta_max_deg: 0.0,
            ..Default::default()
        };
        assert!(p
            .validate()
            .unwrap_err()
            .to_string()
            .contains("delta_theta_max"));
        ZBufferParams::default().validate().unwrap();
    }

    #[test]
    fn central_ignores_discontinuities() {
        assert_eq!(
            central_slope(40.0, 10.0, 12.0, PS),
            (12.0 - 40.0) / (2.0 * PS)
        );
        assert_eq!(central_slope(INF, 10.0, 12.0, PS), 2.0 / PS);
        assert_eq!(central_slope(11.0, 10.0, INF, PS), -1.0 / PS);
        assert_eq!(central_slope(INF, 10.0, INF, PS), 0.0);
    }
}
