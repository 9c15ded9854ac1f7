//! OpenPose keypoint layouts (BODY_25, COCO-18) and their mapping to SMPL joints.
//!
//! OpenPose orders (from its output documentation):
//!
//! | # | BODY_25 | COCO-18 | SMPL joint |
//! |---|---|---|---|
//! | 0 | Nose | Nose | - |
//! | 1 | Neck | Neck | 12 neck |
//! | 2 | RShoulder | RShoulder | 17 right_shoulder |
//! | 3 | RElbow | RElbow | 19 right_elbow |
//! | 4 | RWrist | RWrist | 21 right_wrist |
//! | 5 | LShoulder | LShoulder | 16 left_shoulder |
//! | 6 | LElbow | LElbow | 18 left_elbow |
//! | 7 | LWrist | LWrist | 20 left_wrist |
//! | 8 | MidHip | RHip | 0 pelvis / 2 right_hip |
//! | 9 | RHip | RKnee | 2 right_hip / 5 right_knee |
//! | 10 | RKnee | RAnkle | 5 right_knee / 8 right_ankle |
//! | 11 | RAnkle | LHip | 8 right_ankle / 1 left_hip |
//! | 12 | LHip | LKnee | 1 left_hip / 4 left_knee |
//! | 13 | LKnee | LAnkle | 4 left_knee / 7 left_ankle |
//! | 14 | LAnkle | REye | 7 left_ankle / - |
//! | 15 | REye | LEye | - |
//! | 16 | LEye | REar | - |
//! | 17 | REar | LEar | - |
//! | 18 | LEar | | - |
//! | 19-21 | LBigToe, LSmallToe, LHeel | | - (21 LHeel: none; SMPL 10 left_foot is nearest the toes, unused) |
//! | 22-24 | RBigToe, RSmallToe, RHeel | | - |
//!
//! The mapped pairs are the joints the two skeletons share; SMPL's hip joints sit a little
//! higher and wider than OpenPose's, which is the usual, accepted mismatch. Keypoints with no
//! SMPL joint (face, toes, heels) are written with confidence 0 from SMPL data and ignored when
//! read back into SMPL order.

use crate::motion::MIRROR_JOINT;
use mocap_types::{Keypoints2d, NUM_JOINTS};
use serde::{Deserialize, Serialize};

/// An OpenPose body keypoint layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum OpenPoseLayout {
    /// The 25-keypoint BODY_25 model.
    #[serde(rename = "BODY_25")]
    Body25,
    /// The 18-keypoint COCO model.
    #[serde(rename = "COCO")]
    Coco18,
}

/// BODY_25 keypoint names in OpenPose's order.
pub const BODY_25_NAMES: [&str; 25] = [
    "Nose",
    "Neck",
    "RShoulder",
    "RElbow",
    "RWrist",
    "LShoulder",
    "LElbow",
    "LWrist",
    "MidHip",
    "RHip",
    "RKnee",
    "RAnkle",
    "LHip",
    "LKnee",
    "LAnkle",
    "REye",
    "LEye",
    "REar",
    "LEar",
    "LBigToe",
    "LSmallToe",
    "LHeel",
    "RBigToe",
    "RSmallToe",
    "RHeel",
];

/// COCO-18 keypoint names in OpenPose's order.
pub const COCO_18_NAMES: [&str; 18] = [
    "Nose",
    "Neck",
    "RShoulder",
    "RElbow",
    "RWrist",
    "LShoulder",
    "LElbow",
    "LWrist",
    "RHip",
    "RKnee",
    "RAnkle",
    "LHip",
    "LKnee",
    "LAnkle",
    "REye",
    "LEye",
    "REar",
    "LEar",
];

/// SMPL joint of each BODY_25 keypoint (`None`: no SMPL joint).
pub const BODY_25_FROM_SMPL: [Option<usize>; 25] = [
    None,
    Some(12),
    Some(17),
    Some(19),
    Some(21),
    Some(16),
    Some(18),
    Some(20),
    Some(0),
    Some(2),
    Some(5),
    Some(8),
    Some(1),
    Some(4),
    Some(7),
    None,
    None,
    None,
    None,
    None,
    None,
    None,
    None,
    None,
    None,
];

/// SMPL joint of each COCO-18 keypoint (`None`: no SMPL joint).
pub const COCO_18_FROM_SMPL: [Option<usize>; 18] = [
    None,
    Some(12),
    Some(17),
    Some(19),
    Some(21),
    Some(16),
    Some(18),
    Some(20),
    Some(2),
    Some(5),
    Some(8),
    Some(1),
    Some(4),
    Some(7),
    None,
    None,
    None,
    None,
];

/// Left/right pairs of SMPL joints `(left, right)`.
pub const SMPL_LR_PAIRS: [(usize, usize); 9] =
    [(1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21), (22, 23)];

impl OpenPoseLayout {
    /// Number of keypoints.
    pub fn len(self) -> usize {
        self.names().len()
    }

    /// Never true (layouts have keypoints); present for API symmetry with `len`.
    pub fn is_empty(self) -> bool {
        false
    }

