//! Helpers for the system tests: the built binary as separate OS processes, a router on its own
//! loopback port per test, and a Zenoh client session for the test's own subscriptions.
#![allow(dead_code)]

pub mod proxy;

use anticipate_bus::{now_s, Received, Session, Subscription};
use anticipate_core::config::{RigidConfig, ZenohConfig, ZenohMode};
use anticipate_core::frames::Rigid;
use anticipate_data::{dataset::Dataset, embedded, Recording};
use std::collections::BTreeMap;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_anticipate");

/// Runs the binary with `args` to its end, or panics with what it printed once `within` has
/// passed (then killed): a command that waits on a router which died must fail the test, not
/// hang it.
pub fn run_within(args: &[&str], within: Duration) -> std::process::Output {
    let child = Command::new(BIN).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    match rx.recv_timeout(within) {
        Ok(out) => out.unwrap(),
        Err(_) => {
            Command::new("kill").arg(pid.to_string()).status().ok();
            let out = rx.recv_timeout(Duration::from_secs(10)).ok().and_then(Result::ok);
            let text =
                out.map(|o| format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)));
            panic!("`anticipate {}` did not end within {within:?}:\n{}", args.join(" "), text.unwrap_or_default());
        }
    }
}

/// A loopback port that was free a moment ago (the OS picks it; each test gets its own).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

pub fn shared_data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    p.join("README.md").exists().then_some(p)
}

/// A scratch folder for one test: config, logs.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("anticipate-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Scratch(p)
    }
    pub fn path(&self, f: &str) -> PathBuf {
        self.0.join(f)
    }
}

/// A child process, killed when dropped; its stderr goes to a log file.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
    /// Killed on purpose by the test (not a crash).
    pub killed: bool,
}

impl Proc {
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
    pub fn kill(&mut self) {
        self.killed = true;
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

pub fn spawn(scratch: &Scratch, name: &str, args: &[&str]) -> Proc {
    let log = scratch.path(&format!("{name}.log"));
    let f = std::fs::File::create(&log).unwrap();
    let child = Command::new(BIN)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::from(f))
        .env("RUST_LOG", "info,zenoh=warn")
        .spawn()
        .unwrap_or_else(|e| panic!("starting {BIN}: {e}"));
    Proc { name: name.into(), child, log, killed: false }
}

/// What the ROS 2 tests need from PyPI (`.ci/run` installs it).
pub const ROS2_PY: &str = "eclipse-zenoh==1.10.* rosbags";

/// Whether python3 can import `modules`; CI must (it installs them), elsewhere the test skips.
pub fn python_has(modules: &str, install: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(std::env::var_os("CI").is_none(), "CI must have {modules} installed (.ci/run)");
        eprintln!("skipped: python3 -m pip install {install}");
    }
    ok
}

