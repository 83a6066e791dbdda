//! Wire behaviour of the in-memory mill beyond single lines.

use isomill_sim::settings::Settings;
use isomill_sim::{MachineConfig, State};

use crate::common::{is_response, Driver};

fn cfg_with(settings: &[(u16, f64)]) -> MachineConfig {
    let mut s = Settings::default();
    for &(id, v) in settings {
        s.set(id, v).unwrap();
    }
    MachineConfig {
        settings: s,
        ..MachineConfig::default()
    }
}

#[test]
fn ok_is_withheld_while_the_planner_is_full() {
    let mut d = Driver::new(cfg_with(&[(10, 3.0)]));
    let mut prog = String::new();
    for i in 1..=20 {
        prog.push_str(&format!("G1X{i}F100\n"));
    }
    let got = d.send(prog.as_bytes());
    assert_eq!(got.iter().filter(|l| *l == "ok").count(), 15);
    let st = d.send(b"?");
    assert!(st[0].starts_with("<Run|MPos:"), "{st:?}");
    assert!(st[0].contains("|Bf:0,"), "{st:?}");
    let mut oks = 15;
    while d.m.state() != State::Idle {
        oks += d.run(0.1, 0.1).iter().filter(|l| *l == "ok").count();
    }
    assert_eq!(oks, 20);
    assert_eq!(d.m.position(), [20.0, 0.0, 0.0]);
}

