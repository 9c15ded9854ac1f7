//! Shared plain data for the motion-capture workspace.
//!
//! Every other crate depends on this one and on nothing else of the workspace, so the types here
//! are plain data with no behaviour beyond construction, validation and simple I/O. Conventions
//! (`ARCHITECTURE.md`): metres in 3D, pixels in 2D, radians; the camera frame is OpenCV's (x
//! right, y down, z forward); the body frame is SMPL's (y up).
//!
//! The 2D evidence types ([`Mask`], [`FlowField`], [`Keypoints2d`]) share the pixel convention of
//! [`ImageGrid`]: the centre of the top-left pixel is `(0, 0)`, `u` right, `v` down.
//!
//! ```
//! use mocap_types::{BodyParams, FlowField, Keypoints2d, Mask, SMPL_JOINT_NAMES, SMPL_PARENTS};
//!
//! let rest = BodyParams::zeros(10);
//! assert_eq!(rest.pose.len(), 72);
//! assert_eq!(SMPL_JOINT_NAMES[SMPL_PARENTS[18] as usize], "left_shoulder");
//!
//! let mut mask = Mask::empty(4, 3).unwrap();
//! mask.set(2, 1, true);
//! assert_eq!(mask.foreground_pixels().collect::<Vec<_>>(), vec![(2, 1)]);
//!
//! let flow = FlowField::zeros(4, 3).unwrap();
//! let bytes = flow.encode_flo("zeros.flo").unwrap();
//! assert_eq!(FlowField::decode_flo(&bytes, "zeros.flo").unwrap(), flow);
//!
//! let kpts = Keypoints2d::new(vec![[1.0, 2.0], [f32::NAN, 0.0]], vec![0.9, 0.0]).unwrap();
//! assert_eq!(kpts.len(), 2);
//! ```

mod body;
mod crop;
mod error;
mod flow;
mod grid;
mod keypoints;
mod mask;
#[cfg(feature = "mutate")]
pub mod mutate;

pub use body::{BodyParams, NUM_BODY_JOINTS, NUM_JOINTS, POSE_DIM, SMPL_JOINT_NAMES, SMPL_PARENTS};
pub use crop::{Crop, CropError};
pub use error::{FieldError, FloError};
pub use flow::{FlowField, FLO_MAGIC, MAX_FLO_PIXELS, MAX_FLO_SIDE};
pub use grid::ImageGrid;
pub use keypoints::Keypoints2d;
pub use mask::Mask;
