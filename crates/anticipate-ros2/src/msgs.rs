//! The ROS 2 message types the pipeline reads and writes (Jazzy definitions), with their CDR
//! layout. Field order is the `.msg` order; nested types are inlined.

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// builtin_interfaces/Time (and Duration: the same layout).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_s(t: f64) -> Time {
        let sec = t.floor();
        Time { sec: sec as i32, nanosec: ((t - sec) * 1e9).round().min(999_999_999.0) as u32 }
    }
    pub fn as_s(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
    fn read(r: &mut CdrReader) -> Result<Time, CdrError> {
        Ok(Time { sec: r.i32()?, nanosec: r.u32()? })
    }
}

/// std_msgs/Header.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
    fn read(r: &mut CdrReader) -> Result<Header, CdrError> {
        Ok(Header { stamp: Time::read(r)?, frame_id: r.string()? })
    }
}

/// std_msgs/ColorRGBA.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Color {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

impl Color {
    fn write(&self, w: &mut CdrWriter) {
        [self.r, self.g, self.b, self.a].into_iter().for_each(|v| w.f32(v));
    }
    fn read(r: &mut CdrReader) -> Result<Color, CdrError> {
        Ok(Color { r: r.f32()?, g: r.f32()?, b: r.f32()?, a: r.f32()? })
    }
}

fn write3(w: &mut CdrWriter, v: [f64; 3]) {
    v.into_iter().for_each(|x| w.f64(x));
}
fn read3(r: &mut CdrReader) -> Result<[f64; 3], CdrError> {
    Ok([r.f64()?, r.f64()?, r.f64()?])
}

/// visualization_msgs/Marker types used here.
pub mod marker_type {
    pub const ARROW: i32 = 0;
    pub const CUBE: i32 = 1;
    pub const SPHERE: i32 = 2;
    pub const CYLINDER: i32 = 3;
    pub const LINE_STRIP: i32 = 4;
    pub const LINE_LIST: i32 = 5;
    pub const SPHERE_LIST: i32 = 7;
    pub const TEXT_VIEW_FACING: i32 = 9;
}

/// visualization_msgs/Marker actions.
pub mod marker_action {
    pub const ADD: i32 = 0;
    pub const DELETE: i32 = 2;
    pub const DELETEALL: i32 = 3;
}

/// visualization_msgs/Marker (Jazzy). The texture and mesh fields are carried empty on writing
/// and skipped on reading.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    pub kind: i32,
    pub action: i32,
    pub position: [f64; 3],
    /// x, y, z, w.
    pub orientation: [f64; 4],
    pub scale: [f64; 3],
    pub color: Color,
    pub lifetime: Time,
    pub frame_locked: bool,
    pub points: Vec<[f64; 3]>,
    pub colors: Vec<Color>,
    pub text: String,
}

impl Default for Marker {
    fn default() -> Self {
        Marker {
            header: Header::default(),
            ns: String::new(),
            id: 0,
            kind: marker_type::SPHERE,
            action: marker_action::ADD,
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            scale: [0.05; 3],
            color: Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 },
            lifetime: Time::default(),
            frame_locked: false,
            points: vec![],
            colors: vec![],
            text: String::new(),
        }
    }
}

impl Marker {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.ns);
        w.i32(self.id);
        w.i32(self.kind);
        w.i32(self.action);
        write3(w, self.position);
        self.orientation.into_iter().for_each(|x| w.f64(x));
        write3(w, self.scale);
        self.color.write(w);
        self.lifetime.write(w);
        w.bool(self.frame_locked);
        w.len(self.points.len());
        self.points.iter().for_each(|p| write3(w, *p));
        w.len(self.colors.len());
        self.colors.iter().for_each(|c| c.write(w));
        w.string(""); // texture_resource
        Header::default().write(w); // texture: sensor_msgs/CompressedImage header,
        w.string(""); // format,
        w.bytes(&[]); // data
        w.len(0); // uv_coordinates
        w.string(&self.text);
        w.string(""); // mesh_resource
        w.string(""); // mesh_file: filename,
        w.bytes(&[]); // data
        w.bool(false); // mesh_use_embedded_materials
    }

    fn read(r: &mut CdrReader) -> Result<Marker, CdrError> {
        let header = Header::read(r)?;
        let ns = r.string()?;
        let (id, kind, action) = (r.i32()?, r.i32()?, r.i32()?);
        let position = read3(r)?;
        let orientation = [r.f64()?, r.f64()?, r.f64()?, r.f64()?];
        let scale = read3(r)?;
        let color = Color::read(r)?;
        let lifetime = Time::read(r)?;
        let frame_locked = r.bool()?;
        let n = r.len(24)?;
        let points = (0..n).map(|_| read3(r)).collect::<Result<_, _>>()?;
        let n = r.len(16)?;
        let colors = (0..n).map(|_| Color::read(r)).collect::<Result<_, _>>()?;
        r.string()?; // texture_resource
        Header::read(r)?;
        r.string()?;
        r.bytes()?;
        let n = r.len(8)?;
        for _ in 0..n {
            r.f32()?;
            r.f32()?;
        }
        let text = r.string()?;
        r.string()?; // mesh_resource
        r.string()?;
        r.bytes()?;
        r.bool()?;
        Ok(Marker {
            header,
            ns,
            id,
            kind,
            action,
            position,
            orientation,
            scale,
            color,
            lifetime,
            frame_locked,
            points,
            colors,
            text,
        })
    }
}

