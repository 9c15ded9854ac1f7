//! Data (skeleton; filled by issue 5).
//!
//! This crate will hold the deterministic SURREAL-like synthetic sequence generator, the
//! detector-like noise models, the documented on-disk dataset format, and loaders for SURREAL
//! clips and video folders. Nothing is implemented yet.
