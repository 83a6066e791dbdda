//! Runs the queue: one job at a time, each through its stages, every step journalled.
//!
//! CPU work (loading, rendering, shading, planning, checking) runs on blocking threads; the
//! runtime only waits for it. A failure at any stage fails the job and stops the queue. A job
//! ready to stream while the mill link is still coming up (just after start, during a
//! reconnect) waits for it, up to `timing.link_wait`.
//!
//! The checking stage reads the mill's setup (offsets, build options, soft limits, machine
//! position; journalled with the job), then checks the program against it: the build options
//! (`program::check_options`) and every move in machine coordinates from the current
//! machine position (`bounds::check_from`). The stream is watched against the same geometry
//! (`watch`).
//!
//! Errors met in the loop are logged through rate limits: a store that keeps failing (no
//! disk space, no file descriptors) must not write the same line thousands of times a
//! second.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{mpsc, watch};
use tracing::Instrument as _;

use super::abort::AbortSignal;
use super::job::{JobSource, RenderSpec, Stage};
use super::journal::JobRecord;
use isomill_protocol::MachineState;

use super::link::{MillCommand, MillSetup, MillStatus, StreamEvent};
use super::position::{self, PositionRecord};
use super::program::{check_options, code_lines};
use super::resume::{machine_retract_z, resumed, LeadIn};
use super::stop::{Check, StopReason};
use super::store::{DEPTH_EXR, JOB_NC, SHADED_PNG};
use super::watch::Geometry;
use super::{bounds, planning, Daemon};
use crate::depthmap::DepthMap;
use crate::render::RenderStats;
use crate::toolpath::MachineEnvelope;

