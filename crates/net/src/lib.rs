//! Regression network (skeleton; filled by issue 6).
//!
//! This crate will hold the paper's CNN in dfdx (presets `paper` and `light`), a conv2d op on
//! dfdx's gradient tape, supervised and external-gradient training steps, and safetensors
//! checkpoints, behind an API that names no dfdx type. Nothing is implemented yet.
