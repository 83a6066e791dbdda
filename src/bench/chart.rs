//! Log–log scatter charts (time against error), drawn into an RGB buffer with plotters and
//! encoded with the `png` crate.
//!
//! plotters' `ab_glyph` text backend knows no fonts of its own: the embedded DejaVu Sans is
//! registered as "sans-serif" once, before the first drawing call.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;
use thiserror::Error;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
pub(crate) const FAMILY: &str = "sans-serif";

/// Registers the embedded font exactly once; later calls return the first outcome.
pub(crate) fn ensure_font() -> Result<(), ChartError> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(ChartError::Font)
    }
}

#[derive(Debug, Error)]
pub enum ChartError {
    #[error("chart `{title}` has no points to draw")]
    Empty { title: String },
    #[error("chart `{title}`, series `{series}`, point {index}: ({x}, {y}) is not finite")]
    NonFinite {
        title: String,
        series: String,
        index: usize,
        x: f64,
        y: f64,
    },
    #[error("chart `{title}`: no positive {axis} value, nothing can go on a log axis")]
    NoPositive { title: String, axis: &'static str },
    #[error("no charts to lay out")]
    NoPanels,
    #[error("image size {width}×{height} is not drawable")]
    BadSize { width: u32, height: u32 },
    #[error("the embedded chart font could not be registered")]
    Font,
    #[error("drawing the chart failed: {0}")]
    Draw(String),
    #[error("encoding the chart PNG failed: {0}")]
    Encode(#[from] png::EncodingError),
    #[error("writing {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// How a series' points are drawn; each series of one chart should differ in colour or marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    Dot,
    Ring,
    Cross,
    Triangle,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    /// Drawn next to the point when present.
    pub label: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub label: String,
    /// Index into a fixed palette (wraps around).
    pub color: usize,
    pub marker: Marker,
    pub points: Vec<Point>,
}

/// One panel: both axes logarithmic.
#[derive(Debug, Clone, PartialEq)]
pub struct ScatterChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

/// An RGB8 image, row-major, no padding.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
    /// Values ≤ 0 that were drawn at the axis floor, summed over panels.
    pub clamped: usize,
}

/// Tableau-like colours that stay distinct on white.
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

pub fn palette(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The log-axis range of one coordinate, and how many values sit at its floor because they
/// are ≤ 0 (they cannot be placed on a log axis; hiding them would hide a result).
#[derive(Debug, Clone, Copy, PartialEq)]
struct LogRange {
    /// Powers of ten.
    lo: f64,
    hi: f64,
    floor: f64,
    clamped: usize,
}

fn log_range(values: impl Iterator<Item = f64> + Clone) -> Option<LogRange> {
    let pos = values.clone().filter(|v| *v > 0.0);
    let min = pos.clone().fold(f64::INFINITY, f64::min);
    let max = pos.fold(f64::NEG_INFINITY, f64::max);
    if !min.is_finite() {
        return None;
    }
    let clamped = values.filter(|v| *v <= 0.0).count();
    // A floor one decade under the smallest real value keeps clamped points visibly apart.
    let floor = if clamped > 0 { min / 10.0 } else { min };
    // Whole decades: plotters places log ticks from the first power of ten upwards, so a range
    // that starts mid-decade would leave its lowest decade unlabelled.
    // The nudge keeps the lowest power of ten inside the range despite rounding in `powf`.
    let lo = 10f64.powf((floor / 1.3).log10().floor()) * (1.0 - 1e-9);
    let hi = 10f64.powf((max * 1.3).log10().ceil());
    Some(LogRange {
        lo,
        hi,
        floor,
        clamped,
    })
}

fn check_chart(chart: &ScatterChart) -> Result<(LogRange, LogRange), ChartError> {
    let points = || chart.series.iter().flat_map(|s| s.points.iter());
    if points().next().is_none() {
        return Err(ChartError::Empty {
            title: chart.title.clone(),
        });
    }
    for s in &chart.series {
        for (index, p) in s.points.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(ChartError::NonFinite {
                    title: chart.title.clone(),
                    series: s.label.clone(),
                    index,
                    x: p.x,
                    y: p.y,
                });
            }
        }
    }
    let no_pos = |axis| ChartError::NoPositive {
        title: chart.title.clone(),
        axis,
    };
    let xr = log_range(points().map(|p| p.x)).ok_or_else(|| no_pos("x"))?;
    let yr = log_range(points().map(|p| p.y)).ok_or_else(|| no_pos("y"))?;
    Ok((xr, yr))
}

