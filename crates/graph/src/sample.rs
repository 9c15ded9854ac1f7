//! What flows from a source into the graph: frames with their evidence and ground truth.
//!
//! A source delivers [`SequenceSamples`]; the runner picks a step's frames from them and emits
//! each [`Sample`] field on the source node's ports (`crop`, `heatmaps`, `keypoints`, `mask`,
//! `flow`, `gt`). The ground truth is expressed in the paper's parameters by
//! [`mocap_camera::ground_truth`].

use mocap_net::Prediction;
use mocap_types::{Crop, FlowField, Keypoints2d, Mask};
use std::sync::Arc;

/// The paper's per-frame parameters (the network's output layout).
pub type Params = Prediction;

/// Ground truth of one frame, in the frame the metrics compare in.
#[derive(Debug, Clone)]
pub struct FrameTruth {
    /// The equivalent paper parameters ([`mocap_camera::ground_truth`]).
    pub params: Params,
    /// The 24 joints in the camera's orientation (metres; origin arbitrary, metrics align it).
    pub joints: Vec<[f32; 3]>,
    /// The mesh vertices in the camera's orientation, when the source has them.
    pub vertices: Option<Vec<[f32; 3]>>,
}

/// One frame, as a source delivers it.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Index of the sequence within the source.
    pub sequence: usize,
    /// Index of the frame within its sequence.
    pub frame: usize,
    /// The person crop's transform (full image <-> crop pixels).
    pub crop: Crop,
    /// The crop's RGB planes (`mocap_net::input::rgb_planes`), `3 x size x size`.
    pub rgb_planes: Arc<Vec<f32>>,
    /// One heat map per keypoint (`mocap_net::input::keypoint_heatmaps`), `24 x size x size`.
    pub heatmaps: Arc<Vec<f32>>,
    /// Detected (or exact) keypoints in SMPL joint order, full-image pixels.
    pub keypoints: Keypoints2d,
    /// Foreground mask of the full image.
    pub mask: Option<Arc<Mask>>,
    /// Optical flow from this frame to the next, full-image pixels.
    pub flow: Option<Arc<FlowField>>,
    /// The full RGB frame, for overlays.
    pub rgb: Option<Arc<image::RgbImage>>,
    /// Ground truth, when known.
    pub truth: Option<Arc<FrameTruth>>,
}

/// One sequence of consecutive frames.
#[derive(Debug, Clone)]
pub struct SequenceSamples {
    /// Sequence name (for output files).
    pub name: String,
    /// Index within the source.
    pub index: usize,
    /// The frames in order.
    pub frames: Vec<Sample>,
}

/// Heat-map channels the network input carries (one per SMPL joint).
pub const HEATMAPS: usize = 24;

/// The two halves of the network input of a crop: its RGB planes and its keypoint heat maps
/// (keypoints in full-image pixels, mapped into the crop).
pub fn crop_input(
    crop_rgb: &image::RgbImage,
    keypoints: &Keypoints2d,
    crop: &Crop,
) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (crop_rgb.width() as usize, crop_rgb.height() as usize);
    let rgb = mocap_net::input::rgb_planes(crop_rgb.as_raw(), w, h);
    let pts: Vec<[f32; 2]> = keypoints.points().iter().map(|&p| crop.full_to_crop(p)).collect();
    let maps = mocap_net::input::keypoint_heatmaps(&pts, keypoints.confidences(), w, h, HEATMAPS);
    (rgb, maps)
}

/// `a += s * b`.
pub fn add_params(a: &mut Params, b: &Params, s: f32) {
    a.pose.iter_mut().zip(&b.pose).for_each(|(x, y)| *x += s * y);
    a.betas.iter_mut().zip(&b.betas).for_each(|(x, y)| *x += s * y);
    (0..3).for_each(|k| a.angles[k] += s * b.angles[k]);
    (0..2).for_each(|k| a.trans[k] += s * b.trans[k]);
    a.focal += s * b.focal;
    for (x, y) in a.rotation_grad.iter_mut().flatten().zip(b.rotation_grad.iter().flatten()) {
        *x += s * y;
    }
}
