//! Property tests of every decoder that reads bytes from outside: the wire messages, the
//! CSV and BVH importers, and the ROS 2 CDR messages. For arbitrary bytes and for mutated valid
//! encodings, a decoder must never panic and never allocate more than a bound proportional to
//! its input. What decodes must round-trip: encoding it and decoding that gives the same bytes
//! again.
//!
//! `cargo test --test decoders` runs `FUZZ_CASES` (default 2000) cases per decoder and mode (random bytes, byte mutations of
//! valid encodings, and for JSON one-leaf mutations that keep it parseable).
//! For a long run, use `FUZZ_CASES=200000 cargo test --release --test decoders -- --nocapture`,
//! which prints executions and time. A failing input is written to
//! `target/fuzz-failures/<decoder>-<case>.bin` for replay.

use anticipate_core::messages::*;
use anticipate_core::safety::{Capsule, SafetyState};
use anticipate_core::skeleton::JOINT_COUNT;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::time::Instant;

// ---- allocation accounting, per thread (tests run in parallel) ----

struct Counting;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn note(delta: isize) {
    let _ = LIVE.try_with(|l| {
        let v = l.get() + delta;
        l.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            note(l.size() as isize);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        note(-(l.size() as isize));
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            note(new as isize - l.size() as isize);
        }
        q
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Peak bytes allocated (above what was live before) while `f` ran.
fn peak_of<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let r = f();
    (r, (PEAK.with(Cell::get) - base).max(0) as usize)
}

// ---- a small deterministic generator ----

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // splitmix64
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn f64(&mut self) -> f64 {
        match self.below(8) {
            0 => 0.0,
            1 => -0.0,
            2 => f64::MAX,
            3 => f64::MIN_POSITIVE,
            4 => 1e-300,
            _ => (self.next() as f64 / u64::MAX as f64 - 0.5) * 10f64.powi(self.below(12) as i32 - 4),
        }
    }
    fn string(&mut self) -> String {
        const PIECES: [&str; 12] = ["a", "b0", "k", "é", "€", "𝄞", "\"", "\\", "\u{0}", "\n", "/", "ü"];
        let n = match self.below(10) {
            0 => 0,
            1 => 200,
            _ => self.below(12),
        };
        (0..n).map(|_| PIECES[self.below(PIECES.len())]).collect()
    }
}

fn cases() -> usize {
    std::env::var("FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2000)
}

/// Tokens that stress JSON and CSV readers.
const TOKENS: [&[u8]; 14] = [
    b"1e999",
    b"-1e999",
    b"18446744073709551616",
    b"-",
    b"null",
    b"[[[[[[[[[[[[[[[[[[[[",
    b"{\"a\":",
    b"\"\\ud800\"",
    b"\xff\xfe",
    b",,,,",
    b"\n",
    b"NaN",
    b"4294967295",
    b"65535",
];

fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(b.len() + 1);
        match rng.below(8) {
            0 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] ^= 1 << rng.below(8);
            }
            1 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] = rng.next() as u8;
            }
            2 => b.truncate(at),
            3 => {
                let end = (at + rng.below(64)).min(b.len());
                b.drain(at..end);
            }
            4 => {
                let t = TOKENS[rng.below(TOKENS.len())];
                b.splice(at..at, t.iter().copied());
            }
            5 if !b.is_empty() => {
                let from = rng.below(b.len());
                let end = (from + rng.below(128)).min(b.len());
                let chunk = b[from..end].to_vec();
                b.splice(at..at, chunk);
            }
            6 if b.len() >= 2 => {
                // A length or count field pushed to its maximum (binary layouts).
                let i = rng.below(b.len() - 1);
                b[i] = 0xff;
                b[i + 1] = 0xff;
            }
            _ => b.extend((0..rng.below(16)).map(|_| rng.next() as u8)),
        }
    }
    b
}

