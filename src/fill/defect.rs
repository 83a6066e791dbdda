//! The defect region and the support ring around it, on the depth-map's pixel grid.
//!
//! A defect is given as a mask PNG of the depth-map's size, or as a circle or polygon in
//! image-plane millimetres: `x = column · pixel`, `y = row · pixel` from the centre of the
//! top-left pixel, which is what a user reads off the shaded PNG. A pixel belongs to a
//! circle or polygon when its centre lies inside.

use std::path::PathBuf;

use super::FillError;

/// A parsed `--defect` value.
#[derive(Debug, Clone, PartialEq)]
pub enum DefectSpec {
    /// Centre (x, y) and radius, mm.
    Circle { centre: [f64; 2], radius: f64 },
    /// Vertices (x, y), mm, at least three, in either winding.
    Polygon(Vec<[f64; 2]>),
    /// A PNG of the depth-map's size, non-zero = defect.
    Mask(PathBuf),
}

/// A per-pixel set on the depth-map's grid, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelSet {
    pub width: usize,
    pub height: usize,
    pub data: Vec<bool>,
}

impl PixelSet {
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b).count()
    }

    /// Whether a set pixel lies on the image's outer edge.
    pub fn touches_edge(&self) -> bool {
        let (w, h) = (self.width, self.height);
        (0..w).any(|c| self.data[c] || self.data[(h - 1) * w + c])
            || (0..h).any(|r| self.data[r * w] || self.data[r * w + w - 1])
    }

    /// The pixels within `radius_px` (Euclidean, centre to centre) of a set pixel, the set
    /// included. Only the set's edge pixels spread, so the cost is edge × disc.
    pub fn dilate(&self, radius_px: f64) -> PixelSet {
        let (w, h) = (self.width as isize, self.height as isize);
        let k = radius_px.max(0.0).floor() as isize;
        let r2 = radius_px * radius_px;
        let mut out = self.data.clone();
        let at = |c: isize, r: isize| {
            c >= 0 && r >= 0 && c < w && r < h && self.data[(r * w + c) as usize]
        };
        for r in 0..h {
            for c in 0..w {
                let edge =
                    at(c, r) && !(at(c - 1, r) && at(c + 1, r) && at(c, r - 1) && at(c, r + 1));
                if !edge {
                    continue;
                }
                for dr in -k..=k {
                    for dc in -k..=k {
                        let (cc, rr) = (c + dc, r + dr);
                        if cc >= 0
                            && rr >= 0
                            && cc < w
                            && rr < h
                            && ((dc * dc + dr * dr) as f64) <= r2
                        {
                            out[(rr * w + cc) as usize] = true;
                        }
                    }
                }
            }
        }
        PixelSet {
            width: self.width,
            height: self.height,
            data: out,
        }
    }
}

fn number(s: &str, spec: &str) -> Result<f64, FillError> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(FillError::Spec(format!(
            "`{spec}`: `{s}` is not a finite number"
        ))),
    }
}

impl std::str::FromStr for DefectSpec {
    type Err = FillError;

    /// `circle:X,Y,R`, `polygon:X,Y;X,Y;X,Y…` (mm), or a path to a PNG.
    fn from_str(s: &str) -> Result<Self, FillError> {
        let t = s.trim();
        if let Some(rest) = t.strip_prefix("circle:") {
            let v: Vec<&str> = rest.split(',').collect();
            if v.len() != 3 {
                return Err(FillError::Spec(format!("`{s}`: want circle:X,Y,R (mm)")));
            }
            let radius = number(v[2], s)?;
            if radius <= 0.0 {
                return Err(FillError::Spec(format!("`{s}`: the radius must be > 0")));
            }
            return Ok(DefectSpec::Circle {
                centre: [number(v[0], s)?, number(v[1], s)?],
                radius,
            });
        }
        if let Some(rest) = t.strip_prefix("polygon:") {
            let mut pts = Vec::new();
            for vertex in rest.split(';').filter(|p| !p.trim().is_empty()) {
                let xy: Vec<&str> = vertex.split(',').collect();
                if xy.len() != 2 {
                    return Err(FillError::Spec(format!(
                        "`{s}`: vertex `{vertex}` is not X,Y (want polygon:X,Y;X,Y;X,Y…)"
                    )));
                }
                pts.push([number(xy[0], s)?, number(xy[1], s)?]);
            }
            if pts.len() < 3 {
                return Err(FillError::Spec(format!(
                    "`{s}`: a polygon needs at least 3 vertices, found {}",
                    pts.len()
                )));
            }
            return Ok(DefectSpec::Polygon(pts));
        }
        if t.is_empty() {
            return Err(FillError::Spec(
                "empty defect: want circle:X,Y,R, polygon:X,Y;… or a mask PNG".into(),
            ));
        }
        Ok(DefectSpec::Mask(PathBuf::from(t)))
    }
}

