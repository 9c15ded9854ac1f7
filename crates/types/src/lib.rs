//! Shared plain data for the motion-capture workspace.
//!
//! Every other crate depends on this one and on nothing else of the workspace, so the types here
//! are plain data with no behaviour beyond construction, validation and simple I/O. Conventions
//! (DESIGN.md section 3): metres in 3D, pixels in 2D, radians; the camera frame is OpenCV's
//! (x right, y down, z forward); the body frame is SMPL's (y up).
//!
//! ```
//! use mocap_types::{BodyParams, SMPL_JOINT_NAMES, SMPL_PARENTS};
//!
//! let rest = BodyParams::zeros(10);
//! assert_eq!(rest.pose.len(), 72);
//! assert_eq!(SMPL_JOINT_NAMES[SMPL_PARENTS[18] as usize], "left_shoulder");
//! ```

mod body;
mod crop;

pub use body::{BodyParams, NUM_BODY_JOINTS, NUM_JOINTS, POSE_DIM, SMPL_JOINT_NAMES, SMPL_PARENTS};
pub use crop::{Crop, CropError};
