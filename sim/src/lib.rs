//! isomill-sim: a software GRBL 1.1h mill on a pseudo-terminal that cuts a virtual stock.
//!
//! - [`machine::Machine`]: the in-memory GRBL core (`handle_bytes`, `advance`, `poll_output`).
//! - [`planner`], [`clock`], [`link`]: motion, simulated time, the paced serial link.
//! - [`stock`], [`tool`], [`removal`], [`cut`]: the height-field stock and material removal.
//! - [`verify`]: comparing a cut with a target surface.
//! - [`realtime`], [`status`]: the protocol crate's realtime bytes and status report, acted on
//!   and filled in by the mill.
//! - [`faults`]: seeded fault injection; [`pty`] and [`server`]: the pseudo-terminal mill.

pub mod app;
pub mod clock;
pub mod cut;
pub mod door;
pub mod exec;
pub mod faults;
pub mod fsutil;
pub mod link;
pub mod machine;
pub mod options;
pub mod pending;
pub mod pins;
pub mod planner;
pub mod pty;
pub mod realtime;
pub mod removal;
pub mod report;
pub mod server;
pub mod settings;
pub mod status;
pub mod stock;
pub mod timers;
pub mod tool;
pub mod verify;

pub use machine::{Machine, MachineConfig, State, DEFAULT_BLOCK_TIME_S};
pub use options::BuildOptions;
pub use pins::Pins;
pub use server::{Sim, SimConfig, SimError, SimHandle};
