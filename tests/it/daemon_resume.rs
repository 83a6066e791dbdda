//! Resuming after the mill may have lost its position, and the operations that set it
//! again (`home`, `zero`), against the software mill (fast time).

use std::path::Path;

use isomill::daemon::api::{Axis, Request};
use isomill::daemon::client::{Client, ClientError};
use isomill::daemon::job::Stage;
use isomill::daemon::stop::StopReason;
use serde_json::Value;

use isomill_sim::stock::HeightField;

use super::daemon_sim::{
    follow, max_diff, program, reference_cut, sim_config, spawn_sim_with, start, Running, CELL,
};

/// A sim with homing enabled (`$22=1`): it powers up in Alarm until homed.
fn homing_sim(dir: &Path, faults: &str) -> isomill_sim::SimHandle {
    let mut cfg = sim_config(dir, faults);
    cfg.machine.settings.set(22, 1.0).unwrap();
    spawn_sim_with(cfg)
}

/// Polls the daemon's status until the mill is connected and in `state` (10 s at most).
fn wait_state(c: &mut Client, state: &str) -> Value {
    let mut last = Value::Null;
    for _ in 0..500 {
        let st = c.request(&Request::Status).unwrap();
        let m = &st["status"]["mill"];
        if m["connected"] == true && m["state"] == state {
            return st;
        }
        last = st;
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    panic!("the mill never came up {state}: {last}");
}

fn resume(c: &mut Client, id: u64, confirmed: bool) -> Result<Value, ClientError> {
    c.request(&Request::ResumeJob {
        id,
        from_line: None,
        position_confirmed: confirmed,
    })
}

fn refusal(r: Result<Value, ClientError>) -> String {
    match r {
        Err(ClientError::Refused(why)) => why,
        other => panic!("not refused: {other:?}"),
    }
}

/// Resumes interrupted job `id` with the operator's confirmation, runs it to the end and
/// checks the cut is that of an uninterrupted run; returns the resume's answer.
fn resume_to_the_full_cut(
    d: &Running,
    c: &mut Client,
    id: u64,
    sim: &isomill_sim::SimHandle,
    reference: &HeightField,
) -> Value {
    let mut sub = d.client();
    sub.request(&Request::Subscribe).unwrap();
    let r = resume(c, id, true).unwrap();
    let resumed = r["job"]["id"].as_u64().expect("resumed");
    c.request(&Request::ResumeQueue).unwrap();
    let again = follow(&mut sub, resumed);
    assert_eq!(again.stage, Stage::Done, "{:?}", again.reason);
    let cut = sim.stock().unwrap();
    let diff = max_diff(&cut, reference);
    assert!(diff <= CELL, "resumed cut differs by {diff} mm");
    r
}

fn home(c: &mut Client) -> Value {
    let r = c.request(&Request::Home).unwrap();
    wait_state(c, "Idle");
    r
}

/// The sim restarts mid-job (a reboot: banner, buffers gone, homing lock): the daemon
/// refuses to resume until the mill is homed and the operator confirms; then the cut is
/// that of an uninterrupted run.
#[test]
fn a_mill_that_restarted_mid_job_is_homed_and_confirmed_before_the_resume() {
    let reference = reference_cut();
    let dir = tempfile::tempdir().unwrap();
    let sim = homing_sim(dir.path(), "reset@300");
    let d = start(dir.path(), "");
    let mut c = d.client();
    wait_state(&mut c, "Alarm");
    home(&mut c);
    let end = d.run(&program());
    assert_eq!(end.stage, Stage::Failed, "{:?}", end.reason);
    assert!(
        matches!(&end.reason, Some(StopReason::MillFault { detail, .. }) if detail.contains("reset")),
        "{:?}",
        end.reason
    );
    assert!(
        end.stop_position.is_some(),
        "where the mill stopped is journalled"
    );
    wait_state(&mut c, "Alarm");

    // Lost: refused, with the reason and what to do, confirmed or not.
    for confirmed in [false, true] {
        let why = refusal(resume(&mut c, end.id, confirmed));
        assert!(why.contains("lost its position"), "{why}");
        assert!(why.contains("reset by itself"), "{why}");
        assert!(
            why.contains("isomill home") && why.contains("isomill zero"),
            "{why}"
        );
        assert!(why.contains("--position-confirmed"), "{why}");
    }
    // Homed: still refused until the operator confirms.
    let homed = home(&mut c);
    assert!(homed["done"]["mpos"].is_array(), "{homed}");
    let why = refusal(resume(&mut c, end.id, false));
    assert!(
        why.contains("homed") && why.contains("--position-confirmed"),
        "{why}"
    );
    let st = c.request(&Request::Status).unwrap();
    assert_eq!(st["status"]["position"]["set_by"], "homed ($H)", "{st}");

    resume_to_the_full_cut(&d, &mut c, end.id, &sim, &reference);
}

/// A lost link (the port closed, back 300 ms later): the daemon reset the board on
/// reconnecting and cannot know what happened meanwhile, so the resume waits for homing and
/// the operator's word; then the job resumes after its last executed line with a lead-in and
/// cuts like an uninterrupted run.
#[test]
fn disconnect_interrupts_and_resume_after_homing_cuts_like_an_uninterrupted_run() {
    let reference = reference_cut();
    let dir = tempfile::tempdir().unwrap();
    let sim = homing_sim(dir.path(), "disconnect@250=300ms");
    let d = start(dir.path(), "dead_after_polls = 10");
    let mut c = d.client();
    wait_state(&mut c, "Alarm");
    home(&mut c);
    let end = d.run(&program());
    assert_eq!(end.stage, Stage::Interrupted, "{:?}", end.reason);
    let partial = sim.stock().unwrap();
    assert!(
        max_diff(&partial, &reference) > 2.0 * CELL,
        "the interrupted cut is not yet the full cut"
    );
    // Nothing moves until the operator says so.
    d.wait_idle();
    let why = refusal(resume(&mut c, end.id, true));
    assert!(why.contains("link to the mill was (re)opened"), "{why}");
    home(&mut c);
    let r = resume_to_the_full_cut(&d, &mut c, end.id, &sim, &reference);
    assert_eq!(r["job"]["from_line"].as_u64(), Some(end.executed_line));
}

/// `zero` sets G54 at the tool and reports the offsets before and after; `home` on a mill
/// without homing passes GRBL's refusal on; both are refused while a job streams.
#[test]
fn zero_and_home_report_what_they_did_and_wait_for_the_job() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = spawn_sim_with(sim_config(dir.path(), "stall@200"));
    let d = start(dir.path(), "watchdog_ms = 3000\ndead_after_polls = 1000");
    let mut c = d.client();
    d.wait_idle();
    let why = refusal(c.request(&Request::Home));
    assert!(why.contains("error:5"), "{why}");

    // Move off machine zero, then zero Z there.
    let nc = dir.path().join("in/move.nc");
    std::fs::write(&nc, "G21 G90\nG0 X-3 Y-4 Z-2\n").unwrap();
    let mut sub = d.client();
    sub.request(&Request::Subscribe).unwrap();
    let id = crate::common::submit_gcode(&mut c, nc);
    assert_eq!(follow(&mut sub, id).stage, Stage::Done);
    d.wait_idle();
    let r = c
        .request(&Request::Zero {
            axes: vec![Axis::Z],
        })
        .unwrap();
    let done = &r["done"];
    assert_eq!(
        done["g54_before"],
        serde_json::json!([0.0, 0.0, 0.0]),
        "{r}"
    );
    assert_eq!(
        done["g54_after"],
        serde_json::json!([0.0, 0.0, -2.0]),
        "{r}"
    );
    let st = c.request(&Request::Status).unwrap();
    let set_by = st["status"]["position"]["set_by"].as_str().unwrap_or("");
    assert!(set_by.contains("G10L20P1Z0"), "{st}");

    // A job that stalls mid-stream: the mill is not to be touched meanwhile.
    let nc = dir.path().join("in/job.nc");
    std::fs::write(&nc, program()).unwrap();
    let id = crate::common::submit_gcode(&mut c, nc);
    loop {
        let ev = sub.next_event().unwrap().expect("the daemon closed");
        if let isomill::daemon::api::Event::Job { job } = ev {
            if job.id == id && job.stage == Stage::Streaming {
                break;
            }
        }
    }
    for req in [Request::Home, Request::Zero { axes: vec![] }] {
        let why = refusal(c.request(&req));
        assert!(why.contains(&format!("job {id} is streaming")), "{why}");
    }
    let end = follow(&mut sub, id);
    assert_eq!(end.stage, Stage::Failed, "{:?}", end.reason);
}
