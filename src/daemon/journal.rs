//! The durable record of one job: an append-only JSON-lines file, fsynced at each entry.
//!
//! The first line is always a full snapshot; later lines are changes. Compaction rewrites the
//! file as one snapshot (temporary file, rename, fsync of the directory), so the file never
//! holds less than a complete state. A crash can only tear the last line, which is dropped
//! with a warning; a bad line anywhere else means the file was damaged and is reported.
//!
//! The file is opened for each entry and closed after it: a store holds thousands of
//! journals, and a handle per journal would run the daemon out of file descriptors.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::job::{JobSource, Stage};
use super::link::MillSetup;
use super::position::PositionRecord;
use super::stop::{typed_or_text, StopReason};
use crate::fsutil::write_atomic;

pub const JOURNAL_FILE: &str = "journal.jsonl";

/// Entries after the snapshot before the file is compacted.
pub const COMPACT_AFTER: usize = 1000;

#[derive(Debug, Error)]
pub enum JournalError {
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: io::Error },
    #[error("{path}: line {line}: {message}")]
    Corrupt {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("job {id}: cannot go from {from} to {to}")]
    Transition { id: u64, from: Stage, to: Stage },
    #[error("job {id}: progress must not go back or pass what was sent (acked {acked}, executed {executed})")]
    Progress { id: u64, acked: u64, executed: u64 },
}

/// Everything known about a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    pub id: u64,
    pub name: String,
    pub source: JobSource,
    pub stage: Stage,
    /// Why the job failed, was aborted or interrupted.
    #[serde(default, deserialize_with = "typed_or_text")]
    pub reason: Option<StopReason>,
    /// The program line the stop is about (1-based), when there is one: the reason's line,
    /// or the line an older daemon recorded beside a reason in text.
    pub error_line: Option<u64>,
    /// Lines in the program to stream, once known.
    pub total_lines: Option<u64>,
    /// Last program line the mill answered `ok` to: accepted into its buffer, not executed.
    pub acked_line: u64,
    /// Last program line known to be executed (the planner buffer drained past it).
    pub executed_line: u64,
    /// Streaming starts after this line (0: from the start); set by `resume-job`.
    pub from_line: u64,
    pub submitted_ms: u64,
    pub updated_ms: u64,
    /// The mill's offsets, options and position as read before the job streamed, the ones
    /// its program was checked against (absent in journals written before they were kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mill: Option<MillSetup>,
    /// An operator has let the queue run again since this job ended failed or interrupted.
    /// Until then its failure keeps the queue stopped, across restarts too.
    #[serde(default)]
    pub acknowledged: bool,
    /// Where the mill was when the job stopped streaming (absent in older journals).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_position: Option<PositionRecord>,
    /// For a resumed job: the position epoch in which `resume-job` found the position
    /// trustworthy; the job streams only while it lasts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resume_epoch: Option<u64>,
}