/// visualization_msgs/MarkerArray.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

impl MarkerArray {
    pub const TYPE: &'static str = "visualization_msgs/msg/MarkerArray";
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.len(self.markers.len());
        self.markers.iter().for_each(|m| m.write(&mut w));
        w.finish()
    }
    pub fn decode(b: &[u8]) -> Result<MarkerArray, CdrError> {
        let mut r = CdrReader::new(b)?;
        // A marker takes well over 100 bytes on the wire.
        let n = r.len(100)?;
        Ok(MarkerArray { markers: (0..n).map(|_| Marker::read(&mut r)).collect::<Result<_, _>>()? })
    }
}

/// zed_msgs/Object (stereolabs/zed-ros2-interfaces 5.x), the fields body tracking fills; the
/// boxes and the 2D skeleton are read past (their values are not kept) and written as zeros.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ZedObject {
    pub label: String,
    /// The tracked person's id.
    pub label_id: i16,
    pub sublabel: String,
    /// Detection confidence, 1–99.
    pub confidence: f32,
    pub position: [f32; 3],
    pub tracking_available: bool,
    /// 0 OFF, 1 OK, 2 SEARCHING (occluded, estimated), 3 TERMINATE (last frame of the track).
    pub tracking_state: i8,
    pub action_state: i8,
    pub skeleton_available: bool,
    /// 0 BODY_18, 1 BODY_34, 2 BODY_38.
    pub body_format: i8,
    /// `skeleton_3d.keypoints`: 70 slots, the format's first 18/34/38 used; NaN where the SDK
    /// has no estimate.
    pub keypoints_3d: Vec<[f32; 3]>,
}

/// zed_msgs tracking states.
pub mod zed_tracking_state {
    pub const OFF: i8 = 0;
    pub const OK: i8 = 1;
    pub const SEARCHING: i8 = 2;
    pub const TERMINATE: i8 = 3;
}

/// Keypoint slots of a zed_msgs skeleton (fixed size whatever the body format).
pub const ZED_KEYPOINTS: usize = 70;

fn write_f32s(w: &mut CdrWriter, v: &[f32]) {
    v.iter().for_each(|x| w.f32(*x));
}
fn read_f32s<const N: usize>(r: &mut CdrReader) -> Result<[f32; N], CdrError> {
    let mut out = [0.0; N];
    for v in out.iter_mut() {
        *v = r.f32()?;
    }
    Ok(out)
}
/// Fixed arrays of fixed-size elements that are read past: `n` primitives of 4 bytes.
fn skip4(r: &mut CdrReader, n: usize) -> Result<(), CdrError> {
    (0..n).try_for_each(|_| r.u32().map(|_| ()))
}

