//! `toolchain import coco`: labelled photos into a training set for `train seg`.

use crate::cli::ImportCocoArgs;
use anyhow::{Context, bail};
use formats::coco::{Annotation, Category, Coco, ImageEntry, Info, Rle};
use formats::coco_in::Labelled;
use formats::image::Channels;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The grey a photo is padded with where its aspect is not the camera's (YOLO's and
/// Detectron2's letterbox value).
const PAD: u8 = 114;

/// One written photo.
struct Written {
    entry: ImageEntry,
    annotation: Annotation,
    record: serde_json::Value,
}

/// Validates the whole file first, then writes the set into a new folder beside `--out`
/// and moves it into place: a refused file leaves nothing behind.
pub fn run(a: ImportCocoArgs) -> anyhow::Result<ExitCode> {
    if !(0.0..=1.0).contains(&a.val_frac) {
        bail!("--val-frac must be between 0 and 1, got {}", a.val_frac);
    }
    if a.out.exists() && !a.overwrite {
        bail!("{}: already there; --overwrite replaces it", a.out.display());
    }
    let rename: Vec<(String, String)> = a
        .rename
        .iter()
        .map(|r| {
            r.split_once('=')
                .map(|(f, t)| (f.trim().to_owned(), t.trim().to_owned()))
                .with_context(|| format!("--category {r:?}: expected NAME=CLASS"))
        })
        .collect::<anyhow::Result<_>>()?;
    let classes: Vec<&str> = synth::classes::classes().iter().map(|c| c.name).collect();
    let read = formats::coco_in::read(&a.annotations, &classes, &rename)?;
    if read.labelled.is_empty() {
        bail!("{}: no annotated image", a.annotations.display());
    }
    let (camera_file, camera_name) = match &a.camera {
        Some(p) => {
            formats::camera::read_camera(p, None)?;
            (formats::io::read_json::<formats::camera::CameraFile>(p)?, p.display().to_string())
        }
        None => {
            (formats::camera::CameraFile::from_camera(&geom::Camera::default()), "the bundled sample camera".to_owned())
        }
    };
    let (w, h) = (camera_file.width, camera_file.height);
    // Each image's split by a seeded hash of its file name: the same seed, the same split
    // whatever the file's order.
    let n_val = (a.val_frac * read.labelled.len() as f64).round() as usize;
    let mut order: Vec<(u64, usize)> = read
        .labelled
        .iter()
        .enumerate()
        .map(|(i, l)| (synth::occlusions::fnv1a64(format!("{}:{}", a.seed, l.file_name).as_bytes()), i))
        .collect();
    order.sort_unstable();
    let mut is_val = vec![false; read.labelled.len()];
    for &(_, i) in &order[..n_val] {
        is_val[i] = true;
    }
    let parent = a.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    formats::io::create_dir_all(parent)?;
    let tmp = tempfile::Builder::new()
        .prefix(".import-coco-")
        .tempdir_in(parent)
        .with_context(|| format!("creating a folder in {}", parent.display()))?;
    for split in ["train", "val"] {
        formats::io::create_dir_all(&tmp.path().join("images").join(split))?;
    }
    formats::io::create_dir_all(&tmp.path().join("annotations"))?;
    let written: Vec<Written> = read
        .labelled
        .par_iter()
        .enumerate()
        .map(|(i, l)| write_one(&a, l, i as u64 + 1, if is_val[i] { "val" } else { "train" }, (w, h), tmp.path()))
        .collect::<anyhow::Result<_>>()?;
    let categories: Vec<Category> = classes.iter().enumerate().map(|(i, c)| Category::sole(i as u32 + 1, c)).collect();
    let mut counts = [0usize; 2];
    for (k, split) in ["train", "val"].into_iter().enumerate() {
        let (images, annotations): (Vec<ImageEntry>, Vec<Annotation>) = written
            .iter()
            .enumerate()
            .filter(|(i, _)| is_val[*i] == (k == 1))
            .map(|(_, x)| (x.entry.clone(), x.annotation.clone()))
            .unzip();
        counts[k] = images.len();
        let coco = Coco {
            info: Info {
                description: format!(
                    "toolchain import coco of {}, seed {}, split {split}",
                    a.annotations.display(),
                    a.seed
                ),
                version: "1".into(),
            },
            licenses: Vec::new(),
            images,
            annotations,
            categories: categories.clone(),
        };
        formats::io::write_json(&tmp.path().join(format!("annotations/{split}.json")), &coco)?;
    }
    formats::io::write_json(&tmp.path().join("camera.json"), &camera_file)?;
    let records: Vec<&serde_json::Value> = written.iter().map(|x| &x.record).collect();
    let source = serde_json::json!({
        "imported_from": a.annotations.display().to_string(),
        "images_dir": a.images.display().to_string(),
        "seed": a.seed,
        "val_frac": a.val_frac,
        "camera": camera_name,
        "unlabelled_skipped": read.unlabelled,
        "images": records,
    });
    formats::io::write_json(&tmp.path().join("import.json"), &source)?;
    // Into place; a folder replaced goes only once the new one is there.
    let tmp = tmp.keep();
    let old = a.out.exists().then(|| parent.join(format!(".import-coco-old-{}", std::process::id())));
    if let Some(old) = &old {
        std::fs::rename(&a.out, old).with_context(|| format!("moving {} aside", a.out.display()))?;
    }
    std::fs::rename(&tmp, &a.out).with_context(|| format!("moving the set to {}", a.out.display()))?;
    if let Some(old) = old {
        std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
    }
    let derived = written.iter().filter(|x| x.record["keypoints"] == "derived").count();
    eprintln!(
        "{}: {} images ({} train, {} val) at {w}x{h}, camera from {camera_name}; keypoints derived from the mask for {derived}",
        a.out.display(),
        written.len(),
        counts[0],
        counts[1]
    );
    if !read.unlabelled.is_empty() {
        eprintln!("skipped {} images without an annotation", read.unlabelled.len());
    }
    Ok(ExitCode::SUCCESS)
}

