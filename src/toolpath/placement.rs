//! Placing the depth-map in the stock, and the target surface it defines.
//!
//! Machine X runs along the image's `right`, machine Y along its up (−`down`), machine Z along
//! −`view`. Pixel (c, r) with depth Z lies at `(x0 + s·c·ps, y0 − s·r·ps, z0 − s·Z)`.

use super::ToolpathError;
use crate::depthmap::DepthMap;
use isomill_protocol::Aabb;
use serde::Serialize;

/// The stock box in work coordinates, mm. Parsed from `X0,Y0,Z0:X1,Y1,Z1`.
pub type Stock = Aabb;

/// Serialises a box as `{"min": [..], "max": [..]}` (the protocol crate has no serde).
pub(crate) fn serialize_box<S: serde::Serializer>(b: &Aabb, s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeStruct;
    let mut st = s.serialize_struct("Aabb", 2)?;
    st.serialize_field("min", &b.min)?;
    st.serialize_field("max", &b.max)?;
    st.end()
}

/// A stock under `dm` as planned by default: the XY extent of its pixel centres from the
/// origin, top at Z 0, `depth` mm deep.
pub fn stock_under(dm: &DepthMap, depth: f64) -> Result<Stock, ToolpathError> {
    let ex = (dm.width.max(2) - 1) as f64 * dm.pixel_size;
    let ey = (dm.height.max(2) - 1) as f64 * dm.pixel_size;
    Ok(Stock::new([0.0, 0.0, -depth], [ex, ey, 0.0])?)
}

/// The default stock: [`stock_under`] as deep as the surface's depth range plus 3 mm.
pub fn default_stock(dm: &DepthMap) -> Result<Stock, ToolpathError> {
    let (lo, hi) =
        dm.z.iter()
            .filter(|z| z.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &z| {
                (a.min(z as f64), b.max(z as f64))
            });
    if !lo.is_finite() {
        return Err(ToolpathError::AllMiss);
    }
    stock_under(dm, hi - lo + 3.0)
}

/// Where the image's XY extent (pixel centres) goes on the stock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Anchor {
    Centre,
    LowerLeft,
    LowerRight,
    UpperLeft,
    UpperRight,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlacementMode {
    /// Derived from the stock: the surface's highest point at `top` (default: stock top).
    Auto { anchor: Anchor, top: Option<f64> },
    /// Given directly.
    Fixed { x0: f64, y0: f64, z0: f64 },
}

/// What to do with pixels whose ray missed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Miss {
    /// Cut down to this height (default: stock bottom + `floor_margin`).
    Floor(Option<f64>),
    /// Leave uncut (treated as stock top).
    Keep,
}

/// The resolved placement reported in the summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Placement {
    pub x0: f64,
    pub y0: f64,
    pub z0: f64,
    pub scale: f64,
}

/// The target surface: heights at pixel centres (nodes), bilinear in between, and a constant
/// `outside` height beyond the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightGrid {
    pub width: usize,
    pub height: usize,
    /// Node spacing, mm (`scale · pixel_size`).
    pub spacing: f64,
    /// Machine XY of node (0, 0); node (c, r) is at `(x0 + c·g, y0 − r·g)`.
    pub x0: f64,
    pub y0: f64,
    pub h: Vec<f64>,
    pub outside: f64,
}

impl HeightGrid {
    #[inline]
    pub fn at(&self, c: usize, r: usize) -> f64 {
        self.h[r * self.width + c]
    }

    /// Machine XY of node (c, r).
    pub fn node_xy(&self, c: f64, r: f64) -> (f64, f64) {
        (self.x0 + c * self.spacing, self.y0 - r * self.spacing)
    }

    /// The target height at machine (x, y): bilinear between the four surrounding nodes,
    /// `outside` beyond the grid. Along the grid's border lines both values compete: the higher
    /// one is returned (the material is the union).
    pub fn sample(&self, x: f64, y: f64) -> f64 {
        let u = (x - self.x0) / self.spacing;
        let v = (self.y0 - y) / self.spacing;
        let (wm, hm) = ((self.width - 1) as f64, (self.height - 1) as f64);
        if !(0.0..=wm).contains(&u) || !(0.0..=hm).contains(&v) {
            return self.outside;
        }
        let c = (u.floor() as usize).min(self.width.saturating_sub(2));
        let r = (v.floor() as usize).min(self.height.saturating_sub(2));
        let (c1, r1) = ((c + 1).min(self.width - 1), (r + 1).min(self.height - 1));
        let (fu, fv) = (u - c as f64, v - r as f64);
        let top = self.at(c, r) * (1.0 - fu) + self.at(c1, r) * fu;
        let bot = self.at(c, r1) * (1.0 - fu) + self.at(c1, r1) * fu;
        let s = top * (1.0 - fv) + bot * fv;
        let on_border = u == 0.0 || v == 0.0 || u == wm || v == hm;
        if on_border {
            s.max(self.outside)
        } else {
            s
        }
    }

