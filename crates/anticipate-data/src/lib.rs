//! Data: the shared CSV format and BVH importers, mappings of every source layout into the
//! model's 9 joints, resampling to the model rate, and dataset folders read through `index.csv`.

pub mod bvh;
pub mod csv;
pub mod dataset;
pub mod embedded;
pub mod layout;
pub mod recording;
pub mod resample;
pub mod sequences;
pub mod split;

use std::path::PathBuf;

/// Every data error names the file and, where there is one, the line and column.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: {reason}")]
    Parse { path: PathBuf, line: usize, reason: String },
    #[error("{path}: {reason}")]
    Content { path: PathBuf, reason: String },
}

impl DataError {
    pub(crate) fn parse(path: &std::path::Path, line: usize, reason: impl Into<String>) -> Self {
        DataError::Parse { path: path.to_path_buf(), line, reason: reason.into() }
    }
    pub(crate) fn content(path: &std::path::Path, reason: impl Into<String>) -> Self {
        DataError::Content { path: path.to_path_buf(), reason: reason.into() }
    }
}

pub use recording::{Recording, Track};
