//! Animation export for SMPL motion: files that Blender, game engines, web viewers and
//! AMASS-based research code open.
//!
//! A [`Motion`] is one body shape (betas) and per-frame SMPL pose (72 axis-angle values) and
//! root translation, at a frame rate. With the body model it came from it can be written as
//!
//! * **BVH** ([`write_bvh`]): SMPL's 24-joint skeleton with the subject's bone offsets, root
//!   translation, ZYX Euler channels in degrees ([`bvh`] documents every convention);
//! * **glTF 2.0 binary** ([`write_glb`]): the skinned body mesh (shape baked into the bind
//!   pose, four strongest skinning weights per vertex, inverse bind matrices) and an animation
//!   of joint rotations and root translation ([`gltf`]);
//! * **AMASS-style `.npz`** ([`write_amass`]): `poses`, `trans`, `betas`, `gender`,
//!   `mocap_framerate` ([`amass`]).
//!
//! [`smooth`](mod@smooth) removes jitter (Savitzky-Golay or One Euro on quaternions and translation);
//! [`metrics`] measures it (mean joint acceleration) and the error against ground truth.
//!
//! Every writer validates first (lengths, NaN or infinite values, settings: typed
//! [`ExportError`]s naming the field and frame) and writes to a temporary file in the target
//! folder that is renamed into place, so a failed export never leaves a half-written file.
//!
//! Axes are SMPL's throughout: metres, `y` up, right-handed, the subject facing `+z` in the
//! rest pose (glTF's convention too). Parameters estimated in a camera frame (`y` down) should
//! be turned upright first.
//!
//! # Example
//! ```
//! use mocap_export::{smooth, write_amass, write_bvh, write_glb, BvhOptions, GltfOptions, Motion, Smoothing};
//! use mocap_smpl::BodyModel;
//!
//! # fn main() -> Result<(), mocap_export::ExportError> {
//! let model = BodyModel::builtin();
//! // Ten frames of a left elbow bending while the body walks forward, at 30 fps.
//! let poses: Vec<[f32; 72]> = (0..10)
//!     .map(|t| {
//!         let mut p = [0.0; 72];
//!         p[3 * 18 + 1] = -0.1 * t as f32; // left elbow (joint 18), about y
//!         p
//!     })
//!     .collect();
//! let trans = (0..10).map(|t| [0.0, 0.0, 0.05 * t as f32]).collect();
//! let motion = Motion::new(vec![0.0; model.num_betas()], poses, trans, 30.0)?;
//! let motion = smooth(&motion, &Smoothing::DEFAULT_SAVITZKY_GOLAY)?;
//!
//! let dir = std::env::temp_dir().join(format!("mocap_export_doc_{}", std::process::id()));
//! std::fs::create_dir_all(&dir).map_err(|source| mocap_export::ExportError::Io { path: dir.clone(), source })?;
//! write_bvh(&dir.join("walk.bvh"), &model, &motion, &BvhOptions::default())?;
//! write_glb(&dir.join("walk.glb"), &model, &motion, &GltfOptions::default())?;
//! write_amass(&dir.join("walk.npz"), &model, &motion)?;
//!
//! // Bad input is a typed error, and nothing is written.
//! let mut bad = motion.clone();
//! bad.poses[3][5] = f32::NAN;
//! let err = write_bvh(&dir.join("bad.bvh"), &model, &bad, &BvhOptions::default()).unwrap_err();
//! assert!(err.to_string().contains("frame 3"), "{err}");
//! assert!(!dir.join("bad.bvh").exists());
//! # std::fs::remove_dir_all(&dir).ok();
//! # Ok(())
//! # }
//! ```

pub mod amass;
pub mod bvh;
mod error;
pub mod gltf;
pub mod metrics;
mod motion;
mod skeleton;
pub mod smooth;

pub use amass::write_amass;
pub use bvh::{bvh_string, write_bvh, BvhOptions};
pub use error::{ExportError, Result};
pub use gltf::{glb_bytes, write_glb, GltfOptions};
pub use motion::{Gender, Motion};
pub use skeleton::{axis_angle, local_rotations, Skeleton};
pub use smooth::{smooth, OneEuro, Smoothing};
