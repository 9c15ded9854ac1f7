//! The validated body model and the layouts its forward pass and gradient run on.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Result, SmplError};
use crate::model::{ModelData, NUM_POSE_BLEND};
use mocap_types::NUM_JOINTS;

/// smplx's extra keypoints for SMPL (`VERTEX_IDS["smplh"]`), in smplx's joint order 24..44:
/// nose, right eye, left eye, right ear, left ear, left big toe, left small toe, left heel,
/// right big toe, right small toe, right heel, left thumb, index, middle, ring and pinky tips,
/// right thumb, index, middle, ring and pinky tips.
///
/// These ids address the 6890-vertex SMPL topology; pass them to
/// [`BodyModel::with_extra_keypoints`] to get smplx's 45-joint layout.
pub const SMPLH_EXTRA_VERTEX_IDS: [u32; 21] = [
    332, 6260, 2800, 4071, 583, 3216, 3226, 3387, 6617, 6624, 6787, 2746, 2319, 2445, 2556, 2673,
    6191, 5782, 5905, 6016, 6133,
];

/// Names of the 21 extra keypoints of [`SMPLH_EXTRA_VERTEX_IDS`] (smplx joints 24..44).
pub const EXTRA_KEYPOINT_NAMES: [&str; 21] = [
    "nose",
    "right_eye",
    "left_eye",
    "right_ear",
    "left_ear",
    "left_big_toe",
    "left_small_toe",
    "left_heel",
    "right_big_toe",
    "right_small_toe",
    "right_heel",
    "left_thumb",
    "left_index",
    "left_middle",
    "left_ring",
    "left_pinky",
    "right_thumb",
    "right_index",
    "right_middle",
    "right_ring",
    "right_pinky",
];

/// Pose-feature rows per joint (one 3 x 3 rotation minus identity): the zero-skipping group.
const POSE_ROWS_PER_JOINT: usize = 9;

/// Identity of a prepared model, so a [`crate::Workspace`] can tell which model filled it.
static NEXT_MODEL_ID: AtomicU64 = AtomicU64::new(1);

/// Skinning weights in compressed-row form: only the non-zero weights of each vertex.
#[derive(Debug, Clone)]
pub(crate) struct SparseWeights {
    /// `offsets[v]..offsets[v + 1]` index `joints` and `weights` for vertex `v`.
    pub(crate) offsets: Vec<u32>,
    /// Joint of each non-zero weight.
    pub(crate) joints: Vec<u8>,
    /// The non-zero weights.
    pub(crate) weights: Vec<f32>,
}

/// A validated SMPL-format body model, ready to run.
///
/// Besides the raw [`ModelData`] it holds the layouts the forward pass and the gradient use:
/// one row-major blend matrix `[shapedirs; posedirs]` of `(NB + 207) x 3V` (so the shape and
/// pose blend shapes of a whole batch are one matrix product), the rest joints regressed from
/// the template and from each shape direction (joint regression is linear in the betas, so
/// the regressor never touches a vertex at run time), and sparse skinning weights.
#[derive(Debug, Clone)]
pub struct BodyModel {
    data: ModelData,
    pub(crate) id: u64,
    pub(crate) nv: usize,
    pub(crate) nb: usize,
    /// `(NB + 207) x 3V`: row `l < NB` is shape direction `l`, row `NB + p` is pose blend
    /// shape `p`; column `3v + c`. Stored packed in column tiles, without the pose row
    /// groups that are exactly zero in a tile (see `blend::pack`).
    pub(crate) blend: crate::blend::Packed,
    /// Rest joints of the template, `24 x 3` (f64: regressed once in double precision).
    pub(crate) j_template: [f64; 3 * NUM_JOINTS],
    /// Rest-joint shape directions, `72 x NB` row-major: `J = j_template + j_shapedirs * betas`.
    pub(crate) j_shapedirs: Vec<f64>,
    pub(crate) skin: SparseWeights,
    pub(crate) parents: [usize; NUM_JOINTS],
    pub(crate) extra_ids: Vec<u32>,
}

