//! Interleavings: however the mill's output is cut into pieces and however often status is
//! polled, a program streams to the end with every line executed and counted.

use std::time::Duration;

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use isomill_protocol::StreamEvent;

use super::rig::{config, moves, Rig};

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn any_chunking_and_poll_rate_streams_the_whole_program(
        seed in any::<u64>(),
        max_chunk in 1usize..40,
        poll_ms in 5u64..200,
        lines in 1usize..25,
        feed in prop::sample::select(vec![300u32, 1200, 6000]),
    ) {
        let mut cfg = config();
        cfg.status_poll = Duration::from_millis(poll_ms);
        let mut rig = Rig::connected(cfg);
        let mut rng = Pcg64::seed_from_u64(seed);
        rig.chunk = Box::new(move || rng.random_range(1..=max_chunk));
        let id = rig.stream(&moves(lines, feed));
        prop_assert_eq!(rig.finish(id, Duration::from_secs(600)), StreamEvent::Done);
        let n = lines as u64;
        prop_assert_eq!(rig.progress(id), Some((n, n)));
        prop_assert_eq!(rig.mill.position(), [lines as f64, 0.0, 0.0]);
        let mut last = (0, 0);
        for e in rig.stream_events(id) {
            if let StreamEvent::Progress { acked, executed } = e {
                prop_assert!(executed <= acked, "{} executed of {} acked", executed, acked);
                prop_assert!(acked >= last.0 && executed >= last.1);
                last = (acked, executed);
            }
        }
    }
}
