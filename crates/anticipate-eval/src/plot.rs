//! Line charts with optional bands, as PNG and SVG, with an embedded font (DejaVu Sans), so
//! plots render the same on a machine without fonts.

use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

#[derive(Debug, thiserror::Error)]
#[error("plotting {path}: {reason}")]
pub struct PlotError {
    pub path: String,
    pub reason: String,
}

#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Shaded band (low, high) around the line.
    pub band: Option<(Vec<f64>, Vec<f64>)>,
    pub color: usize,
    pub dashed: bool,
}

#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

pub fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

pub(crate) fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

pub(crate) fn err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError { path: path.display().to_string(), reason: e.to_string() }
}

/// Draws the same picture into `<stem>.png` and `<stem>.svg`.
macro_rules! png_and_svg {
    ($stem:expr, $size:expr, |$root:ident| $draw:expr) => {{
        let png = $stem.with_extension("png");
        {
            let $root = BitMapBackend::new(&png, $size).into_drawing_area();
            $draw.map_err(|e| err(&png, e))?;
        }
        let svg = $stem.with_extension("svg");
        let $root = SVGBackend::new(&svg, $size).into_drawing_area();
        $draw.map_err(|e| err(&svg, e))?;
        Ok(())
    }};
}
pub(crate) use png_and_svg;

type Chart2d<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

/// The legend box every chart here uses.
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart2d<'a, DB>,
    at: SeriesLabelPosition,
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(at)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 13).into_font())
        .draw()?;
    Ok(())
}

/// Draws the panels on a grid of `cols` columns into `<stem>.png` and `<stem>.svg`.
pub fn line_panels(stem: &Path, title: &str, panels: &[Panel], cols: usize) -> Result<(), PlotError> {
    fonts();
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols);
    let size = (520 * cols as u32, 380 * rows as u32 + 50);
    png_and_svg!(stem, size, |root| draw(root, title, panels, rows, cols))
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    panels: &[Panel],
    rows: usize,
    cols: usize,
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 24).into_font())?;
    let areas = root.split_evenly((rows, cols));
    for (panel, area) in panels.iter().zip(areas) {
        let xs = panel.series.iter().flat_map(|s| s.x.iter().copied());
        let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        let ys = panel
            .series
            .iter()
            .flat_map(|s| s.y.iter().copied().chain(s.band.iter().flat_map(|(lo, hi)| lo.iter().chain(hi).copied())));
        let (y0, y1) =
            ys.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        let (x0, x1) = if x0 < x1 { (x0, x1) } else { (0.0, 1.0) };
        let (y0, y1) = if y0 < y1 { (y0.min(0.0), y1 * 1.05) } else { (0.0, 1.0) };
        let mut chart = ChartBuilder::on(&area)
            .caption(&panel.title, ("sans-serif", 18).into_font())
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(&panel.x_label)
            .y_desc(&panel.y_label)
            .label_style(("sans-serif", 13).into_font())
            .draw()?;
        for s in &panel.series {
            let c = color(s.color);
            if let Some((lo, hi)) = &s.band {
                let poly: Vec<(f64, f64)> =
                    s.x.iter()
                        .zip(hi)
                        .map(|(x, y)| (*x, *y))
                        .chain(s.x.iter().zip(lo).rev().map(|(x, y)| (*x, *y)))
                        .collect();
                chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18).filled())))?;
            }
            let pts: Vec<(f64, f64)> = s.x.iter().zip(&s.y).map(|(x, y)| (*x, *y)).collect();
            let style = ShapeStyle { color: c.to_rgba(), filled: false, stroke_width: 2 };
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(pts, 6, 4, style))?
            } else {
                chart.draw_series(LineSeries::new(pts, style))?
            };
            drawn.label(&s.name).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    }
    root.present()?;
    Ok(())
}

/// Points by group, one colour each, into `<stem>.png` and `<stem>.svg`.
pub fn scatter(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    groups: &[(String, Vec<(f64, f64)>)],
) -> Result<(), PlotError> {
    fonts();
    png_and_svg!(stem, (900, 700), |root| draw_scatter(root, title, x_label, y_label, groups))
}

fn bounds(pts: impl Iterator<Item = (f64, f64)>) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let pad = |a: f64, b: f64| if a < b { ((a - 0.05 * (b - a)), (b + 0.05 * (b - a))) } else { (a - 1.0, a + 1.0) };
    (pad(x0, x1), pad(y0, y1))
}

fn draw_scatter<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    groups: &[(String, Vec<(f64, f64)>)],
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let ((x0, x1), (y0, y1)) = bounds(groups.iter().flat_map(|g| g.1.iter().copied()));
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22).into_font())
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 13).into_font()).draw()?;
    for (i, (name, pts)) in groups.iter().enumerate() {
        let c = color(i);
        chart
            .draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.mix(0.6).filled())))?
            .label(name)
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, c.filled()));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()?;
    Ok(())
}

/// Stick figures: each figure a list of segments (2-D), drawn in its group's colour and alpha.
pub struct Figure {
    pub segments: Vec<((f64, f64), (f64, f64))>,
    pub color: usize,
    pub alpha: f64,
}

pub fn figures(
    stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    figs: &[Figure],
    legend: &[(String, usize)],
) -> Result<(), PlotError> {
    fonts();
    png_and_svg!(stem, (1100, 650), |root| draw_figures(root, title, x_label, y_label, figs, legend))
}

fn draw_figures<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    figs: &[Figure],
    keys: &[(String, usize)],
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let ((x0, x1), (y0, y1)) = bounds(figs.iter().flat_map(|f| f.segments.iter().flat_map(|(a, b)| [*a, *b])));
    // Equal scale on both axes: a skeleton keeps its proportions.
    let span = (x1 - x0).max((y1 - y0) * 1100.0 / 650.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (x0, x1) = (cx - span / 2.0, cx + span / 2.0);
    let h = span * 650.0 / 1100.0;
    let (y0, y1) = (cy - h / 2.0, cy + h / 2.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22).into_font())
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 13).into_font()).draw()?;
    for f in figs {
        let c = color(f.color).mix(f.alpha);
        chart.draw_series(f.segments.iter().map(|(a, b)| PathElement::new(vec![*a, *b], c.stroke_width(2))))?;
    }
    for (name, ci) in keys {
        let c = color(*ci);
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3)));
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present()?;
    Ok(())
}
