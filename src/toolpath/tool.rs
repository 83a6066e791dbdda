//! Cutting tools: shape (`flat:D`, `ball:D`, `bull:D,r`, mm), flute length, feeds and speed.
//!
//! The tool is axisymmetric; its bottom surface is described by the profile `f(ρ)`: the height
//! of the cutting surface above the tip at horizontal distance `ρ ≤ R` from the axis.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// Why a tool specification was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ToolError {
    #[error("tool shape `{0}`: expected `flat:D`, `ball:D` or `bull:D,r` (mm)")]
    Syntax(String),
    #[error("tool shape `{spec}`: {what} must be a finite number > 0, got `{value}`")]
    BadNumber {
        spec: String,
        what: &'static str,
        value: String,
    },
    #[error("tool shape `{spec}`: corner radius {r} mm must be ≤ half the diameter {d} mm")]
    CornerTooLarge { spec: String, d: f64, r: f64 },
    #[error("tool `{tool}`: {field} must be a finite number > 0, got {value}")]
    BadField {
        tool: String,
        field: &'static str,
        value: f64,
    },
    #[error("tool table: {0}")]
    Table(String),
    #[error("tool table has no tool named `{0}`")]
    Unknown(String),
}

/// The shape of the cutting end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ToolShape {
    Flat {
        d: f64,
    },
    Ball {
        d: f64,
    },
    /// Bull-nose: diameter `d`, corner radius `r` (`r = d/2` is a ball, `r = 0` a flat).
    Bull {
        d: f64,
        r: f64,
    },
}

impl ToolShape {
    pub fn diameter(&self) -> f64 {
        match *self {
            ToolShape::Flat { d } | ToolShape::Ball { d } | ToolShape::Bull { d, .. } => d,
        }
    }

    pub fn radius(&self) -> f64 {
        self.diameter() / 2.0
    }

    /// The corner radius: `d/2` for a ball, 0 for a flat.
    pub fn corner_radius(&self) -> f64 {
        match *self {
            ToolShape::Flat { .. } => 0.0,
            ToolShape::Ball { d } => d / 2.0,
            ToolShape::Bull { r, .. } => r,
        }
    }

    /// Height of the cutting surface above the tip at distance `rho` from the axis; `+inf`
    /// beyond the radius. Convex and non-decreasing in `rho` on `[0, R]`.
    pub fn profile(&self, rho: f64) -> f64 {
        let big_r = self.radius();
        if rho > big_r {
            return f64::INFINITY;
        }
        let rc = self.corner_radius();
        let flat = big_r - rc;
        if rho <= flat {
            return 0.0;
        }
        let u = rho - flat;
        rc - (rc * rc - u * u).max(0.0).sqrt()
    }

    /// The derivative of [`ToolShape::profile`] at `rho`: 0 on the flat bottom, `+inf` at
    /// and beyond the rim of a corner arc (where the profile turns vertical).
    pub fn profile_slope(&self, rho: f64) -> f64 {
        let big_r = self.radius();
        let rc = self.corner_radius();
        let flat = big_r - rc;
        if rho <= flat {
            return 0.0;
        }
        let u = rho - flat;
        let s2 = rc * rc - u * u;
        if rho >= big_r || s2 <= 0.0 {
            return f64::INFINITY;
        }
        u / s2.sqrt()
    }

    /// The tool grown by `a` in every direction (Minkowski sum with a ball of radius `a`); its
    /// tip lies `a` below this tool's tip. Used for the stock-to-leave allowance.
    pub fn grown(&self, a: f64) -> ToolShape {
        if a <= 0.0 {
            return *self;
        }
        match *self {
            ToolShape::Flat { d } => ToolShape::Bull {
                d: d + 2.0 * a,
                r: a,
            },
            ToolShape::Ball { d } => ToolShape::Ball { d: d + 2.0 * a },
            ToolShape::Bull { d, r } => ToolShape::Bull {
                d: d + 2.0 * a,
                r: r + a,
            },
        }
    }
}

fn number(spec: &str, what: &'static str, s: &str) -> Result<f64, ToolError> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(ToolError::BadNumber {
            spec: spec.to_string(),
            what,
            value: s.trim().to_string(),
        }),
    }
}

impl FromStr for ToolShape {
    type Err = ToolError;

    fn from_str(spec: &str) -> Result<Self, ToolError> {
        let syntax = || ToolError::Syntax(spec.to_string());
        let (kind, args) = spec.trim().split_once(':').ok_or_else(syntax)?;
        match kind.trim().to_ascii_lowercase().as_str() {
            "flat" => Ok(ToolShape::Flat {
                d: number(spec, "diameter", args)?,
            }),
            "ball" => Ok(ToolShape::Ball {
                d: number(spec, "diameter", args)?,
            }),
            "bull" => {
                let (d, r) = args.split_once(',').ok_or_else(syntax)?;
                let d = number(spec, "diameter", d)?;
                let r = number(spec, "corner radius", r)?;
                if r > d / 2.0 {
                    return Err(ToolError::CornerTooLarge {
                        spec: spec.to_string(),
                        d,
                        r,
                    });
                }
                Ok(ToolShape::Bull { d, r })
            }
            _ => Err(syntax()),
        }
    }
}

impl fmt::Display for ToolShape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ToolShape::Flat { d } => write!(f, "flat:{d}"),
            ToolShape::Ball { d } => write!(f, "ball:{d}"),
            ToolShape::Bull { d, r } => write!(f, "bull:{d},{r}"),
        }
    }
}