/// Structure-aware mutation of a JSON encoding: one leaf (or list) of the document changed, so
/// the input parses and the decoder's own checks are what is exercised. None for non-JSON seeds.
fn mutate_json(rng: &mut Rng, seed: &[u8]) -> Option<Vec<u8>> {
    let mut v: serde_json::Value = serde_json::from_slice(seed).ok()?;
    fn leaves(v: &mut serde_json::Value, out: &mut Vec<*mut serde_json::Value>) {
        out.push(v as *mut _);
        match v {
            serde_json::Value::Array(a) => a.iter_mut().for_each(|x| leaves(x, out)),
            serde_json::Value::Object(o) => o.values_mut().for_each(|x| leaves(x, out)),
            _ => {}
        }
    }
    for _ in 0..1 + rng.below(3) {
        let mut all = Vec::new();
        leaves(&mut v, &mut all);
        let pick = all[rng.below(all.len())];
        // SAFETY: `pick` points into `v`, which is not otherwise borrowed until the next
        // round rebuilds the list.
        let node = unsafe { &mut *pick };
        *node = match (rng.below(6), &*node) {
            (0, _) => serde_json::Value::Null,
            (1, serde_json::Value::Array(a)) if !a.is_empty() => {
                let mut a = a.clone();
                if rng.below(2) == 0 {
                    a.pop();
                } else {
                    a.push(a[0].clone());
                }
                serde_json::Value::Array(a)
            }
            (2, _) => serde_json::Value::String(rng.string()),
            (3, _) => serde_json::json!(rng.next()),
            (4, _) => serde_json::json!(-(rng.below(1000) as i64)),
            _ => serde_json::json!(rng.f64()),
        };
    }
    Some(serde_json::to_vec(&v).unwrap())
}

fn random_bytes(rng: &mut Rng) -> Vec<u8> {
    let n = match rng.below(10) {
        0 => 0,
        1 => 4096,
        _ => rng.below(300),
    };
    (0..n).map(|_| rng.next() as u8).collect()
}

/// One decoder under test: `decode` gives the canonical re-encoding of what it decoded.
struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    decode: fn(&[u8]) -> Option<Vec<u8>>,
}

/// How much a decoder may allocate for an input of `len` bytes: a few copies of it (strings,
/// the parsed table, the decoded message) plus a fixed margin. A header's claimed count must
/// never turn into an allocation of its own.
fn bound(len: usize) -> usize {
    64 * len + (256 << 10)
}

fn fail(t: &Target, case: usize, input: &[u8], what: String) -> ! {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../fuzz-failures");
    let _ = std::fs::create_dir_all(&dir);
    let file = dir.join(format!("{}-{case}.bin", t.name));
    let _ = std::fs::write(&file, input);
    panic!("{}: case {case}: {what} (input {} bytes, saved to {})", t.name, input.len(), file.display());
}

fn run(t: &Target) {
    assert!(!t.seeds.is_empty(), "{}: no seed", t.name);
    // Every seed decodes and round-trips: the generator starts from real encodings.
    for (i, s) in t.seeds.iter().enumerate() {
        let again = (t.decode)(s).unwrap_or_else(|| panic!("{}: seed {i} does not decode", t.name));
        assert_eq!((t.decode)(&again).as_ref(), Some(&again), "{}: seed {i} does not round-trip", t.name);
    }
    let n = cases();
    let mut rng = Rng(0xA17C_1CA7 ^ t.name.len() as u64 ^ (t.name.as_bytes()[0] as u64) << 32);
    let (start, mut decoded, mut max_ratio) = (Instant::now(), 0usize, 0.0f64);
    let (mut structured, mut peak_max) = (0usize, 0usize);
    for case in 0..3 * n {
        let seed = &t.seeds[rng.below(t.seeds.len())];
        let input = match case % 3 {
            0 => random_bytes(&mut rng),
            1 => mutate(&mut rng, seed),
            _ => match mutate_json(&mut rng, seed) {
                Some(b) => {
                    structured += 1;
                    b
                }
                None => mutate(&mut rng, seed),
            },
        };
        let (r, peak) = peak_of(|| std::panic::catch_unwind(|| (t.decode)(&input)));
        let out = match r {
            Ok(out) => out,
            Err(_) => fail(t, case, &input, "panicked".into()),
        };
        if peak > bound(input.len()) {
            fail(t, case, &input, format!("allocated {peak} bytes, bound {}", bound(input.len())));
        }
        max_ratio = max_ratio.max(peak as f64 / (input.len().max(1)) as f64);
        peak_max = peak_max.max(peak);
        if let Some(enc) = out {
            decoded += 1;
            match (t.decode)(&enc) {
                Some(again) if again == enc => {}
                Some(_) => fail(t, case, &input, "decoded, but its encoding decodes to something else".into()),
                None => fail(t, case, &input, "decoded, but its encoding does not decode".into()),
            }
        }
    }
    eprintln!(
        "{}: {} executions ({structured} structure-aware) in {:.2} s, {decoded} decoded and round-tripped, no panic; peak allocation {:.0} kB, ≤ {:.0}× the input",
        t.name,
        3 * n,
        start.elapsed().as_secs_f64(),
        peak_max as f64 / 1024.0,
        max_ratio
    );
}

