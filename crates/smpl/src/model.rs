//! The body model's arrays and their validation.

use crate::error::{Result, SmplError};
use mocap_types::NUM_JOINTS;

/// Number of pose blend-shape coefficients: 23 body joints x 9 rotation-matrix entries.
pub const NUM_POSE_BLEND: usize = 9 * (NUM_JOINTS - 1);

/// The raw arrays of an SMPL-format model, in the layouts of the SMPL files (all row-major).
///
/// This is what loaders produce and what [`crate::BodyModel::new`] validates. `V` is the number of
/// vertices, `NB` the number of shape components kept.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelData {
    /// Rest-pose template, `V x 3`.
    pub v_template: Vec<f32>,
    /// Shape blend shapes, `V x 3 x NB`.
    pub shapedirs: Vec<f32>,
    /// Number of shape components `NB`.
    pub num_betas: usize,
    /// Pose-corrective blend shapes, `V x 3 x 207`.
    pub posedirs: Vec<f32>,
    /// Joint regressor, dense `24 x V`.
    pub j_regressor: Vec<f32>,
    /// Skinning weights, `V x 24`.
    pub weights: Vec<f32>,
    /// Triangles, `F x 3` vertex indices.
    pub faces: Vec<[u32; 3]>,
    /// Parent of each joint; `parents[0] == -1`, and `parents[k] < k`.
    pub parents: [i32; NUM_JOINTS],
}

impl ModelData {
    /// Number of vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.v_template.len() / 3
    }

    /// Checks every array's length and content against the others.
    ///
    /// `source_name` names where the data came from in error messages (a file path, or
    /// `"model data"`).
    pub fn validate(&self, source_name: &str) -> Result<()> {
        let bad = |key: &str, message: String| SmplError::BadArray {
            source_name: source_name.to_string(),
            key: key.to_string(),
            message,
        };
        let n = self.v_template.len();
        if n == 0 || !n.is_multiple_of(3) {
            return Err(bad("v_template", format!("expected V x 3 values with V > 0, got {n}")));
        }
        let v = n / 3;
        let check_len = |key: &str, got: usize, want: usize, layout: &str| {
            if got == want {
                Ok(())
            } else {
                Err(bad(key, format!("expected {layout} = {want} values for V = {v}, got {got}")))
            }
        };
        if self.num_betas == 0 {
            return Err(bad("shapedirs", "expected at least one shape component".into()));
        }
        check_len("shapedirs", self.shapedirs.len(), v * 3 * self.num_betas, "V x 3 x NB")?;
        check_len("posedirs", self.posedirs.len(), v * 3 * NUM_POSE_BLEND, "V x 3 x 207")?;
        check_len("J_regressor", self.j_regressor.len(), NUM_JOINTS * v, "24 x V")?;
        check_len("weights", self.weights.len(), v * NUM_JOINTS, "V x 24")?;
        for (key, values) in [
            ("v_template", &self.v_template),
            ("shapedirs", &self.shapedirs),
            ("posedirs", &self.posedirs),
            ("J_regressor", &self.j_regressor),
            ("weights", &self.weights),
        ] {
            if let Some(i) = values.iter().position(|x| !x.is_finite()) {
                return Err(bad(key, format!("value {i} is not finite ({})", values[i])));
            }
        }
        if let Some((i, f)) =
            self.faces.iter().enumerate().find(|(_, f)| f.iter().any(|&x| x as usize >= v))
        {
            return Err(bad("f", format!("face {i} = {f:?} indexes past the {v} vertices")));
        }
        if self.parents[0] != -1 {
            return Err(bad(
                "kintree_table",
                format!("root parent must be -1, got {}", self.parents[0]),
            ));
        }
        for (k, &p) in self.parents.iter().enumerate().skip(1) {
            if p < 0 || p as usize >= k {
                return Err(bad(
                    "kintree_table",
                    format!("joint {k} has parent {p}; every parent must precede its child"),
                ));
            }
        }
        Ok(())
    }
}
