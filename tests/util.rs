//! Helpers: running the binaries, temporary folders, reading outputs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `toolchain` binary cargo built for these tests.
pub fn toolchain() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_toolchain"));
    c.env_remove("RUST_LOG");
    c
}

/// An argument of `tc!`: a string is split at white space, a path is one argument.
pub trait Arg {
    /// Appends it to `c`.
    fn add_to(self, c: &mut Command);
}

impl Arg for &str {
    fn add_to(self, c: &mut Command) {
        c.args(self.split_whitespace());
    }
}

impl Arg for &String {
    fn add_to(self, c: &mut Command) {
        c.args(self.split_whitespace());
    }
}

impl Arg for String {
    fn add_to(self, c: &mut Command) {
        c.args(self.split_whitespace());
    }
}

impl Arg for &Path {
    fn add_to(self, c: &mut Command) {
        c.arg(self);
    }
}

impl Arg for &PathBuf {
    fn add_to(self, c: &mut Command) {
        c.arg(self);
    }
}

impl Arg for PathBuf {
    fn add_to(self, c: &mut Command) {
        c.arg(self);
    }
}

/// `toolchain train MODEL --quiet --data DATA --recipe RECIPE --runs RUNS --out OUT EXTRA..`.
pub fn train_command(model: &str, data: &Path, recipe: &Path, (runs, out): (&Path, &Path), extra: &[&str]) -> Command {
    let mut c = toolchain();
    c.args(["train", model, "--quiet", "--data"])
        .arg(data)
        .arg("--recipe")
        .arg(recipe)
        .arg("--runs")
        .arg(runs)
        .arg("--out")
        .arg(out)
        .args(extra);
    c
}

/// [`train_command`] with the runs in `dir/runs` and the checkpoint in `dir/out`.
pub fn train_in(
    model: &str,
    dir: &Path,
    data: &Path,
    recipe: &Path,
    (runs, out): (&str, &str),
    extra: &[&str],
) -> Command {
    train_command(model, data, recipe, (&dir.join(runs), &dir.join(out)), extra)
}

/// Runs a command and returns its output, whatever its status.
pub fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("the binary runs")
}

/// Runs a command that must succeed.
pub fn ok(cmd: &mut Command) -> Output {
    let out = run(cmd);
    assert!(out.status.success(), "{cmd:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    out
}

/// Runs a command that must fail with one clear line on stderr containing `needle`.
pub fn fails_with(cmd: &mut Command, needle: &str) -> String {
    let out = run(cmd);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{cmd:?} should fail, stderr:\n{err}");
    assert!(err.contains(needle), "{cmd:?}: stderr lacks {needle:?}:\n{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line of error expected:\n{err}");
    err
}

/// `dir/name`, made by `toolchain CMD --out dir/name` (CMD split at white space).
pub fn made(dir: &Path, name: &str, cmd: &str) -> PathBuf {
    let out = dir.join(name);
    ok(toolchain().args(cmd.split_whitespace()).arg("--out").arg(&out));
    out
}

/// `dir/name`, holding `text`.
pub fn written(dir: &Path, name: &str, text: impl AsRef<[u8]>) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("a writable temporary folder");
    path
}

/// A fresh temporary folder.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temporary folder")
}

/// Every file under `root`, relative, sorted.
pub fn files(root: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).expect("readable folder") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                walk(&p, root, out);
            } else {
                out.push(p.strip_prefix(root).expect("under root").to_path_buf());
            }
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out.sort();
    out
}

/// The Python with pycocotools (`scripts/test.sh` makes it), else `python3`.
pub fn python() -> String {
    std::env::var("SOLE_TEST_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A JSON file, parsed.
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("readable")).expect("JSON")
}

/// A JSON-lines file (a training log), one value a line.
pub fn jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).expect("readable").lines().map(|l| serde_json::from_str(l).expect("JSON")).collect()
}

/// The loss `key` at each line of a training log.
pub fn losses(log: &[serde_json::Value], key: &str) -> Vec<f64> {
    log.iter().map(|l| l["losses"][key].as_f64().expect("a logged loss")).collect()
}

/// Asserts that the resumed run's log `b` logs the uninterrupted `a`'s losses `keys`.
pub fn assert_resumed_alike(a: &[serde_json::Value], b: &[serde_json::Value], keys: &[&str]) {
    for key in keys {
        let (la, lb) = (losses(a, key), losses(b, key));
        assert_eq!(la.len(), lb.len(), "{key}: as many lines");
        for (x, y) in la.iter().zip(&lb) {
            assert!((x - y).abs() <= 1e-4 * x.abs().max(1.0), "{key}: resumed {lb:?} vs uninterrupted {la:?}");
        }
    }
}

/// Asserts that `dir` is a finished checkpoint of `model` (weights, config, recipe, log, plot).
pub fn assert_checkpoint(dir: &Path, model: &str) {
    for f in ["model.bpk", "config.json", "recipe.toml", "log.jsonl", "loss.png"] {
        assert!(dir.join(f).is_file(), "{}: {f}", dir.display());
    }
    assert_eq!(json(&dir.join("config.json"))["model"], model);
}
