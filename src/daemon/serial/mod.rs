//! The real mill: a GRBL board on a serial port (or a pseudo-terminal), driven through the
//! protocol crate's [`Session`](isomill_protocol::Session).
//!
//! One task owns the port (`task`). It connects (with backoff) and shuttles bytes, timers
//! and requests between the port and one session per connection: the session resets the
//! board, reads its setup, polls its status, streams programs and says when the link is dead
//! (end of file or an I/O error end it too), and the task reconnects. A
//! [`SerialLink`] is the handle the daemon holds: it refuses what the present status rules
//! out (no mill, a stream running, the wrong machine state) before the task sees it.
//!
//! Each event after which the machine position may be wrong (a new connection, a reset
//! nobody asked for, an alarm that loses the position) starts a new position epoch
//! ([`super::position`]); homing and setting work zero mark the position as set again.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use isomill_protocol::MachineState;
use tokio::sync::{mpsc, oneshot, watch};

#[cfg(test)]
mod handover_tests;
mod task;

use super::config::{MachineSettings, SerialSettings, Timing};
use super::journal::now_ms;
use super::link::{
    LinkError, MillCommand, MillLink, MillSetup, MillStatus, Program, SetupDone, SetupOp,
    StreamEvent,
};
use super::position::PositionTrust;
use task::{Ctl, Task};

pub struct SerialLink {
    ctl: mpsc::UnboundedSender<Ctl>,
    status: watch::Receiver<MillStatus>,
    streaming: Arc<AtomicBool>,
    trust: Arc<Mutex<PositionTrust>>,
    shutdown: watch::Sender<bool>,
}

/// The position epoch a link starts at: epochs of an earlier daemon never come back.
fn first_epoch() -> u64 {
    now_ms().saturating_mul(1000)
}

impl SerialLink {
    /// Starts the connection task on the current runtime.
    pub fn spawn(serial: SerialSettings, machine: MachineSettings, timing: Timing) -> SerialLink {
        let (ctl, rx) = mpsc::unbounded_channel();
        let (tx, status) = watch::channel(MillStatus::disconnected(Some("connecting".into())));
        let (shutdown, shutdown_rx) = watch::channel(false);
        let streaming = Arc::new(AtomicBool::new(false));
        let trust = Arc::new(Mutex::new(PositionTrust {
            epoch: first_epoch(),
            lost: Some("the daemon started".into()),
            set_by: None,
            set_at_ms: None,
        }));
        let task = Task::new(
            serial,
            machine,
            timing,
            rx,
            shutdown_rx,
            tx,
            streaming.clone(),
            trust.clone(),
        );
        tokio::spawn(task.run());
        SerialLink {
            ctl,
            status,
            streaming,
            trust,
            shutdown,
        }
    }

    /// Ends the connection task: a streaming mill is held first. Dropping the link does the
    /// same.
    pub fn shutdown(&self) {
        let _ = self.shutdown.send(true);
    }

    fn send(&self, c: Ctl) -> Result<(), LinkError> {
        self.ctl
            .send(c)
            .map_err(|_| LinkError::NotConnected(Some("link task ended".into())))
    }

    fn connected(&self) -> Result<MillStatus, LinkError> {
        let st = self.status.borrow().clone();
        if !st.connected {
            return Err(LinkError::NotConnected(st.last_problem));
        }
        Ok(st)
    }
}

impl Drop for SerialLink {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl MillLink for SerialLink {
    fn command(&self, cmd: MillCommand) -> Result<(), LinkError> {
        self.connected()?;
        if cmd == MillCommand::Unlock && self.streaming.load(Ordering::SeqCst) {
            return Err(LinkError::Busy("a program is streaming".into()));
        }
        self.send(Ctl::Command(cmd))
    }

    fn status(&self) -> watch::Receiver<MillStatus> {
        self.status.clone()
    }

    fn start_stream(
        &self,
        _job_id: u64,
        program: Program,
        events: mpsc::Sender<StreamEvent>,
    ) -> Result<(), LinkError> {
        let st = self.connected()?;
        if st.state != Some(MachineState::Idle) {
            return Err(LinkError::Busy(format!(
                "the mill is {}, not Idle",
                st.state_text()
            )));
        }
        if self.streaming.swap(true, Ordering::SeqCst) {
            return Err(LinkError::Busy("a program is already streaming".into()));
        }
        self.send(Ctl::Stream { program, events })
    }

    fn read_setup(&self) -> Result<oneshot::Receiver<Result<MillSetup, LinkError>>, LinkError> {
        self.connected()?;
        let (tx, rx) = oneshot::channel();
        self.send(Ctl::Setup(tx))?;
        Ok(rx)
    }

    fn position_trust(&self) -> PositionTrust {
        task::lock_trust(&self.trust).clone()
    }

    fn operate(&self, op: SetupOp) -> oneshot::Receiver<Result<SetupDone, LinkError>> {
        let (tx, rx) = oneshot::channel();
        let refusal = match self.connected() {
            Err(e) => Some(e),
            Ok(_) if self.streaming.load(Ordering::SeqCst) => {
                Some(LinkError::Busy("a program is streaming".into()))
            }
            Ok(st) => refusal(op, &st),
        };
        match refusal {
            Some(e) => {
                let _ = tx.send(Err(e));
            }
            None => {
                if let Err(mpsc::error::SendError(Ctl::Operate { reply, .. })) =
                    self.ctl.send(Ctl::Operate { op, reply: tx })
                {
                    let _ =
                        reply.send(Err(LinkError::NotConnected(Some("link task ended".into()))));
                }
            }
        }
        rx
    }
}

/// Why the link refuses `op` with the mill as `st` says before asking it: GRBL runs `$H`
/// from Idle or Alarm only, and `G10` only from Idle.
fn refusal(op: SetupOp, st: &MillStatus) -> Option<LinkError> {
    let (ok, needs) = match op {
        SetupOp::Home => (
            matches!(st.state, Some(MachineState::Idle | MachineState::Alarm)),
            "homing needs it Idle or in Alarm",
        ),
        SetupOp::Zero { .. } => (
            st.state == Some(MachineState::Idle),
            "setting work zero needs it Idle",
        ),
    };
    (!ok).then(|| LinkError::Busy(format!("the mill is {}: {needs}", st.state_text())))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn in_state(state: MachineState) -> MillStatus {
        MillStatus {
            state: Some(state),
            connected: true,
            ..MillStatus::disconnected(None)
        }
    }

    #[test]
    fn refusals_follow_the_machine_state() {
        let all = SetupOp::Zero {
            x: true,
            y: true,
            z: true,
        };
        assert!(refusal(SetupOp::Home, &in_state(MachineState::Alarm)).is_none());
        assert!(refusal(SetupOp::Home, &in_state(MachineState::Hold(0))).is_some());
        assert!(refusal(all, &in_state(MachineState::Alarm)).is_some());
        assert!(refusal(all, &in_state(MachineState::Run)).is_some());
        assert!(refusal(all, &in_state(MachineState::Idle)).is_none());
    }
}
