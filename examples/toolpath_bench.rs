//! Toolpath timings (measured, never asserted).
//!
//! `cargo run --release --example toolpath_bench [size] [pixel_mm] [tool]`: the CL surface of a
//! seeded random size×size grid (defaults 1024, 0.1, ball:6), automatic kernel and deque alone.
//! `cargo run --release --example toolpath_bench plan [size]`: a whole plan (roughing flat:6,
//! finishing ball:6 at scallop 0.02) of the steep dome of `isomill bench toolpath`.

use isomill::bench::cl_surface::bench_cl_surface;
use isomill::toolpath::Kernel;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("plan") {
        let size = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1024);
        plan(size);
        return;
    }
    let size = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1024);
    let pixel = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.1);
    let tool: isomill::toolpath::ToolShape = match args.get(3).map_or("ball:6", |s| s).parse() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    // Warm-up (thread pool, page faults), then measured runs.
    let _ = bench_cl_surface(size.min(128), pixel, &tool, Kernel::Auto);
    for kernel in [Kernel::Auto, Kernel::Deque] {
        for _ in 0..3 {
            let r = bench_cl_surface(size, pixel, &tool, kernel);
            println!("{}", serde_json::to_string(&r).unwrap_or_default());
        }
    }
}

fn plan(n: usize) {
    use isomill::toolpath::*;
    let (dm, mut s) = isomill::bench::toolpath::steep_case(n);
    s.rough = Some(RoughSettings {
        tool: Tool::new("flat:6".parse().expect("tool")),
        stepdown: 2.0,
        allowance: 0.3,
        stepover: None,
    });
    let t0 = std::time::Instant::now();
    match isomill::toolpath::plan(&dm, &s) {
        Ok(p) => {
            println!("plan {n}x{n}: {:.2} s wall", t0.elapsed().as_secs_f64());
            println!("{}", serde_json::to_string(&p.summary).unwrap_or_default());
        }
        Err(e) => eprintln!("plan failed: {e}"),
    }
}
