//! Capture sources from the configuration.

use anticipate_core::config::SourceConfig;
use anticipate_data::dataset::Dataset;
use anticipate_data::recording::load_track;
use anticipate_data::{embedded, Recording};
use anyhow::Result;

pub fn load(src: &SourceConfig) -> Result<Recording> {
    Ok(match src {
        SourceConfig::Embedded { name } => embedded::recording(name)?,
        SourceConfig::Files { paths } => {
            let tracks = paths.iter().map(|p| load_track(p)).collect::<Result<Vec<_>, _>>()?;
            let name = tracks.first().map(|t| t.name.clone()).unwrap_or_default();
            Recording { name, tracks }
        }
        SourceConfig::Dataset { dir, recording } => Dataset::open(dir)?.recording(recording)?,
        SourceConfig::Ros2 { .. } => anyhow::bail!("a ROS 2 source is live, not a recording to load"),
    })
}
