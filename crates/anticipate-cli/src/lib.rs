//! The `anticipate` command line. It only wires things together: configuration in, stages and
//! a Zenoh session up, until a duration or a signal.

mod args;
mod bench;
mod compare;
mod discovery;
mod eval;
mod load;
mod progress;
mod record;
mod render;
mod replay;
mod source;
mod status;
mod train;

use anticipate_bus::Session;
use anticipate_core::config::{PipelineConfig, SourceConfig, StageKind};
use anticipate_stages::adapter::{serve, serve_capture, Health, ServeOptions};
use anticipate_stages::capture::CaptureStage;
use anticipate_stages::intent::IntentStage;
use anticipate_stages::normalise::NormaliseStage;
use anticipate_stages::occupancy::OccupancyStage;
use anticipate_stages::predict::PredictStage;
use anyhow::{Context, Result};
use args::{Cli, Command, EvalCommand, ZenohOverrides};
use clap::Parser;
use std::time::Duration;
use tokio::sync::watch;

/// The default configuration, compiled in: the repository's `pipeline.toml`.
pub const EMBEDDED_CONFIG: &str = include_str!("../../../pipeline.toml");

pub fn main() -> Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the tokio runtime")?;
    rt.block_on(run(cli))
}

fn load_config(path: Option<&std::path::Path>, z: &ZenohOverrides) -> Result<PipelineConfig> {
    let mut cfg = match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?;
            PipelineConfig::from_toml_str(&text, &p.display().to_string())?
        }
        None => PipelineConfig::from_toml_str(EMBEDDED_CONFIG, "embedded pipeline.toml")?,
    };
    z.apply(&mut cfg);
    // Overrides are config too: check them as if they had been in the file.
    cfg.validate(&path.map_or("embedded pipeline.toml".into(), |p| p.display().to_string()))?;
    Ok(cfg)
}

async fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Up { common, duration_s, speed } => {
            let mut cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            if let Some(s) = speed {
                cfg.capture.speed = s;
            }
            up(cfg, duration_s, common.instance).await
        }
        Command::Run { stage, common, capture, predict } => {
            let mut cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            capture.apply(&mut cfg).map_err(anyhow::Error::msg)?;
            predict.apply(&stage, &mut cfg).map_err(anyhow::Error::msg)?;
            // Overrides are config too.
            cfg.validate("the command line")?;
            run_one(&stage, cfg, common.instance).await
        }
        Command::Record { common, out, keys, duration_s } => {
            let cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            let session = open(&cfg.zenoh).await?;
            record::record(&session, &cfg, &out, keys, duration_s).await?;
            session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
            Ok(())
        }
        Command::Replay { common, capture, out, seed } => {
            let mut cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            capture.apply(&mut cfg).map_err(anyhow::Error::msg)?;
            if let Some(seed) = seed {
                cfg.predict.seed = seed;
            }
            cfg.validate("the command line")?;
            tokio::task::block_in_place(|| replay::replay(&cfg, &out))
        }
        Command::Render { common, file, at_s, out } => {
            let cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            render::render(&cfg, &file, at_s, &out)
        }
        Command::Inspect { stream, common, count } => {
            let cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            let session = open(&cfg.zenoh).await?;
            status::inspect(&session, &cfg, &stream, count).await?;
            session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
            Ok(())
        }
        Command::Promote { variant, live: _, common } => {
            let cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            if let Some(v) = &variant {
                anticipate_core::keys::check_chunk(v).map_err(|r| anyhow::anyhow!("variant `{v}`: {r}"))?;
            }
            let session = open(&cfg.zenoh).await?;
            compare::promote(&session, &cfg, variant).await?;
            session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
            Ok(())
        }
        Command::Compare { common, window, every, duration_s } => {
            let cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            let session = open(&cfg.zenoh).await?;
            let (stop_tx, stop) = watch::channel(false);
            let task = tokio::spawn(compare::serve_compare(session.clone(), cfg.clone(), window, every, stop));
            wait(duration_s).await;
            stop_tx.send(true).ok();
            task.await??;
            session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
            Ok(())
        }
        Command::Status { common, timeout, json } => {
            let cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            let session = open(&cfg.zenoh).await?;
            let r = discovery::status(&session, &cfg, timeout, json).await;
            session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
            r
        }
        Command::Certs { out, roles, hosts, days, new_ca } => certs(&out, &roles, &hosts, days, new_ca),
        Command::Train(a) => {
            // The model card records the command without the binary's own path.
            let command_line =
                std::iter::once("anticipate".to_string()).chain(std::env::args().skip(1)).collect::<Vec<_>>().join(" ");
            tokio::task::spawn_blocking(move || train::train(a, command_line)).await?
        }
        Command::Calibrate {
            models,
            data,
            out,
            remove,
            half_weights,
            from,
            onset_frames,
            walking_frames,
            held_pose,
        } => {
            let held_pose_weight = held_pose.map(train::check_held_pose).transpose()?;
            tokio::task::spawn_blocking(move || {
                eval::calibrate(
                    &models,
                    &data,
                    &out,
                    remove,
                    half_weights,
                    &from,
                    train::GivenChoice { onset_frames, walking_frames, held_pose_weight },
                )
            })
            .await?
        }
        Command::Bench {
            models,
            iterations,
            samples,
            load,
            config,
            data,
            warmup,
            duration,
            hops,
            colocated,
            mesh,
            voxels,
            out,
            stages,
            training,
            hop_latency,
        } => {
            if hop_latency {
                print!("{}", load::hop_latency(iterations.min(1000)).await?);
                Ok(())
            } else if stages {
                tokio::task::spawn_blocking(move || bench::stages(&models, &data)).await?
            } else if training {
                tokio::task::spawn_blocking(move || bench::training_only(&models)).await?
            } else if load.is_empty() {
                tokio::task::spawn_blocking(move || bench::bench(&models, iterations, samples)).await?
            } else {
                let opts = load::LoadOptions {
                    people: load,
                    config,
                    data,
                    warmup_s: warmup,
                    duration_s: duration,
                    hops,
                    colocated,
                    mesh,
                    voxels,
                    out,
                };
                load::load(opts).await
            }
        }
        Command::Latent { data, label, limb, models, out, stride } => {
            tokio::task::spawn_blocking(move || eval::latent(&data, &label, &limb, &models, &out, stride)).await?
        }
        Command::Eval { what } => {
            tokio::task::spawn_blocking(move || match what {
                EvalCommand::Mpe { common: c, stride, cross_fit } => {
                    eval::eval_mpe(&c.data, &c.split, &c.models, &c.out, stride, cross_fit)
                }
                EvalCommand::Reach {
                    data,
                    split,
                    models,
                    joint,
                    out,
                    targets,
                    sigma,
                    frames,
                    temperature,
                    stream,
                    recordings,
                } => {
                    let opts = eval::ReachOptions { targets, sigma, frames, temperature, stream, recordings };
                    eval::eval_reach(&data, &split, &models, &joint, &out, &opts)
                }
                EvalCommand::Occupancy { common: c, samples, stride, resolution } => {
                    eval::eval_occupancy(&c.data, &c.split, &c.models, &c.out, samples, stride, resolution)
                }
                EvalCommand::Samples { common: c, samples, stride } => {
                    eval::eval_samples(&c.data, &c.split, &c.models, &c.out, samples, stride)
                }
            })
            .await?
        }
        Command::Watch { common, duration_s } => {
            let cfg = load_config(common.config.as_deref(), &common.zenoh)?;
            let session = open(&cfg.zenoh).await?;
            let (stop_tx, stop) = watch::channel(false);
            let printer = tokio::spawn(status::print_status(session.clone(), cfg.clone(), stop));
            wait(duration_s).await;
            stop_tx.send(true).ok();
            printer.await??;
            Ok(())
        }
    }
}