impl std::fmt::Display for DefectSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DefectSpec::Circle { centre, radius } => {
                write!(f, "circle:{},{},{}", centre[0], centre[1], radius)
            }
            DefectSpec::Polygon(p) => {
                let v: Vec<String> = p.iter().map(|q| format!("{},{}", q[0], q[1])).collect();
                write!(f, "polygon:{}", v.join(";"))
            }
            DefectSpec::Mask(p) => write!(f, "{}", p.display()),
        }
    }
}

/// Even-odd point-in-polygon test.
fn inside_polygon(p: [f64; 2], poly: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

/// The defect's pixels on a `width` × `height` grid of spacing `pixel` mm.
pub fn rasterise(
    spec: &DefectSpec,
    width: usize,
    height: usize,
    pixel: f64,
) -> Result<PixelSet, FillError> {
    let data = match spec {
        DefectSpec::Mask(path) => {
            crate::image::read_mask_png(path, width, height).map_err(|message| FillError::Mask {
                path: path.to_path_buf(),
                message,
            })?
        }
        DefectSpec::Circle { centre, radius } => (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f64 * pixel, (i / width) as f64 * pixel);
                (x - centre[0]).powi(2) + (y - centre[1]).powi(2) <= radius * radius
            })
            .collect(),
        DefectSpec::Polygon(poly) => (0..width * height)
            .map(|i| {
                let p = [(i % width) as f64 * pixel, (i / width) as f64 * pixel];
                inside_polygon(p, poly)
            })
            .collect(),
    };
    let set = PixelSet {
        width,
        height,
        data,
    };
    if set.count() == 0 {
        return Err(FillError::EmptyDefect {
            spec: spec.to_string(),
        });
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_print() {
        let c: DefectSpec = "circle:10,20.5,4".parse().unwrap();
        assert_eq!(
            c,
            DefectSpec::Circle {
                centre: [10.0, 20.5],
                radius: 4.0
            }
        );
        assert_eq!(c.to_string().parse::<DefectSpec>().unwrap(), c);
        let p: DefectSpec = "polygon:0,0;4,0;4,3".parse().unwrap();
        assert_eq!(p.to_string().parse::<DefectSpec>().unwrap(), p);
        for bad in [
            "circle:1,2",
            "circle:1,2,-1",
            "polygon:0,0;1,1",
            "polygon:0,0;1;2,2",
            "",
        ] {
            assert!(bad.parse::<DefectSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn rasterised_circle_and_polygon_take_pixel_centres() {
        let c = rasterise(
            &DefectSpec::Circle {
                centre: [2.0, 2.0],
                radius: 1.0,
            },
            5,
            5,
            1.0,
        )
        .unwrap();
        assert_eq!(c.count(), 5, "centre and its four neighbours");
        let p = rasterise(
            &DefectSpec::Polygon(vec![[0.5, 0.5], [2.5, 0.5], [2.5, 1.5], [0.5, 1.5]]),
            4,
            3,
            1.0,
        )
        .unwrap();
        assert_eq!(p.data.iter().filter(|&&b| b).count(), 2);
        assert!(p.data[5] && p.data[6]);
        let far = DefectSpec::Circle {
            centre: [50.0, 50.0],
            radius: 1.0,
        };
        assert!(matches!(
            rasterise(&far, 5, 5, 1.0),
            Err(FillError::EmptyDefect { .. })
        ));
    }

    #[test]
    fn dilation_is_euclidean() {
        let mut s = PixelSet {
            width: 9,
            height: 9,
            data: vec![false; 81],
        };
        s.data[40] = true;
        let d = s.dilate(2.0);
        assert_eq!(d.count(), 13, "the lattice points of a radius-2 disc");
        assert!(!s.touches_edge() && d.dilate(2.0).touches_edge());
    }
}