fn wire<M: WireMessage>(b: &[u8]) -> Option<Vec<u8>> {
    M::decode(b).ok().map(|m| m.encode())
}

// ---- seeds: real encodings of each message ----

fn floats(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.f64() as f32).collect()
}

fn skeleton(rng: &mut Rng) -> SkeletonMsg {
    SkeletonMsg {
        stamp_s: 1.7e9 + rng.f64(),
        seq: rng.next(),
        source_t_s: rng.f64(),
        sensor: rng.string(),
        body: rng.string(),
        frame: "sensor/k0".into(),
        joints_m: [[rng.f64(), rng.f64(), rng.f64()]; JOINT_COUNT],
        confidence: [rng.f64() as f32; JOINT_COUNT],
    }
}

fn seeds<T>(mut make: impl FnMut(&mut Rng) -> T, encode: impl Fn(&T) -> Vec<u8>) -> Vec<Vec<u8>> {
    let mut rng = Rng(7);
    (0..6).map(|_| encode(&make(&mut rng))).collect()
}

fn targets() -> Vec<Target> {
    let forecast = |rng: &mut Rng| {
        let frames = 1 + rng.below(3);
        let n = frames * JOINT_COUNT * 3;
        ForecastMsg {
            stamp_s: rng.f64(),
            seq: rng.next(),
            source_t_s: rng.f64(),
            sensor: rng.string(),
            body: rng.string(),
            frame: "world".into(),
            method: rng.string(),
            dt_s: 1.0 / 30.0,
            frames,
            mean_m: floats(rng, n),
            variance_m2: floats(rng, n),
            samples_m: (0..rng.below(3)).map(|_| floats(rng, n)).collect(),
        }
    };
    let prob = |rng: &mut Rng| TargetProbability { id: rng.string(), probability: rng.f64() };
    vec![
        Target { name: "skeleton", seeds: seeds(skeleton, |m| m.encode()), decode: wire::<SkeletonMsg> },
        Target {
            name: "pose",
            seeds: seeds(
                |rng| PoseMsg {
                    stamp_s: rng.f64(),
                    seq: rng.next(),
                    source_t_s: rng.f64(),
                    sensor: rng.string(),
                    body: rng.string(),
                    frame: "world".into(),
                    root_world_m: [rng.f64(), rng.f64(), rng.f64()],
                    unit_joints: [[rng.f64(), rng.f64(), rng.f64()]; JOINT_COUNT],
                    bone_lengths_m: [rng.f64(); JOINT_COUNT],
                    confidence: [0.5; JOINT_COUNT],
                },
                |m| m.encode(),
            ),
            decode: wire::<PoseMsg>,
        },
        Target { name: "forecast", seeds: seeds(forecast, |m| m.encode()), decode: wire::<ForecastMsg> },
        Target {
            name: "intent",
            seeds: seeds(
                |rng| IntentMsg {
                    stamp_s: rng.f64(),
                    seq: rng.next(),
                    sensor: rng.string(),
                    body: rng.string(),
                    frame: "world".into(),
                    joint: "R_HAND".into(),
                    method: rng.string(),
                    targets: (0..rng.below(4)).map(|_| prob(rng)).collect(),
                    top: (rng.below(2) == 0).then(|| prob(rng)),
                    confident_since_s: (rng.below(2) == 0).then(|| rng.f64()),
                    stale_input_age_s: (rng.below(2) == 0).then(|| rng.f64()),
                },
                |m| m.encode(),
            ),
            decode: wire::<IntentMsg>,
        },
        Target {
            name: "occupancy",
            seeds: seeds(
                |rng| OccupancyMsg {
                    stamp_s: rng.f64(),
                    seq: rng.next(),
                    sensor: rng.string(),
                    body: rng.string(),
                    frame: "world".into(),
                    horizon_s: 1.67,
                    method: rng.string(),
                    zones: (0..rng.below(4))
                        .map(|_| ZoneOccupancy {
                            id: rng.string(),
                            probability: rng.f64(),
                            earliest_entry_s: (rng.below(2) == 0).then(|| rng.f64()),
                        })
                        .collect(),
                    min_robot_distance_m: (rng.below(2) == 0).then(|| rng.f64()),
                    stale_input_age_s: None,
                },
                |m| m.encode(),
            ),
            decode: wire::<OccupancyMsg>,
        },
        Target {
            name: "voxels",
            seeds: seeds(
                |rng| {
                    let dims = [rng.below(4) as u16, rng.below(4) as u16, rng.below(4) as u16];
                    let n = dims.iter().map(|d| *d as usize).product();
                    VoxelMsg {
                        stamp_s: rng.f64(),
                        seq: rng.next(),
                        sensor: rng.string(),
                        body: rng.string(),
                        frame: "world".into(),
                        horizon_s: 1.67,
                        dims,
                        resolution_m: 0.05,
                        min_world_m: [0.0, -1.0, 0.0],
                        probability_u8: (0..n).map(|_| rng.next() as u8).collect(),
                    }
                },
                |m| m.encode(),
            ),
            decode: wire::<VoxelMsg>,
        },
        Target {
            name: "safety",
            seeds: seeds(
                |rng| SafetyMsg {
                    stamp_s: rng.f64(),
                    state: [SafetyState::Clear, SafetyState::Slow, SafetyState::Stop][rng.below(3)],
                    speed_scale: rng.f64(),
                    reason: rng.string(),
                    min_separation_m: (rng.below(2) == 0).then(|| rng.f64()),
                    protective_distance_m: rng.f64(),
                    human_speed_mps: rng.f64(),
                    human_speed_source: SpeedSource::Bound,
                    bodies: (0..rng.below(3))
                        .map(|_| BodySafety {
                            sensor: rng.string(),
                            body: rng.string(),
                            separation_m: (rng.below(2) == 0).then(|| rng.f64()),
                            human_speed_source: SpeedSource::Forecast,
                            forecast_age_s: Some(rng.f64()),
                            skeleton_age_s: None,
                        })
                        .collect(),
                },
                |m| m.encode(),
            ),
            decode: |b| SafetyMsg::decode(b).ok().map(|m| m.encode()),
        },
        Target {
            name: "scene_targets",
            seeds: seeds(
                |rng| SceneTargetsMsg {
                    stamp_s: rng.f64(),
                    frame: "world".into(),
                    targets: (0..1 + rng.below(4))
                        .map(|i| SceneTarget {
                            id: format!("t{i}{}", rng.string()),
                            position_world_m: [rng.f64(), rng.f64(), rng.f64()],
                            sigma_m: 0.05 + rng.below(100) as f64 / 100.0,
                        })
                        .collect(),
                },
                |m| m.encode(),
            ),
            // What the stages take from it (decode_targets checks it too), re-encoded.
            decode: |b| {
                let targets = SceneTargetsMsg::decode_targets(b).ok()?;
                let targets = targets
                    .into_iter()
                    .map(|t| SceneTarget { id: t.id, position_world_m: t.position_world_m, sigma_m: t.sigma_m })
                    .collect();
                Some(SceneTargetsMsg { stamp_s: 0.0, frame: "world".into(), targets }.encode())
            },
        },
        Target {
            name: "scene_robot",
            seeds: seeds(
                |rng| SceneRobotMsg {
                    stamp_s: rng.f64(),
                    frame: "world".into(),
                    speed_mps: rng.below(20) as f64 / 10.0,
                    capsules: (0..1 + rng.below(3))
                        .map(|_| Capsule {
                            a_world_m: [rng.below(9) as f64 / 3.0; 3],
                            b_world_m: [rng.below(9) as f64 / 7.0; 3],
                            radius_m: 0.05 + rng.below(9) as f64 / 10.0,
                        })
                        .collect(),
                },
                |m| m.encode(),
            ),
            decode: |b| SceneRobotMsg::decode(b).ok().map(|m| m.encode()),
        },
        Target {
            name: "scene_zones",
            seeds: seeds(
                |rng| SceneZonesMsg {
                    stamp_s: rng.f64(),
                    frame: "world".into(),
                    zones: serde_json::json!([{ "id": format!("z{}", rng.below(100)), "shape": "box",
                        "min_world_m": [0.0, 0.0, 0.0], "max_world_m": [1.0, 1.0 + rng.below(9) as f64, 1.0] }]),
                },
                |m| m.encode(),
            ),
            decode: |b| {
                let zones = SceneZonesMsg::decode_zones(b).ok()?;
                let zones = serde_json::to_value(zones).unwrap();
                Some(SceneZonesMsg { stamp_s: 0.0, frame: "world".into(), zones }.encode())
            },
        },
        Target {
            name: "health",
            seeds: seeds(
                |rng| HealthMsg {
                    stage: "predict".into(),
                    instance: rng.string(),
                    stamp_s: rng.f64(),
                    uptime_s: rng.f64(),
                    counters: Counters { received: rng.next(), overload: rng.next(), ..Default::default() },
                    bodies: (0..rng.below(4)).map(|_| rng.string()).collect(),
                    last_problem: [("stale".to_string(), rng.string())].into(),
                },
                |m| m.encode(),
            ),
            decode: |b| HealthMsg::decode(b).ok().map(|m| m.encode()),
        },
        Target { name: "csv", seeds: csv_seeds(), decode: csv_track },
        Target { name: "bvh", seeds: bvh_seeds(), decode: bvh_track },
        Target {
            name: "ros2_marker_array",
            seeds: marker_seeds(),
            decode: |b| anticipate_ros2::msgs::MarkerArray::decode(b).ok().map(|m| m.encode()),
        },
        Target {
            name: "ros2_zed_objects",
            seeds: zed_seeds(),
            decode: |b| anticipate_ros2::msgs::ObjectsStamped::decode(b).ok().map(|m| m.encode()),
        },
        Target {
            name: "ros2_string",
            seeds: vec![anticipate_ros2::msgs::encode_string("stop"), anticipate_ros2::msgs::encode_string("é€")],
            decode: |b| anticipate_ros2::msgs::decode_string(b).ok().map(|s| anticipate_ros2::msgs::encode_string(&s)),
        },
    ]
}

