//! All jobs on disk and the queue over them.
//!
//! Layout under the data directory: `jobs/NNNNNN/` per job (its journal, its input copy and
//! its artefacts) and `queue.json` (whether the queue is stopped, and why). A job directory is
//! built under a hidden name and renamed into place, so a crash during submission leaves
//! nothing that looks like a job.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::job::{JobSource, Stage};
use super::journal::{Entry, JobRecord, Journal, JournalError};
use super::position::PositionRecord;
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
    /// motion must never resume by itself.
    pub fn open(data_dir: &Path) -> Result<(Store, Recovery), StoreError> {
        let jobs_dir = data_dir.join("jobs");
        std::fs::create_dir_all(&jobs_dir).map_err(io_err(&jobs_dir))?;
        let mut rec = Recovery::default();
        let mut jobs = BTreeMap::new();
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
            match Journal::open(&path) {
                Ok((j, w)) => {
                    rec.warnings.extend(w);
                    if j.record().id != id {
                        rec.unreadable.push((
                            path,
                            format!("journal names job {}, directory {id}", j.record().id),
                        ));
                        continue;
                    }
                    jobs.insert(id, j);
                }
                Err(e) => rec.unreadable.push((path, e.to_string())),
            }
        }
        let qpath = data_dir.join("queue.json");
        let mut stopped = match std::fs::read(&qpath) {
            Ok(b) => {
                serde_json::from_slice::<QueueFile>(&b)
                    .map_err(|e| io_err(&qpath)(io::Error::other(e)))?
                    .stopped
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => None,
            Err(e) => return Err(io_err(&qpath)(e)),
        };
        for (id, j) in jobs.iter_mut() {
            if j.record().stage.is_active() {
                let was = j.record().stage;
                j.stage(
                    Stage::Interrupted,
                    Some(format!("the daemon stopped while the job was {was}")),
                    None,
                )?;
                rec.interrupted.push(*id);
            }
        }
        if !rec.interrupted.is_empty() {
            stopped = Some(format!(
                "job {} was interrupted by a daemon restart",
                rec.interrupted[0]
            ));
        }
        let mut store = Store {
            root: data_dir.to_path_buf(),
            jobs,
            stopped: None,
            next_id,
        };
        store.set_stopped(stopped)?;
        Ok((store, rec))
    }

    fn set_stopped(&mut self, stopped: Option<String>) -> Result<(), StoreError> {
        let path = self.root.join("queue.json");
        let text = serde_json::to_string(&QueueFile {
            stopped: stopped.clone(),
        })
        .map_err(|e| io_err(&path)(io::Error::other(e)))?;
        write_atomic(&path, |w| w.write_all(text.as_bytes())).map_err(io_err(&path))?;
        sync_dir(&self.root)?;
        self.stopped = stopped;
        Ok(())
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
            let source = match source {
                JobSource::Gcode { path } => {
                    let dst = tmp.join(JOB_NC);
                    let bytes = std::fs::read(&path).map_err(io_err(&path))?;
                    write_atomic(&dst, |w| w.write_all(&bytes)).map_err(io_err(&dst))?;
                    JobSource::Gcode { path }
                }
                other => other,
            };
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
        // The journal's handle followed the rename (same inode); reopen for a clean path.
        let (j, _) = Journal::open(&dir)?;
        let rec = j.record().clone();
        self.jobs.insert(id, j);
        self.next_id = id + 1;
        Ok(rec)
    }

    fn journal(&mut self, id: u64) -> Result<&mut Journal, StoreError> {
        self.jobs.get_mut(&id).ok_or(StoreError::NoJob(id))
    }

    /// Moves a job on. A failure, an interruption or an abort of a started job stops the
    /// queue: the operator has to look before anything else moves.
    pub fn stage(
        &mut self,
        id: u64,
        stage: Stage,
        reason: Option<String>,
        line: Option<u64>,
    ) -> Result<JobRecord, StoreError> {
        let j = self.journal(id)?;
        let was_active = j.record().stage.is_active();
        let rec = j.stage(stage, reason.clone(), line)?.clone();
        let stops = matches!(stage, Stage::Failed | Stage::Interrupted)
            || (stage == Stage::Aborted && was_active);
        if stops {
            let why = reason.unwrap_or_else(|| stage.to_string());
            self.set_stopped(Some(format!("job {id} {stage}: {why}")))?;
        }
        Ok(rec)
    }

    pub fn total(&mut self, id: u64, lines: u64) -> Result<JobRecord, StoreError> {
        Ok(self.journal(id)?.append(Entry::Total { lines })?.clone())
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
            self.stage(
                id,
                Stage::Aborted,
                Some("cleared by the operator".into()),
                None,
            )?;
        }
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
        self.submit(name, JobSource::Gcode { path: program }, None, from_line)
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
