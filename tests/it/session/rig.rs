//! A session and the simulated mill in memory on one virtual clock: bytes move between
//! them at once (or through the test's filters), and time jumps to whichever of the two has
//! something due next. Nothing sleeps.

use std::time::Duration;

use isomill_protocol::session::{Event, Request, StreamRequest};
use isomill_protocol::{Session, SessionConfig, StreamEvent};
use isomill_sim::{Machine, MachineConfig};

/// What a filter on the wire does to a chunk of bytes.
pub type Filter = Box<dyn FnMut(Vec<u8>) -> Vec<u8>>;

pub fn config() -> SessionConfig {
    SessionConfig {
        status_poll: Duration::from_millis(50),
        answer_timeout: Duration::from_secs(2),
        dead_after_polls: 10,
        travel_mm: None,
    }
}

pub struct Rig {
    pub mill: Machine,
    pub sess: Session,
    pub now: Duration,
    pub events: Vec<Event>,
    /// Every byte the session sent.
    pub sent: Vec<u8>,
    /// What the mill's bytes go through before the session reads them.
    pub from_mill: Filter,
    /// What the session's bytes go through before the mill reads them.
    pub to_mill: Filter,
    /// The size of each piece the mill's output is handed over in (a port delivers bytes
    /// in pieces of any size).
    pub chunk: Box<dyn FnMut() -> usize>,
    next_id: u64,
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

impl Rig {
    pub fn new(cfg: SessionConfig) -> Rig {
        Rig::with_mill(cfg, MachineConfig::default())
    }

    pub fn with_mill(cfg: SessionConfig, mill: MachineConfig) -> Rig {
        let mut mill = Machine::new(mill);
        // The power-up banner is gone before the session opens the port.
        mill.advance(0.0);
        let _ = mill.poll_output();
        Rig {
            mill,
            sess: Session::new(cfg, Duration::ZERO),
            now: Duration::ZERO,
            events: Vec::new(),
            sent: Vec::new(),
            from_mill: Box::new(|b| b),
            to_mill: Box::new(|b| b),
            chunk: Box::new(|| usize::MAX),
            next_id: 1,
        }
    }

    /// A rig past the handshake.
    pub fn connected(cfg: SessionConfig) -> Rig {
        let mut rig = Rig::new(cfg);
        rig.until("the handshake", Duration::from_secs(5), |r| {
            r.events
                .iter()
                .any(|e| matches!(e, Event::Connected { .. }))
        });
        rig
    }

    /// Moves bytes both ways until neither side has anything more to say right now.
    fn exchange(&mut self) {
        loop {
            let mut moved = false;
            while let Some(b) = self.sess.poll_transmit() {
                moved = true;
                self.sent.extend_from_slice(&b);
                let b = (self.to_mill)(b);
                self.mill.handle_bytes(&b, secs(self.now));
            }
            let out = (self.from_mill)(self.mill.poll_output());
            let mut rest = &out[..];
            while !rest.is_empty() {
                moved = true;
                let n = (self.chunk)().clamp(1, rest.len());
                self.sess.handle_bytes(&rest[..n], self.now);
                rest = &rest[n..];
            }
            while let Some(e) = self.sess.poll_event() {
                moved = true;
                self.events.push(e);
            }
            if !moved {
                return;
            }
        }
    }

    /// Runs until `done` holds, at most `limit` of virtual time; whether it held.
    pub fn run_until(&mut self, limit: Duration, mut done: impl FnMut(&Rig) -> bool) -> bool {
        let end = self.now + limit;
        loop {
            self.exchange();
            if done(self) {
                return true;
            }
            if self.now >= end {
                return false;
            }
            let mill = self.mill.next_event().map(Duration::from_secs_f64);
            let next = [self.sess.poll_timeout(), mill]
                .into_iter()
                .flatten()
                .min()
                .unwrap_or(end);
            self.now = next.max(self.now + Duration::from_micros(100)).min(end);
            self.mill.advance(secs(self.now));
            self.sess.handle_timeout(self.now);
        }
    }

    /// As [`Rig::run_until`], failing the test when `done` never holds.
    pub fn until(&mut self, what: &str, limit: Duration, done: impl FnMut(&Rig) -> bool) {
        assert!(
            self.run_until(limit, done),
            "never saw {what} within {limit:?}; events {:#?}",
            self.events
        );
    }

    pub fn request(&mut self, req: Request) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        self.sess.request(id, req, self.now);
        id
    }

    /// Starts streaming `lines` (numbered from 1).
    pub fn stream(&mut self, lines: &[String]) -> u64 {
        let lines = lines
            .iter()
            .enumerate()
            .map(|(i, t)| (i as u64 + 1, t.clone()))
            .collect();
        self.request(Request::Stream(StreamRequest {
            lines,
            done_before: 0,
            guard: None,
        }))
    }

    /// The stream events of request `id`, in order.
    pub fn stream_events(&self, id: u64) -> Vec<StreamEvent> {
        self.events
            .iter()
            .filter_map(|e| match e {
                Event::Stream(i, s) if *i == id => Some(s.clone()),
                _ => None,
            })
            .collect()
    }

    /// How stream `id` ended, if it has.
    pub fn outcome(&self, id: u64) -> Option<StreamEvent> {
        self.stream_events(id)
            .into_iter()
            .find(|e| !matches!(e, StreamEvent::Progress { .. }))
    }

    /// Runs until stream `id` has ended; how it ended.
    pub fn finish(&mut self, id: u64, limit: Duration) -> StreamEvent {
        self.until("the end of the stream", limit, |r| r.outcome(id).is_some());
        self.outcome(id).unwrap_or(StreamEvent::Done)
    }

    /// The last progress of stream `id`: (acked, executed).
    pub fn progress(&self, id: u64) -> Option<(u64, u64)> {
        self.stream_events(id).iter().rev().find_map(|e| match e {
            StreamEvent::Progress { acked, executed } => Some((*acked, *executed)),
            _ => None,
        })
    }

    pub fn closed(&self) -> Option<String> {
        self.events.iter().find_map(|e| match e {
            Event::Closed(why) => Some(why.clone()),
            _ => None,
        })
    }

    /// Where `pat` first occurs in what the session sent after byte `from`.
    pub fn sent_at(&self, pat: &[u8], from: usize) -> Option<usize> {
        self.sent
            .get(from..)?
            .windows(pat.len())
            .position(|w| w == pat)
            .map(|i| i + from)
    }
}

/// `n` moves along X at `feed` mm/min, 1 mm apart.
pub fn moves(n: usize, feed: u32) -> Vec<String> {
    (1..=n).map(|i| format!("G1X{i}F{feed}")).collect()
}
