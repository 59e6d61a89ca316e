//! `anticipate promote` and `anticipate compare`: trying a new predictor on a running cell.

use anticipate_bus::{now_s, put_raw, Session};
use anticipate_core::config::PipelineConfig;
use anticipate_core::keys::Keys;
use anticipate_core::messages::SceneVariantMsg;
use anyhow::Result;
use tokio::sync::watch;

/// Publishes the forecast variant the robot-facing stages consume (None: the live key).
pub async fn promote(session: &Session, cfg: &PipelineConfig, variant: Option<String>) -> Result<()> {
    let keys = Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    let m = SceneVariantMsg { stamp_s: now_s(), forecast: variant.clone() };
    put_raw(session, &keys.scene("variant"), m.encode(), &SceneVariantMsg::encoding()).await?;
    // The put leaves with the session's next flush; closing at once could lose it.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    eprintln!(
        "promote: robot-facing stages now consume {} (on {})",
        variant.map_or("the live forecast key".to_string(), |v| format!("variant `{v}`")),
        keys.scene("variant")
    );
    Ok(())
}

pub async fn serve_compare(
    session: Session,
    cfg: PipelineConfig,
    window_s: f64,
    every_s: f64,
    stop: watch::Receiver<bool>,
) -> Result<()> {
    anyhow::ensure!(window_s > 0.0 && every_s > 0.0, "--window and --every must be positive");
    let keys = Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    let limits = anticipate_stages::adapter::Limits::from_config(&cfg);
    anticipate_stages::compare::serve_compare(session, keys, limits, window_s, every_s, stop).await?;
    Ok(())
}
