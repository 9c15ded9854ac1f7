//! The validated body model (forward pass and gradient are added here).

use crate::error::Result;
use crate::model::ModelData;
use mocap_types::NUM_JOINTS;

/// A validated SMPL-format body model, ready to run.
#[derive(Debug, Clone)]
pub struct BodyModel {
    data: ModelData,
}

impl BodyModel {
    /// Validates `data` and prepares it for the forward pass.
    pub fn new(data: ModelData) -> Result<Self> {
        data.validate("model data")?;
        Ok(Self { data })
    }

    /// The model's arrays.
    pub fn data(&self) -> &ModelData {
        &self.data
    }

    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        self.data.num_vertices()
    }

    /// Number of skeleton joints (24).
    pub fn num_joints(&self) -> usize {
        NUM_JOINTS
    }

    /// Number of shape components.
    pub fn num_betas(&self) -> usize {
        self.data.num_betas
    }

    /// The triangles.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.data.faces
    }
}
