use isomill::toolpath::cls::{cl_grid, Cover};
use isomill::toolpath::raster::{line_indices, Axis, ExactSampler};
use isomill::toolpath::*;
use std::time::Instant;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let dm = isomill::depthmap::DepthMap::read_exr(std::path::Path::new(&a[1])).unwrap();
    let k: usize = a.get(2).map_or(1, |s| s.parse().unwrap());
    let every: usize = a.get(3).map_or(1, |s| s.parse().unwrap());
    let stock = isomill::cli::toolpath::default_stock(&dm).unwrap();
    let mut tool = Tool::new(ToolShape::Ball { d: 3.0 });
    tool.flute_length = 200.0;
    let s = ToolpathSettings::new(stock, tool);
    let (_pl, hg) = target_surface(&dm, &s).unwrap();
    println!("{}x{} spacing {}", hg.width, hg.height, hg.spacing);
    let t0 = Instant::now();
    let cover = Cover { ax: 1, ay: 0, slack: 0.00707 };
    let cl = cl_grid(&hg, &s.tool.shape, cover);
    println!("cl grid {:.3}s", t0.elapsed().as_secs_f64());
    let sampler = ExactSampler { hg: &hg, tool: s.tool.shape, axis: Axis::X, slack: 0.00707, eps: 0.00025, lift: 0.00025, max_depth: 4, grid: Some(&cl), top: stock.top() };
    let mut worst = Vec::new();
    let t1 = Instant::now();
    for line in line_indices(hg.height, k).into_iter().step_by(every) {
        let t = Instant::now();
        let (_v, st) = sampler.line(line, |_, _| true);
        worst.push((t.elapsed().as_secs_f64(), line, st));
    }
    println!("lines {:.3}s", t1.elapsed().as_secs_f64());
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    for w in worst.iter().take(5) { println!("{:.3}s line {} {:?}", w.0, w.1, w.2); }
}
