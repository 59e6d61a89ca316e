//! One moment of the pipeline as a picture (`anticipate render`): top and side views of the
//! world frame with each body's observed skeleton, its mean future (the skeleton at the horizon
//! and both hands' paths), a few sampled futures of the hands, the reaching targets sized by
//! their probability, the zones coloured by the probability of an intrusion, and the robot.

use crate::plot::{err, fonts, png_and_svg, PlotError};
use anticipate_core::config::ZoneConfig;
use anticipate_core::safety::{Capsule, BONES};
use anticipate_core::skeleton::{Joint, Skeleton};
use plotters::prelude::*;
use std::path::Path;

/// What one body shows at the moment, in the world frame.
#[derive(Debug, Clone)]
pub struct BodyView {
    pub name: String,
    pub observed_m: Skeleton,
    /// The mean forecast, frame by frame (empty: none fresh).
    pub mean_m: Vec<Skeleton>,
    pub samples_m: Vec<Vec<Skeleton>>,
    /// Seconds the forecast is older than the skeleton drawn (how current the future is).
    pub forecast_lag_s: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct TargetView {
    pub id: String,
    pub position_world_m: [f64; 3],
    /// Posterior of the body that holds the highest, if an intent was seen.
    pub probability: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct ZoneView {
    pub zone: ZoneConfig,
    /// Highest intrusion probability over the bodies, if an occupancy was seen.
    pub probability: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct Moment {
    pub title: String,
    pub bodies: Vec<BodyView>,
    pub targets: Vec<TargetView>,
    pub zones: Vec<ZoneView>,
    pub robot: Vec<Capsule>,
}

/// Sampled futures drawn per body.
const SAMPLES_DRAWN: usize = 5;

#[derive(Clone, Copy)]
enum View {
    /// Looking down: x right, y up.
    Top,
    /// Looking along +y: x right, z up.
    Side,
}

impl View {
    fn project(self, p: [f64; 3]) -> (f64, f64) {
        match self {
            View::Top => (p[0], p[1]),
            View::Side => (p[0], p[2]),
        }
    }
    fn axes(self) -> (&'static str, &'static str) {
        match self {
            View::Top => ("x (m, world)", "y (m, world)"),
            View::Side => ("x (m, world)", "z (m, world)"),
        }
    }
    fn name(self) -> &'static str {
        match self {
            View::Top => "top view",
            View::Side => "side view",
        }
    }
}

fn arr(p: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// Green (0) to red (1), as the ROS 2 output colours zones.
fn heat(p: f64) -> RGBColor {
    let p = p.clamp(0.0, 1.0);
    RGBColor((255.0 * p) as u8, (200.0 * (1.0 - p)) as u8, 40)
}

fn circle(c: (f64, f64), r: f64) -> Vec<(f64, f64)> {
    (0..=48).map(|k| k as f64 / 48.0 * std::f64::consts::TAU).map(|a| (c.0 + r * a.cos(), c.1 + r * a.sin())).collect()
}

/// A zone's outline in a view.
fn outline(z: &ZoneConfig, view: View) -> Vec<(f64, f64)> {
    let rect = |a: (f64, f64), b: (f64, f64)| vec![(a.0, a.1), (b.0, a.1), (b.0, b.1), (a.0, b.1), (a.0, a.1)];
    match (z, view) {
        (ZoneConfig::Box { min_world_m, max_world_m, .. }, v) => rect(v.project(*min_world_m), v.project(*max_world_m)),
        (ZoneConfig::Cylinder { center_world_m: c, radius_m, .. }, View::Top) => circle((c[0], c[1]), *radius_m),
        (ZoneConfig::Cylinder { center_world_m: c, radius_m: r, z_min_m, z_max_m, .. }, View::Side) => {
            rect((c[0] - r, *z_min_m), (c[0] + r, *z_max_m))
        }
        (ZoneConfig::Sphere { center_world_m, radius_m, .. }, v) => circle(v.project(*center_world_m), *radius_m),
    }
}

fn bounds(m: &Moment, view: View) -> ((f64, f64), (f64, f64)) {
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for b in &m.bodies {
        pts.extend(b.observed_m.iter().map(|p| view.project(arr(p))));
        pts.extend(b.mean_m.iter().flat_map(|s| s.iter().map(|p| view.project(arr(p)))));
    }
    pts.extend(m.targets.iter().map(|t| view.project(t.position_world_m)));
    pts.extend(m.zones.iter().flat_map(|z| outline(&z.zone, view)));
    pts.extend(m.robot.iter().flat_map(|c| [view.project(c.a_world_m), view.project(c.b_world_m)]));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in pts.into_iter().filter(|(x, y)| x.is_finite() && y.is_finite()) {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return ((-1.0, 1.0), (-1.0, 1.0));
    }
    let pad = 0.15;
    ((x0 - pad, x1 + pad), (y0 - pad, y1 + pad))
}

const PANEL: (u32, u32) = (640, 640);

/// Draws the moment into `<stem>.png` and `<stem>.svg`.
pub fn render(stem: &Path, m: &Moment) -> Result<(), PlotError> {
    fonts();
    png_and_svg!(stem, (PANEL.0 * 2, PANEL.1 + 90), |root| draw(root, m))
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    m: &Moment,
) -> Result<(), Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled(&m.title, ("sans-serif", 22).into_font())?;
    let (panels, key) = root.split_vertically(PANEL.1);
    let areas = panels.split_evenly((1, 2));
    for (area, view) in areas.iter().zip([View::Top, View::Side]) {
        let ((x0, x1), (y0, y1)) = bounds(m, view);
        // Equal scale on both axes: distances read the same in every direction.
        let span = (x1 - x0).max(y1 - y0);
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let mut chart = ChartBuilder::on(area)
            .caption(view.name(), ("sans-serif", 16).into_font())
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(cx - span / 2.0..cx + span / 2.0, cy - span / 2.0..cy + span / 2.0)?;
        let (xl, yl) = view.axes();
        chart.configure_mesh().x_desc(xl).y_desc(yl).label_style(("sans-serif", 12).into_font()).draw()?;
        for z in &m.zones {
            let pts = outline(&z.zone, view);
            let c = z.probability.map_or(RGBColor(150, 150, 150), heat);
            chart.draw_series(std::iter::once(Polygon::new(pts.clone(), c.mix(0.18).filled())))?;
            chart.draw_series(std::iter::once(PathElement::new(pts.clone(), c.stroke_width(2))))?;
            let label = match z.probability {
                Some(p) => format!("{} {:.0} %", z.zone.id(), 100.0 * p),
                None => z.zone.id().to_string(),
            };
            let top_left = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p.0), a.1.max(p.1)));
            chart.draw_series(std::iter::once(Text::new(label, top_left, ("sans-serif", 12).into_font().color(&c))))?;
        }
        for c in &m.robot {
            let seg = vec![view.project(c.a_world_m), view.project(c.b_world_m)];
            chart.draw_series(std::iter::once(PathElement::new(seg, RGBColor(90, 90, 90).stroke_width(10))))?;
        }
        for t in &m.targets {
            let p = view.project(t.position_world_m);
            let prob = t.probability.unwrap_or(0.0);
            let style = RGBColor(200, 30, 30).mix(0.25 + 0.75 * prob);
            chart.draw_series(std::iter::once(Circle::new(p, 4 + (18.0 * prob) as i32, style.filled())))?;
            let label = match t.probability {
                Some(q) => format!("{} {:.0} %", t.id, 100.0 * q),
                None => t.id.clone(),
            };
            chart.draw_series(std::iter::once(Text::new(label, (p.0 + 0.03, p.1 + 0.03), ("sans-serif", 13))))?;
        }
        for b in &m.bodies {
            let bones = |s: &Skeleton| -> Vec<Vec<(f64, f64)>> {
                BONES
                    .iter()
                    .map(|(a, c)| vec![view.project(arr(&s[a.index()])), view.project(arr(&s[c.index()]))])
                    .collect()
            };
            for s in b.samples_m.iter().take(SAMPLES_DRAWN) {
                for j in [Joint::RHand, Joint::LHand] {
                    let path: Vec<_> = s.iter().map(|f| view.project(arr(&f[j.index()]))).collect();
                    chart.draw_series(std::iter::once(PathElement::new(path, RGBColor(31, 119, 180).mix(0.3))))?;
                }
            }
            if let Some(end) = b.mean_m.last() {
                for j in [Joint::RHand, Joint::LHand] {
                    let path: Vec<_> = b.mean_m.iter().map(|f| view.project(arr(&f[j.index()]))).collect();
                    chart
                        .draw_series(std::iter::once(PathElement::new(path, RGBColor(31, 119, 180).stroke_width(3))))?;
                }
                chart.draw_series(
                    bones(end)
                        .into_iter()
                        .map(|seg| PathElement::new(seg, RGBColor(31, 119, 180).mix(0.8).stroke_width(2))),
                )?;
            }
            chart.draw_series(
                bones(&b.observed_m).into_iter().map(|seg| PathElement::new(seg, BLACK.stroke_width(3))),
            )?;
            let head = view.project(arr(&b.observed_m[Joint::Neck.index()]));
            chart.draw_series(std::iter::once(Text::new(
                b.name.clone(),
                (head.0, head.1 + 0.12),
                ("sans-serif", 13),
            )))?;
        }
    }
    let lines = [
        "black: observed skeleton · blue: mean forecast at the horizon and both hands' mean paths · faint blue: sampled futures of the hands",
        "red dots: reaching targets, larger with their probability · zones: green to red with the probability of an intrusion · grey bar: robot",
    ];
    for (i, l) in lines.iter().enumerate() {
        key.draw(&Text::new(*l, (16, 10 + 24 * i as i32), ("sans-serif", 14).into_font()))?;
    }
    root.present()?;
    Ok(())
}
