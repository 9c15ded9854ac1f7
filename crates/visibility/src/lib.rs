//! Ray-cast visibility (skeleton; filled by issue 3).
//!
//! This crate will hold an obvhs BVH over a triangle mesh, the paper's facet / vertex
//! visibility test (a ray from the camera centre through each facet centroid) batched over
//! frames, and per-pixel rendering of face id, depth and barycentric coordinates. Nothing is
//! implemented yet.
