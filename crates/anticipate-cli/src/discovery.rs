//! `anticipate status`: the running pipeline from the stages' own answers on `@stages`, and
//! whether their message versions fit.

use anticipate_bus::Session;
use anticipate_core::config::PipelineConfig;
use anticipate_core::keys::Keys;
use anticipate_core::messages::StageInfoMsg;
use anyhow::Result;
use std::collections::BTreeSet;
use std::time::Duration;

/// Every (reader, writer) pair of one schema whose versions differ: a reader that cannot read
/// what its neighbour writes. Scene keys are the robot's, not a stage's, and are not checked.
pub fn misfits(stages: &[StageInfoMsg]) -> Vec<String> {
    let mut out = Vec::new();
    for reader in stages {
        for input in &reader.inputs {
            let writers: Vec<(&StageInfoMsg, u16)> = stages
                .iter()
                .flat_map(|w| w.outputs.iter().filter(|o| o.schema == input.schema).map(move |o| (w, o.version)))
                .collect();
            for (w, version) in writers {
                if version != input.version {
                    out.push(format!(
                        "{}/{} (on {}) reads {} v{}, but {}/{} (on {}) writes v{version}",
                        reader.stage,
                        reader.instance,
                        reader.host,
                        input.schema,
                        input.version,
                        w.stage,
                        w.instance,
                        w.host
                    ));
                }
            }
        }
    }
    out
}

fn line(s: &StageInfoMsg) -> String {
    let ports = |p: &[anticipate_core::messages::Port]| {
        p.iter()
            .map(|p| format!("{} v{}", p.schema.trim_start_matches("anticipate/"), p.version))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut l = format!(
        "{:<10} {:<14} {}:{:<7} up {:>7.1} s  [{}] → [{}]",
        s.stage,
        s.instance,
        s.host,
        s.pid,
        s.uptime_s,
        ports(&s.inputs),
        ports(&s.outputs)
    );
    if let Some(p) = &s.predictor {
        l.push_str(&format!("  predictor {p}"));
    }
    if let Some(h) = &s.model_hash {
        l.push_str(&format!(" (model {h})"));
    }
    if let Some(v) = &s.variant {
        l.push_str(&format!("  shadow variant `{v}`"));
    }
    if let Some(v) = &s.consuming {
        l.push_str(&format!("  consuming variant `{v}`"));
    }
    let c = &s.counters;
    let problems =
        c.malformed + c.unsupported_version + c.stale + c.rejected + c.overload + c.oversize + c.refused_bodies;
    l.push_str(&format!(
        "  received {} published {} problems {problems}  build {}",
        c.received, c.published, s.version
    ));
    l
}

pub async fn status(session: &Session, cfg: &PipelineConfig, timeout_s: f64, json: bool) -> Result<()> {
    let keys = Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    let timeout = Duration::from_secs_f64(timeout_s);
    let replies = session
        .get(keys.all_liveliness())
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("querying {}: {e}", keys.all_liveliness()))?;
    let mut stages = Vec::new();
    let mut bad = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        match r.result() {
            Ok(sample) => match StageInfoMsg::decode(&sample.payload().to_bytes()) {
                Ok(m) => stages.push(m),
                Err(e) => bad.push(format!("{}: {e}", sample.key_expr())),
            },
            Err(e) => bad.push(format!("an error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes()))),
        }
    }
    stages.sort_by(|a, b| (&a.stage, &a.instance).cmp(&(&b.stage, &b.instance)));
    // Stages alive (their token) that did not answer: an older build, or one too busy.
    let tokens = session
        .liveliness()
        .get(keys.all_liveliness())
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("liveliness query: {e}"))?;
    let answered: BTreeSet<(String, String)> = stages.iter().map(|s| (s.stage.clone(), s.instance.clone())).collect();
    let mut silent = Vec::new();
    while let Ok(r) = tokens.recv_async().await {
        if let Ok(s) = r.result() {
            if let Some(si) = keys.stage_instance(s.key_expr().as_str()) {
                if !answered.contains(&si) {
                    silent.push(format!("{}/{}", si.0, si.1));
                }
            }
        }
    }
    if json {
        for s in &stages {
            println!("{}", String::from_utf8_lossy(&s.encode()));
        }
    } else {
        println!("site `{}`: {} stage{} answered", cfg.site, stages.len(), if stages.len() == 1 { "" } else { "s" });
        for s in &stages {
            println!("{}", line(s));
        }
    }
    for s in &silent {
        eprintln!("status: {s} is alive (liveliness token) but did not answer on @stages within {timeout_s} s");
    }
    for b in &bad {
        eprintln!("status: a malformed answer: {b}");
    }
    let misfit = misfits(&stages);
    if !misfit.is_empty() {
        anyhow::bail!(
            "{} stage pairing{} whose message versions do not fit:\n  {}",
            misfit.len(),
            if misfit.len() == 1 { "" } else { "s" },
            misfit.join("\n  ")
        );
    }
    if !stages.is_empty() {
        eprintln!("status: every stage reads the message versions its neighbours write");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::messages::{Counters, Port};

    fn stage(name: &str, inputs: &[(&str, u16)], outputs: &[(&str, u16)]) -> StageInfoMsg {
        let ports = |p: &[(&str, u16)]| {
            p.iter().map(|(s, v)| Port { key: "k".into(), schema: s.to_string(), version: *v }).collect()
        };
        StageInfoMsg {
            stage: name.into(),
            instance: "i".into(),
            version: "0".into(),
            host: "h".into(),
            pid: 1,
            uptime_s: 0.0,
            inputs: ports(inputs),
            scenes: vec![],
            outputs: ports(outputs),
            predictor: None,
            model_hash: None,
            variant: None,
            consuming: None,
            counters: Counters::default(),
        }
    }

    #[test]
    fn a_reader_of_another_version_than_its_writer_is_named() {
        let ok = [stage("predict", &[("pose", 1)], &[("forecast", 1)]), stage("intent", &[("forecast", 1)], &[])];
        assert!(misfits(&ok).is_empty());
        let bad = [stage("predict", &[("pose", 1)], &[("forecast", 2)]), stage("intent", &[("forecast", 1)], &[])];
        let m = misfits(&bad);
        assert_eq!(m.len(), 1);
        assert!(m[0].contains("intent/i") && m[0].contains("forecast v1") && m[0].contains("predict/i"), "{}", m[0]);
    }
}
