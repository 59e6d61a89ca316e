//! Recordings of the bus as MCAP (the format ros2 bag, Foxglove, Lichtblick and the Rerun viewer
//! open): every key one channel. Our JSON messages are `json` with a JSON schema named after
//! theirs; the binary forecast and voxel grid keep their Zenoh encoding as message encoding;
//! rmw_zenoh keys of known ROS 2 types are `cdr` channels with a `ros2msg` schema on the ROS
//! topic (MCAP's ROS 2 profile). Reading back: the skeletons of a recording — ours, or an Azure
//! Kinect driver's `body_tracking_data` in a rosbag2 MCAP — as a [`Recording`] a capture replays.

use anticipate_core::messages::{SkeletonMsg, WireMessage};
use anticipate_core::skeleton::skeleton_from_arrays;
use anticipate_data::recording::Track;
use anticipate_data::Recording;
use anticipate_ros2::drivers::{azure_kinect_bodies, zed_bodies, BodyProblem, TrackedBody};
use anticipate_ros2::msgs::{MarkerArray, ObjectsStamped};
use anticipate_ros2::rmw;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {reason}")]
    Mcap { path: PathBuf, reason: String },
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> RecordError + '_ {
    move |e| RecordError::Mcap { path: path.to_path_buf(), reason: e.to_string() }
}

/// An MCAP file being written.
pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
    pub messages: u64,
    pub bytes: u64,
}

impl Recorder {
    pub fn create(path: &Path) -> Result<Recorder, RecordError> {
        let f = std::fs::File::create(path).map_err(|source| RecordError::Io { path: path.into(), source })?;
        let opts = mcap::WriteOptions::new().profile("ros2").compression(None);
        let writer = opts.create(BufWriter::new(f)).map_err(mcap_err(path))?;
        Ok(Recorder { path: path.into(), writer, channels: BTreeMap::new(), sequence: 0, messages: 0, bytes: 0 })
    }

    fn channel(&mut self, key: &str, encoding: &str) -> Result<u16, RecordError> {
        if let Some(&c) = self.channels.get(key) {
            return Ok(c);
        }
        let err = mcap_err(&self.path);
        let mut meta = BTreeMap::new();
        meta.insert("zenoh_key".to_string(), key.to_string());
        meta.insert("zenoh_encoding".to_string(), encoding.to_string());
        let id = match rmw::parse_data_key(key) {
            Some((_, topic, dds, _)) => match rmw::known_type(&dds) {
                Some(t) => {
                    let schema = self.writer.add_schema(t.name, "ros2msg", t.msgdef.as_bytes()).map_err(&err)?;
                    self.writer.add_channel(schema, &topic, "cdr", &meta).map_err(&err)?
                }
                None => self.writer.add_channel(0, &topic, "cdr", &meta).map_err(&err)?,
            },
            None if encoding.starts_with("application/json") => {
                // `application/json;anticipate/skeleton/v1` → a JSON schema named for it.
                let name = encoding.split_once(';').map_or("json", |(_, s)| s);
                let schema = self.writer.add_schema(name, "jsonschema", br#"{"type":"object"}"#).map_err(&err)?;
                self.writer.add_channel(schema, key, "json", &meta).map_err(&err)?
            }
            None => self.writer.add_channel(0, key, encoding, &meta).map_err(&err)?,
        };
        self.channels.insert(key.to_string(), id);
        Ok(id)
    }

    /// One message, stamped with the time it was received (ns since the UNIX epoch).
    pub fn record(&mut self, key: &str, encoding: &str, payload: &[u8], log_time_ns: u64) -> Result<(), RecordError> {
        let channel_id = self.channel(key, encoding)?;
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer.write_to_known_channel(&header, payload).map_err(mcap_err(&self.path))?;
        self.messages += 1;
        self.bytes += payload.len() as u64;
        Ok(())
    }

    pub fn finish(mut self) -> Result<(), RecordError> {
        self.writer.finish().map_err(mcap_err(&self.path))?;
        Ok(())
    }
}

/// One message read back.
#[derive(Debug, Clone)]
pub struct Recorded {
    pub topic: String,
    pub key: Option<String>,
    pub message_encoding: String,
    pub schema: Option<String>,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// Every message of an MCAP file, in log-time order.
pub fn read(path: &Path) -> Result<Vec<Recorded>, RecordError> {
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io { path: path.into(), source })?;
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).map_err(mcap_err(path))? {
        let m = m.map_err(mcap_err(path))?;
        out.push(Recorded {
            topic: m.channel.topic.clone(),
            key: m.channel.metadata.get("zenoh_key").cloned(),
            message_encoding: m.channel.message_encoding.clone(),
            schema: m.channel.schema.as_ref().map(|s| s.name.clone()),
            log_time_ns: m.log_time,
            data: match m.data {
                Cow::Borrowed(b) => b.to_vec(),
                Cow::Owned(b) => b,
            },
        });
    }
    out.sort_by_key(|m| m.log_time_ns);
    Ok(out)
}

type DriverBodies = Result<(Vec<TrackedBody>, Vec<BodyProblem>), anticipate_ros2::cdr::CdrError>;

