//! Pipelines: the RON schema, its validation, and (to come) the node implementations, the
//! runner and the `graph-run` binary.
//!
//! A pipeline file names typed nodes with their settings, where each node's inputs come from,
//! and a schedule. [`Pipeline::parse`] / [`Pipeline::load`] check the whole graph before anything
//! runs (unknown kinds, ports or nodes, mistyped edges, missing inputs, cycles, bad settings) and
//! report the first problem as one [`PipelineError`] with `file:line:column` and a hint.
//!
//! ```
//! use mocap_graph::Pipeline;
//!
//! let text = r#"
//! Pipeline(
//!     nodes: {
//!         "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 2, frames: 8)),
//!         "truth": (kind: GroundTruth(), inputs: { "gt": "data.gt" }),
//!         "body": (kind: Smpl(), inputs: { "params": "truth.params" }),
//!         "metrics": (kind: Metrics(), inputs: {
//!             "vertices": "body.vertices", "joints": "body.joints", "gt": "data.gt",
//!         }),
//!     },
//!     schedule: Evaluate,
//! )"#;
//! let pipeline = Pipeline::parse(text, "eval.ron")?;
//! assert_eq!(pipeline.order, ["data", "truth", "body", "metrics"]);
//!
//! let typo = text.replace("\"body.joints\"", "\"body.jionts\"");
//! let err = Pipeline::parse(&typo, "eval.ron").unwrap_err();
//! assert!(err.to_string().starts_with("eval.ron:8:"), "{err}");
//! assert!(err.to_string().contains("did you mean `joints`"), "{err}");
//! # Ok::<(), mocap_graph::PipelineError>(())
//! ```

mod error;
mod ports;
pub mod schema;
mod source;
mod validate;

pub use error::{Location, PipelineError};
pub use ports::{Port, PortType, Signature};
pub use schema::{NodeKind, NodeSpec, PipelineSpec, Schedule};
pub use validate::{Edge, Pipeline};