/// `anticipate certs`: the CA in `out` (made unless there, or with `new_ca`), then each role's.
fn certs(out: &std::path::Path, roles: &[String], hosts: &[String], days: u32, new_ca: bool) -> Result<()> {
    use anticipate_bus::certs::Authority;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (ca_cert, ca_key) = (out.join("ca.pem"), out.join("ca.key"));
    let ca = if ca_cert.exists() && !new_ca {
        let read = |p: &std::path::Path| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()));
        let ca = Authority::from_pem(&read(&ca_cert)?, &read(&ca_key)?)
            .with_context(|| format!("the CA in {}", out.display()))?;
        eprintln!("certs: keeping the CA {}", ca_cert.display());
        ca
    } else {
        let ca = Authority::generate("anticipate lab CA", days)?;
        write_pem(&ca_cert, &ca.pem.cert, false)?;
        write_pem(&ca_key, &ca.pem.key, true)?;
        eprintln!("certs: new CA {} (its key {}: keep it off the lab hosts)", ca_cert.display(), ca_key.display());
        ca
    };
    for role in roles {
        let pem = ca.issue(role, hosts, days)?;
        let (cert, key) = (out.join(format!("{role}.pem")), out.join(format!("{role}.key")));
        write_pem(&cert, &pem.cert, false)?;
        write_pem(&key, &pem.key, true)?;
        eprintln!("certs: {role}: {} {} (CN={role}, {}, {days} days)", cert.display(), key.display(), hosts.join(", "));
    }
    Ok(())
}

/// Writes a PEM file; private keys readable by their owner only.
fn write_pem(path: &std::path::Path, text: &str, private: bool) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    #[cfg(unix)]
    if private {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("making {} private", path.display()))?;
    }
    Ok(())
}

async fn open(z: &anticipate_core::config::ZenohConfig) -> Result<Session> {
    Ok(anticipate_bus::open(z).await?)
}

/// Waits for the duration, or for Ctrl-C / SIGTERM when there is none.
async fn wait(duration_s: Option<f64>) {
    let signal = async {
        #[cfg(unix)]
        {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).expect("SIGTERM handler");
            tokio::select! { _ = tokio::signal::ctrl_c() => {}, _ = term.recv() => {} }
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
        }
    };
    match duration_s {
        Some(d) => tokio::select! { _ = tokio::time::sleep(Duration::from_secs_f64(d)) => {}, _ = signal => {} },
        None => signal.await,
    }
}

type StageTask = tokio::task::JoinHandle<Result<Health, anticipate_bus::BusError>>;

fn spawn_stage(
    kind: StageKind,
    session: &Session,
    link: &anticipate_bus::RouterLink,
    cfg: &PipelineConfig,
    instance: &str,
    stop: &watch::Receiver<bool>,
) -> Result<StageTask> {
    let mut opts = ServeOptions { link: link.clone(), ..ServeOptions::from_config(cfg, instance) };
    if kind == StageKind::Predict {
        opts.output_variant = cfg.predict.variant.clone();
    }
    let (s, stop) = (session.clone(), stop.clone());
    Ok(match kind {
        StageKind::Capture if matches!(cfg.capture.source, SourceConfig::Ros2 { .. }) => {
            let SourceConfig::Ros2 { driver, topic, domain_id, frame_id, node_name } = cfg.capture.source.clone()
            else {
                unreachable!("matched above")
            };
            let stage = anticipate_stages::ros2_capture::Ros2CaptureStage::new(
                driver,
                &cfg.capture.sensor,
                cfg.capture.rate_hz,
                frame_id,
            );
            let ep = anticipate_stages::ros2_capture::Ros2Endpoint {
                domain_id,
                topic: topic.unwrap_or_else(|| driver.default_topic().to_string()),
                node_name,
            };
            tokio::spawn(anticipate_stages::ros2_capture::serve_ros2_capture(s, opts, stage, ep, stop))
        }
        StageKind::Capture => {
            let rec = source::load(&cfg.capture.source)?;
            let stage = CaptureStage::new(&rec, &cfg.capture.sensor, cfg.capture.rate_hz, cfg.capture.looping)
                .map_err(anyhow::Error::msg)?;
            tokio::spawn(serve_capture(s, opts, stage, cfg.capture.speed, stop))
        }
        StageKind::Normalise => tokio::spawn(serve(s, opts, NormaliseStage::from_config(cfg), stop)),
        StageKind::Predict => {
            let stage = PredictStage::from_config(&cfg.predict).map_err(anyhow::Error::msg)?;
            tokio::spawn(serve(s, opts, stage, stop))
        }
        StageKind::Intent => tokio::spawn(serve(s, opts, IntentStage::from_config(cfg), stop)),
        StageKind::Occupancy => tokio::spawn(serve(s, opts, OccupancyStage::from_config(cfg), stop)),
        StageKind::Voxels => {
            tokio::spawn(serve(s, opts, anticipate_stages::voxels::VoxelStage::from_config(cfg), stop))
        }
        StageKind::Ros2 => tokio::spawn(anticipate_stages::ros2_out::serve_ros2_out(s, opts, cfg.clone(), stop)),
        StageKind::Safety => {
            let stage = anticipate_stages::safety::SafetyStage::from_config(cfg);
            tokio::spawn(anticipate_stages::adapter::serve_safety(s, opts, stage, 1.0 / cfg.predict.rate_hz, stop))
        }
    })
}