/// Waits until something accepts TCP connections on the port.
pub fn wait_for_port(port: u16, within: Duration) {
    let start = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(start.elapsed() < within, "nothing listens on 127.0.0.1:{port} after {within:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The shipped model directory.
pub fn models_dir() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/cvae").display().to_string()
}

/// The safety stage's input deadline in [`multi_process_config`].
pub const SAFETY_DEADLINE_S: f64 = 0.1;

/// A pipeline config for separate processes: every stage a client of the router on `port`,
/// the shipped CVAE predicting with a few sampled futures, its mean forecasts sent ahead for
/// intent (as the shipped layouts do).
pub fn multi_process_config(port: u16, source: &str, world_from_sensor: &str) -> String {
    let models = models_dir();
    format!(
        r#"
site = "lab"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{port}"]
multicast_scouting = false
[router]
listen = ["tcp/127.0.0.1:{port}"]
[stages]
up = ["capture", "normalise", "predict", "intent", "occupancy"]
health_period_s = 0.1
max_age_s = 0.5
[capture]
sensor = "cam0"
source = {source}
speed = 2.0
loop = true
[sensors.cam0]
world_from_sensor = {world_from_sensor}
[predict]
method = "cvae"
model_dir = "{models}"
samples = 4
mean_first = true
[intent]
input = "forecast_mean"
[[targets]]
id = "near"
position_world_m = [0.3, 0.0, 1.0]
sigma_m = 0.15
[[targets]]
id = "far"
position_world_m = [1.5, 1.0, 1.2]
sigma_m = 0.15
[safety]
deadline_s = {SAFETY_DEADLINE_S}
heartbeat_timeout_s = 0.5
[[safety.robot]]
a_world_m = [10.0, 0.0, 0.0]
b_world_m = [10.0, 0.0, 2.0]
radius_m = 0.1
[[zones]]
id = "cell"
shape = "box"
min_world_m = [0.5, -1.0, 0.0]
max_world_m = [1.5, 1.0, 2.0]
"#
    )
}

/// The recording the tests replay: two persons of a ZED handover when `../shared` is there
/// (one walks 3 m, so the root is predicted too), else the embedded one-person mocap take.
pub struct Replay {
    pub source: String,
    pub world_from_sensor: String,
    pub rigid: Rigid,
    pub recording: Recording,
}

pub fn replay() -> Replay {
    match shared_data() {
        Some(root) => {
            let dir = root.join("zed-handover");
            let rec = Dataset::open(&dir).unwrap().recording("motion_normal_0").unwrap();
            Replay {
                source: format!(
                    "{{ kind = \"dataset\", dir = \"{}\", recording = \"motion_normal_0\" }}",
                    dir.display()
                ),
                world_from_sensor: "{ translation_m = [0.0, 0.0, 0.0], rotation_rpy_deg = [0.0, 0.0, 0.0] }".into(),
                rigid: Rigid::identity(),
                recording: rec,
            }
        }
        None => embedded_replay(),
    }
}

/// The embedded one-person mocap take (15 s), whatever `../shared` holds.
pub fn embedded_replay() -> Replay {
    let r = RigidConfig { translation_m: [-2.29, 0.44, 0.0], rotation_rpy_deg: [90.0, 0.0, 90.0] };
    Replay {
        source: "{ kind = \"embedded\", name = \"mocapbank-bend\" }".into(),
        world_from_sensor: "{ translation_m = [-2.29, 0.44, 0.0], rotation_rpy_deg = [90.0, 0.0, 90.0] }".into(),
        rigid: r.to_rigid(),
        recording: embedded::recording("mocapbank-bend").unwrap(),
    }
}

/// A router and stage processes of one test, on its own ports; every process is killed when it
/// is dropped.
pub struct Pipeline {
    pub scratch: Scratch,
    /// Path of the pipeline config every process reads.
    pub config: String,
    /// The router's port (the first router's, with several).
    pub port: u16,
    pub procs: BTreeMap<String, Proc>,
}

impl Pipeline {
    /// A router and `stages`, all clients of it, on the test's recording.
    pub fn start(name: &str, rep: &Replay, stages: &[&str]) -> Pipeline {
        let mut p = Pipeline::configured(name, rep);
        p.start_router("router", p.port, &[]);
        for s in stages {
            p.start_stage(s);
        }
        p
    }

    /// The config written, nothing started yet.
    pub fn configured(name: &str, rep: &Replay) -> Pipeline {
        let scratch = Scratch::new(name);
        let port = free_port();
        let config = scratch.path("pipeline.toml");
        std::fs::write(&config, multi_process_config(port, &rep.source, &rep.world_from_sensor)).unwrap();
        Pipeline { config: config.display().to_string(), scratch, port, procs: BTreeMap::new() }
    }

    /// A router listening on `port`, linked with the routers at `peers` (ports), and waits until
    /// it accepts connections.
    pub fn start_router(&mut self, name: &str, port: u16, peers: &[u16]) {
        let listen = format!("tcp/127.0.0.1:{port}");
        let mut args = vec!["run".to_string(), "router".into(), "--config".into(), self.config.clone()];
        args.extend(["--listen".into(), listen]);
        for p in peers {
            args.extend(["--connect".into(), format!("tcp/127.0.0.1:{p}")]);
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        self.procs.insert(name.to_string(), spawn(&self.scratch, name, &args));
        wait_for_port(port, Duration::from_secs(20));
    }

    /// A stage, a client of the config's router.
    pub fn start_stage(&mut self, stage: &str) {
        self.start_stage_via(stage, &[]);
    }

    /// A stage, a client of the routers at `ports` (e.g. a fault proxy, or a redundant pair).
    pub fn start_stage_via(&mut self, stage: &str, ports: &[u16]) {
        let mut args = vec!["run", stage, "--config", &self.config, "--instance", stage];
        let connect: Vec<String> = ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect();
        for c in &connect {
            args.extend(["--connect", c.as_str()]);
        }
        let proc = spawn(&self.scratch, stage, &args);
        self.procs.insert(stage.to_string(), proc);
    }

    /// `anticipate replay` of `input` with this pipeline's config into the scratch file `out`.
    pub fn replay_file(&self, input: &Path, out: &str) -> PathBuf {
        let path = self.scratch.path(out);
        let o = Command::new(BIN)
            .args(["replay", "--config", &self.config, "--recording"])
            .arg(input)
            .arg("--out")
            .arg(&path)
            .output()
            .unwrap();
        assert!(o.status.success(), "replay of {}: {}", input.display(), String::from_utf8_lossy(&o.stderr));
        path
    }

    pub fn proc(&mut self, name: &str) -> &mut Proc {
        self.procs.get_mut(name).unwrap_or_else(|| panic!("no process `{name}`"))
    }

    /// Panics, with the logs, unless every process is still running.
    pub fn assert_all_running(&mut self, when: &str) {
        let stopped: Vec<String> =
            self.procs.iter_mut().filter_map(|(n, p)| (!p.killed && !p.is_running()).then(|| n.clone())).collect();
        assert!(stopped.is_empty(), "{when}: {stopped:?} stopped\n{}", self.logs());
    }

    pub fn logs(&self) -> String {
        self.procs.values().map(|p| format!("--- {} ---\n{}", p.name, p.log_text())).collect()
    }
}

pub async fn client(port: u16) -> Session {
    clients(&[port]).await
}

/// A client session listing several routers (a redundant pair); it waits at most 20 s for one.
pub async fn clients(ports: &[u16]) -> Session {
    let connect = ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect();
    let z = ZenohConfig { connect_timeout_ms: 20_000, ..ZenohConfig::new(ZenohMode::Client, vec![], connect) };
    anticipate_bus::open(&z).await.expect("test client session")
}

/// Receives until `done` says so or the deadline passes; panics with `what` on timeout.
pub async fn collect_until(sub: &Subscription, within: Duration, what: &str, mut done: impl FnMut(Received) -> bool) {
    let deadline = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(deadline, sub.recv_async()).await {
            Ok(Ok(s)) => {
                if done(Received::from(s)) {
                    return;
                }
            }
            Ok(Err(e)) => panic!("{what}: subscription closed: {e}"),
            Err(_) => panic!("{what}: not done within {within:?} (now {:.3})", now_s()),
        }
    }
}

/// Everything that arrives during `d`.
pub async fn drain_for(sub: &Subscription, d: Duration) -> Vec<Received> {
    let deadline = tokio::time::Instant::now() + d;
    let mut out = Vec::new();
    while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        out.push(Received::from(s));
    }
    out
}