// ---- importers: a track from text, re-encoded canonically (its numbers, as text) ----

fn track_bytes(t: &anticipate_data::recording::Track) -> Vec<u8> {
    format!("{:?}{:?}", t.t_s, t.frames).into_bytes()
}

/// The CSV importer's canonical form: a track is re-written as the shared CSV format from
/// its own numbers, and must read back to the same numbers.
fn csv_track(b: &[u8]) -> Option<Vec<u8>> {
    let text = std::str::from_utf8(b).ok()?;
    let path = Path::new("fuzz.csv");
    let table = anticipate_data::csv::parse_table(text, path).ok()?;
    let mapped = anticipate_data::layout::map_table(&table, path).ok()?;
    // Re-encoded as the model layout's CSV.
    let mut out = anticipate_data::layout::model_header();
    out.push('\n');
    for (t, s) in mapped.t_s.iter().zip(&mapped.frames) {
        out.push_str(&format!("{t}"));
        for p in s {
            out.push_str(&format!(",{},{},{}", p.x, p.y, p.z));
        }
        out.push('\n');
    }
    Some(out.into_bytes())
}

fn csv_seeds() -> Vec<Vec<u8>> {
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let track = &rec.tracks[0];
    let mut text = anticipate_data::layout::model_header();
    text.push('\n');
    for (t, s) in track.t_s.iter().zip(&track.frames).take(40) {
        text.push_str(&format!("{t}"));
        for p in s {
            text.push_str(&format!(",{},{},{}", p.x, p.y, p.z));
        }
        text.push('\n');
    }
    let seed = text.into_bytes();
    let canonical = csv_track(&seed).expect("the model layout's CSV imports");
    vec![canonical]
}

