//! Recordings: one track per person, on one clock.

use crate::{bvh, csv, layout, DataError};
use anticipate_core::skeleton::{Skeleton, JOINT_COUNT};
use std::path::Path;

/// One person's skeleton over time, in the model layout, in the source's frame (metres).
#[derive(Debug, Clone)]
pub struct Track {
    pub name: String,
    /// Which layout mapping produced it (`nite`, `zed_body34`, `bvh`, …).
    pub layout: String,
    /// The source frame's vertical axis.
    pub up: crate::layout::UpAxis,
    pub t_s: Vec<f64>,
    pub frames: Vec<Skeleton>,
    pub confidence: Vec<[f32; JOINT_COUNT]>,
}

/// Persons recorded together (their `t` share one origin).
#[derive(Debug, Clone)]
pub struct Recording {
    pub name: String,
    pub tracks: Vec<Track>,
}

impl Track {
    pub fn duration_s(&self) -> f64 {
        match (self.t_s.first(), self.t_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }
}

/// Loads one person's file: the shared CSV format (`.csv`, `.csv.gz`) or BVH (`.bvh`).
pub fn load_track(path: &Path) -> Result<Track, DataError> {
    let name = path
        .file_name()
        .map(|n| {
            n.to_string_lossy().trim_end_matches(".gz").trim_end_matches(".csv").trim_end_matches(".bvh").to_string()
        })
        .unwrap_or_default();
    let lower = path.to_string_lossy().to_lowercase();
    if lower.ends_with(".bvh") {
        let text = csv::read_text(path)?;
        return bvh::track_from_bvh(&text, path, &name);
    }
    if !(lower.ends_with(".csv") || lower.ends_with(".csv.gz")) {
        return Err(DataError::content(path, "unknown file type: expected .csv, .csv.gz or .bvh"));
    }
    let table = csv::read_table(path)?;
    let m = layout::map_table(&table, path)?;
    if m.frames.is_empty() {
        return Err(DataError::content(path, "no frames after the header"));
    }
    Ok(Track { name, layout: m.layout.to_string(), up: m.up, t_s: m.t_s, frames: m.frames, confidence: m.confidence })
}
