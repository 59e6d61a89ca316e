//! One readable line a second: bodies, each body's top target and its probability, zone states.

use anticipate_bus::{now_s, subscribe_stream, Received, Session};
use anticipate_core::config::PipelineConfig;
use anticipate_core::keys::{Keys, Source, Stream};
use anticipate_core::messages::{ForecastMsg, IntentMsg, OccupancyMsg, SafetyMsg, WireMessage};
use anticipate_core::safety::SilenceWatch;
use anyhow::Result;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::{Duration, Instant};
use tokio::sync::watch;

#[derive(Default)]
struct Latest {
    intent: Option<IntentMsg>,
    occupancy: Option<OccupancyMsg>,
}

fn line(elapsed_s: f64, bodies: &BTreeMap<Source, Latest>, now: f64, bad: u64) -> String {
    let mut s = format!("[{elapsed_s:6.1} s] {} bod{}", bodies.len(), if bodies.len() == 1 { "y" } else { "ies" });
    for (src, l) in bodies {
        let _ = write!(s, " | {}/{}", src.sensor, src.body);
        match l.intent.as_ref().and_then(|i| i.top.as_ref().map(|t| (i, t))) {
            Some((i, t)) => {
                let _ = write!(s, " → {} {:.2}", t.id, t.probability);
                if let Some(since) = i.confident_since_s {
                    let _ = write!(s, " (confident {:.1} s)", (now - since).max(0.0));
                }
            }
            None => s.push_str(" → (no intent yet)"),
        }
        if let Some(o) = &l.occupancy {
            for z in &o.zones {
                let _ = write!(s, " · {} {:.2}", z.id, z.probability);
                if let Some(t) = z.earliest_entry_s {
                    let _ = write!(s, " in {t:.2} s");
                }
            }
        }
        let age = l.intent.as_ref().map_or(f64::INFINITY, |i| now - i.stamp_s);
        if age > 1.0 {
            let _ = write!(
                s,
                " [no fresh intent for {}]",
                if age.is_finite() { format!("{age:.1} s") } else { "ever".into() }
            );
        }
    }
    if bad > 0 {
        let _ = write!(s, " | {bad} undecodable");
    }
    s
}

pub async fn print_status(session: Session, cfg: PipelineConfig, mut stop: watch::Receiver<bool>) -> Result<()> {
    let keys = Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    let intents = subscribe_stream(&session, &keys, Stream::Intent).await?;
    let zones = subscribe_stream(&session, &keys, Stream::Occupancy).await?;
    let safety = anticipate_bus::subscribe(&session, &keys.safety()).await?;
    // What a controller would do: the latest decision, or a stop when the key is silent.
    let mut robot = SilenceWatch::new(cfg.safety.deadline_s);
    let mut bodies: BTreeMap<Source, Latest> = BTreeMap::new();
    let mut bad = 0u64;
    let start = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.tick().await;
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = tick.tick() => {
                let mut l = line(start.elapsed().as_secs_f64(), &bodies, now_s(), bad);
                let _ = match robot.decide(now_s()) {
                    (state, scale, None) => write!(l, " | robot: {state:?} ×{scale:.2}"),
                    (state, _, Some(t)) if t.is_finite() => write!(l, " | robot: {state:?} (safety key silent {t:.2} s)"),
                    (state, _, Some(_)) => write!(l, " | robot: {state:?} (no safety message yet)"),
                };
                println!("{l}");
            }
            r = safety.recv_async() => {
                let Ok(s) = r else { break };
                match SafetyMsg::decode(&Received::from(s).payload) {
                    Ok(m) => robot.on_message(now_s(), m.state, m.speed_scale),
                    Err(_) => bad += 1,
                }
            }
            r = intents.recv_async() => {
                let Ok(s) = r else { break };
                match IntentMsg::decode(&Received::from(s).payload) {
                    Ok(m) => { let src = m.source(); bodies.entry(src).or_default().intent = Some(m) }
                    Err(_) => bad += 1,
                }
            }
            r = zones.recv_async() => {
                let Ok(s) = r else { break };
                match OccupancyMsg::decode(&Received::from(s).payload) {
                    Ok(m) => { let src = m.source(); bodies.entry(src).or_default().occupancy = Some(m) }
                    Err(_) => bad += 1,
                }
            }
        }
    }
    Ok(())
}

/// Prints `count` messages of a stream: JSON as received, forecasts as a JSON summary.
pub async fn inspect(session: &Session, cfg: &PipelineConfig, stream: &str, count: usize) -> Result<()> {
    let keys = Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    let key = match stream {
        "health" => keys.all_health(),
        "safety" => keys.safety(),
        s => keys.all(Stream::from_name(s).ok_or_else(|| {
            anyhow::anyhow!("unknown stream `{s}` (skeleton, pose, forecast, forecast_mean, intent, occupancy, voxels, health, safety)")
        })?),
    };
    let sub = anticipate_bus::subscribe(session, &key).await?;
    for _ in 0..count {
        let r = Received::from(sub.recv_async().await?);
        if stream == "forecast" || stream == "forecast_mean" {
            match ForecastMsg::decode(&r.payload) {
                Ok(f) => println!(
                    "{}",
                    serde_json::json!({
                        "key": r.key, "encoding": r.encoding, "bytes": r.payload.len(),
                        "stamp_s": f.stamp_s, "seq": f.seq, "source_t_s": f.source_t_s, "sensor": f.sensor,
                        "body": f.body, "frame": f.frame, "method": f.method, "dt_s": f.dt_s, "frames": f.frames,
                        "samples": f.samples_m.len(), "r_hand_first_m": f.mean_at(0, 7),
                        "r_hand_last_m": f.mean_at(f.frames - 1, 7), "r_hand_last_var_m2": f.variance_at(f.frames - 1, 7),
                    })
                ),
                Err(e) => println!("{}: {e}", r.key),
            }
        } else {
            println!("{} [{}] {}", r.key, r.encoding, String::from_utf8_lossy(&r.payload));
        }
    }
    Ok(())
}
