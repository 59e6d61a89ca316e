//! The secure lab profile (`deploy/secure/`) against a real router over real mutual TLS on
//! loopback, with certificates made by `anticipate certs` at test time: who can connect, what
//! each role's certificate may do under the access control list, the ACL traps of the notes,
//! and the whole pipeline running under it.
//!
//! A denial is silent in zenoh (the put returns Ok and goes nowhere), so every "cannot" below
//! is checked against a "can" sent after it along the same path: the allowed message arriving
//! shows the router forwarded everything before it that it was going to forward.

mod common;

use anticipate_bus::{subscribe, Received, Session, Subscription};
use anticipate_core::config::{ZenohConfig, ZenohMode};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{IntentMsg, SafetyMsg, WireMessage};
use anticipate_core::safety::SafetyState;
use common::*;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const ROLES: &str = "router,capture,stages,robot,stranger";
/// How long after the allowed message a denied one would have arrived by.
const GRACE: Duration = Duration::from_millis(300);

fn shipped(file: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/secure").join(file);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// One lab: its certificates, the shipped zenoh files pointed at them, a router on its own port.
struct Lab {
    scratch: Scratch,
    port: u16,
    config: String,
    router: Option<Proc>,
}

impl Lab {
    /// The shipped profile, with `edit_acl` applied to the router's file (identity: as shipped).
    fn start(name: &str, edit_acl: impl Fn(String) -> String) -> Lab {
        let scratch = Scratch::new(name);
        let port = free_port();
        let certs = scratch.path("certs");
        let make = |out: &Path, roles: &str| {
            let o = Command::new(BIN).args(["certs", "--out"]).arg(out).args(["--roles", roles]).output().unwrap();
            assert!(o.status.success(), "anticipate certs: {}", String::from_utf8_lossy(&o.stderr));
        };
        make(&certs, ROLES);
        // A second CA, foreign to the lab, with a leaf of a name the lab knows.
        make(&scratch.path("foreign"), "stages");
        let here = |text: String| text.replace("deploy/secure/certs/", &format!("{}/", certs.display()));
        for role in ["capture", "stages", "robot"] {
            std::fs::write(scratch.path(&format!("{role}.json5")), here(shipped(&format!("{role}.json5")))).unwrap();
        }
        let stages = here(shipped("stages.json5"));
        std::fs::write(
            scratch.path("stranger.json5"),
            stages.replace("stages.pem", "stranger.pem").replace("stages.key", "stranger.key"),
        )
        .unwrap();
        // Trusts the lab's router, but shows no certificate of its own.
        let nocert: String = stages
            .lines()
            .filter(|l| !l.contains("connect_certificate") && !l.contains("connect_private_key"))
            .collect::<Vec<_>>()
            .join("\n");
        std::fs::write(scratch.path("nocert.json5"), nocert).unwrap();
        // Trusts the lab's router, shows a leaf of another CA named `stages`.
        let foreign = stages
            .replace(&format!("{}/stages", certs.display()), &format!("{}/stages", scratch.path("foreign").display()));
        std::fs::write(scratch.path("foreign.json5"), foreign).unwrap();
        std::fs::write(scratch.path("router.json5"), edit_acl(here(shipped("router.json5")))).unwrap();

        let toml = shipped("lab.toml")
            .replace("tls/localhost:7447", &format!("tls/localhost:{port}"))
            .replace("tls/0.0.0.0:7447", &format!("tls/127.0.0.1:{port}"))
            .replace("deploy/secure/stages.json5", &scratch.path("stages.json5").display().to_string())
            .replace("deploy/secure/router.json5", &scratch.path("router.json5").display().to_string())
            .replace("model_dir = \"models/cvae\"", &format!("model_dir = \"{}\"", models_dir()))
            // Twice the speed: a full window sooner.
            .replace("speed = 1.0", "speed = 2.0");
        let config = scratch.path("lab.toml").display().to_string();
        std::fs::write(&config, toml).unwrap();
        let router = spawn(&scratch, "router", &["run", "router", "--config", &config]);
        wait_for_port(port, Duration::from_secs(20));
        Lab { scratch, port, config, router: Some(router) }
    }

    fn zenoh(&self, file: &str, endpoint: &str) -> ZenohConfig {
        ZenohConfig {
            connect_timeout_ms: 5000,
            config_file: Some(self.scratch.path(file)),
            ..ZenohConfig::new(ZenohMode::Client, vec![], vec![endpoint.to_string()])
        }
    }

    /// Opens a client with the zenoh file `file` (e.g. `robot.json5`); an error when the router
    /// refuses it (zenoh's own "exit on failure", so a refusal is an error, not a retry).
    async fn try_session(&self, file: &str, endpoint: &str) -> Result<Session, String> {
        let mut c = anticipate_bus::zenoh_config(&self.zenoh(file, endpoint)).map_err(|e| e.to_string())?;
        c.insert_json5("connect/exit_on_failure", "true").unwrap();
        zenoh::open(c).await.map_err(|e| e.to_string())
    }

    async fn session(&self, file: &str) -> Session {
        self.try_session(file, &format!("tls/localhost:{}", self.port))
            .await
            .unwrap_or_else(|e| panic!("{file}: {e}\n{}", self.logs()))
    }

    fn stage(&self, stage: &str, extra: &[&str]) -> Proc {
        let mut args = vec!["run", stage, "--config", &self.config, "--instance", stage];
        args.extend(extra);
        spawn(&self.scratch, stage, &args)
    }

    fn logs(&self) -> String {
        self.router.as_ref().map(|p| format!("--- router ---\n{}", p.log_text())).unwrap_or_default()
    }
}

async fn put(s: &Session, key: &str, payload: &str) {
    s.put(key, payload.as_bytes().to_vec()).await.unwrap();
}

/// Waits for `payload` on `sub`; returns every payload that came with or before it.
async fn until_payload(sub: &Subscription, payload: &str, what: &str) -> Vec<String> {
    let mut seen = Vec::new();
    collect_until(sub, Duration::from_secs(10), what, |r: Received| {
        seen.push(String::from_utf8_lossy(&r.payload).into_owned());
        seen.last().is_some_and(|p| p == payload)
    })
    .await;
    seen
}

async fn payloads_for(sub: &Subscription, d: Duration) -> Vec<String> {
    drain_for(sub, d).await.into_iter().map(|r| String::from_utf8_lossy(&r.payload).into_owned()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_lab_certificates_over_tls_can_connect() {
    let lab = Lab::start("secure-connect", |a| a);
    let tls = format!("tls/localhost:{}", lab.port);
    for (file, endpoint, who) in [
        ("nocert.json5", tls.as_str(), "a client without a certificate"),
        ("foreign.json5", tls.as_str(), "a certificate of a foreign CA"),
        ("stages.json5", &format!("tcp/127.0.0.1:{}", lab.port), "plain TCP"),
    ] {
        let r = lab.try_session(file, endpoint).await;
        assert!(r.is_err(), "{who} connected\n{}", lab.logs());
        eprintln!("{who}: refused ({})", r.err().unwrap().lines().next().unwrap_or(""));
    }
    // The same client with the lab's certificate does connect, so the refusals above are the
    // certificates' doing, not the router's absence.
    let s = lab.try_session("stages.json5", &tls).await.unwrap_or_else(|e| panic!("the lab's own certificate: {e}"));
    s.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_role_does_its_part_and_nothing_else() {
    let lab = Lab::start("secure-roles", |a| a);
    let (capture, stages, robot, stranger) = (
        lab.session("capture.json5").await,
        lab.session("stages.json5").await,
        lab.session("robot.json5").await,
        lab.session("stranger.json5").await,
    );
    let robot2 = lab.session("robot.json5").await;
    let keys = Keys::new("lab").unwrap();
    let skeleton = "anticipate/lab/k0/b1/skeleton";
    let stages_skeletons = subscribe(&stages, &keys.all(Stream::Skeleton)).await.unwrap();
    let stages_scene = subscribe(&stages, &keys.scene("*")).await.unwrap();
    let stages_health = subscribe(&stages, &keys.all_health()).await.unwrap();
    let robot_intents = subscribe(&robot, &keys.all(Stream::Intent)).await.unwrap();
    let robot2_safety = subscribe(&robot2, &keys.safety()).await.unwrap();
    let capture_intents = subscribe(&capture, &keys.all(Stream::Intent)).await.unwrap();
    let stranger_intents = subscribe(&stranger, &keys.all(Stream::Intent)).await.unwrap();
    let stranger_skeletons = subscribe(&stranger, &keys.all(Stream::Skeleton)).await.unwrap();
    let tokens = anticipate_bus::subscribe_liveliness(&stages, &keys.all_liveliness()).await.unwrap();
    // Declarations travel ahead of data; give them a moment to reach the router.
    tokio::time::sleep(Duration::from_millis(500)).await;

    // Skeletons: the robot's and the stranger's go nowhere, the capture host's arrive.
    put(&robot, skeleton, "robot's skeleton").await;
    put(&stranger, skeleton, "stranger's skeleton").await;
    tokio::time::sleep(GRACE).await;
    put(&capture, skeleton, "capture's skeleton").await;
    let seen = until_payload(&stages_skeletons, "capture's skeleton", "the capture host's skeleton").await;
    assert_eq!(seen, ["capture's skeleton"], "skeletons reached the stages from another role");

    // Safety: only the stages host may say it; the robot's own would be obeyed by a robot.
    put(&robot, &keys.safety(), "robot's safety").await;
    put(&stranger, &keys.safety(), "stranger's safety").await;
    tokio::time::sleep(GRACE).await;
    put(&stages, &keys.safety(), "stages' safety").await;
    let seen = until_payload(&robot2_safety, "stages' safety", "the stages host's safety message").await;
    assert_eq!(seen, ["stages' safety"], "a safety message from a role that may not send one");

    // Intents: the robot reads them; the capture host and the stranger do not.
    put(&stages, "anticipate/lab/k0/b1/intent", "intent").await;
    until_payload(&robot_intents, "intent", "an intent at the robot").await;
    assert_eq!(payloads_for(&capture_intents, GRACE).await, Vec::<String>::new(), "the capture host read an intent");
    assert_eq!(payloads_for(&stranger_intents, GRACE).await, Vec::<String>::new(), "the stranger read an intent");
    // A session always hears its own puts, nothing else reached the stranger.
    let heard = payloads_for(&stranger_skeletons, GRACE).await;
    assert!(heard.iter().all(|p| p == "stranger's skeleton"), "the stranger read skeletons: {heard:?}");

    // The scene: the robot's plain puts and its declared publisher's reach the stages; the
    // stranger's do not.
    put(&stranger, &keys.scene("targets"), "stranger's targets").await;
    tokio::time::sleep(GRACE).await;
    put(&robot, &keys.scene("targets"), "robot's targets").await;
    let publisher = robot.declare_publisher(keys.scene("zones")).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    publisher.put("robot's zones (declared publisher)".as_bytes().to_vec()).await.unwrap();
    let seen = until_payload(&stages_scene, "robot's zones (declared publisher)", "the robot's scene").await;
    assert_eq!(seen, ["robot's targets", "robot's zones (declared publisher)"]);

    // Health and liveliness: the capture host's own pass (a stage with neither is a stop);
    // another role's claim to be a stage does not.
    put(&robot, "anticipate/lab/@health/predict/fake", "robot's health").await;
    put(&capture, "anticipate/lab/@health/predict/fake", "capture's claim to be predict").await;
    tokio::time::sleep(GRACE).await;
    put(&capture, "anticipate/lab/@health/capture/c1", "capture's health").await;
    let seen = until_payload(&stages_health, "capture's health", "the capture host's health").await;
    assert_eq!(seen, ["capture's health"]);
    let _fake = robot.liveliness().declare_token("anticipate/lab/@stages/predict/fake").await.unwrap();
    let _stranger = stranger.liveliness().declare_token("anticipate/lab/@stages/capture/s1").await.unwrap();
    tokio::time::sleep(GRACE).await;
    let _real = capture.liveliness().declare_token("anticipate/lab/@stages/capture/c1").await.unwrap();
    let mut seen = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while !seen.iter().any(|k: &String| k.ends_with("capture/c1")) {
        let s =
            tokio::time::timeout_at(deadline, tokens.recv_async()).await.expect("the capture host's token").unwrap();
        seen.push(s.key_expr().to_string());
    }
    assert_eq!(seen, ["anticipate/lab/@stages/capture/c1"], "a token from a role that is not that stage");

    for s in [capture, stages, robot, robot2, stranger] {
        s.close().await.unwrap();
    }
}

/// The traps of the notes, each undone in a copy of the shipped list: the copy breaks exactly
/// what the shipped list's wording keeps working (the role test above).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_acl_traps_of_the_notes_break_what_the_profile_keeps() {
    let lab = Lab::start("secure-traps", |acl| {
        let broken = acl
            // `**` instead of naming the verbatim `@health` chunk.
            .replace("\"anticipate/lab/@health/**\",", "\"anticipate/lab/**\",")
            // A writer without egress declare_subscriber: its declared publishers drop at the
            // source; a reader with ingress declare_subscriber but no egress put reads nothing.
            .replace(
                "rules: [\"robot_reads\", \"robot_receives\", \"robot_writes\", \"robot_sees_its_readers\"]",
                "rules: [\"robot_reads\", \"robot_writes\"]",
            );
        assert_eq!(
            broken.matches("anticipate/lab/**").count(),
            2,
            "the shipped list changed its wording: update this test"
        );
        assert!(
            !broken.contains("\"robot_sees_its_readers\"]"),
            "the shipped list changed its wording: update this test"
        );
        broken
    });
    let (capture, stages, robot) =
        (lab.session("capture.json5").await, lab.session("stages.json5").await, lab.session("robot.json5").await);
    let keys = Keys::new("lab").unwrap();
    let stages_health = subscribe(&stages, &keys.all_health()).await.unwrap();
    let stages_skeletons = subscribe(&stages, &keys.all(Stream::Skeleton)).await.unwrap();
    let stages_scene = subscribe(&stages, &keys.scene("*")).await.unwrap();
    let robot_intents = subscribe(&robot, &keys.all(Stream::Intent)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;

    // `**` does not reach `@health`: the capture host's health is lost, its skeleton is not.
    put(&capture, "anticipate/lab/@health/capture/c1", "health").await;
    put(&capture, "anticipate/lab/k0/b1/skeleton", "skeleton").await;
    until_payload(&stages_skeletons, "skeleton", "the capture host's skeleton").await;
    assert_eq!(payloads_for(&stages_health, GRACE).await, Vec::<String>::new(), "`**` matched `@health`");

    // The robot's declared publisher drops at its source; its plain put after it passes.
    let publisher = robot.declare_publisher(keys.scene("zones")).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    publisher.put(b"declared".to_vec()).await.unwrap();
    put(&robot, &keys.scene("targets"), "plain").await;
    let seen = until_payload(&stages_scene, "plain", "the robot's plain put").await;
    assert_eq!(seen, ["plain"], "a declared publisher passed without egress declare_subscriber");

    // Ingress declare_subscriber without egress put: the robot reads nothing (the same intent
    // reaches it under the shipped list, in the role test).
    put(&stages, "anticipate/lab/k0/b1/intent", "intent").await;
    assert_eq!(payloads_for(&robot_intents, GRACE * 3).await, Vec::<String>::new(), "read without egress put");
    for s in [capture, stages, robot] {
        s.close().await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_whole_pipeline_runs_under_the_acl() {
    let lab = Lab::start("secure-pipeline", |a| a);
    let capture_file = lab.scratch.path("capture.json5").display().to_string();
    let mut procs: Vec<Proc> =
        ["safety", "intent", "occupancy", "predict", "normalise"].iter().map(|s| lab.stage(s, &[])).collect();
    procs.push(lab.stage("capture", &["--zenoh-config", &capture_file]));
    let logs = |procs: &[Proc]| {
        format!(
            "{}{}",
            lab.logs(),
            procs.iter().map(|p| format!("--- {} ---\n{}", p.name, p.log_text())).collect::<String>()
        )
    };
    let robot = lab.session("robot.json5").await;
    let keys = Keys::new("lab").unwrap();
    let intents = subscribe(&robot, &keys.all(Stream::Intent)).await.unwrap();
    let safety = subscribe(&robot, &keys.safety()).await.unwrap();
    let mut fresh = 0;
    collect_until(&intents, Duration::from_secs(90), &format!("20 intents at the robot\n{}", logs(&procs)), |r| {
        let i = IntentMsg::decode(&r.payload).expect("intent decodes");
        fresh += usize::from(i.stale_input_age_s.is_none() && !i.targets.is_empty());
        fresh >= 20
    })
    .await;
    // Every stage's token and heartbeat pass the list: once the safety stage has seen them all
    // (its start-up is a stop until then), it never stops for a missing or silent stage.
    collect_until(
        &safety,
        Duration::from_secs(30),
        &format!("a safety message other than stop\n{}", logs(&procs)),
        |r| SafetyMsg::decode(&r.payload).unwrap().state != SafetyState::Stop,
    )
    .await;
    // The next 30 safety messages (a bound on the wait, not on their rate: a loaded machine
    // slows the stream, and that is not what this test is about).
    let mut msgs: Vec<SafetyMsg> = Vec::new();
    collect_until(&safety, Duration::from_secs(60), &format!("30 safety messages\n{}", logs(&procs)), |r| {
        msgs.push(SafetyMsg::decode(&r.payload).unwrap());
        msgs.len() >= 30
    })
    .await;
    let upstream: Vec<&SafetyMsg> =
        msgs.iter().filter(|m| m.state == SafetyState::Stop && m.reason.contains("upstream stage")).collect();
    assert!(
        upstream.is_empty(),
        "stops for a stage the ACL hid: {:?}\n{}",
        upstream.first().map(|m| &m.reason),
        logs(&procs)
    );
    // Discovery under the list: from the stages host, `status` hears every stage, capture too.
    let o = run_within(&["status", "--config", &lab.config, "--json"], Duration::from_secs(60));
    assert!(o.status.success(), "status under the ACL: {}\n{}", String::from_utf8_lossy(&o.stderr), logs(&procs));
    let listed: Vec<String> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| anticipate_core::messages::StageInfoMsg::decode(l.as_bytes()).ok())
        .map(|i| i.stage)
        .collect();
    for s in ["capture", "normalise", "predict", "intent", "occupancy", "safety"] {
        assert!(listed.iter().any(|l| l == s), "status under the ACL did not hear {s}: {listed:?}");
    }
    let stopped: Vec<String> = procs.iter_mut().filter_map(|p| (!p.is_running()).then(|| p.name.clone())).collect();
    assert!(stopped.is_empty(), "{stopped:?} stopped\n{}", logs(&procs));
    robot.close().await.unwrap();
}

#[test]
fn a_wrong_zenoh_file_fails_at_start_naming_its_path_and_key() {
    let scratch = Scratch::new("secure-badfile");
    let run = |toml: &str| {
        let config = scratch.path("p.toml");
        std::fs::write(&config, toml).unwrap();
        let o = Command::new(BIN).args(["run", "normalise", "--config"]).arg(&config).output().unwrap();
        assert!(!o.status.success(), "started with {toml}");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let base = |zenoh_extra: &str| {
        format!(
            "site = \"lab\"\n[zenoh]\nmode = \"client\"\nconnect = [\"tls/localhost:{}\"]\n{zenoh_extra}\n[capture]\nsensor = \"k\"\nsource = {{ kind = \"embedded\", name = \"mocapbank-bend\" }}\n[sensors.k]\nworld_from_sensor = {{ translation_m = [0.0, 0.0, 0.0], rotation_rpy_deg = [0.0, 0.0, 0.0] }}\n",
            free_port()
        )
    };
    // TLS without a file for its certificates.
    let e = run(&base(""));
    assert!(e.contains("zenoh.connect[0]") && e.contains("config_file"), "{e}");
    // An unreadable file.
    let missing = scratch.path("nowhere.json5");
    let e = run(&base(&format!("config_file = \"{}\"", missing.display())));
    assert!(e.contains(&missing.display().to_string()) && e.contains("cannot read"), "{e}");
    // A key pipeline.toml owns.
    let owned = scratch.path("owned.json5");
    std::fs::write(&owned, "{ connect: { endpoints: [\"tcp/10.0.0.1:7447\"] } }").unwrap();
    let e = run(&base(&format!("config_file = \"{}\"", owned.display())));
    assert!(e.contains(&owned.display().to_string()) && e.contains("connect/endpoints"), "{e}");
    // A certificate file that is not there.
    let cert = scratch.path("cert.json5");
    std::fs::write(&cert, "{ transport: { link: { tls: { root_ca_certificate: \"/nonexistent/ca.pem\" } } } }")
        .unwrap();
    let e = run(&base(&format!("config_file = \"{}\"", cert.display())));
    assert!(e.contains("transport/link/tls/root_ca_certificate") && e.contains("/nonexistent/ca.pem"), "{e}");
    // A key zenoh does not know.
    let unknown = scratch.path("unknown.json5");
    std::fs::write(&unknown, "{ transport: { link: { tls: { root_ca_certficate: \"ca.pem\" } } } }").unwrap();
    let e = run(&base(&format!("config_file = \"{}\"", unknown.display())));
    assert!(e.contains(&unknown.display().to_string()) && e.contains("root_ca_certficate"), "{e}");
}