/// A driver message's bodies into tracks `<prefix><id>`; how many things were refused.
fn driver_bodies(
    decoded: DriverBodies,
    prefix: &str,
    push: &mut impl FnMut(String, f64, anticipate_core::skeleton::Skeleton, [f32; 9]),
) -> usize {
    match decoded {
        Ok((bodies, problems)) => {
            for b in bodies {
                push(format!("{prefix}{}", b.id), b.stamp_s, b.joints_m, b.confidence);
            }
            problems.len()
        }
        Err(_) => 1,
    }
}

/// The persons of a recording, as a capture replays them: our skeleton messages (one track per
/// sensor/body, on the source clock), or a driver's topic in a rosbag2 MCAP — the Azure Kinect's
/// `body_tracking_data` or the ZED wrapper's `body_trk/skeletons` (one track per body id, on
/// the driver's stamps). Messages that do not decode are counted in the
/// returned number, not silently lost.
pub fn skeletons(path: &Path) -> Result<(Recording, usize), RecordError> {
    let mut tracks: BTreeMap<String, Track> = BTreeMap::new();
    let mut bad = 0;
    let mut push = |name: String, t: f64, frame: anticipate_core::skeleton::Skeleton, conf: [f32; 9]| {
        let tr = tracks.entry(name.clone()).or_insert_with(|| Track {
            name,
            layout: "recorded".into(),
            up: anticipate_data::layout::UpAxis::Z,
            t_s: vec![],
            frames: vec![],
            confidence: vec![],
        });
        if tr.t_s.last().is_none_or(|last| t > *last) {
            tr.t_s.push(t);
            tr.frames.push(frame);
            tr.confidence.push(conf);
        }
    };
    for m in read(path)? {
        if m.schema.as_deref() == Some("anticipate/skeleton/v1") {
            match SkeletonMsg::decode(&m.data) {
                Ok(s) => push(
                    format!("{}/{}", s.sensor, s.body),
                    s.source_t_s,
                    skeleton_from_arrays(&s.joints_m),
                    s.confidence,
                ),
                Err(_) => bad += 1,
            }
        } else if m.schema.as_deref() == Some(rmw::MARKER_ARRAY.name) && m.topic.ends_with("body_tracking_data") {
            let decoded = MarkerArray::decode(&m.data).map(|a| azure_kinect_bodies(&a));
            bad += driver_bodies(decoded, "k", &mut push);
        } else if m.schema.as_deref() == Some(rmw::ZED_OBJECTS.name) {
            let decoded = ObjectsStamped::decode(&m.data).map(|o| zed_bodies(&o));
            bad += driver_bodies(decoded, "z", &mut push);
        }
    }
    let name = path.file_stem().map_or("mcap".into(), |s| s.to_string_lossy().into_owned());
    Ok((Recording { name, tracks: tracks.into_values().collect() }, bad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::messages::SkeletonMsg;
    use anticipate_core::skeleton::skeleton_to_arrays;

    fn skeleton(seq: u64) -> SkeletonMsg {
        SkeletonMsg {
            stamp_s: 10.0 + seq as f64 / 30.0,
            seq,
            source_t_s: seq as f64 / 30.0,
            sensor: "cam0".into(),
            body: "b0".into(),
            frame: "sensor/cam0".into(),
            joints_m: std::array::from_fn(|j| [0.1 * j as f64, 0.01 * seq as f64, 1.0 + 1e-17 * seq as f64]),
            confidence: [1.0; 9],
        }
    }

    #[test]
    fn messages_and_skeletons_round_trip_and_a_broken_file_is_named() {
        let dir = std::env::temp_dir().join(format!("anticipate-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.mcap");
        let mut r = Recorder::create(&path).unwrap();
        for k in 0..5 {
            let s = skeleton(k);
            r.record("anticipate/lab/cam0/b0/skeleton", &SkeletonMsg::encoding(), &s.encode(), k * 1000).unwrap();
        }
        r.record(
            "anticipate/lab/cam0/b0/forecast",
            "application/octet-stream;anticipate/forecast/v1",
            b"\x01\x02",
            6000,
        )
        .unwrap();
        r.finish().unwrap();
        let all = read(&path).unwrap();
        assert_eq!(all.len(), 6);
        assert_eq!(all[0].schema.as_deref(), Some("anticipate/skeleton/v1"));
        assert_eq!(all[0].key.as_deref(), Some("anticipate/lab/cam0/b0/skeleton"));
        assert_eq!(
            (all[5].message_encoding.as_str(), all[5].data.as_slice()),
            ("application/octet-stream;anticipate/forecast/v1", &b"\x01\x02"[..])
        );
        let (rec, bad) = skeletons(&path).unwrap();
        assert_eq!((rec.tracks.len(), bad), (1, 0));
        let t = &rec.tracks[0];
        assert_eq!(t.name, "cam0/b0");
        assert_eq!(t.t_s.len(), 5);
        // Exactly the numbers recorded.
        assert_eq!(skeleton_to_arrays(&t.frames[4]), skeleton(4).joints_m);

        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("r.mcap"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
