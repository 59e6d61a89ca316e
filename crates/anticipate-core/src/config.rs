//! The pipeline configuration (`pipeline.toml`), as data, validated once at start-up.
//!
//! Every error names the offending key: TOML syntax and unknown or mistyped keys come from the
//! parser with line and column; semantic checks name the dotted key path.

use crate::frames::Rigid;
use crate::skeleton::Joint;
use serde::Deserialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: key `{key}`: {reason}")]
    Invalid { origin: String, key: String, reason: String },
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// First chunk after `anticipate/` in every key: one deployment (a lab, a cell).
    pub site: String,
    pub zenoh: ZenohConfig,
    /// For `anticipate run router`: a Zenoh session in router mode.
    #[serde(default)]
    pub router: RouterConfig,
    #[serde(default)]
    pub stages: StagesConfig,
    pub capture: CaptureConfig,
    #[serde(default)]
    pub sensors: BTreeMap<String, SensorConfig>,
    #[serde(default)]
    pub normalise: NormaliseConfig,
    #[serde(default)]
    pub predict: PredictConfig,
    #[serde(default)]
    pub intent: IntentConfig,
    #[serde(default)]
    pub occupancy: OccupancyConfig,
    #[serde(default)]
    pub safety: SafetyConfig,
    #[serde(default)]
    pub voxels: VoxelConfig,
    #[serde(default)]
    pub ros2: Ros2OutConfig,
    #[serde(default)]
    pub targets: Vec<TargetConfig>,
    #[serde(default)]
    pub zones: Vec<ZoneConfig>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZenohMode {
    Peer,
    Client,
    Router,
}

