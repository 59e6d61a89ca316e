//! Dataset folders → normalised sequences at the model rate, in a z-up world frame: the input
//! of training and evaluation.

use crate::dataset::{Dataset, Filter, IndexRow};
use crate::recording::Track;
use crate::resample::{resample, DEFAULT_MAX_GAP_S};
use crate::DataError;
use anticipate_core::normalise::normalise;
use anticipate_core::sequence::NormSequence;
use anticipate_core::skeleton::{arm_standin, Joint, LEFT_ARM, RIGHT_ARM};

/// A stand-in arm in more than this fraction of a file's frames keeps that arm out of training.
const PLACEHOLDER_LIMIT: f64 = 0.2;
/// A left hand whose median distance to the right hand is below this has collapsed onto it.
const COLLAPSED_HANDS_M: f64 = 0.2;

/// Limb models a file must not train, from its index row and its frames (data READMEs'
/// quality notes: NiTE's stand-in arms and collapsed left hands; a layout's drawn torso).
fn exclusions(row: &IndexRow, track: &Track) -> Vec<String> {
    let mut out = Vec::new();
    let frac = |c: &str| row.get(c).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    if frac("right_arm_placeholder") > PLACEHOLDER_LIMIT {
        out.push("right_arm".to_string());
    }
    if frac("left_arm_placeholder") > PLACEHOLDER_LIMIT {
        out.push("left_arm".to_string());
    }
    let mut d: Vec<f64> =
        track.frames.iter().map(|f| (f[Joint::LHand.index()] - f[Joint::RHand.index()]).norm()).collect();
    d.sort_by(f64::total_cmp);
    if !d.is_empty() && d[d.len() / 2] < COLLAPSED_HANDS_M && !out.contains(&"left_arm".to_string()) {
        out.push("left_arm".to_string());
    }
    if crate::layout::layout(&track.layout).is_some_and(|l| l.synthetic_torso) {
        out.extend(["root".to_string(), "torso".to_string()]);
    }
    out
}

/// Cuts a track into normalised sequences: resampled, rotated to z up, split wherever a frame
/// cannot be normalised (collapsed joints) or a gap is too long.
pub fn track_sequences(track: &Track, row: Option<&IndexRow>, rate_hz: f64) -> Vec<NormSequence> {
    let z_up = track.up.z_up_from_source();
    let exclude = row.map(|r| exclusions(r, track)).unwrap_or_default();
    let mut out = Vec::new();
    for seg in resample(track, rate_hz, DEFAULT_MAX_GAP_S) {
        let mut cur: Option<NormSequence> = None;
        for f in &seg.frames {
            let world = z_up.apply_skeleton(f);
            match normalise(&world) {
                Ok(n) => {
                    let s = cur.get_or_insert_with(|| NormSequence {
                        name: track.name.clone(),
                        subject: row.map_or(String::new(), |r| r.subject.clone()),
                        recording: row.map_or(track.name.clone(), |r| r.recording.clone()),
                        action: row.map_or(String::new(), |r| r.action.clone()),
                        root_m: vec![],
                        unit: vec![],
                        bones: vec![],
                        world_m: vec![],
                        exclude_limbs: exclude.clone(),
                        arm_standin: vec![],
                    });
                    s.arm_standin.push([arm_standin(&world, RIGHT_ARM), arm_standin(&world, LEFT_ARM)]);
                    s.root_m.push(n.root_m);
                    s.unit.push(n.unit);
                    s.bones.push(n.bones);
                    s.world_m.push(world);
                }
                Err(_) => out.extend(cur.take()),
            }
        }
        out.extend(cur);
    }
    out
}

/// Every selected file of a dataset folder as sequences; `progress(done, total)` per file.
pub fn dataset_sequences(
    ds: &Dataset,
    filter: &Filter,
    rate_hz: f64,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<NormSequence>, DataError> {
    let rows: Vec<&IndexRow> = ds.select(filter).collect();
    let mut out = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let track = ds.load(row)?;
        out.extend(track_sequences(&track, Some(row), rate_hz));
        progress(i + 1, rows.len());
    }
    Ok(out)
}

