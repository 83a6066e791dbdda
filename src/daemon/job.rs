//! What a job is (`JOB.toml` or a G-code file) and the stages it goes through.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use glam::DVec3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::paths::{check_input, check_input_kind, Kind, PathError};
use super::tool::ToolSpec;
use crate::render::{Interpolant, RenderSettings, Search};

#[derive(Debug, Error, PartialEq)]
pub enum JobFileError {
    #[error("{file}: line {line}: {message}")]
    Syntax {
        file: String,
        line: usize,
        message: String,
    },
    #[error("{file}: {field}: {message}")]
    Field {
        file: String,
        field: String,
        message: String,
    },
    #[error("{file}: {field}: {error}")]
    Path {
        file: String,
        field: String,
        error: PathError,
    },
}

impl JobFileError {
    pub fn field(&self) -> Option<&str> {
        match self {
            JobFileError::Field { field, .. } | JobFileError::Path { field, .. } => Some(field),
            JobFileError::Syntax { .. } => None,
        }
    }
}

/// A job as the operator wrote it in `JOB.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobFile {
    pub name: Option<String>,
    pub volume: Option<PathBuf>,
    pub gcode: Option<PathBuf>,
    pub tool: Option<String>,
    pub render: Option<RenderSpec>,
    pub placement: Option<PlacementSpec>,
    pub toolpath: Option<ToolpathSpec>,
    pub fill: Option<FillSpec>,
}

/// `[fill]`: fill a defect in the rendered depth-map and mill only it and a margin (the
/// prosthesis mould), as `isomill fill` and `isomill toolpath --region defect:MARGIN`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FillSpec {
    /// `circle:X,Y,R` or `polygon:X,Y;X,Y;…`, image-plane mm.
    pub defect: String,
    #[serde(default = "default_support")]
    pub support_mm: f64,
    /// `tps` or `grid`.
    #[serde(default = "default_method")]
    pub method: String,
    /// λ, mm²; absent: from the rim's noise.
    pub smoothing: Option<f64>,
    #[serde(default)]
    pub allow_open: bool,
    /// Plate overlap milled beyond the defect's edge, mm.
    #[serde(default = "default_margin")]
    pub margin_mm: f64,
    /// Mill the counter-form.
    #[serde(default)]
    pub negative: bool,
}

fn default_support() -> f64 {
    10.0
}
fn default_method() -> String {
    "tps".into()
}
fn default_margin() -> f64 {
    crate::fill::mould::DEFAULT_MARGIN_MM
}

impl FillSpec {
    /// The defect and the fill's settings, or the first field that is wrong.
    pub fn to_settings(
        &self,
    ) -> Result<(crate::fill::DefectSpec, crate::fill::FillSettings), FieldErr> {
        use crate::fill::{DefectSpec, FillSettings};
        let defect: DefectSpec = self
            .defect
            .parse()
            .map_err(|e| ("defect", format!("{e}")))?;
        if let DefectSpec::Mask(_) = defect {
            return Err((
                "defect",
                "a job's defect is circle:X,Y,R or polygon:X,Y;X,Y;… (mm)".into(),
            ));
        }
        let method = self.method.parse().map_err(|m| ("method", m))?;
        positive("support_mm", self.support_mm)?;
        let smoothing = match self.smoothing {
            None => crate::fill::Smoothing::Auto,
            Some(l) if l.is_finite() && l >= 0.0 => crate::fill::Smoothing::Given(l),
            Some(l) => return Err(("smoothing", format!("must be ≥ 0, got {l}"))),
        };
        if !(self.margin_mm.is_finite() && self.margin_mm >= 0.0) {
            return Err(("margin_mm", format!("must be ≥ 0, got {}", self.margin_mm)));
        }
        Ok((
            defect,
            FillSettings {
                support_mm: self.support_mm,
                method,
                smoothing,
                allow_open: self.allow_open,
                ..FillSettings::default()
            },
        ))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    pub iso: Option<f32>,
    pub view: Option<[f64; 3]>,
    pub up: Option<[f64; 3]>,
    pub pixel_mm: Option<f64>,
    pub size: Option<[usize; 2]>,
    pub interpolant: Option<String>,
    pub tolerance_mm: Option<f64>,
    pub search: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacementSpec {
    /// Stock block size X, Y, Z, mm.
    pub stock_mm: [f64; 3],
    /// Material left around the part, mm.
    #[serde(default)]
    pub margin_mm: f64,
    /// Model-to-stock scale.
    #[serde(default = "one")]
    pub scale: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolpathSpec {
    pub stepover_mm: f64,
    /// Raster direction: `x` or `y`.
    #[serde(default = "raster_x")]
    pub direction: String,
    /// Chord tolerance of the simplified path, mm.
    #[serde(default = "default_tol")]
    pub tolerance_mm: f64,
}

fn raster_x() -> String {
    "x".into()
}
fn default_tol() -> f64 {
    0.01
}

/// A checked job: every path canonical and allowed, every setting in range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// Records made a few times a second and serialised at once: boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum JobSource {
    Render {
        /// The volume as submitted (a file, or a DICOM series folder).
        volume: PathBuf,
        /// Whether the job directory holds the copy made at submit (`inputs::VOLUME_COPY`),
        /// which is what the job renders. Jobs journalled without it read `volume` itself.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        copied: bool,
        tool: String,
        render: RenderSpec,
        placement: PlacementSpec,
        toolpath: ToolpathSpec,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fill: Option<FillSpec>,
    },
    Gcode {
        path: PathBuf,
    },
    /// The program of an earlier job of this daemon, streamed from after a line
    /// (`resume-job`): checked against the stock that job planned, when it planned one.
    Resume {
        /// The job whose program this is.
        job: u64,
        /// Its `job.nc`.
        path: PathBuf,
    },
}

impl JobSource {
    pub fn kind(&self) -> &'static str {
        match self {
            JobSource::Render { .. } => "render",
            JobSource::Gcode { .. } => "gcode",
            JobSource::Resume { .. } => "resume",
        }
    }

    /// The G-code file a program job streams (a render job writes its own).
    pub fn program(&self) -> Option<&Path> {
        match self {
            JobSource::Render { .. } => None,
            JobSource::Gcode { path } | JobSource::Resume { path, .. } => Some(path),
        }
    }
}

/// What the daemon needs to check a job file.
pub struct JobContext<'a> {
    pub input_dirs: &'a [PathBuf],
    pub tools: &'a BTreeMap<String, ToolSpec>,
    /// Directory relative paths in the job are taken from.
    pub base: &'a Path,
}

