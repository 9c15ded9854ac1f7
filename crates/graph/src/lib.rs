//! Pipelines (skeleton; filled by issue 7).
//!
//! This crate will hold the RON pipeline schema, node implementations, the validating runner and
//! the `graph-run` binary. Nothing is implemented yet.