/// Runs queued jobs until `shutdown` turns true.
pub async fn run_queue(d: Arc<Daemon>, mut shutdown: watch::Receiver<bool>) {
    loop {
        if *shutdown.borrow() {
            return;
        }
        match d.with_store(|s| Ok(s.next_runnable())).await {
            Ok(Some(id)) => {
                run_job(&d, id, &mut shutdown).await;
                continue;
            }
            Ok(None) => {}
            Err(e) => crate::error_limited!("job store", "job store: {e}"),
        }
        tokio::select! {
            _ = d.wait_for_work() => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Runs job `id` to its end inside the job's span: every line logged about the job carries
/// its id (`job`) and, while it streams, the last line known executed (`line`).
async fn run_job(d: &Arc<Daemon>, id: u64, shutdown: &mut watch::Receiver<bool>) {
    let span = tracing::info_span!("job", job = id, line = tracing::field::Empty);
    let mut abort = d.aborts.arm(id);
    async {
        let result = tokio::select! {
            r = stages(d, id, &mut abort) => r,
            _ = wait_true(shutdown) => {
                // Hold first: the mill may be mid-cut. The link closes when the daemon drops it.
                if d.link.status().borrow().may_move() {
                    let _ = d.link.command(MillCommand::Hold);
                }
                let was = d
                    .with_store(move |s| s.get(id).map(|r| r.stage))
                    .await
                    .unwrap_or(Stage::Queued);
                Err(StopReason::DaemonStopped { was })
            }
        };
        let outcome = match result {
            Ok(()) => d.advance(id, Stage::Done).await,
            Err(reason) => {
                tracing::warn!("job {id} {}: {reason}", reason.stage());
                d.stop(id, reason).await
            }
        };
        if let Err(e) = outcome {
            crate::error_limited!("job outcome", "job {id}: could not record the outcome: {e}");
        }
    }
    .instrument(span)
    .await;
    d.aborts.disarm(id);
}

async fn wait_true(rx: &mut watch::Receiver<bool>) {
    while !*rx.borrow() {
        if rx.changed().await.is_err() {
            // The sender is gone: nobody can ask for a stop any more.
            std::future::pending::<()>().await;
        }
    }
}

fn refused<E: std::fmt::Display>(check: Check) -> impl FnOnce(E) -> StopReason {
    move |e| StopReason::refused(check, e)
}

fn journal_error(stage: Stage) -> impl FnOnce(super::DaemonError) -> StopReason {
    move |e| StopReason::error(stage, format!("journal: {e}"))
}

/// Moves the job on to `stage`, unless the operator has aborted it.
async fn stage(
    d: &Daemon,
    id: u64,
    stage: Stage,
    abort: &AbortSignal,
) -> Result<JobRecord, StopReason> {
    if abort.is_set() {
        return Err(StopReason::Aborted);
    }
    d.advance(id, stage).await.map_err(journal_error(stage))
}

/// Runs `f` on a blocking thread inside the current span; a panic there fails the job in
/// `stage`, never the daemon.
async fn blocking<T, F>(stage: Stage, f: F) -> Result<T, StopReason>
where
    F: FnOnce() -> Result<T, StopReason> + Send + 'static,
    T: Send + 'static,
{
    let span = tracing::Span::current();
    match tokio::task::spawn_blocking(move || span.in_scope(f)).await {
        Ok(r) => r,
        Err(e) => Err(StopReason::error(stage, format!("internal error: {e}"))),
    }
}

async fn stages(d: &Arc<Daemon>, id: u64, abort: &mut AbortSignal) -> Result<(), StopReason> {
    let (rec, dir) = d
        .with_store(move |s| Ok((s.get(id)?.clone(), s.job_dir(id))))
        .await
        .map_err(journal_error(Stage::Queued))?;
    let mut stock = None;
    if let JobSource::Render {
        volume,
        copied,
        tool,
        render,
        placement,
        toolpath,
        fill,
    } = &rec.source
    {
        stage(d, id, Stage::Rendering, abort).await?;
        // The copy made at submit; a job journalled before copies existed reads its volume
        // through the same containment check.
        let source = if *copied {
            dir.join(super::inputs::VOLUME_COPY)
        } else {
            volume.clone()
        };
        let limits = (
            d.settings.storage.input_dirs.clone(),
            d.settings.storage.max_voxels,
        );
        let (map, stats) = render_stage(source, limits, render.clone(), dir.clone()).await?;
        stage(d, id, Stage::Planning, abort).await?;
        let (map, fill) = match fill.clone() {
            None => (map, None),
            Some(spec) => {
                let dir = dir.clone();
                let (m, mask, report) = blocking(Stage::Planning, move || {
                    planning::fill_stage(&map, &spec, &dir)
                        .map_err(|e| StopReason::error(Stage::Planning, e))
                })
                .await?;
                (m, Some((mask, report)))
            }
        };
        let tool = d
            .settings
            .tools
            .get(tool)
            .ok_or_else(|| {
                StopReason::error(
                    Stage::Planning,
                    format!("tool `{tool}` is no longer in the tool table"),
                )
            })?
            .tool
            .clone();
        let input = planning::PlanInput {
            map,
            render: stats,
            tool,
            placement: placement.clone(),
            toolpath: toolpath.clone(),
            machine: d.settings.machine.clone(),
            dir: dir.clone(),
            fill,
        };
        stock = Some(
            blocking(Stage::Planning, move || {
                planning::plan_job(input).map_err(|e| StopReason::error(Stage::Planning, e))
            })
            .await?,
        );
    }
    if let JobSource::Resume { path, .. } = &rec.source {
        // The program of an earlier job keeps that job's stock check.
        stock = planning::planned_stock(path).map_err(|e| StopReason::refused(Check::Bounds, e))?;
    }
    stage(d, id, Stage::Checking, abort).await?;
    // The job stays `checking` until the mill can take it: the check needs the mill's setup.
    wait_for_link(d, abort).await?;
    let setup = mill_setup(d).await?;
    let journalled = setup.clone();
    d.with_store(move |s| s.mill_setup(id, journalled))
        .await
        .map_err(journal_error(Stage::Checking))?;
    let env = checked_envelope(&d.settings.machine, &setup)?;
    let nc = dir.join(JOB_NC);
    let from = rec.from_line;
    // A resume from line 0 is still a resume: the tool may be down in the work.
    let resuming = from > 0 || rec.resume_epoch.is_some();
    let lead = LeadIn {
        machine_z: machine_retract_z(
            d.settings.machine.travel_mm[2],
            d.link.status().borrow().mpos.map(|p| p[2]),
        ),
        safe_z: env.max[2],
        plunge: d
            .settings
            .tools
            .values()
            .map(|t| t.tool.plunge)
            .fold(f64::INFINITY, f64::min),
        dwell: RESUME_DWELL_S,
    };
    let program = blocking(Stage::Checking, move || {
        let text = std::fs::read_to_string(&nc)
            .map_err(|e| StopReason::refused(Check::Program, format!("{}: {e}", nc.display())))?;
        let mut all = code_lines(&text, JOB_NC).map_err(refused(Check::Program))?;
        let options = isomill_protocol::BuildOptions::new(&setup.options);
        check_options(&all.lines, JOB_NC, &options).map_err(refused(Check::Options))?;
        let mut start = bounds::start_from_setup(&setup).map_err(refused(Check::MillSetup))?;
        if resuming {
            // Where the tool is now says nothing about where the program began: the lead-in
            // retracts and moves first.
            start.position = None;
        }
        let checked = bounds::check_from(&all.lines, JOB_NC, &env, stock.as_ref(), &start)
            .map_err(refused(Check::Bounds))?;
        let watch = Geometry::new(&checked, &setup, &env, from, resuming);
        // The top of the travel in the work coordinates in force at the resume point.
        let at = checked.steps.partition_point(|s| s.line <= from);
        let travel_top = match at.checked_sub(1) {
            Some(i) => lead.safe_z - (checked.steps[i].to[2] - checked.trace[i][2]),
            None => lead.safe_z,
        };
        let trace = checked.trace;
        if !resuming {
            all.watch = Some(watch);
            return Ok(all);
        }
        // Retract to the highest point the program itself uses, not above the travel.
        let top = trace
            .iter()
            .map(|p| p[2])
            .filter(|z| z.is_finite())
            .fold(f64::NEG_INFINITY, f64::max);
        let lead = LeadIn {
            safe_z: if travel_top.is_finite() {
                top.min(travel_top)
            } else {
                top.min(lead.safe_z)
            },
            plunge: if lead.plunge.is_finite() {
                lead.plunge
            } else {
                DEFAULT_PLUNGE
            },
            ..lead
        };
        let mut p = resumed(&all, &trace, from, &lead).map_err(refused(Check::Program))?;
        p.watch = Some(watch);
        Ok(p)
    })
    .await?;
    let total = program.total;
    d.with_store(move |s| s.total(id, total))
        .await
        .map_err(journal_error(Stage::Checking))?;
    if resuming {
        position::check_before_stream(rec.resume_epoch, &d.link.position_trust())
            .map_err(|e| StopReason::refused(Check::Position, e))?;
    }
    stage(d, id, Stage::Streaming, abort).await?;
    stream_stage(d, id, program, abort).await
}

/// Spindle spin-up before a resumed job plunges, s.
const RESUME_DWELL_S: f64 = 2.0;
/// Plunge feed for a resumed job when the tool table is empty, mm/min.
const DEFAULT_PLUNGE: f64 = 100.0;

/// The mill's offsets, options and settings for the job about to stream.
async fn mill_setup(d: &Daemon) -> Result<MillSetup, StopReason> {
    let refused = |e: &dyn std::fmt::Display| {
        StopReason::refused(Check::MillSetup, format!("reading the mill's offsets: {e}"))
    };
    let rx = d.link.read_setup().map_err(|e| refused(&e))?;
    match rx.await {
        Ok(Ok(s)) => Ok(s),
        Ok(Err(e)) => Err(refused(&e)),
        Err(_) => Err(refused(&"the link went away")),
    }
}

/// The machine envelope in machine coordinates, the smaller of the configured travel and
/// the mill's `$130…$132`; refuses a mill without soft limits unless the config opts out.
fn checked_envelope(
    m: &super::config::MachineSettings,
    setup: &MillSetup,
) -> Result<MachineEnvelope, StopReason> {
    if m.require_soft_limits && setup.soft_limits != Some(true) {
        let seen = match setup.soft_limits {
            Some(false) => "off ($20=0)",
            _ => "not reported in $$",
        };
        return Err(StopReason::refused(
            Check::SoftLimits,
            format!(
                "the mill's soft limits are {seen}: jobs need them, since GRBL then refuses a \
             target beyond its travel before moving (the last guard against a line damaged \
             on the wire); turn them on (homing $22=1, then $20=1) or set \
             machine.require_soft_limits = false"
            ),
        ));
    }
    let mut travel = m.travel_mm;
    for (t, mill) in travel.iter_mut().zip(setup.travel) {
        if let Some(v) = mill.filter(|v| v.is_finite() && *v > 0.0) {
            *t = t.min(v);
        }
    }
    Ok(MachineEnvelope::from_grbl(travel, [0.0; 3]))
}

/// Renders on a blocking thread; `limits` are the input directories (with the job's own
/// directory) the volume may come from and the voxel cap. A panic there ends in the
/// task's join error, which fails the job (see [`blocking`]), never the daemon.
async fn render_stage(
    volume: PathBuf,
    limits: (Vec<PathBuf>, u64),
    spec: RenderSpec,
    dir: PathBuf,
) -> Result<(DepthMap, RenderStats), StopReason> {
    let failed = |e: &dyn std::fmt::Display| StopReason::error(Stage::Rendering, e);
    blocking(Stage::Rendering, move || {
        let settings = spec
            .to_settings()
            .map_err(|(f, m)| failed(&format!("render.{f}: {m}")))?;
        let (mut allowed, max_voxels) = limits;
        if let Ok(own) = std::fs::canonicalize(&dir) {
            allowed.push(own);
        }
        let access = super::paths::Contained { allowed: &allowed };
        let opts = crate::volume::limits::LoadOptions {
            series: None,
            max_voxels,
            access: &access,
        };
        let vol = crate::volume::io::load_opts(&volume, &opts).map_err(|e| failed(&e))?;
        let (map, stats) = crate::render::render(&vol, &settings, None).map_err(|e| failed(&e))?;
        write_outputs(&map, &dir).map_err(|e| failed(&e))?;
        tracing::info!(
            "rendered {} rays, {} hits in {:.2} s",
            stats.rays,
            stats.hits,
            stats.seconds
        );
        Ok((map, stats))
    })
    .await
}

fn write_outputs(map: &DepthMap, dir: &Path) -> Result<(), String> {
    map.write_exr(&dir.join(DEPTH_EXR))
        .map_err(|e| e.to_string())?;
    let opts = crate::render::shade::ShadeOptions::default();
    crate::render::shade::write_shaded_png(map, &opts, &dir.join(SHADED_PNG))
        .map_err(|e| e.to_string())
}

/// Streams, and when the stream stops short journals where the mill was (a resume compares
/// the mill with it). The epoch is the one the stream started in: any loss of position
/// during the job then shows as a different epoch.
async fn stream_stage(
    d: &Arc<Daemon>,
    id: u64,
    program: super::link::Program,
    abort: &AbortSignal,
) -> Result<(), StopReason> {
    let epoch = d.link.position_trust().epoch;
    let mut mpos = d.link.status().borrow().mpos;
    let r = stream_events(d, id, program, abort, &mut mpos).await;
    if r.is_err() {
        let mpos = settled_position(d, mpos).await;
        let position = PositionRecord {
            mpos,
            epoch,
            at_ms: super::journal::now_ms(),
        };
        if let Err(e) = d.with_store(move |s| s.stop_position(id, position)).await {
            tracing::error!("job {id}: could not record where the mill stopped: {e}");
        }
    }
    r
}

/// Where the mill comes to rest after a stream stopped short: the last report of a stream
/// may come before the hold's deceleration ends. Follows the status until two reports agree
/// on a machine position with the mill Idle or in Alarm, for at most `SETTLE_WAIT` (a feed
/// hold from GRBL's fastest default rate stops well within it); a link that went away leaves
/// the last position it reported.
async fn settled_position(d: &Daemon, mut mpos: Option<[f64; 3]>) -> Option<[f64; 3]> {
    let deadline = tokio::time::Instant::now() + SETTLE_WAIT;
    let mut rx = d.link.status();
    let mut previous = None;
    loop {
        let st = rx.borrow_and_update().clone();
        if !st.connected {
            return mpos;
        }
        if st.mpos.is_some() {
            mpos = st.mpos;
        }
        let at_rest = matches!(st.state, Some(MachineState::Idle | MachineState::Alarm));
        if at_rest && st.mpos.is_some() && previous == st.mpos {
            return mpos;
        }
        previous = st.mpos;
        match tokio::time::timeout_at(deadline, rx.changed()).await {
            Ok(Ok(())) => {}
            _ => return mpos,
        }
    }
}

/// How long a stream's end may take to come to rest.
const SETTLE_WAIT: Duration = Duration::from_secs(5);

/// Streams through the link and journals progress. An `ok` only means the mill buffered the
/// line; the link reports executed lines separately and both are kept. `mpos` follows the
/// mill's machine position at each report.
async fn stream_events(
    d: &Arc<Daemon>,
    id: u64,
    program: super::link::Program,
    abort: &AbortSignal,
    mpos: &mut Option<[f64; 3]>,
) -> Result<(), StopReason> {
    let (tx, mut rx) = mpsc::channel(256);
    // GRBL answers nothing and moves nothing during a dwell, so the watchdog allows the
    // program's longest one on top.
    let watchdog = d.settings.timing.watchdog + longest_dwell(&program);
    d.link
        .start_stream(id, program, tx)
        .map_err(refused(Check::Link))?;
    d.clear_operator_hold();
    // Progress is a new acknowledgement or executed line, a change of state, or motion. Status
    // reports alone are not progress: a mill that sits in a hold nobody asked for (its own
    // hold input, or a byte of line noise read as `!`) keeps reporting, and must not keep
    // the job waiting for ever.
    let mut last = None;
    let mut since = tokio::time::Instant::now();
    loop {
        let ev = match tokio::time::timeout(watchdog, rx.recv()).await {
            Ok(Some(ev)) => ev,
            Ok(None) => {
                return Err(StopReason::LinkLost {
                    line: None,
                    detail: "the mill link closed during the job".into(),
                })
            }
            Err(_) => {
                let _ = d.link.command(MillCommand::Hold);
                return Err(StopReason::Watchdog {
                    ms: millis(watchdog),
                    detail: format!(
                        "no report from the mill for {} ms; feed hold sent",
                        watchdog.as_millis()
                    ),
                });
            }
        };
        if let StreamEvent::Progress { acked, executed } = ev {
            let st = d.link.status().borrow().clone();
            if st.mpos.is_some() {
                *mpos = st.mpos;
            }
            let key = (
                acked,
                executed,
                st.state,
                st.mpos.map(|p| p.map(f64::to_bits)),
            );
            if last.as_ref() != Some(&key) || d.operator_hold() {
                last = Some(key);
                since = tokio::time::Instant::now();
            } else if since.elapsed() >= watchdog {
                let _ = d.link.command(MillCommand::Hold);
                return Err(StopReason::Watchdog {
                    ms: millis(watchdog),
                    detail: format!(
                        "no progress for {} ms (mill {}, line {} acknowledged, {} executed); \
                         feed hold sent",
                        watchdog.as_millis(),
                        st.state_text(),
                        acked,
                        executed
                    ),
                });
            }
        }
        match ev {
            StreamEvent::Progress { acked, executed } => {
                tracing::Span::current().record("line", executed);
                let rec = d
                    .with_store(move |s| s.progress(id, acked, executed))
                    .await
                    .map_err(journal_error(Stage::Streaming))?;
                d.publish_job(&rec);
            }
            StreamEvent::Done => return Ok(()),
            StreamEvent::LinkLost { line, reason } => {
                return Err(StopReason::LinkLost {
                    line,
                    detail: reason,
                });
            }
            // The link ends an aborted stream as it ends a failed one; the job's switch says
            // which it was.
            StreamEvent::Failed { .. } if abort.is_set() => return Err(StopReason::Aborted),
            StreamEvent::Failed { line, reason } => {
                return Err(StopReason::from_failure(line, reason))
            }
        }
    }
}

/// Whether the link can take a program: connected and its first status report in (until
/// then the state is still `Disconnected`).
fn link_up(st: &MillStatus) -> bool {
    st.connected && st.state.is_some()
}

fn millis(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

/// Waits for the mill link to come up, at most `timing.link_wait`; an abort ends the wait.
async fn wait_for_link(d: &Daemon, abort: &mut AbortSignal) -> Result<(), StopReason> {
    let limit = d.settings.timing.link_wait;
    let deadline = tokio::time::Instant::now() + limit;
    let mut rx = d.link.status();
    let mut told = false;
    loop {
        let st = rx.borrow_and_update().clone();
        if link_up(&st) {
            if told {
                tracing::info!("mill link up: streaming");
            }
            return Ok(());
        }
        let why = st.last_problem.clone().unwrap_or_else(|| st.state_text());
        let now = tokio::time::Instant::now();
        if now >= deadline {
            return Err(StopReason::refused(
                Check::Link,
                format!(
                    "no mill connected ({why}): the link did not come up within {} ms \
                     (timing.link_wait_ms)",
                    limit.as_millis()
                ),
            ));
        }
        if !told {
            tracing::info!(
                "waiting up to {} ms for the mill link ({why})",
                limit.as_millis()
            );
            told = true;
        }
        tokio::select! {
            changed = tokio::time::timeout_at(deadline, rx.changed()) => {
                if let Ok(Err(_)) = changed {
                    return Err(StopReason::refused(
                        Check::Link,
                        format!("no mill connected ({why}): the link has ended"),
                    ));
                }
            }
            () = abort.fired() => return Err(StopReason::Aborted),
        }
    }
}

/// The longest `G4 P…` dwell of a program (lines that do not parse are the mill's to refuse).
fn longest_dwell(program: &super::link::Program) -> Duration {
    use isomill_protocol::block::{parse_block, NonModal};
    let secs = program
        .lines
        .iter()
        .filter_map(|(_, l)| parse_block(l).ok())
        .filter(|b| b.non_modal == Some(NonModal::Dwell))
        .filter_map(|b| b.p)
        .filter(|p| p.is_finite() && *p > 0.0)
        .fold(0.0f64, f64::max);
    Duration::from_secs_f64(secs.min(3600.0))
}

/// How long the shutdown waits for the runner to record an interruption.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(5);

#[cfg(test)]
#[path = "runner_tests.rs"]
mod tests;
