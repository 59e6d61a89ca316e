//! `anticipate bench`: forecast latency per body-frame, batch 1, one thread — the CVAE (lean
//! path: mean; mean + N samples; burn's forward: mean) beside the constant-velocity baseline,
//! all in the same run on windows of the embedded recording.

use anticipate_core::frames::Rigid;
use anticipate_core::sequence::NormSequence;
use anticipate_data::sequences::track_sequences;
use anticipate_model::cvae::features::{encode_past, heading};
use anticipate_model::cvae::file::load_model;
use anticipate_model::{Extrapolation, Job, PastWindow, Predictor};
use anyhow::{Context, Result};
use burn::prelude::*;
use std::path::Path;
use std::time::Instant;

/// Bodies in the batching rows: the thirty people, in the predict stage's steps.
const BODIES: usize = 30;
const STEP: usize = anticipate_stages::adapter::STEP_BATCH;

struct Stats {
    median_us: f64,
    p99_us: f64,
}

fn time(iterations: usize, windows: usize, mut f: impl FnMut(usize)) -> Stats {
    for i in 0..iterations.min(200) {
        f(i % windows); // warm-up
    }
    let mut t: Vec<f64> = (0..iterations)
        .map(|i| {
            let t0 = Instant::now();
            f(i % windows);
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    Stats { median_us: t[t.len() / 2], p99_us: t[(t.len() * 99 / 100).min(t.len() - 1)] }
}

pub fn bench(models: &Path, iterations: usize, samples: usize) -> Result<()> {
    let seq = embedded_take()?;
    let mut cvae = crate::eval::load_cvae(models, 1)?;
    let cfg = cvae.cfg.clone();
    let p = cfg.past_frames;
    let starts: Vec<usize> = (p..seq.len()).step_by(7).collect();
    let past = |i: usize| PastWindow {
        root_m: &seq.root_m[starts[i] - p..starts[i]],
        unit: &seq.unit[starts[i] - p..starts[i]],
    };
    let bones = seq.bones[0];
    let n = starts.len();
    let mut cv = Extrapolation::constant_velocity(p, cfg.future_frames, 20);
    let mut rows = Vec::new();
    rows.push((
        "constant_velocity (mean)".to_string(),
        time(iterations, n, |i| {
            std::hint::black_box(cv.predict(&past(i), 0).to_world(&bones));
        }),
    ));
    // The lean path with the best kernels the CPU has, then with the portable ones only (what
    // a CPU without AVX-512 runs), in one run.
    let kernels = anticipate_model::cvae::kernel::isa().name();
    for (portable, label) in [(false, "cvae lean"), (true, "cvae lean, portable kernels")] {
        anticipate_model::cvae::kernel::set_portable_only(portable);
        for (k, what) in
            [(0, "mean".to_string()), (samples, format!("mean + {samples}{}", if portable { "" } else { " samples" }))]
        {
            let stats = time(iterations, n, |i| {
                std::hint::black_box(cvae.predict(&past(i), k).to_world(&bones));
            });
            rows.push((format!("{label} ({what})"), stats));
        }
    }
    anticipate_model::cvae::kernel::set_portable_only(false);
    // A half-precision model beside the same numbers held as f32: what its storage saves.
    let half = cvae.limbs.iter().all(|l| l.net.is_half());
    let bytes: usize = cvae.limbs.iter().map(|l| l.net.weight_bytes()).sum();
    if half {
        let mut f32_copy = crate::eval::load_cvae(models, 1)?;
        f32_copy.use_f32_storage();
        for (k, what) in [(0, "mean".to_string()), (samples, format!("mean + {samples}"))] {
            let stats = time(iterations, n, |i| {
                std::hint::black_box(f32_copy.predict(&past(i), k).to_world(&bones));
            });
            rows.push((format!("cvae lean, f32 storage ({what})"), stats));
        }
    }
    // The networks alone, inputs encoded once: what the rest of a forecast (decoding,
    // calibration, the world frame) costs on top.
    let inputs: Vec<Vec<Vec<f32>>> = (0..n)
        .map(|i| {
            let w = past(i);
            let rot = heading(&cfg, &w.unit[w.len() - 1]);
            cvae.limbs
                .iter()
                .map(|l| {
                    let mut x = encode_past(&cfg, &l.spec, &w, &rot);
                    l.standardiser.x(&mut x);
                    x
                })
                .collect()
        })
        .collect();
    let mut rng = anticipate_model::rng::Rng::new(1);
    let mut scratch = anticipate_model::cvae::lean::Scratch::default();
    for k in [0, samples] {
        let what = if k == 0 { "mean".to_string() } else { format!("mean + {k}") };
        rows.push((
            format!("cvae lean networks only ({what})"),
            time(iterations, n, |i| {
                for (l, x) in cvae.limbs.iter().zip(&inputs[i]) {
                    std::hint::black_box(l.net.forward_batch(x, 1, k, std::slice::from_mut(&mut rng), &mut scratch));
                }
            }),
        ));
    }
    // Batching across people: the forecasts of `BODIES` windows as predict serves a tick (batched
    // passes of STEP bodies), against the same windows one at a time; per body.
    let jobs: Vec<Job> = (0..BODIES).map(|b| Job { past: past((b * 5) % n), seed: b as u64 }).collect();
    for k in [0, samples] {
        let what = if k == 0 { "mean".to_string() } else { format!("mean + {k}") };
        let one = time(iterations / BODIES + 1, 1, |_| {
            for j in &jobs {
                cvae.reseed(j.seed);
                std::hint::black_box(cvae.predict(&j.past, k).to_world(&bones));
            }
        });
        let all = time(iterations / BODIES + 1, 1, |_| {
            for step in jobs.chunks(STEP) {
                for f in cvae.predict_batch(step, k) {
                    std::hint::black_box(f.to_world(&bones));
                }
            }
        });
        let per = |s: Stats| Stats { median_us: s.median_us / BODIES as f64, p99_us: s.p99_us / BODIES as f64 };
        rows.push((format!("cvae {BODIES} bodies one by one ({what}), per body"), per(one)));
        rows.push((format!("cvae {BODIES} bodies, batches of {STEP} ({what}), per body"), per(all)));
    }
    // The predict stage's whole step as the bus serves it: poses of 8 bodies in (a step of the
    // adapter), forecast messages out and encoded for the wire, with the layout's 10 samples.
    rows.extend(stage_step(models, &seq, 10)?);
    // burn's own forward on the same weights: inputs encoded and standardised as the lean path.
    let device = Device::flex();
    let (file, nets) = load_model(models, &device)?;
    rows.push((
        "cvae burn flex (mean, networks only)".to_string(),
        time(iterations.min(2000), n, |i| {
            let w = past(i);
            let rot = heading(&cfg, &w.unit[w.len() - 1]);
            for (k, limb) in cfg.limbs.iter().enumerate() {
                let mut x = encode_past(&cfg, limb, &w, &rot);
                file.limbs[k].standardiser.x(&mut x);
                let t = Tensor::<2>::from_data(TensorData::new(x.clone(), [1, x.len()]), &device);
                let out = nets[k].forward(t, None);
                std::hint::black_box(out.y_mu.into_data());
                std::hint::black_box(out.y_logvar.into_data());
            }
        }),
    ));
    println!("forecast latency per body-frame, batch 1, one thread, {iterations} iterations over {n} windows of the embedded recording; kernels: {kernels}; weights: {} ({:.2} MB)", if half { "half precision" } else { "f32" }, bytes as f64 / 1e6);
    print_rows(&rows);
    arithmetic_floor(&cvae, samples);
    training(&cfg, &seq)
}

/// What the networks' arithmetic alone costs at the speed the affine kernel reaches on
/// operands that fit in L1 (48 rows of 64 inputs × 48 outputs, f32: compute-bound, no weight
/// traffic): the floor under the "networks only" rows on this CPU, best of a few tries (a
/// neighbour's load only slows a try down).
fn arithmetic_floor(cvae: &anticipate_model::cvae::CvaePredictor, samples: usize) {
    use anticipate_model::cvae::kernel;
    let (n, k, m) = (48, 64, 48);
    let x: Vec<f32> = (0..n * k).map(|i| (i % 13) as f32 * 0.01).collect();
    let w: Vec<f32> = (0..k * m).map(|i| (i % 11) as f32 * 0.01).collect();
    let (b, mut y) = (vec![0.1f32; m], vec![0f32; n * m]);
    let reps = 2000;
    let best_s = (0..7)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..reps {
                kernel::affine(&x, n, k, &w, m, &b, &mut y);
                std::hint::black_box(&mut y);
            }
            t.elapsed().as_secs_f64() / reps as f64
        })
        .fold(f64::INFINITY, f64::min);
    let gflops = 2.0 * (n * k * m) as f64 / best_s / 1e9;
    let flops = |s: usize| 2.0 * cvae.limbs.iter().map(|l| l.net.multiply_adds(s)).sum::<usize>() as f64;
    println!(
        "arithmetic: mean {:.1} MFLOP, mean + {samples} {:.1} MFLOP; the affine kernel in L1 ({n} × {k} · {k} × {m}): {gflops:.1} GFLOP/s, so at best {:.0} µs and {:.0} µs",
        flops(0) / 1e6,
        flops(samples) / 1e6,
        flops(0) / gflops / 1e3,
        flops(samples) / gflops / 1e3,
    );
}