impl ZedObject {
    fn write(&self, w: &mut CdrWriter) {
        w.string(&self.label);
        w.i16(self.label_id);
        w.string(&self.sublabel);
        w.f32(self.confidence);
        write_f32s(w, &self.position);
        write_f32s(w, &[0.0; 6]); // position_covariance
        write_f32s(w, &[0.0; 3]); // velocity
        w.bool(self.tracking_available);
        w.i8(self.tracking_state);
        w.i8(self.action_state);
        (0..8).for_each(|_| w.u32(0)); // bounding_box_2d: 4 corners of uint32[2]
        write_f32s(w, &[0.0; 24]); // bounding_box_3d: 8 corners of float32[3]
        write_f32s(w, &[0.0; 3]); // dimensions_3d
        w.bool(self.skeleton_available);
        w.i8(self.body_format);
        write_f32s(w, &[0.0; 8]); // head_bounding_box_2d
        write_f32s(w, &[0.0; 24]); // head_bounding_box_3d
        write_f32s(w, &[0.0; 3]); // head_position
        write_f32s(w, &[0.0; 2 * ZED_KEYPOINTS]); // skeleton_2d
        for k in 0..ZED_KEYPOINTS {
            write_f32s(w, &self.keypoints_3d.get(k).copied().unwrap_or([f32::NAN; 3]));
        }
    }
    fn read(r: &mut CdrReader) -> Result<ZedObject, CdrError> {
        let label = r.string()?;
        let label_id = r.i16()?;
        let sublabel = r.string()?;
        let confidence = r.f32()?;
        let position = read_f32s::<3>(r)?;
        skip4(r, 6 + 3)?; // position_covariance, velocity
        let tracking_available = r.bool()?;
        let tracking_state = r.i8()?;
        let action_state = r.i8()?;
        skip4(r, 8 + 24 + 3)?; // bounding_box_2d, bounding_box_3d, dimensions_3d
        let skeleton_available = r.bool()?;
        let body_format = r.i8()?;
        skip4(r, 8 + 24 + 3 + 2 * ZED_KEYPOINTS)?; // head boxes, head_position, skeleton_2d
        let keypoints_3d = (0..ZED_KEYPOINTS).map(|_| read_f32s::<3>(r)).collect::<Result<_, _>>()?;
        Ok(ZedObject {
            label,
            label_id,
            sublabel,
            confidence,
            position,
            tracking_available,
            tracking_state,
            action_state,
            skeleton_available,
            body_format,
            keypoints_3d,
        })
    }
}

/// zed_msgs/ObjectsStamped: what the ZED wrapper publishes on `…/body_trk/skeletons`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObjectsStamped {
    pub header: Header,
    pub objects: Vec<ZedObject>,
}

impl ObjectsStamped {
    pub const TYPE: &'static str = "zed_msgs/msg/ObjectsStamped";
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.len(self.objects.len());
        self.objects.iter().for_each(|o| o.write(&mut w));
        w.finish()
    }
    pub fn decode(b: &[u8]) -> Result<ObjectsStamped, CdrError> {
        let mut r = CdrReader::new(b)?;
        let header = Header::read(&mut r)?;
        // An object is over 1.5 kB on the wire (its two 70-keypoint skeletons alone).
        let n = r.len(1500)?;
        Ok(ObjectsStamped { header, objects: (0..n).map(|_| ZedObject::read(&mut r)).collect::<Result<_, _>>()? })
    }
}

/// std_msgs/String.
pub fn encode_string(s: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.string(s);
    w.finish()
}

pub fn decode_string(b: &[u8]) -> Result<String, CdrError> {
    CdrReader::new(b)?.string()
}

/// std_msgs/Float64.
pub fn encode_f64(v: f64) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.f64(v);
    w.finish()
}

pub fn decode_f64(b: &[u8]) -> Result<f64, CdrError> {
    CdrReader::new(b)?.f64()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marker_arrays_round_trip() {
        let m = Marker {
            header: Header { stamp: Time::from_s(12.25), frame_id: "depth_camera_link".into() },
            ns: "b".into(),
            id: 107,
            position: [0.1, -0.2, 1.5],
            points: vec![[1.0, 2.0, 3.0]],
            colors: vec![Color { r: 0.5, g: 0.0, b: 1.0, a: 1.0 }],
            text: "hand".into(),
            ..Default::default()
        };
        let a = MarkerArray { markers: vec![m.clone(), Marker { id: 108, ..m }] };
        let bytes = a.encode();
        assert_eq!(MarkerArray::decode(&bytes).unwrap(), a);
        for cut in [0, 3, 10, bytes.len() / 2, bytes.len() - 1] {
            assert!(MarkerArray::decode(&bytes[..cut]).is_err(), "truncated at {cut} decoded");
        }
        assert_eq!(decode_string(&encode_string("stop")).unwrap(), "stop");
        assert_eq!(decode_f64(&encode_f64(0.25)).unwrap(), 0.25);
        assert!((Time::from_s(12.25).as_s() - 12.25).abs() < 1e-9);
    }
}
