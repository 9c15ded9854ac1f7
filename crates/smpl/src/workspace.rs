//! The reusable buffers of the forward pass and the gradient.

use mocap_types::NUM_JOINTS;

use crate::body_model::BodyModel;
use crate::model::NUM_POSE_BLEND;

/// Vertices per skinning task.
pub(crate) const CHUNK: usize = 256;
/// Per-chunk partial sums of the gradient: 24 skinning transforms (3 x 4) and the translation.
pub(crate) const PARTIAL: usize = 12 * NUM_JOINTS + 3;

/// The per-sample kinematic state a forward pass keeps for the gradient (f64: it is small).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sample {
    /// The full axis-angle pose (root first).
    pub(crate) pose: [f64; 3 * NUM_JOINTS],
    /// Rest joints regressed from the shaped template.
    pub(crate) j_rest: [f64; 3 * NUM_JOINTS],
    /// Local rotations `R_k` (row-major 3x3).
    pub(crate) rot: [[f64; 9]; NUM_JOINTS],
    /// Global rotations `G_k[:3, :3]`.
    pub(crate) rot_global: [[f64; 9]; NUM_JOINTS],
    /// Global translations `G_k[:3, 3]` (the posed joints before `transl`).
    pub(crate) t_global: [[f64; 3]; NUM_JOINTS],
    /// Skinning transforms `A_k` (3 x 4 row-major, rest joint subtracted; 4 zeros of padding
    /// so one transform is one 16-lane vector).
    pub(crate) a: [[f32; 16]; NUM_JOINTS],
    /// The translation added last.
    pub(crate) transl: [f32; 3],
}

impl Default for Sample {
    fn default() -> Self {
        Self {
            pose: [0.0; 3 * NUM_JOINTS],
            j_rest: [0.0; 3 * NUM_JOINTS],
            rot: [[0.0; 9]; NUM_JOINTS],
            rot_global: [[0.0; 9]; NUM_JOINTS],
            t_global: [[0.0; 3]; NUM_JOINTS],
            a: [[0.0; 16]; NUM_JOINTS],
            transl: [0.0; 3],
        }
    }
}

/// Reusable buffers for [`BodyModel::forward`] and [`BodyModel::vjp`].
///
/// Keep one per thread of callers and pass it to every call: buffers grow to the largest batch
/// seen and are then reused, so steady-state calls do not allocate. The workspace also holds the
/// outputs of the last forward pass (see [`Workspace::vertices`], [`Workspace::joints`]), the
/// state the gradient needs, and the gradients of the last [`BodyModel::vjp`].
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    /// Id of the model of the last forward pass (0: none yet).
    pub(crate) model_id: u64,
    pub(crate) batch: usize,
    pub(crate) num_vertices: usize,
    pub(crate) num_out_joints: usize,
    pub(crate) samples: Vec<Sample>,
    /// `B x (NB + 207)`: betas then pose feature, the left operand of the blend product.
    pub(crate) x: Vec<f32>,
    /// `v_posed`, tile-major (see `blend`).
    pub(crate) v_posed: Vec<f32>,
    pub(crate) vertices: Vec<f32>,
    pub(crate) joints: Vec<f32>,
    /// Vertex gradient with the extra-keypoint gradients scattered in (when needed).
    pub(crate) g_vertices: Vec<f32>,
    pub(crate) g_v_posed: Vec<f32>,
    pub(crate) g_x: Vec<f32>,
    pub(crate) partial: Vec<f32>,
    /// Per-tile partial products of the gradient's blend product.
    pub(crate) blend_partial: Vec<f32>,
    pub(crate) g_betas: Vec<f32>,
    pub(crate) g_pose: Vec<f32>,
    pub(crate) g_transl: Vec<f32>,
}

/// Sets `v` to `n` values, reusing its allocation (contents are overwritten by the caller).
pub(crate) fn fit(v: &mut Vec<f32>, n: usize) {
    v.resize(n, 0.0);
}

impl Workspace {
    /// An empty workspace; it sizes itself on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sizes the forward buffers for `batch` samples of `model`.
    pub(crate) fn prepare_forward(&mut self, model: &BodyModel, batch: usize) {
        let n3 = 3 * model.nv;
        self.model_id = 0; // invalid until the forward pass completes
        self.batch = batch;
        self.num_vertices = model.nv;
        self.num_out_joints = model.num_output_joints();
        self.samples.resize(batch, Sample::default());
        fit(&mut self.x, batch * (model.nb + NUM_POSE_BLEND));
        fit(&mut self.v_posed, batch * crate::blend::padded(n3));
        fit(&mut self.vertices, batch * n3);
        fit(&mut self.joints, batch * 3 * self.num_out_joints);
    }

    /// Batch size of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Vertices of the last forward pass, `B x V x 3` row-major (metres, `transl` included).
    pub fn vertices(&self) -> &[f32] {
        &self.vertices
    }

    /// Joints of the last forward pass, `B x J x 3` with `J = 24 + extras`
    /// ([`BodyModel::num_output_joints`]), `transl` included.
    pub fn joints(&self) -> &[f32] {
        &self.joints
    }
}