impl ZenohMode {
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohConfig {
    pub mode: ZenohMode,
    #[serde(default)]
    pub listen: Vec<String>,
    #[serde(default)]
    pub connect: Vec<String>,
    /// Multicast scouting finds peers on the LAN; off by default so a deployment talks only
    /// to the endpoints it names.
    #[serde(default)]
    pub multicast_scouting: bool,
    /// How long opening a session waits for the `connect` endpoints: -1 waits until one
    /// answers (a stage started before its router waits for it), 0 fails at once.
    #[serde(default = "default_connect_timeout_ms")]
    pub connect_timeout_ms: i64,
    /// A lost link is retried after this, doubling up to `connect_retry_max_ms`.
    #[serde(default = "default_connect_retry_init_ms")]
    pub connect_retry_init_ms: i64,
    #[serde(default = "default_connect_retry_max_ms")]
    pub connect_retry_max_ms: i64,
    /// A zenoh json5 file for what this file does not model (TLS certificates, access
    /// control, timeouts), merged under the keys above; relative paths from the working
    /// directory, as zenohd reads them. A key the file sets that this section owns (mode,
    /// endpoints, scouting, connect timeout and retry) is refused at start.
    #[serde(default)]
    pub config_file: Option<PathBuf>,
}

fn default_connect_timeout_ms() -> i64 {
    -1
}
fn default_connect_retry_init_ms() -> i64 {
    250
}
fn default_connect_retry_max_ms() -> i64 {
    1000
}

impl ZenohConfig {
    /// Explicit endpoints, multicast scouting off, the connect defaults above.
    pub fn new(mode: ZenohMode, listen: Vec<String>, connect: Vec<String>) -> Self {
        Self {
            mode,
            listen,
            connect,
            multicast_scouting: false,
            connect_timeout_ms: default_connect_timeout_ms(),
            connect_retry_init_ms: default_connect_retry_init_ms(),
            connect_retry_max_ms: default_connect_retry_max_ms(),
            config_file: None,
        }
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouterConfig {
    #[serde(default)]
    pub listen: Vec<String>,
    /// Other routers to link with (a redundant pair: each lists the other; see deploy/redundant).
    #[serde(default)]
    pub connect: Vec<String>,
    /// The router's own zenoh json5 file (its TLS identity, the access control list): as
    /// `zenoh.config_file`, which the router does not read.
    #[serde(default)]
    pub config_file: Option<PathBuf>,
}

impl PipelineConfig {
    /// The Zenoh settings of `anticipate run router`.
    pub fn router_zenoh(&self) -> ZenohConfig {
        ZenohConfig {
            mode: ZenohMode::Router,
            listen: self.router.listen.clone(),
            connect: self.router.connect.clone(),
            config_file: self.router.config_file.clone(),
            ..self.zenoh.clone()
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageKind {
    Capture,
    Normalise,
    Predict,
    Intent,
    Occupancy,
    Safety,
    Voxels,
    /// The pipeline's outputs as ROS 2 topics (rmw_zenoh), for RViz, Foxglove and controllers.
    Ros2,
}

impl StageKind {
    pub const ALL: [StageKind; 8] = [
        StageKind::Capture,
        StageKind::Normalise,
        StageKind::Predict,
        StageKind::Intent,
        StageKind::Occupancy,
        StageKind::Safety,
        StageKind::Voxels,
        StageKind::Ros2,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            StageKind::Capture => "capture",
            StageKind::Normalise => "normalise",
            StageKind::Predict => "predict",
            StageKind::Intent => "intent",
            StageKind::Occupancy => "occupancy",
            StageKind::Safety => "safety",
            StageKind::Voxels => "voxels",
            StageKind::Ros2 => "ros2",
        }
    }
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StagesConfig {
    /// Stages `anticipate up` runs in one process.
    pub up: Vec<StageKind>,
    /// Seconds between the health messages each stage publishes (also its heartbeat for the
    /// safety stage, see `safety.heartbeat_timeout_s`).
    #[serde(default = "default_health_period_s")]
    pub health_period_s: f64,
    /// A message whose time of validity is older than this (wall clock) is stale: counted, dropped.
    #[serde(default = "default_max_age_s")]
    pub max_age_s: f64,
    /// The most bodies one stage holds state for. A message of a new body past this is refused
    /// and counted (`refused_bodies`) until a body is forgotten; the safety stage says stop
    /// while it refuses one, since it cannot judge a person it does not track.
    #[serde(default = "default_max_bodies")]
    pub max_bodies: usize,
    /// A body with no message for this long is forgotten (its state freed, `forgotten`
    /// counted); at least `safety.forget_after_s`, which the robot-facing stages report until.
    #[serde(default = "default_stage_forget_after_s")]
    pub forget_after_s: f64,
    /// A message larger than this is refused before it is decoded (`oversize`). A forecast of
    /// 50 frames and 100 samples is 0.9 MB.
    #[serde(default = "default_max_message_bytes")]
    pub max_message_bytes: usize,
    /// The forecast variant the robot-facing stages consume at start (none: the live key);
    /// `anticipate promote` changes it at run time.
    #[serde(default)]
    pub forecast_variant: Option<String>,
}

fn default_max_bodies() -> usize {
    64
}
fn default_stage_forget_after_s() -> f64 {
    5.0
}
fn default_max_message_bytes() -> usize {
    4 << 20
}

fn default_health_period_s() -> f64 {
    0.1
}
fn default_max_age_s() -> f64 {
    0.5
}

impl Default for StagesConfig {
    fn default() -> Self {
        // Every stage but the ROS 2 output, which a lab without ROS 2 does not want on its bus.
        let up = StageKind::ALL.into_iter().filter(|k| *k != StageKind::Ros2).collect();
        Self {
            up,
            health_period_s: default_health_period_s(),
            max_age_s: 0.5,
            max_bodies: default_max_bodies(),
            forget_after_s: default_stage_forget_after_s(),
            max_message_bytes: default_max_message_bytes(),
            forecast_variant: None,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SourceConfig {
    /// The recording compiled into the binary (see `anticipate-data::embedded`).
    Embedded { name: String },
    /// One or more files, one person each, recorded together (shared CSV format or BVH).
    Files { paths: Vec<PathBuf> },
    /// All files of one `recording` of a dataset folder, through its `index.csv`.
    Dataset { dir: PathBuf, recording: String },
    /// An MCAP recording: `anticipate record`'s skeletons, or a rosbag2 MCAP of the Azure
    /// Kinect driver's `body_tracking_data`.
    Mcap { path: PathBuf },
    /// A body-tracking driver's ROS 2 topic, over rmw_zenoh (no ROS install): e.g.
    /// `{ kind = "ros2", driver = "azure_kinect", topic = "body_tracking_data" }`.
    Ros2 {
        driver: Ros2Driver,
        /// The topic (default: the driver's own).
        #[serde(default)]
        topic: Option<String>,
        /// ROS_DOMAIN_ID.
        #[serde(default)]
        domain_id: u32,
        /// The sensor frame the driver stamps (`header.frame_id`); a message in another frame is
        /// refused and counted. None: any (the transform is `[sensors.<id>] world_from_sensor`).
        #[serde(default)]
        frame_id: Option<String>,
        /// Our node's name on the ROS 2 graph.
        #[serde(default = "default_node_name")]
        node_name: String,
    },
}

fn default_node_name() -> String {
    "anticipate_capture".into()
}

/// Body-tracking drivers a capture stage can listen to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ros2Driver {
    /// `microsoft/Azure_Kinect_ROS_Driver` (also Orbbec Femto through it):
    /// `visualization_msgs/MarkerArray`, one marker per K4ABT joint, id = body·100 + joint.
    AzureKinect,
    /// `stereolabs/zed-ros2-wrapper` body tracking: `zed_msgs/ObjectsStamped`, BODY_34 or
    /// BODY_38, a detection confidence and tracking state per person.
    Zed,
}

impl Ros2Driver {
    pub fn default_topic(self) -> &'static str {
        match self {
            Ros2Driver::AzureKinect => "body_tracking_data",
            // The wrapper's default camera name and node.
            Ros2Driver::Zed => "/zed/zed_node/body_trk/skeletons",
        }
    }

    /// The `--source ros2:<name>` and config name.
    pub fn from_name(s: &str) -> Option<Ros2Driver> {
        match s {
            "azure_kinect" => Some(Ros2Driver::AzureKinect),
            "zed" => Some(Ros2Driver::Zed),
            _ => None,
        }
    }

    /// Body ids of this driver become `<prefix><id>`.
    pub fn body_prefix(self) -> &'static str {
        match self {
            Ros2Driver::AzureKinect => "k",
            Ros2Driver::Zed => "z",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureConfig {
    pub sensor: String,
    pub source: SourceConfig,
    #[serde(default = "one")]
    pub speed: f64,
    #[serde(default, rename = "loop")]
    pub looping: bool,
    /// Rate the recording is resampled to and published at (frames per second of source time).
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
}

fn one() -> f64 {
    1.0
}
fn default_rate_hz() -> f64 {
    30.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    pub world_from_sensor: RigidConfig,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidConfig {
    #[serde(default)]
    pub translation_m: [f64; 3],
    #[serde(default)]
    pub rotation_rpy_deg: [f64; 3],
}

impl RigidConfig {
    pub fn to_rigid(&self) -> Rigid {
        Rigid::from_translation_rpy_deg(self.translation_m, self.rotation_rpy_deg)
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormaliseConfig {
    /// Frames over which each body's bone lengths are estimated (running median).
    #[serde(default = "default_bone_window")]
    pub bone_length_frames: usize,
}

fn default_bone_window() -> usize {
    90
}

impl Default for NormaliseConfig {
    fn default() -> Self {
        Self { bone_length_frames: default_bone_window() }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictMethod {
    /// The temporal CVAE from `predict.model_dir`.
    Cvae,
    ConstantVelocity,
    ZeroVelocity,
}

impl PredictMethod {
    pub fn as_str(self) -> &'static str {
        match self {
            PredictMethod::Cvae => "cvae",
            PredictMethod::ConstantVelocity => "constant_velocity",
            PredictMethod::ZeroVelocity => "zero_velocity",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictConfig {
    #[serde(default = "default_method")]
    pub method: PredictMethod,
    #[serde(default = "default_frames")]
    pub past_frames: usize,
    #[serde(default = "default_frames")]
    pub future_frames: usize,
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// Frames over which the constant-velocity baseline averages the velocity (paper: 20).
    #[serde(default = "default_velocity_frames")]
    pub velocity_frames: usize,
    /// Sampled futures carried on each forecast (Alg. 1); baselines repeat their mean.
    #[serde(default)]
    pub samples: usize,
    /// The CVAE's model directory (relative paths: from the working directory).
    #[serde(default = "default_model_dir")]
    pub model_dir: PathBuf,
    /// Seed of the sampled futures.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Missing frames up to this long (source time) are interpolated instead of restarting the
    /// body's window (frames lost on a link hiccup or a router failover).
    #[serde(default = "default_max_gap_s")]
    pub max_gap_s: f64,
    /// A shadow candidate: publish on `…/forecast/<variant>` instead of the live key, which the
    /// robot-facing stages consume (until `anticipate promote <variant>` switches them).
    #[serde(default)]
    pub variant: Option<String>,
    /// Publish the mean forecasts of every queue of poses on `forecast_mean` before computing
    /// the sampled futures (what intent scores, ahead of what occupancy and safety wait for).
    #[serde(default)]
    pub mean_first: bool,
}
fn default_max_gap_s() -> f64 {
    0.5
}

fn default_model_dir() -> PathBuf {
    PathBuf::from("models/cvae")
}
fn default_seed() -> u64 {
    1
}

fn default_method() -> PredictMethod {
    PredictMethod::Cvae
}
fn default_frames() -> usize {
    50
}
fn default_velocity_frames() -> usize {
    20
}

impl Default for PredictConfig {
    fn default() -> Self {
        Self {
            method: default_method(),
            past_frames: 50,
            future_frames: 50,
            rate_hz: 30.0,
            velocity_frames: 20,
            samples: 0,
            model_dir: default_model_dir(),
            seed: default_seed(),
            max_gap_s: default_max_gap_s(),
            variant: None,
            mean_first: false,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntentConfig {
    /// The joint whose predicted path is scored against the targets.
    #[serde(default = "default_intent_joint")]
    pub joint: Joint,
    /// The most likely target counts as confident once its probability passes this and stays.
    #[serde(default = "default_threshold")]
    pub confidence_threshold: f64,
    /// The forecast frames the posterior scores (see `anticipate_core::intent`): e.g.
    /// `{ kind = "last", frames = 10 }`, `{ kind = "range", from_s = 1.0, to_s = 1.67 }`, or
    /// `{ kind = "all" }` (the paper's product over every frame).
    #[serde(default = "default_scoring_window")]
    pub frames: crate::intent::ScoringWindow,
    /// Log scores are divided by this, so a probability means what it says (fit by
    /// `anticipate eval reach` on training reaches; 1 = the plain product).
    #[serde(default = "default_temperature")]
    pub temperature: f64,
    /// The stream intent reads: `forecast` (any predictor's), or `forecast_mean`, the mean
    /// forecasts a predict stage with `predict.mean_first` sends ahead of its sampled ones.
    #[serde(default)]
    pub input: IntentInput,
}

/// What intent reads (`intent.input`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntentInput {
    #[default]
    Forecast,
    ForecastMean,
}

impl IntentInput {
    pub fn stream(self) -> crate::keys::Stream {
        match self {
            IntentInput::Forecast => crate::keys::Stream::Forecast,
            IntentInput::ForecastMean => crate::keys::Stream::ForecastMean,
        }
    }
}

/// Picked by `anticipate eval reach` (README, reach results): the last 10 forecast frames.
pub fn default_scoring_window() -> crate::intent::ScoringWindow {
    crate::intent::ScoringWindow::Last { frames: 10 }
}
/// Fit by `anticipate eval reach` on the training reaches of the shipped hand model
/// (`models/right_hand`: 11.2, over cuts from the first frame to the end).
pub fn default_temperature() -> f64 {
    11.2
}

impl IntentConfig {
    pub fn scoring(&self) -> crate::intent::Scoring {
        crate::intent::Scoring { window: self.frames, temperature: self.temperature }
    }
}

fn default_intent_joint() -> Joint {
    Joint::RHand
}
fn default_threshold() -> f64 {
    0.8
}

impl Default for IntentConfig {
    fn default() -> Self {
        Self {
            joint: default_intent_joint(),
            confidence_threshold: default_threshold(),
            frames: default_scoring_window(),
            temperature: default_temperature(),
            input: IntentInput::Forecast,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OccupancyConfig {
    /// A zone's earliest entry time is the first predicted frame whose entry probability
    /// reaches this.
    #[serde(default = "default_entry_probability")]
    pub entry_probability: f64,
}

fn default_entry_probability() -> f64 {
    0.5
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self { entry_probability: default_entry_probability() }
    }
}

/// The `ros2` stage: the pipeline's outputs as ROS 2 topics over rmw_zenoh.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2OutConfig {
    /// ROS_DOMAIN_ID.
    pub domain_id: u32,
    /// Topics are `<namespace>/skeletons`, `/targets`, `/zones`, `/safety/state`,
    /// `/safety/speed_scale`.
    pub namespace: String,
    /// `header.frame_id` of every marker: the pipeline's world frame as the ROS side names it.
    pub frame_id: String,
    pub node_name: String,
}

impl Default for Ros2OutConfig {
    fn default() -> Self {
        Self { domain_id: 0, namespace: "/anticipate".into(), frame_id: "world".into(), node_name: "anticipate".into() }
    }
}

/// The voxel grid of the `voxels` stage, world frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoxelConfig {
    pub resolution_m: f64,
    pub min_world_m: [f64; 3],
    pub max_world_m: [f64; 3],
    /// One grid per this many forecasts of a body (planners replan at a few hertz).
    pub every_forecasts: usize,
}

impl Default for VoxelConfig {
    fn default() -> Self {
        Self { resolution_m: 0.1, min_world_m: [-2.0, -2.0, 0.0], max_world_m: [2.0, 2.0, 2.2], every_forecasts: 5 }
    }
}

/// Speed and separation monitoring (decision support, not a certified safety function).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Inputs older than this, or a missing upstream stage, give an explicit stop.
    pub deadline_s: f64,
    pub robot_speed_mps: f64,
    pub reaction_time_s: f64,
    pub stopping_time_s: f64,
    pub stopping_distance_m: f64,
    /// C of ISO 13855 (reach over or through the protective field).
    pub intrusion_m: f64,
    /// Z_d: uncertainty of the human's position.
    pub human_uncertainty_m: f64,
    /// Z_r: uncertainty of the robot's position.
    pub robot_uncertainty_m: f64,
    /// The standard bound used when no fresh forecast gives the human's speed.
    pub human_speed_bound_mps: f64,
    /// Above S_p, the speed scale rises from 0 to 1 over this distance.
    pub slow_margin_m: f64,
    /// Radius of the capsules around the body's bones.
    pub body_radius_m: f64,
    /// A body without a skeleton or forecast for this long has left the scene.
    pub forget_after_s: f64,
    /// An upstream stage whose health message (its heartbeat) is older than this is hung: a
    /// stop. A stopped process keeps its liveliness token until the Zenoh lease (10 s).
    pub heartbeat_timeout_s: f64,
    /// A body in view without a fresh forecast is judged with the speed bound from its last
    /// seen pose, and the speed scale is at most this (never full speed).
    pub bound_max_speed_scale: f64,
    /// The robot as capsules in the world frame.
    pub robot: Vec<crate::safety::Capsule>,
    /// How far beyond `body_radius_m` the capsules of a forecast body reach in occupancy and the
    /// voxel grid: `sigmas` standard deviations of the forecast, `of` each bone or the frame.
    pub forecast_margin: crate::safety::ForecastMargin,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            deadline_s: 0.1,
            robot_speed_mps: 1.0,
            reaction_time_s: 0.1,
            stopping_time_s: 0.3,
            stopping_distance_m: 0.15,
            intrusion_m: 0.0,
            human_uncertainty_m: 0.05,
            robot_uncertainty_m: 0.02,
            human_speed_bound_mps: 1.6,
            slow_margin_m: 0.5,
            body_radius_m: 0.08,
            forget_after_s: 2.0,
            heartbeat_timeout_s: 1.0,
            bound_max_speed_scale: 0.5,
            robot: Vec::new(),
            forecast_margin: Default::default(),
        }
    }
}

impl SafetyConfig {
    pub fn ssm(&self) -> crate::safety::SsmParams {
        crate::safety::SsmParams {
            robot_speed_mps: self.robot_speed_mps,
            reaction_time_s: self.reaction_time_s,
            stopping_time_s: self.stopping_time_s,
            stopping_distance_m: self.stopping_distance_m,
            intrusion_m: self.intrusion_m,
            human_uncertainty_m: self.human_uncertainty_m,
            robot_uncertainty_m: self.robot_uncertainty_m,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetConfig {
    pub id: String,
    pub position_world_m: [f64; 3],
    /// Isotropic standard deviation of the target's position, metres.
    pub sigma_m: f64,
}

/// A zone in the world frame; `shape` selects the variant.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum ZoneConfig {
    /// Axis-aligned box.
    Box {
        id: String,
        min_world_m: [f64; 3],
        max_world_m: [f64; 3],
    },
    /// Vertical cylinder (axis along z).
    Cylinder {
        id: String,
        center_world_m: [f64; 2],
        radius_m: f64,
        z_min_m: f64,
        z_max_m: f64,
    },
    Sphere {
        id: String,
        center_world_m: [f64; 3],
        radius_m: f64,
    },
}

impl ZoneConfig {
    pub fn id(&self) -> &str {
        match self {
            ZoneConfig::Box { id, .. } | ZoneConfig::Cylinder { id, .. } | ZoneConfig::Sphere { id, .. } => id,
        }
    }

    pub fn zone(&self) -> crate::zones::Zone {
        use crate::zones::Zone;
        match self {
            ZoneConfig::Box { min_world_m, max_world_m, .. } => {
                Zone::Box { min_world_m: *min_world_m, max_world_m: *max_world_m }
            }
            ZoneConfig::Cylinder { center_world_m, radius_m, z_min_m, z_max_m, .. } => Zone::Cylinder {
                center_world_m: *center_world_m,
                radius_m: *radius_m,
                z_min_m: *z_min_m,
                z_max_m: *z_max_m,
            },
            ZoneConfig::Sphere { center_world_m, radius_m, .. } => {
                Zone::Sphere { center_world_m: *center_world_m, radius_m: *radius_m }
            }
        }
    }
}

impl PipelineConfig {
    /// Parses and validates; `origin` names the source in errors (a path, or "embedded").
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: PipelineConfig = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { origin: origin.to_string(), message: e.to_string() })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    pub fn world_from_sensor(&self, sensor: &str) -> Option<Rigid> {
        self.sensors.get(sensor).map(|s| s.world_from_sensor.to_rigid())
    }

    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, reason: String| ConfigError::Invalid {
            origin: origin.to_string(),
            key: key.to_string(),
            reason,
        };
        crate::keys::check_chunk(&self.site).map_err(|r| bad("site", r))?;
        for (i, ep) in self.zenoh.listen.iter().enumerate() {
            check_endpoint(ep).map_err(|r| bad(&format!("zenoh.listen[{i}]"), r))?;
        }
        for (i, ep) in self.router.listen.iter().enumerate() {
            check_endpoint(ep).map_err(|r| bad(&format!("router.listen[{i}]"), r))?;
        }
        for (i, ep) in self.router.connect.iter().enumerate() {
            check_endpoint(ep).map_err(|r| bad(&format!("router.connect[{i}]"), r))?;
        }
        for (i, ep) in self.zenoh.connect.iter().enumerate() {
            check_endpoint(ep).map_err(|r| bad(&format!("zenoh.connect[{i}]"), r))?;
        }
        // TLS needs certificates, which only a zenoh file gives.
        let needs_file = |eps: &[String], file: &Option<PathBuf>, key: &str| {
            match eps.iter().position(|e| e.starts_with("tls/")) {
            Some(i) if file.is_none() => Err(bad(
                &format!("{key}[{i}]"),
                format!("`{}` is TLS, which needs certificates: set the section's config_file to a zenoh json5 file with transport/link/tls (see deploy/secure)", eps[i]),
            )),
            _ => Ok(()),
        }
        };
        needs_file(&self.zenoh.listen, &self.zenoh.config_file, "zenoh.listen")?;
        needs_file(&self.zenoh.connect, &self.zenoh.config_file, "zenoh.connect")?;
        needs_file(&self.router.listen, &self.router.config_file, "router.listen")?;
        needs_file(&self.router.connect, &self.router.config_file, "router.connect")?;
        if self.zenoh.mode == ZenohMode::Client && self.zenoh.connect.is_empty() {
            return Err(bad("zenoh.connect", "client mode needs at least one endpoint to connect to".into()));
        }
        let z = &self.zenoh;
        if z.connect_timeout_ms < -1 {
            return Err(bad(
                "zenoh.connect_timeout_ms",
                format!("{} is below -1 (wait forever)", z.connect_timeout_ms),
            ));
        }
        if z.connect_retry_init_ms <= 0 {
            return Err(bad("zenoh.connect_retry_init_ms", format!("{} must be > 0", z.connect_retry_init_ms)));
        }
        if z.connect_retry_max_ms < z.connect_retry_init_ms {
            return Err(bad(
                "zenoh.connect_retry_max_ms",
                format!(
                    "{} is below zenoh.connect_retry_init_ms = {}",
                    z.connect_retry_max_ms, z.connect_retry_init_ms
                ),
            ));
        }
        positive(self.stages.health_period_s).map_err(|r| bad("stages.health_period_s", r))?;
        positive(self.stages.max_age_s).map_err(|r| bad("stages.max_age_s", r))?;
        if let Some(v) = &self.predict.variant {
            crate::keys::check_chunk(v).map_err(|r| bad("predict.variant", r))?;
        }
        if let Some(v) = &self.stages.forecast_variant {
            crate::keys::check_chunk(v).map_err(|r| bad("stages.forecast_variant", r))?;
        }
        if self.stages.max_bodies == 0 {
            return Err(bad("stages.max_bodies", "0: a stage must hold at least one body".into()));
        }
        if self.stages.max_message_bytes < 4096 {
            return Err(bad(
                "stages.max_message_bytes",
                format!("{} is below 4096 (one skeleton is ~1.5 kB)", self.stages.max_message_bytes),
            ));
        }
        positive(self.stages.forget_after_s).map_err(|r| bad("stages.forget_after_s", r))?;
        if self.stages.forget_after_s < self.safety.forget_after_s {
            return Err(bad(
                "stages.forget_after_s",
                format!(
                    "{} is below safety.forget_after_s = {}: stages would forget bodies the robot is still told about",
                    self.stages.forget_after_s, self.safety.forget_after_s
                ),
            ));
        }
        crate::keys::check_chunk(&self.capture.sensor).map_err(|r| bad("capture.sensor", r))?;
        if !self.sensors.contains_key(&self.capture.sensor) {
            return Err(bad(
                "capture.sensor",
                format!("no [sensors.{}] table gives its world_from_sensor", self.capture.sensor),
            ));
        }
        positive(self.capture.speed).map_err(|r| bad("capture.speed", r))?;
        positive(self.capture.rate_hz).map_err(|r| bad("capture.rate_hz", r))?;
        match &self.capture.source {
            SourceConfig::Files { paths } if paths.is_empty() => {
                return Err(bad("capture.source.paths", "needs at least one file".into()))
            }
            SourceConfig::Ros2 { topic: Some(t), .. }
                if t.trim_matches('/').is_empty() || t.contains(['*', '$', '#', '?']) =>
            {
                return Err(bad("capture.source.topic", format!("`{t}` is not a ROS 2 topic name")))
            }
            SourceConfig::Ros2 { node_name, .. } if node_name.is_empty() || node_name.contains(['/', '*', ' ']) => {
                return Err(bad("capture.source.node_name", format!("`{node_name}` is not a ROS 2 node name")))
            }
            _ => {}
        }
        for (name, s) in &self.sensors {
            crate::keys::check_chunk(name).map_err(|r| bad(&format!("sensors.{name}"), r))?;
            let w = &s.world_from_sensor;
            if !w.translation_m.iter().chain(&w.rotation_rpy_deg).all(|v| v.is_finite()) {
                return Err(bad(&format!("sensors.{name}.world_from_sensor"), "values must be finite".into()));
            }
        }
        if self.normalise.bone_length_frames == 0 {
            return Err(bad("normalise.bone_length_frames", "must be at least 1".into()));
        }
        let p = &self.predict;
        positive(p.rate_hz).map_err(|r| bad("predict.rate_hz", r))?;
        if (p.rate_hz - self.capture.rate_hz).abs() > 1e-9 {
            return Err(bad(
                "predict.rate_hz",
                format!(
                    "{} differs from capture.rate_hz = {}: the model needs frames at its own rate",
                    p.rate_hz, self.capture.rate_hz
                ),
            ));
        }
        if !(p.max_gap_s.is_finite() && p.max_gap_s >= 0.0) {
            return Err(bad("predict.max_gap_s", format!("{} must be a finite number ≥ 0", p.max_gap_s)));
        }
        if p.samples > 256 {
            return Err(bad("predict.samples", format!("{} is more than 256 sampled futures per forecast", p.samples)));
        }
        if p.future_frames == 0 || p.future_frames > 1000 {
            return Err(bad("predict.future_frames", "must be in 1..=1000".into()));
        }
        if p.velocity_frames == 0 || p.velocity_frames >= p.past_frames {
            return Err(bad(
                "predict.velocity_frames",
                format!("must be in 1..{} (below predict.past_frames)", p.past_frames),
            ));
        }
        if !(self.intent.temperature.is_finite() && self.intent.temperature > 0.0) {
            return Err(bad("intent.temperature", format!("{} must be a positive number", self.intent.temperature)));
        }
        match self.intent.frames {
            crate::intent::ScoringWindow::Last { frames: 0 } => {
                return Err(bad("intent.frames.frames", "must be at least 1".into()))
            }
            crate::intent::ScoringWindow::Range { from_s, to_s } if !(from_s >= 0.0 && to_s > from_s) => {
                return Err(bad("intent.frames", format!("range {from_s}..{to_s} s is empty or negative")))
            }
            _ => {}
        }
        if self.intent.input == IntentInput::ForecastMean && !self.predict.mean_first {
            return Err(bad(
                "intent.input",
                "`forecast_mean` is sent only by a predict stage with predict.mean_first = true: set it, or read `forecast`"
                    .into(),
            ));
        }
        let t = self.intent.confidence_threshold;
        if !(t > 0.0 && t < 1.0) {
            return Err(bad("intent.confidence_threshold", format!("{t} is not in (0, 1)")));
        }
        let e = self.occupancy.entry_probability;
        if !(e > 0.0 && e <= 1.0) {
            return Err(bad("occupancy.entry_probability", format!("{e} is not in (0, 1]")));
        }
        let r2 = &self.ros2;
        if !r2.namespace.starts_with('/') || r2.namespace.contains(['*', '$', '#', '?', ' ']) {
            return Err(bad(
                "ros2.namespace",
                format!("`{}` is not a ROS 2 namespace (starts with `/`)", r2.namespace),
            ));
        }
        if r2.node_name.is_empty() || r2.node_name.contains(['/', '*', ' ']) {
            return Err(bad("ros2.node_name", format!("`{}` is not a ROS 2 node name", r2.node_name)));
        }
        if r2.frame_id.is_empty() {
            return Err(bad("ros2.frame_id", "must name a frame".into()));
        }
        let vx = &self.voxels;
        positive(vx.resolution_m).map_err(|r| bad("voxels.resolution_m", r))?;
        if vx.every_forecasts == 0 {
            return Err(bad("voxels.every_forecasts", "must be at least 1".into()));
        }
        for k in 0..3 {
            let n = (vx.max_world_m[k] - vx.min_world_m[k]) / vx.resolution_m;
            if !(n.is_finite() && n >= 1.0 && n <= u16::MAX as f64) {
                return Err(bad(
                    "voxels.max_world_m",
                    format!("axis {k}: the grid must span 1..65535 voxels above min_world_m"),
                ));
            }
        }
        let sf = &self.safety;
        for (k, v) in [
            ("deadline_s", sf.deadline_s),
            ("human_speed_bound_mps", sf.human_speed_bound_mps),
            ("slow_margin_m", sf.slow_margin_m),
            ("forget_after_s", sf.forget_after_s),
            ("heartbeat_timeout_s", sf.heartbeat_timeout_s),
        ] {
            positive(v).map_err(|r| bad(&format!("safety.{k}"), r))?;
        }
        if sf.heartbeat_timeout_s < 2.0 * self.stages.health_period_s {
            return Err(bad(
                "safety.heartbeat_timeout_s",
                format!(
                    "{} s is less than two health periods (stages.health_period_s = {} s): every stage would look hung",
                    sf.heartbeat_timeout_s, self.stages.health_period_s
                ),
            ));
        }
        let m = sf.forecast_margin.sigmas;
        if !(0.0..=5.0).contains(&m) {
            return Err(bad("safety.forecast_margin.sigmas", format!("{m} is not in [0, 5] standard deviations")));
        }
        if !(0.0..1.0).contains(&sf.bound_max_speed_scale) {
            return Err(bad(
                "safety.bound_max_speed_scale",
                format!(
                    "{} is not in [0, 1): a body without a forecast must never be full speed",
                    sf.bound_max_speed_scale
                ),
            ));
        }
        for (k, v) in [
            ("robot_speed_mps", sf.robot_speed_mps),
            ("reaction_time_s", sf.reaction_time_s),
            ("stopping_time_s", sf.stopping_time_s),
            ("stopping_distance_m", sf.stopping_distance_m),
            ("intrusion_m", sf.intrusion_m),
            ("human_uncertainty_m", sf.human_uncertainty_m),
            ("robot_uncertainty_m", sf.robot_uncertainty_m),
            ("body_radius_m", sf.body_radius_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(&format!("safety.{k}"), format!("{v} must be a finite number ≥ 0")));
            }
        }
        for (i, c) in sf.robot.iter().enumerate() {
            if !(c.a_world_m.iter().chain(&c.b_world_m).all(|v| v.is_finite())
                && c.radius_m.is_finite()
                && c.radius_m >= 0.0)
            {
                return Err(bad(&format!("safety.robot[{i}]"), "ends must be finite and radius_m ≥ 0".into()));
            }
        }
        let mut ids = BTreeSet::new();
        for (i, tg) in self.targets.iter().enumerate() {
            crate::keys::check_chunk(&tg.id).map_err(|r| bad(&format!("targets[{i}].id"), r))?;
            if !ids.insert(tg.id.as_str()) {
                return Err(bad(&format!("targets[{i}].id"), format!("`{}` is used twice", tg.id)));
            }
            if !tg.position_world_m.iter().all(|v| v.is_finite()) {
                return Err(bad(&format!("targets[{i}].position_world_m"), "values must be finite".into()));
            }
            positive(tg.sigma_m).map_err(|r| bad(&format!("targets[{i}].sigma_m"), r))?;
        }
        validate_zones(&self.zones).map_err(|(key, reason)| bad(&key, reason))?;
        Ok(())
    }
}

/// Checks a zone set: unique valid ids, finite shapes of positive size. Errors name the key.
pub fn validate_zones(zones: &[ZoneConfig]) -> Result<(), (String, String)> {
    let mut ids = BTreeSet::new();
    for (i, z) in zones.iter().enumerate() {
        crate::keys::check_chunk(z.id()).map_err(|r| (format!("zones[{i}].id"), r))?;
        if !ids.insert(z.id()) {
            return Err((format!("zones[{i}].id"), format!("`{}` is used twice", z.id())));
        }
        match z {
            ZoneConfig::Cylinder { center_world_m, radius_m, z_min_m, z_max_m, .. } => {
                let finite = center_world_m.iter().chain([radius_m, z_min_m, z_max_m]).all(|v| v.is_finite());
                if !(finite && *radius_m > 0.0 && z_min_m < z_max_m) {
                    return Err((
                        format!("zones[{i}]"),
                        "a cylinder needs finite values, radius_m > 0 and z_min_m < z_max_m".into(),
                    ));
                }
            }
            ZoneConfig::Sphere { center_world_m, radius_m, .. } => {
                if !(center_world_m.iter().all(|v| v.is_finite()) && radius_m.is_finite() && *radius_m > 0.0) {
                    return Err((format!("zones[{i}]"), "a sphere needs a finite centre and radius_m > 0".into()));
                }
            }
            ZoneConfig::Box { min_world_m, max_world_m, .. } => {
                for k in 0..3 {
                    if !(min_world_m[k].is_finite() && max_world_m[k].is_finite() && min_world_m[k] < max_world_m[k]) {
                        return Err((
                            format!("zones[{i}].max_world_m"),
                            format!("axis {k}: max {} must be finite and above min {}", max_world_m[k], min_world_m[k]),
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

fn positive(v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("{v} must be a positive number"))
    }
}

/// Zenoh endpoints are `<protocol>/<address>` (e.g. `tcp/127.0.0.1:7447`).
fn check_endpoint(ep: &str) -> Result<(), String> {
    match ep.split_once('/') {
        Some((proto, addr)) if !proto.is_empty() && !addr.is_empty() => {
            if matches!(proto, "tcp" | "udp" | "tls") {
                Ok(())
            } else {
                Err(format!("`{ep}`: protocol `{proto}` is not built in (tcp, udp, tls)"))
            }
        }
        _ => Err(format!("`{ep}` is not an endpoint of the form <protocol>/<address>, e.g. tcp/127.0.0.1:7447")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
site = "lab"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:7447"]
[capture]
sensor = "k0"
source = { kind = "embedded", name = "mocapbank-bend" }
[sensors.k0]
world_from_sensor = { translation_m = [0, 0, 0], rotation_rpy_deg = [90, 0, 0] }
[[targets]]
id = "a"
position_world_m = [0.5, 0.0, 1.0]
sigma_m = 0.1
[[zones]]
id = "cell"
shape = "box"
min_world_m = [0, 0, 0]
max_world_m = [1, 1, 1]
"#;

    #[test]
    fn good_config_parses_with_defaults() {
        let c = PipelineConfig::from_toml_str(GOOD, "t.toml").unwrap();
        assert_eq!(c.predict.past_frames, 50);
        assert_eq!(c.stages.up.len(), 7);
        assert_eq!(c.intent.joint, Joint::RHand);
    }

    fn err(text: &str) -> String {
        PipelineConfig::from_toml_str(text, "t.toml").unwrap_err().to_string()
    }

    #[test]
    fn errors_name_the_key() {
        let e = err(&GOOD.replace("sigma_m = 0.1", "sigma_m = -1"));
        assert!(e.contains("targets[0].sigma_m"), "{e}");
        let e = err(&GOOD.replace("sensor = \"k0\"", "sensor = \"k1\""));
        assert!(e.contains("capture.sensor"), "{e}");
        let e = err(&GOOD.replace("max_world_m = [1, 1, 1]", "max_world_m = [1, -1, 1]"));
        assert!(e.contains("zones[0].max_world_m"), "{e}");
        let e = err(&GOOD.replace("tcp/127.0.0.1:7447", "127.0.0.1:7447"));
        assert!(e.contains("zenoh.listen[0]"), "{e}");
        let e = err(&format!("{GOOD}\n[predict]\nmethod = \"magic\"\n"));
        assert!(e.contains("magic") && e.contains("t.toml"), "{e}");
        let e = err(&GOOD.replace("[capture]", "[capture]\nspeeed = 2"));
        assert!(e.contains("speeed"), "{e}");
        let e = err(&format!("{GOOD}\n[safety.forecast_margin]\nsigmas = -1\n"));
        assert!(e.contains("safety.forecast_margin.sigmas"), "{e}");
        let e = err(&format!("{GOOD}\n[safety.forecast_margin]\nof = \"joint\"\n"));
        assert!(e.contains("joint") && e.contains("bone") && e.contains("t.toml"), "{e}");
    }

    /// Intent on the mean forecasts needs a predict stage that sends them: caught at start-up,
    /// naming the key, rather than an intent stage that hears nothing.
    #[test]
    fn intent_on_the_mean_forecasts_needs_predict_to_send_them() {
        let c = PipelineConfig::from_toml_str(GOOD, "t.toml").unwrap();
        assert_eq!((c.intent.input, c.predict.mean_first), (IntentInput::Forecast, false));
        let e = err(&format!(
            "{GOOD}
[intent]
input = \"forecast_mean\"
"
        ));
        assert!(e.contains("intent.input") && e.contains("predict.mean_first"), "{e}");
        let both = format!(
            "{GOOD}
[intent]
input = \"forecast_mean\"
[predict]
mean_first = true
"
        );
        let c = PipelineConfig::from_toml_str(&both, "t.toml").unwrap();
        assert_eq!(c.intent.input.stream(), crate::keys::Stream::ForecastMean);
        let e = err(&format!(
            "{GOOD}
[intent]
input = \"means\"
"
        ));
        assert!(e.contains("means") && e.contains("forecast_mean"), "{e}");
    }

    #[test]
    fn the_forecast_margin_defaults_to_each_bones_sigma() {
        use crate::safety::{ForecastMargin, MarginOf};
        let c = PipelineConfig::from_toml_str(GOOD, "t.toml").unwrap();
        assert_eq!(c.safety.forecast_margin, ForecastMargin { sigmas: 1.0, of: MarginOf::Bone });
        let c = PipelineConfig::from_toml_str(
            &format!("{GOOD}\n[safety.forecast_margin]\nsigmas = 2\nof = \"frame\"\n"),
            "t.toml",
        )
        .unwrap();
        assert_eq!(c.safety.forecast_margin, ForecastMargin { sigmas: 2.0, of: MarginOf::Frame });
    }
}
