//! What a robot controller would subscribe to: every body's intent and zone occupancy and the
//! site's safety state, printed as the decision it would act on.
//!
//!     cargo run --example robot -- tcp/127.0.0.1:7447 [site]
//!
//! Connects as a Zenoh client to a router or to `anticipate up` (which listens on 7447).

use anticipate_core::config::{ZenohConfig, ZenohMode};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{IntentMsg, OccupancyMsg, SafetyMsg, WireMessage};

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let endpoint = args.next().unwrap_or_else(|| "tcp/127.0.0.1:7447".into());
    let keys = Keys::new(&args.next().unwrap_or_else(|| "lab".into())).map_err(anyhow::Error::msg)?;
    let z = ZenohConfig { mode: ZenohMode::Client, listen: vec![], connect: vec![endpoint], multicast_scouting: false };
    let session = anticipate_bus::open(&z).await?;
    let intents = anticipate_bus::subscribe_stream(&session, &keys, Stream::Intent).await?;
    let zones = anticipate_bus::subscribe_stream(&session, &keys, Stream::Occupancy).await?;
    let safety = anticipate_bus::subscribe(&session, &keys.safety()).await?;
    let mut last_state = None;
    loop {
        tokio::select! {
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
                    Ok(m) if last_state != Some(m.state) => {
                        println!("safety: {:?}, speed scale {:.2} ({})", m.state, m.speed_scale, m.reason);
                        last_state = Some(m.state);
                    }
                    Ok(_) => {}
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
