//! The daemon: owns one mill, keeps a durable queue of jobs and runs them in order.
//!
//! Nothing is lost and nothing is silently wrong: every job change is journalled (fsync)
//! before it is reported, a daemon that restarts marks whatever was running as interrupted
//! and stops the queue, and only an operator's request starts motion again.

pub mod abort;
pub mod api;
pub mod background;
pub mod bounds;
pub mod client;
pub mod config;
pub mod fields;
pub mod inputs;
pub mod job;
pub mod journal;
pub mod link;
pub mod lock;
pub mod paths;
pub mod planning;
pub mod position;
pub mod program;
pub mod ratelimit;
pub mod resume;
pub mod runner;
pub mod serial;
pub mod server;
pub mod stop;
pub mod store;
pub mod tool;
pub mod watch;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use thiserror::Error;
use tokio::sync::{broadcast, Notify};

use abort::Aborts;
use api::{Answer, DaemonStatus, Event, Reply, Request};
use config::Settings;
use job::{parse_job, JobContext, JobSource, Stage};
use journal::JobRecord;
use link::{MillCommand, MillLink, SetupOp};
use paths::check_input;
use stop::StopReason;
use store::{Recovery, Store, StoreError};

#[derive(Debug, Error)]
pub enum DaemonError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Lock(#[from] lock::LockError),
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{0}")]
    Setup(String),
    #[error("a background task failed: {0}")]
    Task(String),
}

/// Opens the daemon on `link` (the data directory locked, the job store recovered from a
/// crash) and binds its API: the one start-up of `isomill serve` and of a daemon embedded
/// in another program ([`background`]), so both log what a crash left behind and neither
/// touches the mill before it can serve.
pub async fn start(
    settings: Settings,
    link: Arc<dyn MillLink>,
) -> Result<(Arc<Daemon>, server::Listeners), DaemonError> {
    let (d, recovery) = Daemon::open(settings, link).await?;
    log_recovery(&recovery);
    let listeners = server::Listeners::bind(&d.settings.api).await?;
    Ok((d, listeners))
}

/// The link to the mill on the configured serial port, as `serve` and the demo open it.
pub fn serial_link(settings: &Settings) -> Arc<dyn MillLink> {
    Arc::new(serial::SerialLink::spawn(
        settings.serial.clone(),
        settings.machine.clone(),
        settings.timing.clone(),
    ))
}

fn log_recovery(recovery: &Recovery) {
    for w in &recovery.warnings {
        tracing::warn!("{w}");
    }
    for (path, why) in &recovery.unreadable {
        tracing::error!(
            "{}: journal unreadable, job left as is (listed by `jobs`): {why}",
            path.display()
        );
    }
    for id in &recovery.interrupted {
        tracing::warn!(
            job = id,
            "job {id} was running when the daemon stopped: marked interrupted, queue stopped"
        );
    }
}

/// Shared state of a running daemon.
pub struct Daemon {
    pub settings: Arc<Settings>,
    store: Arc<Mutex<Store>>,
    pub link: Arc<dyn MillLink>,
    events: broadcast::Sender<Event>,
    /// Wakes the runner when a job is queued or the queue resumes.
    wake: Notify,
    /// The running job's abort switch.
    pub(crate) aborts: Aborts,
    /// An operator's hold through the API is in force (cleared by resume and by a new stream):
    /// the runner's watchdog lets such a hold last, not one the daemon did not ask for.
    operator_hold: AtomicBool,
    /// Held while the daemon lives: no second daemon on the same data directory.
    _lock: lock::DataDirLock,
}

impl Daemon {
    /// Locks the data directory, then opens the job store (recovering from a crash) around
    /// `link`. The lock comes first: recovery rewrites journals another daemon may be using.
    pub async fn open(
        settings: Settings,
        link: Arc<dyn MillLink>,
    ) -> Result<(Arc<Daemon>, Recovery), DaemonError> {
        let dir = settings.storage.data_dir.clone();
        let (held, store, rec) = tokio::task::spawn_blocking(move || {
            let held = lock::lock(&dir)?;
            let (store, rec) = Store::open(&dir)?;
            Ok::<_, DaemonError>((held, store, rec))
        })
        .await
        .map_err(|e| DaemonError::Task(e.to_string()))??;
        let (events, _) = broadcast::channel(1024);
        let d = Arc::new(Daemon {
            settings: Arc::new(settings),
            store: Arc::new(Mutex::new(store)),
            link,
            events,
            wake: Notify::new(),
            aborts: Aborts::default(),
            operator_hold: AtomicBool::new(false),
            _lock: held,
        });
        Ok((d, rec))
    }

