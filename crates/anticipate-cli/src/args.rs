use crate::train::TrainArgs;
use anticipate_core::config::{PipelineConfig, SourceConfig, ZenohMode};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

/// anticipate: anticipates what the person beside a robot will do next.
#[derive(Parser, Debug)]
#[command(name = "anticipate", version)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Runs the stages of `stages.up` in one process (default: the embedded recording and scene).
    Up {
        #[command(flatten)]
        common: Common,
        /// Stop after this many seconds (default: run until Ctrl-C).
        #[arg(long = "duration", value_name = "SECONDS")]
        duration_s: Option<f64>,
        /// Replay speed of the capture stage (overrides capture.speed).
        #[arg(long)]
        speed: Option<f64>,
    },
    /// Runs one stage as its own process: capture, normalise, predict, intent, occupancy, or
    /// router (a Zenoh router for multi-process layouts).
    Run {
        stage: String,
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        capture: CaptureOverrides,
        #[command(flatten)]
        predict: PredictOverrides,
    },
    /// Switches the robot-facing stages (intent, occupancy, voxels, safety, ros2) to consume
    /// a shadow predictor's forecasts (`run predict --variant NAME`), or back to the live key
    /// with `--live`, at run time and without a gap (`scene/variant`).
    Promote {
        /// The variant to consume.
        #[arg(required_unless_present = "live")]
        variant: Option<String>,
        /// Back to the live forecast key.
        #[arg(long, conflicts_with = "variant")]
        live: bool,
        #[command(flatten)]
        common: Common,
    },
    /// Scores every forecast variant live against the true future on the pose stream: rolling
    /// mean per-joint position error per variant, body and horizon (Fig. 5 on the person in the
    /// cell), printed and published on `anticipate/<site>/compare`.
    Compare {
        #[command(flatten)]
        common: Common,
        /// Seconds of forecasts the rolling error covers.
        #[arg(long, default_value_t = 10.0)]
        window: f64,
        /// Seconds between reports.
        #[arg(long, default_value_t = 1.0)]
        every: f64,
        #[arg(long = "duration", value_name = "SECONDS")]
        duration_s: Option<f64>,
    },
    /// Lists the running pipeline from the stages' own answers on `@stages`: which stages and
    /// instances, where, which predictors and models, uptime and counters; exits non-zero when
    /// a stage's message versions do not fit its neighbours'.
    Status {
        #[command(flatten)]
        common: Common,
        /// Seconds to wait for answers.
        #[arg(long, default_value_t = 2.0)]
        timeout: f64,
        /// The answers as JSON, one object per stage.
        #[arg(long)]
        json: bool,
    },
    /// Records keys of the bus (default: every data, scene and safety key of the site, and the
    /// ROS 2 topics of domain 0) to an MCAP file until Ctrl-C or `--duration`.
    Record {
        #[command(flatten)]
        common: Common,
        #[arg(long)]
        out: PathBuf,
        /// Key expressions to record.
        keys: Vec<String>,
        #[arg(long = "duration", value_name = "SECONDS")]
        duration_s: Option<f64>,
    },
    /// Replays a recording (capture.source, or `--recording FILE`, an MCAP included) through
    /// normalise, predict, intent and occupancy in lockstep, as fast as the CPU allows and with
    /// no bus, into an MCAP file: bit-identical for the same input, config and seed.
    Replay {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        capture: CaptureOverrides,
        #[arg(long)]
        out: PathBuf,
        /// Seed of the forecast samples (overrides predict.seed).
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Draws one moment of an MCAP recording (`record` or `replay`): observed skeletons, mean
    /// futures, samples, targets, zones and the robot, top and side views, as PNG and SVG; the
    /// scene comes from the configuration.
    Render {
        #[command(flatten)]
        common: Common,
        file: PathBuf,
        /// Seconds after the recording's first message.
        #[arg(long = "at", value_name = "SECONDS")]
        at_s: f64,
        /// Output image (`.png`; an `.svg` is written beside it).
        #[arg(long)]
        out: PathBuf,
    },
    /// Prints the messages of one stream (skeleton, pose, forecast, intent, occupancy) or of the
    /// stages' health, one JSON object per line; forecasts as a summary.
    Inspect {
        /// skeleton, pose, forecast, intent, occupancy or health
        stream: String,
        #[command(flatten)]
        common: Common,
        /// Stop after this many messages.
        #[arg(long, default_value_t = 10)]
        count: usize,
    },
    /// Makes a lab's certificates for mutual TLS (deploy/secure): a certificate authority (the
    /// one already in --out is kept, so running it again rotates the role certificates under
    /// the same trust root), and per role `<role>.pem` and `<role>.key` whose common name is the
    /// role, the subject the router's access control names.
    Certs {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, value_delimiter = ',', default_value = "router,capture,stages,robot")]
        roles: Vec<String>,
        /// Host names and addresses the router is reached at, put in every certificate's
        /// subject alternative names (TLS name verification checks the router's); repeatable.
        #[arg(long = "host", default_values = ["localhost", "127.0.0.1"])]
        hosts: Vec<String>,
        /// Days the certificates are valid.
        #[arg(long, default_value_t = 365)]
        days: u32,
        /// Replace the certificate authority too (every role then needs its new certificate).
        #[arg(long)]
        new_ca: bool,
    },
    /// Trains the temporal CVAE (one model per limb) on dataset folders in the shared format.
    Train(TrainArgs),
    /// Fits (again) the post-hoc blend with the baselines and the uncertainty scales of a
    /// trained model on its held-out people, and writes the model to `--out`.
    Calibrate {
        #[arg(long, default_value = "models/cvae")]
        models: PathBuf,
        /// The dataset folders the model was trained on (its held-out people are read from them).
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Write the model without any calibration instead.
        #[arg(long)]
        remove: bool,
        /// Round every weight to the nearest half-precision number first (as `train
        /// --half-weights`), then fit the calibration on the rounded network.
        #[arg(long)]
        half_weights: bool,
        /// Fit on other networks of the same configuration instead (the fold networks of `train
        /// --calibration-folds`, or other people held out: `train --seed`), each on the people
        /// it held out that this model trained on, and this model's own network on its held-out
        /// recordings of the folders none of them forecasts; the people this model holds out
        /// elsewhere stay unseen by the calibration.
        #[arg(long, num_args = 1.., value_name = "MODEL_DIR")]
        from: Vec<PathBuf>,
        /// The onset in horizon frames (`train --onset-frames`); by default the one the model's
        /// calibration was fit with.
        #[arg(long)]
        onset_frames: Option<usize>,
        /// The walking span in past frames (`train --walking-frames`; 0: the velocity's 20
        /// frames alone); by default the one the model's calibration was fit with.
        #[arg(long)]
        walking_frames: Option<usize>,
        /// The held pose's share (`train --held-pose`; 0: none); by default the one the
        /// model's calibration was fit with.
        #[arg(long)]
        held_pose: Option<f64>,
    },
    /// Forecast latency per body-frame (CVAE lean and burn paths beside constant velocity).
    Bench {
        #[arg(long, default_value = "models/cvae")]
        models: PathBuf,
        #[arg(long, default_value_t = 5000)]
        iterations: usize,
        #[arg(long, default_value_t = 50)]
        samples: usize,
        /// Instead: the multi-process layout on loopback with this many people replayed at
        /// once, measured from a subscriber (comma-separated for several runs, e.g. 1,10,30,60).
        #[arg(long, value_delimiter = ',', value_name = "PEOPLE")]
        load: Vec<usize>,
        /// The layout's configuration for --load (its zenoh endpoints and capture source are
        /// replaced: a router on a free loopback port, the people below).
        #[arg(long, default_value = "deploy/lab.toml")]
        config: PathBuf,
        /// The folder whose recordings (one person each) are the people of --load, and whose
        /// longest recording --stages also times the voxel grid on.
        #[arg(long, default_value = "../shared/data/nite-interaction")]
        data: PathBuf,
        /// Seconds of --load before measuring (windows fill) and measured.
        #[arg(long, default_value_t = 5.0)]
        warmup: f64,
        #[arg(long, default_value_t = 15.0)]
        duration: f64,
        /// --load also measures capture → pose and capture → forecast (the subscriber then
        /// decodes every forecast too: a load of its own at tens of people).
        #[arg(long)]
        hops: bool,
        /// --load runs every stage but capture in one process (`up`: the stages host of a lab
        /// as one program) instead of one process each.
        #[arg(long)]
        colocated: bool,
        /// --load runs every stage process as a peer on a loopback port of its own, meshed by
        /// gossip through the router (stage to stage in one hop), instead of a client of it.
        #[arg(long)]
        mesh: bool,
        /// --load also runs the voxels stage (if the layout does not), a grid every this many
        /// forecasts of each body (1: every forecast).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        voxels: Option<u64>,
        /// Also write the --load table here (Markdown).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Only the stages' rows: predict's step, the forecast's decoding, occupancy, the voxel
        /// grid (what each process of the layout spends per forecast).
        #[arg(long, conflicts_with_all = ["load", "hop_latency"])]
        stages: bool,
        /// Only the training throughput rows (the right-arm model at batch 1000, one thread
        /// and two).
        #[arg(long, conflicts_with_all = ["load", "hop_latency", "stages"])]
        training: bool,
        /// Instead: what one zenoh hop costs on loopback (client → router → client and peer →
        /// peer, messages 33 ms and 1 ms apart), the floor under --load's latency.
        #[arg(long, conflicts_with = "load")]
        hop_latency: bool,
    },
    /// The learned latent space: one limb's encoder output on its first two principal components, by a label (latent.png, latent.csv).
    Latent {
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        /// Index column to colour by (e.g. action).
        #[arg(long, default_value = "action")]
        label: String,
        #[arg(long, default_value = "right_arm")]
        limb: String,
        #[arg(long, default_value = "models/cvae")]
        models: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Every n-th window.
        #[arg(long, default_value_t = 5)]
        stride: usize,
    },
    /// The paper's experiments.
    Eval {
        #[command(subcommand)]
        what: EvalCommand,
    },
    /// Prints one line a second of what the robot side would see (intents, zones).
    Watch {
        #[command(flatten)]
        common: Common,
        #[arg(long = "duration", value_name = "SECONDS")]
        duration_s: Option<f64>,
    },
}

