//! The crate's error type: every variant names the file concerned.

use std::path::PathBuf;
use thiserror::Error;

/// A file that could not be read or written, or whose content is wrong.
#[derive(Debug, Error)]
pub enum FormatError {
    /// The file system refused: missing file, no permission, full disk.
    // The cause is part of the message and not a `source()` as well, so that an error
    // chain (anyhow's `{:#}`) says it once.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// The file is not valid JSON of the expected shape.
    #[error("{}: {cause}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause, with line and column.
        cause: serde_json::Error,
    },
    /// The file is not a PNG this toolchain reads.
    #[error("{}: not a readable PNG: {msg}", path.display())]
    Png {
        /// The file.
        path: PathBuf,
        /// What the decoder said.
        msg: String,
    },
    /// The content parses but breaks a rule of the format.
    #[error("{}: {msg}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The rule broken.
        msg: String,
    },
}

impl FormatError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), cause: source }
    }

    /// A broken rule in `path`.
    pub fn invalid(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Self::Invalid { path: path.into(), msg: msg.into() }
    }
}
