//! `anticipate bench --load N[,N…]`: the README's multi-process layout on loopback (a router and
//! every stage of `stages.up` as its own OS process of this binary), N people replayed at the
//! recording rate (one recording per person, looping), measured from outside by a subscriber of
//! its own: intents per body per second against the skeletons each body was sent, capture →
//! intent latency (the intent's `stamp_s` is its skeleton's capture time; one machine, one
//! clock), the stages' stale and refused counts from their health keys, and each process's CPU.

use anticipate_bus::{now_s, open, subscribe, Received};
use anticipate_core::config::{PipelineConfig, StageKind, ZenohConfig, ZenohMode};
use anticipate_core::keys::{Keys, Source, Stream};
use anticipate_core::messages::{ForecastMsg, HealthMsg, IntentMsg, PoseMsg, WireMessage};
use anyhow::{bail, Context, Result};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub struct LoadOptions {
    pub people: Vec<usize>,
    /// The layout's configuration (zenoh endpoints and the capture source are replaced).
    pub config: PathBuf,
    /// A dataset folder: its recordings, one person each, are the people.
    pub data: PathBuf,
    pub warmup_s: f64,
    pub duration_s: f64,
    /// Also measure capture → pose and capture → forecast (subscribes to every forecast).
    pub hops: bool,
    /// Every stage but capture in one process (`up`) instead of one process each.
    pub colocated: bool,
    /// Every stage process a peer listening on a loopback port of its own: gossip through the
    /// router meshes them, so data goes from stage to stage in one hop instead of through the
    /// router (which still serves clients such as this subscriber, and the robot).
    pub mesh: bool,
    /// The voxels stage added to the layout (if it lacks it), a grid every this many forecasts.
    pub voxels: Option<u64>,
    /// Markdown table of the rows.
    pub out: Option<PathBuf>,
}

/// One measured run.
struct Row {
    people: usize,
    bodies_seen: usize,
    skeletons_hz: f64,
    intents_hz: f64,
    /// Capture → pose and capture → forecast, p50 and p99 (ms).
    pose_ms: [f64; 2],
    forecast_ms: [f64; 2],
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    stale: u64,
    /// Intents that say "no fresh forecast for this body" (the stage's deadline passed).
    stale_notices: u64,
    /// Stale inputs by stage (those with any).
    stale_by: BTreeMap<String, u64>,
    refused: u64,
    /// Inputs a stage did not process, a newer one of the body being queued with them (it was
    /// behind: predict's poses, the voxel stage's due grids), and by stage (those with any).
    superseded: u64,
    superseded_by: BTreeMap<String, u64>,
    cpu: BTreeMap<String, f64>,
}

/// The recordings of a folder, one person each, longest first (ties by name): the first N are
/// the people of a run, reused in turn past the folder's count (each copy its own body).
pub(crate) fn people(dir: &Path, n: usize) -> Result<Vec<PathBuf>> {
    let mut files: Vec<(u64, PathBuf)> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: not a folder of recordings", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            (name.ends_with(".csv") || name.ends_with(".csv.gz")) && name != "index.csv"
        })
        .map(|p| (std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0), p))
        .collect();
    if files.is_empty() {
        bail!("{}: no recordings (*.csv) in it", dir.display());
    }
    files.sort_by(|a, b| b.0.cmp(&a.0).then_with(|| a.1.cmp(&b.1)));
    Ok((0..n).map(|i| files[i % files.len()].1.clone()).collect())
}

