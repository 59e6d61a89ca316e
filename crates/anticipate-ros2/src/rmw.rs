//! rmw_zenoh's wire conventions (ROS 2 Jazzy and later): data keys, the required attachment,
//! liveliness tokens, and the RIHS01 type hashes of the types published here.
//! Facts: `../shared/notes/ros2-over-zenoh.md`; every hash is checked against the independent
//! `rosbags` package in `tests/ros2.rs`.

/// A ROS 2 message type: `pkg/msg/Name`, its RIHS01 hash (Jazzy), and its definition in the
/// concatenated `ros2msg` form MCAP's ROS 2 profile stores (as rosbags generates it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    pub name: &'static str,
    pub hash: &'static str,
    pub msgdef: &'static str,
}

impl RosType {
    /// The DDS type name rmw_zenoh puts in keys: `pkg::msg::dds_::Name_`.
    pub fn dds_name(&self) -> String {
        let mut parts = self.name.split('/');
        let (pkg, kind, ty) = (parts.next().unwrap_or(""), parts.next().unwrap_or("msg"), parts.next().unwrap_or(""));
        format!("{pkg}::{kind}::dds_::{ty}_")
    }
}

pub const STRING: RosType = RosType {
    name: "std_msgs/msg/String",
    hash: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    msgdef: include_str!("msgdefs/String.msg"),
};
pub const FLOAT64: RosType = RosType {
    name: "std_msgs/msg/Float64",
    hash: "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a",
    msgdef: include_str!("msgdefs/Float64.msg"),
};
pub const MARKER_ARRAY: RosType = RosType {
    name: "visualization_msgs/msg/MarkerArray",
    hash: "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
    msgdef: include_str!("msgdefs/MarkerArray.msg"),
};

/// The ZED wrapper's body tracking output (zed_msgs 5.x; the hash is of that definition).
pub const ZED_OBJECTS: RosType = RosType {
    name: "zed_msgs/msg/ObjectsStamped",
    hash: "RIHS01_0945160ef044aa44b86c8b0e5ae4ed5a8823259eafb37d67e9809efd589d3952",
    msgdef: include_str!("msgdefs/ObjectsStamped.msg"),
};

/// Every type this build knows.
pub const KNOWN: [RosType; 4] = [STRING, FLOAT64, MARKER_ARRAY, ZED_OBJECTS];

/// The parts of an rmw_zenoh data key: domain, topic (with its leading slash), DDS type name,
/// hash; None when the key is not one.
pub fn parse_data_key(key: &str) -> Option<(u32, String, String, String)> {
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() < 4 {
        return None;
    }
    let domain = parts[0].parse().ok()?;
    let (ty, hash) = (parts[parts.len() - 2], parts[parts.len() - 1]);
    if !ty.contains("::dds_::") || !hash.starts_with("RIHS") {
        return None;
    }
    Some((domain, format!("/{}", parts[1..parts.len() - 2].join("/")), ty.to_string(), hash.to_string()))
}

/// The known type of a DDS type name.
pub fn known_type(dds_name: &str) -> Option<RosType> {
    KNOWN.into_iter().find(|t| t.dds_name() == dds_name)
}

/// `topic` without its leading slash, as rmw_zenoh writes it in keys.
fn bare(topic: &str) -> &str {
    topic.trim_start_matches('/')
}

/// The data key of a topic. Subscribers may put `*` for the hash (`hash: None`).
pub fn data_key(domain: u32, topic: &str, ty: &RosType, hash: Option<&str>) -> String {
    format!("{domain}/{}/{}/{}", bare(topic), ty.dds_name(), hash.unwrap_or("*"))
}

/// A name inside a liveliness token: `/` written `%`, empty written `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".into()
    } else {
        name.replace('/', "%")
    }
}

/// Who we are on the ROS 2 graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    pub domain: u32,
    /// The Zenoh session id (hex).
    pub zid: String,
    pub node_id: u32,
    pub namespace: String,
    pub name: String,
}

/// Publisher (MP) or subscription (MS).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    Publisher,
    Subscription,
}

/// QoS as tokens write it, for keep-last `depth`, reliable, volatile (the defaults but depth).
pub fn qos_keep_last(depth: u32) -> String {
    format!("::,{depth}:,:,:,,")
}

impl Node {
    pub fn token(&self) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{}/NN/%/{}/{}",
            self.domain,
            self.zid,
            self.node_id,
            self.node_id,
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    pub fn endpoint_token(&self, kind: Endpoint, entity_id: u32, topic: &str, ty: &RosType, qos: &str) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{entity_id}/{}/%/{}/{}/{}/{}/{}/{qos}",
            self.domain,
            self.zid,
            self.node_id,
            match kind {
                Endpoint::Publisher => "MP",
                Endpoint::Subscription => "MS",
            },
            mangle(&self.namespace),
            mangle(&self.name),
            mangle(&format!("/{}", bare(topic))),
            ty.dds_name(),
            ty.hash
        )
    }
}

/// The 33-byte attachment every rmw_zenoh sample carries: sequence number (from 1), source time
/// (ns since the UNIX epoch), a length byte 16 and the publisher's GID.
pub fn attachment(seq: i64, stamp_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend(seq.to_le_bytes());
    a.extend(stamp_ns.to_le_bytes());
    a.push(16);
    a.extend(gid);
    a
}

/// The attachment's fields, or why it is not one.
pub fn parse_attachment(a: &[u8]) -> Result<(i64, i64, [u8; 16]), String> {
    if a.len() != 33 || a[16] != 16 {
        return Err(format!("attachment of {} bytes is not rmw_zenoh's (33, a GID of 16)", a.len()));
    }
    let i = |r: std::ops::Range<usize>| i64::from_le_bytes(a[r].try_into().expect("8 bytes"));
    Ok((i(0..8), i(8..16), a[17..33].try_into().expect("16 bytes")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_tokens_and_attachments() {
        assert_eq!(
            data_key(0, "/robot1/chatter", &STRING, Some(STRING.hash)),
            "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            data_key(3, "body_tracking_data", &MARKER_ARRAY, None),
            "3/body_tracking_data/visualization_msgs::msg::dds_::MarkerArray_/*"
        );
        let n = Node { domain: 0, zid: "ab12".into(), node_id: 4, namespace: String::new(), name: "anticipate".into() };
        assert_eq!(n.token(), "@ros2_lv/0/ab12/4/4/NN/%/%/anticipate");
        let t = n.endpoint_token(Endpoint::Subscription, 9, "/body_tracking_data", &MARKER_ARRAY, &qos_keep_last(10));
        assert!(t.starts_with("@ros2_lv/0/ab12/4/9/MS/%/%/anticipate/%body_tracking_data/visualization_msgs::msg::dds_::MarkerArray_/RIHS01_86cb"), "{t}");
        assert!(t.ends_with("/::,10:,:,:,,"), "{t}");
        let a = attachment(5, 1_700_000_000_123_456_789, &[7; 16]);
        assert_eq!(a.len(), 33);
        assert_eq!(parse_attachment(&a).unwrap(), (5, 1_700_000_000_123_456_789, [7; 16]));
        assert!(parse_attachment(&a[..32]).is_err());
        let key = data_key(0, "/anticipate/safety/state", &STRING, Some(STRING.hash));
        let (d, topic, ty, hash) = parse_data_key(&key).unwrap();
        assert_eq!(
            (d, topic.as_str(), known_type(&ty), hash.as_str()),
            (0, "/anticipate/safety/state", Some(STRING), STRING.hash)
        );
        assert!(parse_data_key("anticipate/lab/cam0/b0/skeleton").is_none());
    }
}