impl Serialize for ToolShape {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for ToolShape {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// A tool with its cutting data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tool {
    pub shape: ToolShape,
    /// Usable cutting length, mm: no pass may cut deeper than this below the stock top.
    pub flute_length: f64,
    /// Cutting feed, mm/min.
    pub feed: f64,
    /// Plunge (downward entry) feed, mm/min.
    pub plunge: f64,
    /// Spindle speed, rpm.
    pub spindle: f64,
}

impl Tool {
    /// Defaults for a shape: flute length 3·D, 800 mm/min feed, 300 mm/min plunge, 10 000 rpm.
    pub fn new(shape: ToolShape) -> Tool {
        Tool {
            shape,
            flute_length: 3.0 * shape.diameter(),
            feed: 800.0,
            plunge: 300.0,
            spindle: 10_000.0,
        }
    }

    pub fn validate(&self) -> Result<(), ToolError> {
        let name = self.shape.to_string();
        for (field, value) in [
            ("flute_length", self.flute_length),
            ("feed", self.feed),
            ("plunge", self.plunge),
            ("spindle", self.spindle),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ToolError::BadField {
                    tool: name,
                    field,
                    value,
                });
            }
        }
        Ok(())
    }
}

/// Flags-level description (what a command line gives): a shape string and optional overrides.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ToolFlags {
    pub shape: String,
    pub flute_length: Option<f64>,
    pub feed: Option<f64>,
    pub plunge: Option<f64>,
    pub spindle: Option<f64>,
}

impl ToolFlags {
    pub fn to_tool(&self) -> Result<Tool, ToolError> {
        let mut t = Tool::new(self.shape.parse()?);
        if let Some(v) = self.flute_length {
            t.flute_length = v;
        }
        if let Some(v) = self.feed {
            t.feed = v;
        }
        if let Some(v) = self.plunge {
            t.plunge = v;
        }
        if let Some(v) = self.spindle {
            t.spindle = v;
        }
        t.validate()?;
        Ok(t)
    }
}

/// A TOML tool table:
///
/// ```toml
/// [tools.ball6]
/// shape = "ball:6"
/// flute_length = 20
/// feed = 1200
/// plunge = 300
/// spindle = 12000
/// ```
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolTable {
    pub tools: BTreeMap<String, Tool>,
}

impl ToolTable {
    /// Parses and validates a table; errors name the tool (and TOML's line/column).
    pub fn from_toml(text: &str) -> Result<ToolTable, ToolError> {
        let t: ToolTable = toml::from_str(text).map_err(|e| ToolError::Table(e.to_string()))?;
        for (name, tool) in &t.tools {
            tool.validate()
                .map_err(|e| ToolError::Table(format!("[tools.{name}]: {e}")))?;
        }
        Ok(t)
    }

    pub fn get(&self, name: &str) -> Result<&Tool, ToolError> {
        self.tools
            .get(name)
            .ok_or_else(|| ToolError::Unknown(name.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_shapes() {
        assert_eq!("ball:6".parse(), Ok(ToolShape::Ball { d: 6.0 }));
        assert_eq!(" flat:3.175".parse(), Ok(ToolShape::Flat { d: 3.175 }));
        assert_eq!("bull:6,1".parse(), Ok(ToolShape::Bull { d: 6.0, r: 1.0 }));
        assert!(matches!(
            "ball:-1".parse::<ToolShape>(),
            Err(ToolError::BadNumber { .. })
        ));
        assert!(matches!(
            "cone:3".parse::<ToolShape>(),
            Err(ToolError::Syntax(_))
        ));
        assert!(matches!(
            "bull:6".parse::<ToolShape>(),
            Err(ToolError::Syntax(_))
        ));
        assert!(matches!(
            "bull:6,4".parse::<ToolShape>(),
            Err(ToolError::CornerTooLarge { .. })
        ));
        assert!(matches!(
            "ball:nan".parse::<ToolShape>(),
            Err(ToolError::BadNumber { .. })
        ));
    }

    #[test]
    fn profiles() {
        let b = ToolShape::Ball { d: 6.0 };
        assert_eq!(b.profile(0.0), 0.0);
        assert!((b.profile(3.0) - 3.0).abs() < 1e-12);
        assert!((b.profile(1.0) - (3.0 - 8f64.sqrt())).abs() < 1e-12);
        assert!(b.profile(3.01).is_infinite());
        let bull = ToolShape::Bull { d: 6.0, r: 1.0 };
        assert_eq!(bull.profile(2.0), 0.0);
        assert!((bull.profile(3.0) - 1.0).abs() < 1e-12);
        let g = ToolShape::Flat { d: 4.0 }.grown(0.5);
        assert_eq!(g, ToolShape::Bull { d: 5.0, r: 0.5 });
    }

    #[test]
    fn tool_table_round_trip_and_errors() {
        let text = "[tools.b6]\nshape = \"ball:6\"\nflute_length = 20\nfeed = 1200\n\
                    plunge = 300\nspindle = 12000\n";
        let t = ToolTable::from_toml(text).unwrap();
        assert_eq!(t.get("b6").unwrap().shape, ToolShape::Ball { d: 6.0 });
        assert!(matches!(t.get("x"), Err(ToolError::Unknown(_))));
        let bad = text.replace("feed = 1200", "feed = -3");
        let e = ToolTable::from_toml(&bad).unwrap_err().to_string();
        assert!(e.contains("b6") && e.contains("feed"), "{e}");
        let bad = text.replace("ball:6", "ball:x");
        assert!(ToolTable::from_toml(&bad).is_err());
    }
}
