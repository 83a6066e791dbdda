//! Recovery of the job store after crashes and damage: the queue stays stopped until an
//! operator looks, no job is dropped from the listing, and journals hold no file open.

use std::path::{Path, PathBuf};
use std::process::Command;

use isomill::daemon::job::Stage;
use isomill::daemon::journal::{Journal, JOURNAL_FILE};
use isomill::daemon::stop::StopReason;
use isomill::daemon::store::Store;

use super::daemon_journal::{gcode, stream_to, submit};

/// A store with job `a` streaming and job `b` queued behind it.
fn streaming_and_queued(data: &Path, nc: &Path) -> (Store, u64, u64) {
    let (mut store, _) = Store::open(data).unwrap();
    let a = submit(&mut store, nc);
    let b = submit(&mut store, nc);
    stream_to(&mut store, a, 10, 5);
    (store, a, b)
}

/// Job `job` failed by the runner's watchdog.
fn stop_by_watchdog(store: &mut Store, job: u64) {
    let reason = StopReason::Watchdog {
        ms: 10,
        detail: "no report".into(),
    };
    store.stop(job, reason).unwrap();
}

#[test]
fn a_crash_right_after_the_failure_record_keeps_the_queue_stopped() {
    for stage in [Stage::Failed, Stage::Interrupted] {
        let dir = tempfile::tempdir().unwrap();
        let nc = gcode(dir.path(), 100);
        let data = dir.path().join("data");
        let (store, a, b) = streaming_and_queued(&data, &nc);
        let jdir = store.job_dir(a);
        // kill -9 in the window: the job's journal has its failure, nothing else was written.
        std::mem::forget(store);
        let (mut j, _) = Journal::open(&jdir).unwrap();
        let reason = match stage {
            Stage::Failed => StopReason::MillError {
                line: 7,
                error: "error:22".into(),
            },
            _ => StopReason::LinkLost {
                line: Some(7),
                detail: "the port closed".into(),
            },
        };
        j.stage(stage, Some(reason)).unwrap();
        drop(j);

        let (store, _) = Store::open(&data).unwrap();
        assert_eq!(store.get(a).unwrap().stage, stage);
        let why = store.stopped().expect("the queue must stay stopped");
        assert!(why.contains(&format!("job {a}")), "{why}");
        assert_eq!(store.next_runnable(), None, "job {b} would start by itself");
        drop(store);
        // Still stopped at the next restart: only the operator lets the queue go on.
        let (mut store, _) = Store::open(&data).unwrap();
        assert_eq!(store.next_runnable(), None);
        store.resume_queue().unwrap();
        assert_eq!(store.next_runnable(), Some(b));
        drop(store);
        // Once the operator has looked, the old failure does not stop the queue.
        let (store, _) = Store::open(&data).unwrap();
        assert!(store.stopped().is_none(), "{:?}", store.stopped());
        assert_eq!(store.next_runnable(), Some(b));
    }
}

#[test]
fn a_failure_stops_the_queue_even_when_queue_json_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (mut store, a, _) = streaming_and_queued(&data, &nc);
    stop_by_watchdog(&mut store, a);
    drop(store);
    std::fs::remove_file(data.join("queue.json")).unwrap();
    let (store, _) = Store::open(&data).unwrap();
    assert!(store.stopped().is_some());
    assert_eq!(store.next_runnable(), None);
}

#[test]
fn clearing_the_queue_counts_as_the_operator_looking() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (mut store, a, _) = streaming_and_queued(&data, &nc);
    stop_by_watchdog(&mut store, a);
    store.clear().unwrap();
    let c = submit(&mut store, &nc);
    drop(store);
    let (store, _) = Store::open(&data).unwrap();
    assert!(store.stopped().is_none(), "{:?}", store.stopped());
    assert_eq!(store.next_runnable(), Some(c));
}