/// The layout's configuration for one run: every stage a client of a router on `port`, the
/// capture's sensor turned so the data's up axis is the world's z and moved by `translation_m`.
fn config_text(
    base: &str,
    origin: &Path,
    port: u16,
    translation_m: [f64; 3],
    rpy_deg: [f64; 3],
    voxels_every: Option<u64>,
) -> Result<String> {
    let mut v: toml::Table = toml::from_str(base).with_context(|| format!("{}", origin.display()))?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let table = |v: &mut toml::Table, k: &str| -> Result<toml::Table> {
        Ok(match v.remove(k) {
            Some(toml::Value::Table(t)) => t,
            None => toml::Table::new(),
            Some(_) => bail!("{}: `{k}` is not a table", origin.display()),
        })
    };
    if let Some(every) = voxels_every {
        let mut stages = table(&mut v, "stages")?;
        match stages.get_mut("up") {
            Some(toml::Value::Array(up)) if !up.iter().any(|s| s.as_str() == Some("voxels")) => {
                up.push("voxels".into())
            }
            Some(toml::Value::Array(_)) => {}
            _ => bail!("{}: `stages.up` is not a list of stages", origin.display()),
        }
        v.insert("stages".into(), stages.into());
        let mut voxels = table(&mut v, "voxels")?;
        voxels.insert("every_forecasts".into(), toml::Value::Integer(every.try_into()?));
        v.insert("voxels".into(), voxels.into());
    }
    let mut zenoh = table(&mut v, "zenoh")?;
    zenoh.insert("mode".into(), "client".into());
    zenoh.insert("connect".into(), toml::Value::Array(vec![endpoint.clone().into()]));
    zenoh.insert("listen".into(), toml::Value::Array(vec![]));
    zenoh.insert("multicast_scouting".into(), false.into());
    zenoh.insert("connect_timeout_ms".into(), (-1).into());
    v.insert("zenoh".into(), zenoh.into());
    let mut router = table(&mut v, "router")?;
    router.insert("listen".into(), toml::Value::Array(vec![endpoint.into()]));
    router.remove("connect");
    v.insert("router".into(), router.into());
    let mut capture = table(&mut v, "capture")?;
    capture.insert("sensor".into(), "load0".into());
    capture.insert("speed".into(), 1.0.into());
    capture.insert("loop".into(), true.into());
    v.insert("capture".into(), capture.into());
    let mut sensors = table(&mut v, "sensors")?;
    let mut pose = toml::Table::new();
    pose.insert("translation_m".into(), toml::Value::Array(translation_m.iter().map(|v| (*v).into()).collect()));
    pose.insert("rotation_rpy_deg".into(), toml::Value::Array(rpy_deg.iter().map(|d| (*d).into()).collect()));
    let mut sensor = toml::Table::new();
    sensor.insert("world_from_sensor".into(), pose.into());
    sensors.insert("load0".into(), sensor.into());
    v.insert("sensors".into(), sensors.into());
    Ok(toml::to_string(&v)?)
}

