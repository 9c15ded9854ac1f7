//! The SMPL body model: loading, a built-in model, and a batched forward pass with its exact
//! reverse-mode gradient.
//!
//! The forward pass follows the smplx package equation for equation (shape blend shapes, joint
//! regression from the shaped template, Rodrigues, pose blend shapes, kinematic chain, linear
//! blend skinning, extra keypoints, translation), so real SMPL files give the same vertices as
//! smplx.
//!
//! (Crate docs and example are completed with the forward pass.)

mod blend;
mod body_model;
mod builtin;
mod error;
mod forward;
mod io;
mod model;
mod rodrigues;
mod vjp;
mod workspace;

pub use body_model::{BodyModel, EXTRA_KEYPOINT_NAMES, SMPLH_EXTRA_VERTEX_IDS};
pub use error::{Result, SmplError};
pub use forward::{ForwardInput, Output, Pose};
pub use io::{LoadOptions, DEFAULT_NUM_BETAS};
pub use mocap_types::{NUM_JOINTS, SMPL_JOINT_NAMES, SMPL_PARENTS};
pub use model::{ModelData, NUM_POSE_BLEND};
pub use vjp::Gradients;
pub use workspace::Workspace;
