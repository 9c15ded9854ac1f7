//! Camera model (skeleton; filled by issue 3).
//!
//! This crate will hold the Euler-angle perspective camera of DESIGN.md section 3
//! (`p = R X + (tx, ty, D)`, `u = f p.x / p.z + cx`), its weak-perspective and free-depth
//! variants, the exact reverse-mode gradient of projection, rotation conversions, square crops
//! and SURREAL's camera. Nothing is implemented yet.
