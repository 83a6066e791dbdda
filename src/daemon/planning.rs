//! The planning stage of a render job: where the stock is, the planner's settings from the
//! job file, and the files the stage leaves in the job directory (`job.nc`, `report.json`).
//!
//! The stock sits in GRBL's negative machine space (homed at the positive end, work origin at
//! machine zero): X from −size to 0, Y likewise, and its top `machine.safe_z_mm` below Z 0,
//! so that the retract height (stock top + safe Z) is inside the travel. The job's margin is
//! kept uncut on every side: the planner is given the stock without it.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::json;
use thiserror::Error;

use super::config::MachineSettings;
use super::job::{PlacementSpec, ToolpathSpec};
use super::runner::envelope;
use super::store::{JOB_NC, REPORT_JSON};
use crate::depthmap::DepthMap;
use crate::render::RenderStats;
use crate::toolpath::{self, Direction, Stepover, Stock, Tool, ToolpathError, ToolpathSettings};

#[derive(Debug, Error)]
pub enum PlanError {
    #[error("planning: {0}")]
    Toolpath(#[from] ToolpathError),
    #[error("planning: the planner made {0} programs; the daemon streams one")]
    Files(usize),
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
}

pub struct PlanInput {
    pub map: DepthMap,
    pub render: RenderStats,
    pub tool: Tool,
    pub placement: PlacementSpec,
    pub toolpath: ToolpathSpec,
    pub machine: MachineSettings,
    pub dir: PathBuf,
}

/// The stock box the planner may cut in, work coordinates (mm).
pub fn stock_box(p: &PlacementSpec, m: &MachineSettings) -> Result<Stock, ToolpathError> {
    let [sx, sy, sz] = p.stock_mm;
    let top = -m.safe_z_mm;
    let g = p.margin_mm;
    // `0.0 - g`, not `-g`: no margin must not print as `-0` in the program's header.
    Stock::new([-sx + g, -sy + g, top - sz], [0.0 - g, 0.0 - g, top])
}

/// The planner's settings for a job.
pub fn settings(input: &PlanInput) -> Result<ToolpathSettings, ToolpathError> {
    let stock = stock_box(&input.placement, &input.machine)?;
    let mut s = ToolpathSettings::new(stock, input.tool.clone());
    s.scale = input.placement.scale;
    s.direction = match input.toolpath.direction.as_str() {
        "y" => Direction::Y,
        _ => Direction::X,
    };
    s.stepover = Stepover::Given(input.toolpath.stepover_mm);
    s.tolerance = input.toolpath.tolerance_mm;
    s.safe_z = Some(stock.top() + input.machine.safe_z_mm);
    s.machine.envelope = envelope(&input.machine);
    Ok(s)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), PlanError> {
    crate::fsutil::write_atomic(path, |w| w.write_all(bytes)).map_err(|error| PlanError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// Plans the job, writes `job.nc` and `report.json`, and returns the stock for the check.
pub fn plan_job(input: PlanInput) -> Result<Stock, PlanError> {
    let s = settings(&input)?;
    let program = toolpath::plan(&input.map, &s)?;
    let [file] = program.files.as_slice() else {
        return Err(PlanError::Files(program.files.len()));
    };
    write(&input.dir.join(JOB_NC), file.text.as_bytes())?;
    let report = json!({
        "render": {
            "rays": input.render.rays,
            "hits": input.render.hits,
            "seconds": input.render.seconds,
        },
        "plan": program.summary,
    });
    let mut text = serde_json::to_string_pretty(&report).unwrap_or_default();
    text.push('\n');
    write(&input.dir.join(REPORT_JSON), text.as_bytes())?;
    tracing::info!(
        "planned {} lines, about {:.0} s of cutting",
        program.summary.lines,
        program.summary.estimated_seconds
    );
    Ok(s.stock)
}