fn bvh_track(b: &[u8]) -> Option<Vec<u8>> {
    let text = std::str::from_utf8(b).ok()?;
    let t = anticipate_data::bvh::track_from_bvh(text, Path::new("fuzz.bvh"), "fuzz").ok()?;
    // Its canonical form is the track itself; a second import of the same text must agree.
    let again = anticipate_data::bvh::track_from_bvh(text, Path::new("fuzz.bvh"), "fuzz").ok()?;
    assert_eq!(track_bytes(&t), track_bytes(&again));
    Some(b.to_vec())
}

fn bvh_seeds() -> Vec<Vec<u8>> {
    let text = include_str!("../crates/anticipate-data/assets/mocapbank-bend.bvh");
    // Header and the first frames: small enough to mutate thousands of times.
    let cut: Vec<&str> = text.lines().collect();
    let motion = cut.iter().position(|l| l.trim() == "MOTION").unwrap();
    let frames = 20;
    let mut out: Vec<String> = cut[..=motion].iter().map(|s| s.to_string()).collect();
    out.push(format!("Frames: {frames}"));
    out.push(cut[motion + 2].to_string());
    out.extend(cut[motion + 3..motion + 3 + frames].iter().map(|s| s.to_string()));
    vec![out.join("\n").into_bytes()]
}

