//! Body parameters and the SMPL skeleton's fixed structure.

/// Number of SMPL joints (root included).
pub const NUM_JOINTS: usize = 24;
/// Number of SMPL body joints below the root (the network's theta).
pub const NUM_BODY_JOINTS: usize = 23;
/// Length of the full axis-angle pose vector (root + body joints).
pub const POSE_DIM: usize = 3 * NUM_JOINTS;

/// The 24 SMPL joints in SMPL's (and smplx's) order.
pub const SMPL_JOINT_NAMES: [&str; NUM_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
];

/// Parent of each SMPL joint (`-1` for the root). Every parent precedes its child.
pub const SMPL_PARENTS: [i32; NUM_JOINTS] =
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21];

/// SMPL parameters of one body.
///
/// `pose` holds 24 axis-angle vectors (radians), root first, in [`SMPL_JOINT_NAMES`] order;
/// `transl` is added to every vertex and joint last, as smplx does.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyParams {
    /// Shape coefficients (usually 10).
    pub betas: Vec<f32>,
    /// Axis-angle pose, 72 values: root (global orientation) then the 23 body joints.
    pub pose: [f32; POSE_DIM],
    /// Translation in metres, added after posing.
    pub transl: [f32; 3],
}

impl BodyParams {
    /// The rest body: zero shape, zero pose, zero translation, with `num_betas` shape values.
    pub fn zeros(num_betas: usize) -> Self {
        Self { betas: vec![0.0; num_betas], pose: [0.0; POSE_DIM], transl: [0.0; 3] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parents_precede_children() {
        assert_eq!(SMPL_PARENTS[0], -1);
        for (k, &p) in SMPL_PARENTS.iter().enumerate().skip(1) {
            assert!(p >= 0 && (p as usize) < k, "joint {k} has parent {p}");
        }
    }
}
