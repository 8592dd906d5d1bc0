//! What a dataset command may ask for: counts and image sizes under stated caps, and an
//! estimate of the bytes it writes under the free space of the disk it writes to, both
//! checked before `--out` is created.

use anyhow::bail;
use std::path::Path;

/// The most scenes, frames or pairs one command writes.
pub const MAX_ITEMS: u64 = 10_000_000;

/// The largest side of a generated image, pixels.
pub const MAX_SIDE_PX: u64 = 4096;

/// Refuses `count` items past [`MAX_ITEMS`], an image side past [`MAX_SIDE_PX`], or an
/// estimated `bytes` past the free space of the disk `out` goes to. `what` names the
/// items ("scenes") and `flag` the option that counts them.
pub fn check(out: &Path, (count, what, flag): (u64, &str, &str), (w, h): (u64, u64), bytes: f64) -> anyhow::Result<()> {
    if count > MAX_ITEMS {
        bail!("{flag} {count}: at most {MAX_ITEMS} {what} a run (use --shard I/N across machines for more)");
    }
    if w == 0 || h == 0 || w > MAX_SIDE_PX || h > MAX_SIDE_PX {
        bail!("an image of {w}x{h}: each side must be 1 to {MAX_SIDE_PX} px");
    }
    if let Some(free) = free_bytes(out)
        && bytes > free as f64
    {
        bail!(
            "{count} {what} of {w}x{h} need about {} and {} has {} free",
            human(bytes),
            out.display(),
            human(free as f64)
        );
    }
    Ok(())
}

/// The space free to this user on the disk of `path` (or its nearest existing folder).
fn free_bytes(path: &Path) -> Option<u64> {
    let mut p = if path.is_absolute() { path.to_path_buf() } else { std::env::current_dir().ok()?.join(path) };
    while !p.exists() {
        p = p.parent()?.to_path_buf();
    }
    let s = rustix::fs::statvfs(&p).ok()?;
    Some(s.f_bavail.saturating_mul(s.f_frsize))
}

/// Bytes as "12.3 GB".
fn human(b: f64) -> String {
    let units = ["B", "KB", "MB", "GB", "TB", "PB"];
    let k = ((b.max(1.0).log10() / 3.0).floor() as usize).min(units.len() - 1);
    format!("{:.1} {}", b / 1000f64.powi(k as i32), units[k])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn caps_and_the_disk_are_checked() {
        let here = Path::new(".");
        assert!(check(here, (10, "scenes", "--n"), (640, 480), 1e3).is_ok());
        let e = check(here, (MAX_ITEMS + 1, "scenes", "--n"), (640, 480), 1.0).unwrap_err().to_string();
        assert!(e.contains("--n") && e.contains("at most"), "{e}");
        let e = check(here, (1, "frames", "--n"), (100_000, 100_000), 1.0).unwrap_err().to_string();
        assert!(e.contains("100000x100000"), "{e}");
        let e = check(Path::new("no/such/folder/yet"), (5, "scenes", "--n"), (640, 480), 1e30).unwrap_err().to_string();
        assert!(e.contains("need about") && e.contains("free"), "{e}");
        assert_eq!(human(1.5e9), "1.5 GB");
    }
}
