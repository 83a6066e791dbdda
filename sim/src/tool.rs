//! Cutting tools: flat, ball and bull-nose end mills, as radial profiles above the tip.
//!
//! This is the simulator's own tool model, kept apart from the planner's
//! (`isomill::toolpath::tool`) on purpose: the cut the simulated mill makes is an independent
//! check of the planner's gouge-free guarantee, so a mistake in one profile is caught by the
//! other rather than shared by both.

use std::fmt;
use std::str::FromStr;

/// An end mill, dimensions in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tool {
    /// Flat end mill of diameter `d`.
    Flat { d: f64 },
    /// Ball end mill of diameter `d`.
    Ball { d: f64 },
    /// Bull-nose end mill of diameter `d` and corner radius `r` (0 < r ≤ d/2).
    Bull { d: f64, r: f64 },
}

/// A tool spec that could not be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid tool {spec:?}: {why} (expected flat:D, ball:D or bull:D,r in mm)")]
pub struct ToolParseError {
    spec: String,
    why: &'static str,
}

impl FromStr for Tool {
    type Err = ToolParseError;
    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |why| ToolParseError {
            spec: spec.to_string(),
            why,
        };
        let (kind, dims) = spec.split_once(':').ok_or_else(|| err("missing ':'"))?;
        let nums: Vec<f64> = dims
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| err("bad number"))?;
        if nums.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            return Err(err("dimensions must be positive"));
        }
        match (kind.trim(), nums.as_slice()) {
            ("flat", [d]) => Ok(Tool::Flat { d: *d }),
            ("ball", [d]) => Ok(Tool::Ball { d: *d }),
            ("bull", [d, r]) if *r <= d / 2.0 => Ok(Tool::Bull { d: *d, r: *r }),
            ("bull", [_, _]) => Err(err("corner radius above d/2")),
            ("flat" | "ball" | "bull", _) => Err(err("wrong number of dimensions")),
            _ => Err(err("unknown kind")),
        }
    }
}

impl fmt::Display for Tool {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Tool::Flat { d } => write!(f, "flat:{d}"),
            Tool::Ball { d } => write!(f, "ball:{d}"),
            Tool::Bull { d, r } => write!(f, "bull:{d},{r}"),
        }
    }
}

impl Tool {
    /// Outer radius.
    pub fn radius(&self) -> f64 {
        match *self {
            Tool::Flat { d } | Tool::Ball { d } | Tool::Bull { d, .. } => d / 2.0,
        }
    }

    /// Height of the cutting surface above the tip at radial distance `rho` (≤ radius).
    /// Every profile is convex and non-decreasing in `rho`, which the removal relies on.
    pub fn height_at(&self, rho: f64) -> f64 {
        match *self {
            Tool::Flat { .. } => 0.0,
            Tool::Ball { d } => {
                let r = d / 2.0;
                r - (r * r - rho * rho).max(0.0).sqrt()
            }
            Tool::Bull { d, r } => {
                let flat = d / 2.0 - r;
                if rho <= flat {
                    0.0
                } else {
                    let u = rho - flat;
                    r - (r * r - u * u).max(0.0).sqrt()
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        assert_eq!("ball:6".parse::<Tool>().unwrap(), Tool::Ball { d: 6.0 });
        assert_eq!(
            "bull:6,1".parse::<Tool>().unwrap(),
            Tool::Bull { d: 6.0, r: 1.0 }
        );
        assert!("bull:6,4".parse::<Tool>().is_err());
        assert!("flat:-1".parse::<Tool>().is_err());
        assert!("drill:3".parse::<Tool>().is_err());
        assert!("ball".parse::<Tool>().is_err());
    }

    #[test]
    fn profiles() {
        let b = Tool::Ball { d: 6.0 };
        assert_eq!(b.height_at(0.0), 0.0);
        assert!((b.height_at(3.0) - 3.0).abs() < 1e-12);
        let u = Tool::Bull { d: 6.0, r: 1.0 };
        assert_eq!(u.height_at(2.0), 0.0);
        assert!((u.height_at(3.0) - 1.0).abs() < 1e-12);
    }
}