impl JobRecord {
    pub fn new(id: u64, name: String, source: JobSource, from_line: u64) -> JobRecord {
        let now = now_ms();
        JobRecord {
            id,
            name,
            source,
            stage: Stage::Queued,
            reason: None,
            error_line: None,
            total_lines: None,
            acked_line: from_line,
            executed_line: from_line,
            from_line,
            submitted_ms: now,
            updated_ms: now,
            mill: None,
            acknowledged: false,
            stop_position: None,
            resume_epoch: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// Records made a few times a second and serialised at once: boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
#[serde(tag = "ev", rename_all = "snake_case")]
pub enum Entry {
    Snapshot {
        job: JobRecord,
    },
    Stage {
        stage: Stage,
        at_ms: u64,
        #[serde(
            default,
            deserialize_with = "typed_or_text",
            skip_serializing_if = "Option::is_none"
        )]
        reason: Option<StopReason>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        line: Option<u64>,
    },
    Total {
        lines: u64,
    },
    /// What the mill reported before the program was checked against it.
    Mill {
        setup: MillSetup,
    },
    Progress {
        acked: u64,
        executed: u64,
        at_ms: u64,
    },
    /// The operator let the queue run again after this job ended.
    Acknowledged {
        at_ms: u64,
    },
    /// Where the mill was when the job stopped streaming.
    StopPosition {
        position: PositionRecord,
    },
    /// `resume-job` checked the mill's position in this epoch.
    ResumeChecked {
        epoch: u64,
    },
}

pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// Applies one change entry to a record, refusing impossible ones.
pub fn apply(rec: &mut JobRecord, entry: &Entry) -> Result<(), JournalError> {
    match entry {
        Entry::Snapshot { job } => *rec = job.clone(),
        Entry::Stage {
            stage,
            at_ms,
            reason,
            line,
        } => {
            let render = matches!(rec.source, JobSource::Render { .. });
            if !rec.stage.can_go_to(*stage, render) {
                return Err(JournalError::Transition {
                    id: rec.id,
                    from: rec.stage,
                    to: *stage,
                });
            }
            rec.stage = *stage;
            rec.reason = reason.clone();
            rec.error_line = *line;
            rec.updated_ms = *at_ms;
        }
        Entry::Total { lines } => rec.total_lines = Some(*lines),
        Entry::Mill { setup } => rec.mill = Some(setup.clone()),
        Entry::Progress {
            acked,
            executed,
            at_ms,
        } => {
            let beyond = rec.total_lines.is_some_and(|t| *acked > t);
            if executed > acked
                || *acked < rec.acked_line
                || *executed < rec.executed_line
                || beyond
            {
                return Err(JournalError::Progress {
                    id: rec.id,
                    acked: *acked,
                    executed: *executed,
                });
            }
            rec.acked_line = *acked;
            rec.executed_line = *executed;
            rec.updated_ms = *at_ms;
        }
        Entry::Acknowledged { at_ms } => {
            rec.acknowledged = true;
            rec.updated_ms = *at_ms;
        }
        Entry::StopPosition { position } => rec.stop_position = Some(position.clone()),
        Entry::ResumeChecked { epoch } => rec.resume_epoch = Some(*epoch),
    }
    Ok(())
}

/// A job's journal with the state it describes (no file held open between entries).
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    dir: PathBuf,
    since_snapshot: usize,
    record: JobRecord,
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> JournalError + '_ {
    move |error| JournalError::Io {
        path: path.to_path_buf(),
        error,
    }
}

fn sync_dir(dir: &Path) -> Result<(), JournalError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

fn write_snapshot(path: &Path, dir: &Path, rec: &JobRecord) -> Result<(), JournalError> {
    let line = serde_json::to_string(&Entry::Snapshot { job: rec.clone() })
        .map_err(|e| io_err(path)(io::Error::other(e)))?;
    write_atomic(path, |w| writeln!(w, "{line}")).map_err(io_err(path))?;
    // The rename is only durable once the directory entry is.
    sync_dir(dir)
}

fn open_append(path: &Path) -> Result<File, JournalError> {
    OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(io_err(path))
}

impl Journal {
    /// Starts the journal of a new job in `dir` (which must exist).
    pub fn create(dir: &Path, rec: JobRecord) -> Result<Journal, JournalError> {
        let path = dir.join(JOURNAL_FILE);
        write_snapshot(&path, dir, &rec)?;
        Ok(Journal {
            path,
            dir: dir.to_path_buf(),
            since_snapshot: 0,
            record: rec,
        })
    }

    /// Reads the journal in `dir`. Returns it with warnings (a torn last line); a damaged line
    /// before the last is an error. A torn file is compacted at once so that appends continue
    /// on a clean line.
    pub fn open(dir: &Path) -> Result<(Journal, Vec<String>), JournalError> {
        let path = dir.join(JOURNAL_FILE);
        let bytes = std::fs::read(&path).map_err(io_err(&path))?;
        let text = String::from_utf8_lossy(&bytes);
        let mut warnings = Vec::new();
        let complete = text.ends_with('\n');
        let lines: Vec<&str> = text.lines().collect();
        let mut record: Option<JobRecord> = None;
        let mut since = 0usize;
        let mut torn = false;
        for (i, raw) in lines.iter().enumerate() {
            let n = i + 1;
            let last = n == lines.len();
            let parsed = serde_json::from_str::<Entry>(raw)
                .map_err(|e| e.to_string())
                .and_then(|entry| match (&mut record, entry) {
                    (None, Entry::Snapshot { job }) => {
                        record = Some(job);
                        Ok(())
                    }
                    (None, _) => Err("the journal must start with a snapshot".into()),
                    (Some(rec), entry) => apply(rec, &entry).map_err(|e| e.to_string()),
                });
            match parsed {
                Ok(()) => since += 1,
                // A crash mid-write leaves a partial last line: tolerable, nothing after it.
                Err(message) if last && !complete => {
                    warnings.push(format!(
                        "{}: line {n}: torn last entry ignored ({message})",
                        path.display()
                    ));
                    torn = true;
                }
                Err(message) => {
                    return Err(JournalError::Corrupt {
                        path,
                        line: n,
                        message,
                    })
                }
            }
        }
        let record = record.ok_or_else(|| JournalError::Corrupt {
            path: path.clone(),
            line: 1,
            message: "no snapshot: the journal is empty".into(),
        })?;
        if !complete && !torn {
            // The last entry parsed but lost its newline: keep it, but end the line.
            torn = true;
        }
        let mut j = Journal {
            path,
            dir: dir.to_path_buf(),
            since_snapshot: since.saturating_sub(1),
            record,
        };
        if torn {
            j.compact()?;
        }
        Ok((j, warnings))
    }

