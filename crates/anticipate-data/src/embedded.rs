//! The recording compiled into the binary, so `anticipate up` runs on a fresh machine.
//!
//! `mocapbank-bend`: `assets/mocapbank-bend.bvh`, the file `data/test_mocapbank.bvh` of the crate
//! bvh_anim 0.4.0 (MIT licence), as copied into `../shared/data/mocap-files/`: 455 frames at
//! 30 fps, one person bending and crouching, centimetres, y up.

use crate::recording::{Recording, Track};
use crate::DataError;
use std::path::Path;

const BEND_BVH: &str = include_str!("../assets/mocapbank-bend.bvh");

pub const NAMES: [&str; 1] = ["mocapbank-bend"];

pub fn recording(name: &str) -> Result<Recording, DataError> {
    match name {
        "mocapbank-bend" => {
            let track: Track = crate::bvh::track_from_bvh(BEND_BVH, Path::new("embedded:mocapbank-bend.bvh"), name)?;
            Ok(Recording { name: name.to_string(), tracks: vec![track] })
        }
        other => Err(DataError::content(
            Path::new(&format!("embedded:{other}")),
            format!("no embedded recording of that name (have: {})", NAMES.join(", ")),
        )),
    }
}
