//! All jobs on disk and the queue over them.
//!
//! Layout under the data directory: `jobs/NNNNNN/` per job (its journal, its input copy and
//! its artefacts) and `queue.json` (whether the queue is stopped, and why). A job directory is
//! built under a hidden name and renamed into place, so a crash during submission leaves
//! nothing that looks like a job.
//!
//! Nothing starts by itself after trouble. A stopping stage makes the stop durable in
//! `queue.json` before the job's journal records the failure, so a crash between the two
//! leaves the queue stopped. Opening the store stops the queue as well for any job found
//! running, any job that failed or was interrupted with no operator since (the journal's
//! `acknowledged` entry), and any job whose journal cannot be read. A damaged journal stays
//! listed ([`Store::unreadable`]) and on disk as it is.
//!
//! A journal torn in its last line is read without that line: one write per entry means a
//! crash mid-write can tear only the last one, and the state before it is a true (older)
//! state, with the job then marked interrupted at progress no later than the truth. A bad
//! line before the last, an empty or a missing journal cannot come from a crash: the job is
//! unreadable.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::job::{JobSource, Stage};
use super::journal::{Entry, JobRecord, Journal, JournalError};
use super::position::PositionRecord;
use super::stop::StopReason;
use crate::fsutil::write_atomic;

pub const JOB_TOML: &str = "JOB.toml";
pub const JOB_NC: &str = "job.nc";
pub const DEPTH_EXR: &str = "depth.exr";
pub const SHADED_PNG: &str = "shaded.png";
pub const REPORT_JSON: &str = "report.json";

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: io::Error },
    #[error(transparent)]
    Journal(#[from] JournalError),
    #[error("no job {0}")]
    NoJob(u64),
    #[error("job {id} is {stage}: {what}")]
    State {
        id: u64,
        stage: Stage,
        what: &'static str,
    },
    #[error("job {id}: line {line} is past the end of its {total} lines")]
    LinePastEnd { id: u64, line: u64, total: u64 },
    #[error("job {id} has no program ({JOB_NC}) to resume from")]
    NoProgram { id: u64 },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |error| StoreError::Io {
        path: path.to_path_buf(),
        error,
    }
}

#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct QueueFile {
    stopped: Option<String>,
    /// Damaged journals the operator has seen (job id → the reason then): they stop the
    /// queue again only if the damage changes.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    seen_unreadable: BTreeMap<u64, String>,
}

/// A job directory whose journal cannot be read: listed with the reason, left untouched.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Unreadable {
    pub id: u64,
    pub dir: PathBuf,
    pub reason: String,
}

/// What was found when the store was opened.
#[derive(Debug, Default)]
pub struct Recovery {
    pub warnings: Vec<String>,
    /// Jobs found running and marked interrupted.
    pub interrupted: Vec<u64>,
    /// Job directories whose journal could not be read (left untouched for inspection).
    pub unreadable: Vec<(PathBuf, String)>,
}

#[derive(Debug)]
pub struct Store {
    root: PathBuf,
    jobs: BTreeMap<u64, Journal>,
    unreadable: BTreeMap<u64, Unreadable>,
    /// Of `unreadable`, those the operator has let the queue run past.
    seen_unreadable: BTreeMap<u64, String>,
    stopped: Option<String>,
    /// Above every job directory seen, readable or not, so no number is ever reused.
    next_id: u64,
}

fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

