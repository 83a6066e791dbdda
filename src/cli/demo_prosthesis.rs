//! `isomill demo --prosthesis`: the paper's application end to end on the skull phantom
//! (Carr, Gee, Prager and Dalton, "Quantitative visualisation of surfaces from volumetric
//! data", Fig. 2). The phantom's own round hole in the vault is the defect: the vault is
//! rendered from above, the hole and a 1 mm rim around it are marked, the surface is filled
//! from an 8 mm support ring, and the mould (the filled region and 5 mm of overlap) is
//! planned and cut on the in-memory simulated mill, then checked against the filled surface.

use std::path::Path;

use anyhow::{bail, Context as _};

use crate::cutcheck::CutTarget;
use crate::fill::{self, mould, picture, DefectSpec, FillSettings};
use crate::render::{render, RenderSettings};
use crate::toolpath::{default_stock, plan, Tool, ToolShape, ToolpathSettings};
use crate::volume::phantom::{build, skull};

/// The simulator's height-field cell, mm: the resolution of the gouge check.
const CELL_MM: f64 = 0.05;

pub fn run(out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating the output directory {}", out.display()))?;
    let phantom = build(&super::demo::demo_spec());
    let settings = RenderSettings {
        pixel_mm: Some(0.5),
        size: Some([340, 380]),
        ..super::demo::demo_settings(phantom.iso)
    };
    let (bone, _) = render(&phantom.volume, &settings, None).context("rendering the skull")?;
    // The hole's axis seen in the image plane (image-plane mm from the top-left pixel).
    let (hx, hy) = skull::DEFECT_XY;
    let axis = glam::DVec3::new(hx, hy, 0.0) - bone.origin;
    let centre = [axis.dot(bone.right), axis.dot(bone.down)];
    let spec = DefectSpec::Circle {
        centre,
        radius: skull::DEFECT_RADIUS + 1.0,
    };
    let defect = fill::defect::rasterise(&spec, bone.width, bone.height, bone.pixel_size)?;
    // 8 mm of support: a 10 mm ring would reach the sagittal crest (|x| < 8 mm).
    let s = FillSettings {
        support_mm: 8.0,
        ..FillSettings::default()
    };
    let (filled, report) = fill::fill(&bone, &defect, &s).context("filling the hole")?;
    let extras = fill::extras(&report, &defect, Some(&spec));
    let filled_path = out.join("prosthesis.filled.exr");
    filled.write_exr_with(&extras, &filled_path)?;
    let ring = fill::support_ring(&bone, &defect, s.support_mm);
    let pictures = picture::write(&bone, &filled, &defect, &ring, &out.join("prosthesis.png"))?;

    let region = mould::RegionSpec {
        margin_mm: mould::DEFAULT_MARGIN_MM,
    };
    let (m, mask) = mould::region_map(&filled, &extras, region)?;
    let mut tool = Tool::new(ToolShape::Ball { d: 3.0 });
    tool.flute_length = 40.0;
    let mut ts = ToolpathSettings::new(default_stock(&m)?, tool);
    ts.mask = Some(mask);
    ts.tolerance = 0.04;
    let program = plan(&m, &ts).context("planning the mould")?;
    let gcode = out.join("prosthesis.nc");
    crate::fsutil::write_atomic(&gcode, |w| {
        std::io::Write::write_all(w, program.files[0].text.as_bytes())
    })
    .with_context(|| format!("writing {}", gcode.display()))?;

    let st = ts.stock;
    let mut mill = isomill_sim::Machine::new(isomill_sim::MachineConfig {
        stock: Some(isomill_sim::stock::StockBox {
            min: st.min,
            max: st.max,
        }),
        cell: CELL_MM,
        tool: isomill_sim::tool::Tool::Ball { d: 3.0 },
        ..isomill_sim::MachineConfig::default()
    });
    let run = crate::cutcheck::stream::stream_in_memory(&mut mill, &program.files[0].text)
        .context("cutting the mould on the simulated mill")?;
    let cut = mill.stock().context("the simulated mill has no stock")?;
    let (check, _) = CutTarget::new(&m, &ts)?.check(cut, ts.tolerance);
    outln!(
        "fill: {} defect pixels from {} ring pixels, {} samples; rim residual RMS {:.4} mm, \
         max {:.4} mm",
        report.defect_pixels,
        report.ring_pixels,
        report.fit_points,
        report.rim_rms_mm,
        report.rim_max_mm
    );
    outln!(
        "mould: {}×{} px region, {} lines, simulated {:.0} s; max gouge {:.4} mm (cell {CELL_MM} mm)",
        m.width,
        m.height,
        run.lines_acked,
        run.sim_seconds.unwrap_or(f64::NAN),
        check.all.max_gouge
    );
    for p in [filled_path.as_path(), &pictures[0], &pictures[1], &gcode] {
        outln!("wrote {}", p.display());
    }
    if check.all.max_gouge > CELL_MM {
        bail!(
            "the mould is gouged {:.4} mm below the filled surface (more than the {CELL_MM} mm cell)",
            check.all.max_gouge
        );
    }
    Ok(())
}
