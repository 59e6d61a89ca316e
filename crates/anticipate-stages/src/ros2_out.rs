//! The pipeline's outputs as real ROS 2 topics over rmw_zenoh — the type hashes, the 33-byte
//! attachment and the liveliness tokens `ros2 topic list/echo`, RViz and Foxglove expect:
//!
//! | topic (under `ros2.namespace`) | type | what |
//! |---|---|---|
//! | `skeletons` | visualization_msgs/MarkerArray | per body: the observed skeleton of the moment (white, from the skeleton stream through `world_from_sensor`), the mean forecast at the horizon (blue), both hands' mean paths, a few sampled futures of the right hand (faint) |
//! | `targets` | visualization_msgs/MarkerArray | each reaching target of a body, its sphere's red and size growing with its probability, and the top target's name and probability |
//! | `zones` | visualization_msgs/MarkerArray | each zone, green to red with the probability of an intrusion within the horizon |
//! | `safety/state` | std_msgs/String | `clear`, `slow` or `stop` |
//! | `safety/speed_scale` | std_msgs/Float64 | the recommended speed scale in [0, 1] |

use crate::adapter::{Health, ServeOptions};
use anticipate_bus::{declare_liveliness, now_s, subscribe, subscribe_stream, BusError, Received, Session};
use anticipate_core::config::{PipelineConfig, Ros2OutConfig, StageKind, TargetConfig, ZoneConfig};
use anticipate_core::frames::Rigid;
use anticipate_core::keys::{Source, Stream};
use anticipate_core::messages::{ForecastMsg, IntentMsg, OccupancyMsg, SafetyMsg, SkeletonMsg, WireMessage};
use anticipate_core::safety::{SafetyState, BONES};
use anticipate_core::skeleton::{skeleton_from_arrays, Joint, Skeleton};
use anticipate_ros2::msgs::{encode_f64, encode_string, marker_type, Color, Header, Marker, MarkerArray, Time};
use anticipate_ros2::rmw::{self, Endpoint, Node, RosType};
use std::collections::BTreeMap;
use std::time::Duration;
use tokio::sync::watch;

/// Sampled futures drawn per body (a few are enough to see the spread).
const SAMPLES_DRAWN: usize = 5;

fn rgba(r: f32, g: f32, b: f32, a: f32) -> Color {
    Color { r, g, b, a }
}

/// Green (0) to red (1).
fn heat(p: f64) -> Color {
    let p = p.clamp(0.0, 1.0) as f32;
    rgba(p, 1.0 - p, 0.0, 0.35 + 0.5 * p)
}

/// A stable marker id per (body, part) so RViz replaces rather than accumulates.
fn marker_id(body_index: usize, part: i32) -> i32 {
    body_index as i32 * 100 + part
}

/// The topics, under `ros2.namespace`, in publisher-id order.
pub const TOPICS: [(&str, RosType); 5] = [
    ("skeletons", rmw::MARKER_ARRAY),
    ("targets", rmw::MARKER_ARRAY),
    ("zones", rmw::MARKER_ARRAY),
    ("safety/state", rmw::STRING),
    ("safety/speed_scale", rmw::FLOAT64),
];

/// The ROS topic name and the rmw_zenoh data key of topic `i` of [`TOPICS`].
pub fn topic_key(r: &Ros2OutConfig, i: usize) -> (String, String) {
    let (name, ty) = TOPICS[i];
    let topic = format!("{}/{name}", r.namespace.trim_end_matches('/'));
    let key = rmw::data_key(r.domain_id, &topic, &ty, Some(ty.hash));
    (topic, key)
}

