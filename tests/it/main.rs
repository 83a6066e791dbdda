//! Integration tests: one binary, with shared helpers in `common`.

mod bench;
mod clinical;
mod common;
mod daemon_api;
mod daemon_cli;
mod daemon_config;
mod daemon_demo;
mod daemon_inputs;
mod daemon_jobs;
mod daemon_journal;
mod daemon_link;
mod daemon_offsets;
mod daemon_recovery;
mod daemon_resume;
mod daemon_serial;
mod daemon_sim;
mod depthmap;
mod e2e;
mod phantom;
mod render;
mod render_cli;
mod shade;
mod soak;
mod toolpath;
mod volume_io;
mod volume_limits;