/// Damages job `a`'s journal with `damage`, reopens, and checks that the queue is stopped
/// with the job still listed and the file left as it was.
fn damaged_journal_stops_the_queue(damage: impl Fn(&Path)) {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (store, a, b) = streaming_and_queued(&data, &nc);
    let jpath = store.job_dir(a).join(JOURNAL_FILE);
    std::mem::forget(store);
    damage(&jpath);
    let before = std::fs::read(&jpath).ok();

    let (mut store, rec) = Store::open(&data).unwrap();
    assert_eq!(rec.unreadable.len(), 1, "{:?}", rec.unreadable);
    let why = store.stopped().expect("a damaged journal stops the queue");
    assert!(why.contains(&format!("job {a}")), "{why}");
    assert_eq!(store.next_runnable(), None, "job {b} would start by itself");
    let listed: Vec<_> = store.unreadable().collect();
    assert_eq!(listed.len(), 1);
    assert_eq!(listed[0].id, a);
    assert!(!listed[0].reason.is_empty());
    assert_eq!(
        std::fs::read(&jpath).ok(),
        before,
        "left as is for inspection"
    );
    // The operator looks and lets the queue go on; a restart does not stop it again for
    // the same damage.
    store.resume_queue().unwrap();
    drop(store);
    let (store, _) = Store::open(&data).unwrap();
    assert_eq!(store.next_runnable(), Some(b), "{:?}", store.stopped());
    assert_eq!(store.unreadable().count(), 1, "still listed");
}

#[test]
fn garbage_in_a_middle_line_stops_the_queue() {
    damaged_journal_stops_the_queue(|p| {
        let text = std::fs::read_to_string(p).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        assert!(lines.len() >= 4);
        lines[2] = "{garbage";
        std::fs::write(p, lines.join("\n") + "\n").unwrap();
    });
}

#[test]
fn an_empty_journal_stops_the_queue() {
    damaged_journal_stops_the_queue(|p| std::fs::write(p, "").unwrap());
}

#[test]
fn a_deleted_journal_stops_the_queue() {
    damaged_journal_stops_the_queue(|p| std::fs::remove_file(p).unwrap());
}

#[test]
fn a_torn_last_line_still_recovers_the_job() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (mut store, a, _) = streaming_and_queued(&data, &nc);
    store.progress(a, 20, 15).unwrap();
    let jpath = store.job_dir(a).join(JOURNAL_FILE);
    std::mem::forget(store);
    let bytes = std::fs::read(&jpath).unwrap();
    std::fs::write(&jpath, &bytes[..bytes.len() - 12]).unwrap();
    let (store, rec) = Store::open(&data).unwrap();
    assert!(rec.unreadable.is_empty(), "{:?}", rec.unreadable);
    let job = store.get(a).unwrap();
    assert_eq!(job.stage, Stage::Interrupted);
    assert_eq!((job.acked_line, job.executed_line), (10, 5));
    assert!(store.stopped().is_some());
}

/// Open file descriptors of this process.
fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").unwrap().count()
}

const FD_CHILD: &str = "ISOMILL_FD_CHILD_DATA";

/// Runs in a child process under `ulimit -n 64` (see the test below); does nothing when
/// run by itself.
#[test]
#[ignore = "run by many_jobs_under_a_small_file_limit in a child process"]
fn many_jobs_child() {
    let Some(data) = std::env::var_os(FD_CHILD) else {
        return;
    };
    let data = PathBuf::from(data);
    let nc = gcode(data.parent().unwrap(), 3);
    let (mut store, _) = Store::open(&data).unwrap();
    let mut ids = Vec::new();
    for _ in 0..1100 {
        let id = submit(&mut store, &nc);
        store.stage(id, Stage::Checking).unwrap();
        store.total(id, 3).unwrap();
        store.stage(id, Stage::Streaming).unwrap();
        store.progress(id, 3, 3).unwrap();
        store.stage(id, Stage::Done).unwrap();
        ids.push(id);
    }
    let queued = submit(&mut store, &nc);
    drop(store);
    let (mut store, rec) = Store::open(&data).unwrap();
    assert!(rec.unreadable.is_empty(), "{:?}", &rec.unreadable[..3]);
    assert_eq!(store.jobs().count(), 1101);
    assert!(store.stopped().is_none(), "{:?}", store.stopped());
    assert_eq!(store.next_runnable(), Some(queued));
    store.stage(queued, Stage::Checking).unwrap();
    let fds = open_fds();
    eprintln!("{fds} files open with 1101 jobs in the store");
    assert!(fds < 16, "{fds} files open with 1101 jobs in the store");
}

