//! Synthetic SURREAL-like data, detector-like noise, on-disk dataset formats and loaders.
//!
//! ```
//! use mocap_data::motion::{sample_motion, MotionConfig};
//! use mocap_data::rng::Rng;
//!
//! let frames = sample_motion(&mut Rng::new(7), &MotionConfig::default(), 60);
//! assert_eq!(frames.len(), 60);
//! assert_eq!(frames[0].pose.len(), 72);
//! ```

pub mod error;
pub mod format;
pub mod generate;
pub mod keypoints;
pub mod motion;
pub mod noise;
pub mod rng;
pub mod rot;
pub mod sampling;
pub mod surreal;
pub mod video;

pub use error::{DataError, Result};
