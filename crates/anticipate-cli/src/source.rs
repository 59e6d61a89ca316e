//! Capture sources from the configuration.

use anticipate_core::config::SourceConfig;
use anticipate_data::dataset::Dataset;
use anticipate_data::recording::load_track;
use anticipate_data::{embedded, Recording};
use anyhow::Result;

pub fn load(src: &SourceConfig) -> Result<Recording> {
    Ok(match src {
        SourceConfig::Embedded { name } => embedded::recording(name)?,
        SourceConfig::Files { paths } if paths.len() == 1 && paths[0].extension().is_some_and(|e| e == "mcap") => {
            mcap(&paths[0])?
        }
        SourceConfig::Files { paths } => {
            let tracks = paths.iter().map(|p| load_track(p)).collect::<Result<Vec<_>, _>>()?;
            let name = tracks.first().map(|t| t.name.clone()).unwrap_or_default();
            Recording { name, tracks }
        }
        SourceConfig::Mcap { path } => mcap(path)?,
        SourceConfig::Dataset { dir, recording } => Dataset::open(dir)?.recording(recording)?,
        SourceConfig::Ros2 { .. } => anyhow::bail!("a ROS 2 source is live, not a recording to load"),
    })
}

/// The skeletons of an MCAP recording; messages that do not decode are said, not lost silently.
fn mcap(path: &std::path::Path) -> Result<Recording> {
    let (rec, bad) = anticipate_record::skeletons(path)?;
    anyhow::ensure!(
        !rec.tracks.is_empty(),
        "{}: no skeletons (ours or an Azure Kinect driver's) in it",
        path.display()
    );
    if bad > 0 {
        tracing::warn!("{}: {bad} messages or bodies did not decode and are left out", path.display());
    }
    Ok(rec)
}
