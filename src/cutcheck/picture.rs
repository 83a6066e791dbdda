//! The deviation picture a person reads: the cut minus the target on the machine's X and Y
//! in mm, red where material is left, blue where the tool went below the target, grey where
//! nothing was compared, with a colour bar in mm on which the tolerance is drawn, and a
//! title with the figures that judge the cut.

use std::path::Path;

use isomill_sim::stock::HeightField;
use isomill_sim::verify::{colour, VerifyReport};
use plotters::prelude::*;

use crate::bench::chart::{encode_png, ensure_font, ChartError, RgbImage, FAMILY};

/// Width of the map's plotting area, px; the height follows the field's aspect.
const MAP_PX: u32 = 600;
/// Width of the colour bar's panel (bar, ticks and its label), px.
const BAR_PANEL: u32 = 150;

fn draw_err(e: impl std::fmt::Display) -> ChartError {
    ChartError::Draw(e.to_string())
}

/// Draws the deviation map `dev` (row-major over `field`, row 0 = largest Y) into an image.
pub fn draw(
    dev: &[f64],
    field: &HeightField,
    report: &VerifyReport,
) -> Result<RgbImage, ChartError> {
    ensure_font()?;
    let (nx, ny) = (field.nx, field.ny);
    if nx == 0 || ny == 0 || dev.len() != nx * ny {
        return Err(ChartError::BadSize {
            width: nx as u32,
            height: ny as u32,
        });
    }
    let map_h = ((MAP_PX as f64 * ny as f64 / nx as f64).round() as u32).clamp(120, 900);
    let (left_axis, bottom_axis, title_h, margin) = (70u32, 50u32, 56u32, 12u32);
    let width = left_axis + MAP_PX + 2 * margin + BAR_PANEL;
    let height = title_h + map_h + bottom_axis + 2 * margin;
    let mut data = vec![255u8; (width * height * 3) as usize];
    let c = field.cell;
    let x0 = field.origin_x - c / 2.0;
    let x1 = x0 + nx as f64 * c;
    let y1 = field.origin_y + c / 2.0;
    let y0 = y1 - ny as f64 * c;
    // The colours span a little more than the tolerance, so its marks sit inside the bar.
    let scale = report.scale.max(1.25 * report.tolerance).max(1e-9);
    {
        let root = BitMapBackend::with_buffer(&mut data, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let title = format!(
            "Cut minus target, mm: max gouge {:.4}, excess p95 {:.4}, tolerance ±{:.3}",
            report.max_gouge, report.excess_p95, report.tolerance
        );
        let (top, body) = root.split_vertically(title_h);
        top.draw(&Text::new(
            title,
            (margin as i32, 10),
            (FAMILY, 18).into_font(),
        ))
        .map_err(draw_err)?;
        top.draw(&Text::new(
            "red: material left (excess)   blue: below the target (gouge)   grey: not compared",
            (margin as i32, 34),
            (FAMILY, 13).into_font().color(&RGBColor(90, 90, 90)),
        ))
        .map_err(draw_err)?;
        let (map_area, bar_area) = body.split_horizontally(left_axis + MAP_PX + 2 * margin);

        let mut map = ChartBuilder::on(&map_area)
            .margin(margin)
            .x_label_area_size(bottom_axis)
            .y_label_area_size(left_axis)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_err)?;
        map.configure_mesh()
            .disable_mesh()
            .x_desc("machine X, mm")
            .y_desc("machine Y, mm")
            .label_style((FAMILY, 13))
            .axis_desc_style((FAMILY, 14))
            .x_labels(6)
            .y_labels(6)
            .draw()
            .map_err(draw_err)?;
        map.draw_series((0..ny).flat_map(|row| {
            (0..nx).map(move |col| {
                let [r, g, b] = colour(dev[row * nx + col], scale);
                let x = x0 + col as f64 * c;
                let y = y1 - row as f64 * c;
                Rectangle::new([(x, y), (x + c, y - c)], RGBColor(r, g, b).filled())
            })
        }))
        .map_err(draw_err)?;

        let mut bar = ChartBuilder::on(&bar_area)
            .margin(margin)
            .margin_left(4)
            .x_label_area_size(bottom_axis)
            .y_label_area_size(0)
            .right_y_label_area_size(90)
            .build_cartesian_2d(0.0..1.0, -scale..scale)
            .map_err(draw_err)?
            .set_secondary_coord(0.0..1.0, -scale..scale);
        bar.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .disable_y_axis()
            .draw()
            .map_err(draw_err)?;
        bar.configure_secondary_axes()
            .y_desc("cut − target, mm")
            .label_style((FAMILY, 12))
            .axis_desc_style((FAMILY, 13))
            .y_labels(9)
            .y_label_formatter(&|v| format!("{v:+.3}"))
            .draw()
            .map_err(draw_err)?;
        let steps = 200;
        bar.draw_series((0..steps).map(|k| {
            let lo = -scale + 2.0 * scale * k as f64 / steps as f64;
            let hi = lo + 2.0 * scale / steps as f64;
            let [r, g, b] = colour((lo + hi) / 2.0, scale);
            Rectangle::new([(0.0, lo), (1.0, hi)], RGBColor(r, g, b).filled())
        }))
        .map_err(draw_err)?;
        if report.tolerance < scale {
            for t in [report.tolerance, -report.tolerance] {
                bar.draw_series(std::iter::once(PathElement::new(
                    vec![(0.0, t), (1.0, t)],
                    BLACK.stroke_width(2),
                )))
                .map_err(draw_err)?;
            }
            bar.draw_series(std::iter::once(Text::new(
                "tol.",
                (0.08, report.tolerance + scale * 0.02),
                (FAMILY, 12).into_font(),
            )))
            .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(RgbImage {
        width,
        height,
        data,
        clamped: 0,
    })
}

/// Draws the deviation picture and writes it atomically as PNG.
pub fn write_png(
    path: &Path,
    dev: &[f64],
    field: &HeightField,
    report: &VerifyReport,
) -> Result<(), ChartError> {
    let bytes = encode_png(&draw(dev, field, report)?)?;
    crate::fsutil::write_atomic(path, |w| std::io::Write::write_all(w, &bytes)).map_err(|source| {
        ChartError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}
