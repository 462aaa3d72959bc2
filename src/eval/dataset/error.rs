//! Why the data could not be read ([`DatasetError`], each naming its file), a label line's error
//! before its file is known ([`LineError`]), and reading a file's text.

use std::path::{Path, PathBuf};

use thiserror::Error;

/// Why the data could not be read.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// A file or folder could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// A label file has a line that is not in its format.
    #[error("{path}:{line}: {message}")]
    Label {
        /// The label file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A split file is not the JSON the Python side writes, or is inconsistent.
    #[error("split file {path}: {message}")]
    Split {
        /// The split file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// No Cornell data where it was looked for.
    #[error("no Cornell data (crops224/ or raw/) under {path}; pass --data")]
    NoData {
        /// The folder looked at.
        path: PathBuf,
    },
}

pub(super) fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

/// A line-level parse failure, before the file is known.
#[derive(Debug, Clone, PartialEq)]
pub struct LineError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl LineError {
    pub(super) fn new(line: usize, message: impl Into<String>) -> Self {
        Self { line, message: message.into() }
    }

    /// The error with the file it came from.
    pub fn in_file(self, path: &Path) -> DatasetError {
        DatasetError::Label { path: path.to_path_buf(), line: self.line, message: self.message }
    }
}

pub(super) fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(io_error(path))
}
