//! What a robot controller would subscribe to: every body's intent and zone occupancy and the
//! site's safety state, printed as the decision it would act on.
//!
//!     cargo run --example robot -- tcp/127.0.0.1:7447 [site] [--deadline SECONDS]
//!
//! Connects as a Zenoh client to a router or to `anticipate up` (which listens on 7447; list
//! both routers of a redundant pair as `tcp/A:7447,tcp/B:7447`). Silence on the safety key for
//! longer than the deadline (default 0.1 s, `safety.deadline_s`) is a stop: a dead safety stage,
//! router or link says nothing, so nothing heard is never "go".

use anticipate_core::config::{ZenohConfig, ZenohMode};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{IntentMsg, OccupancyMsg, SafetyMsg, WireMessage};
use anticipate_core::safety::{SafetyState, SilenceWatch};
use std::time::Duration;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut deadline_s = 0.1;
    if let Some(i) = args.iter().position(|a| a == "--deadline") {
        anyhow::ensure!(i + 1 < args.len(), "--deadline needs a value in seconds");
        deadline_s = args[i + 1].parse().map_err(|e| anyhow::anyhow!("--deadline {}: {e}", args[i + 1]))?;
        args.drain(i..i + 2);
    }
    let mut args = args.into_iter();
    let endpoints: Vec<String> =
        args.next().unwrap_or_else(|| "tcp/127.0.0.1:7447".into()).split(',').map(str::to_string).collect();
    let keys = Keys::new(&args.next().unwrap_or_else(|| "lab".into())).map_err(anyhow::Error::msg)?;
    let z = ZenohConfig::new(ZenohMode::Client, vec![], endpoints);
    let session = anticipate_bus::open(&z).await?;
    let intents = anticipate_bus::subscribe_stream(&session, &keys, Stream::Intent).await?;
    let zones = anticipate_bus::subscribe_stream(&session, &keys, Stream::Occupancy).await?;
    let safety = anticipate_bus::subscribe(&session, &keys.safety()).await?;
    let mut watch = SilenceWatch::new(deadline_s);
    let mut acting: Option<(SafetyState, bool)> = None;
    // Checked at a quarter of the deadline, so silence is noticed within 1.25 deadlines.
    let mut check = tokio::time::interval(Duration::from_secs_f64(deadline_s / 4.0));
    loop {
        tokio::select! {
            _ = check.tick() => {
                let (state, _, silent) = watch.decide(anticipate_bus::now_s());
                if let Some(t) = silent {
                    if acting != Some((state, true)) {
                        let t = if t.is_finite() { format!("{t:.2} s") } else { "ever".into() };
                        println!("safety: Stop, speed scale 0.00 (no safety message for {t}: silence is stop)");
                        acting = Some((state, true));
                    }
                }
            }
            s = intents.recv_async() => {
                let payload = s?.payload().to_bytes().into_owned();
                match IntentMsg::decode(&payload) {
                    Ok(i) if i.stale_input_age_s.is_some() => {
                        println!("{}/{}: intent stale ({:.2} s without a forecast), do not rely on it", i.sensor, i.body, i.stale_input_age_s.unwrap_or_default());
                    }
                    Ok(i) => {
                        let age = anticipate_bus::now_s() - i.stamp_s;
                        match (&i.top, i.confident_since_s) {
                            (Some(t), Some(_)) => println!("{}/{}: reaching for {} (p {:.2}), prepare hand-over there [{age:.3} s old]", i.sensor, i.body, t.id, t.probability),
                            (Some(t), None) => println!("{}/{}: maybe {} (p {:.2}), keep watching", i.sensor, i.body, t.id, t.probability),
                            (None, _) => println!("{}/{}: no targets declared", i.sensor, i.body),
                        }
                    }
                    Err(e) => eprintln!("intent not understood: {e}"),
                }
            }
            s = safety.recv_async() => {
                let payload = s?.payload().to_bytes().into_owned();
                match SafetyMsg::decode(&payload) {
                    // Act on every message; print when the decision changes.
                    Ok(m) => {
                        watch.on_message(anticipate_bus::now_s(), m.state, m.speed_scale);
                        if acting != Some((m.state, false)) {
                            println!("safety: {:?}, speed scale {:.2} ({})", m.state, m.speed_scale, m.reason);
                            acting = Some((m.state, false));
                        }
                    }
                    Err(e) => eprintln!("safety not understood: {e}"),
                }
            }
            s = zones.recv_async() => {
                let payload = s?.payload().to_bytes().into_owned();
                match OccupancyMsg::decode(&payload) {
                    Ok(o) => {
                        for z in o.zones.iter().filter(|z| z.probability > 0.5) {
                            println!("{}/{}: zone {} likely entered (p {:.2}) in {}", o.sensor, o.body, z.id, z.probability,
                                z.earliest_entry_s.map_or("the horizon".into(), |t| format!("{t:.2} s")));
                        }
                    }
                    Err(e) => eprintln!("occupancy not understood: {e}"),
                }
            }
        }
    }
}
