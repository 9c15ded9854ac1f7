//! Errors of the network crate.

use std::path::PathBuf;

/// Everything that can go wrong building, running, training, saving or loading the network.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A configuration value is out of range.
    #[error("network config `{field}`: {message}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong and what was expected.
        message: String,
    },
    /// The image slice does not hold a whole number of samples.
    #[error("input has {got} values, expected a positive multiple of {sample_len} (channels x size x size)")]
    InputLength {
        /// Values given.
        got: usize,
        /// Values per sample.
        sample_len: usize,
    },
    /// The number of targets does not match the batch.
    #[error("got {got} supervision values/targets, expected {expected}")]
    TargetCount {
        /// Given.
        got: usize,
        /// Expected.
        expected: usize,
    },
    /// The upstream gradient does not match the forward's outputs.
    #[error("upstream gradient has {got} entries, expected {expected}")]
    GradientLength {
        /// Given.
        got: usize,
        /// Expected.
        expected: usize,
    },
    /// A value that must be finite is not.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Where.
        what: String,
    },
    /// BatchNorm with batch statistics over a single value per channel (variance undefined;
    /// dfdx would silently produce NaN running variances).
    #[error("BatchNorm layer `{layer}` would normalise one value per channel (batch {batch}, map {height}x{width}): use a larger batch or BnMode::Frozen")]
    BatchNormSingleValue {
        /// Layer name.
        layer: String,
        /// Batch size.
        batch: usize,
        /// Feature map height.
        height: usize,
        /// Feature map width.
        width: usize,
    },
    /// A [`crate::TrainForward`] was given to a different network than the one that made it.
    #[error("this forward pass was recorded by a different network")]
    ForeignForward,
    /// A dfdx tensor operation failed.
    #[error("tensor operation `{what}` failed: {message}")]
    Tensor {
        /// The op or layer.
        what: String,
        /// dfdx's message.
        message: String,
    },
    /// Reading or writing a checkpoint file failed.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A checkpoint file is malformed or does not fit this network.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong and what was expected.
        message: String,
    },
    /// [`crate::Regressor::resume`] was given a checkpoint without optimiser state (written by
    /// `save`, or by a version before resumable checkpoints); `load_weights` reads it.
    #[error(
        "checkpoint {path} holds no optimiser state (written by `save`, not `save_resumable`)"
    )]
    NoOptimizerState {
        /// The file.
        path: PathBuf,
    },
}
