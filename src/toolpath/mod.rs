//! From a depth-map to gouge-free, compact GRBL G-code.
//!
//! # Definitions (shared with the simulator's verification)
//! - **Placement.** Machine X runs along the image's `right`, machine Y along its up
//!   (−`down`), machine Z along −`view`. Pixel (c, r) with depth Z lies at
//!   `(x0 + s·c·ps, y0 − s·r·ps, z0 − s·Z)` ([`Placement`]).
//! - **Target surface.** Node heights at pixel centres: hits at `z0 − s·Z`; misses at the
//!   floor height ([`Miss::Floor`]) or the stock top ([`Miss::Keep`], left uncut); pixels
//!   outside the mask at the stock top. Between the four nodes of a cell the target is the
//!   **bilinear interpolation** of their heights; beyond the grid it is the miss height
//!   ([`HeightGrid::sample`]).
//! - **Tool.** Axisymmetric with profile `f(ρ)`: the cutting surface is `f(ρ)` above the tip
//!   at distance ρ from the axis. A tip at (x, y, z) gouges iff some target point (u, v, S)
//!   with ρ = |(u, v) − (x, y)| ≤ R has `z + f(ρ) < S`.
//! - **Guarantee.** Every straight move of the program, at every point along it, keeps
//!   `z + f(ρ) ≥ S(u, v)` for every target point under the tool (up to float rounding, about
//!   1e-9 mm).
//! - **Finishing CL.** Samples at the nodes of each raster line at the branch-and-bound point
//!   bound of [`exact`] (within `cl_eps/4` above the exact drop-cutter height against the
//!   bilinear target), and every move between consecutive samples proved clear by
//!   [`exact::chord_excess`]: a move that may dip below the CL surface by more than `cl_eps/4`
//!   gets a midpoint sample (down to 1/16 node), a smaller dip lifts both its ends by it
//!   ([`raster::ExactSampler`]). So a sample lies at most `¾·cl_eps` above the exact CL;
//!   `cl_max_forced_lift` reports any larger lift left at the split limit (moves beside
//!   cliffs, where the exact CL itself jumps).
//! - **Cover grid** ([`cls`]): the cell-max prism bound (exact in f64; the f32 kernel for wide
//!   tools lies at most 2·`cls::lift32`, about 10⁻⁶ mm, above it, never below), conservative
//!   against the bilinear surface. Roughing and links use it, and the finishing samples use it
//!   as a cheap filter: a node-to-node move whose ends are at or above the grid is clear
//!   without a search. Its extra material (never a gouge, at most the corner spread of the
//!   cells under the tool, reported as `cl_cell_excess_bound`) shrinks by about the `refine`
//!   factor.
//! - **Error budget.** `tolerance ≥ scallop + simplification + cl_eps + quantum`: the
//!   predicted scallop (for slopes up to the capped angle), the one-sided merge tolerance, the
//!   exact CL samples' share (`cl_eps = tolerance/20`, taken from the simplification's share,
//!   or from the scallop's when that is smaller) and the Z rounding step (Z is always rounded
//!   up). Lines are at least a node apart, so the node spacing sets the smallest scallop that
//!   can be met ([`met_tolerance`]).
//! - **Checks first** ([`preflight`]): the settings, the tools against the stock, the stock
//!   and its retract room against the travel, and (from the cover grid, before any exact
//!   sample) the scallop and the flute length, so a job that cannot be planned is refused in
//!   milliseconds with the value that would pass.

pub mod check;
pub mod cls;
pub mod exact;
pub mod gcode;
pub mod motion;
pub mod placement;
pub mod preflight;
pub mod raster;
pub mod rough;
pub mod simplify;
pub mod tool;

mod plan;
mod program;

pub use cls::Kernel;
pub use motion::{Machine, MachineEnvelope, Step};
pub use placement::{
    default_stock, stock_under, Anchor, HeightGrid, Mask, Miss, Placement, PlacementMode, Stock,
};
pub use plan::{met_tolerance, plan, plan_timed, target_surface};
pub use preflight::tolerance_for_scallop;
pub use raster::Axis;
pub use rough::RoughSettings;
pub use tool::{Tool, ToolError, ToolFlags, ToolShape, ToolTable};

use serde::Serialize;

