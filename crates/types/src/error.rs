//! Errors of the 2D field types.

use std::path::PathBuf;

/// An invalid 2D field (grid, mask, flow, keypoints) built in memory.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FieldError {
    /// The number of values does not match `width * height`.
    #[error("a {width} x {height} grid needs {expected} values, got {got}")]
    SizeMismatch {
        /// Grid width.
        width: usize,
        /// Grid height.
        height: usize,
        /// `width * height` (`usize::MAX` if it overflows).
        expected: usize,
        /// Number of values given.
        got: usize,
    },
    /// Two parallel arrays have different lengths.
    #[error("{what}: expected {expected} values, got {got}")]
    LengthMismatch {
        /// Which array is wrong.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A keypoint confidence is negative or not finite.
    #[error("keypoint {index}: confidence {confidence} is not a finite value >= 0")]
    BadConfidence {
        /// Keypoint index.
        index: usize,
        /// The offending confidence.
        confidence: f32,
    },
    /// A keypoint with a positive confidence has a non-finite position.
    #[error("keypoint {index}: position {point:?} is not finite but its confidence is positive")]
    NonFinitePoint {
        /// Keypoint index.
        index: usize,
        /// The offending position.
        point: [f32; 2],
    },
}

/// An error reading or writing a Middlebury `.flo` optical-flow file.
#[derive(Debug, thiserror::Error)]
pub enum FloError {
    /// The file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The first four bytes are not the float 202021.25 ("PIEH").
    #[error("{}: not a Middlebury .flo file: magic {found:?} (expected the f32 202021.25, bytes \"PIEH\")", path.display())]
    BadMagic {
        /// The file.
        path: PathBuf,
        /// The four bytes found (fewer if the file is shorter).
        found: Vec<u8>,
    },
    /// The file ends before the header or the flow values are complete.
    #[error("{}: truncated .flo file: {expected} bytes needed for the header and a {width} x {height} flow, got {got}", path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Width from the header (0 if the header itself is incomplete).
        width: i64,
        /// Height from the header (0 if the header itself is incomplete).
        height: i64,
        /// Bytes needed.
        expected: u64,
        /// Bytes present.
        got: u64,
    },
    /// The file is longer than its header says.
    #[error("{}: {extra} unexpected bytes after the {width} x {height} flow values", path.display())]
    TrailingBytes {
        /// The file.
        path: PathBuf,
        /// Width from the header.
        width: i64,
        /// Height from the header.
        height: i64,
        /// Bytes past the end of the flow.
        extra: u64,
    },
    /// The header's width or height is not in `1..=MAX_FLO_SIDE`, or the flow has more than
    /// `MAX_FLO_PIXELS` pixels.
    #[error("{}: absurd .flo size {width} x {height} (each side must be in 1..={max_side}, at most {max_pixels} pixels)", path.display())]
    AbsurdSize {
        /// The file.
        path: PathBuf,
        /// Width from the header (or of the field being written).
        width: i64,
        /// Height from the header (or of the field being written).
        height: i64,
        /// Largest accepted side.
        max_side: i64,
        /// Largest accepted pixel count.
        max_pixels: i64,
    },
}
