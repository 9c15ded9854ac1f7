//! Pipelines: the RON schema, its validation, the node implementations, the runner and the
//! `graph-run` binary.
//!
//! [`run_pipeline`] executes a validated [`Pipeline`]: the source produces sequences on its own
//! thread ([`sources`]), the nodes run forward in topological order and their vector-Jacobian
//! products in reverse ([`nodes`]), and the schedule (Train, Adapt, Optimize, Evaluate) says
//! what is optimised. Every node kind is one [`NodeDef`] registered in [`registry`]; the
//! crate's design is described in the repository's `ARCHITECTURE.md`. A [`suite`] runs several
//! pipelines into sibling folders and writes one report (the demo is a suite). Metrics and
//! their frame of comparison are in [`metrics`].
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
//!         "cam": (kind: Camera(), inputs: {
//!             "params": "truth.params", "crop": "data.crop",
//!             "vertices": "body.vertices", "joints": "body.joints",
//!         }),
//!         "metrics": (kind: Metrics(), inputs: {
//!             "vertices": "cam.vertices_cam", "joints": "cam.joints_cam", "gt": "data.gt",
//!         }),
//!     },
//!     schedule: Evaluate,
//! )"#;
//! let pipeline = Pipeline::parse(text, "eval.ron")?;
//! assert_eq!(pipeline.order, ["data", "truth", "body", "cam", "metrics"]);
//!
//! let typo = text.replace("\"body.joints\"", "\"body.jionts\"");
//! let err = Pipeline::parse(&typo, "eval.ron").unwrap_err();
//! assert!(err.to_string().starts_with("eval.ron:9:"), "{err}");
//! assert!(err.to_string().contains("did you mean `joints`"), "{err}");
//! # Ok::<(), mocap_graph::PipelineError>(())
//! ```

pub mod checkpoint;
pub mod compose;
mod curves;
mod diagnostics;
mod engine;
mod error;
pub mod faults;
pub mod folder;
pub mod layout;
pub mod metrics;
pub mod nodes;
pub mod ports;
pub mod registry;
pub mod run;
pub mod sample;
pub mod schema;
mod source;
pub mod sources;
pub mod suite;
pub mod sweep;
mod validate;
pub mod writers;

pub use error::{error_chain, GraphError, Location, PipelineError, ResultExt};
pub use metrics::MethodMetrics;
pub use ports::{Port, PortType, Signature};
pub use registry::{kinds_markdown, NodeDef, Role, KINDS};
pub use run::{run_pipeline, RunOptions, RunSummary};
pub use schema::{NodeKind, NodeSpec, PipelineSpec, Schedule};
pub use suite::{load_suite, run_suite, Suite};
pub use validate::{Edge, Pipeline};
