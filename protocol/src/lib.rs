//! isomill-protocol: the language between a controller and a GRBL 1.1h mill, with no I/O.
//!
//! - [`mod@preparse`]: GRBL's line pre-parser (comments, whitespace, case, 79-character limit).
//! - [`block`] + [`validate`]: G-code blocks in two stages, [`parse_block`] (syntax) and
//!   [`Block::validate`] (needs modal state, offsets, position), with GRBL's error codes in
//!   GRBL's order.
//! - [`system`]: `$` lines.
//! - [`modal`]: the parser's modal state; [`modal_report`]: its `$G` report and a G-code
//!   preamble restoring it.
//! - [`message`] / [`status`] / [`framing`]: lines from the mill, parsed and formatted;
//!   [`numfmt`]: GRBL's number printing.
//! - [`realtime`]: the single-byte realtime commands.
//! - [`program`] + [`streamer`]: a program stripped for sending, and a sans-IO
//!   character-counting sender; [`session`]: one connection to a mill around it (handshake,
//!   status polling and liveness, setup reads, hold, resume and abort).
//! - [`codes`]: the error and alarm tables; [`options`]: the `$I` build options and the
//!   lines each decides.
//! - [`reader`]: a program read line by line into machine-coordinate motions;
//!   [`mod@bounds`]: those motions against the machine travel and the stock, both an
//!   [`Aabb`] ([`aabb`]).
//! - [`motion`]: GRBL's planner arithmetic (junction speeds, replanning, look-ahead run
//!   time), shared by the simulated mill and the host's run-time estimate.
//!
//! Inputs are `handle_*(…, now)`, outputs `poll_*()`; time is always passed in as a
//! [`std::time::Duration`] since an arbitrary epoch chosen by the caller.
//!
//! The GRBL build modelled is 1.1h with its default `config.h`, except that M7 (mist) is
//! accepted as if `ENABLE_M7` were set; three axes (X Y Z), tool length offset on Z,
//! variable spindle, no parking override (M56) and no single-axis homing (`$HX`).
//! Where GRBL relies on C's float→integer conversions (`G300`, `T` and `L` values) the
//! x86 PC build's wrap-around is reproduced.

pub mod aabb;
pub mod block;
pub mod bounds;
pub mod codes;
pub mod framing;
pub mod message;
pub mod modal;
pub mod modal_report;
pub mod motion;
pub mod numfmt;
pub mod options;
pub mod preparse;
pub mod program;
pub mod reader;
pub mod realtime;
pub mod session;
pub mod status;
pub mod streamer;
pub mod system;
pub mod validate;

pub use aabb::{Aabb, AabbError};
pub use block::{parse_block, parse_jog, parse_preparsed, Block, CoolantCommand, NonModal};
pub use codes::{AlarmCode, Feedback, GrblError};
pub use framing::MessageParser;
pub use message::{Message, ParamKind, ParseError, BANNER};
pub use modal::{
    Coolant, Distance, FeedMode, ModalState, MotionMode, Plane, ProgramFlow, Spindle,
    ToolLengthMode, Units,
};
pub use options::{BuildOption, BuildOptions, Gate, Refusal, OPTIONS};
pub use preparse::{preparse, LineAssembler, Preparsed, MAX_LINE_CHARS};
pub use program::{LoadError, PreparedLine, Program, SendKind};
pub use realtime::{classify_rx_byte, Realtime, RxByte};
pub use session::{
    Command, Failure, MillAlarm, MillError, MillSetup, Problem, Session, SessionConfig, SetupDone,
    SetupOp, StreamEvent,
};
pub use status::{Accessories, MachineState, Pins, Position, StatusReport};
pub use streamer::{AbortReport, Event, HaltReason, Phase, StreamMode, Streamer, StreamerConfig};
pub use system::{parse_system_line, system_gate, RestoreKind, SystemCommand, SystemGate};
pub use validate::{Action, HomeSlot, JogMove, Motion, Offsets, ValidBlock, Validated};

#[cfg(test)]
mod block_tests;
#[cfg(test)]
mod streamer_tests;
