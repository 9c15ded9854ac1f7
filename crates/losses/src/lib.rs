//! Re-projection losses with exact gradients for self-supervised motion capture (Tung et al.,
//! NIPS 2017), and the supervised losses used for pretraining.
//!
//! The self-supervised losses act on projected 2D points in pixels (OpenCV convention: the
//! centre of the top-left pixel is `(0, 0)`, `u` right, `v` down), so they know nothing of the
//! body model:
//!
//! - [`KeypointLoss`] (paper Eq. 4): projected joints against detected keypoints, squared L2
//!   weighted by the detector's confidence;
//! - [`SegmentationLoss`] (paper Eq. 5): two-way Chamfer distance between projected vertices
//!   and the foreground mask (over- and under-coverage), at a chosen resolution
//!   ([`SegmentationTarget`]), with fast exact searches and a brute-force reference that gives
//!   the same result;
//! - [`MotionLoss`]: L1 between the projected motion of visible vertices and optical flow
//!   sampled bilinearly at their first-frame position;
//! - [`ParameterSupervision`] and [`PointSupervision`]: regression of parameters (weighted per
//!   group) and of 3D joints or vertices.
//!
//! Every loss is a reverse-mode step: it returns the value (an `f64`, accumulated in f64) and
//! writes `dL/d input` into a caller buffer of the input's shape, overwriting it. The
//! segmentation loss keeps its buffers in a reusable [`SegmentationWorkspace`].
//!
//! ```
//! use mocap_losses::{Reduction, SegmentationLoss, SegmentationTarget, SegmentationWorkspace};
//! use mocap_types::Mask;
//!
//! // A 3 x 3 foreground square in an 8 x 8 mask, at full resolution.
//! let mut mask = Mask::empty(8, 8).unwrap();
//! for y in 2..5 {
//!     for x in 2..5 {
//!         mask.set(x, y, true);
//!     }
//! }
//! let target = SegmentationTarget::new(&mask, 1).unwrap();
//! let loss = SegmentationLoss { over_weight: 1.0, under_weight: 1.0, reduction: Reduction::Sum };
//! let points = [[3.0, 3.0], [6.0, 3.0]]; // the centre pixel, and 2 px right of the square
//! let mut grad = [[0.0; 2]; 2];
//! let mut ws = SegmentationWorkspace::new();
//! let v = loss.value_and_grad(&target, &points, None, &mut grad, &mut ws).unwrap();
//! assert_eq!(v.over, 4.0); // (6 - 4)^2
//! // 2 (x - s) from its nearest pixel (4, 3); no mask pixel has it as its nearest point.
//! assert_eq!(grad[1], [4.0, 0.0]);
//! let reference = loss.value_and_grad_brute_force(&target, &points, None, &mut grad, &mut ws).unwrap();
//! assert_eq!(v, reference);
//! ```

mod error;
mod keypoint;
mod motion;
mod segmentation;
mod supervised;
pub mod synthetic;
#[cfg(test)]
mod test_support;

pub use error::LossError;
pub use keypoint::KeypointLoss;
pub use motion::{sample_bilinear, FlowSample, MotionLoss, MotionLossValue, Penalty, UNKNOWN_FLOW};
pub use segmentation::{
    Nearest, SegmentationLoss, SegmentationTarget, SegmentationValue, SegmentationWorkspace,
};
pub use supervised::{
    GroupWeights, ParameterLayout, ParameterLossValue, ParameterSupervision, PointSupervision,
};

/// How a loss combines its per-element terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reduction {
    /// The plain sum.
    Sum,
    /// The sum divided by the number (or total weight) of the elements; each loss documents its
    /// denominator. An empty set gives 0.
    Mean,
}