/// A child process of this binary, killed when dropped; stderr to a log.
struct Proc {
    name: String,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn spawn(dir: &Path, name: &str, args: &[String]) -> Result<Proc> {
        let exe = std::env::current_exe().context("this binary's path")?;
        let log = dir.join(format!("{name}.log"));
        let child = Command::new(&exe)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::from(std::fs::File::create(&log)?))
            .env("RUST_LOG", "warn")
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        Ok(Proc { name: name.to_string(), child, log })
    }

    /// User + system CPU seconds so far (/proc reports clock ticks of USER_HZ = 100).
    fn cpu_s(&self) -> Option<f64> {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).ok()?;
        // Fields after the command name (which may hold spaces, inside parentheses).
        let rest = &stat[stat.rfind(')')? + 2..];
        let f: Vec<&str> = rest.split_whitespace().collect();
        Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
    }

    fn exited(&mut self) -> Option<String> {
        match self.child.try_wait() {
            Ok(Some(status)) => {
                let log = std::fs::read_to_string(&self.log).unwrap_or_default();
                let tail: Vec<&str> = log.lines().rev().take(5).collect();
                Some(format!(
                    "{} exited ({status}): {}",
                    self.name,
                    tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
                ))
            }
            _ => None,
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The next sample of an optional subscription (never, without one).
async fn next(s: Option<&anticipate_bus::Subscription>) -> Result<anticipate_bus::BusSample, flume::RecvError> {
    match s {
        Some(s) => s.recv_async().await,
        None => std::future::pending().await,
    }
}

/// A stage process's command-line additions in `--mesh` runs: peer mode, a port of its own.
fn mesh_args(mesh: bool) -> Result<Vec<String>> {
    Ok(match mesh {
        true => vec!["--mode".into(), "peer".into(), "--listen".into(), format!("tcp/127.0.0.1:{}", free_port()?)],
        false => vec![],
    })
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

async fn run_one(opts: &LoadOptions, n: usize, dir: &Path) -> Result<Row> {
    let files = people(&opts.data, n)?;
    let track = anticipate_data::recording::load_track(&files[0])?;
    let rpy_deg = match track.up {
        anticipate_data::layout::UpAxis::Y => [90.0, 0.0, 0.0],
        anticipate_data::layout::UpAxis::Z => [0.0; 3],
    };
    let base = std::fs::read_to_string(&opts.config).with_context(|| format!("{}", opts.config.display()))?;
    let layout = PipelineConfig::from_toml_str(&base, &opts.config.display().to_string())?;
    // The people stand in the workspace the layout's voxel grid covers (the first person's
    // hips at its middle, 1 m up), not where the sensor was in their recording.
    let turn = anticipate_core::frames::Rigid::from_translation_rpy_deg([0.0; 3], rpy_deg);
    let root = track
        .frames
        .iter()
        .map(|f| turn.apply_point(&f[anticipate_core::skeleton::Joint::Root.index()]))
        .find(|p| p.iter().all(|v| v.is_finite()))
        .with_context(|| format!("{}: no frame with its root joint", files[0].display()))?;
    let (lo, hi) = (layout.voxels.min_world_m, layout.voxels.max_world_m);
    let translation_m = [0.5 * (lo[0] + hi[0]) - root.x, 0.5 * (lo[1] + hi[1]) - root.y, 1.0 - root.z];
    let port = free_port()?;
    let text = config_text(&base, &opts.config, port, translation_m, rpy_deg, opts.voxels)?;
    let cfg = PipelineConfig::from_toml_str(&text, &opts.config.display().to_string())?;
    let cfg_path = dir.join(format!("load-{n}.toml"));
    std::fs::write(&cfg_path, &text)?;
    let c = cfg_path.display().to_string();

    let mut procs = vec![Proc::spawn(dir, "router", &["run".into(), "router".into(), "--config".into(), c.clone()])?];
    // Consumers first, so the first frames find their subscribers.
    let mut stages: Vec<StageKind> = cfg.stages.up.iter().copied().filter(|k| *k != StageKind::Capture).collect();
    stages.sort_by_key(|k| std::cmp::Reverse(*k));
    if opts.colocated {
        // Every stage but capture in one process (`up` on a copy of the layout without it):
        // their hops are in-process deliveries of one session, not trips through the router.
        let mut v: toml::Table = toml::from_str(&text)?;
        let mut st = match v.remove("stages") {
            Some(toml::Value::Table(t)) => t,
            _ => toml::Table::new(),
        };
        st.insert("up".into(), toml::Value::Array(stages.iter().map(|k| k.as_str().into()).collect()));
        v.insert("stages".into(), st.into());
        let colocated = dir.join(format!("load-{n}-stages.toml"));
        std::fs::write(&colocated, toml::to_string(&v)?)?;
        let mut args = ["up", "--config", &colocated.display().to_string(), "--instance", "load-stages"]
            .map(String::from)
            .to_vec();
        args.extend(mesh_args(opts.mesh)?);
        procs.push(Proc::spawn(dir, "stages", &args)?);
    } else {
        for k in &stages {
            let mut args = ["run", k.as_str(), "--config", &c, "--instance", &format!("load-{}", k.as_str())]
                .map(String::from)
                .to_vec();
            args.extend(mesh_args(opts.mesh)?);
            procs.push(Proc::spawn(dir, k.as_str(), &args)?);
        }
    }
    let zc = ZenohConfig {
        mode: ZenohMode::Client,
        connect: cfg.zenoh.connect.clone(),
        listen: vec![],
        connect_timeout_ms: 10_000,
        ..cfg.zenoh.clone()
    };
    let session = open(&zc).await?;
    let keys = Keys::new(&cfg.site).map_err(anyhow::Error::msg)?;
    let intents = subscribe(&session, &keys.all(Stream::Intent)).await?;
    let skeletons = subscribe(&session, &keys.all(Stream::Skeleton)).await?;
    let health = subscribe(&session, &keys.all_health()).await?;
    // The hops before intent, for where the time goes: poses and forecasts by their stamps.
    // Opt-in: decoding every forecast (~65 kB each) is a load of its own at tens of people.
    let (poses, forecasts) = match opts.hops {
        true => (
            Some(subscribe(&session, &keys.all(Stream::Pose)).await?),
            Some(subscribe(&session, &keys.all(Stream::Forecast)).await?),
        ),
        false => (None, None),
    };

    // The stages' subscriptions reach the router before the first frame: wait for each stage's
    // first health beat.
    let start = Instant::now();
    let mut beating = std::collections::BTreeSet::new();
    while beating.len() < stages.len() {
        if let Some(e) = procs.iter_mut().find_map(Proc::exited) {
            bail!("{e}");
        }
        if start.elapsed() > Duration::from_secs(60) {
            bail!("after 60 s only {beating:?} of {stages:?} publish health (logs in {})", dir.display());
        }
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_millis(200), health.recv_async()).await {
            if let Ok(h) = HealthMsg::decode(&Received::from(s).payload) {
                beating.insert(h.stage);
            }
        }
    }
    let mut capture_args: Vec<String> =
        ["run", "capture", "--config", &c, "--instance", "load-capture", "--loop"].map(String::from).to_vec();
    capture_args.extend(mesh_args(opts.mesh)?);
    for f in &files {
        capture_args.push("--recording".into());
        capture_args.push(f.display().to_string());
    }
    procs.push(Proc::spawn(dir, "capture", &capture_args)?);

    // Warm-up (windows fill, caches warm), then the measured span.
    let mut skel_count: HashMap<Source, u64> = HashMap::new();
    let mut intent_count: HashMap<Source, u64> = HashMap::new();
    let (mut latency_ms, mut pose_ms, mut forecast_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut stale_notices = 0u64;
    let mut last_health: HashMap<String, HealthMsg> = HashMap::new();
    let mut first_health: HashMap<String, HealthMsg> = HashMap::new();
    let t_measure = Instant::now() + Duration::from_secs_f64(opts.warmup_s);
    let t_end = t_measure + Duration::from_secs_f64(opts.duration_s);
    let mut cpu0: Vec<Option<f64>> = vec![];
    let mut measuring = false;
    loop {
        let now = Instant::now();
        if !measuring && now >= t_measure {
            measuring = true;
            cpu0 = procs.iter().map(Proc::cpu_s).collect();
            first_health = last_health.clone();
        }
        if now >= t_end {
            break;
        }
        if let Some(e) = procs.iter_mut().find_map(Proc::exited) {
            bail!("{e}");
        }
        let wait = Duration::from_millis(50);
        tokio::select! {
            r = intents.recv_async() => {
                let r = Received::from(r?);
                let now = now_s();
                if let (true, Ok(m)) = (measuring, IntentMsg::decode(&r.payload)) {
                    // The stage's "no fresh forecast for this body" notice is not an intent:
                    // counted apart (a body between recordings of a loop gets them too).
                    if m.stale_input_age_s.is_some() {
                        stale_notices += 1;
                    } else {
                        latency_ms.push((now - m.stamp_s) * 1e3);
                        *intent_count.entry(m.source()).or_default() += 1;
                    }
                }
            }
            r = skeletons.recv_async() => {
                let r = Received::from(r?);
                if let (true, Ok((src, _))) = (measuring, keys.parse(&r.key)) {
                    *skel_count.entry(src).or_default() += 1;
                }
            }
            r = next(poses.as_ref()) => {
                let r = Received::from(r?);
                if let (true, Ok(m)) = (measuring, PoseMsg::decode(&r.payload)) {
                    pose_ms.push((now_s() - m.stamp_s) * 1e3);
                }
            }
            r = next(forecasts.as_ref()) => {
                let r = Received::from(r?);
                if let (true, Ok(m)) = (measuring, ForecastMsg::decode(&r.payload)) {
                    forecast_ms.push((now_s() - m.stamp_s) * 1e3);
                }
            }
            r = health.recv_async() => {
                if let Ok(h) = HealthMsg::decode(&Received::from(r?).payload) {
                    last_health.insert(h.stage.clone(), h);
                }
            }
            _ = tokio::time::sleep(wait) => {}
        }
    }
    let cpu1: Vec<Option<f64>> = procs.iter().map(Proc::cpu_s).collect();
    let mut cpu = BTreeMap::new();
    for ((p, a), b) in procs.iter().zip(&cpu0).zip(&cpu1) {
        if let (Some(a), Some(b)) = (a, b) {
            cpu.insert(p.name.clone(), 100.0 * (b - a) / opts.duration_s);
        }
    }
    let (mut stale, mut refused, mut superseded) = (0, 0, 0);
    let (mut stale_by, mut superseded_by) = (BTreeMap::new(), BTreeMap::new());
    for (stage, h) in &last_health {
        let before = first_health.get(stage).map(|h| h.counters.clone()).unwrap_or_default();
        let s = h.counters.superseded - before.superseded.min(h.counters.superseded);
        superseded += s;
        if s > 0 {
            superseded_by.insert(stage.clone(), s);
        }
        let s = h.counters.stale - before.stale.min(h.counters.stale);
        stale += s;
        if s > 0 {
            stale_by.insert(stage.clone(), s);
        }
        refused += (h.counters.malformed + h.counters.rejected + h.counters.unsupported_version)
            - (before.malformed + before.rejected + before.unsupported_version)
                .min(h.counters.malformed + h.counters.rejected + h.counters.unsupported_version);
    }
    drop(procs);
    session.close().await.ok();
    for v in [&mut latency_ms, &mut pose_ms, &mut forecast_ms] {
        v.sort_by(f64::total_cmp);
    }
    let bodies = skel_count.len().max(1);
    Ok(Row {
        people: n,
        bodies_seen: skel_count.len(),
        skeletons_hz: skel_count.values().sum::<u64>() as f64 / bodies as f64 / opts.duration_s,
        intents_hz: intent_count.values().sum::<u64>() as f64 / bodies as f64 / opts.duration_s,
        pose_ms: [percentile(&pose_ms, 0.5), percentile(&pose_ms, 0.99)],
        forecast_ms: [percentile(&forecast_ms, 0.5), percentile(&forecast_ms, 0.99)],
        p50_ms: percentile(&latency_ms, 0.5),
        p99_ms: percentile(&latency_ms, 0.99),
        max_ms: latency_ms.last().copied().unwrap_or(f64::NAN),
        stale,
        stale_notices,
        stale_by,
        superseded_by,
        refused,
        superseded,
        cpu,
    })
}

pub async fn load(opts: LoadOptions) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("anticipate-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut rows = Vec::new();
    for &n in &opts.people {
        eprintln!(
            "load: {n} people from {}, {} s warm-up, {} s measured (logs in {})",
            opts.data.display(),
            opts.warmup_s,
            opts.duration_s,
            dir.display()
        );
        let row = run_one(&opts, n, &dir).await?;
        eprintln!(
            "load: {n} people: {:.1} intents/s per body ({:.1} skeletons/s), p50 {:.1} ms, p99 {:.1} ms, stale {}, superseded {}",
            row.intents_hz, row.skeletons_hz, row.p50_ms, row.p99_ms, row.stale, row.superseded
        );
        rows.push(row);
    }
    let stages: Vec<String> = rows
        .iter()
        .flat_map(|r| r.cpu.keys().cloned())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut md = format!(
        "{} — the layout of {}{} on loopback, people from {}, {} s measured after {} s\n\n",
        "anticipate bench --load",
        opts.config.display(),
        opts.voxels.map_or(String::new(), |k| format!(" with the voxels stage, a grid every {k} forecasts")),
        opts.data.display(),
        opts.duration_s,
        opts.warmup_s
    );
    md += "| people | bodies seen | skeletons/s per body | intents/s per body | intents ÷ skeletons | capture→intent p50 (ms) | p99 (ms) | max (ms) | →pose p50/p99 | →forecast p50/p99 | stale inputs | stale-input intents | superseded | refused |";
    for s in &stages {
        md += &format!(" CPU {s} (%) |");
    }
    md += "\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|";
    md += &"---|".repeat(stages.len());
    md += "\n";
    let by_stage = |n: u64, by: &BTreeMap<String, u64>| {
        if by.is_empty() {
            n.to_string()
        } else {
            format!("{n} ({})", by.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "))
        }
    };
    let pair = |v: [f64; 2]| if v[0].is_nan() { "–".to_string() } else { format!("{:.1} / {:.1}", v[0], v[1]) };
    for r in &rows {
        md += &format!(
            "| {} | {} | {:.1} | {:.1} | {:.2} | {:.1} | {:.1} | {:.1} | {} | {} | {} | {} | {} | {} |",
            r.people,
            r.bodies_seen,
            r.skeletons_hz,
            r.intents_hz,
            r.intents_hz / r.skeletons_hz,
            r.p50_ms,
            r.p99_ms,
            r.max_ms,
            pair(r.pose_ms),
            pair(r.forecast_ms),
            by_stage(r.stale, &r.stale_by),
            r.stale_notices,
            by_stage(r.superseded, &r.superseded_by),
            r.refused
        );
        for s in &stages {
            md += &r.cpu.get(s).map_or(" – |".to_string(), |c| format!(" {c:.0} |"));
        }
        md += "\n";
    }
    print!("{md}");
    if let Some(out) = &opts.out {
        std::fs::write(out, &md).with_context(|| format!("{}", out.display()))?;
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

/// `anticipate bench --hop-latency`: what one zenoh hop costs on this machine, apart from any
/// stage — client → router → client (the layout's path, twice per stage) and peer → peer
/// (a direct link) — with messages 33 ms apart (the recording rate: every thread involved
/// wakes from idle) and 1 ms apart (kept warm). The floor under the layout's latency: a
/// skeleton crosses four stage hops on its way to an intent.
pub async fn hop_latency(messages: usize) -> Result<String> {
    let (router_port, peer_port) = (free_port()?, free_port()?);
    let at = |port: u16| vec![format!("tcp/127.0.0.1:{port}")];
    let zc = |mode, listen, connect| ZenohConfig {
        mode,
        listen,
        connect,
        multicast_scouting: false,
        connect_timeout_ms: 10_000,
        connect_retry_init_ms: 250,
        connect_retry_max_ms: 1000,
        config_file: None,
    };
    let _router = open(&zc(ZenohMode::Router, at(router_port), vec![])).await?;
    let mut out =
        String::from("| path | gap between messages | p50 (µs) | p90 (µs) | p99 (µs) |\n|---|---|---|---|---|\n");
    for (path, a, b) in [
        (
            "client → router → client",
            zc(ZenohMode::Client, vec![], at(router_port)),
            zc(ZenohMode::Client, vec![], at(router_port)),
        ),
        ("peer → peer", zc(ZenohMode::Peer, at(peer_port), vec![]), zc(ZenohMode::Peer, vec![], at(peer_port))),
    ] {
        let (a, b) = (open(&a).await?, open(&b).await?);
        let key = "anticipate/bench/hop";
        let sub = subscribe(&b, key).await?;
        // Until the subscription has reached the publisher's side (bounded).
        let ready = Instant::now();
        loop {
            anticipate_bus::put_raw(&a, key, now_s().to_le_bytes().to_vec(), "application/octet-stream").await?;
            if tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await.is_ok() {
                break;
            }
            if ready.elapsed() > Duration::from_secs(10) {
                bail!("hop bench: no message over `{path}` within 10 s");
            }
        }
        for gap_ms in [33u64, 1] {
            let mut us = Vec::with_capacity(messages);
            for _ in 0..messages {
                tokio::time::sleep(Duration::from_millis(gap_ms)).await;
                anticipate_bus::put_raw(&a, key, now_s().to_le_bytes().to_vec(), "application/octet-stream").await?;
                let s = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
                    .await
                    .with_context(|| format!("hop bench: a message over `{path}` lost"))??;
                let sent = s.payload().to_bytes();
                let sent_s = f64::from_le_bytes(sent[..8].try_into().context("hop bench: short payload")?);
                us.push((now_s() - sent_s) * 1e6);
            }
            us.sort_by(f64::total_cmp);
            let q = |p| percentile(&us, p);
            out += &format!("| {path} | {gap_ms} ms | {:.0} | {:.0} | {:.0} |\n", q(0.5), q(0.9), q(0.99));
        }
    }
    Ok(out)
}