/// The pure part: pipeline messages in, ROS 2 messages out.
pub struct Ros2Output {
    frame_id: String,
    targets: Vec<TargetConfig>,
    zones: Vec<ZoneConfig>,
    /// Bodies by first appearance, for stable marker ids; a forgotten body's slot is reused.
    bodies: Vec<Option<Source>>,
    /// Latest intrusion probability of each zone per body.
    zone_p: BTreeMap<Source, Vec<(String, f64)>>,
    world_from_sensor: BTreeMap<String, Rigid>,
    /// Each body's latest observed skeleton, world frame, with its stamp.
    observed: BTreeMap<Source, (f64, Skeleton)>,
}

/// An observed skeleton older than this beside a forecast is not drawn with it.
const OBSERVED_MAX_LAG_S: f64 = 0.5;

impl Ros2Output {
    pub fn from_config(cfg: &PipelineConfig) -> Self {
        Self {
            frame_id: cfg.ros2.frame_id.clone(),
            targets: cfg.targets.clone(),
            zones: cfg.zones.clone(),
            bodies: vec![],
            zone_p: BTreeMap::new(),
            world_from_sensor: cfg.sensors.iter().map(|(k, v)| (k.clone(), v.world_from_sensor.to_rigid())).collect(),
            observed: BTreeMap::new(),
        }
    }

    /// Keeps a body's latest skeleton (through its sensor's `world_from_sensor`; a sensor the
    /// configuration does not know is left out) for the next forecast's `observed` marker.
    pub fn observe(&mut self, s: &SkeletonMsg) {
        if let Some(world_from_sensor) = self.world_from_sensor.get(&s.sensor) {
            let joints = world_from_sensor.apply_skeleton(&skeleton_from_arrays(&s.joints_m));
            self.observed.insert(s.source(), (s.stamp_s, joints));
        }
    }

    fn body_index(&mut self, s: &Source) -> usize {
        if let Some(i) = self.bodies.iter().position(|b| b.as_ref() == Some(s)) {
            return i;
        }
        match self.bodies.iter().position(Option::is_none) {
            Some(i) => {
                self.bodies[i] = Some(s.clone());
                i
            }
            None => {
                self.bodies.push(Some(s.clone()));
                self.bodies.len() - 1
            }
        }
    }

    /// Frees a forgotten body's state; its marker ids go to the next new body.
    pub fn forget(&mut self, s: &Source) {
        self.observed.remove(s);
        self.zone_p.remove(s);
        if let Some(slot) = self.bodies.iter_mut().find(|b| b.as_ref() == Some(s)) {
            *slot = None;
        }
    }

    fn marker(&self, stamp_s: f64, ns: &str, id: i32, kind: i32) -> Marker {
        Marker {
            header: Header { stamp: Time::from_s(stamp_s), frame_id: self.frame_id.clone() },
            ns: ns.into(),
            id,
            kind,
            // Gone after a second without an update (a body that left the scene).
            lifetime: Time { sec: 1, nanosec: 0 },
            ..Default::default()
        }
    }

    /// Observed skeleton, the mean at the horizon, both hands' paths and a few samples.
    pub fn skeletons(&mut self, f: &ForecastMsg) -> MarkerArray {
        let b = self.body_index(&f.source());
        let bones = |frame: &dyn Fn(usize) -> [f64; 3]| -> Vec<[f64; 3]> {
            BONES.iter().flat_map(|(a, c)| [frame(a.index()), frame(c.index())]).collect()
        };
        let last = f.frames.saturating_sub(1);
        let mut future = self.marker(f.stamp_s, "forecast", marker_id(b, 1), marker_type::LINE_LIST);
        future.points = bones(&|j| f.mean_at(last, j));
        future.scale = [0.015; 3];
        future.color = rgba(0.2, 0.5, 1.0, 0.9);
        let mut out = vec![future];
        // The skeleton last seen, when it is of this moment (a forecast carries no past).
        if let Some((_, joints)) =
            self.observed.get(&f.source()).filter(|(t, _)| (f.stamp_s - t).abs() <= OBSERVED_MAX_LAG_S)
        {
            let mut observed = self.marker(f.stamp_s, "observed", marker_id(b, 0), marker_type::LINE_LIST);
            observed.points = bones(&|j| [joints[j].x, joints[j].y, joints[j].z]);
            observed.scale = [0.02; 3];
            out.insert(0, observed);
        }
        for (part, joint) in [(2, Joint::RHand), (3, Joint::LHand)] {
            let mut path = self.marker(f.stamp_s, "paths", marker_id(b, part), marker_type::LINE_STRIP);
            path.points = (0..f.frames).map(|k| f.mean_at(k, joint.index())).collect();
            path.scale = [0.01; 3];
            path.color = rgba(0.2, 0.5, 1.0, 0.9);
            out.push(path);
        }
        for s in 0..f.samples_m.len().min(SAMPLES_DRAWN) {
            let mut path = self.marker(f.stamp_s, "samples", marker_id(b, 10 + s as i32), marker_type::LINE_STRIP);
            path.points = (0..f.frames).map(|k| f.sample_at(s, k, Joint::RHand.index())).collect();
            path.scale = [0.005; 3];
            path.color = rgba(0.6, 0.6, 1.0, 0.4);
            out.push(path);
        }
        MarkerArray { markers: out }
    }

