//! isomill: from a CT volume to a milled surface.
//!
//! The library holds everything; `main.rs` only parses arguments, sets up tracing and calls
//! [`cli::run`].

pub mod bench;
pub mod cli;
pub mod cutcheck;
pub mod daemon;
pub mod depthmap;
pub mod fill;
pub mod fsutil;
pub mod image;
pub mod render;
pub mod toolpath;
pub mod volume;