/// A dataset folder of two recordings no model saw, in the shared CSV format: the embedded take
/// and its mirror image in time, two "people" (subjects s0, s1) with their own labels.
pub fn write_unseen_folder(scratch: &Scratch) -> std::path::PathBuf {
    write_take_folder(scratch, "unseen", &[("bend", false), ("unbend", true)])
}

/// A dataset folder of the embedded take in the shared CSV format: one recording and person
/// (`s0`, `s1`, …) per entry of `takes`, each the take as it is or (`true`) reversed in time,
/// labelled with the entry's name.
pub fn write_take_folder(scratch: &Scratch, folder: &str, takes: &[(&str, bool)]) -> std::path::PathBuf {
    let dir = scratch.path(folder);
    std::fs::create_dir_all(&dir).unwrap();
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let t = &rec.tracks[0];
    let mut index = String::from("file,subject,recording,action,split,frames,fps\n");
    for (k, &(name, rev)) in takes.iter().enumerate() {
        let mut csv = anticipate_data::layout::model_header();
        csv.push('\n');
        let frames: Vec<_> = if rev { t.frames.iter().rev().collect() } else { t.frames.iter().collect() };
        for (i, f) in frames.iter().enumerate() {
            csv.push_str(&format!("{:.4}", t.t_s[i]));
            for j in anticipate_core::skeleton::Joint::ALL {
                let p = f[j.index()];
                csv.push_str(&format!(",{:.4},{:.4},{:.4}", p.x, p.y, p.z));
            }
            csv.push('\n');
        }
        std::fs::write(dir.join(format!("{name}.csv")), csv).unwrap();
        index.push_str(&format!("{name}.csv,s{k},{name},{name},none,{},30\n", frames.len()));
    }
    std::fs::write(dir.join("index.csv"), index).unwrap();
    dir
}