fn marker_seeds() -> Vec<Vec<u8>> {
    use anticipate_ros2::msgs::{Marker, MarkerArray};
    let m = Marker { ns: "b0".into(), id: 3, text: "é".into(), ..Default::default() };
    vec![MarkerArray { markers: vec![m.clone(), m] }.encode(), MarkerArray::default().encode()]
}

fn zed_seeds() -> Vec<Vec<u8>> {
    use anticipate_ros2::msgs::{ObjectsStamped, ZedObject};
    let o = ZedObject { label: "Person".into(), ..Default::default() };
    vec![ObjectsStamped { objects: vec![o], ..Default::default() }.encode()]
}

#[test]
fn every_decoder_survives_arbitrary_and_mutated_input() {
    let targets = targets();
    for t in &targets {
        run(t);
    }
    eprintln!("{} decoders", targets.len());
}

#[test]
fn the_allocation_meter_sees_a_large_allocation() {
    // The bound above is only worth something if the meter counts: a 10 MB vector shows.
    let (v, peak) = peak_of(|| vec![1u8; 10 << 20]);
    assert!(peak >= 10 << 20, "{peak}");
    drop(v);
}

/// The inputs the fuzzer found (or the issue named), kept as fixed cases.
#[test]
fn inputs_that_once_broke_a_decoder_are_refused_within_bounds() {
    let bvh = |motion: &str, joints: &str| {
        format!("HIERARCHY\nROOT hip\n{{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n{joints}}}\nMOTION\n{motion}")
    };
    type Decode = fn(&[u8]) -> Option<Vec<u8>>;
    let cases: Vec<(&str, Vec<u8>, Decode)> = vec![
        // A header claiming 10¹² frames: reserved up front, it aborted the process.
        ("bvh frame count", bvh("Frames: 1000000000000\nFrame Time: 0.033\n0 0 0\n", "").into_bytes(), bvh_track),
        (
            "bvh channel count",
            bvh("Frames: 0\nFrame Time: 0.033\n", "JOINT a\n{\nOFFSET 0 0 0\nCHANNELS 1e18\n}\n").into_bytes(),
            bvh_track,
        ),
        // Nesting deeper than the stack: refused at a depth no skeleton has.
        ("bvh nesting", bvh("", &"JOINT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n".repeat(100_000)).into_bytes(), bvh_track),
        (
            "forecast 0 frames, 65535 samples",
            {
                let mut b = b"ANFC".to_vec();
                b.extend(1u16.to_le_bytes());
                b.extend((JOINT_COUNT as u16).to_le_bytes());
                b.extend(0u16.to_le_bytes());
                b.extend(u16::MAX.to_le_bytes());
                b.extend([0u8; 32]);
                b.extend([0u8; 8]);
                b
            },
            wire::<ForecastMsg>,
        ),
        (
            "skeleton confidence past f32",
            {
                let m = skeleton(&mut Rng(1));
                String::from_utf8(m.encode())
                    .unwrap()
                    .replacen("\"confidence\":[", "\"confidence\":[1e39,", 1)
                    .into_bytes()
            },
            wire::<SkeletonMsg>,
        ),
    ];
    for (what, input, decode) in cases {
        let (r, peak) = peak_of(|| std::panic::catch_unwind(|| decode(&input)));
        let r = r.unwrap_or_else(|_| panic!("{what}: panicked"));
        assert!(r.is_none(), "{what}: decoded");
        assert!(peak <= bound(input.len()), "{what}: allocated {peak} bytes");
    }
}
