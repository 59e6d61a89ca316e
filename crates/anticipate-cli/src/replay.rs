//! `anticipate replay`: a recording through the pipeline in lockstep, into an MCAP file.

use crate::progress::Progress;
use anticipate_core::config::PipelineConfig;
use anticipate_stages::capture::CaptureStage;
use anticipate_stages::lockstep::Lockstep;
use anyhow::{Context, Result};
use std::path::Path;

pub fn replay(cfg: &PipelineConfig, out: &Path) -> Result<()> {
    let rec = crate::source::load(&cfg.capture.source)?;
    let mut capture =
        CaptureStage::new(&rec, &cfg.capture.sensor, cfg.capture.rate_hz, false).map_err(anyhow::Error::msg)?;
    let mut pipeline = Lockstep::from_config(cfg).map_err(anyhow::Error::msg)?;
    let mut recorder = anticipate_record::Recorder::create(out)?;
    // Stamps come from the source clock, never the wall clock: the output depends on the input
    // alone. A recording's own clock starts at its first frame.
    let t0_s = rec.tracks.iter().filter_map(|t| t.t_s.first().copied()).fold(f64::INFINITY, f64::min);
    let t0_s = if t0_s.is_finite() { t0_s } else { 0.0 };
    let (period_s, total) = (capture.period_s(), capture.length() as usize);
    let mut bar = Progress::new("replaying");
    let mut tick = 0usize;
    while let Some(skeletons) = capture.step(t0_s + tick as f64 * period_s) {
        for s in skeletons {
            for m in pipeline.push(s) {
                recorder.record(&m.key, &m.encoding, &m.payload, (m.stamp_s * 1e9).round().max(0.0) as u64)?;
            }
        }
        tick += 1;
        bar.update(tick, total);
    }
    bar.finish();
    let (messages, bytes) = (recorder.messages, recorder.bytes);
    recorder.finish().with_context(|| format!("finishing {}", out.display()))?;
    eprintln!(
        "wrote {} ({tick} frames of {} bodies through {}: {messages} messages, {:.1} MB)",
        out.display(),
        capture.bodies().len(),
        Lockstep::STAGES.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(" → "),
        bytes as f64 / 1e6
    );
    for (stage, (n, why)) in &pipeline.rejected {
        eprintln!("warning: {stage} refused {n} inputs (last: {why})");
    }
    Ok(())
}
