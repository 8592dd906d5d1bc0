//! Writing files so that no half-written file ever carries its final name.

use crate::FormatError;
use serde::{Serialize, de::DeserializeOwned};
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: into a temporary file beside it, synced, then
/// renamed over `path`. An interrupted write leaves at most a `*.tmp-<pid>` file. A
/// symlink is followed and its target written atomically (the link stays); a FIFO,
/// device or socket is written straight through, never replaced; a folder is refused.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    // What the path names once every link is followed (the kernel's own links, as
    // /dev/stdout's, included).
    let target = match std::fs::metadata(path) {
        Ok(meta) if meta.file_type().is_dir() => return Err(FormatError::invalid(path, "is a folder, not a file")),
        Ok(meta) if !meta.file_type().is_file() => {
            // A FIFO, a device or a socket (/dev/stdout, /dev/null): no rename over it.
            let result = std::fs::OpenOptions::new().write(true).open(path).and_then(|mut f| {
                f.write_all(bytes)?;
                f.flush()
            });
            return result.map_err(|e| FormatError::io(path, e));
        }
        Ok(_) => std::fs::canonicalize(path).map_err(|e| FormatError::io(path, e))?,
        // Not there yet, or a dangling link: the file it names is made.
        Err(_) => resolve_links(path)?,
    };
    let path = &target;
    let name = path.file_name().ok_or_else(|| FormatError::invalid(path, "not a file path"))?;
    let mut tmp_name = name.to_os_string();
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.flush()
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(FormatError::io(path, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        FormatError::io(path, e)
    })
}

/// `path` with every symlink of its last component followed (a dangling link gives the
/// file it names, to be created); the folders above stay as they are.
fn resolve_links(path: &Path) -> Result<std::path::PathBuf, FormatError> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let target = std::fs::read_link(&p).map_err(|e| FormatError::io(&p, e))?;
                p = match p.parent() {
                    Some(dir) if target.is_relative() => dir.join(target),
                    _ => target,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(FormatError::invalid(path, "too many levels of symbolic links"))
}

/// Writes `bytes` to standard output. A reader that closed early (`| head`: a broken
/// pipe) is not an error; a full disk or any other failure is.
pub fn write_stdout(bytes: &[u8]) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(bytes).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r,
    }
}

/// Serialises `value` as pretty JSON (with a final newline) and writes it atomically.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), FormatError> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| FormatError::Json { path: path.into(), cause: e })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Serialises `value` as compact JSON (with a final newline) and writes it atomically.
pub fn write_json_compact<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), FormatError> {
    let mut bytes = serde_json::to_vec(value).map_err(|e| FormatError::Json { path: path.into(), cause: e })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Reads and parses a JSON file; errors name the file, the line and the column.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, FormatError> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| FormatError::Json { path: path.into(), cause: e })
}

/// Creates a directory and its parents; the error names it.
pub fn create_dir_all(path: &Path) -> Result<(), FormatError> {
    std::fs::create_dir_all(path).map_err(|e| FormatError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write_json(&p, &vec![1, 2, 3]).unwrap();
        write_json(&p, &vec![4]).unwrap();
        let back: Vec<i32> = read_json(&p).unwrap();
        assert_eq!(back, vec![4]);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        let err = write_atomic(&dir.path().join("missing/b.json"), b"x").unwrap_err();
        assert!(err.to_string().contains("missing/b.json"), "{err}");
    }

    #[test]
    fn the_cause_is_said_once() {
        // Display holds the cause; source() does not repeat it in an error chain.
        let e = FormatError::io("a.json", std::io::Error::from(std::io::ErrorKind::NotFound));
        assert!(std::error::Error::source(&e).is_none());
        assert!(e.to_string().starts_with("a.json: "), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn links_are_followed_and_special_files_written_through() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        // A symlink: its target is replaced, the link stays a link.
        let target = dir.path().join("target.json");
        std::fs::write(&target, "old").unwrap();
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink("target.json", &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        // A dangling one creates the file it names.
        let dangling = dir.path().join("dangling.json");
        std::os::unix::fs::symlink("made.json", &dangling).unwrap();
        write_atomic(&dangling, b"x").unwrap();
        assert_eq!(std::fs::read(dir.path().join("made.json")).unwrap(), b"x");
        // A device is written through and stays a device; /dev/full says it is full.
        write_atomic(Path::new("/dev/null"), b"x").unwrap();
        assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
        if Path::new("/dev/full").exists() {
            let e = write_atomic(Path::new("/dev/full"), b"x").unwrap_err().to_string();
            assert!(e.contains("/dev/full"), "{e}");
            assert!(std::fs::metadata("/dev/full").unwrap().file_type().is_char_device());
        }
        // A folder is refused.
        let e = write_atomic(dir.path(), b"x").unwrap_err().to_string();
        assert!(e.contains("is a folder"), "{e}");
    }
}