fn print_rows(rows: &[(String, Stats)]) {
    println!("{:<40} {:>12} {:>12} {:>14}", "method", "median (µs)", "p99 (µs)", "× baseline");
    let base = rows[0].1.median_us;
    for (name, s) in rows {
        println!("{name:<40} {:>12.1} {:>12.1} {:>14.1}", s.median_us, s.p99_us, s.median_us / base);
    }
}

/// The windows every row is timed on: the embedded recording's take, normalised at 30 Hz.
/// Where a sequence (z up) is moved to stand in the middle of the layout's voxel grid, its hips
/// 1 m above the floor at its first frame: a person in the workspace the grid covers.
fn in_the_grid(cfg: &anticipate_core::config::PipelineConfig, seq: &NormSequence) -> Rigid {
    let (lo, hi) = (cfg.voxels.min_world_m, cfg.voxels.max_world_m);
    let root = seq.root_m[0];
    Rigid(nalgebra::Isometry3::translation(
        0.5 * (lo[0] + hi[0]) - root.x,
        0.5 * (lo[1] + hi[1]) - root.y,
        1.0 - root.z,
    ))
}

fn embedded_config() -> Result<anticipate_core::config::PipelineConfig> {
    Ok(anticipate_core::config::PipelineConfig::from_toml_str(crate::EMBEDDED_CONFIG, "embedded pipeline.toml")?)
}

