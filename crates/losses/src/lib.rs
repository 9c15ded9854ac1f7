//! Re-projection losses (skeleton; filled by issue 4).
//!
//! This crate will hold the keypoint loss, the two-way Chamfer segmentation loss (exact distance
//! transform and spatial grid, with a brute-force reference), the optical-flow motion loss and
//! the supervised parameter losses, each with its exact gradient. Nothing is implemented yet.
