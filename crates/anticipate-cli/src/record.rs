//! `anticipate record`: keys of the bus into an MCAP file, with a progress line.

use crate::progress::Progress;
use anticipate_bus::{now_s, Session};
use anticipate_core::config::PipelineConfig;
use anticipate_core::keys::Keys;
use anyhow::{Context, Result};
use std::path::Path;
use std::time::{Duration, Instant};

pub async fn record(
    session: &Session,
    cfg: &PipelineConfig,
    out: &Path,
    keys: Vec<String>,
    duration_s: Option<f64>,
) -> Result<()> {
    Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    // `**` does not cover verbatim `@` chunks: health and liveliness are left out by default.
    let keys = if keys.is_empty() { vec![format!("anticipate/{}/**", cfg.site), "0/**".to_string()] } else { keys };
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut rec = anticipate_record::Recorder::create(out)?;
    let (tx, rx) = flume::bounded::<anticipate_bus::Received>(anticipate_bus::QUEUE * 8);
    let mut subs = Vec::new();
    for key in &keys {
        let (tx, dropped) = (tx.clone(), dropped.clone());
        let sub = session
            .declare_subscriber(key.clone())
            .callback(move |s| {
                // A full queue is a recorder that cannot keep up: counted, and said at the end.
                if tx.try_send(anticipate_bus::Received::from(s)).is_err() {
                    dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to `{key}`: {e}"))?;
        subs.push(sub);
    }
    drop(tx);
    eprintln!("recording {} to {}", keys.join(", "), out.display());
    let started = Instant::now();
    let mut bar = Progress::new("recording");
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let stop = async {
        match duration_s {
            Some(d) => tokio::time::sleep(Duration::from_secs_f64(d)).await,
            None => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    };
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            _ = tick.tick() => bar.message(&format!(
                "{} messages, {:.1} MB, {:.0} s, {} dropped",
                rec.messages,
                rec.bytes as f64 / 1e6,
                started.elapsed().as_secs_f64(),
                dropped.load(std::sync::atomic::Ordering::Relaxed)
            )),
            r = rx.recv_async() => {
                let Ok(m) = r else { break };
                rec.record(&m.key, &m.encoding, &m.payload, (now_s() * 1e9) as u64)?;
            }
        }
    }
    drop(subs);
    while let Ok(m) = rx.try_recv() {
        rec.record(&m.key, &m.encoding, &m.payload, (now_s() * 1e9) as u64)?;
    }
    bar.finish();
    let (n, bytes) = (rec.messages, rec.bytes);
    rec.finish().with_context(|| format!("finishing {}", out.display()))?;
    let dropped = dropped.load(std::sync::atomic::Ordering::Relaxed);
    eprintln!(
        "wrote {} ({n} messages, {:.1} MB, {dropped} dropped by a full queue)",
        out.display(),
        bytes as f64 / 1e6
    );
    Ok(())
}