    /// The same target on an `m`-times finer node grid: the bilinear surface restricted to a
    /// sub-cell is bilinear and agrees at the sub-cell's corners, so the surface is unchanged;
    /// only the cell-max bound of the CL surface tightens (a sub-cell's corner spread is at
    /// most `2·spread/m` of its cell's, and about `spread/m` where the surface is smooth).
    pub fn refined(&self, m: usize) -> HeightGrid {
        if m <= 1 {
            return self.clone();
        }
        let (w, h) = ((self.width - 1) * m + 1, (self.height - 1) * m + 1);
        let mut z = Vec::with_capacity(w * h);
        for r in 0..h {
            let (r0, fv) = ((r / m).min(self.height - 2), (r as f64 / m as f64));
            let fv = fv - r0 as f64;
            for c in 0..w {
                let c0 = (c / m).min(self.width - 2);
                let fu = c as f64 / m as f64 - c0 as f64;
                let top = self.at(c0, r0) * (1.0 - fu) + self.at(c0 + 1, r0) * fu;
                let bot = self.at(c0, r0 + 1) * (1.0 - fu) + self.at(c0 + 1, r0 + 1) * fu;
                z.push(top * (1.0 - fv) + bot * fv);
            }
        }
        HeightGrid {
            width: w,
            height: h,
            spacing: self.spacing / m as f64,
            x0: self.x0,
            y0: self.y0,
            h: z,
            outside: self.outside,
        }
    }

    pub fn max_height(&self) -> f64 {
        self.h.iter().copied().fold(self.outside, f64::max)
    }

    pub fn min_height(&self) -> f64 {
        self.h.iter().copied().fold(self.outside, f64::min)
    }
}

/// A per-pixel cutting mask (true: cut), same size as the depth-map.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub data: Vec<bool>,
}

/// Checks the depth-map's size, depths and frame.
pub fn validate_depthmap(dm: &DepthMap) -> Result<(), ToolpathError> {
    if dm.width == 0 || dm.height == 0 {
        return Err(ToolpathError::Empty);
    }
    if dm.width < 2 || dm.height < 2 {
        return Err(ToolpathError::Frame(format!(
            "{}×{} pixels: need at least 2×2 for a surface",
            dm.width, dm.height
        )));
    }
    if dm.z.len() != dm.width * dm.height {
        return Err(ToolpathError::Frame(format!(
            "{} depths for {}×{} pixels",
            dm.z.len(),
            dm.width,
            dm.height
        )));
    }
    if !(dm.pixel_size.is_finite() && dm.pixel_size > 0.0) {
        return Err(ToolpathError::Frame(format!(
            "pixel size {} must be finite and > 0",
            dm.pixel_size
        )));
    }
    let unit = |name: &str, v: glam::DVec3| {
        if !v.is_finite() || (v.length() - 1.0).abs() > 1e-6 {
            Err(ToolpathError::Frame(format!(
                "`{name}` {v} is not a unit vector"
            )))
        } else {
            Ok(())
        }
    };
    unit("right", dm.right)?;
    unit("down", dm.down)?;
    unit("view", dm.view)?;
    if dm.right.dot(dm.down).abs() > 1e-6 || (dm.right.cross(dm.down) - dm.view).length() > 1e-6 {
        return Err(ToolpathError::Frame(
            "`right`, `down`, `view` must be orthonormal with right × down = view".into(),
        ));
    }
    if let Some(i) = dm.z.iter().position(|z| z.is_nan()) {
        return Err(ToolpathError::NanDepth {
            column: i % dm.width,
            row: i / dm.width,
        });
    }
    if dm.z.iter().all(|z| !z.is_finite()) {
        return Err(ToolpathError::AllMiss);
    }
    if let Some(i) = dm.z.iter().position(|z| *z == f32::NEG_INFINITY) {
        return Err(ToolpathError::NanDepth {
            column: i % dm.width,
            row: i / dm.width,
        });
    }
    Ok(())
}

