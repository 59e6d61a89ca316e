//! The five pipeline stages. Each is a plain struct with a pure step (feed it a message, get its
//! output: testable without Zenoh) and is served on the bus by the thin adapter in [`adapter`].

pub mod adapter;
pub mod capture;
pub mod intent;
pub mod normalise;
pub mod occupancy;
pub mod predict;
pub mod safety;
pub mod voxels;

use anticipate_core::config::StageKind;
use anticipate_core::messages::WireMessage;

/// A stage that turns one input message into at most one output message.
pub trait Stage: Send + 'static {
    type In: WireMessage;
    type Out: WireMessage;
    const KIND: StageKind;
    /// The pure step. `Err` refuses the input (counted as `rejected`, with the reason).
    fn process(&mut self, input: Self::In) -> Result<Option<Self::Out>, String>;
    /// Bodies the stage holds state for.
    fn bodies(&self) -> Vec<String>;
    /// The scene key (`anticipate/<site>/scene/<SCENE>`) the stage also listens to, if any.
    const SCENE: Option<&'static str> = None;
    /// A message on the scene key; `Err` refuses it (counted), the old scene stays.
    fn on_scene(&mut self, _payload: &[u8]) -> Result<(), (&'static str, String)> {
        Ok(())
    }
}
