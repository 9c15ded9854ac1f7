//! Node implementations, one family per file: each node kind's definition ([`NodeDef`]), its
//! forward step and its vector-Jacobian product.
//!
//! Values flow between nodes per batch of frames. A node's `forward` reads its inputs (through
//! its port constants) and returns its outputs; `backward` receives d loss / d outputs and
//! returns d loss / d inputs (the runner accumulates them and walks the nodes in reverse order).
//! Predictors consume the gradient of their parameters: the regressor injects it into dfdx and
//! takes an optimiser step (Adam or SGD, [`Step::optimizer`]), free parameters take their own.
//!
//! [`NodeDef`]: crate::registry::NodeDef

pub mod animation;
pub mod drift;
pub mod geometry;
pub mod losses;
pub mod pose_mixture;
pub mod pose_prior;
pub mod predictors;
pub mod sinks;
pub mod source;

pub use geometry::{CameraNode, CameraSettings, Projection, SmplNode, SmplSettings, NOMINAL_DEPTH};
pub use losses::{
    KeypointLossSettings, MotionLossSettings, RotationLoss, SegmentationLossSettings,
    SupervisionSettings,
};
pub use predictors::{
    FreeInit, FreeParametersSettings, NetPreset, RegressorSettings, RotationOutput,
};
pub use sinks::WriterSettings;
pub use source::{
    Evidence, SurrealSettings, SyntheticPreset, SyntheticSettings, VideoFolderSettings,
};

use crate::error::GraphError;
use crate::ports::{Grads, Inputs, Outputs};
use crate::sample::Params;
use mocap_net::{BnMode, Optimizer, Regressor};
use mocap_smpl::BodyModel;
use std::collections::HashMap;
use std::path::PathBuf;

/// Settings of a kind that has none: written `Kind()` in RON.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Empty {}

/// What the schedule is doing in this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Supervised pretraining.
    Train,
    /// Test-time adaptation of the network.
    Adapt,
    /// Direct optimisation of free parameters.
    Optimize,
    /// Forward only, sinks active.
    Evaluate,
}

/// Which frame a batch entry is: the step's index, not data (the data arrive on edges).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameId {
    /// Index of the sequence within the source.
    pub sequence: usize,
    /// Index of the frame within its sequence.
    pub frame: usize,
}

/// Everything a node may read about the current step besides its inputs.
pub struct Step<'a> {
    /// The batch's frames, in batch order (every per-frame value follows this order).
    pub frames: &'a [FrameId],
    /// Consecutive frame pairs `(t, t + 1)` as indices into `frames`.
    pub pairs: &'a [(usize, usize)],
    /// The schedule's mode.
    pub mode: Mode,
    /// Optimiser settings of the step (the update rule and its rate).
    pub optimizer: Optimizer,
    /// BatchNorm mode for adaptation.
    pub bn: BnMode,
    /// The body model (faces, rest joints).
    pub model: &'a BodyModel,
    /// Collected outputs of sinks.
    pub sinks: &'a mut SinkState,
}

/// Per-frame records sinks collect during evaluation.
#[derive(Debug, Default)]
pub struct SinkState {
    /// Output folder of the run.
    pub out: PathBuf,
    /// Sequence names by index.
    pub sequence_names: HashMap<usize, String>,
    /// `(sequence, frame, errors)`.
    pub frame_errors: Vec<(usize, usize, crate::metrics::FrameErrors)>,
    /// Errors of the final evaluation passes, `(sequence, frame, errors)`.
    pub evaluated: Vec<(usize, usize, crate::metrics::FrameErrors)>,
    /// `(sequence, frame, params, crop)` of every evaluated frame.
    pub params: Vec<(usize, usize, Params, mocap_types::Crop)>,
    /// Files written.
    pub written: Vec<PathBuf>,
    /// The camera's known focal length (full-image pixels) under `KnownFocal`: the writers then
    /// derive each frame's depth from the predicted focal output ([`CameraNode`]).
    pub known_focal: Option<f32>,
}

impl SinkState {
    /// The name of sequence `s` (for output files).
    pub fn seq_name(&self, s: usize) -> String {
        self.sequence_names.get(&s).cloned().unwrap_or_else(|| format!("seq_{s:05}"))
    }
}

/// One node of a running pipeline.
pub trait Node {
    /// Called before a sequence is processed by Adapt, Optimize or Evaluate, with a seed of the
    /// sequence.
    fn begin_sequence(&mut self, _seed: u64) -> Result<(), GraphError> {
        Ok(())
    }
    /// The forward step.
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError>;
    /// d loss / d inputs from d loss / d outputs (`grads` may be empty for loss nodes: their
    /// output's gradient is 1).
    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, crate::ports::Grad)>, GraphError> {
        Ok(Vec::new())
    }
    /// Called once after the schedule, to write files (`depth`: the camera model's depth).
    fn finish(
        &mut self,
        _sinks: &mut SinkState,
        _model: &BodyModel,
        _depth: f32,
    ) -> Result<(), GraphError> {
        Ok(())
    }
    /// The regressor inside, if this node is one (for checkpoints).
    fn regressor(&mut self) -> Option<&mut Regressor> {
        None
    }
}

/// A weight setting: finite and non-negative.
pub(crate) fn check_weight(
    field: &'static str,
    w: f32,
) -> Result<(), crate::registry::SettingsProblem> {
    if w.is_finite() && w >= 0.0 {
        Ok(())
    } else {
        Err(crate::registry::SettingsProblem::new(
            field,
            format!("must be finite and >= 0, got {w}"),
        ))
    }
}

/// The ground-truth parameters of batch entry `i`, or an error naming the frame.
pub(crate) fn truth_frame<'a>(
    truth: &'a [Option<std::sync::Arc<crate::sample::FrameTruth>>],
    frames: &[FrameId],
    i: usize,
) -> Result<&'a crate::sample::FrameTruth, GraphError> {
    truth.get(i).and_then(|t| t.as_deref()).ok_or_else(|| GraphError::Frame {
        sequence: frames.get(i).map_or(0, |f| f.sequence),
        frame: frames.get(i).map_or(0, |f| f.frame),
        problem: "has no ground truth".into(),
    })
}

pub(crate) fn truth_params<'a>(
    truth: &'a [Option<std::sync::Arc<crate::sample::FrameTruth>>],
    frames: &[FrameId],
    i: usize,
) -> Result<&'a Params, GraphError> {
    truth_frame(truth, frames, i).map(|t| &t.params)
}