/// The folder name of a dataset, used to qualify its recordings (`<folder>/<recording>`).
pub fn dataset_name(dir: &std::path::Path) -> String {
    dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| dir.display().to_string())
}

/// Every selected file of several dataset folders, recordings and subjects qualified by their
/// folder's name (`<folder>/<recording>`, `<folder>/<subject>`);
/// `progress(dataset, done, total)` per file.
pub fn load_datasets(
    dirs: &[std::path::PathBuf],
    filter: &Filter,
    rate_hz: f64,
    mut progress: impl FnMut(&str, usize, usize),
) -> Result<Vec<NormSequence>, DataError> {
    let mut all = Vec::new();
    for dir in dirs {
        let ds = Dataset::open(dir)?;
        let name = dataset_name(dir);
        let mut seqs = dataset_sequences(&ds, filter, rate_hz, |d, t| progress(&name, d, t))?;
        for s in &mut seqs {
            s.recording = format!("{name}/{}", s.recording);
            s.subject = format!("{name}/{}", s.subject);
        }
        all.extend(seqs);
    }
    Ok(all)
}

/// One joint's trajectory (columns `<column>.x/y/z`) as a sequence whose root is that joint, in
/// the source frame, resampled to `rate_hz`, with `pad_before` copies of the first frame (the
/// hand resting before onset) and `pad_after` of the last (holding at the target).
pub fn point_sequence(
    path: &std::path::Path,
    row: &IndexRow,
    column: &str,
    rate_hz: f64,
    pad_before: usize,
    pad_after: usize,
) -> Result<NormSequence, DataError> {
    use anticipate_core::normalise::BoneLengths;
    use anticipate_core::skeleton::JOINT_COUNT;
    use nalgebra::Vector3;
    let table = crate::csv::read_table(path)?;
    let col = |axis: &str| {
        table
            .column(&format!("{column}.{axis}"))
            .ok_or_else(|| DataError::content(path, format!("no column `{column}.{axis}`")))
    };
    let (cx, cy, cz) = (col("x")?, col("y")?, col("z")?);
    let points: Vec<Vector3<f64>> = table.rows.iter().map(|r| Vector3::new(r[cx], r[cy], r[cz])).collect();
    let track = Track {
        name: row.file.clone(),
        layout: format!("point:{column}"),
        up: crate::layout::UpAxis::Z,
        t_s: table.rows.iter().map(|r| r[0]).collect(),
        frames: points.iter().map(|p| [*p; JOINT_COUNT]).collect(),
        confidence: vec![[1.0; JOINT_COUNT]; points.len()],
    };
    // One run: a reach has no gap to split at, so bridge whatever the source dropped.
    let seg = resample(&track, rate_hz, f64::INFINITY)
        .into_iter()
        .next()
        .ok_or_else(|| DataError::content(path, "no frames on the model grid"))?;
    let first = seg.frames[0][0];
    let last = seg.frames[seg.len() - 1][0];
    let root_m: Vec<Vector3<f64>> = std::iter::repeat_n(first, pad_before)
        .chain(seg.frames.iter().map(|f| f[0]))
        .chain(std::iter::repeat_n(last, pad_after))
        .collect();
    let n = root_m.len();
    Ok(NormSequence {
        name: row.file.clone(),
        subject: row.subject.clone(),
        recording: row.recording.clone(),
        action: row.action.clone(),
        world_m: root_m.iter().map(|p| [*p; JOINT_COUNT]).collect(),
        root_m,
        unit: vec![[Vector3::zeros(); JOINT_COUNT]; n],
        bones: vec![BoneLengths([0.0; JOINT_COUNT]); n],
        exclude_limbs: vec![],
        arm_standin: vec![],
    })
}
