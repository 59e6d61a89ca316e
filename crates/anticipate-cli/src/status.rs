//! One readable line a second: bodies, each body's top target and its probability, zone states.

use anticipate_bus::{now_s, subscribe_stream, Received, Session};
use anticipate_core::config::PipelineConfig;
use anticipate_core::keys::{Keys, Source, Stream};
use anticipate_core::messages::{IntentMsg, OccupancyMsg, WireMessage};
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
    let mut bodies: BTreeMap<Source, Latest> = BTreeMap::new();
    let mut bad = 0u64;
    let start = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.tick().await;
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = tick.tick() => println!("{}", line(start.elapsed().as_secs_f64(), &bodies, now_s(), bad)),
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
