//! Live capture from a body-tracking driver's ROS 2 topic, over rmw_zenoh on the session the
//! pipeline already has: no bridge, no ROS install. The pure step turns one driver message into
//! skeleton messages; the adapter subscribes to the topic's key and declares the ROS 2 liveliness
//! tokens (node and subscription) — the Azure Kinect driver publishes only while it counts a
//! subscriber. Downstream stages cannot tell these skeletons from a replayed recording's.

use crate::adapter::{Health, ServeOptions};
use anticipate_bus::{declare_liveliness, now_s, put, BusError, Session};
use anticipate_core::config::{Ros2Driver, StageKind};
use anticipate_core::frames::sensor_frame;
use anticipate_core::messages::SkeletonMsg;
use anticipate_core::skeleton::skeleton_to_arrays;
use anticipate_ros2::drivers::{azure_kinect_bodies, zed_bodies};
use anticipate_ros2::msgs::{MarkerArray, ObjectsStamped};
use anticipate_ros2::rmw::{self, Endpoint, Node, RosType};
use std::time::Duration;
use tokio::sync::watch;

/// The pure part: driver messages in, skeleton messages out.
pub struct Ros2CaptureStage {
    pub driver: Ros2Driver,
    sensor: String,
    frame: String,
    rate_hz: f64,
    expect_frame: Option<String>,
}

/// One message's outcome: the skeletons, and each body (or the message) that was refused.
#[derive(Debug, Default)]
pub struct Captured {
    pub skeletons: Vec<SkeletonMsg>,
    /// (counter name, detail) per refused body.
    pub problems: Vec<(&'static str, String)>,
}

impl Ros2CaptureStage {
    pub fn new(driver: Ros2Driver, sensor: &str, rate_hz: f64, expect_frame: Option<String>) -> Self {
        Self { driver, sensor: sensor.into(), frame: sensor_frame(sensor), rate_hz, expect_frame }
    }

