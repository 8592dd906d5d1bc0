//! The crate's error type.

use std::path::PathBuf;
use thiserror::Error;

/// What stops a dataset from being generated or merged.
#[derive(Debug, Error)]
pub enum SynthError {
    /// Reading or writing a file failed; the inner error names it.
    #[error(transparent)]
    Format(#[from] formats::FormatError),
    /// An argument is out of range (`--n 0`, a shard index past the count).
    #[error("{0}")]
    InvalidArgument(String),
    /// The output folder already holds another dataset; choose another `--out` or
    /// remove it.
    #[error("{}: already holds a different dataset ({found}); choose another --out or remove it", path.display())]
    DifferentDataset {
        /// The folder.
        path: PathBuf,
        /// What it holds.
        found: String,
    },
    /// The output exists and is not a dataset folder.
    #[error("{}: {msg}", path.display())]
    BadOutput {
        /// The path.
        path: PathBuf,
        /// Why it cannot be used.
        msg: String,
    },
    /// `merge-shards` found missing or inconsistent shard parts.
    #[error("{}: {msg}", path.display())]
    Shards {
        /// The dataset folder.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
}
