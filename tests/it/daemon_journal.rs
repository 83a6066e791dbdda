//! Job journals and the queue: transitions, crash recovery, interrupted jobs.

use std::path::{Path, PathBuf};

use isomill::daemon::job::{JobSource, Stage};
use isomill::daemon::journal::{Journal, JournalError, JOURNAL_FILE};
use isomill::daemon::stop::StopReason;
use isomill::daemon::store::{Store, StoreError, JOB_NC};

pub(super) fn gcode(dir: &Path, lines: usize) -> PathBuf {
    let p = dir.join("part.nc");
    let text: String = (0..lines).map(|i| format!("G1 X-{i} F100\n")).collect();
    std::fs::write(&p, text).unwrap();
    p
}

pub(super) fn submit(store: &mut Store, path: &Path) -> u64 {
    store
        .submit(
            "part".into(),
            JobSource::Gcode { path: path.into() },
            None,
            0,
        )
        .unwrap()
        .id
}

pub(super) fn stream_to(store: &mut Store, id: u64, acked: u64, executed: u64) {
    store.stage(id, Stage::Checking).unwrap();
    store.total(id, 100).unwrap();
    store.stage(id, Stage::Streaming).unwrap();
    store.progress(id, acked, executed).unwrap();
}

#[test]
fn jobs_run_in_order_and_a_failure_stops_the_queue() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 3);
    let data = dir.path().join("data");
    let (mut store, rec) = Store::open(&data).unwrap();
    assert!(rec.warnings.is_empty() && rec.interrupted.is_empty());
    let a = submit(&mut store, &nc);
    let b = submit(&mut store, &nc);
    assert!(b > a);
    // The program was copied in: editing the original changes nothing.
    std::fs::write(&nc, "M2\n").unwrap();
    assert_eq!(
        std::fs::read_to_string(store.job_dir(a).join(JOB_NC))
            .unwrap()
            .lines()
            .count(),
        3
    );
    assert_eq!(store.next_runnable(), Some(a));
    store.stage(a, Stage::Checking).unwrap();
    assert_eq!(store.next_runnable(), None, "one job at a time");
    // G-code jobs are never streamed unchecked, and never rendered.
    assert!(matches!(
        store.stage(b, Stage::Streaming),
        Err(StoreError::Journal(JournalError::Transition { .. }))
    ));
    assert!(store.stage(b, Stage::Rendering).is_err());
    store
        .stop(
            a,
            StopReason::MillError {
                line: 2,
                error: "error:22".into(),
            },
        )
        .unwrap();
    assert!(store.stopped().unwrap().contains("error:22"));
    assert_eq!(store.next_runnable(), None, "stopped after a failure");
    // The stop is durable.
    drop(store);
    let (mut store, _) = Store::open(&data).unwrap();
    assert!(store.stopped().is_some());
    assert_eq!(store.get(a).unwrap().error_line, Some(2));
    store.resume_queue().unwrap();
    assert_eq!(store.next_runnable(), Some(b));
    assert_eq!(store.clear().unwrap(), vec![b]);
    assert_eq!(store.get(b).unwrap().stage, Stage::Aborted);
    assert_eq!(store.next_runnable(), None);
    assert!(
        store.stopped().is_none(),
        "clearing queued jobs does not stop the queue"
    );
}

#[test]
fn restart_marks_running_job_interrupted_and_keeps_progress() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (mut store, _) = Store::open(&data).unwrap();
    let a = submit(&mut store, &nc);
    let b = submit(&mut store, &nc);
    stream_to(&mut store, a, 40, 31);
    // kill -9: nothing is closed or flushed beyond what the journal already synced.
    std::mem::forget(store);

    let (store, rec) = Store::open(&data).unwrap();
    assert_eq!(rec.interrupted, vec![a]);
    let job = store.get(a).unwrap();
    assert_eq!(job.stage, Stage::Interrupted);
    assert_eq!((job.acked_line, job.executed_line), (40, 31));
    assert_eq!(
        job.reason,
        Some(StopReason::DaemonStopped {
            was: Stage::Streaming
        })
    );
    assert_eq!(store.get(b).unwrap().stage, Stage::Queued);
    assert!(store.stopped().is_some(), "motion never resumes by itself");
    assert_eq!(store.next_runnable(), None);
    drop(store);
    // A second restart finds nothing new to interrupt.
    let (mut store, rec) = Store::open(&data).unwrap();
    assert!(rec.interrupted.is_empty());
    // The operator resumes after the last executed line, not the last acknowledged one.
    let r = store.resume_job(a, Some(31)).unwrap();
    assert_eq!(r.from_line, 31);
    assert_eq!(r.acked_line, 31);
    // The resumed job says whose program it streams; it streams its own copy of it.
    assert_eq!(
        r.source,
        JobSource::Resume {
            job: a,
            path: store.job_dir(a).join(JOB_NC)
        }
    );
    assert_eq!(
        std::fs::read(store.job_dir(r.id).join(JOB_NC)).unwrap(),
        std::fs::read(store.job_dir(a).join(JOB_NC)).unwrap()
    );
    assert!(
        store.resume_job(b, Some(0)).is_err(),
        "a queued job is not resumable"
    );
    assert!(matches!(
        store.resume_job(a, Some(101)),
        Err(StoreError::LinePastEnd { .. })
    ));
}

