//! An axis-aligned box in millimetres: a stock, a machine's travel envelope, the extent of a
//! program. One type for all of them, so the planner, the daemon's checks and the simulated
//! mill agree on what "inside" means and parse the same `X0,Y0,Z0:X1,Y1,Z1` spec.
//!
//! GRBL's travel convention with homing to the positive end: machine coordinates run from
//! `−$13x` up to 0 at home, and work = machine − WCO ([`Aabb::from_grbl`]).

use std::str::FromStr;

use thiserror::Error;

const AXES: [char; 3] = ['X', 'Y', 'Z'];

/// `min ≤ p ≤ max` on every axis, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// A box that is not one.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AabbError {
    #[error("axis {axis}: need finite min < max, got {min} … {max}")]
    Degenerate { axis: char, min: f64, max: f64 },
    #[error("`{spec}`: {why} (want X0,Y0,Z0:X1,Y1,Z1 in mm)")]
    Spec { spec: String, why: &'static str },
}

impl Aabb {
    /// A box of positive size on every axis, finite.
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Result<Aabb, AabbError> {
        for a in 0..3 {
            if !(min[a].is_finite() && max[a].is_finite() && min[a] < max[a]) {
                return Err(AabbError::Degenerate {
                    axis: AXES[a],
                    min: min[a],
                    max: max[a],
                });
            }
        }
        Ok(Aabb { min, max })
    }

    /// The box spanned by two opposite corners, in any order.
    pub fn from_corners(p: [f64; 3], q: [f64; 3]) -> Result<Aabb, AabbError> {
        Aabb::new(
            std::array::from_fn(|a| p[a].min(q[a])),
            std::array::from_fn(|a| p[a].max(q[a])),
        )
    }

    /// From `$130…$132` and the work offset (machine position of the work origin, as in
    /// GRBL's `WCO:`), for a machine homed at the positive end of every axis.
    pub fn from_grbl(max_travel: [f64; 3], wco: [f64; 3]) -> Aabb {
        Aabb {
            min: std::array::from_fn(|a| -max_travel[a] - wco[a]),
            max: std::array::from_fn(|a| -wco[a]),
        }
    }

    /// Everything.
    pub fn unlimited() -> Aabb {
        Aabb {
            min: [f64::NEG_INFINITY; 3],
            max: [f64::INFINITY; 3],
        }
    }

    /// Nothing: the start of an extent grown with [`Aabb::include`].
    pub fn empty() -> Aabb {
        Aabb {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        }
    }

    /// Grows the box to hold `p` (NaN coordinates are skipped).
    pub fn include(&mut self, p: [f64; 3]) {
        for (a, v) in p.into_iter().enumerate() {
            if !v.is_nan() {
                self.min[a] = self.min[a].min(v);
                self.max[a] = self.max[a].max(v);
            }
        }
    }

    /// The smallest box holding both.
    pub fn union(&self, other: &Aabb) -> Aabb {
        Aabb {
            min: std::array::from_fn(|a| self.min[a].min(other.min[a])),
            max: std::array::from_fn(|a| self.max[a].max(other.max[a])),
        }
    }

    /// Edge lengths.
    pub fn size(&self) -> [f64; 3] {
        std::array::from_fn(|a| self.max[a] - self.min[a])
    }

    /// The largest Z (a stock's top face).
    pub fn top(&self) -> f64 {
        self.max[2]
    }
}

/// `X0,Y0,Z0:X1,Y1,Z1`, corners in any order.
impl FromStr for Aabb {
    type Err = AabbError;

    fn from_str(spec: &str) -> Result<Aabb, AabbError> {
        let bad = |why| AabbError::Spec {
            spec: spec.to_string(),
            why,
        };
        let (a, b) = spec.split_once(':').ok_or_else(|| bad("no `:`"))?;
        let corner = |t: &str| -> Result<[f64; 3], AabbError> {
            let v: Vec<&str> = t.split(',').collect();
            let [x, y, z] = v.as_slice() else {
                return Err(bad("each corner needs 3 numbers"));
            };
            let mut out = [0.0; 3];
            for (o, s) in out.iter_mut().zip([x, y, z]) {
                *o = s.trim().parse().map_err(|_| bad("not a number"))?;
            }
            Ok(out)
        };
        Aabb::from_corners(corner(a)?, corner(b)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsing_orders_corners_and_refuses_flat_boxes() {
        let b: Aabb = "50, 40, 0 : 0, 0, -10".parse().unwrap();
        assert_eq!((b.min, b.max), ([0.0, 0.0, -10.0], [50.0, 40.0, 0.0]));
        assert_eq!(b.size(), [50.0, 40.0, 10.0]);
        for bad in [
            "0,0,0",
            "0,0:1,1,1",
            "0,0,0:1,x,1",
            "0,0,0:1,1,0",
            "0,0,0:1,1,inf",
        ] {
            assert!(bad.parse::<Aabb>().is_err(), "{bad}");
        }
        let e = "0,0,0:1,1,0".parse::<Aabb>().unwrap_err().to_string();
        assert!(e.contains("axis Z"), "{e}");
    }

    #[test]
    fn grbl_envelope_and_extent() {
        let e = Aabb::from_grbl([200.0, 150.0, 80.0], [-150.0, -100.0, -60.0]);
        assert_eq!(e.min, [-50.0, -50.0, -20.0]);
        assert_eq!(e.max, [150.0, 100.0, 60.0]);
        let mut x = Aabb::empty();
        x.include([1.0, f64::NAN, 3.0]);
        x.include([-1.0, 2.0, 0.0]);
        assert_eq!((x.min, x.max), ([-1.0, 2.0, 0.0], [1.0, 2.0, 3.0]));
        let u = x.union(&Aabb::new([0.0; 3], [5.0; 3]).unwrap());
        assert_eq!((u.min, u.max), ([-1.0, 0.0, 0.0], [5.0, 5.0, 5.0]));
    }
}