impl Store {
    /// Opens (creating if needed) the store under `data_dir` and recovers from a crash: every
    /// job found in an active stage is marked interrupted and the queue is stopped, because
    /// motion must never resume by itself. A failure no operator has seen and an unreadable
    /// journal stop the queue too.
    pub fn open(data_dir: &Path) -> Result<(Store, Recovery), StoreError> {
        let jobs_dir = data_dir.join("jobs");
        std::fs::create_dir_all(&jobs_dir).map_err(io_err(&jobs_dir))?;
        let mut rec = Recovery::default();
        let mut jobs = BTreeMap::new();
        let mut unreadable = BTreeMap::new();
        let mut next_id = 1;
        let entries = std::fs::read_dir(&jobs_dir).map_err(io_err(&jobs_dir))?;
        for entry in entries {
            let entry = entry.map_err(io_err(&jobs_dir))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let path = entry.path();
            if name.starts_with('.') {
                // A submission that never completed.
                let _ = std::fs::remove_dir_all(&path);
                rec.warnings
                    .push(format!("{}: unfinished submission removed", path.display()));
                continue;
            }
            let Ok(id) = name.parse::<u64>() else {
                rec.warnings
                    .push(format!("{}: not a job directory, ignored", path.display()));
                continue;
            };
            next_id = next_id.max(id + 1);
            let reason = match Journal::open(&path) {
                Ok((j, w)) => {
                    rec.warnings.extend(w);
                    if j.record().id == id {
                        jobs.insert(id, j);
                        continue;
                    }
                    format!("journal names job {}, directory {id}", j.record().id)
                }
                Err(e) => e.to_string(),
            };
            rec.unreadable.push((path.clone(), reason.clone()));
            unreadable.insert(
                id,
                Unreadable {
                    id,
                    dir: path,
                    reason,
                },
            );
        }
        let qpath = data_dir.join("queue.json");
        let queue = match std::fs::read(&qpath) {
            Ok(b) => serde_json::from_slice::<QueueFile>(&b)
                .map_err(|e| io_err(&qpath)(io::Error::other(e)))?,
            Err(e) if e.kind() == io::ErrorKind::NotFound => QueueFile::default(),
            Err(e) => return Err(io_err(&qpath)(e)),
        };
        let running: Vec<u64> = jobs
            .values()
            .map(Journal::record)
            .filter(|r| r.stage.is_active())
            .map(|r| r.id)
            .collect();
        let unseen_failure = jobs
            .values()
            .map(Journal::record)
            .find(|r| matches!(r.stage, Stage::Failed | Stage::Interrupted) && !r.acknowledged);
        let unseen_damage = unreadable
            .values()
            .find(|u| queue.seen_unreadable.get(&u.id) != Some(&u.reason));
        let why = if let Some(id) = running.first() {
            Some(format!("job {id} was interrupted by a daemon restart"))
        } else if let Some(u) = unseen_damage {
            Some(format!("job {}: journal unreadable: {}", u.id, u.reason))
        } else {
            unseen_failure.map(|r| {
                let why = r
                    .reason
                    .as_ref()
                    .map_or_else(|| "no reason recorded".to_string(), ToString::to_string);
                format!(
                    "job {} {}: {why} (not yet seen by an operator)",
                    r.id, r.stage,
                )
            })
        };
        // Only damage still present stays remembered as seen.
        let seen_unreadable = queue
            .seen_unreadable
            .into_iter()
            .filter(|(id, why)| unreadable.get(id).is_some_and(|u| &u.reason == why))
            .collect();
        let mut store = Store {
            root: data_dir.to_path_buf(),
            jobs,
            unreadable,
            seen_unreadable,
            stopped: None,
            next_id,
        };
        // The stop is durable before any journal changes, as in `stage`.
        store.set_stopped(why.or(queue.stopped))?;
        for id in running {
            let j = store.journal(id)?;
            let was = j.record().stage;
            j.stage(Stage::Interrupted, Some(StopReason::DaemonStopped { was }))?;
            rec.interrupted.push(id);
        }
        Ok((store, rec))
    }

    /// Records whether the queue is stopped. A stop holds in memory even when the file
    /// cannot be written, so the runner never starts a job it could not account for.
    fn set_stopped(&mut self, stopped: Option<String>) -> Result<(), StoreError> {
        if stopped.is_some() {
            self.stopped.clone_from(&stopped);
        }
        let path = self.root.join("queue.json");
        let text = serde_json::to_string(&QueueFile {
            stopped: stopped.clone(),
            seen_unreadable: self.seen_unreadable.clone(),
        })
        .map_err(|e| io_err(&path)(io::Error::other(e)))?;
        write_atomic(&path, |w| w.write_all(text.as_bytes())).map_err(io_err(&path))?;
        sync_dir(&self.root)?;
        self.stopped = stopped;
        Ok(())
    }

    /// Job directories whose journal could not be read when the store was opened.
    pub fn unreadable(&self) -> impl Iterator<Item = &Unreadable> {
        self.unreadable.values()
    }

    pub fn job_dir(&self, id: u64) -> PathBuf {
        self.root.join("jobs").join(format!("{id:06}"))
    }

    /// Why the queue is stopped, if it is.
    pub fn stopped(&self) -> Option<&str> {
        self.stopped.as_deref()
    }

    pub fn jobs(&self) -> impl Iterator<Item = &JobRecord> {
        self.jobs.values().map(Journal::record)
    }

