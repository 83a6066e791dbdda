//! The stock as a height field, and its EXR file form.
//!
//! Frame: cell `(col, row)` has its centre at machine
//! `x = origin_x + col·cell`, `y = origin_y − row·cell`: **row 0 is the largest Y** (the top
//! of an image), columns run along +X. Heights are f32 machine Z in mm. The EXR file has one
//! channel `Z` and header attributes `isomill:cellSize` (f32) and `isomill:origin` (v3f, the
//! machine XY of cell (0,0)'s centre; z holds the stock bottom, informative only).

use std::path::Path;

use exr::prelude::*;

/// The stock box in machine mm, parsed from `X0,Y0,Z0:X1,Y1,Z1`.
pub type StockBox = isomill_protocol::Aabb;

/// Errors reading or writing a height-field EXR.
#[derive(Debug, thiserror::Error)]
pub enum HeightFieldIoError {
    #[error("{path}: {source}")]
    Exr {
        path: String,
        #[source]
        source: exr::error::Error,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {why}")]
    Format { path: String, why: String },
}

/// A regular grid of heights (the cut surface, or a target in the same frame).
#[derive(Debug, Clone, PartialEq)]
pub struct HeightField {
    pub nx: usize,
    pub ny: usize,
    pub cell: f64,
    /// Machine X of column 0's centres.
    pub origin_x: f64,
    /// Machine Y of row 0's centres (the largest Y).
    pub origin_y: f64,
    /// Heights can not go below this (the stock bottom; −∞ for a target).
    pub floor: f32,
    /// Row-major, `heights[row * nx + col]`.
    pub heights: Vec<f32>,
}

impl HeightField {
    /// A fresh stock: the box's top everywhere, cells covering the box (partial cells rounded up).
    pub fn from_stock(b: &StockBox, cell: f64) -> Self {
        let nx = (((b.max[0] - b.min[0]) / cell).ceil() as usize).max(1);
        let ny = (((b.max[1] - b.min[1]) / cell).ceil() as usize).max(1);
        HeightField {
            nx,
            ny,
            cell,
            origin_x: b.min[0] + 0.5 * cell,
            origin_y: b.max[1] - 0.5 * cell,
            floor: b.min[2] as f32,
            heights: vec![b.max[2] as f32; nx * ny],
        }
    }

    /// Machine XY of a cell centre.
    pub fn cell_center(&self, col: usize, row: usize) -> (f64, f64) {
        (
            self.origin_x + col as f64 * self.cell,
            self.origin_y - row as f64 * self.cell,
        )
    }

    /// Height at a cell.
    pub fn at(&self, col: usize, row: usize) -> f32 {
        self.heights[row * self.nx + col]
    }

    /// The nearest cell to a machine XY, if inside the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let c = ((x - self.origin_x) / self.cell).round();
        let r = ((self.origin_y - y) / self.cell).round();
        if c < 0.0 || r < 0.0 || c >= self.nx as f64 || r >= self.ny as f64 {
            return None;
        }
        Some((c as usize, r as usize))
    }

    /// Encode as EXR bytes (see the module doc for the frame).
    pub fn to_exr_bytes(&self) -> std::result::Result<Vec<u8>, exr::error::Error> {
        let ch = AnyChannel::new("Z", FlatSamples::F32(self.heights.clone()));
        let mut attrs = LayerAttributes::named("height");
        attrs.other.insert(
            Text::from("isomill:cellSize"),
            AttributeValue::F32(self.cell as f32),
        );
        attrs.other.insert(
            Text::from("isomill:origin"),
            AttributeValue::FloatVec3((
                self.origin_x as f32,
                self.origin_y as f32,
                if self.floor.is_finite() {
                    self.floor
                } else {
                    0.0
                },
            )),
        );
        let layer = Layer::new(
            (self.nx, self.ny),
            attrs,
            Encoding::SMALL_LOSSLESS,
            AnyChannels::sort(SmallVec::from_vec(vec![ch])),
        );
        let mut buf = Vec::new();
        Image::from_layer(layer)
            .write()
            .to_buffered(std::io::Cursor::new(&mut buf))?;
        Ok(buf)
    }

    /// Write atomically as EXR.
    pub fn write_exr(&self, path: &Path) -> std::result::Result<(), HeightFieldIoError> {
        let p = path.display().to_string();
        let bytes = self
            .to_exr_bytes()
            .map_err(|source| HeightFieldIoError::Exr {
                path: p.clone(),
                source,
            })?;
        crate::fsutil::write_atomic(path, &bytes)
            .map_err(|source| HeightFieldIoError::Io { path: p, source })
    }

    /// Read a height-field EXR written by [`HeightField::write_exr`].
    pub fn read_exr(path: &Path) -> std::result::Result<Self, HeightFieldIoError> {
        let p = path.display().to_string();
        let image = read_first_layer(path).map_err(|source| HeightFieldIoError::Exr {
            path: p.clone(),
            source,
        })?;
        let fmt = |why: &str| HeightFieldIoError::Format {
            path: p.clone(),
            why: why.to_string(),
        };
        let layer = &image.layer_data;
        let size = layer.size;
        let attr = |name: &str| {
            layer
                .attributes
                .other
                .get(&Text::from(name))
                .or_else(|| image.attributes.other.get(&Text::from(name)))
        };
        let cell = match attr("isomill:cellSize") {
            Some(AttributeValue::F32(c)) if *c > 0.0 => *c as f64,
            _ => return Err(fmt("missing or bad isomill:cellSize (f32 > 0)")),
        };
        let (ox, oy, oz) = match attr("isomill:origin") {
            Some(AttributeValue::FloatVec3(v)) => *v,
            _ => return Err(fmt("missing isomill:origin (v3f)")),
        };
        let ch = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name == *"Z")
            .ok_or_else(|| fmt("no channel Z"))?;
        let heights: Vec<f32> = ch.sample_data.values_as_f32().collect();
        if heights.len() != size.0 * size.1 {
            return Err(fmt("channel Z has the wrong sample count"));
        }
        Ok(HeightField {
            nx: size.0,
            ny: size.1,
            cell,
            origin_x: ox as f64,
            origin_y: oy as f64,
            floor: oz,
            heights,
        })
    }
}

/// The first valid layer of an EXR file, every channel and attribute, flat samples.
pub(crate) fn read_first_layer(
    path: &Path,
) -> exr::error::Result<Image<Layer<AnyChannels<FlatSamples>>>> {
    read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_and_roundtrip() {
        let b: StockBox = "0,0,-10:10,5,0".parse().unwrap();
        let mut h = HeightField::from_stock(&b, 0.5);
        assert_eq!((h.nx, h.ny), (20, 10));
        assert_eq!(h.cell_center(0, 0), (0.25, 4.75));
        assert_eq!(h.cell_of(9.9, 0.1), Some((19, 9)));
        h.heights[3] = -2.5;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.exr");
        h.write_exr(&path).unwrap();
        let r = HeightField::read_exr(&path).unwrap();
        assert_eq!(r, h);
        assert!("1,2:3".parse::<StockBox>().is_err());
        assert!("0,0,0:0,1,1".parse::<StockBox>().is_err());
    }
}