/// Parses and checks a `JOB.toml` text; `file` names it in errors.
pub fn parse_job(
    text: &str,
    file: &str,
    ctx: &JobContext<'_>,
) -> Result<(String, JobSource), JobFileError> {
    let jf: JobFile = toml::from_str(text).map_err(|e| JobFileError::Syntax {
        file: file.into(),
        line: e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
            .unwrap_or(0),
        message: e.message().trim().to_string(),
    })?;
    let ferr = |field: &str, message: String| JobFileError::Field {
        file: file.into(),
        field: field.into(),
        message,
    };
    let perr = |field: &str, error: PathError| JobFileError::Path {
        file: file.into(),
        field: field.into(),
        error,
    };
    let name = jf.name.clone().unwrap_or_default();
    super::fields::name("name", &name).map_err(|e| ferr("name", e.message))?;
    match (&jf.volume, &jf.gcode) {
        (Some(_), Some(_)) => Err(ferr("gcode", "give volume or gcode, not both".into())),
        (None, None) => Err(ferr(
            "volume",
            "a job needs a volume (render job) or a gcode file".into(),
        )),
        (None, Some(g)) => {
            for (present, field) in [
                (jf.render.is_some(), "render"),
                (jf.placement.is_some(), "placement"),
                (jf.toolpath.is_some(), "toolpath"),
                (jf.tool.is_some(), "tool"),
                (jf.fill.is_some(), "fill"),
            ] {
                if present {
                    return Err(ferr(field, "not used by a gcode job".into()));
                }
            }
            let path = check_input(g, ctx.base, ctx.input_dirs).map_err(|e| perr("gcode", e))?;
            Ok((name, JobSource::Gcode { path }))
        }
        (Some(v), None) => {
            let volume = check_input_kind(v, ctx.base, ctx.input_dirs, Kind::FileOrDir)
                .map_err(|e| perr("volume", e))?;
            let tool = jf.tool.clone().ok_or_else(|| {
                ferr(
                    "tool",
                    "a render job needs a tool from the tool table".into(),
                )
            })?;
            if !ctx.tools.contains_key(&tool) {
                let known: Vec<&str> = ctx.tools.keys().map(String::as_str).collect();
                return Err(ferr(
                    "tool",
                    format!("`{tool}` is not in the tool table ({})", known.join(", ")),
                ));
            }
            let render = jf.render.clone().unwrap_or(RenderSpec {
                iso: None,
                view: None,
                up: None,
                pixel_mm: None,
                size: None,
                interpolant: None,
                tolerance_mm: None,
                search: None,
            });
            render
                .to_settings()
                .map_err(|(f, m)| ferr(&format!("render.{f}"), m))?;
            let placement = jf.placement.clone().ok_or_else(|| {
                ferr(
                    "placement",
                    "a render job needs [placement] stock_mm".into(),
                )
            })?;
            check_placement(&placement).map_err(|(f, m)| ferr(&format!("placement.{f}"), m))?;
            let toolpath = jf.toolpath.clone().ok_or_else(|| {
                ferr(
                    "toolpath",
                    "a render job needs [toolpath] stepover_mm".into(),
                )
            })?;
            check_toolpath(&toolpath).map_err(|(f, m)| ferr(&format!("toolpath.{f}"), m))?;
            if let Some(f) = &jf.fill {
                f.to_settings()
                    .map_err(|(k, m)| ferr(&format!("fill.{k}"), m))?;
            }
            Ok((
                name,
                JobSource::Render {
                    volume,
                    copied: false,
                    tool,
                    render,
                    placement,
                    toolpath,
                    fill: jf.fill.clone(),
                },
            ))
        }
    }
}