    /// The body's targets sized and coloured by probability, and the top one's label.
    pub fn targets(&mut self, i: &IntentMsg) -> MarkerArray {
        let b = self.body_index(&i.source());
        let mut out = Vec::new();
        for (k, t) in i.targets.iter().enumerate() {
            let Some(pos) = self.targets.iter().find(|c| c.id == t.id).map(|c| c.position_world_m) else { continue };
            let mut m = self.marker(i.stamp_s, "targets", marker_id(b, k as i32), marker_type::SPHERE);
            m.position = pos;
            m.scale = [0.05 + 0.15 * t.probability; 3];
            m.color = heat(t.probability);
            out.push(m);
        }
        if let Some(top) = &i.top {
            if let Some(pos) = self.targets.iter().find(|c| c.id == top.id).map(|c| c.position_world_m) {
                let mut m = self.marker(i.stamp_s, "target_labels", marker_id(b, 99), marker_type::TEXT_VIEW_FACING);
                m.position = [pos[0], pos[1], pos[2] + 0.15];
                m.scale = [0.0, 0.0, 0.06];
                m.text = format!("{}/{} → {} {:.2}", i.sensor, i.body, top.id, top.probability);
                out.push(m);
            }
        }
        MarkerArray { markers: out }
    }

    /// Every zone, coloured by the largest intrusion probability over the bodies.
    pub fn zones(&mut self, o: &OccupancyMsg) -> MarkerArray {
        self.zone_p.insert(o.source(), o.zones.iter().map(|z| (z.id.clone(), z.probability)).collect());
        let p = |id: &str| {
            self.zone_p.values().flat_map(|v| v.iter()).filter(|(z, _)| z == id).map(|(_, p)| *p).fold(0.0, f64::max)
        };
        let markers = self
            .zones
            .iter()
            .enumerate()
            .map(|(k, z)| {
                let mut m = self.marker(o.stamp_s, "zones", k as i32, marker_type::CUBE);
                match z {
                    ZoneConfig::Box { min_world_m: a, max_world_m: b, .. } => {
                        m.position = std::array::from_fn(|i| (a[i] + b[i]) / 2.0);
                        m.scale = std::array::from_fn(|i| b[i] - a[i]);
                    }
                    ZoneConfig::Cylinder { center_world_m: c, radius_m, z_min_m, z_max_m, .. } => {
                        m.kind = marker_type::CYLINDER;
                        m.position = [c[0], c[1], (z_min_m + z_max_m) / 2.0];
                        m.scale = [2.0 * radius_m, 2.0 * radius_m, z_max_m - z_min_m];
                    }
                    ZoneConfig::Sphere { center_world_m: c, radius_m, .. } => {
                        m.kind = marker_type::SPHERE;
                        m.position = *c;
                        m.scale = [2.0 * radius_m; 3];
                    }
                }
                m.color = heat(p(z.id()));
                m
            })
            .collect();
        MarkerArray { markers }
    }

