//! Errors: [`PipelineError`] for a pipeline that cannot run (with the file position it is
//! about), [`GraphError`] for everything that can fail while running one. Both keep their
//! causes as [`std::error::Error::source`], so a caller can print the whole chain.

use std::fmt;
use std::path::PathBuf;

/// A position in a pipeline file (1-based line and column).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location {
    /// Line, from 1.
    pub line: usize,
    /// Column, from 1.
    pub col: usize,
}

/// A pipeline that cannot run, with the place in the file and a hint.
///
/// Displays as `FILE:LINE:COL: MESSAGE` followed by `hint: ...` when there is one, the form
/// editors and terminals turn into a link.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct PipelineError {
    /// The pipeline file (or `<string>` for pipelines parsed from memory).
    pub file: PathBuf,
    /// Where in the file; `None` when the problem has no single place (for example a cycle
    /// reported at its first node, or a file that cannot be read).
    pub location: Option<Location>,
    /// What is wrong.
    pub message: String,
    /// How to fix it, when the runner can tell.
    pub hint: Option<String>,
}

impl fmt::Display for PipelineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(loc) = self.location {
            write!(f, ":{}:{}", loc.line, loc.col)?;
        }
        write!(f, ": {}", self.message)?;
        if let Some(hint) = &self.hint {
            write!(f, "\n  hint: {hint}")?;
        }
        Ok(())
    }
}

/// Something that failed while building or running a pipeline.
///
/// Variants that wrap another crate's error keep it as their source; [`GraphError::Context`]
/// says what was being done (a node, a stage, a file) around an inner error. Display shows only
/// the outermost message: walk [`std::error::Error::source`] for the chain.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GraphError {
    /// The pipeline (or a suite) is invalid.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// What was being done when the inner error happened.
    #[error("{what}")]
    Context {
        /// For example "node `net` (Regressor) forward" or "stage `pretrain`".
        what: String,
        /// The inner error.
        #[source]
        source: Box<GraphError>,
    },
    /// A file or folder could not be read, written or created.
    #[error("{action} {}", path.display())]
    Io {
        /// What was being done: "reading", "writing", "creating", ...
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON value could not be written or read.
    #[error("JSON of {what}")]
    Json {
        /// Which file or record.
        what: String,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// An image could not be written.
    #[error("writing the image {}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// A plot could not be drawn.
    #[error("drawing the plot {}: {message}", path.display())]
    Plot {
        /// The file.
        path: PathBuf,
        /// The plotting library's message.
        message: String,
    },
    /// An `.npz` archive could not be assembled.
    #[error("writing the archive {}", path.display())]
    Npz {
        /// The file.
        path: PathBuf,
        /// The zip writer's error.
        #[source]
        source: zip::result::ZipError,
    },
    /// The network failed.
    #[error(transparent)]
    Net(#[from] mocap_net::NetError),
    /// The body model failed.
    #[error(transparent)]
    Smpl(#[from] mocap_smpl::SmplError),
    /// An animation file could not be exported.
    #[error(transparent)]
    Export(#[from] mocap_export::ExportError),
    /// The camera failed.
    #[error(transparent)]
    Camera(#[from] mocap_camera::CameraError),
    /// A loss failed.
    #[error(transparent)]
    Loss(#[from] mocap_losses::LossError),
    /// Visibility failed.
    #[error(transparent)]
    Visibility(#[from] mocap_visibility::VisibilityError),
    /// Loading or generating data failed.
    #[error(transparent)]
    Data(#[from] mocap_data::DataError),
    /// Dense optical flow failed.
    #[error(transparent)]
    Flow(#[from] mocap_flow::FlowError),
    /// A value had the wrong shape.
    #[error(transparent)]
    Field(#[from] mocap_types::FieldError),
    /// A crop could not be made.
    #[error(transparent)]
    Crop(#[from] mocap_types::CropError),
    /// A node input is missing or carries the wrong kind of value (a node used outside a
    /// validated pipeline).
    #[error("input `{port}` {problem}")]
    Input {
        /// The input port.
        port: &'static str,
        /// What is wrong with it.
        problem: &'static str,
    },
    /// A frame lacks something a node needs.
    #[error("frame {frame} of sequence {sequence}: {problem}")]
    Frame {
        /// Sequence index.
        sequence: usize,
        /// Frame index.
        frame: usize,
        /// What is missing or wrong.
        problem: String,
    },
    /// A loss or the predicted parameters became NaN or infinite.
    #[error(
        "node `{id}` ({kind}) produced {what}; the run stops here and the last good checkpoint \
         is kept"
    )]
    NonFinite {
        /// The node id.
        id: String,
        /// Its kind.
        kind: &'static str,
        /// "a non-finite loss (NaN)", "non-finite parameters", ...
        what: String,
    },
    /// The pipeline cannot run as built (settings that contradict each other or the data).
    #[error("{0}")]
    Invalid(String),
    /// Another run holds the output folder's lock ([`crate::folder::FolderLock`]).
    #[error(
        "{} is in use by another run ({holder}); wait for it to finish or choose another --out",
        dir.display()
    )]
    Locked {
        /// The output folder.
        dir: PathBuf,
        /// Who holds it, as its lock file says (process id, host, start time).
        holder: String,
    },
    /// A training checkpoint cannot be resumed: it was trained with other settings, its record
    /// is missing or does not match its weights ([`crate::checkpoint`]).
    #[error("{}: {problem}", path.display())]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong and how to start over.
        problem: String,
    },
}

impl GraphError {
    /// Wraps `self` with what was being done.
    pub fn context(self, what: impl Into<String>) -> Self {
        Self::Context { what: what.into(), source: Box::new(self) }
    }

    /// An I/O error about `path`.
    pub fn io(action: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { action, path: path.into(), source }
    }
}

/// `.context(..)` / `.with_context(..)` on results whose error converts into [`GraphError`].
pub trait ResultExt<T> {
    /// Wraps an error with a fixed description.
    fn context(self, what: &str) -> Result<T, GraphError>;
    /// Wraps an error with a description made only when it fails.
    fn with_context<S: Into<String>>(self, what: impl FnOnce() -> S) -> Result<T, GraphError>;
}

impl<T, E: Into<GraphError>> ResultExt<T> for Result<T, E> {
    fn context(self, what: &str) -> Result<T, GraphError> {
        self.map_err(|e| e.into().context(what))
    }
    fn with_context<S: Into<String>>(self, what: impl FnOnce() -> S) -> Result<T, GraphError> {
        self.map_err(|e| e.into().context(what()))
    }
}

/// The chain of an error's messages, outermost first (what the binary prints).
pub fn error_chain(e: &dyn std::error::Error) -> Vec<String> {
    let mut out = vec![e.to_string()];
    let mut cur = e.source();
    while let Some(s) = cur {
        let msg = s.to_string();
        if out.last() != Some(&msg) {
            out.push(msg);
        }
        cur = s.source();
    }
    out
}