fn default_instance(instance: Option<String>) -> String {
    instance.unwrap_or_else(|| format!("pid{}", std::process::id()))
}

async fn up(cfg: PipelineConfig, duration_s: Option<f64>, instance: Option<String>) -> Result<()> {
    let instance = default_instance(instance);
    let session = open(&cfg.zenoh).await?;
    let link = anticipate_bus::RouterLink::watch(&session, &cfg.zenoh, "up", Duration::from_millis(100));
    let (stop_tx, stop) = watch::channel(false);
    let mut tasks = Vec::new();
    // Consumers first, so the first frames find their subscribers.
    let mut order = cfg.stages.up.clone();
    order.sort_by_key(|k| std::cmp::Reverse(*k));
    for kind in order {
        tasks.push((kind, spawn_stage(kind, &session, &link, &cfg, &instance, &stop)?));
    }
    let printer = tokio::spawn(status::print_status(session.clone(), cfg.clone(), stop.clone()));
    eprintln!(
        "anticipate up: site `{}`, stages {}, predictor {}{}",
        cfg.site,
        cfg.stages.up.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(" → "),
        cfg.predict.method.as_str(),
        duration_s.map_or(String::new(), |d| format!(", for {d} s"))
    );
    wait(duration_s).await;
    stop_tx.send(true).ok();
    for (kind, t) in tasks {
        let h = t.await.context("stage task panicked")??;
        eprintln!("{:>9}: {}", kind.as_str(), summary(&h));
    }
    printer.await??;
    session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
    Ok(())
}

async fn run_one(stage: &str, cfg: PipelineConfig, instance: Option<String>) -> Result<()> {
    let instance = default_instance(instance);
    if stage == "router" {
        let z = cfg.router_zenoh();
        anyhow::ensure!(!z.listen.is_empty(), "key `router.listen`: a router needs at least one endpoint to listen on");
        let session = open(&z).await?;
        let linked =
            if z.connect.is_empty() { String::new() } else { format!(", linking with {}", z.connect.join(", ")) };
        eprintln!("anticipate router: listening on {}{linked}", z.listen.join(", "));
        wait(None).await;
        session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
        return Ok(());
    }
    let kind = StageKind::from_name(stage).with_context(|| {
        format!("unknown stage `{stage}` (stages: router, {})", StageKind::ALL.map(|k| k.as_str()).join(", "))
    })?;
    let session = open(&cfg.zenoh).await?;
    let link = anticipate_bus::RouterLink::watch(&session, &cfg.zenoh, kind.as_str(), Duration::from_millis(100));
    let (stop_tx, stop) = watch::channel(false);
    let task = spawn_stage(kind, &session, &link, &cfg, &instance, &stop)?;
    tokio::select! {
        _ = wait(None) => { stop_tx.send(true).ok(); }
        _ = async { while !task.is_finished() { tokio::time::sleep(Duration::from_millis(100)).await } } => {}
    }
    let h = task.await.context("stage task panicked")??;
    eprintln!("{}: {}", kind.as_str(), summary(&h));
    session.close().await.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
    Ok(())
}

fn summary(h: &Health) -> String {
    let c = &h.counters;
    let mut s = format!(
        "received {}, published {}, malformed {}, unsupported version {}, stale {}, rejected {}",
        c.received, c.published, c.malformed, c.unsupported_version, c.stale, c.rejected
    );
    // The losses that only overload or abuse cause, when there were any.
    for (name, n) in [
        ("undelivered", c.undelivered),
        ("overload", c.overload),
        ("oversize", c.oversize),
        ("refused bodies", c.refused_bodies),
        ("forgotten", c.forgotten),
    ] {
        if n > 0 {
            s.push_str(&format!(", {name} {n}"));
        }
    }
    s
}