    /// The safety state as a controller reads it.
    pub fn safety(m: &SafetyMsg) -> (Vec<u8>, Vec<u8>) {
        let state = match m.state {
            SafetyState::Clear => "clear",
            SafetyState::Slow => "slow",
            SafetyState::Stop => "stop",
        };
        (encode_string(state), encode_f64(m.speed_scale))
    }
}

/// One ROS 2 publisher: its key, sequence number and GID; puts carry the attachment.
struct RosPublisher {
    key: String,
    seq: i64,
    gid: [u8; 16],
}

impl RosPublisher {
    async fn put(&mut self, session: &Session, payload: Vec<u8>) -> Result<(), BusError> {
        self.seq += 1;
        let attachment = rmw::attachment(self.seq, (now_s() * 1e9) as i64, &self.gid);
        session.put(&self.key, payload).attachment(attachment).await.map_err(|e| BusError::Op {
            op: "put",
            key: self.key.clone(),
            reason: e.to_string(),
        })
    }
}

/// Serves the ROS 2 output until `stop` turns true.
pub async fn serve_ros2_out(
    session: Session,
    opts: ServeOptions,
    cfg: PipelineConfig,
    mut stop: watch::Receiver<bool>,
) -> Result<Health, BusError> {
    let mut out = Ros2Output::from_config(&cfg);
    let r = &cfg.ros2;
    let node = Node {
        domain: r.domain_id,
        zid: session.zid().to_string(),
        node_id: 0,
        namespace: r.namespace.clone(),
        name: r.node_name.clone(),
    };
    let mut tokens = vec![declare_liveliness(&session, &node.token()).await?];
    let zid = session.zid().to_le_bytes();
    let mut publishers = Vec::new();
    for (i, (_, ty)) in TOPICS.iter().enumerate() {
        let (topic, key) = topic_key(r, i);
        let qos = rmw::qos_keep_last(10);
        tokens.push(
            declare_liveliness(&session, &node.endpoint_token(Endpoint::Publisher, i as u32 + 1, &topic, ty, &qos))
                .await?,
        );
        let mut gid = [0u8; 16];
        gid[..zid.len().min(15)].copy_from_slice(&zid[..zid.len().min(15)]);
        gid[15] = i as u8 + 1;
        publishers.push(RosPublisher { key, seq: 0, gid });
    }
    let skeletons = subscribe_stream(&session, &opts.keys, Stream::Skeleton).await?;
    let mut forecasts = crate::adapter::Feed::open(
        &session,
        &opts.keys,
        Stream::Forecast,
        crate::adapter::neighbours_variant(&session, &opts.keys, opts.forecast_variant.clone()).await,
    )
    .await?;
    let variants = subscribe(&session, &opts.keys.scene("variant")).await?;
    let intents = subscribe_stream(&session, &opts.keys, Stream::Intent).await?;
    let occupancy = subscribe_stream(&session, &opts.keys, Stream::Occupancy).await?;
    let safety = subscribe(&session, &opts.keys.safety()).await?;
    let _token = declare_liveliness(&session, &opts.keys.liveliness("ros2", &opts.instance)).await?;
    use crate::adapter::About;
    use anticipate_core::messages::Port;
    let mut about = About::new(
        vec![
            About::port::<SkeletonMsg>(opts.keys.all(Stream::Skeleton)),
            About::port::<ForecastMsg>(opts.keys.all(Stream::Forecast)),
            About::port::<IntentMsg>(opts.keys.all(Stream::Intent)),
            About::port::<OccupancyMsg>(opts.keys.all(Stream::Occupancy)),
            Port { key: opts.keys.safety(), schema: SafetyMsg::SCHEMA.into(), version: SafetyMsg::VERSION },
        ],
        // ROS 2 types are versioned by their type hash, not a number: version 0.
        (0..TOPICS.len())
            .map(|i| Port { key: topic_key(r, i).1, schema: TOPICS[i].1.name.to_string(), version: 0 })
            .collect(),
    );
    about.scenes = vec![About::scene(&opts.keys, "variant")];
    let discovery = crate::adapter::Discovery::declare(&session, &opts, StageKind::Ros2, about).await?;
    let mut health = Health::new(StageKind::Ros2, &opts.instance);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(opts.health_period_s));
    // Bounded like every stage: message size, bodies held, silent bodies forgotten. No age
    // bound: this stage only translates, the robot-facing stages judge staleness.
    let mut intakes: [crate::adapter::Intake; 4] =
        std::array::from_fn(|_| crate::adapter::Intake::new(opts.keys.clone(), f64::INFINITY, opts.limits));
    tracing::info!(stage = "ros2", domain = r.domain_id, namespace = r.namespace, "publishing ROS 2 topics");
    loop {
        let (which, payload) = tokio::select! {
            _ = stop.changed() => break,
            q = discovery.next() => { discovery.answer(q, &mut health, forecasts.variant()).await; continue }
            _ = beat.tick() => {
                let now = now_s();
                let idle: Vec<Source> = intakes.iter_mut().flat_map(|i| i.forget_idle(now)).collect();
                for src in &idle {
                    out.forget(src);
                }
                health.forgot(&idle, opts.limits.forget_after_s);
                let dropped: u64 = [&skeletons, &intents, &occupancy, &safety].iter().map(|s| s.take_overflowed()).sum();
                health.overflow(dropped + forecasts.take_overflowed());
                health.publish(&session, &opts.keys, vec![]).await;
                continue
            }
            s = skeletons.recv_async() => {
                let Ok(s) = s else { break };
                health.counters.received += 1;
                match intakes[0].accept::<SkeletonMsg>(&Received::from(s), now_s()) {
                    Ok(m) => out.observe(&m),
                    Err((k, detail)) => health.problem(k, detail),
                }
                continue;
            }
            s = variants.recv_async() => {
                let Ok(s) = s else { break };
                health.counters.received += 1;
                let payload = Received::from(s).payload;
                crate::adapter::on_variant(&session, &opts.keys, &mut forecasts, &mut health, &payload).await?;
                continue;
            }
            s = forecasts.recv() => {
                let Ok(s) = s else { break };
                health.counters.received += 1;
                match intakes[1].accept::<ForecastMsg>(&Received::from(s), now_s()) {
                    Ok(f) => (0, out.skeletons(&f).encode()),
                    Err((k, detail)) => { health.problem(k, detail); continue }
                }
            }
            s = intents.recv_async() => {
                let Ok(s) = s else { break };
                health.counters.received += 1;
                match intakes[2].accept::<IntentMsg>(&Received::from(s), now_s()) {
                    Ok(i) => (1, out.targets(&i).encode()),
                    Err((k, detail)) => { health.problem(k, detail); continue }
                }
            }
            s = occupancy.recv_async() => {
                let Ok(s) = s else { break };
                health.counters.received += 1;
                match intakes[3].accept::<OccupancyMsg>(&Received::from(s), now_s()) {
                    Ok(o) => (2, out.zones(&o).encode()),
                    Err((k, detail)) => { health.problem(k, detail); continue }
                }
            }
            s = safety.recv_async() => {
                let Ok(s) = s else { break };
                health.counters.received += 1;
                match SafetyMsg::decode(&Received::from(s).payload) {
                    Ok(m) => {
                        let (state, scale) = Ros2Output::safety(&m);
                        let r = publishers[3].put(&session, state).await;
                        health.sent(r, &opts.link);
                        (4, scale)
                    }
                    Err(e) => { health.problem(e.kind(), e.to_string()); continue }
                }
            }
        };
        let r = publishers[which].put(&session, payload).await;
        health.sent(r, &opts.link);
    }
    drop(tokens);
    health.publish(&session, &opts.keys, vec![]).await;
    Ok(health)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::skeleton::JOINT_COUNT;

    fn forecast() -> ForecastMsg {
        let frames = 5;
        let mean: Vec<f32> = (0..frames * JOINT_COUNT).flat_map(|i| [i as f32 * 0.01, 0.0, 1.0]).collect();
        ForecastMsg {
            stamp_s: 10.0,
            seq: 1,
            source_t_s: 0.0,
            sensor: "k".into(),
            body: "b0".into(),
            frame: "world".into(),
            method: "m".into(),
            dt_s: 1.0 / 30.0,
            frames,
            variance_m2: vec![0.0; mean.len()],
            samples_m: vec![mean.clone(); 2],
            mean_m: mean,
        }
    }

    #[test]
    fn forecasts_become_skeleton_markers() {
        let cfg = PipelineConfig::from_toml_str(include_str!("../../../pipeline.toml"), "pipeline.toml").unwrap();
        let mut o = Ros2Output::from_config(&cfg);
        let f = forecast();
        // No skeleton seen yet: no observed marker (a forecast carries no past).
        let ns = |m: &MarkerArray| m.markers.iter().map(|m| m.ns.clone()).collect::<Vec<_>>();
        assert_eq!(ns(&o.skeletons(&f)), ["forecast", "paths", "paths", "samples", "samples"]);
        // A skeleton of the moment, in the sensor frame of `mocap0`, drawn in the world frame.
        let skeleton = SkeletonMsg {
            stamp_s: 9.97,
            seq: 0,
            source_t_s: 0.0,
            sensor: "mocap0".into(),
            body: "b0".into(),
            frame: "sensor/mocap0".into(),
            joints_m: std::array::from_fn(|j| [0.1 * j as f64, 0.2, 1.5]),
            confidence: [1.0; JOINT_COUNT],
        };
        let f = ForecastMsg { sensor: "mocap0".into(), ..f };
        o.observe(&skeleton);
        let m = o.skeletons(&f);
        assert_eq!(ns(&m), ["observed", "forecast", "paths", "paths", "samples", "samples"]);
        assert_eq!(m.markers[0].points.len(), 2 * BONES.len());
        let world_from_sensor = cfg.sensors["mocap0"].world_from_sensor.to_rigid();
        let want = world_from_sensor.apply_point(&nalgebra::Vector3::from(skeleton.joints_m[BONES[0].0.index()]));
        let got = m.markers[0].points[0];
        assert!((0..3).all(|i| (got[i] - want[i]).abs() < 1e-12), "{got:?} vs {want:?}");
        // The forecast is the mean at the horizon; the right hand's path its mean.
        assert_eq!(m.markers[1].points[0], f.mean_at(4, BONES[0].0.index()));
        assert_eq!(m.markers[2].points[4], f.mean_at(4, Joint::RHand.index()));
        // A skeleton long before the forecast is not of its moment.
        let late = ForecastMsg { stamp_s: 20.0, ..f.clone() };
        assert_eq!(o.skeletons(&late).markers[0].ns, "forecast");
        assert_eq!(m.markers[0].header.frame_id, "world");
        let again = MarkerArray::decode(&m.encode()).unwrap();
        assert_eq!(again, m);
        let (state, scale) = Ros2Output::safety(&SafetyMsg {
            stamp_s: 1.0,
            state: SafetyState::Slow,
            speed_scale: 0.4,
            reason: String::new(),
            min_separation_m: None,
            protective_distance_m: 0.5,
            human_speed_mps: 0.0,
            human_speed_source: anticipate_core::messages::SpeedSource::Forecast,
            bodies: vec![],
        });
        assert_eq!(anticipate_ros2::msgs::decode_string(&state).unwrap(), "slow");
        assert_eq!(anticipate_ros2::msgs::decode_f64(&scale).unwrap(), 0.4);
    }
}
