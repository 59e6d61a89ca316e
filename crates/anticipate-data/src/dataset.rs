//! A dataset folder in the shared format, read through its `index.csv`.

use crate::recording::{load_track, Recording, Track};
use crate::DataError;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One row of `index.csv`: the common columns, then the folder's own ones by name.
#[derive(Debug, Clone)]
pub struct IndexRow {
    pub file: String,
    pub subject: String,
    pub recording: String,
    pub action: String,
    pub split: String,
    pub frames: usize,
    pub fps: f64,
    pub extra: BTreeMap<String, String>,
}

impl IndexRow {
    /// Any column by name, common or folder-specific.
    pub fn get(&self, column: &str) -> Option<&str> {
        match column {
            "file" => Some(&self.file),
            "subject" => Some(&self.subject),
            "recording" => Some(&self.recording),
            "action" => Some(&self.action),
            "split" => Some(&self.split),
            other => self.extra.get(other).map(String::as_str),
        }
    }
}

/// Which rows to take; an empty list means any.
#[derive(Debug, Clone, Default)]
pub struct Filter {
    pub subjects: Vec<String>,
    pub splits: Vec<String>,
    pub actions: Vec<String>,
    pub recordings: Vec<String>,
    /// Recordings to leave out (e.g. a whole session, to test on it).
    pub exclude_recordings: Vec<String>,
}

impl Filter {
    pub fn accepts(&self, r: &IndexRow) -> bool {
        let ok = |list: &Vec<String>, v: &str| list.is_empty() || list.iter().any(|x| x == v);
        !self.exclude_recordings.contains(&r.recording)
            && ok(&self.subjects, &r.subject)
            && ok(&self.splits, &r.split)
            && ok(&self.actions, &r.action)
            && ok(&self.recordings, &r.recording)
    }
}

#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub rows: Vec<IndexRow>,
}

const COMMON: [&str; 7] = ["file", "subject", "recording", "action", "split", "frames", "fps"];

impl Dataset {
    pub fn open(dir: &Path) -> Result<Dataset, DataError> {
        let path = dir.join("index.csv");
        let text = std::fs::read_to_string(&path).map_err(|source| DataError::Io { path: path.clone(), source })?;
        let mut lines = text.lines().enumerate();
        let (_, header) = lines.next().ok_or_else(|| DataError::content(&path, "empty index"))?;
        let cols: Vec<&str> = header.split(',').collect();
        let mut pos = [0usize; 7];
        for (k, name) in COMMON.iter().enumerate() {
            pos[k] = cols
                .iter()
                .position(|c| c == name)
                .ok_or_else(|| DataError::parse(&path, 1, format!("missing column `{name}`")))?;
        }
        let mut rows = Vec::new();
        for (i, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != cols.len() {
                return Err(DataError::parse(
                    &path,
                    i + 1,
                    format!("{} fields, the header has {}", cells.len(), cols.len()),
                ));
            }
            let num = |k: usize| -> Result<f64, DataError> {
                cells[pos[k]].parse::<f64>().map_err(|_| {
                    DataError::parse(
                        &path,
                        i + 1,
                        format!("column `{}`: `{}` is not a number", COMMON[k], cells[pos[k]]),
                    )
                })
            };
            let extra = cols
                .iter()
                .zip(&cells)
                .filter(|(c, _)| !COMMON.contains(c))
                .map(|(c, v)| (c.to_string(), v.to_string()))
                .collect();
            rows.push(IndexRow {
                file: cells[pos[0]].to_string(),
                subject: cells[pos[1]].to_string(),
                recording: cells[pos[2]].to_string(),
                action: cells[pos[3]].to_string(),
                split: cells[pos[4]].to_string(),
                frames: num(5)? as usize,
                fps: num(6)?,
                extra,
            });
        }
        Ok(Dataset { dir: dir.to_path_buf(), rows })
    }

    pub fn select<'a>(&'a self, filter: &'a Filter) -> impl Iterator<Item = &'a IndexRow> + 'a {
        self.rows.iter().filter(move |r| filter.accepts(r))
    }

    pub fn load(&self, row: &IndexRow) -> Result<Track, DataError> {
        load_track(&self.dir.join(&row.file))
    }

    /// All persons of one recording, in index order.
    pub fn recording(&self, name: &str) -> Result<Recording, DataError> {
        let tracks =
            self.rows.iter().filter(|r| r.recording == name).map(|r| self.load(r)).collect::<Result<Vec<_>, _>>()?;
        if tracks.is_empty() {
            return Err(DataError::content(&self.dir.join("index.csv"), format!("no recording `{name}`")));
        }
        Ok(Recording { name: name.to_string(), tracks })
    }
}