    /// Keypoint names in order.
    pub fn names(self) -> &'static [&'static str] {
        match self {
            OpenPoseLayout::Body25 => &BODY_25_NAMES,
            OpenPoseLayout::Coco18 => &COCO_18_NAMES,
        }
    }

    /// SMPL joint of each keypoint.
    pub fn from_smpl(self) -> &'static [Option<usize>] {
        match self {
            OpenPoseLayout::Body25 => &BODY_25_FROM_SMPL,
            OpenPoseLayout::Coco18 => &COCO_18_FROM_SMPL,
        }
    }

    /// The layout with `n` keypoints, if any.
    pub fn with_len(n: usize) -> Option<Self> {
        match n {
            25 => Some(OpenPoseLayout::Body25),
            18 => Some(OpenPoseLayout::Coco18),
            _ => None,
        }
    }

    /// Left/right keypoint pairs of this layout (for swap noise).
    pub fn lr_pairs(self) -> Vec<(usize, usize)> {
        let names = self.names();
        let mut pairs = Vec::new();
        for (i, n) in names.iter().enumerate() {
            if let Some(rest) = n.strip_prefix('L') {
                if let Some(j) = names.iter().position(|m| m.strip_prefix('R') == Some(rest)) {
                    pairs.push((i, j));
                }
            }
        }
        pairs
    }
}

/// SMPL-order keypoints (24) to an OpenPose layout; unmapped keypoints get confidence 0.
pub fn smpl_to_openpose(smpl: &Keypoints2d, layout: OpenPoseLayout) -> Keypoints2d {
    let map = layout.from_smpl();
    let mut pts = vec![[0.0f32; 2]; map.len()];
    let mut conf = vec![0.0f32; map.len()];
    for (k, m) in map.iter().enumerate() {
        if let Some(j) = *m {
            if j < smpl.len() && smpl.confidences()[j] > 0.0 {
                pts[k] = smpl.points()[j];
                conf[k] = smpl.confidences()[j];
            }
        }
    }
    Keypoints2d::new(pts, conf).unwrap_or_else(|_| smpl.clone())
}

/// OpenPose-layout keypoints to SMPL order (24); SMPL joints without a keypoint get
/// confidence 0.
pub fn openpose_to_smpl(kp: &Keypoints2d, layout: OpenPoseLayout) -> Keypoints2d {
    let mut pts = vec![[0.0f32; 2]; NUM_JOINTS];
    let mut conf = vec![0.0f32; NUM_JOINTS];
    for (k, m) in layout.from_smpl().iter().enumerate() {
        if let (Some(j), true) = (*m, k < kp.len()) {
            if kp.confidences()[k] > 0.0 {
                pts[j] = kp.points()[k];
                conf[j] = kp.confidences()[k];
            }
        }
    }
    Keypoints2d::new(pts, conf).unwrap_or_else(|_| kp.clone())
}

/// Exchanges left and right SMPL joints (a mirror permutation), e.g. for SURREAL's joints.
pub fn swap_smpl_left_right<T: Copy>(joints: &[T]) -> Vec<T> {
    (0..joints.len()).map(|j| joints[if j < NUM_JOINTS { MIRROR_JOINT[j] } else { j }]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mappings_agree_with_names() {
        let smpl = mocap_types::SMPL_JOINT_NAMES;
        for layout in [OpenPoseLayout::Body25, OpenPoseLayout::Coco18] {
            for (name, m) in layout.names().iter().zip(layout.from_smpl()) {
                if let Some(j) = m {
                    let s = smpl[*j];
                    let side_ok = match name.chars().next() {
                        Some('L') => s.starts_with("left"),
                        Some('R') => s.starts_with("right"),
                        _ => !s.starts_with("left") && !s.starts_with("right"),
                    };
                    assert!(side_ok, "{name} -> {s}");
                    let part = name.trim_start_matches(['L', 'R']).to_lowercase();
                    assert!(
                        s.contains(&part) || (part == "midhip" && s == "pelvis"),
                        "{name} -> {s}"
                    );
                }
            }
            let pairs = layout.lr_pairs();
            assert!(pairs
                .iter()
                .all(|&(l, r)| layout.names()[l].starts_with('L')
                    && layout.names()[r].starts_with('R')));
        }
        assert_eq!(OpenPoseLayout::Body25.lr_pairs().len(), 11);
        assert_eq!(OpenPoseLayout::Coco18.lr_pairs().len(), 8);
        for (l, r) in SMPL_LR_PAIRS {
            assert_eq!(smpl[l].replacen("left", "right", 1), smpl[r]);
        }
    }

    #[test]
    fn smpl_openpose_round_trip_keeps_mapped_joints() {
        let smpl =
            Keypoints2d::all_confident((0..24).map(|i| [i as f32, 2.0 * i as f32]).collect())
                .unwrap();
        for layout in [OpenPoseLayout::Body25, OpenPoseLayout::Coco18] {
            let op = smpl_to_openpose(&smpl, layout);
            assert_eq!(op.len(), layout.len());
            assert_eq!(op.points()[2], [17.0, 34.0]);
            assert_eq!(op.confidences()[0], 0.0);
            let back = openpose_to_smpl(&op, layout);
            for j in [1, 2, 4, 5, 7, 8, 12, 16, 17, 18, 19, 20, 21] {
                assert_eq!(back.points()[j], smpl.points()[j]);
            }
            assert_eq!(back.confidences()[3], 0.0);
        }
        let swapped = swap_smpl_left_right(&(0..24).collect::<Vec<usize>>());
        assert_eq!(swapped[1], 2);
        assert_eq!(swapped[23], 22);
        assert_eq!(swapped[0], 0);
    }
}
