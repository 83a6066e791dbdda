//! Scheduling rays over tiles with rayon.
//!
//! Each pixel's value is a pure function of the scene and the pixel, and tiles are written
//! back by index, so the output is bit-identical for any number of threads; only the order
//! in which progress is reported varies.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use super::camera::Camera;
use super::caster::{cast, Ray, Scene};

/// Tile edge, pixels: small enough to balance two cores, large enough to amortise the
/// progress callback.
pub const TILE: usize = 16;

/// Depths (mm from the image plane, +inf for misses), normals, the entry caps (rays that
/// started inside material) and the number of hits.
pub struct Image {
    pub z: Vec<f32>,
    pub normal: Vec<[f32; 3]>,
    pub cap: Vec<bool>,
    pub hits: u64,
}

/// One tile's depths, normals and entry-cap flags, in its own row-major order.
type Tile = (Vec<f32>, Vec<[f32; 3]>, Vec<bool>);

/// Casts every pixel of `camera` (call inside the render's thread pool).
pub fn render_tiles(
    scene: &Scene,
    camera: &Camera,
    progress: Option<&(dyn Fn(u64) + Sync)>,
) -> Image {
    let (w, h) = (camera.width, camera.height);
    let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let done = AtomicU64::new(0);
    let tiles: Vec<Tile> = (0..tw * th)
        .into_par_iter()
        .map(|tile| {
            let (c0, r0) = ((tile % tw) * TILE, (tile / tw) * TILE);
            let (c1, r1) = ((c0 + TILE).min(w), (r0 + TILE).min(h));
            let n = (c1 - c0) * (r1 - r0);
            let mut z = Vec::with_capacity(n);
            let mut nn = Vec::with_capacity(n);
            let mut cap = Vec::with_capacity(n);
            for r in r0..r1 {
                for c in c0..c1 {
                    let ray = Ray {
                        origin: camera.pixel_centre(c, r),
                        dir: camera.view,
                    };
                    match cast(scene, &ray) {
                        Some(hit) => {
                            z.push(hit.t as f32);
                            nn.push(hit.normal.as_vec3().to_array());
                            cap.push(hit.entry);
                        }
                        None => {
                            z.push(f32::INFINITY);
                            nn.push([0.0; 3]);
                            cap.push(false);
                        }
                    }
                }
            }
            let total = done.fetch_add(n as u64, Ordering::Relaxed) + n as u64;
            if let Some(p) = progress {
                p(total);
            }
            (z, nn, cap)
        })
        .collect();
    let mut z = vec![f32::INFINITY; w * h];
    let mut normal = vec![[0.0f32; 3]; w * h];
    let mut cap = vec![false; w * h];
    for (tile, (tz, tn, tc)) in tiles.into_iter().enumerate() {
        let (c0, r0) = ((tile % tw) * TILE, (tile / tw) * TILE);
        let c1 = (c0 + TILE).min(w);
        let tw_px = c1 - c0;
        for (i, ((zv, nv), cv)) in tz.into_iter().zip(tn).zip(tc).enumerate() {
            let idx = (r0 + i / tw_px) * w + c0 + i % tw_px;
            z[idx] = zv;
            normal[idx] = nv;
            cap[idx] = cv;
        }
    }
    let hits = z.iter().filter(|v| v.is_finite()).count() as u64;
    Image {
        z,
        normal,
        cap,
        hits,
    }
}
