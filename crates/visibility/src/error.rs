//! Errors of the visibility crate.

/// Everything that can go wrong building a BVH, tracing or rendering.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VisibilityError {
    /// A face refers to a vertex that does not exist.
    #[error(
        "face {face}: vertex index {index} out of range (the mesh has {num_vertices} vertices)"
    )]
    FaceIndex {
        /// The face.
        face: usize,
        /// The offending index.
        index: u32,
        /// How many vertices there are.
        num_vertices: usize,
    },
    /// A vertex coordinate is NaN or infinite.
    #[error("vertex {vertex}: non-finite coordinate {value}")]
    NonFinite {
        /// The vertex.
        vertex: usize,
        /// The coordinate.
        value: f32,
    },
    /// A buffer has the wrong length.
    #[error("argument `{argument}`: expected length {expected}, got {got}")]
    LengthMismatch {
        /// The argument at fault.
        argument: &'static str,
        /// The expected length.
        expected: usize,
        /// The actual length.
        got: usize,
    },
    /// A setting is out of range.
    #[error("`{setting}` = {value}: {expected}")]
    BadSetting {
        /// The setting.
        setting: &'static str,
        /// Its value.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, VisibilityError>;