    pub fn record(&self) -> &JobRecord {
        &self.record
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Applies `entry` and makes it durable before returning.
    pub fn append(&mut self, entry: Entry) -> Result<&JobRecord, JournalError> {
        let mut next = self.record.clone();
        apply(&mut next, &entry)?;
        let mut line =
            serde_json::to_string(&entry).map_err(|e| io_err(&self.path)(io::Error::other(e)))?;
        line.push('\n');
        // One write per entry, so a crash leaves at most this line torn.
        let mut file = open_append(&self.path)?;
        file.write_all(line.as_bytes())
            .and_then(|()| file.sync_data())
            .map_err(io_err(&self.path))?;
        self.record = next;
        self.since_snapshot += 1;
        if self.since_snapshot >= COMPACT_AFTER {
            self.compact()?;
        }
        Ok(&self.record)
    }

    /// Moves to `stage`, with a reason for the terminal ones.
    pub fn stage(
        &mut self,
        stage: Stage,
        reason: Option<StopReason>,
    ) -> Result<&JobRecord, JournalError> {
        self.append(Entry::Stage {
            stage,
            at_ms: now_ms(),
            line: reason.as_ref().and_then(StopReason::line),
            reason,
        })
    }

    /// Records that the operator let the queue run again after this job ended.
    pub fn acknowledge(&mut self) -> Result<&JobRecord, JournalError> {
        if self.record.acknowledged {
            return Ok(&self.record);
        }
        self.append(Entry::Acknowledged { at_ms: now_ms() })
    }

    pub fn progress(&mut self, acked: u64, executed: u64) -> Result<&JobRecord, JournalError> {
        if acked == self.record.acked_line && executed == self.record.executed_line {
            return Ok(&self.record);
        }
        self.append(Entry::Progress {
            acked,
            executed,
            at_ms: now_ms(),
        })
    }

    /// Rewrites the file as a single snapshot of the current state.
    pub fn compact(&mut self) -> Result<(), JournalError> {
        write_snapshot(&self.path, &self.dir, &self.record)?;
        self.since_snapshot = 0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gcode_job(id: u64) -> JobRecord {
        JobRecord::new(
            id,
            "t".into(),
            JobSource::Gcode {
                path: "/x.nc".into(),
            },
            0,
        )
    }

    #[test]
    fn compaction_keeps_state() {
        let dir = tempfile::tempdir().unwrap();
        let mut j = Journal::create(dir.path(), gcode_job(1)).unwrap();
        j.stage(Stage::Checking, None).unwrap();
        j.append(Entry::Total { lines: 5000 }).unwrap();
        j.stage(Stage::Streaming, None).unwrap();
        for i in 1..=COMPACT_AFTER as u64 + 10 {
            j.progress(i, i.saturating_sub(3)).unwrap();
        }
        let lines = std::fs::read_to_string(j.path()).unwrap().lines().count();
        assert!(lines < 20, "{lines} lines after compaction");
        let (back, warnings) = Journal::open(dir.path()).unwrap();
        assert!(warnings.is_empty());
        assert_eq!(back.record(), j.record());
        assert_eq!(back.record().acked_line, COMPACT_AFTER as u64 + 10);
    }

    #[test]
    fn the_mill_setup_is_kept_and_old_journals_load() {
        let dir = tempfile::tempdir().unwrap();
        let mut j = Journal::create(dir.path(), gcode_job(1)).unwrap();
        let mut setup = MillSetup::zero();
        setup.wcs[0] = [-180.0, 0.0, 0.0];
        j.append(Entry::Mill {
            setup: setup.clone(),
        })
        .unwrap();
        let (back, _) = Journal::open(dir.path()).unwrap();
        assert_eq!(back.record().mill.as_ref(), Some(&setup));
        j.compact().unwrap();
        let (back, _) = Journal::open(dir.path()).unwrap();
        assert_eq!(back.record().mill.as_ref(), Some(&setup));
        // A snapshot written before the field existed.
        let old = r#"{"ev":"snapshot","job":{"id":3,"name":"t","source":{"kind":"gcode","path":"/x.nc"},"stage":"queued","reason":null,"error_line":null,"total_lines":null,"acked_line":0,"executed_line":0,"from_line":0,"submitted_ms":1,"updated_ms":1}}"#;
        let old_dir = tempfile::tempdir().unwrap();
        std::fs::write(old_dir.path().join(JOURNAL_FILE), format!("{old}\n")).unwrap();
        let (back, _) = Journal::open(old_dir.path()).unwrap();
        assert_eq!((back.record().id, back.record().mill.as_ref()), (3, None));
    }

    #[test]
    fn stop_reasons_are_kept_typed_and_old_text_reasons_load() {
        let dir = tempfile::tempdir().unwrap();
        let mut j = Journal::create(dir.path(), gcode_job(1)).unwrap();
        j.stage(Stage::Checking, None).unwrap();
        j.stage(Stage::Streaming, None).unwrap();
        let reason = StopReason::MillError {
            line: 12,
            error: "error:22".into(),
        };
        j.stage(Stage::Failed, Some(reason.clone())).unwrap();
        let (back, _) = Journal::open(dir.path()).unwrap();
        assert_eq!(back.record().reason.as_ref(), Some(&reason));
        assert_eq!(back.record().error_line, Some(12));
        // A journal of a daemon that wrote reasons as text: in a change entry and in a
        // snapshot.
        let old = tempfile::tempdir().unwrap();
        let snapshot = r#"{"ev":"snapshot","job":{"id":3,"name":"t","source":{"kind":"gcode","path":"/x.nc"},"stage":"streaming","reason":null,"error_line":null,"total_lines":9,"acked_line":0,"executed_line":0,"from_line":0,"submitted_ms":1,"updated_ms":1}}"#;
        let failed = r#"{"ev":"stage","stage":"failed","at_ms":2,"reason":"error:22 (undefined feed rate)","line":7}"#;
        std::fs::write(
            old.path().join(JOURNAL_FILE),
            format!("{snapshot}\n{failed}\n"),
        )
        .unwrap();
        let (mut back, _) = Journal::open(old.path()).unwrap();
        let want = StopReason::Recorded {
            message: "error:22 (undefined feed rate)".into(),
        };
        assert_eq!(back.record().reason.as_ref(), Some(&want));
        assert_eq!(back.record().error_line, Some(7));
        assert_eq!(back.record().stage, Stage::Failed);
        back.compact().unwrap();
        let text = std::fs::read_to_string(back.path()).unwrap();
        assert!(text.contains(r#""reason":{"kind":"recorded""#), "{text}");
        let (again, _) = Journal::open(old.path()).unwrap();
        assert_eq!(again.record(), back.record());
    }

    #[test]
    fn refuses_backwards_progress() {
        let dir = tempfile::tempdir().unwrap();
        let mut j = Journal::create(dir.path(), gcode_job(1)).unwrap();
        j.progress(10, 5).unwrap();
        assert!(matches!(
            j.progress(9, 5),
            Err(JournalError::Progress { .. })
        ));
        assert!(matches!(
            j.progress(10, 11),
            Err(JournalError::Progress { .. })
        ));
        assert!(matches!(
            j.stage(Stage::Done, None),
            Err(JournalError::Transition { .. })
        ));
        // Refused entries leave neither the state nor the file changed.
        let (back, _) = Journal::open(dir.path()).unwrap();
        assert_eq!(back.record().acked_line, 10);
        assert_eq!(back.record().stage, Stage::Queued);
    }
}
