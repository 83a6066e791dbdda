//! Writing the G-code text: header comments that tell an operator what the program cuts and
//! with what (stock, tools, lines, tolerance, retract height, travel), modal setup, spindle
//! and dwell, passes between safe-Z retracts, tool changes, footer.

use super::gcode::Emitter;
use super::placement::{Miss, Placement};
use super::raster::Pass;
use super::tool::Tool;
use super::{Budget, Stepover, ToolpathSettings};
use crate::depthmap::DepthMap;

/// A tool and the passes it cuts.
pub(super) type Section<'a> = (&'a Tool, &'a [Pass]);

pub(super) struct Ctx<'a> {
    pub s: &'a ToolpathSettings,
    pub pl: &'a Placement,
    pub dm: &'a DepthMap,
    pub budget: &'a Budget,
    pub safe_z: f64,
    pub stepover_x: Option<f64>,
    pub stepover_y: Option<f64>,
    pub scallop: f64,
}

impl Ctx<'_> {
    fn header(&self, e: &mut Emitter, label: &str) {
        let s = self.s;
        let st = &s.stock;
        let b = self.budget;
        let mm = |v: f64| format!("{}", (v * 1e4).round() / 1e4 + 0.0);
        e.comment(&format!(
            "isomill toolpath: {}",
            match label {
                "rough" => "roughing program",
                "finish" => "finishing program",
                _ if s.rough.is_some() => "roughing and finishing program",
                _ => "finishing program",
            }
        ));
        // `X a to b, Y c to d, Z e to f`.
        let spans = |lo: &[f64; 3], hi: &[f64; 3]| {
            (0..3)
                .map(|a| format!("{} {} to {}", ["X", "Y", "Z"][a], mm(lo[a]), mm(hi[a])))
                .collect::<Vec<_>>()
                .join(", ")
        };
        e.comment(&format!("stock {} mm", spans(&st.min, &st.max)));
        e.comment(&format!(
            "depth-map {} x {} pixels of {} mm, scale {}, top at Z {}",
            self.dm.width,
            self.dm.height,
            mm(self.dm.pixel_size),
            self.pl.scale,
            mm(self.pl.z0)
        ));
        e.comment(&match s.miss {
            Miss::Keep => "missed pixels are left uncut".to_string(),
            Miss::Floor(z) => format!(
                "missed pixels are cut down to Z {}",
                mm(z.unwrap_or(st.min[2] + s.floor_margin))
            ),
        });
        if s.mask.is_some() {
            e.comment("only the pixels of the cutting mask are cut");
        }
        let tool_lines = |e: &mut Emitter, what: &str, t: &Tool| {
            e.comment(&format!(
                "{what} tool {} with a {} mm flute",
                t.shape,
                mm(t.flute_length)
            ));
            e.comment(&format!(
                "  feed {} mm/min, plunge {} mm/min, spindle {} rpm",
                t.feed, t.plunge, t.spindle
            ));
        };
        if let Some(r) = &s.rough {
            tool_lines(e, "roughing", &r.tool);
            e.comment(&format!(
                "  steps of {} mm down, leaving {} mm for finishing",
                mm(r.stepdown),
                mm(r.allowance)
            ));
        }
        tool_lines(e, "finishing", &s.tool);
        e.comment(&format!(
            "  along {}, {}",
            match (self.stepover_x, self.stepover_y) {
                (Some(_), Some(_)) => "X, then along Y on the steep parts",
                (None, Some(_)) => "Y",
                _ => "X",
            },
            if s.zigzag {
                "back and forth"
            } else {
                "one way"
            }
        ));
        let apart = |axis: &str, v: Option<f64>| v.map(|v| format!("{} mm along {axis}", mm(v)));
        let spacings: Vec<String> = [apart("X", self.stepover_x), apart("Y", self.stepover_y)]
            .into_iter()
            .flatten()
            .collect();
        e.comment(&format!(
            "  lines {} apart{}",
            spacings.join(", "),
            match s.stepover {
                Stepover::Given(_) => " (given)",
                Stepover::Scallop => "",
            }
        ));
        e.comment(&format!(
            "form tolerance {} mm: scallop {} + simplification {}",
            mm(b.tolerance),
            mm(b.scallop_target),
            mm(b.simplify)
        ));
        e.comment(&format!(
            "  + exact CL samples {} + Z rounding {} mm",
            mm(b.cl_eps),
            b.quantum
        ));
        e.comment(&format!(
            "predicted scallop {} mm on slopes up to {} degrees",
            mm(self.scallop),
            s.max_slope_deg
        ));
        e.comment(&format!(
            "retracts to Z {}; moves between cuts up to {} mm stay down",
            mm(self.safe_z),
            mm(s.link_max)
        ));
        e.comment(&format!("spindle start-up pause {} s", s.dwell));
        let m = &s.machine.envelope;
        if m.min.iter().chain(&m.max).all(|v| v.is_finite()) {
            e.comment(&format!(
                "checked against the machine travel {}",
                spans(&m.min, &m.max)
            ));
        }
    }

    pub(super) fn write(&self, label: &str, sections: &[Section<'_>]) -> String {
        let mut e = Emitter::new(self.budget.decimals);
        self.header(&mut e, label);
        e.raw("G21G90G94G17");
        let top = self.s.stock.top();
        for (i, (tool, passes)) in sections.iter().enumerate() {
            if i > 0 && sections[i - 1].0 == *tool {
                // Same tool: carry on without a stop.
            } else if i > 0 {
                e.rapid([None, None, Some(self.safe_z)]);
                e.raw("M5");
                e.comment(&format!(
                    "MSG,Change tool to {}, re-zero Z, then resume",
                    tool.shape
                ));
                e.raw("M0");
                e.forget_position();
            }
            if i == 0 || sections[i - 1].0 != *tool {
                e.raw(&format!("M3S{}", tool.spindle.round() as i64));
                if self.s.dwell > 0.0 {
                    e.raw(&format!("G4P{}", (self.s.dwell * 100.0).round() / 100.0));
                }
            }
            e.rapid([None, None, Some(self.safe_z)]);
            for p in passes.iter() {
                let p0 = p.points[0];
                e.rapid([Some(p0[0]), Some(p0[1]), None]);
                let approach = (p0[2].max(top) + 1.0).min(self.safe_z);
                e.rapid([None, None, Some(approach)]);
                e.feed(p0, tool.plunge);
                for q in &p.points[1..] {
                    e.feed(*q, tool.feed);
                }
                e.rapid([None, None, Some(self.safe_z)]);
            }
        }
        e.raw("M5");
        e.raw("M30");
        e.text()
    }
}
