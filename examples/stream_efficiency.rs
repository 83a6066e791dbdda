//! Streaming efficiency of the daemon's serial link on the paced software mill.
//!
//! `cargo run --release --example stream_efficiency -- [--quick] [out-dir]`
//!
//! The same measurement as `isomill bench stream` ([`isomill::bench::stream`]): short-segment
//! rasters at 115 200 baud in real time, one link-limited and one motion-limited, each sent
//! by the daemon's `SerialLink`, by the protocol streamer alone (character counting) and by
//! send-response. Efficiency is `max(link-limited, motion-limited) / wall`, the motion bound
//! being `toolpath::motion::estimate`, the simulator's own planner model.

use std::path::PathBuf;

use isomill::bench::stream::{run, StreamPlan};

fn main() {
    let mut plan = StreamPlan::full();
    let mut out = PathBuf::from("out/bench");
    for a in std::env::args().skip(1) {
        if a == "--quick" {
            plan = StreamPlan::quick();
        } else {
            out = PathBuf::from(a);
        }
    }
    match run(&plan, &out, &mut std::io::stderr()) {
        Ok((_, summary)) => print!("{summary}"),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
}
