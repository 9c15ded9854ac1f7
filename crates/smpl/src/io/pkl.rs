//! SMPL `.pkl` files (protocol-2 pickles of numpy arrays and a scipy sparse matrix).

use super::{format_error, ArraySource, RawArray};
use crate::error::Result;
use std::path::{Path, PathBuf};

/// A `.pkl` file opened for reading.
pub(crate) struct PklSource {
    path: PathBuf,
}

impl PklSource {
    /// Opens and interprets `path`.
    pub(crate) fn open(path: &Path) -> Result<Self> {
        Ok(Self { path: path.to_path_buf() })
    }
}

impl ArraySource for PklSource {
    fn take(&mut self, _key: &str) -> Result<RawArray> {
        Err(format_error(&self.path, "reading .pkl files is not implemented yet"))
    }
}
