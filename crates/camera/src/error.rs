//! Errors of the camera crate.

/// Everything that can go wrong calling the camera functions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// Two buffers that must have matching lengths do not.
    #[error("argument `{argument}`: expected length {expected}, got {got}")]
    LengthMismatch {
        /// The argument at fault.
        argument: &'static str,
        /// The length it must have (derived from the other arguments).
        expected: usize,
        /// The length it has.
        got: usize,
    },
    /// A flat coordinate buffer is not a whole number of points.
    #[error("argument `{argument}`: length {len} is not a multiple of {stride}")]
    NotMultiple {
        /// The argument at fault.
        argument: &'static str,
        /// Its length.
        len: usize,
        /// The coordinates per point (3 for 3D, 2 for 2D).
        stride: usize,
    },
    /// A camera parameter is out of its valid range.
    #[error("camera parameter `{parameter}` = {value}: {expected}")]
    BadParameter {
        /// The parameter.
        parameter: &'static str,
        /// Its value.
        value: f32,
        /// What was expected.
        expected: &'static str,
    },
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, CameraError>;
