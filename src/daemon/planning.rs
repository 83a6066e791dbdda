//! The planning stage of a render job: where the stock is, the planner's settings from the
//! job file, and the files the stage leaves in the job directory (`job.nc`, `report.json`).
//!
//! The stock sits in GRBL's negative machine space (homed at the positive end, work origin at
//! machine zero): X from −size to 0, Y likewise, and its top `machine.safe_z_mm` below Z 0,
//! so that the retract height (stock top + safe Z) is inside the travel. The job's margin is
//! kept uncut on every side: the planner is given the stock without it. The program and its
//! stock are therefore in machine coordinates, and the checking stage holds them there: on
//! a mill with a work offset the program's moves land elsewhere and are refused.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::json;
use thiserror::Error;

use super::config::MachineSettings;
use super::job::{FillSpec, PlacementSpec, ToolpathSpec};
use super::store::{JOB_NC, REPORT_JSON};
use crate::depthmap::DepthMap;
use crate::fill::{self, FillReport};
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
    #[error("{path}: field `plan.stock`: {what}")]
    Report { path: PathBuf, what: String },
}

pub struct PlanInput {
    pub map: DepthMap,
    pub render: RenderStats,
    pub tool: Tool,
    pub placement: PlacementSpec,
    pub toolpath: ToolpathSpec,
    pub machine: MachineSettings,
    pub dir: PathBuf,
    /// With `[fill]`: the region to mill (of `map`, already cropped) and the fit's figures.
    pub fill: Option<(toolpath::Mask, FillReport)>,
}

/// The filled depth-map beside the rendered one.
pub const FILLED_EXR: &str = "filled.exr";

/// The `[fill]` stage: fills the defect in the rendered `map`, writes `filled.exr` into
/// `dir`, and returns the mould's depth-map (the defect and margin, cropped; mirrored for a
/// negative) with its mask and the fit's figures.
pub fn fill_stage(
    map: &DepthMap,
    spec: &FillSpec,
    dir: &Path,
) -> Result<(DepthMap, toolpath::Mask, FillReport), String> {
    let (defect, settings) = spec
        .to_settings()
        .map_err(|(f, m)| format!("fill.{f}: {m}"))?;
    let mask = fill::defect::rasterise(&defect, map.width, map.height, map.pixel_size)
        .map_err(|e| format!("fill: {e}"))?;
    let (filled, report) = fill::fill(map, &mask, &settings).map_err(|e| format!("fill: {e}"))?;
    let extras = fill::extras(&report, &mask, Some(&defect));
    filled
        .write_exr_with(&extras, &dir.join(FILLED_EXR))
        .map_err(|e| e.to_string())?;
    let region = fill::mould::RegionSpec {
        margin_mm: spec.margin_mm,
    };
    let (m, region) =
        fill::mould::region_map(&filled, &extras, region).map_err(|e| format!("fill: {e}"))?;
    let m = if spec.negative {
        fill::mould::negative(&m)
    } else {
        m
    };
    tracing::info!(
        "filled {} defect pixels, rim residual RMS {:.4} mm",
        report.defect_pixels,
        report.rim_rms_mm
    );
    Ok((m, region, report))
}

/// The stock box the planner may cut in, work coordinates (mm).
pub fn stock_box(p: &PlacementSpec, m: &MachineSettings) -> Result<Stock, ToolpathError> {
    let [sx, sy, sz] = p.stock_mm;
    let top = -m.safe_z_mm;
    let g = p.margin_mm;
    // `0.0 - g`, not `-g`: no margin must not print as `-0` in the program's header.
    Ok(Stock::new(
        [-sx + g, -sy + g, top - sz],
        [0.0 - g, 0.0 - g, top],
    )?)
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
    s.machine.envelope = input.machine.envelope();
    s.mask = input.fill.as_ref().map(|(m, _)| m.clone());
    Ok(s)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), PlanError> {
    crate::fsutil::write_atomic(path, |w| w.write_all(bytes)).map_err(|error| PlanError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// The stock a render job planned `program` for, from the `report.json` beside it (`None`
/// when there is none: the program was not planned by a job), so that a resumed job is
/// checked against the stock as well as the travel.
pub fn planned_stock(program: &Path) -> Result<Option<Stock>, PlanError> {
    let Some(path) = program.parent().map(|d| d.join(REPORT_JSON)) else {
        return Ok(None);
    };
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(error) => return Err(PlanError::Io { path, error }),
    };
    let bad = |what: &str| PlanError::Report {
        path: path.clone(),
        what: what.into(),
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(&format!("not JSON: {e}")))?;
    let corner = |k: &str| -> Result<[f64; 3], PlanError> {
        let a = v["plan"]["stock"][k]
            .as_array()
            .filter(|a| a.len() == 3)
            .ok_or_else(|| bad(&format!("`{k}` must be three numbers")))?;
        let mut out = [0.0; 3];
        for (o, x) in out.iter_mut().zip(a) {
            *o = x
                .as_f64()
                .ok_or_else(|| bad(&format!("`{k}` must be three numbers")))?;
        }
        Ok(out)
    };
    let stock = Stock::new(corner("min")?, corner("max")?).map_err(|e| bad(&e.to_string()))?;
    Ok(Some(stock))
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
        "fill": input.fill.as_ref().map(|(_, r)| r),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planned_stock_reads_the_report_beside_the_program() {
        let dir = tempfile::tempdir().unwrap();
        let nc = dir.path().join(JOB_NC);
        assert_eq!(
            planned_stock(&nc).unwrap(),
            None,
            "no report: not planned by a job"
        );
        let report = dir.path().join(REPORT_JSON);
        std::fs::write(
            &report,
            r#"{"plan":{"stock":{"min":[-10,-10,-9],"max":[0,0,-5]}}}"#,
        )
        .unwrap();
        let s = planned_stock(&nc).unwrap().unwrap();
        assert_eq!((s.min, s.max), ([-10.0, -10.0, -9.0], [0.0, 0.0, -5.0]));
        for (text, field) in [
            ("{", "not JSON"),
            (r#"{"plan":{}}"#, "`min`"),
            (
                r#"{"plan":{"stock":{"min":[0,0,0],"max":[1,"a",1]}}}"#,
                "`max`",
            ),
            (
                r#"{"plan":{"stock":{"min":[0,0,0],"max":[1,1,-1]}}}"#,
                "stock",
            ),
        ] {
            std::fs::write(&report, text).unwrap();
            let e = planned_stock(&nc).unwrap_err().to_string();
            assert!(
                e.contains("report.json") && e.contains("plan.stock") && e.contains(field),
                "{text}: {e}"
            );
        }
    }
}
