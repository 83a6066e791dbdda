//! `isomill info`: what a volume holds, to choose a threshold.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use glam::DVec3;

use crate::volume::stats::{self, Peak, VolumeInfo};
use crate::volume::{crop, io};

#[derive(Debug, clap::Args)]
pub struct InfoArgs {
    /// A volume file (.nrrd, .nhdr, .mha, .mhd, .nii, .nii.gz) or a folder of DICOM slices.
    pub volume: PathBuf,
    /// Series Instance UID to read when the DICOM folder holds several series.
    #[arg(long, value_name = "UID")]
    pub series: Option<String>,
    /// Refuse volumes of more voxels than this (default: sized to the machine's memory,
    /// see `volume::limits`).
    #[arg(long, value_name = "N")]
    pub max_voxels: Option<u64>,
    /// Only this box (world mm), plus the interpolation margin.
    #[arg(long, value_name = "X0,Y0,Z0:X1,Y1,Z1", allow_hyphen_values = true, value_parser = crop::parse_roi)]
    pub roi: Option<(DVec3, DVec3)>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    let opts = crate::volume::limits::LoadOptions {
        series: args.series.as_deref(),
        max_voxels: args
            .max_voxels
            .unwrap_or_else(crate::volume::limits::default_max_voxels),
        ..Default::default()
    };
    let volume = io::load_opts(&args.volume, &opts)
        .with_context(|| format!("cannot load {}", args.volume.display()))?;
    let volume = crop::apply_roi(volume, args.roi)?;
    let mut info = stats::info(&volume);
    if info.suggested_iso.is_none() {
        info.suggested_iso = air_to_bone_suggestion(&volume, &info);
    }
    let text = if args.json {
        serde_json::to_string_pretty(&info)? + "\n"
    } else {
        render_text(&args.volume.display().to_string(), &info)
    };
    std::io::stdout()
        .lock()
        .write_all(text.as_bytes())
        .context("cannot write to stdout")?;
    Ok(())
}

/// Without soft tissue (the built-in phantoms: air and bone only) the steepest edge is
/// searched between the air and the bone values instead, which is the only edge there is.
fn air_to_bone_suggestion(
    volume: &crate::volume::Volume,
    info: &VolumeInfo,
) -> Option<stats::IsoSuggestion> {
    let m = &info.materials;
    let (air, bone) = (m.air?, m.bone?);
    (air.value < bone.value)
        .then(|| stats::steepest_iso(volume, air.value, bone.value))
        .flatten()
}

fn v3(v: [f64; 3]) -> String {
    format!("{:.3} × {:.3} × {:.3}", v[0], v[1], v[2])
}

fn p3(v: [f64; 3]) -> String {
    format!("({:.3}, {:.3}, {:.3})", v[0], v[1], v[2])
}

fn peak(name: &str, p: Option<Peak>) -> String {
    match p {
        Some(p) => format!(
            "  {name:<12} {:>10.1}  ({:.1} % of voxels nearby)\n",
            p.value,
            100.0 * p.fraction
        ),
        None => format!("  {name:<12} {:>10}\n", "no peak"),
    }
}

/// The human-readable report.
pub fn render_text(name: &str, i: &VolumeInfo) -> String {
    let mut s = String::new();
    let [nx, ny, nz] = i.dims;
    let extent: Vec<f64> = (0..3).map(|a| i.bounds[1][a] - i.bounds[0][a]).collect();
    let _ = writeln!(s, "{name}");
    let _ = writeln!(
        s,
        "  dimensions   {nx} × {ny} × {nz} voxels ({} in all)",
        nx * ny * nz
    );
    let _ = writeln!(s, "  spacing      {} mm", v3(i.spacing));
    let _ = writeln!(s, "  origin       {} mm", p3(i.origin));
    let _ = writeln!(
        s,
        "  bounds       {} .. {} mm (voxel centres; extent {})",
        p3(i.bounds[0]),
        p3(i.bounds[1]),
        v3([extent[0], extent[1], extent[2]])
    );
    let _ = writeln!(
        s,
        "  values       {} .. {}, mean {:.1}",
        i.min, i.max, i.mean
    );
    let pct: Vec<String> = i
        .percentiles
        .iter()
        .map(|(p, v)| format!("p{p}={v:.1}"))
        .collect();
    let _ = writeln!(s, "  percentiles  {}", pct.join("  "));
    let m = &i.materials;
    let _ = writeln!(
        s,
        "histogram peaks ({}):",
        if m.hounsfield {
            "values read as HU"
        } else {
            "not HU: named by order"
        }
    );
    s += &peak("air", m.air);
    s += &peak("soft tissue", m.soft_tissue);
    s += &peak("bone", m.bone);
    let others: Vec<String> = i
        .peaks
        .iter()
        .filter(|p| ![m.air, m.soft_tissue, m.bone].contains(&Some(**p)))
        .map(|p| format!("{:.1}", p.value))
        .collect();
    if !others.is_empty() {
        let _ = writeln!(s, "  other peaks  {}", others.join(", "));
    }
    match i.suggested_iso {
        Some(iso) => {
            let _ = writeln!(
                s,
                "suggested bone iso-value: {:.1} (steepest mean gradient, {:.1} per mm, between {:.1} and {:.1})",
                iso.value, iso.mean_gradient, iso.from, iso.to
            );
        }
        None => {
            let _ = writeln!(
                s,
                "suggested bone iso-value: none (no soft-tissue or air value below a bone value to search \
                 between; try a value between the peaks above)"
            );
        }
    }
    s
}
