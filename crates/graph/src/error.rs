//! Pipeline errors, each with the file position it is about.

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