/// Resolves the placement for a validated depth-map.
pub fn resolve(
    dm: &DepthMap,
    stock: &Stock,
    scale: f64,
    mode: PlacementMode,
) -> Result<Placement, ToolpathError> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(ToolpathError::Setting(format!(
            "scale {scale} must be finite and > 0"
        )));
    }
    let g = scale * dm.pixel_size;
    let (ex, ey) = ((dm.width - 1) as f64 * g, (dm.height - 1) as f64 * g);
    match mode {
        PlacementMode::Fixed { x0, y0, z0 } => Ok(Placement { x0, y0, z0, scale }),
        PlacementMode::Auto { anchor, top } => {
            let (x0, y_low) = match anchor {
                Anchor::Centre => (
                    0.5 * (stock.min[0] + stock.max[0] - ex),
                    0.5 * (stock.min[1] + stock.max[1] - ey),
                ),
                Anchor::LowerLeft => (stock.min[0], stock.min[1]),
                Anchor::LowerRight => (stock.max[0] - ex, stock.min[1]),
                Anchor::UpperLeft => (stock.min[0], stock.max[1] - ey),
                Anchor::UpperRight => (stock.max[0] - ex, stock.max[1] - ey),
            };
            let zmin =
                dm.z.iter()
                    .filter(|z| z.is_finite())
                    .fold(f64::INFINITY, |a, &z| a.min(z as f64));
            let top = top.unwrap_or(stock.top());
            Ok(Placement {
                x0,
                y0: y_low + ey,
                z0: top + scale * zmin,
                scale,
            })
        }
    }
}

/// The target height grid: hits at `z0 − s·Z`; misses at the floor or (kept) at the stock top;
/// masked-out pixels and everything beyond the grid at the stock top (left uncut) unless
/// misses are floored, in which case beyond the grid is floor too.
pub fn height_grid(
    dm: &DepthMap,
    p: &Placement,
    stock: &Stock,
    miss: Miss,
    floor_margin: f64,
    mask: Option<&Mask>,
) -> Result<HeightGrid, ToolpathError> {
    if let Some(m) = mask {
        if m.width != dm.width || m.height != dm.height || m.data.len() != dm.width * dm.height {
            return Err(ToolpathError::MaskSize {
                mask: (m.width, m.height),
                depthmap: (dm.width, dm.height),
            });
        }
    }
    let miss_h = match miss {
        Miss::Keep => stock.top(),
        Miss::Floor(z) => {
            let z = z.unwrap_or(stock.min[2] + floor_margin);
            if !z.is_finite() || z < stock.min[2] {
                return Err(ToolpathError::Setting(format!(
                    "floor height {z} is below the stock bottom {}",
                    stock.min[2]
                )));
            }
            z
        }
    };
    let h =
        dm.z.iter()
            .enumerate()
            .map(|(i, &z)| {
                if mask.is_some_and(|m| !m.data[i]) {
                    stock.top()
                } else if z.is_finite() {
                    p.z0 - p.scale * z as f64
                } else {
                    miss_h
                }
            })
            .collect();
    Ok(HeightGrid {
        width: dm.width,
        height: dm.height,
        spacing: p.scale * dm.pixel_size,
        x0: p.x0,
        y0: p.y0,
        h,
        outside: miss_h,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dm() -> DepthMap {
        DepthMap::looking_down(11, 6, 0.5, |c, _| 2.0 + c as f32 * 0.1)
    }

    #[test]
    fn anchors_and_top() {
        let d = dm();
        let st: Stock = "0,0,-10:20,10,0".parse().unwrap();
        let (ex, ey) = (5.0, 2.5);
        let auto = |anchor| PlacementMode::Auto { anchor, top: None };
        let p = resolve(&d, &st, 1.0, auto(Anchor::LowerLeft)).unwrap();
        assert_eq!((p.x0, p.y0), (0.0, ey));
        let p = resolve(&d, &st, 1.0, auto(Anchor::UpperRight)).unwrap();
        assert_eq!((p.x0, p.y0), (20.0 - ex, 10.0));
        let p = resolve(&d, &st, 2.0, auto(Anchor::Centre)).unwrap();
        assert!((p.x0 - (10.0 - ex)).abs() < 1e-12 && (p.y0 - (5.0 + ey)).abs() < 1e-12);
        // Highest point (smallest depth, 2.0) at the stock top, or at a given top.
        assert!((p.z0 - 2.0 * 2.0).abs() < 1e-6);
        let p = resolve(
            &d,
            &st,
            1.0,
            PlacementMode::Auto {
                anchor: Anchor::Centre,
                top: Some(-1.0),
            },
        )
        .unwrap();
        assert!((p.z0 - 1.0).abs() < 1e-6, "z0 = top + s·Zmin");
        let hg = height_grid(&d, &p, &st, Miss::Floor(None), 1.0, None).unwrap();
        assert!((hg.max_height() - (-1.0)).abs() < 1e-6);
        assert!((hg.sample(hg.x0, hg.y0) - hg.at(0, 0)).abs() < 1e-12);
    }
}
