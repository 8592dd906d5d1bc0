//! `toolchain add-template`.

use crate::cli::AddTemplateArgs;
use anyhow::{Context, bail};
use std::process::ExitCode;

/// Checks the photo (one sole, inside the frame, a usable outline) and stores it as
/// `<templates>/<class>.png`.
pub fn run(a: AddTemplateArgs) -> anyhow::Result<ExitCode> {
    let valid = !a.class.is_empty() && a.class.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if !valid {
        bail!("--class must be letters, digits, '-' or '_', got {:?}", a.class);
    }
    let t = planner::template::from_png(&a.class, &a.image).context("checking the template photo")?;
    let dest = a.templates.join(format!("{}.png", a.class));
    if dest.exists() {
        bail!("{} already exists: class {:?} has a template; remove it first", dest.display(), a.class);
    }
    formats::io::create_dir_all(&a.templates)?;
    let bytes = std::fs::read(&a.image).with_context(|| format!("reading {}", a.image.display()))?;
    formats::io::write_atomic(&dest, &bytes)?;
    let b = geom::polygon::bounds(&t.outline).unwrap_or([0.0; 4]);
    eprintln!(
        "added template {:?} ({} outline points, aspect {:.2}) as {}",
        a.class,
        t.outline.len(),
        (b[3] - b[1]) / (b[2] - b[0]).max(1e-9),
        dest.display()
    );
    Ok(ExitCode::SUCCESS)
}