    pub fn get(&self, id: u64) -> Result<&JobRecord, StoreError> {
        self.jobs
            .get(&id)
            .map(Journal::record)
            .ok_or(StoreError::NoJob(id))
    }

    /// The job being worked on, if any.
    pub fn active(&self) -> Option<&JobRecord> {
        self.jobs().find(|r| r.stage.is_active())
    }

    /// The job to start next: the oldest queued one, unless the queue is stopped or a job is
    /// already running.
    pub fn next_runnable(&self) -> Option<u64> {
        if self.stopped.is_some() || self.active().is_some() {
            return None;
        }
        self.jobs().find(|r| r.stage == Stage::Queued).map(|r| r.id)
    }

    /// Adds a job. `job_toml` is kept in the job directory as submitted; a G-code job's file
    /// is copied in, so later edits to the original cannot change a queued job.
    pub fn submit(
        &mut self,
        name: String,
        source: JobSource,
        job_toml: Option<&str>,
        from_line: u64,
    ) -> Result<JobRecord, StoreError> {
        self.submit_with(name, source, job_toml, from_line, None)
    }

    /// Like [`Store::submit`], moving the files of `staged` (copies of the job's inputs, see
    /// `daemon::inputs`) into the job directory; a staged `job.nc` is the G-code copy.
    pub fn submit_with(
        &mut self,
        name: String,
        source: JobSource,
        job_toml: Option<&str>,
        from_line: u64,
        staged: Option<&Path>,
    ) -> Result<JobRecord, StoreError> {
        let id = self.next_id;
        let jobs_dir = self.root.join("jobs");
        let tmp = jobs_dir.join(format!(".{id:06}.new"));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir(&tmp).map_err(io_err(&tmp))?;
        let built = (|| {
            if let Some(text) = job_toml {
                let p = tmp.join(JOB_TOML);
                write_atomic(&p, |w| w.write_all(text.as_bytes())).map_err(io_err(&p))?;
            }
            if let Some(dir) = staged {
                for entry in std::fs::read_dir(dir).map_err(io_err(dir))? {
                    let from = entry.map_err(io_err(dir))?.path();
                    let to = tmp.join(from.file_name().unwrap_or_default());
                    std::fs::rename(&from, &to).map_err(io_err(&to))?;
                }
            }
            let dst = tmp.join(JOB_NC);
            if let Some(path) = source.program().filter(|_| !dst.is_file()) {
                let bytes = std::fs::read(path).map_err(io_err(path))?;
                write_atomic(&dst, |w| w.write_all(&bytes)).map_err(io_err(&dst))?;
            }
            Journal::create(&tmp, JobRecord::new(id, name, source, from_line))?;
            Ok::<(), StoreError>(())
        })();
        if let Err(e) = built {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
        let dir = self.job_dir(id);
        std::fs::rename(&tmp, &dir).map_err(io_err(&dir))?;
        sync_dir(&jobs_dir)?;
        // Read back from its final place, so later entries go to the path that stays.
        let (j, _) = Journal::open(&dir)?;
        let rec = j.record().clone();
        self.jobs.insert(id, j);
        self.next_id = id + 1;
        Ok(rec)
    }

    fn journal(&mut self, id: u64) -> Result<&mut Journal, StoreError> {
        self.jobs.get_mut(&id).ok_or(StoreError::NoJob(id))
    }

    /// Moves a job on to `stage` (`done` included), without a reason.
    pub fn stage(&mut self, id: u64, stage: Stage) -> Result<JobRecord, StoreError> {
        self.move_to(id, stage, None)
    }

    /// Ends a job short, in the stage its reason fixes.
    pub fn stop(&mut self, id: u64, reason: StopReason) -> Result<JobRecord, StoreError> {
        self.move_to(id, reason.stage(), Some(reason))
    }

    /// A failure, an interruption or an abort of a started job stops the queue: the operator
    /// has to look before anything else moves.
    fn move_to(
        &mut self,
        id: u64,
        stage: Stage,
        reason: Option<StopReason>,
    ) -> Result<JobRecord, StoreError> {
        let now = self.journal(id)?.record().stage;
        let stops = matches!(stage, Stage::Failed | Stage::Interrupted)
            || (stage == Stage::Aborted && now.is_active());
        // A terminal job refuses the change below; it must not stop the queue either.
        if stops && !now.is_terminal() {
            let why = reason
                .as_ref()
                .map_or_else(|| "no reason given".to_string(), ToString::to_string);
            self.set_stopped(Some(format!("job {id} {stage}: {why}")))?;
        }
        Ok(self.journal(id)?.stage(stage, reason)?.clone())
    }

    /// Marks every failure and every damaged journal as seen by the operator, before the
    /// queue may run again.
    fn acknowledge_all(&mut self) -> Result<(), StoreError> {
        for j in self.jobs.values_mut() {
            if matches!(j.record().stage, Stage::Failed | Stage::Interrupted) {
                j.acknowledge()?;
            }
        }
        self.seen_unreadable = self
            .unreadable
            .values()
            .map(|u| (u.id, u.reason.clone()))
            .collect();
        Ok(())
    }

    pub fn total(&mut self, id: u64, lines: u64) -> Result<JobRecord, StoreError> {
        Ok(self.journal(id)?.append(Entry::Total { lines })?.clone())
    }

    /// Records the mill's setup a job is checked and streamed against.
    pub fn mill_setup(
        &mut self,
        id: u64,
        setup: super::link::MillSetup,
    ) -> Result<JobRecord, StoreError> {
        Ok(self.journal(id)?.append(Entry::Mill { setup })?.clone())
    }

    pub fn progress(
        &mut self,
        id: u64,
        acked: u64,
        executed: u64,
    ) -> Result<JobRecord, StoreError> {
        Ok(self.journal(id)?.progress(acked, executed)?.clone())
    }

    /// Lets the queue run again after the operator has looked.
    pub fn resume_queue(&mut self) -> Result<(), StoreError> {
        self.acknowledge_all()?;
        self.set_stopped(None)
    }

    /// Aborts every queued job and lets the queue run again; returns the aborted ids.
    pub fn clear(&mut self) -> Result<Vec<u64>, StoreError> {
        let queued: Vec<u64> = self
            .jobs()
            .filter(|r| r.stage == Stage::Queued)
            .map(|r| r.id)
            .collect();
        for &id in &queued {
            self.stop(id, StopReason::Cleared)?;
        }
        self.acknowledge_all()?;
        self.set_stopped(None)?;
        Ok(queued)
    }

    /// Queues a new job that streams the program of finished job `id` from after `from_line`
    /// (default: the last line known executed). Only an operator asks for this: nothing
    /// restarts motion on its own.
    pub fn resume_job(&mut self, id: u64, from_line: Option<u64>) -> Result<JobRecord, StoreError> {
        let old = self.get(id)?.clone();
        let from_line = from_line.unwrap_or(old.executed_line);
        if !matches!(
            old.stage,
            Stage::Failed | Stage::Interrupted | Stage::Aborted
        ) {
            return Err(StoreError::State {
                id,
                stage: old.stage,
                what: "only a failed, interrupted or aborted job can be resumed",
            });
        }
        let program = self.job_dir(id).join(JOB_NC);
        if !program.is_file() {
            return Err(StoreError::NoProgram { id });
        }
        if let Some(total) = old.total_lines {
            if from_line > total {
                return Err(StoreError::LinePastEnd {
                    id,
                    line: from_line,
                    total,
                });
            }
        }
        let name = format!(
            "{} (resumed from job {id} after line {from_line})",
            old.name
        );
        self.submit(
            name,
            JobSource::Resume {
                job: id,
                path: program,
            },
            None,
            from_line,
        )
    }

    /// Queues the resume of job `id` (see [`Store::resume_job`]) and records that the mill's
    /// position was checked in position epoch `epoch`, in one step under the store's lock.
    pub fn resume_job_checked(
        &mut self,
        id: u64,
        from_line: Option<u64>,
        epoch: u64,
    ) -> Result<JobRecord, StoreError> {
        let stopped_at = self.get(id)?.stop_position.clone();
        let rec = self.resume_job(id, from_line)?;
        let journal = self.journal(rec.id)?;
        // The resumed program goes on from where the old one stopped: until it streams
        // itself, that is where it stopped too (a resume refused before motion compares
        // the mill with it again).
        if let Some(position) = stopped_at {
            journal.append(Entry::StopPosition { position })?;
        }
        Ok(journal.append(Entry::ResumeChecked { epoch })?.clone())
    }

    /// Records where the mill was when job `id` stopped streaming.
    pub fn stop_position(
        &mut self,
        id: u64,
        position: PositionRecord,
    ) -> Result<JobRecord, StoreError> {
        Ok(self
            .journal(id)?
            .append(Entry::StopPosition { position })?
            .clone())
    }
}