#[derive(Args, Debug)]
pub struct Common {
    /// Pipeline configuration (default: the embedded pipeline.toml).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Name of this process among several serving the same stage (default: pid<N>).
    #[arg(long)]
    pub instance: Option<String>,
    #[command(flatten)]
    pub zenoh: ZenohOverrides,
}

#[derive(Args, Debug)]
pub struct ZenohOverrides {
    /// Zenoh mode (overrides zenoh.mode): peer, client or router.
    #[arg(long, value_parser = ["peer", "client", "router"])]
    pub mode: Option<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (replaces zenoh.listen; repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (replaces zenoh.connect, and router.connect for `run router`;
    /// repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// This host's zenoh json5 file (its TLS certificate; replaces zenoh.config_file, and
    /// router.config_file for `run router`).
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl ZenohOverrides {
    pub fn apply(&self, cfg: &mut PipelineConfig) {
        if let Some(m) = &self.mode {
            cfg.zenoh.mode = match m.as_str() {
                "client" => ZenohMode::Client,
                "router" => ZenohMode::Router,
                _ => ZenohMode::Peer,
            };
        }
        // A client connects; it listens only where told to on the command line.
        if cfg.zenoh.mode == ZenohMode::Client && self.listen.is_empty() {
            cfg.zenoh.listen.clear();
        }
        if !self.listen.is_empty() {
            cfg.zenoh.listen = self.listen.clone();
            cfg.router.listen = self.listen.clone();
        }
        if !self.connect.is_empty() {
            cfg.zenoh.connect = self.connect.clone();
            // `run router --connect`: the other router of a redundant pair.
            cfg.router.connect = self.connect.clone();
        }
        if let Some(f) = &self.zenoh_config {
            cfg.zenoh.config_file = Some(f.clone());
            cfg.router.config_file = Some(f.clone());
        }
    }
}

/// A second predict process, a candidate in shadow: its own variant key, method or model.
#[derive(Args, Debug)]
pub struct PredictOverrides {
    /// Publish forecasts on `…/forecast/<VARIANT>`, which the robot-facing stages do not
    /// consume until promoted (overrides predict.variant).
    #[arg(long)]
    pub variant: Option<String>,
    /// cvae, constant_velocity or zero_velocity (overrides predict.method).
    #[arg(long, value_parser = ["cvae", "constant_velocity", "zero_velocity"])]
    pub method: Option<String>,
    /// The CVAE's model directory (overrides predict.model_dir).
    #[arg(long = "model-dir")]
    pub model_dir: Option<PathBuf>,
}

impl PredictOverrides {
    pub fn apply(&self, stage: &str, cfg: &mut PipelineConfig) -> Result<(), String> {
        let any = self.variant.is_some() || self.method.is_some() || self.model_dir.is_some();
        if any && stage != "predict" {
            return Err(format!("--variant, --method and --model-dir are for `run predict`, not `run {stage}`"));
        }
        if let Some(v) = &self.variant {
            cfg.predict.variant = Some(v.clone());
        }
        if let Some(m) = &self.method {
            cfg.predict.method = match m.as_str() {
                "cvae" => anticipate_core::config::PredictMethod::Cvae,
                "constant_velocity" => anticipate_core::config::PredictMethod::ConstantVelocity,
                _ => anticipate_core::config::PredictMethod::ZeroVelocity,
            };
        }
        if let Some(d) = &self.model_dir {
            cfg.predict.model_dir = d.clone();
        }
        Ok(())
    }
}

#[derive(Args, Debug)]
pub struct CaptureOverrides {
    /// Replay these files (one person each) instead of capture.source.
    #[arg(long = "recording", value_name = "FILE")]
    pub recording: Vec<PathBuf>,
    /// Replay speed (overrides capture.speed).
    #[arg(long)]
    pub speed: Option<f64>,
    /// Loop the recording (overrides capture.loop).
    #[arg(long = "loop")]
    pub looping: bool,
    /// A live source instead of capture.source: `ros2:azure_kinect[:TOPIC]` or
    /// `ros2:zed[:TOPIC]` (domain 0; other settings in pipeline.toml).
    #[arg(long, value_name = "SOURCE")]
    pub source: Option<String>,
}

impl CaptureOverrides {
    pub fn apply(&self, cfg: &mut PipelineConfig) -> Result<(), String> {
        if let Some(src) = &self.source {
            let mut parts = src.splitn(3, ':');
            let (kind, driver, topic) = (parts.next(), parts.next(), parts.next());
            let driver = match (kind, driver.and_then(anticipate_core::config::Ros2Driver::from_name)) {
                (Some("ros2"), Some(d)) => d,
                _ => {
                    return Err(format!("`--source {src}`: expected `ros2:azure_kinect[:TOPIC]` or `ros2:zed[:TOPIC]`"))
                }
            };
            cfg.capture.source = SourceConfig::Ros2 {
                driver,
                topic: topic.map(str::to_string),
                domain_id: 0,
                frame_id: None,
                node_name: "anticipate_capture".into(),
            };
        }
        if !self.recording.is_empty() {
            cfg.capture.source = SourceConfig::Files { paths: self.recording.clone() };
        }
        if let Some(s) = self.speed {
            cfg.capture.speed = s;
        }
        if self.looping {
            cfg.capture.looping = true;
        }
        Ok(())
    }
}

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// Motion prediction error per limb and horizon frame: mpe.csv, mpe.png (Fig. 5).
    Mpe {
        #[command(flatten)]
        common: EvalCommon,
        /// Evaluate every n-th window.
        #[arg(long, default_value_t = 1)]
        stride: usize,
        /// Refit the model's calibration on one half of the held-out people and score the other
        /// half, both ways (the shipped calibration is fit on all of them, so its own score on
        /// them is in-sample): what the calibration gives people it was not fit on.
        #[arg(long)]
        cross_fit: bool,
    },
    /// Sampled futures: best-of-N ADE/FDE and APD (samples.csv) and a figure of past and sampled futures (samples.png, Fig. 7).
    Samples {
        #[command(flatten)]
        common: EvalCommon,
        #[arg(long, default_value_t = 50)]
        samples: usize,
        /// Evaluate every n-th window.
        #[arg(long, default_value_t = 10)]
        stride: usize,
    },
    /// Future occupancy: recall of the truly occupied voxels and predicted volume for the CVAE's samples, a constant-velocity sweep and the 1.6 m/s reachability bound (occupancy.csv, occupancy.png).
    Occupancy {
        #[command(flatten)]
        common: EvalCommon,
        #[arg(long, default_value_t = 50)]
        samples: usize,
        /// Evaluate every n-th window.
        #[arg(long, default_value_t = 20)]
        stride: usize,
        /// Voxel edge, metres.
        #[arg(long, default_value_t = 0.1)]
        resolution: f64,
    },
    /// Reaching-target classification at 20/43/60/80/100 % of each reach: reach.csv, reach.png, reach.md (Table I, Fig. 6).
    Reach {
        /// The kinect2-card-reach folder (or another one-joint folder with `reach_and_take` rows).
        #[arg(long)]
        data: PathBuf,
        /// Which rows (the index's `split` column) to classify.
        #[arg(long, default_value = "valid")]
        split: String,
        /// A one-point model (`anticipate train --config right_hand --point WRIST_RIGHT …`).
        #[arg(long, default_value = "models/right_hand")]
        models: PathBuf,
        /// The joint's columns.
        #[arg(long, default_value = "WRIST_RIGHT")]
        joint: String,
        #[arg(long)]
        out: PathBuf,
        /// The targets as a deployment has them: a scene-targets JSON (the format of
        /// `anticipate/<site>/scene/targets`) or a CSV `id,x_m,y_m,z_m,sigma_m` (default: the
        /// train split's mean end points).
        #[arg(long)]
        targets: Option<PathBuf>,
        /// σ of every target: the stated scene uncertainty, metres (default: the file's, or the
        /// spread of the end points).
        #[arg(long)]
        sigma: Option<f64>,
        /// Forecast frames the posterior scores: `all` (the paper), `last:K`, `range:FROM-TO`
        /// seconds (default: `intent.frames` of the embedded pipeline.toml).
        #[arg(long)]
        frames: Option<String>,
        /// Temperature of the posterior (default: fit on the train split's reaches).
        #[arg(long)]
        temperature: Option<f64>,
        /// Also replay each reach frame by frame through the intent stage and report when it is
        /// first confident, and whether it is right (stream.csv, decision.png).
        #[arg(long)]
        stream: bool,
        /// Classify the reaches of these recordings (any split, comma separated) instead of
        /// `--split`: e.g. a session a model was trained without (`train --exclude-recordings`).
        #[arg(long, value_delimiter = ',')]
        recordings: Vec<String>,
    },
}

/// What every motion-prediction experiment takes.
#[derive(Args, Debug)]
pub struct EvalCommon {
    /// Dataset folders in the shared format.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// `valid` (the model card's held-out recordings; every recording of a folder the model never
    /// saw), `train`, `all`, or a value of the index's `split` column.
    #[arg(long, default_value = "valid")]
    pub split: String,
    #[arg(long, default_value = "models/cvae")]
    pub models: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
}