#[test]
fn torn_last_line_is_ignored_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (mut store, _) = Store::open(&data).unwrap();
    let a = submit(&mut store, &nc);
    stream_to(&mut store, a, 10, 5);
    store.progress(a, 20, 15).unwrap();
    let jpath = store.job_dir(a).join(JOURNAL_FILE);
    drop(store);
    // Cut the last entry in the middle, as a crash during its write would.
    let bytes = std::fs::read(&jpath).unwrap();
    let cut = bytes.len() - 12;
    std::fs::write(&jpath, &bytes[..cut]).unwrap();

    let (mut store, rec) = Store::open(&data).unwrap();
    assert_eq!(rec.warnings.len(), 1, "{:?}", rec.warnings);
    assert!(rec.warnings[0].contains("torn"), "{:?}", rec.warnings);
    let job = store.get(a).unwrap();
    assert_eq!(
        (job.acked_line, job.executed_line),
        (10, 5),
        "the torn entry is lost, no more"
    );
    assert_eq!(job.stage, Stage::Interrupted);
    // The file was repaired: every line parses and appends continue cleanly.
    let text = std::fs::read_to_string(&jpath).unwrap();
    assert!(text.ends_with('\n'));
    store.resume_job(a, Some(5)).unwrap();
    drop(store);
    let (_, rec) = Store::open(&data).unwrap();
    assert!(rec.warnings.is_empty(), "{:?}", rec.warnings);
}

#[test]
fn corrupt_middle_line_is_reported_and_the_job_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (mut store, _) = Store::open(&data).unwrap();
    let a = submit(&mut store, &nc);
    let b = submit(&mut store, &nc);
    stream_to(&mut store, a, 10, 5);
    let jdir = store.job_dir(a);
    drop(store);
    let jpath = jdir.join(JOURNAL_FILE);
    let text = std::fs::read_to_string(&jpath).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[2] = "{\"ev\":\"stage\",\"stage\":\"stre";
    let damaged = lines.join("\n") + "\n";
    std::fs::write(&jpath, &damaged).unwrap();

    match Journal::open(&jdir) {
        Err(JournalError::Corrupt { line, .. }) => assert_eq!(line, 3),
        other => panic!("{other:?}"),
    }
    let (store, rec) = Store::open(&data).unwrap();
    assert_eq!(rec.unreadable.len(), 1);
    assert!(
        rec.unreadable[0].1.contains("line 3"),
        "{:?}",
        rec.unreadable
    );
    assert!(store.get(a).is_err());
    assert_eq!(store.get(b).unwrap().stage, Stage::Queued);
    // Left for inspection, byte for byte.
    assert_eq!(std::fs::read_to_string(&jpath).unwrap(), damaged);
}

#[test]
fn an_unreadable_job_keeps_its_number() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 10);
    let data = dir.path().join("data");
    let (mut store, _) = Store::open(&data).unwrap();
    submit(&mut store, &nc);
    let b = submit(&mut store, &nc);
    let bdir = store.job_dir(b);
    drop(store);
    std::fs::write(bdir.join(JOURNAL_FILE), "garbage\n").unwrap();
    let (mut store, rec) = Store::open(&data).unwrap();
    assert_eq!(rec.unreadable.len(), 1);
    let c = submit(&mut store, &nc);
    assert!(c > b, "job {c} would reuse the damaged job {b}'s directory");
    assert_eq!(
        std::fs::read_to_string(bdir.join(JOURNAL_FILE)).unwrap(),
        "garbage\n"
    );
}

#[test]
fn unfinished_submission_is_cleaned_up() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(data.join("jobs/.000001.new")).unwrap();
    std::fs::write(data.join("jobs/.000001.new/journal.jsonl"), "{\"ev\":").unwrap();
    let (store, rec) = Store::open(&data).unwrap();
    assert_eq!(store.jobs().count(), 0);
    assert_eq!(rec.warnings.len(), 1);
    assert!(!data.join("jobs/.000001.new").exists());
}