fn embedded_take() -> Result<NormSequence> {
    let rec = anticipate_data::embedded::recording("mocapbank-bend")?;
    Ok(track_sequences(&rec.tracks[0], None, 30.0).remove(0))
}

/// `anticipate bench --stages`: the stage rows alone, against the constant-velocity forecast.
pub fn stages(models: &Path, data: &Path) -> Result<()> {
    let seq = embedded_take()?;
    let cfg = crate::eval::load_cvae(models, 1)?.cfg;
    let p = cfg.past_frames;
    let mut cv = Extrapolation::constant_velocity(p, cfg.future_frames, 20);
    let past = PastWindow { root_m: &seq.root_m[..p], unit: &seq.unit[..p] };
    let mut rows = vec![(
        "constant_velocity (mean)".to_string(),
        time(2000, 1, |_| {
            std::hint::black_box(cv.predict(&past, 0).to_world(&seq.bones[0]));
        }),
    )];
    rows.extend(stage_step(models, &seq, 10)?);
    // The embedded take's forecasts are sure of themselves (σ ≤ 0.16 m at the horizon); people
    // of a recorded task are not (σ up to ~0.4 m: capsules a metre wide), and the grid's cost
    // grows with its capsules' size. The folder's longest recording, as `--load` replays it.
    let file = crate::load::people(data, 1)?.remove(0);
    let track = anticipate_data::recording::load_track(&file).with_context(|| format!("{}", file.display()))?;
    let person = track_sequences(&track, None, 30.0)
        .into_iter()
        .max_by_key(|s| s.len())
        .filter(|s| s.len() > p + 11 * STEP)
        .with_context(|| format!("{}: no stretch of {} frames its bodies need", file.display(), p + 11 * STEP + 1))?;
    let cfg = embedded_config()?;
    let (_, forecasts) = stage_forecasts(models, &person, &in_the_grid(&cfg, &person), 10)?;
    rows.extend(voxel_rows(&cfg, &forecasts, &format!(" of {}", track.name))?);
    println!(
        "per forecast, one thread, the layout's 10 samples; kernels: {}",
        anticipate_model::cvae::kernel::isa().name()
    );
    print_rows(&rows);
    Ok(())
}