/// Everything that can be wrong with a toolpath request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ToolpathError {
    #[error("depth-map is empty (0 pixels)")]
    Empty,
    #[error("depth-map has no hit: every ray missed, nothing to cut")]
    AllMiss,
    #[error("depth-map pixel (column {column}, row {row}) has a NaN or −inf depth")]
    NanDepth { column: usize, row: usize },
    #[error("depth-map frame: {0}")]
    Frame(String),
    #[error("mask is {}×{} but the depth-map is {}×{}", mask.0, mask.1, depthmap.0, depthmap.1)]
    MaskSize {
        mask: (usize, usize),
        depthmap: (usize, usize),
    },
    #[error("stock: {0}")]
    Stock(#[from] isomill_protocol::AabbError),
    #[error("setting: {0}")]
    Setting(String),
    #[error(transparent)]
    Tool(#[from] ToolError),
    #[error("{which} tool ({diameter} mm) is wider than the stock ({width} × {depth} mm)")]
    ToolTooBig {
        which: &'static str,
        diameter: f64,
        width: f64,
        depth: f64,
    },
    #[error(
        "{which} tool: cut depth {depth:.3} mm below the stock top exceeds the flute length \
         {flute} mm (a flute of {needed} mm reaches every cut)"
    )]
    FluteTooShort {
        which: &'static str,
        depth: f64,
        flute: f64,
        needed: f64,
    },
    #[error(
        "the stock with its retract room spans {lo:.3} … {hi:.3} on {axis}, outside the \
         machine travel {travel_lo:.3} … {travel_hi:.3}"
    )]
    StockOutsideTravel {
        axis: char,
        lo: f64,
        /// The stock's upper end, plus [`preflight::RETRACT_ROOM`] on Z.
        hi: f64,
        travel_lo: f64,
        travel_hi: f64,
        /// The stock's size on X, Y, Z.
        size: [f64; 3],
    },
    #[error(
        "the placed surface spans {lo:.3} … {hi:.3} on {axis} where it is to be cut, beyond \
         the stock's {stock_lo:.3} … {stock_hi:.3}"
    )]
    SurfaceOutsideStock {
        axis: char,
        lo: f64,
        hi: f64,
        stock_lo: f64,
        stock_hi: f64,
    },
    #[error(
        "predicted scallop {predicted:.4} mm exceeds its target {target:.4} mm of the \
         tolerance {tolerance} mm: lines {spacing} mm apart (a tolerance of {needed:.4} mm \
         is met)"
    )]
    ScallopNotMet {
        predicted: f64,
        target: f64,
        tolerance: f64,
        spacing: f64,
        needed: f64,
    },
    #[error("{limit} exceeded on {axis}: {value:.4} beyond {bound:.4} (G-code line {line})")]
    OutOfBounds {
        limit: &'static str,
        axis: char,
        value: f64,
        bound: f64,
        line: usize,
    },
    #[error("internal: written G-code does not read back: {0}")]
    ReadBack(#[from] gcode::ReadError),
}

/// Finishing raster directions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Direction {
    X,
    Y,
    /// X everywhere, then Y where the slope across the X lines exceeds `contact_deg`.
    Both {
        contact_deg: f64,
    },
}

/// How the finishing stepover is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Stepover {
    /// From the scallop share of the tolerance.
    Scallop,
    /// Given, mm.
    Given(f64),
}

/// Roughing and finishing with different tools.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ToolChange {
    /// One program with an `M0` pause and a message.
    Pause,
    /// Two programs (roughing, finishing).
    Separate,
}

/// All toolpath parameters. [`ToolpathSettings::new`] fills defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolpathSettings {
    pub stock: Stock,
    pub placement: PlacementMode,
    pub scale: f64,
    pub miss: Miss,
    /// Default floor height above the stock bottom, mm.
    pub floor_margin: f64,
    pub mask: Option<Mask>,
    pub tool: Tool,
    pub direction: Direction,
    pub zigzag: bool,
    pub stepover: Stepover,
    /// Total form-error budget, mm.
    pub tolerance: f64,
    /// Share of the tolerance given to simplification (the rest minus the quantum: scallop).
    pub simplify_share: f64,
    /// Slopes steeper than this are not used to tighten the stepover, degrees.
    pub max_slope_deg: f64,
    pub rough: Option<RoughSettings>,
    pub tool_change: ToolChange,
    /// Retract height; default 5 mm above the highest point of stock or path.
    pub safe_z: Option<f64>,
    /// Node-grid refinement (1…8): the target is unchanged, the cover grid's excess shrinks
    /// about by this factor, lines may be closer than a pixel; cost ~m² to m³.
    pub refine: usize,
    /// Refuse, before sampling, a plan whose predicted scallop exceeds its share of the
    /// tolerance (lines a node apart or a given stepover); off, the summary reports it.
    pub scallop_required: bool,
    /// Links between runs up to this length (mm) stay down; longer ones retract.
    pub link_max: f64,
    /// Spindle spin-up dwell, s.
    pub dwell: f64,
    pub machine: Machine,
}