    /// Runs `f` on the store on a blocking thread: the store fsyncs, the runtime must not
    /// wait for the disk.
    pub async fn with_store<T, F>(&self, f: F) -> Result<T, DaemonError>
    where
        F: FnOnce(&mut Store) -> Result<T, StoreError> + Send + 'static,
        T: Send + 'static,
    {
        let store = self.store.clone();
        tokio::task::spawn_blocking(move || {
            let mut guard = store
                .lock()
                .map_err(|_| DaemonError::Task("job store lock poisoned".into()))?;
            f(&mut guard).map_err(DaemonError::from)
        })
        .await
        .map_err(|e| DaemonError::Task(e.to_string()))?
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Event> {
        self.events.subscribe()
    }

    pub(crate) fn publish_job(&self, job: &JobRecord) {
        // No subscriber is not an error.
        let _ = self.events.send(Event::Job { job: job.clone() });
    }

    pub(crate) fn publish(&self, ev: Event) {
        let _ = self.events.send(ev);
    }

    pub(crate) async fn wait_for_work(&self) {
        self.wake.notified().await;
    }

    pub(crate) fn operator_hold(&self) -> bool {
        self.operator_hold.load(Ordering::SeqCst)
    }

    pub(crate) fn clear_operator_hold(&self) {
        self.operator_hold.store(false, Ordering::SeqCst);
    }

    /// Moves a job on, durably, and tells subscribers.
    pub async fn advance(&self, id: u64, stage: Stage) -> Result<JobRecord, DaemonError> {
        let rec = self.with_store(move |s| s.stage(id, stage)).await?;
        self.publish_job(&rec);
        Ok(rec)
    }

    /// Ends a job short, durably, and tells subscribers.
    pub async fn stop(&self, id: u64, reason: StopReason) -> Result<JobRecord, DaemonError> {
        let rec = self.with_store(move |s| s.stop(id, reason)).await?;
        self.publish_job(&rec);
        Ok(rec)
    }

    pub async fn status(&self) -> Result<DaemonStatus, DaemonError> {
        let mill = self.link.status().borrow().clone();
        let position = self.link.position_trust();
        self.with_store(move |s| {
            Ok(DaemonStatus {
                queue_stopped: s.stopped().map(str::to_owned),
                active: s.active().cloned(),
                queued: s.jobs().filter(|j| j.stage == Stage::Queued).count(),
                mill,
                position,
            })
        })
        .await
    }

    async fn submit(
        &self,
        job_toml: Option<String>,
        gcode: Option<PathBuf>,
        base_dir: Option<PathBuf>,
        name: Option<String>,
    ) -> Result<JobRecord, String> {
        let settings = self.settings.clone();
        let checked = tokio::task::spawn_blocking(move || {
            // Relative paths only mean something next to the submitted file.
            let base = base_dir.unwrap_or_else(|| PathBuf::from("/"));
            match (job_toml, gcode) {
                (Some(text), None) => {
                    let ctx = JobContext {
                        input_dirs: &settings.storage.input_dirs,
                        tools: &settings.tools,
                        base: &base,
                    };
                    let (n, src) = parse_job(&text, "JOB.toml", &ctx).map_err(|e| e.to_string())?;
                    Ok((name.unwrap_or(n), src, Some(text)))
                }
                (None, Some(p)) => {
                    let real = check_input(&p, &base, &settings.storage.input_dirs)
                        .map_err(|e| e.to_string())?;
                    let n = name.unwrap_or_else(|| {
                        real.file_name()
                            .map(|f| f.to_string_lossy().into_owned())
                            .unwrap_or_default()
                    });
                    Ok((n, JobSource::Gcode { path: real }, None))
                }
                _ => Err("submit needs exactly one of `job_toml` and `gcode`".to_string()),
            }
        })
        .await
        .map_err(|e| e.to_string())?;
        let (name, source, text) = checked?;
        let settings = self.settings.clone();
        // The inputs are copied before the job exists, so a queued job reads only its copy.
        let (source, staged) = tokio::task::spawn_blocking(move || {
            let st = &settings.storage;
            let jobs = st.data_dir.join("jobs");
            inputs::stage(source, &jobs, &st.input_dirs, st.max_voxels)
        })
        .await
        .map_err(|e| e.to_string())??;
        let rec = self
            .with_store(move |s| {
                s.submit_with(name, source, text.as_deref(), 0, Some(staged.dir()))
            })
            .await
            .map_err(|e| e.to_string())?;
        self.publish_job(&rec);
        self.wake.notify_one();
        Ok(rec)
    }

    /// Answers one request (all but `subscribe`, which the connection handles).
    pub async fn handle(&self, req: Request) -> Reply {
        if let Err(e) = fields::check_request(&req) {
            return Reply::error(e);
        }
        match self.handle_inner(req).await {
            Ok(a) => Reply::Ok(a),
            Err(e) => Reply::Err(e),
        }
    }

    async fn handle_inner(&self, req: Request) -> Result<Answer, String> {
        let s = |e: DaemonError| e.to_string();
        match req {
            Request::Submit {
                job_toml,
                gcode,
                base_dir,
                name,
            } => {
                let job = self.submit(job_toml, gcode, base_dir, name).await?;
                Ok(Answer::Queued(api::Queued { job, note: None }))
            }
            Request::Status => Ok(Answer::Status(api::StatusReply {
                status: self.status().await.map_err(s)?,
            })),
            Request::Jobs => {
                let (jobs, unreadable) = self
                    .with_store(|st| {
                        Ok((
                            st.jobs().cloned().collect::<Vec<_>>(),
                            st.unreadable().cloned().collect::<Vec<_>>(),
                        ))
                    })
                    .await
                    .map_err(s)?;
                Ok(Answer::Jobs(api::JobList { jobs, unreadable }))
            }
            Request::Hold => {
                let r = self.mill(MillCommand::Hold);
                if r.is_ok() {
                    self.operator_hold.store(true, Ordering::SeqCst);
                }
                r
            }
            Request::Resume => {
                let r = self.mill(MillCommand::Resume);
                if r.is_ok() {
                    self.operator_hold.store(false, Ordering::SeqCst);
                }
                r
            }
            Request::Unlock => {
                let active = self
                    .with_store(|st| Ok(st.active().map(|j| j.id)))
                    .await
                    .map_err(s)?;
                if let Some(id) = active {
                    return Err(format!("job {id} is running: abort it before unlocking"));
                }
                self.mill(MillCommand::Unlock)
            }
            // The range is checked with the other fields (`fields::check_request`).
            Request::Override { feed } => self.mill(MillCommand::FeedOverride(feed)),
            Request::Abort => {
                let aborting = self.aborts.fire();
                // The mill stops whether or not a job is running; a missing link is only an
                // error when there is nothing else to stop.
                match (self.link.command(MillCommand::Abort), aborting) {
                    (Ok(()), _) | (Err(_), Some(_)) => {
                        Ok(Answer::Aborting(api::Aborting { aborting }))
                    }
                    (Err(e), None) => Err(e.to_string()),
                }
            }
            Request::ResumeJob {
                id,
                from_line,
                position_confirmed,
            } => {
                let old = self
                    .with_store(move |st| st.get(id).cloned())
                    .await
                    .map_err(s)?;
                let trust = self.link.position_trust();
                let mill = self.link.status().borrow().clone();
                position::check_resume(
                    id,
                    old.stop_position.as_ref(),
                    &trust,
                    &mill,
                    position_confirmed,
                )
                .map_err(|e| e.to_string())?;
                if position_confirmed {
                    tracing::warn!(
                        "job {id}: resume with the position confirmed by the operator ({})",
                        trust.set_by.as_deref().unwrap_or("nothing doubted")
                    );
                }
                let epoch = trust.epoch;
                let job = self
                    .with_store(move |st| st.resume_job_checked(id, from_line, epoch))
                    .await
                    .map_err(s)?;
                self.publish_job(&job);
                self.wake.notify_one();
                Ok(Answer::Queued(api::Queued {
                    job,
                    note: Some("queued; the queue runs it once resumed (resume-queue)".into()),
                }))
            }
            Request::Home => self.operate(SetupOp::Home).await,
            Request::Zero { axes } => {
                let on = |a: api::Axis| axes.is_empty() || axes.contains(&a);
                let op = SetupOp::Zero {
                    x: on(api::Axis::X),
                    y: on(api::Axis::Y),
                    z: on(api::Axis::Z),
                };
                self.operate(op).await
            }
            Request::ResumeQueue => {
                self.with_store(|st| st.resume_queue()).await.map_err(s)?;
                self.wake.notify_one();
                Ok(Answer::Empty(api::Empty {}))
            }
            Request::Clear => {
                let ids = self.with_store(|st| st.clear()).await.map_err(s)?;
                for &id in &ids {
                    if let Ok(rec) = self.with_store(move |st| st.get(id).cloned()).await {
                        self.publish_job(&rec);
                    }
                }
                self.wake.notify_one();
                Ok(Answer::Cleared(api::Cleared { aborted: ids }))
            }
            Request::Subscribe => Err("subscribe is handled by the connection".into()),
        }
    }

    /// Homing or work zero: never under a job (streaming or held), answered once the mill
    /// has answered, logged with the G54 offset before and after.
    async fn operate(&self, op: SetupOp) -> Result<Answer, String> {
        let active = self
            .with_store(|st| Ok(st.active().map(|j| (j.id, j.stage))))
            .await
            .map_err(|e| e.to_string())?;
        if let Some((id, stage)) = active {
            return Err(format!("job {id} is {stage}: abort it or let it end first"));
        }
        let done = self
            .link
            .operate(op)
            .await
            .map_err(|_| "the mill link went away".to_string())?
            .map_err(|e| e.to_string())?;
        tracing::info!(
            "{op:?}: G54 before {:?}, after {:?}, machine position {:?}",
            done.g54_before,
            done.g54_after,
            done.mpos
        );
        Ok(Answer::Operated(api::Operated { done }))
    }

    fn mill(&self, cmd: MillCommand) -> Result<Answer, String> {
        self.link.command(cmd).map_err(|e| e.to_string())?;
        Ok(Answer::Empty(api::Empty {}))
    }
}