#[test]
fn rx_overflow_drops_bytes_silently() {
    let mut d = Driver::new(MachineConfig::default());
    // Fill the planner with slow moves first, so nothing drains the RX buffer.
    let mut fill = String::new();
    for i in 1..=16 {
        fill.push_str(&format!("G1X{i}F10\n"));
    }
    d.send(fill.as_bytes());
    let blast: Vec<u8> = (0..30)
        .flat_map(|i| format!("G1Y{i:03}F10\n").into_bytes())
        .collect();
    assert_eq!(blast.len(), 300);
    d.send(&blast);
    assert_eq!(d.m.rx_dropped(), 300 - 128);
    assert_eq!(d.m.rx_free(), 0);
    // Not hung: realtime still works, a reset recovers.
    let st = d.send(b"?");
    assert!(st.iter().any(|l| l.starts_with("<Run|")), "{st:?}");
    let r = d.send(&[0x18]);
    assert_eq!(r, vec!["ALARM:3"]);
    // The firmware re-initialises half a second later.
    assert_eq!(
        d.run(0.6, 0.01),
        vec!["", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"]
    );
}

#[test]
fn status_fields_follow_grbl_refresh_counts() {
    let mut d = Driver::new(MachineConfig::default());
    let mut reports = Vec::new();
    for _ in 0..12 {
        reports.extend(d.send(b"?"));
    }
    assert_eq!(
        reports[0],
        "<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>"
    );
    // GRBL: the report after a WCO one carries Ov.
    assert_eq!(
        reports[1],
        "<Idle|MPos:0.000,0.000,0.000|FS:0,0|Ov:100,100,100>"
    );
    assert_eq!(reports[2], "<Idle|MPos:0.000,0.000,0.000|FS:0,0>");
    assert_eq!(
        reports[10],
        "<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>"
    );
    // An offset change brings WCO at once; $10=0 shows WPos.
    d.exchange("$10=0", 1.0);
    d.exchange("G92X-2", 1.0);
    let r = d.send(b"?");
    assert_eq!(
        r[0],
        "<Idle|WPos:-2.000,0.000,0.000|FS:0,0|WCO:2.000,0.000,0.000>"
    );
}

#[test]
fn feed_hold_decelerates_and_resume_finishes() {
    let mut d = Driver::new(MachineConfig::default());
    d.exchange("G1X50F300", 1.0);
    d.run(2.0, 0.01);
    let st = d.send(b"!?");
    assert!(st[0].starts_with("<Hold:1|"), "{st:?}");
    let x0 = d.m.position()[0];
    d.run(1.0, 0.01);
    let st = d.send(b"?");
    assert!(st[0].starts_with("<Hold:0|"), "{st:?}");
    // The prepared segments (40 to 50 ms at 5 mm/s: 0.20 to 0.25 mm) run out first, then
    // 5 mm/s at 10 mm/s² stops in 1.25 mm.
    let travel = d.m.position()[0] - x0;
    assert!((1.45 - 1e-9..=1.50 + 1e-9).contains(&travel), "{travel}");
    d.send(b"~");
    assert_eq!(d.m.state(), State::Run);
    d.run(20.0, 0.05);
    assert_eq!(d.m.state(), State::Idle);
    assert_eq!(d.m.position(), [50.0, 0.0, 0.0]);
}

#[test]
fn reset_while_moving_raises_alarm_3_and_unlock_works() {
    let mut d = Driver::new(MachineConfig::default());
    d.exchange("G1X50F300", 1.0);
    d.run(1.0, 0.01);
    let r = d.send(&[0x18]);
    assert_eq!(r, vec!["ALARM:3"]);
    // The firmware re-initialises half a second later.
    assert_eq!(
        d.run(0.6, 0.01),
        vec!["", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"]
    );
    assert_eq!(d.m.state(), State::Alarm);
    assert_eq!(d.exchange("G0X1", 1.0), vec!["error:9"]);
    assert_eq!(d.exchange("$X", 1.0), vec!["[MSG:Caution: Unlocked]", "ok"]);
    // A reset from a completed hold keeps the position and raises no alarm.
    d.exchange("G1X40F300", 1.0);
    d.run(1.0, 0.01);
    d.send(b"!");
    d.run(2.0, 0.01);
    let r = d.send(&[0x18]);
    assert_eq!(r, vec!["", "Grbl 1.1h ['$' for help]"]);
    assert_eq!(d.m.state(), State::Idle);
}

#[test]
fn soft_limit_raises_alarm_2_and_locks_until_reset() {
    let mut d = Driver::new(cfg_with(&[(22, 1.0), (20, 1.0)]));
    assert_eq!(d.m.state(), State::Alarm);
    d.exchange("$X", 1.0);
    let r = d.exchange("G0X10", 1.0);
    assert_eq!(r, vec!["ALARM:2", "[MSG:Reset to continue]"]);
    // Locked: lines are not even read.
    assert!(d.exchange("$X", 1.0).is_empty());
    let r = d.send(&[0x18]);
    assert_eq!(
        r,
        vec!["", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"]
    );
    // While moving, the mill first decelerates, then alarms (position kept).
    d.exchange("$X", 1.0);
    d.exchange("G1X-100F300", 1.0);
    d.run(2.0, 0.01);
    assert!(d.send(b"G0Y10\n").is_empty());
    let x0 = d.m.position()[0];
    let got = d.run(2.0, 0.01);
    assert_eq!(got, vec!["ALARM:2", "[MSG:Reset to continue]"]);
    // As a feed hold: the prepared segments, then 1.25 mm of deceleration.
    let travel = x0 - d.m.position()[0];
    assert!(
        (1.45 - 1e-9..=1.50 + 1e-9).contains(&travel),
        "{x0} {:?}",
        d.m.position()
    );
    let r = d.send(&[0x18]);
    assert_eq!(
        r,
        vec!["", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"]
    );
    // Jogs beyond travel are refused with error:15 instead.
    d.exchange("$X", 1.0);
    assert_eq!(d.exchange("$J=G91X20F100", 1.0), vec!["error:15"]);
}

#[test]
fn hard_limit_trips_when_leaving_travel() {
    let mut d = Driver::new(cfg_with(&[(21, 1.0)]));
    assert_eq!(d.exchange("G0X-2", 1.0), vec!["ok"]);
    d.finish();
    d.exchange("G1X1F300", 1.0);
    let got = d.run(2.0, 0.01);
    assert_eq!(got, vec!["ALARM:1", "[MSG:Reset to continue]"]);
    assert!(d.m.position()[0] > 0.0 && d.m.position()[0] < 0.01);
    assert_eq!(d.m.state(), State::Alarm);
}

#[test]
fn homing_cycle_ends_pulled_off_the_switches() {
    let mut d = Driver::new(cfg_with(&[(22, 1.0), (23, 1.0)]));
    d.send(b"$H\n");
    assert_eq!(d.m.state(), State::Home);
    let mut got = Vec::new();
    while !got.iter().any(|l: &String| is_response(l)) {
        got.extend(d.run(0.1, 0.1));
    }
    assert_eq!(got, vec!["ok"]);
    let p = d.m.position();
    assert!(
        (p[0] - (-200.0 + 1.0)).abs() < 1e-9
            && (p[1] + 1.0).abs() < 1e-9
            && (p[2] + 1.0).abs() < 1e-9,
        "{p:?}"
    );
    assert_eq!(d.m.state(), State::Idle);
}

#[test]
fn overrides_change_the_feed() {
    let mut d = Driver::new(MachineConfig::default());
    d.exchange("G1X100F300", 1.0);
    d.run(2.0, 0.01);
    let r = d.send(b"?");
    assert!(r[0].contains("|FS:300,0"), "{r:?}");
    d.send(&[0x91, 0x91]);
    d.run(1.0, 0.01);
    let r = d.send(b"?");
    assert!(r[0].contains("|FS:360,0"), "{r:?}");
    assert!(r[0].contains("|Ov:120,100,100"), "{r:?}");
}

#[test]
fn check_mode_parses_without_motion() {
    let mut d = Driver::new(MachineConfig::default());
    d.exchange("$C", 1.0);
    assert_eq!(d.exchange("G0X10", 1.0), vec!["ok"]);
    assert_eq!(d.exchange("G1X5", 1.0), vec!["error:22"]);
    assert_eq!(d.exchange("G1X5F100", 1.0), vec!["ok"]);
    assert_eq!(d.m.position(), [0.0; 3]);
    let r = d.exchange("$C", 1.0);
    assert_eq!(r, vec!["[MSG:Disabled]", "ok"]);
    assert_eq!(d.lines(), vec!["", "Grbl 1.1h ['$' for help]"]);
}

#[test]
fn jog_cancel_stops_and_idles() {
    let mut d = Driver::new(MachineConfig::default());
    assert_eq!(d.exchange("$J=G91X20F300", 1.0), vec!["ok"]);
    d.run(1.0, 0.01);
    assert_eq!(d.m.state(), State::Jog);
    d.send(&[0x85]);
    d.run(1.0, 0.01);
    assert_eq!(d.m.state(), State::Idle);
    // 3.75 mm in after 1 s at 5 mm/s, 0.20 to 0.25 mm of prepared segments, 1.25 mm
    // of deceleration.
    let x = d.m.position()[0];
    assert!((5.2 - 1e-9..=5.25 + 1e-9).contains(&x), "{x}");
    assert_eq!(d.exchange("G0X0", 1.0), vec!["ok"]);
}

#[test]
fn dwell_zero_is_a_barrier_and_m0_waits_for_cycle_start() {
    let mut d = Driver::new(MachineConfig::default());
    d.exchange("G1X5F300", 1.0);
    assert!(d.send(b"G4P0\n").is_empty());
    d.run(0.5, 0.01);
    assert_eq!(d.m.state(), State::Run);
    let mut got = Vec::new();
    while got.is_empty() {
        got = d.run(0.05, 0.05);
    }
    assert_eq!(got, vec!["ok"]);
    assert_eq!(d.m.position()[0], 5.0);
    d.exchange("G1X6F300", 1.0);
    d.send(b"M0\n");
    d.run(3.0, 0.05);
    let st = d.send(b"?");
    assert!(st[0].starts_with("<Hold:0|MPos:6.000"), "{st:?}");
    assert_eq!(d.send(b"~"), vec!["ok"]);
    assert_eq!(d.m.state(), State::Idle);
}

#[test]
fn arcs_are_split_by_grbl_segment_formula() {
    use isomill_protocol::Plane;
    let pts = isomill_sim::exec::arc_points(
        [0.0; 3],
        [10.0, 0.0, 0.0],
        [5.0, 0.0, 0.0],
        5.0,
        Plane::XY,
        true,
        0.002,
    );
    // floor(0.5·π·5 / sqrt(0.002·(10 − 0.002))) = 55
    assert_eq!(pts.len(), 55);
    for p in &pts {
        assert!((((p[0] - 5.0).powi(2) + p[1].powi(2)).sqrt() - 5.0).abs() < 1e-9);
        assert!(
            p[1] >= -1e-12,
            "clockwise from (0,0) to (10,0) about (5,0) goes through +Y"
        );
    }
    let mut d = Driver::new(MachineConfig::default());
    // 55 blocks: the ok waits until the last one fits in the planner.
    assert!(d.send(b"G2X10Y0I5J0F300\n").is_empty());
    let mut got = Vec::new();
    while got.is_empty() {
        got = d.run(0.05, 0.05);
    }
    assert_eq!(got, vec!["ok"]);
    d.finish();
    assert!((d.m.position()[0] - 10.0).abs() < 1e-9);
}

#[test]
fn eeprom_writes_lose_bytes_arriving_meanwhile() {
    let mut d = Driver::new(MachineConfig::default());
    // Sent back to back: the second line arrives while the setting is written.
    assert!(d.send(b"$110=600\nG0X-1\n").is_empty());
    assert_eq!(d.m.eeprom_lost(), 6);
    assert_eq!(d.run(0.05, 0.01), vec!["ok"]);
    assert_eq!(d.m.settings().max_rate(0), 600.0);
    assert_eq!(d.m.lines_received(), 1);
    // Sent alone (send-response), nothing is lost.
    assert_eq!(d.exchange("G10L2P1X-5", 1.0), vec!["ok"]);
    assert_eq!(d.exchange("G0X-1", 1.0), vec!["ok"]);
    assert_eq!(d.m.eeprom_lost(), 6);
}

#[test]
fn degenerate_settings_and_huge_words_do_not_hang() {
    let mut d = Driver::new(cfg_with(&[(120, 0.0), (110, 0.0)]));
    assert_eq!(d.exchange("G1X-0.01F100", 1.0), vec!["ok"]);
    d.run(1.0, 0.1);
    assert_eq!(d.exchange("G2X0Y0I1e30J0F100", 1.0), vec!["error:20"]);
    assert_eq!(d.exchange("G0Y-99999999999999999999", 1.0), vec!["ok"]);
    let st = d.send(b"?");
    assert!(st[0].starts_with("<Run|"), "{st:?}");
    let r = d.send(&[0x18]);
    assert_eq!(r[0], "ALARM:3");
}

#[test]
fn per_block_time_paces_the_answers_and_fills_the_rx_buffer() {
    let cfg = MachineConfig {
        block_time: Some(0.004),
        ..MachineConfig::default()
    };
    let mut d = Driver::new(cfg);
    // Ten lines in one burst: the first is answered after 4 ms, each next 4 ms later.
    let burst = "G91\n".repeat(10);
    assert!(d.send(burst.as_bytes()).is_empty());
    assert_eq!(
        d.m.rx_free(),
        128 - 4 * 9,
        "nine lines wait in the RX buffer"
    );
    let mut times = Vec::new();
    while times.len() < 10 {
        for l in d.run(0.0005, 0.0005) {
            assert_eq!(l, "ok");
            times.push(d.t);
        }
        assert!(d.t < 1.0, "answers stopped after {}", times.len());
    }
    for (i, t) in times.iter().enumerate() {
        let want = 0.004 * (i + 1) as f64;
        assert!((t - want).abs() < 0.00051, "ok {i} at {t}, want {want}");
    }
    // `$` commands other than jogs and empty lines take no block time.
    assert_eq!(d.send(b"$G\n").len(), 2);
    // Without block time the same burst is answered at once.
    let mut d = Driver::new(MachineConfig::default());
    assert_eq!(d.send(burst.as_bytes()).len(), 10);
}

#[test]
fn a_startup_line_with_motion_is_stored_once_the_motion_ends() {
    let mut d = Driver::new(MachineConfig::default());
    // `$N0=` runs its line first; the EEPROM write waits for the planner to empty.
    assert!(d.send(b"$N0=G0X-5\n").is_empty());
    assert_eq!(d.m.state(), State::Run);
    let got = d.run(5.0, 0.01);
    assert_eq!(got, vec!["ok"]);
    assert_eq!(d.m.step_position(), [-5.0, 0.0, 0.0]);
}

#[test]
fn door_fault_opens_the_door_switch_and_closes_it_again() {
    let cfg = MachineConfig {
        options: "V+".parse().unwrap(),
        faults: "door@2=1s".parse().unwrap(),
        ..MachineConfig::default()
    };
    let mut d = Driver::new(cfg);
    assert_eq!(d.exchange("G1X10F600", 1.0), vec!["ok"]);
    d.run(0.3, 0.01);
    // The door opens as line 2 is read: the line is still parsed and queued, then the
    // motion stops and the main loop waits.
    let got = d.send(b"G1X0\nG0Y-1\n");
    assert_eq!(got, vec!["[MSG:Check Door]", "ok"]);
    d.run(0.5, 0.01);
    assert!(d.send(b"?")[0].starts_with("<Door:1|"));
    d.send(b"~");
    assert_eq!(d.m.state(), State::Door, "no resume while the door is open");
    d.run(1.0, 0.01);
    assert!(d.send(b"?")[0].starts_with("<Door:0|"));
    // Closed: `~` resumes and the waiting line is read.
    assert_eq!(d.send(b"~"), vec!["ok"]);
    assert_eq!(d.m.state(), State::Run);
}

#[test]
fn door_restore_waits_for_the_spindle() {
    let mut d = Driver::new(MachineConfig::default());
    d.exchange("M3S1000", 1.0);
    d.exchange("G1X10F600", 1.0);
    d.run(0.3, 0.01);
    d.send(&[0x84]);
    d.run(1.5, 0.01);
    let st = d.send(b"?");
    assert!(st[0].starts_with("<Door:0|"), "{st:?}");
    assert!(
        st[0].contains("|FS:0,0"),
        "spindle off in the door state: {st:?}"
    );
    d.send(b"~");
    let st = d.send(b"?");
    assert!(st[0].starts_with("<Door:3|"), "{st:?}");
    d.run(3.9, 0.01);
    assert_eq!(d.m.state(), State::Door, "spin-up takes 4 s");
    d.run(0.2, 0.01);
    assert_eq!(d.m.state(), State::Run);
}

#[test]
fn line_numbers_build_reports_ln() {
    let cfg = MachineConfig {
        options: "VN".parse().unwrap(),
        ..MachineConfig::default()
    };
    let mut d = Driver::new(cfg);
    d.exchange("N42G1X10F600", 1.0);
    let st = d.send(b"?");
    assert!(
        st[0].contains("|MPos:0.000,0.000,0.000|Ln:42|FS:"),
        "{st:?}"
    );
    let mut d = Driver::new(MachineConfig::default());
    d.exchange("N42G1X10F600", 1.0);
    assert!(!d.send(b"?")[0].contains("Ln:"));
}

#[test]
fn closing_a_limit_switch_with_hard_limits_is_alarm_1() {
    let mut d = Driver::new(cfg_with(&[(21, 1.0)]));
    d.exchange("G1X-10F600", 1.0);
    d.run(0.2, 0.01);
    let pins: isomill_sim::Pins = "X".parse().unwrap();
    d.m.set_pins(pins, d.t);
    assert_eq!(d.lines(), vec!["ALARM:1", "[MSG:Reset to continue]"]);
    assert_eq!(d.m.state(), State::Alarm);
}

#[test]
fn a_jog_sent_during_a_jog_cancel_runs_after_it() {
    let mut d = Driver::new(MachineConfig::default());
    assert_eq!(d.exchange("$J=G91X20F300", 1.0), vec!["ok"]);
    d.run(1.0, 0.01);
    // GRBL suspends its main loop until the cancel has stopped the motion: the next jog
    // waits in the RX buffer instead of being flushed with the cancelled one.
    assert!(d.send(&[0x85]).is_empty());
    assert!(d.send(b"$J=G91X-1F300\n").is_empty());
    let got = d.run(1.0, 0.01);
    assert_eq!(got, vec!["ok"]);
    d.run(3.0, 0.01);
    assert_eq!(d.m.state(), State::Idle);
    // The cancel stops at 5.20 to 5.25 mm (as in `jog_cancel_stops_and_idles`); the second
    // jog goes 1 mm back from there.
    let x = d.m.step_position()[0];
    assert!((4.2 - 1e-9..=4.25 + 1e-9).contains(&x), "{x}");
}
