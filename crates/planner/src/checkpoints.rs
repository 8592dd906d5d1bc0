//! Where the trained models are, found one way by every command (`plan`, `toolchain
//! eval`, `predict-pose`, `learn-orientation`): `--checkpoints DIR`, else the
//! `SOLE_CHECKPOINTS` variable, else the first `checkpoints/` folder that exists in the
//! working directory, beside the binary, in the source tree it was built from. A folder
//! that is named (by the flag or the variable) must exist; a model a stage needs and
//! the folder lacks is an error naming the path, never a quiet fall-back to a classic
//! stage.

use crate::PlanError;
use std::path::{Path, PathBuf};

/// The environment variable naming the checkpoints folder.
pub const ENV: &str = "SOLE_CHECKPOINTS";

/// The checkpoints folder a command uses, and how it was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Checkpoints {
    /// The folder; `None` where nothing was named and no default exists.
    pub dir: Option<PathBuf>,
    /// Where it came from (`--checkpoints`, `SOLE_CHECKPOINTS`, or the defaults
    /// looked at), for messages.
    pub from: String,
}

impl Checkpoints {
    /// The folder named by `flag`, else by [`ENV`], else the first default that exists.
    pub fn resolve(flag: Option<&Path>) -> Result<Self, PlanError> {
        let env = std::env::var_os(ENV).filter(|v| !v.is_empty()).map(PathBuf::from);
        Self::resolve_with(flag, env.as_deref(), &defaults())
    }

    /// [`Checkpoints::resolve`] with the variable's value and the defaults given.
    pub fn resolve_with(flag: Option<&Path>, env: Option<&Path>, defaults: &[PathBuf]) -> Result<Self, PlanError> {
        let named = |dir: &Path, by: String| {
            if dir.is_dir() {
                Ok(Self { dir: Some(dir.to_path_buf()), from: by })
            } else {
                Err(PlanError::File(format!("{by}: {}: no such folder", dir.display())))
            }
        };
        if let Some(dir) = flag {
            return named(dir, "--checkpoints".into());
        }
        if let Some(dir) = env {
            return named(dir, ENV.into());
        }
        let looked = defaults.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ");
        let from = format!("the default folders ({looked})");
        Ok(Self { dir: defaults.iter().find(|d| d.is_dir()).cloned(), from })
    }

    /// `<dir>/<name>`, a model folder a stage needs; an error where no folder was found.
    pub fn model(&self, name: &str) -> Result<PathBuf, PlanError> {
        match &self.dir {
            Some(d) => Ok(d.join(name)),
            None => Err(PlanError::File(format!(
                "no checkpoints folder for the {name} model: none of {} exists; name one with --checkpoints or {ENV}, or choose a classic stage",
                self.from.trim_start_matches("the default folders (").trim_end_matches(')')
            ))),
        }
    }
}

/// The default folders, in order: `checkpoints/` in the working directory, beside the
/// running binary, in the source tree.
pub fn defaults() -> Vec<PathBuf> {
    let mut v = vec![PathBuf::from("checkpoints")];
    if let Some(dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_path_buf)) {
        v.push(dir.join("checkpoints"));
    }
    v.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../checkpoints"));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flag_then_the_variable_then_the_first_default_that_exists() {
        let root = std::env::temp_dir().join(format!("sole-ckpt-{}", std::process::id()));
        let (a, b, c) = (root.join("a"), root.join("b"), root.join("c"));
        std::fs::create_dir_all(&b).unwrap();
        std::fs::create_dir_all(&c).unwrap();
        let defaults = [a.clone(), b.clone(), c.clone()];
        let found = |flag: Option<&Path>, env: Option<&Path>| Checkpoints::resolve_with(flag, env, &defaults);
        assert_eq!(found(None, None).unwrap().dir, Some(b.clone()));
        assert_eq!(found(None, Some(&c)).unwrap().dir, Some(c.clone()));
        assert_eq!(found(Some(&b), Some(&c)).unwrap().dir, Some(b.clone()));
        // A named folder that is not there is an error, not the next default.
        let e = found(Some(&a), None).unwrap_err().to_string();
        assert!(e.contains("--checkpoints") && e.contains("no such folder"), "{e}");
        let e = found(None, Some(&a)).unwrap_err().to_string();
        assert!(e.contains(ENV), "{e}");
        // No default at all: a stage that needs a model says where it looked.
        let none = Checkpoints::resolve_with(None, None, std::slice::from_ref(&a)).unwrap();
        let e = none.model("seg").unwrap_err().to_string();
        assert!(e.contains(&a.display().to_string()) && e.contains("--checkpoints"), "{e}");
        assert_eq!(found(None, None).unwrap().model("seg").unwrap(), b.join("seg"));
        std::fs::remove_dir_all(&root).unwrap();
    }
}