/// `bench --training`: the training rows alone.
pub fn training_only(models: &Path) -> Result<()> {
    let cfg = crate::eval::load_cvae(models, 1)?.cfg;
    training(&cfg, &embedded_take()?)
}

/// Per forecast: `PredictStage::process_batch` on 8 bodies' poses (their windows full), then
/// each forecast message encoded; and the voxel stage's grid (pipeline.toml's, every forecast)
/// from those forecasts.
fn stage_step(models: &Path, seq: &NormSequence, samples: usize) -> Result<Vec<(String, Stats)>> {
    use anticipate_core::messages::WireMessage;
    use anticipate_stages::Stage;
    let cfg = embedded_config()?;
    let (stats, forecasts) = stage_forecasts(models, seq, &in_the_grid(&cfg, seq), samples)?;
    let per = |s: Stats| Stats { median_us: s.median_us / STEP as f64, p99_us: s.p99_us / STEP as f64 };
    // A forecast consumer as a multi-process layout runs it, from the wire: occupancy with
    // pipeline.toml's zones and robot; and the decoding alone, which every consumer pays.
    let wire: Vec<Vec<u8>> = forecasts.iter().map(|f| f.encode()).collect();
    let mut occupancy = anticipate_stages::occupancy::OccupancyStage::from_config(&cfg);
    let ostats = time(forecasts.len() * 4, forecasts.len(), |i| {
        let f = anticipate_core::messages::ForecastMsg::decode(&wire[i]).expect("a forecast");
        std::hint::black_box(occupancy.process(f).expect("occupancy"));
    });
    let dstats = time(forecasts.len() * 4, forecasts.len(), |i| {
        std::hint::black_box(anticipate_core::messages::ForecastMsg::decode(&wire[i]).expect("a forecast"));
    });
    let mut rows = vec![
        (format!("predict stage, steps of {STEP} bodies, {samples} samples + encode, per body"), per(stats)),
        (format!("forecast decode ({samples} samples, {} kB)", wire[0].len() / 1000), dstats),
        (format!("occupancy stage, decode + {} zones + robot distance", cfg.zones.len()), ostats),
    ];
    rows.extend(voxel_rows(&cfg, &forecasts, "")?);
    Ok(rows)
}

/// `PredictStage::process_batch` on 8 bodies' poses of `seq` (each body at its own offset,
/// their windows full) moved into the world by `world_from_seq`, each forecast message
/// encoded: the step's time for 8 bodies, and the first 64 forecasts.
fn stage_forecasts(
    models: &Path,
    seq: &NormSequence,
    world_from_seq: &Rigid,
    samples: usize,
) -> Result<(Stats, Vec<anticipate_core::messages::ForecastMsg>)> {
    use anticipate_core::messages::{PoseMsg, WireMessage};
    use anticipate_stages::Stage;
    let predictor = crate::eval::load_cvae(models, 1)?;
    let p = predictor.cfg.past_frames;
    let mut stage = anticipate_stages::predict::PredictStage::new(Box::new(predictor), 30.0, samples);
    let pose = |body: usize, k: usize| {
        let i = (k + 11 * body) % seq.len();
        PoseMsg {
            stamp_s: k as f64 / 30.0,
            seq: k as u64,
            source_t_s: k as f64 / 30.0,
            sensor: "bench".into(),
            body: format!("b{body}"),
            frame: "world".into(),
            root_world_m: world_from_seq.apply_point(&seq.root_m[i]).into(),
            unit_joints: seq.unit[i].map(|v| world_from_seq.apply_vector(&v).into()),
            bone_lengths_m: seq.bones[i].0,
            confidence: [1.0; anticipate_core::skeleton::JOINT_COUNT],
        }
    };
    let mut k = 0;
    for _ in 0..p {
        stage.process_batch((0..STEP).map(|b| pose(b, k)).collect());
        k += 1;
    }
    let mut forecasts = Vec::new();
    let stats = time(200, 1, |_| {
        for out in stage.process_batch((0..STEP).map(|b| pose(b, k)).collect()) {
            let f = out.expect("a forecast").expect("windows are full");
            std::hint::black_box(f.encode());
            if forecasts.len() < 64 {
                forecasts.push(f);
            }
        }
        k += 1;
    });
    Ok((stats, forecasts))
}