impl BodyModel {
    /// Validates `data` and prepares it for the forward pass.
    ///
    /// The model starts with no extra keypoints (24 output joints); see
    /// [`BodyModel::with_extra_keypoints`].
    pub fn new(data: ModelData) -> Result<Self> {
        data.validate("model data")?;
        let nv = data.num_vertices();
        let nb = data.num_betas;
        let n3 = 3 * nv;
        let nx = nb + NUM_POSE_BLEND;

        let mut blend = vec![0.0f32; nx * n3];
        for (i, &s) in data.shapedirs.iter().enumerate() {
            // shapedirs is V x 3 x NB: i = (3v + c) * NB + l.
            let (col, l) = (i / nb, i % nb);
            blend[l * n3 + col] = s;
        }
        for (i, &p) in data.posedirs.iter().enumerate() {
            // posedirs is V x 3 x 207: i = (3v + c) * 207 + p.
            let (col, row) = (i / NUM_POSE_BLEND, i % NUM_POSE_BLEND);
            blend[(nb + row) * n3 + col] = p;
        }
        // Pose correctives are often localised near their joint: drop, per column tile, each
        // joint's 9 pose rows where they are exactly zero (exact: see `blend`). The NB shape
        // rows are always kept.
        let blend = crate::blend::pack(nx, n3, &blend, nb, POSE_ROWS_PER_JOINT);

        let mut j_template = [0.0f64; 3 * NUM_JOINTS];
        let mut j_shapedirs = vec![0.0f64; 3 * NUM_JOINTS * nb];
        for k in 0..NUM_JOINTS {
            let row = &data.j_regressor[k * nv..(k + 1) * nv];
            for (v, &w) in row.iter().enumerate() {
                if w == 0.0 {
                    continue;
                }
                let w = f64::from(w);
                for c in 0..3 {
                    j_template[3 * k + c] += w * f64::from(data.v_template[3 * v + c]);
                    let sd = &data.shapedirs[(3 * v + c) * nb..(3 * v + c + 1) * nb];
                    let jd = &mut j_shapedirs[(3 * k + c) * nb..(3 * k + c + 1) * nb];
                    for (j, &s) in jd.iter_mut().zip(sd) {
                        *j += w * f64::from(s);
                    }
                }
            }
        }

        let mut skin = SparseWeights {
            offsets: Vec::with_capacity(nv + 1),
            joints: Vec::new(),
            weights: Vec::new(),
        };
        skin.offsets.push(0);
        for v in 0..nv {
            for (k, &w) in data.weights[v * NUM_JOINTS..(v + 1) * NUM_JOINTS].iter().enumerate() {
                if w != 0.0 {
                    skin.joints.push(k as u8);
                    skin.weights.push(w);
                }
            }
            skin.offsets.push(skin.weights.len() as u32);
        }

        let mut parents = [0usize; NUM_JOINTS];
        for (k, p) in parents.iter_mut().enumerate().skip(1) {
            // validate() guarantees 0 <= parents[k] < k for k >= 1.
            *p = data.parents[k] as usize;
        }

        Ok(Self {
            data,
            id: NEXT_MODEL_ID.fetch_add(1, Ordering::Relaxed),
            nv,
            nb,
            blend,
            j_template,
            j_shapedirs,
            skin,
            parents,
            extra_ids: Vec::new(),
        })
    }

    /// Returns the model with extra output keypoints taken from these vertices (after
    /// translation), appended to the 24 joints in the given order.
    ///
    /// With [`SMPLH_EXTRA_VERTEX_IDS`] on a 6890-vertex SMPL model this is smplx's 45-joint
    /// layout. An empty slice removes the extras.
    ///
    /// # Errors
    /// [`SmplError::BadInput`] (argument `extra_vertex_ids`) if an id is not a vertex.
    pub fn with_extra_keypoints(mut self, extra_vertex_ids: &[u32]) -> Result<Self> {
        self.set_extra_keypoints(extra_vertex_ids)?;
        Ok(self)
    }

    /// In-place form of [`BodyModel::with_extra_keypoints`].
    ///
    /// # Errors
    /// [`SmplError::BadInput`] (argument `extra_vertex_ids`) if an id is not a vertex; the
    /// model is then unchanged.
    pub fn set_extra_keypoints(&mut self, extra_vertex_ids: &[u32]) -> Result<()> {
        if let Some((i, &id)) =
            extra_vertex_ids.iter().enumerate().find(|(_, &id)| id as usize >= self.nv)
        {
            return Err(SmplError::BadInput {
                argument: "extra_vertex_ids",
                message: format!(
                    "entry {i} is vertex {id}, but the model has {} vertices",
                    self.nv
                ),
            });
        }
        self.extra_ids = extra_vertex_ids.to_vec();
        // The output layout changed: workspaces filled before must not be reused for a vjp.
        self.id = NEXT_MODEL_ID.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// The vertex ids of the extra keypoints (empty: 24 output joints only).
    pub fn extra_keypoints(&self) -> &[u32] {
        &self.extra_ids
    }

    /// The model's arrays.
    pub fn data(&self) -> &ModelData {
        &self.data
    }

    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        self.nv
    }

    /// Number of skeleton joints (24).
    pub fn num_joints(&self) -> usize {
        NUM_JOINTS
    }

    /// Number of output joints of the forward pass: 24 plus the extra keypoints.
    pub fn num_output_joints(&self) -> usize {
        NUM_JOINTS + self.extra_ids.len()
    }

    /// Number of shape components.
    pub fn num_betas(&self) -> usize {
        self.nb
    }

    /// The triangles.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.data.faces
    }

    /// The rest-pose joints for the given shape (`24 x 3`, row-major), regressed from the
    /// shaped template as smplx does.
    ///
    /// # Errors
    /// [`SmplError::BadInput`] (argument `betas`) if `betas` does not hold exactly
    /// [`BodyModel::num_betas`] finite values.
    pub fn rest_joints(&self, betas: &[f32]) -> Result<[f32; 3 * NUM_JOINTS]> {
        crate::forward::check_values("betas", betas, self.nb, 1)?;
        let j = self.rest_joints_f64(betas);
        Ok(j.map(|x| x as f32))
    }

    /// Rest joints `J = j_template + j_shapedirs * betas` in f64.
    pub(crate) fn rest_joints_f64(&self, betas: &[f32]) -> [f64; 3 * NUM_JOINTS] {
        let mut j = self.j_template;
        for (i, ji) in j.iter_mut().enumerate() {
            let row = &self.j_shapedirs[i * self.nb..(i + 1) * self.nb];
            *ji += row.iter().zip(betas).map(|(&s, &b)| s * f64::from(b)).sum::<f64>();
        }
        j
    }
}
