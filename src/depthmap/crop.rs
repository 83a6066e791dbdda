//! Cutting a depth-map down to a world XY window, for frames whose image axes lie along the
//! world's X and Y (a view down or up Z).

use super::DepthMap;

impl DepthMap {
    /// The pixels whose centres fall in the world window `x` × `y` (closed ranges, mm), with
    /// the frame's origin moved to the first of them; `None` when no centre falls inside.
    pub fn crop(&self, x: (f64, f64), y: (f64, f64)) -> Option<DepthMap> {
        let centre = |c: usize, r: usize| {
            self.origin
                + self.right * (c as f64 * self.pixel_size)
                + self.down * (r as f64 * self.pixel_size)
        };
        let inside = |c: usize, r: usize| {
            let w = centre(c, r);
            (x.0..=x.1).contains(&w.x) && (y.0..=y.1).contains(&w.y)
        };
        let cols: Vec<usize> = (0..self.width)
            .filter(|&c| (0..self.height).any(|r| inside(c, r)))
            .collect();
        let rows: Vec<usize> = (0..self.height)
            .filter(|&r| (0..self.width).any(|c| inside(c, r)))
            .collect();
        let (&c0, &r0) = (cols.first()?, rows.first()?);
        let (w, h) = (cols.len(), rows.len());
        let mut dm = self.clone();
        (dm.width, dm.height) = (w, h);
        dm.origin = centre(c0, r0);
        dm.z.clear();
        dm.normal.clear();
        dm.cap.clear();
        for r in r0..r0 + h {
            for c in c0..c0 + w {
                let i = self.index(c, r);
                dm.z.push(self.z[i]);
                dm.normal.push(self.normal[i]);
                if !self.cap.is_empty() {
                    dm.cap.push(self.is_cap(i));
                }
            }
        }
        Some(dm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    #[test]
    fn keeps_the_pixels_inside_and_moves_the_origin() {
        // 6 × 4 pixels of 0.5 mm seen down −z, row 0 at the largest y.
        let mut dm = DepthMap::looking_down(6, 4, 0.5, |c, r| (r * 6 + c) as f32);
        dm.origin = DVec3::new(10.0, 20.0, 5.0);
        let c = dm.crop((10.4, 11.2), (19.0, 19.6)).unwrap();
        assert_eq!((c.width, c.height), (2, 2));
        assert_eq!(c.origin, DVec3::new(10.5, 19.5, 5.0));
        // Columns 1–2 of rows 1–2.
        assert_eq!(c.z, vec![7.0, 8.0, 13.0, 14.0]);
        assert!(dm.crop((0.0, 1.0), (0.0, 1.0)).is_none());
        // Entry-cap flags are cropped with their pixels.
        dm.cap = (0..24).map(|i| i == 13).collect();
        let c = dm.crop((10.4, 11.2), (19.0, 19.6)).unwrap();
        assert_eq!(c.cap, vec![false, false, true, false]);
    }
}