    /// One CDR payload received at `now_s`. Each body becomes `k<id>` (Azure Kinect) or `z<id>`
    /// (ZED); its `seq` is the grid
    /// index of the driver's stamp at the model rate, so a driver running slower than the model
    /// leaves gaps that predict bridges, and a dropped message is a gap, not a jump.
    pub fn step(&mut self, payload: &[u8], now_s: f64) -> Captured {
        let mut out = Captured::default();
        let decoded = match self.driver {
            Ros2Driver::AzureKinect => MarkerArray::decode(payload).map(|m| azure_kinect_bodies(&m)),
            Ros2Driver::Zed => ObjectsStamped::decode(payload).map(|m| zed_bodies(&m)),
        };
        let (bodies, problems) = match decoded {
            Ok(b) => b,
            Err(e) => {
                out.problems.push(("malformed", format!("{}: {e}", driver_type(self.driver).name)));
                return out;
            }
        };
        out.problems.extend(problems.into_iter().map(|p| ("rejected", format!("body {}: {}", p.id, p.reason))));
        for b in bodies {
            if let Some(want) = &self.expect_frame {
                if &b.frame_id != want {
                    out.problems
                        .push(("rejected", format!("body {}: frame `{}`, expected `{want}`", b.id, b.frame_id)));
                    continue;
                }
            }
            out.skeletons.push(SkeletonMsg {
                stamp_s: now_s,
                seq: (b.stamp_s * self.rate_hz).round().max(0.0) as u64,
                source_t_s: b.stamp_s,
                sensor: self.sensor.clone(),
                body: format!("{}{}", self.driver.body_prefix(), b.id),
                frame: self.frame.clone(),
                joints_m: skeleton_to_arrays(&b.joints_m),
                confidence: b.confidence,
            });
        }
        out
    }
}

/// The message type a driver publishes.
pub fn driver_type(d: Ros2Driver) -> RosType {
    match d {
        Ros2Driver::AzureKinect => rmw::MARKER_ARRAY,
        Ros2Driver::Zed => rmw::ZED_OBJECTS,
    }
}

/// Where the capture listens on the ROS 2 graph.
#[derive(Debug, Clone)]
pub struct Ros2Endpoint {
    pub domain_id: u32,
    pub topic: String,
    pub node_name: String,
}

/// Serves a ROS 2 capture until `stop` turns true.
pub async fn serve_ros2_capture(
    session: Session,
    opts: ServeOptions,
    mut stage: Ros2CaptureStage,
    ep: Ros2Endpoint,
    mut stop: watch::Receiver<bool>,
) -> Result<Health, BusError> {
    let ty = driver_type(stage.driver);
    let key = rmw::data_key(ep.domain_id, &ep.topic, &ty, None);
    let sub = anticipate_bus::subscribe(&session, &key).await?;
    let node = Node {
        domain: ep.domain_id,
        zid: session.zid().to_string(),
        node_id: 0,
        namespace: String::new(),
        name: ep.node_name.clone(),
    };
    let _node_token = declare_liveliness(&session, &node.token()).await?;
    let sub_token = node.endpoint_token(Endpoint::Subscription, 1, &ep.topic, &ty, &rmw::qos_keep_last(10));
    let _sub_token = declare_liveliness(&session, &sub_token).await?;
    let _token = declare_liveliness(&session, &opts.keys.liveliness("capture", &opts.instance)).await?;
    let about = crate::adapter::About::new(
        vec![anticipate_core::messages::Port { key: key.clone(), schema: ty.name.to_string(), version: 0 }],
        vec![crate::adapter::About::port::<SkeletonMsg>(opts.keys.all(anticipate_core::keys::Stream::Skeleton))],
    );
    let discovery = crate::adapter::Discovery::declare(&session, &opts, StageKind::Capture, about).await?;
    let mut health = Health::new(StageKind::Capture, &opts.instance);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(opts.health_period_s));
    tracing::info!(stage = "capture", key, "listening to the ROS 2 topic {} ({})", ep.topic, ty.name);
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = beat.tick() => {
                health.overflow(sub.take_overflowed());
                health.publish(&session, &opts.keys, vec![]).await
            }
            q = discovery.next() => discovery.answer(q, &mut health, None).await,
            r = sub.recv_async() => {
                let Ok(sample) = r else { break };
                health.counters.received += 1;
                let payload = sample.payload().to_bytes();
                let captured = stage.step(&payload, now_s());
                for (kind, detail) in captured.problems {
                    health.problem(kind, format!("on `{}`: {detail}", sample.key_expr()));
                }
                for m in &captured.skeletons {
                    health.sent(put::<SkeletonMsg>(&session, &opts.keys, m).await, &opts.link);
                }
            }
        }
    }
    health.publish(&session, &opts.keys, vec![]).await;
    Ok(health)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_ros2::msgs::{Header, Marker, Time};

    fn message(stamp_s: f64, frame: &str) -> Vec<u8> {
        let markers = (0..32)
            .map(|j| Marker {
                header: Header { stamp: Time::from_s(stamp_s), frame_id: frame.into() },
                id: 300 + j,
                position: [0.1 * j as f64, 0.0, 1.0],
                ..Default::default()
            })
            .collect();
        MarkerArray { markers }.encode()
    }

    #[test]
    fn driver_messages_become_skeletons_and_bad_ones_are_counted() {
        let mut st = Ros2CaptureStage::new(Ros2Driver::AzureKinect, "kinect0", 30.0, Some("depth_camera_link".into()));
        let c = st.step(&message(10.0, "depth_camera_link"), 100.0);
        assert!(c.problems.is_empty(), "{:?}", c.problems);
        let s = &c.skeletons[0];
        assert_eq!(
            (s.body.as_str(), s.sensor.as_str(), s.frame.as_str(), s.seq),
            ("k3", "kinect0", "sensor/kinect0", 300)
        );
        assert_eq!(s.stamp_s, 100.0);
        // Two frames later on the driver's clock: seq + 2 (a gap predict bridges).
        assert_eq!(st.step(&message(10.0 + 2.0 / 30.0, "depth_camera_link"), 100.1).skeletons[0].seq, 302);
        let c = st.step(&message(10.1, "camera_base"), 100.2);
        assert!(c.skeletons.is_empty() && c.problems[0].1.contains("expected `depth_camera_link`"), "{:?}", c.problems);
        let c = st.step(&message(10.1, "depth_camera_link")[..40], 100.3);
        assert_eq!(c.problems[0].0, "malformed");
        let c = st.step(b"\x00\x01\x00\x00garbage", 100.4);
        assert_eq!(c.problems[0].0, "malformed");
    }
}
