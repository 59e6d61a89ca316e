//! The five pipeline stages. Each is a plain struct with a pure step (feed it a message, get its
//! output: testable without Zenoh) and is served on the bus by the thin adapter in [`adapter`].

pub mod adapter;
pub mod capture;
pub mod compare;
pub mod intent;
pub mod lockstep;
pub mod normalise;
pub mod occupancy;
pub mod predict;
pub mod ros2_capture;
pub mod ros2_out;
pub mod safety;
pub mod voxels;

use anticipate_core::config::StageKind;
use anticipate_core::keys::Stream;
use anticipate_core::messages::WireMessage;

/// A stage that turns one input message into at most one output message.
pub trait Stage: Send + 'static {
    type In: WireMessage;
    type Out: WireMessage;
    const KIND: StageKind;
    /// The pure step. `Err` refuses the input (counted as `rejected`, with the reason).
    fn process(&mut self, input: Self::In) -> Result<Option<Self::Out>, String>;
    /// Several inputs at once, in arrival order (everything that was queued when the stage got
    /// to them): one result per input, each what `process` would have given. A stage that serves
    /// them cheaper together (predict: one batched pass of the network for all bodies of a
    /// tick) overrides this.
    fn process_batch(&mut self, inputs: Vec<Self::In>) -> Vec<Result<Option<Self::Out>, String>> {
        inputs.into_iter().map(|m| self.process(m)).collect()
    }
    /// Everything queued when the stage got to it, before it is served (in steps). A stage
    /// that is behind finds several inputs of one body in it; where only the newest is worth
    /// serving (predict: a forecast of an older pose is out of date before it is made), it
    /// takes the older ones out here, keeping what state they carry, and says how many outputs
    /// it will not make (counted as `superseded`). Default: it serves every input.
    fn supersede(&mut self, _queued: &mut Vec<Self::In>) -> u64 {
        0
    }
    /// The stream the stage reads (default: its input message's own; intent reads the mean
    /// forecasts when predict publishes them ahead, `intent.input`).
    fn input_stream(&self) -> Stream {
        Self::In::STREAM
    }
    /// The stream [`Stage::ahead`] publishes on; `None` (the default): nothing ahead.
    fn ahead_stream(&self) -> Option<Stream> {
        None
    }
    /// Outputs published for the whole queue (after [`Stage::supersede`]) before it is served
    /// in steps, on [`Stage::ahead_stream`]: predict's mean forecasts, which intent scores and
    /// which cost a fraction of the sampled futures that occupancy and safety wait for. Leaves
    /// the stage's state as it was: the steps then serve the same inputs as if it had not run.
    fn ahead(&mut self, _queued: &[Self::In]) -> Vec<Self::Out> {
        vec![]
    }
    /// Predict: the predictor's id and a hash of its model's files, for discovery.
    fn predictor(&self) -> (Option<String>, Option<String>) {
        (None, None)
    }
    /// Bodies the stage holds state for.
    fn bodies(&self) -> Vec<String>;
    /// Frees the state of a body the adapter has forgotten (silent past `stages.forget_after_s`,
    /// so a flood of new body ids cannot grow the stage without bound).
    fn forget(&mut self, source: &anticipate_core::keys::Source);
    /// The scene keys (`anticipate/<site>/scene/<name>`) the stage also listens to.
    const SCENES: &'static [&'static str] = &[];
    /// A message on scene key `name`; `Err` refuses it (counted), the old scene stays.
    fn on_scene(&mut self, _name: &str, _payload: &[u8]) -> Result<(), (&'static str, String)> {
        Ok(())
    }
    /// Robot-facing stages: what to publish for a body whose input is older than the deadline,
    /// instead of going quiet (None: nothing).
    fn stale_output(&mut self, _source: &anticipate_core::keys::Source, _now_s: f64, _age_s: f64) -> Option<Self::Out> {
        None
    }
}

/// For [`Stage::supersede`]: keeps the newest of each body's queued inputs, in their order, and
/// hands every older one to `older`, oldest first.
pub fn keep_newest_per_body<M: WireMessage>(queued: &mut Vec<M>, mut older: impl FnMut(M)) {
    let newest: std::collections::HashMap<anticipate_core::keys::Source, usize> =
        queued.iter().enumerate().map(|(i, m)| (m.source(), i)).collect();
    if newest.len() == queued.len() {
        return;
    }
    let mut kept = Vec::with_capacity(newest.len());
    for (i, m) in std::mem::take(queued).into_iter().enumerate() {
        if newest[&m.source()] == i {
            kept.push(m);
        } else {
            older(m);
        }
    }
    *queued = kept;
}