#[test]
fn many_jobs_under_a_small_file_limit() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let exe = std::env::current_exe().unwrap();
    let out = Command::new("sh")
        .arg("-c")
        .arg("ulimit -n 64 && exec \"$0\" --exact daemon_recovery::many_jobs_child --ignored --nocapture --test-threads 1")
        .arg(&exe)
        .env(FD_CHILD, &data)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("1 passed"), "the child ran no test: {text}");
}

#[test]
fn a_stop_holds_even_when_it_cannot_be_written() {
    let dir = tempfile::tempdir().unwrap();
    let nc = gcode(dir.path(), 100);
    let data = dir.path().join("data");
    let (mut store, a, _) = streaming_and_queued(&data, &nc);
    // queue.json cannot be replaced (a directory in its place): the write fails.
    std::fs::remove_file(data.join("queue.json")).unwrap();
    std::fs::create_dir(data.join("queue.json")).unwrap();
    assert!(store
        .stop(
            a,
            StopReason::Watchdog {
                ms: 10,
                detail: "no report".into(),
            },
        )
        .is_err());
    assert!(store.stopped().is_some());
    assert_eq!(
        store.next_runnable(),
        None,
        "the runner would pick a job again"
    );
}

#[test]
fn the_daemon_lists_a_damaged_job_and_keeps_the_queue_stopped() {
    use isomill::daemon::api::Request;
    use isomill::daemon::link::NoMill;
    use std::sync::Arc;

    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("in")).unwrap();
    let nc = gcode(&root.join("in"), 100);
    let data = root.join("data");
    let (store, a, b) = streaming_and_queued(&data, &nc);
    let jpath = store.job_dir(a).join(JOURNAL_FILE);
    std::mem::forget(store);
    let text = std::fs::read_to_string(&jpath).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[1] = "{garbage";
    std::fs::write(&jpath, lines.join("\n") + "\n").unwrap();

    let settings = isomill::daemon::config::parse(
        "[serial]\nport = \"/dev/null\"\n[machine]\ntravel_mm = [200, 200, 100]\nsafe_z_mm = 5\n\
         [storage]\ndata_dir = \"data\"\ninput_dirs = [\"in\"]\n[api]\nsocket = \"api.sock\"\n",
        Path::new("isomill.toml"),
        root,
    )
    .unwrap();
    let d = super::common::ServedDaemon::start(settings, || Arc::new(NoMill::new("test")));
    let mut c = d.client();
    let st = c.request(&Request::Status).unwrap();
    let why = st["status"]["queue_stopped"].as_str().unwrap_or_default();
    assert!(
        why.contains(&format!("job {a}")) && why.contains("unreadable"),
        "{st}"
    );
    assert!(st["status"]["active"].is_null(), "{st}");
    let reply = c.request(&Request::Jobs).unwrap();
    assert_eq!(reply["unreadable"][0]["id"], a, "{reply}");
    assert!(
        reply["unreadable"][0]["reason"]
            .as_str()
            .unwrap()
            .contains("line 2"),
        "{reply}"
    );
    assert_eq!(reply["jobs"][0]["id"], b, "{reply}");
    assert_eq!(reply["jobs"][0]["stage"], "queued", "{reply}");
    d.stop();
}
