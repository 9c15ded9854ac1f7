//! The paper's Euler-angle perspective camera (see `ARCHITECTURE.md`), with its exact
//! reverse-mode gradient, rotation conversions, square crops, SURREAL's camera, and a recorded
//! ground truth expressed in the paper's camera model ([`ground_truth`]).
//!
//! A body-frame point `X` (SMPL's frame, y up) maps to the camera frame (OpenCV: x right, y down,
//! z forward) as `p = R X + (tx, ty, D)` with `R = Rx(a) Ry(b) Rz(c)`, and to pixels as
//! `u = f p.x / p.z + cx`, `v = f p.y / p.z + cy`; pixel `(0, 0)` is the centre of the top-left
//! pixel. [`Projection`] selects the variant (fixed depth and free focal length, the default;
//! known focal length and free depth; weak perspective). [`Camera::vjp`] back-propagates
//! `d loss / d (u, v)` to the points and to every camera parameter.
//!
//! ```
//! use mocap_camera::{Camera, CameraParams, Projection};
//! use mocap_types::Crop;
//!
//! let cam = Camera {
//!     params: CameraParams { angles: [0.1, -0.2, 0.05], tx: 0.02, ty: -0.1, depth: 5.0, focal: 600.0 },
//!     principal_point: [159.5, 119.5],
//!     projection: Projection::FixedDepth,
//! };
//! let points = [[0.0, 0.0, 0.0], [0.2, -0.4, 0.1]];
//! let uv = cam.project(&points);
//!
//! // d loss / d uv for loss = sum of u: one backward pass gives every parameter's gradient.
//! let mut grad_points = [[0.0; 3]; 2];
//! let g = cam.vjp(&points, &[[1.0, 0.0], [1.0, 0.0]], Some(&mut grad_points)).unwrap();
//! // Shifting the body right moves every u right: d (sum u) / d tx = sum f / z > 0.
//! assert!(g.tx > 0.0, "{g:?}");
//!
//! // The same camera in a 128 x 128 crop, and back.
//! let crop = Crop::new([150.0, 110.0], 200.0, 128).unwrap();
//! let in_crop = cam.in_crop(&crop);
//! let uv_crop = in_crop.project(&points);
//! let back = crop.crop_to_full(uv_crop[1]);
//! assert!((back[0] - uv[1][0]).abs() < 1e-3 && (back[1] - uv[1][1]).abs() < 1e-3);
//! ```

mod camera;
mod error;
pub mod ground_truth;
mod real;
pub mod rotation;
pub mod surreal;

pub use camera::{Camera, CameraGrad, CameraParams, GradGeneric, Projection};
pub use error::{CameraError, Result};
pub use mocap_types::Crop;
pub use real::Real;
pub use rotation::{
    axis_angle_to_euler, axis_angle_to_matrix, chordal, euler_chordal, euler_to_axis_angle,
    euler_to_matrix, euler_vjp, matrix_to_axis_angle, matrix_to_euler, matrix_to_euler_vjp, Mat3,
};
pub use surreal::{surreal_ground_truth, SurrealFrame, SurrealGroundTruth};
