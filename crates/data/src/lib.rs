//! Synthetic SURREAL-like data, detector-like noise, on-disk dataset formats and loaders.
//!
//! - [`motion`]: procedural, smooth, joint-limit-respecting motions (walk, run, jump, squat,
//!   wave, reach, turn in place, kick, dance, arm circles, sit down, idle) with random speed,
//!   amplitude, phase, mirroring, cross-faded transitions and root motion;
//! - [`sampling`]: shape (betas) and camera sampling that keeps the moving person in view;
//! - [`noise`]: keypoint, mask and flow noise models (off for ground truth);
//! - [`mocap`]: real motion: BVH and DeepMimic readers, retargeting to SMPL, clip library with
//!   clip-disjoint splits and SURREAL's augmentations;
//! - [`keypoints`]: OpenPose BODY_25 / COCO-18, MediaPipe 33 and COCO-17 layouts and their
//!   mapping to SMPL joints;
//! - [`crops`]: person boxes from keypoints and masks, smoothed square crops;
//! - [`detections`]: keypoint JSON of those detectors and one-person track selection;
//! - [`format`](mod@format): the documented dataset format (`FORMAT.md`): PNG frames, masks, part labels,
//!   depth, `.flo` flow, OpenPose JSON, ground truth as `sequence.json` and `sequence.npz`;
//! - [`generate`]: the ray-cast sequence generator (RGB, mask, parts, depth, exact flow,
//!   crops, presets, a crossbeam worker pool, contact sheets);
//! - [`surreal`]: SURREAL clips (`_info.mat`, `_segm.mat`, `_gtflow.mat`, frames);
//! - [`silhouette`]: masks by background subtraction for a static camera, and mask IoU;
//! - [`video`]: video folders (frames plus any subset of keypoints, masks, flow);
//! - [`rng`], [`rot`]: a seeded platform-independent generator and rotation helpers.
//!
//! Everything random is drawn from [`rng::Rng`] streams derived from the seed, and the math
//! that shapes motions uses `libm`, so a seed gives the same data on every platform.
//!
//! ```
//! use mocap_data::keypoints::{smpl_to_openpose, OpenPoseLayout};
//! use mocap_data::motion::{sample_motion, MotionConfig, JOINT_LIMITS};
//! use mocap_data::noise::KeypointNoise;
//! use mocap_data::rng::Rng;
//! use mocap_types::Keypoints2d;
//!
//! // Two seconds of motion at 30 fps, inside the joint limits.
//! let frames = sample_motion(&mut Rng::new(7), &MotionConfig::default(), 60);
//! assert_eq!(frames.len(), 60);
//! assert_eq!(frames[0].pose.len(), 72);
//! let (lo, hi) = JOINT_LIMITS[4][0]; // left knee flexion
//! assert!(frames.iter().all(|f| (lo..=hi).contains(&f.angles[4][0])));
//!
//! // Detector-like keypoints in OpenPose's BODY_25 order.
//! let truth = Keypoints2d::all_confident(vec![[100.0, 50.0]; 24]).unwrap();
//! let noisy = KeypointNoise::detector_like().apply(&mut Rng::new(1), &truth, &[]);
//! let body25 = smpl_to_openpose(&noisy, OpenPoseLayout::Body25);
//! assert_eq!(body25.len(), 25);
//! ```

pub mod crops;
pub mod detections;
pub mod error;
pub mod format;
pub mod generate;
pub mod keypoints;
pub mod mocap;
pub mod motion;
pub mod noise;
pub mod rng;
pub mod rot;
pub mod sampling;
pub mod silhouette;
pub mod surreal;
pub mod video;

pub use error::{DataError, Result};
