//! Helpers for the system tests: the built binary as separate OS processes, a router on its own
//! loopback port per test, and a Zenoh client session for the test's own subscriptions.
#![allow(dead_code)]

use anticipate_bus::{now_s, Received, Session, Subscription};
use anticipate_core::config::{ZenohConfig, ZenohMode};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_anticipate");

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
}

impl Proc {
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
    pub fn kill(&mut self) {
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
    Proc { name: name.into(), child, log }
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

/// A pipeline config for separate processes: every stage a client of the router on `port`,
/// the shipped CVAE predicting with a few sampled futures.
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
health_period_s = 0.25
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
[[targets]]
id = "near"
position_world_m = [0.3, 0.0, 1.0]
sigma_m = 0.15
[[targets]]
id = "far"
position_world_m = [1.5, 1.0, 1.2]
sigma_m = 0.15
[safety]
deadline_s = 0.1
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

pub async fn client(port: u16) -> Session {
    let z = ZenohConfig {
        mode: ZenohMode::Client,
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        multicast_scouting: false,
    };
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
