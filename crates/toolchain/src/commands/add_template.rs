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
    check_as_the_readme_asks(&a.image, &t)?;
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

/// The least median grey of a template photo's background, and the most median chroma
/// (largest less smallest channel) of it: the bundled templates' white reads 230-246
/// and 7-9, gen-soles' planes under the brighter light 223 and 33-35, darker ones less.
const WHITE_MIN_GREY: u8 = 190;
const WHITE_MAX_CHROMA: u8 = 20;

/// The most the sole's long axis may lean from the image's x axis, degrees.
const MAX_LEAN_DEG: f64 = 20.0;

/// What the command reference (docs/cli.md) asks of a template photo, beyond one sole inside the frame: a white
/// background (its pixels over 10 px from the sole), the long axis along x, the toe (the
/// wider half of a sole) to the right. Each refusal says which and what was measured.
fn check_as_the_readme_asks(path: &std::path::Path, t: &planner::template::Template) -> anyhow::Result<()> {
    let img = formats::image::read_png(path)?;
    let (w, h) = (img.width, img.height);
    let rgb = img.into_rgb();
    let grey = geom::threshold::rgb_to_grey(&rgb);
    let sole = planner::template::single_sole(&planner::segment::Segmenter::Otsu.raw(&grey, w, h), Default::default())?;
    let far = geom::morph::dilate_square(&sole, 10);
    let (mut greys, mut chromas) = (Vec::new(), Vec::new());
    for (i, &m) in far.as_raw().iter().enumerate() {
        if m == 0 {
            let p = &rgb[3 * i..3 * i + 3];
            let (lo, hi) = (p.iter().min().copied().unwrap_or(0), p.iter().max().copied().unwrap_or(0));
            greys.push(grey[i]);
            chromas.push(hi - lo);
        }
    }
    let median = |v: &mut Vec<u8>| {
        if v.is_empty() {
            return 0;
        }
        let k = v.len() / 2;
        *v.select_nth_unstable(k).1
    };
    let (g, c) = (median(&mut greys), median(&mut chromas));
    if g < WHITE_MIN_GREY || c > WHITE_MAX_CHROMA {
        bail!(
            "{}: the background is not white (median grey {g}, colour spread {c}; a template needs at least {WHITE_MIN_GREY} and at most {WHITE_MAX_CHROMA}): photograph the sole on white paper",
            path.display()
        );
    }
    let axis = t.rect.axis();
    let lean = axis.y.atan2(axis.x).to_degrees().rem_euclid(180.0);
    let lean = lean.min(180.0 - lean);
    if lean > MAX_LEAN_DEG {
        bail!(
            "{}: the sole's long axis leans {lean:.0} degrees from the image's x axis (at most {MAX_LEAN_DEG}): photograph it lying along x, toe to the right",
            path.display()
        );
    }
    // The toe's half of a sole is the wider one: most of the area right of the box's middle.
    let [x0, _, x1, _] = sole.bounds().unwrap_or([0, 0, 0, 0]);
    let mid = f64::from(x0 + x1) / 2.0;
    let (mut right, mut all) = (0usize, 0usize);
    for (i, &m) in sole.as_raw().iter().enumerate() {
        if m != 0 {
            all += 1;
            right += usize::from((i % w as usize) as f64 > mid);
        }
    }
    let share = right as f64 / all.max(1) as f64;
    if share < 0.5 {
        bail!(
            "{}: the toe is to the left ({:.0} % of the sole right of its middle): photograph it toe to the right",
            path.display(),
            share * 100.0
        );
    }
    Ok(())
}
