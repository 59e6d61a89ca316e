//! Pure core of anticipate: the model's skeleton layout, frames, root-frame normalisation and its
//! inverse, sliding windows, wire messages and their schema versions, key expressions, the
//! pipeline configuration, and the math of the intent and occupancy stages.
//!
//! Nothing here does I/O or async: every piece is testable by feeding values in.

pub mod bounds;
pub mod config;
pub mod frames;
pub mod gauss;
pub mod intent;
pub mod keys;
pub mod messages;
pub mod normalise;
pub mod safety;
pub mod sequence;
pub mod skeleton;
pub mod voxels;
pub mod window;
pub mod zones;

pub use skeleton::{Joint, Skeleton, JOINT_COUNT};