/// Short, readable tick labels for values spanning many decades.
pub fn tick_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e4).contains(&a) {
        format!("{v:.0e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

fn draw_err<E: std::fmt::Display>(e: E) -> ChartError {
    ChartError::Draw(e.to_string())
}

/// Draws `charts` as panels on a grid of `cols` columns, each panel `panel` pixels.
pub fn draw(
    charts: &[ScatterChart],
    cols: usize,
    panel: (u32, u32),
) -> Result<RgbImage, ChartError> {
    if charts.is_empty() {
        return Err(ChartError::NoPanels);
    }
    let ranges = charts
        .iter()
        .map(check_chart)
        .collect::<Result<Vec<_>, _>>()?;
    let cols = cols.clamp(1, charts.len());
    let rows = charts.len().div_ceil(cols);
    let (width, height) = (panel.0 * cols as u32, panel.1 * rows as u32);
    if panel.0 < 200 || panel.1 < 150 || width > 16384 || height > 16384 {
        return Err(ChartError::BadSize { width, height });
    }
    ensure_font()?;
    let mut data = vec![0u8; width as usize * height as usize * 3];
    let mut clamped = 0;
    {
        let root = BitMapBackend::with_buffer(&mut data, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let areas = root.split_evenly((rows, cols));
        for ((area, chart), (xr, yr)) in areas.iter().zip(charts).zip(&ranges) {
            clamped += xr.clamped + yr.clamped;
            draw_panel(area, chart, xr, yr)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(RgbImage {
        width,
        height,
        data,
        clamped,
    })
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    chart: &ScatterChart,
    xr: &LogRange,
    yr: &LogRange,
) -> Result<(), ChartError>
where
    DB::ErrorType: 'static,
{
    let mut cc = ChartBuilder::on(area)
        .caption(&chart.title, (FAMILY, 18))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(64)
        .build_cartesian_2d((xr.lo..xr.hi).log_scale(), (yr.lo..yr.hi).log_scale())
        .map_err(draw_err)?;
    let decades = |r: &LogRange| (r.hi / r.lo).log10().round() as usize + 1;
    cc.configure_mesh()
        .x_labels(decades(xr))
        .y_labels(decades(yr))
        .x_desc(chart.x_label.as_str())
        .y_desc(chart.y_label.as_str())
        .x_label_formatter(&|v| tick_label(*v))
        .y_label_formatter(&|v| tick_label(*v))
        .label_style((FAMILY, 12))
        .axis_desc_style((FAMILY, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)?;

    let place = |v: f64, r: &LogRange| if v > 0.0 { v } else { r.floor };
    for s in &chart.series {
        let color = palette(s.color);
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .map(|p| (place(p.x, xr), place(p.y, yr)))
            .collect();
        let anno = match s.marker {
            Marker::Dot => cc
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                .map_err(draw_err)?,
            Marker::Ring => cc
                .draw_series(
                    pts.iter()
                        .map(|&p| Circle::new(p, 5, color.stroke_width(2))),
                )
                .map_err(draw_err)?,
            Marker::Cross => cc
                .draw_series(pts.iter().map(|&p| Cross::new(p, 4, color.stroke_width(2))))
                .map_err(draw_err)?,
            Marker::Triangle => cc
                .draw_series(
                    pts.iter()
                        .map(|&p| TriangleMarker::new(p, 5, color.stroke_width(2))),
                )
                .map_err(draw_err)?,
        };
        let marker = s.marker;
        anno.label(s.label.as_str())
            .legend(move |(x, y)| legend_marker(marker, (x + 8, y), color));

        let font = (FAMILY, 11).into_font().color(&color);
        cc.draw_series(s.points.iter().zip(&pts).filter_map(|(p, &xy)| {
            p.label
                .as_ref()
                .map(|l| EmptyElement::at(xy) + Text::new(l.clone(), (6, -6), font.clone()))
        }))
        .map_err(draw_err)?;
    }
    cc.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 12))
        .draw()
        .map_err(draw_err)?;

    let clamped = xr.clamped + yr.clamped;
    if clamped > 0 {
        let note = format!("{clamped} value(s) ≤ 0 drawn at the axis floor");
        area.draw(&Text::new(
            note,
            (70, 30),
            (FAMILY, 12).into_font().color(&RED),
        ))
        .map_err(draw_err)?;
    }
    Ok(())
}

fn legend_marker<DB: DrawingBackend>(
    marker: Marker,
    at: (i32, i32),
    color: RGBColor,
) -> DynElement<'static, DB, (i32, i32)> {
    match marker {
        Marker::Dot => Circle::new(at, 4, color.filled()).into_dyn(),
        Marker::Ring => Circle::new(at, 5, color.stroke_width(2)).into_dyn(),
        Marker::Cross => Cross::new(at, 4, color.stroke_width(2)).into_dyn(),
        Marker::Triangle => TriangleMarker::new(at, 5, color.stroke_width(2)).into_dyn(),
    }
}

/// PNG bytes of an RGB image.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, ChartError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width, img.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        w.write_image_data(&img.data)?;
        w.finish()?;
    }
    Ok(out)
}

/// Draws and writes a PNG atomically; returns the drawn image's size and clamp count.
pub fn write_png(
    path: &Path,
    charts: &[ScatterChart],
    cols: usize,
    panel: (u32, u32),
) -> Result<RgbImage, ChartError> {
    let img = draw(charts, cols, panel)?;
    let bytes = encode_png(&img)?;
    crate::fsutil::write_atomic(path, |w| std::io::Write::write_all(w, &bytes)).map_err(
        |source| ChartError::Io {
            path: path.to_path_buf(),
            source,
        },
    )?;
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: f64, y: f64, label: Option<&str>) -> Point {
        Point {
            x,
            y,
            label: label.map(str::to_string),
        }
    }

    fn chart(series: Vec<Series>) -> ScatterChart {
        ScatterChart {
            title: "t".into(),
            x_label: "seconds".into(),
            y_label: "error, mm".into(),
            series,
        }
    }

    fn two_series() -> ScatterChart {
        chart(vec![
            Series {
                label: "rms".into(),
                color: 0,
                marker: Marker::Dot,
                points: vec![
                    pt(0.01, 0.002, Some("exact")),
                    pt(0.5, 0.0005, Some("fixed")),
                ],
            },
            Series {
                label: "max".into(),
                color: 3,
                marker: Marker::Cross,
                points: vec![pt(0.01, 0.02, None), pt(0.5, 0.01, None)],
            },
        ])
    }

    fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    #[test]
    fn chart_png_decodes_with_size_and_ink() {
        let img = draw(&[two_series(), two_series()], 2, (400, 300)).unwrap();
        assert_eq!((img.width, img.height), (800, 300));
        assert_eq!(img.clamped, 0);
        let (w, h, px) = decode(&encode_png(&img).unwrap());
        assert_eq!((w, h), (800, 300));
        let dark = px.chunks(3).filter(|c| c.iter().all(|&v| v < 100)).count();
        let blue = px.chunks(3).filter(|c| c == &[31, 119, 180]).count();
        let red = px.chunks(3).filter(|c| c == &[214, 39, 40]).count();
        // Text and axes are dark; both series' markers must show in their own colours.
        assert!(dark > 1000, "dark pixels {dark}");
        assert!(blue > 20 && red > 10, "blue {blue} red {red}");
    }

    #[test]
    fn written_png_is_in_place_and_alone() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        write_png(&p, &[two_series()], 1, (320, 240)).unwrap();
        let (w, h, _) = decode(&std::fs::read(&p).unwrap());
        assert_eq!((w, h), (320, 240));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn empty_chart_is_refused() {
        let c = chart(vec![Series {
            label: "s".into(),
            color: 0,
            marker: Marker::Dot,
            points: vec![],
        }]);
        assert!(matches!(
            draw(&[c], 1, (400, 300)),
            Err(ChartError::Empty { .. })
        ));
        assert!(matches!(
            draw(&[], 1, (400, 300)),
            Err(ChartError::NoPanels)
        ));
    }

    #[test]
    fn non_positive_values_are_clamped_and_counted() {
        let mut c = two_series();
        c.series[0].points.push(pt(0.1, 0.0, Some("zero")));
        c.series[1].points.push(pt(-1.0, 0.1, None));
        let img = draw(&[c], 1, (400, 300)).unwrap();
        assert_eq!(img.clamped, 2);
        let only_zero = chart(vec![Series {
            label: "s".into(),
            color: 0,
            marker: Marker::Ring,
            points: vec![pt(1.0, 0.0, None)],
        }]);
        assert!(matches!(
            draw(&[only_zero], 1, (400, 300)),
            Err(ChartError::NoPositive { axis: "y", .. })
        ));
    }

    #[test]
    fn non_finite_value_names_series_and_point() {
        let mut c = two_series();
        c.series[1].points[1].y = f64::NAN;
        match draw(&[c], 1, (400, 300)) {
            Err(ChartError::NonFinite { series, index, .. }) => {
                assert_eq!(series, "max");
                assert_eq!(index, 1);
            }
            other => panic!("expected NonFinite, got {other:?}"),
        }
    }

    #[test]
    fn log_range_spans_data_and_floor() {
        let r = log_range([0.0, 0.01, 1.0].into_iter()).unwrap();
        assert_eq!(r.clamped, 1);
        assert!((r.floor - 0.001).abs() < 1e-15);
        assert!(r.lo < r.floor && r.hi > 1.0);
        assert!((r.lo / 1e-4 - 1.0).abs() < 1e-6 && r.lo <= 1e-4 && r.hi == 10.0);
        assert!(log_range([0.0, -2.0].into_iter()).is_none());
        assert_eq!(tick_label(0.001), "0.001");
        assert_eq!(tick_label(2.5), "2.5");
        assert_eq!(tick_label(1e-5), "1e-5");
    }
}
