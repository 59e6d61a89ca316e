//! `anticipate render`: one moment of an MCAP recording (ours: `record` or `replay`) as a
//! picture, with the scene (targets, zones, robot, sensors) from the configuration.

use anticipate_core::config::PipelineConfig;
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{ForecastMsg, IntentMsg, OccupancyMsg, SkeletonMsg, WireMessage};
use anticipate_core::skeleton::skeleton_from_arrays;
use anticipate_eval::scene::{BodyView, Moment, TargetView, ZoneView};
use anyhow::{bail, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// Latest of each kind of message per body, up to the moment.
#[derive(Default)]
struct Latest {
    skeleton: Option<SkeletonMsg>,
    forecast: Option<ForecastMsg>,
    intent: Option<IntentMsg>,
    occupancy: Option<OccupancyMsg>,
}

/// Decodes one message into its body's latest; false if it does not decode.
fn keep<M: WireMessage>(bodies: &mut BTreeMap<String, Latest>, data: &[u8], set: impl FnOnce(&mut Latest, M)) -> bool {
    let Ok(m) = M::decode(data) else { return false };
    let src = m.source();
    set(bodies.entry(format!("{}/{}", src.sensor, src.body)).or_default(), m);
    true
}

/// Whether a recorded message is on a `…/forecast_mean` key of the site.
fn is_mean_ahead(keys: &Keys, m: &anticipate_record::Recorded) -> bool {
    keys.parse(m.key.as_deref().unwrap_or(&m.topic)).is_ok_and(|(_, s)| s == Stream::ForecastMean)
}

/// A body whose last skeleton is older than this at the moment is out of view.
const IN_VIEW_S: f64 = 0.5;

pub fn render(cfg: &PipelineConfig, file: &Path, at_s: f64, out: &Path) -> Result<()> {
    let msgs = anticipate_record::read(file)?;
    let (Some(first), Some(last)) = (msgs.first(), msgs.last()) else { bail!("{}: no messages", file.display()) };
    let length_s = (last.log_time_ns - first.log_time_ns) as f64 * 1e-9;
    if !(0.0..=length_s).contains(&at_s) {
        bail!("--at {at_s}: {} spans 0 to {length_s:.2} s", file.display());
    }
    let moment_ns = first.log_time_ns + (at_s * 1e9) as u64;
    let mut bodies: BTreeMap<String, Latest> = BTreeMap::new();
    let keys = Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    let mut bad = 0usize;
    for m in msgs.iter().take_while(|m| m.log_time_ns <= moment_ns) {
        let schema = m.schema.as_deref().unwrap_or(&m.message_encoding);
        let ok = match schema {
            "anticipate/skeleton/v1" => keep(&mut bodies, &m.data, |l, s| l.skeleton = Some(s)),
            "anticipate/intent/v1" => keep(&mut bodies, &m.data, |l, i| l.intent = Some(i)),
            "anticipate/occupancy/v1" => keep(&mut bodies, &m.data, |l, o| l.occupancy = Some(o)),
            // The sampled forecast, not the mean sent ahead of it (same encoding, no samples).
            _ if m.message_encoding == ForecastMsg::encoding() && !is_mean_ahead(&keys, m) => {
                keep(&mut bodies, &m.data, |l, f| l.forecast = Some(f))
            }
            _ => true,
        };
        bad += usize::from(!ok);
    }
    if bad > 0 {
        tracing::warn!("{}: {bad} messages did not decode and are left out of the picture", file.display());
    }
    let now_s = |l: &Latest| l.skeleton.as_ref().map(|s| s.stamp_s);
    let newest_s = bodies.values().filter_map(now_s).fold(f64::NEG_INFINITY, f64::max);
    let mut views = Vec::new();
    let mut target_p: BTreeMap<String, f64> = BTreeMap::new();
    let mut zone_p: BTreeMap<String, f64> = BTreeMap::new();
    for (name, l) in &bodies {
        let Some(s) = l.skeleton.as_ref().filter(|s| newest_s - s.stamp_s <= IN_VIEW_S) else { continue };
        let Some(sensor) = cfg.sensors.get(&s.sensor) else {
            bail!(
                "{}: body {name} was seen by sensor `{}`, which the configuration has no sensors.{} for",
                file.display(),
                s.sensor,
                s.sensor
            );
        };
        let world_from_sensor = sensor.world_from_sensor.to_rigid();
        let observed_m = world_from_sensor.apply_skeleton(&skeleton_from_arrays(&s.joints_m));
        // Only a forecast of the current window is drawn: an old one would show a future past.
        let f = l.forecast.as_ref().filter(|f| s.stamp_s - f.stamp_s <= IN_VIEW_S);
        if let Some(f) = f {
            if let Some(i) = l.intent.as_ref().filter(|i| i.seq == f.seq && i.stale_input_age_s.is_none()) {
                for t in &i.targets {
                    let e = target_p.entry(t.id.clone()).or_insert(0.0);
                    *e = e.max(t.probability);
                }
            }
            if let Some(o) = l.occupancy.as_ref().filter(|o| o.seq == f.seq && o.stale_input_age_s.is_none()) {
                for z in &o.zones {
                    let e = zone_p.entry(z.id.clone()).or_insert(0.0);
                    *e = e.max(z.probability);
                }
            }
        }
        views.push(BodyView {
            name: name.clone(),
            observed_m,
            mean_m: f.map(|f| f.path_m(None)).unwrap_or_default(),
            samples_m: f.map(|f| (0..f.samples_m.len()).map(|k| f.path_m(Some(k))).collect()).unwrap_or_default(),
            forecast_lag_s: f.map(|f| s.stamp_s - f.stamp_s),
        });
    }
    if views.is_empty() {
        bail!("{}: nobody in view at {at_s} s (no skeleton within {IN_VIEW_S} s before it)", file.display());
    }
    let horizon_s = cfg.predict.future_frames as f64 / cfg.predict.rate_hz;
    let moment = Moment {
        title: format!(
            "{} at {at_s:.2} s: {} in view, futures over {horizon_s:.2} s",
            file.file_name().map_or("recording".into(), |n| n.to_string_lossy()),
            views.len()
        ),
        bodies: views,
        targets: cfg
            .targets
            .iter()
            .map(|t| TargetView {
                id: t.id.clone(),
                position_world_m: t.position_world_m,
                probability: target_p.get(&t.id).copied(),
            })
            .collect(),
        zones: cfg
            .zones
            .iter()
            .map(|z| ZoneView { zone: z.clone(), probability: zone_p.get(z.id()).copied() })
            .collect(),
        robot: cfg.safety.robot.clone(),
    };
    let stem = out.with_extension("");
    anticipate_eval::scene::render(&stem, &moment)?;
    eprintln!("wrote {} and {}", stem.with_extension("png").display(), stem.with_extension("svg").display());
    Ok(())
}