/// The voxel stage's grid (pipeline.toml's, at every forecast) of each of `forecasts`, with the
/// configured margin and with the frame's 2σ the stages grew by before it was configurable.
fn voxel_rows(
    cfg: &anticipate_core::config::PipelineConfig,
    forecasts: &[anticipate_core::messages::ForecastMsg],
    of_what: &str,
) -> Result<Vec<(String, Stats)>> {
    use anticipate_stages::Stage;
    let voxel_cfg = anticipate_core::config::VoxelConfig { every_forecasts: 1, ..cfg.voxels.clone() };
    let margin = cfg.safety.forecast_margin;
    let wide = anticipate_core::safety::ForecastMargin { sigmas: 2.0, of: anticipate_core::safety::MarginOf::Frame };
    let grid = |margin| {
        let mut voxels = anticipate_stages::voxels::VoxelStage::new(&voxel_cfg, cfg.safety.body_radius_m, margin);
        time(forecasts.len() * 4, forecasts.len(), |i| {
            std::hint::black_box(voxels.process(forecasts[i].clone()).expect("a grid"));
        })
    };
    let samples = forecasts.first().map_or(0, |f| f.samples_m.len());
    Ok(vec![
        (format!("voxel grid of a forecast{of_what} ({samples} samples, every frame, {margin})"), grid(margin)),
        (format!("voxel grid{of_what}, {wide} instead"), grid(wide)),
    ])
}

/// Batches timed per training run, after one untimed.
const TRAIN_BATCHES: usize = 40;

/// Training throughput of the right-arm model at batch 1000 (Adam on the negative ELBO, burn
/// flex): windows per second on one thread, and on two (two models at once, as `train` runs
/// the limbs), on the embedded take's windows (repeated to fill the batches). Each run's figure
/// is its median batch (a neighbour's burst on this kind of machine moves a mean by tens of %).
fn training(cfg: &anticipate_model::cvae::config::CvaeConfig, seq: &NormSequence) -> Result<()> {
    use anticipate_model::cvae::train::{limb_windows, train_limb, Progress, TrainOptions};
    crate::train::keep_freed_memory();
    let limb = cfg.limb("right_arm").ok_or_else(|| anyhow::anyhow!("the model has no right_arm limb"))?.clone();
    let mut w = limb_windows(cfg, &limb, &[seq], 1);
    let one = w.clone();
    let rows = (TRAIN_BATCHES + 1) * 1000;
    while w.n < rows {
        w.x.extend_from_slice(&one.x);
        w.y.extend_from_slice(&one.y);
        w.group.extend_from_slice(&one.group);
        w.n += one.n;
    }
    // Exactly the batches timed, plus the first.
    (w.n, w.x, w.y, w.group) =
        (rows, w.x[..rows * w.in_dim].to_vec(), w.y[..rows * w.out_dim].to_vec(), w.group[..rows].to_vec());
    let valid = anticipate_model::cvae::train::Windows {
        n: 1,
        x: one.x[..one.in_dim].to_vec(),
        y: one.y[..one.out_dim].to_vec(),
        group: vec![0],
        ..one.clone()
    };
    let opts = TrainOptions { max_epochs: 1, patience: 1, batch: 1000, ..Default::default() };
    // Windows per second of the median batch after the first (allocation and warm-up).
    let run = || {
        let mut ends = Vec::with_capacity(TRAIN_BATCHES + 1);
        let mut progress = |p: Progress| {
            if let Progress::Batch { .. } = p {
                ends.push(Instant::now());
            }
        };
        train_limb(cfg, &limb, &w, &valid, &opts, &mut progress);
        let mut s: Vec<f64> = ends.windows(2).map(|e| (e[1] - e[0]).as_secs_f64()).collect();
        s.sort_by(f64::total_cmp);
        1000.0 / s[s.len() / 2]
    };
    let single = run();
    let pair: f64 = std::thread::scope(|scope| {
        let a = scope.spawn(run);
        let b = scope.spawn(run);
        a.join().expect("training thread") + b.join().expect("training thread")
    });
    println!(
        "training throughput, right_arm ({} → {}), batch 1000, median of {TRAIN_BATCHES} batches, burn flex:",
        w.in_dim, w.out_dim
    );
    println!("{:<40} {:>12.0} windows/s", "1 thread", single);
    println!("{:<40} {:>12.0} windows/s", "2 threads (two models at once)", pair);
    Ok(())
}
