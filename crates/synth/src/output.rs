//! The output-folder rule every generator follows: a new or empty folder, or one that
//! holds this very dataset (shards, re-runs); anything else is refused before a file is
//! written.

use crate::SynthError;
use formats::io::read_json;
use serde::de::DeserializeOwned;
use std::path::Path;

/// Checks `out` against the manifest file `name` it would hold. `same` says whether a
/// found manifest describes this dataset (`Err` with a description of what it holds
/// otherwise). Returns the manifest found, if any.
pub(crate) fn check<M: DeserializeOwned>(
    out: &Path,
    name: &str,
    what: &str,
    same: impl Fn(&M) -> Result<(), String>,
) -> Result<Option<M>, SynthError> {
    if !out.exists() {
        return Ok(None);
    }
    if !out.is_dir() {
        return Err(SynthError::BadOutput { path: out.into(), msg: "exists and is not a directory".into() });
    }
    let path = out.join(name);
    if path.exists() {
        let found: M = read_json(&path)
            .map_err(|_| SynthError::DifferentDataset { path: out.into(), found: format!("an unreadable {name}") })?;
        return match same(&found) {
            Ok(()) => Ok(Some(found)),
            Err(found) => Err(SynthError::DifferentDataset { path: out.into(), found }),
        };
    }
    if std::fs::read_dir(out).map_err(|e| formats::FormatError::io(out, e))?.next().is_some() {
        return Err(SynthError::BadOutput {
            path: out.into(),
            msg: format!("is not empty and holds no {what} dataset"),
        });
    }
    Ok(None)
}