/// The image file of a `file_name`: under `--images` as given, else by its base name
/// (Label Studio and CVAT write `images/x.jpg` or a task folder before it).
fn image_path(dir: &Path, file_name: &str) -> Option<PathBuf> {
    let direct = dir.join(file_name);
    if direct.is_file() {
        return Some(direct);
    }
    let base = Path::new(file_name).file_name()?;
    let p = dir.join(base);
    p.is_file().then_some(p)
}

/// Reads one photo, brings it and its sole to `w x h` (scaled to fit, centred, padded),
/// writes the PNG, and returns its COCO entries.
fn write_one(
    a: &ImportCocoArgs,
    l: &Labelled,
    id: u64,
    split: &str,
    (w, h): (u32, u32),
    root: &Path,
) -> anyhow::Result<Written> {
    let src = image_path(&a.images, &l.file_name).with_context(|| {
        format!("{}: image {}: {} is not in {}", a.annotations.display(), l.image_id, l.file_name, a.images.display())
    })?;
    let img = image::open(&src).with_context(|| format!("{}: not a PNG or JPEG image", src.display()))?.into_rgb8();
    if img.dimensions() != (l.width, l.height) {
        bail!(
            "{}: image {}: {} is {}x{}, the file says {}x{}",
            a.annotations.display(),
            l.image_id,
            src.display(),
            img.width(),
            img.height(),
            l.width,
            l.height
        );
    }
    let scale = (f64::from(w) / f64::from(l.width)).min(f64::from(h) / f64::from(l.height));
    let (nw, nh) = (
        ((f64::from(l.width) * scale).round() as u32).clamp(1, w),
        ((f64::from(l.height) * scale).round() as u32).clamp(1, h),
    );
    let (ox, oy) = ((w - nw) / 2, (h - nh) / 2);
    let resized = if (nw, nh) == (l.width, l.height) {
        img
    } else {
        image::imageops::resize(&img, nw, nh, image::imageops::FilterType::Triangle)
    };
    let mut canvas = image::RgbImage::from_pixel(w, h, image::Rgb([PAD; 3]));
    image::imageops::replace(&mut canvas, &resized, i64::from(ox), i64::from(oy));
    // The mapping of COCO's continuous coordinates as the pixels were mapped.
    let (sx, sy) = (f64::from(nw) / f64::from(l.width), f64::from(nh) / f64::from(l.height));
    let s = 0.5 * (sx + sy);
    let offset = [f64::from(ox), f64::from(oy)];
    let mask = l.region.raster(w, h, s, offset);
    if mask.area() == 0 {
        bail!(
            "{}: annotation {} (image {}): the mask vanishes at {w}x{h}",
            a.annotations.display(),
            l.annotation_id,
            l.image_id
        );
    }
    let at = |p: geom::Point| [(p.x + 0.5) * s + offset[0] - 0.5, (p.y + 0.5) * s + offset[1] - 0.5];
    let (kp, how) = match l.keypoints {
        Some([c, t]) => ([at(c), at(t)], "labelled"),
        None => {
            let [c, t] = formats::coco_in::derive_keypoints(&mask).context("a mask without a centroid")?;
            ([[c.x, c.y], [t.x, t.y]], "derived")
        }
    };
    let file_name = format!("{id:06}.png");
    formats::image::write_png(&root.join("images").join(split).join(&file_name), w, h, Channels::Rgb, canvas.as_raw())?;
    let annotation = Annotation {
        id,
        image_id: id,
        category_id: l.class as u32 + 1,
        segmentation: Rle { size: [h, w], counts: formats::rle::encode(&mask) },
        area: mask.area() as f64,
        bbox: formats::coco::mask_bbox(&mask),
        iscrowd: 0,
        keypoints: vec![kp[0][0], kp[0][1], 2.0, kp[1][0], kp[1][1], 2.0],
        num_keypoints: 2,
    };
    let record = serde_json::json!({
        "id": id,
        "split": split,
        "file_name": file_name,
        "source": l.file_name,
        "source_image_id": l.image_id,
        "source_annotation_id": l.annotation_id,
        "scale": s,
        "offset_px": offset,
        "keypoints": how,
    });
    Ok(Written { entry: ImageEntry { id, file_name, width: w, height: h }, annotation, record })
}