type FieldErr = (&'static str, String);

fn positive(field: &'static str, v: f64) -> Result<f64, FieldErr> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err((field, format!("must be a finite number > 0, got {v}")))
    }
}

fn direction(field: &'static str, v: [f64; 3]) -> Result<DVec3, FieldErr> {
    let d = DVec3::from_array(v);
    if !d.is_finite() || d.length() < 1e-9 {
        return Err((field, "must be a finite, non-zero vector".into()));
    }
    Ok(d)
}

impl RenderSpec {
    /// The renderer's settings, or the first field that is wrong.
    pub fn to_settings(&self) -> Result<RenderSettings, FieldErr> {
        let mut s = RenderSettings::default();
        if let Some(iso) = self.iso {
            if !iso.is_finite() {
                return Err(("iso", "must be a finite number".into()));
            }
            s.iso = iso;
        }
        if let Some(v) = self.view {
            s.view = direction("view", v)?;
        }
        if let Some(u) = self.up {
            let up = direction("up", u)?;
            if up.normalize().cross(s.view.normalize()).length() < 1e-6 {
                return Err(("up", "must not be parallel to view".into()));
            }
            s.up = Some(up);
        }
        if let Some(p) = self.pixel_mm {
            s.pixel_mm = Some(positive("pixel_mm", p)?);
        }
        if let Some([w, h]) = self.size {
            if w == 0 || h == 0 || w > 16384 || h > 16384 {
                return Err(("size", format!("{w}x{h}: each side must be 1..=16384")));
            }
            s.size = Some([w, h]);
        }
        if let Some(i) = &self.interpolant {
            s.interpolant = i.parse::<Interpolant>().map_err(|m| ("interpolant", m))?;
        }
        if let Some(t) = self.tolerance_mm {
            s.tolerance_mm = positive("tolerance_mm", t)?;
        }
        if let Some(se) = &self.search {
            s.search = se.parse::<Search>().map_err(|m| ("search", m))?;
        }
        Ok(s)
    }
}

fn check_placement(p: &PlacementSpec) -> Result<(), FieldErr> {
    for v in p.stock_mm {
        positive("stock_mm", v)?;
    }
    if !(p.margin_mm.is_finite() && p.margin_mm >= 0.0) {
        return Err(("margin_mm", format!("must be ≥ 0, got {}", p.margin_mm)));
    }
    if 2.0 * p.margin_mm >= p.stock_mm[0].min(p.stock_mm[1]) {
        return Err(("margin_mm", "leaves no room on the stock".into()));
    }
    positive("scale", p.scale)?;
    Ok(())
}

fn check_toolpath(t: &ToolpathSpec) -> Result<(), FieldErr> {
    positive("stepover_mm", t.stepover_mm)?;
    positive("tolerance_mm", t.tolerance_mm)?;
    if t.direction != "x" && t.direction != "y" {
        return Err((
            "direction",
            format!("must be `x` or `y`, got `{}`", t.direction),
        ));
    }
    Ok(())
}

/// Where a job is. Active stages are the ones a crash can interrupt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    Queued,
    Rendering,
    Planning,
    Checking,
    Streaming,
    Done,
    Failed,
    Aborted,
    Interrupted,
}

impl Stage {
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            Stage::Done | Stage::Failed | Stage::Aborted | Stage::Interrupted
        )
    }

    /// Running: something is happening to the job right now.
    pub fn is_active(self) -> bool {
        !self.is_terminal() && self != Stage::Queued
    }

    /// Whether `self → to` is a legal step. Render jobs go through every stage; G-code jobs
    /// skip rendering and planning but are always checked before streaming.
    pub fn can_go_to(self, to: Stage, render_job: bool) -> bool {
        use Stage::*;
        match (self, to) {
            (a, _) if a.is_terminal() => false,
            (_, Failed | Aborted | Interrupted) => true,
            (Queued, Rendering) | (Rendering, Planning) | (Planning, Checking) => render_job,
            (Queued, Checking) => !render_job,
            (Checking, Streaming) | (Streaming, Done) => true,
            _ => false,
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = serde_json::to_value(self)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        f.write_str(&s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_rules() {
        use Stage::*;
        let path = [Queued, Rendering, Planning, Checking, Streaming, Done];
        for w in path.windows(2) {
            assert!(w[0].can_go_to(w[1], true), "{} → {}", w[0], w[1]);
        }
        assert!(!Queued.can_go_to(Rendering, false));
        assert!(Queued.can_go_to(Checking, false));
        assert!(!Queued.can_go_to(Checking, true));
        assert!(!Queued.can_go_to(Streaming, false));
        assert!(!Done.can_go_to(Failed, true));
        assert!(!Interrupted.can_go_to(Streaming, false));
        assert!(Streaming.can_go_to(Interrupted, false));
        assert!(Queued.can_go_to(Aborted, true));
        assert_eq!(Streaming.to_string(), "streaming");
    }
}