impl ToolpathSettings {
    pub fn new(stock: Stock, tool: Tool) -> ToolpathSettings {
        ToolpathSettings {
            stock,
            placement: PlacementMode::Auto {
                anchor: Anchor::Centre,
                top: None,
            },
            scale: 1.0,
            miss: Miss::Floor(None),
            floor_margin: 1.0,
            mask: None,
            tool,
            direction: Direction::X,
            zigzag: true,
            stepover: Stepover::Scallop,
            tolerance: 0.02,
            simplify_share: 0.25,
            max_slope_deg: 60.0,
            rough: None,
            tool_change: ToolChange::Pause,
            safe_z: None,
            refine: 1,
            scallop_required: false,
            link_max: 5.0,
            dwell: 2.0,
            machine: Machine::default(),
        }
    }
}

/// One G-code file.
#[derive(Debug, Clone, PartialEq)]
pub struct GcodeFile {
    /// `"all"`, `"rough"` or `"finish"`.
    pub label: String,
    pub text: String,
    /// The program as read back from `text`, with 1-based line numbers.
    pub steps: Vec<(usize, Step)>,
}

/// The result of [`plan`].
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    pub files: Vec<GcodeFile>,
    pub summary: Summary,
}

impl Program {
    /// Writes the G-code atomically next to `base`: `<base>.nc` for a single program, else
    /// `<base>.rough.nc` and `<base>.finish.nc`. Returns the paths written.
    pub fn write_files(&self, base: &std::path::Path) -> std::io::Result<Vec<std::path::PathBuf>> {
        use std::io::Write;
        let mut out = Vec::new();
        for f in &self.files {
            let suffix = if f.label == "all" {
                "nc".to_string()
            } else {
                format!("{}.nc", f.label)
            };
            let mut name = base.as_os_str().to_owned();
            name.push(".");
            name.push(&suffix);
            let path = std::path::PathBuf::from(name);
            crate::fsutil::write_atomic(&path, |w| w.write_all(f.text.as_bytes()))?;
            out.push(path);
        }
        Ok(out)
    }
}

/// The extent of a program's end points, mm.
pub type Bounds = isomill_protocol::Aabb;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileSummary {
    pub label: String,
    pub lines: usize,
    pub bytes: usize,
    pub estimated_seconds: f64,
    #[serde(serialize_with = "placement::serialize_box")]
    pub bounds: Bounds,
}

/// The tolerance split (mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Budget {
    pub tolerance: f64,
    pub scallop_target: f64,
    pub simplify: f64,
    pub quantum: f64,
    pub decimals: u32,
    /// Node-grid refinement used for the CL surface.
    pub refine: usize,
    /// Bound on the cover grid's CL excess (roughing and links; extra material, never a
    /// gouge).
    pub cl_cell_excess_bound: f64,
    /// The budget share of the exact CL samples (point-bound and lift tolerances).
    pub cl_eps: f64,
    /// Largest lift of a move's ends (mm): within `cl_eps / 4` unless a move still dipped
    /// at the split depth limit (then `cl_max_forced_lift`, else 0).
    pub cl_max_lift: f64,
    pub cl_max_forced_lift: f64,
    /// Finishing samples computed (nodes on the lines plus inserted midpoints).
    pub cl_samples: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub placement: Placement,
    #[serde(serialize_with = "placement::serialize_box")]
    pub stock: Stock,
    pub files: Vec<FileSummary>,
    pub lines: usize,
    pub bytes: usize,
    pub estimated_seconds: f64,
    #[serde(serialize_with = "placement::serialize_box")]
    pub bounds: Bounds,
    /// Largest predicted scallop over the finishing passes (slopes up to the cap), mm.
    pub predicted_scallop: f64,
    /// False when the pixel spacing (the closest possible line spacing) or a given stepover
    /// leaves more scallop than the budget's share: the tolerance is then not met.
    pub scallop_within_budget: bool,
    pub stepover_x: Option<f64>,
    pub stepover_y: Option<f64>,
    pub budget: Budget,
    pub safe_z: f64,
    pub finishing_passes: usize,
    pub roughing_passes: usize,
    pub roughing_levels: usize,
}

/// Where a plan's time went (wall seconds unless marked; not part of the result, which is the
/// same on any machine).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Timing {
    /// Checks, placement and the node grid.
    pub target: f64,
    /// Roughing (cover grid, levels, links).
    pub roughing: f64,
    /// The finishing cover grids.
    pub cl_grid: f64,
    /// Sampling the finishing lines: exact point bounds and move proofs, in parallel.
    pub sampling: f64,
    /// CPU seconds (summed over threads) of the point bounds and of the move proofs.
    pub point_cpu: f64,
    pub move_cpu: f64,
    /// Simplifying runs and linking them into passes.
    pub simplify_link: f64,
    /// Writing the G-code, reading it back, the bounds check and the run-time estimate.
    pub write_check: f64,
    pub total: f64,
}
