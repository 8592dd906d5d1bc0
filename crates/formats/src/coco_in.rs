//! COCO instance files as labelling tools export them (CVAT, Label Studio, labelme's
//! `labelme2coco`): polygons, compressed or uncompressed RLE, `iscrowd`, any image size,
//! ids from 0 or 1, keypoints or none. Read leniently, validated strictly: every
//! annotation is checked before anything is written, and a refusal names the file and
//! the annotation (or image) id.
//!
//! Pixel conventions: COCO's polygon coordinates are continuous with pixel `i` covering
//! `[i, i + 1)`; its keypoints (as Detectron2 reads them) and this crate's pixel
//! coordinates put pixel `i`'s centre at `i`.

use crate::error::FormatError;
use geom::{Mask, Point};
use serde::Deserialize;
use std::collections::HashMap;
use std::path::Path;

/// How far a polygon vertex may lie outside the image, pixels (tools snap a vertex to
/// the border at `width` or a hair past it).
pub const OUTSIDE_TOLERANCE_PX: f64 = 1.0;

/// An annotation's region, as the file gives it.
#[derive(Debug, Clone, PartialEq)]
pub enum Region {
    /// Polygons in COCO's continuous coordinates (pixel `i` covers `[i, i + 1)`), united.
    Polygons(Vec<Vec<Point>>),
    /// A mask at the image's size.
    Mask(Mask),
}

impl Region {
    /// The region rasterised on a `width x height` grid after mapping COCO's continuous
    /// coordinates by `x -> x * scale + offset` (a polygon is drawn at the new size, a
    /// mask resampled at the nearest pixel).
    pub fn raster(&self, width: u32, height: u32, scale: f64, offset: [f64; 2]) -> Mask {
        match self {
            Self::Polygons(polys) => {
                let mut m = Mask::new(width, height);
                for p in polys {
                    // Continuous to this crate's pixel-centre coordinates: -0.5.
                    let q: Vec<Point> = p
                        .iter()
                        .map(|v| Point::new(v.x * scale + offset[0] - 0.5, v.y * scale + offset[1] - 0.5))
                        .collect();
                    geom::raster::fill_polygon_mut(&mut m, &q, true);
                }
                m
            }
            Self::Mask(src) => {
                let mut m = Mask::new(width, height);
                for y in 0..height {
                    let sy = ((f64::from(y) + 0.5 - offset[1]) / scale).floor();
                    for x in 0..width {
                        let sx = ((f64::from(x) + 0.5 - offset[0]) / scale).floor();
                        if src.get(sx as i64, sy as i64) {
                            m.set(x, y, true);
                        }
                    }
                }
                m
            }
        }
    }
}

/// One labelled image: the one sole it shows.
#[derive(Debug, Clone)]
pub struct Labelled {
    /// The image's id in the file.
    pub image_id: u64,
    /// The annotation's id in the file.
    pub annotation_id: u64,
    /// `file_name` as the file gives it.
    pub file_name: String,
    /// The image's size in the file.
    pub width: u32,
    /// The image's size in the file.
    pub height: u32,
    /// Index into the class list given to [`read`].
    pub class: usize,
    /// The sole's region.
    pub region: Region,
    /// KP1 (centre) and KP2 (tip) in pixel-centre coordinates, where the annotation has
    /// both labelled.
    pub keypoints: Option<[Point; 2]>,
}

/// What [`read`] found.
#[derive(Debug, Clone)]
pub struct Read {
    /// The images with their sole, in the file's image order.
    pub labelled: Vec<Labelled>,
    /// Ids of images without an annotation (skipped: a training photo shows one sole).
    pub unlabelled: Vec<u64>,
}

#[derive(Deserialize)]
struct InFile {
    images: Vec<InImage>,
    #[serde(default)]
    annotations: Vec<InAnn>,
    categories: Vec<InCat>,
}

#[derive(Deserialize)]
struct InImage {
    id: u64,
    file_name: String,
    width: u32,
    height: u32,
}

#[derive(Deserialize)]
struct InAnn {
    id: u64,
    image_id: u64,
    category_id: u64,
    #[serde(default)]
    segmentation: serde_json::Value,
    #[serde(default)]
    keypoints: Vec<f64>,
}

#[derive(Deserialize)]
struct InCat {
    id: u64,
    name: String,
    #[serde(default)]
    keypoints: Vec<String>,
}

/// Lower case, letters and digits only: `"Women's"` and `"women"` name one class.
fn norm(s: &str) -> String {
    s.chars().filter(char::is_ascii_alphanumeric).map(|c| c.to_ascii_lowercase()).collect()
}

/// Reads and validates a COCO file. `classes` are the sole classes (the categories of
/// the output); `rename` maps a file's category name to one of them (`"Women's sole" ->
/// "women"`); without a rename a category maps to the class of its name (case and
/// punctuation aside).
pub fn read(path: &Path, classes: &[&str], rename: &[(String, String)]) -> Result<Read, FormatError> {
    let file: InFile = crate::io::read_json(path)?;
    let bad = |msg: String| FormatError::invalid(path, msg);
    let class_of_name = |name: &str| -> Result<Option<usize>, FormatError> {
        let target = match rename.iter().find(|(from, _)| norm(from) == norm(name)) {
            Some((_, to)) => {
                let c = classes.iter().position(|c| norm(c) == norm(to));
                return c.map(Some).ok_or_else(|| {
                    bad(format!("category {name:?} is renamed to {to:?}, which is not a sole class ({classes:?})"))
                });
            }
            None => name,
        };
        Ok(classes.iter().position(|c| norm(c) == norm(target)))
    };
    let mut cats: HashMap<u64, (&InCat, Option<usize>)> = HashMap::new();
    for c in &file.categories {
        if cats.insert(c.id, (c, class_of_name(&c.name)?)).is_some() {
            return Err(bad(format!("category id {} appears twice", c.id)));
        }
    }
    let mut images: HashMap<u64, &InImage> = HashMap::new();
    for im in &file.images {
        if im.width == 0 || im.height == 0 {
            return Err(bad(format!("image {} ({}): size {}x{}", im.id, im.file_name, im.width, im.height)));
        }
        if images.insert(im.id, im).is_some() {
            return Err(bad(format!("image id {} appears twice", im.id)));
        }
    }
    let mut by_image: HashMap<u64, Vec<&InAnn>> = HashMap::new();
    for a in &file.annotations {
        if !images.contains_key(&a.image_id) {
            return Err(bad(format!("annotation {}: image_id {} is not among the images", a.id, a.image_id)));
        }
        by_image.entry(a.image_id).or_default().push(a);
    }
    let mut labelled = Vec::new();
    let mut unlabelled = Vec::new();
    for im in &file.images {
        let Some(anns) = by_image.get(&im.id) else {
            unlabelled.push(im.id);
            continue;
        };
        if anns.len() > 1 {
            let ids: Vec<u64> = anns.iter().map(|a| a.id).collect();
            return Err(bad(format!(
                "image {} ({}): {} annotations (ids {ids:?}); a training photo shows one sole",
                im.id,
                im.file_name,
                anns.len()
            )));
        }
        let a = anns[0];
        let ann_bad = |msg: String| bad(format!("annotation {} (image {}, {}): {msg}", a.id, im.id, im.file_name));
        let (cat, class) = cats
            .get(&a.category_id)
            .ok_or_else(|| ann_bad(format!("category_id {} is not among the categories", a.category_id)))?;
        let class = class.ok_or_else(|| {
            ann_bad(format!(
                "unknown category {:?}: not a sole class ({classes:?}); name one with --category {:?}=CLASS",
                cat.name, cat.name
            ))
        })?;
        let region = region(&a.segmentation, im.width, im.height).map_err(ann_bad)?;
        let area = region.raster(im.width, im.height, 1.0, [0.0, 0.0]).area();
        if area == 0 {
            return Err(ann_bad("an empty mask".into()));
        }
        let keypoints = keypoints(&a.keypoints, &cat.keypoints);
        labelled.push(Labelled {
            image_id: im.id,
            annotation_id: a.id,
            file_name: im.file_name.clone(),
            width: im.width,
            height: im.height,
            class,
            region,
            keypoints,
        });
    }
    Ok(Read { labelled, unlabelled })
}

/// A segmentation: a list of polygons `[[x, y, ...], ...]`, or RLE `{"size": [h, w],
/// "counts": "..." | [..]}`.
fn region(seg: &serde_json::Value, w: u32, h: u32) -> Result<Region, String> {
    use serde_json::Value;
    match seg {
        Value::Array(polys) => {
            let mut out = Vec::with_capacity(polys.len());
            for (i, p) in polys.iter().enumerate() {
                let nums: Vec<f64> = p
                    .as_array()
                    .and_then(|v| v.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
                    .ok_or_else(|| format!("polygon {i} is not a list of numbers"))?;
                if nums.len() < 6 || nums.len() % 2 != 0 {
                    return Err(format!("polygon {i} has {} coordinates, not 3 or more x, y pairs", nums.len()));
                }
                let t = OUTSIDE_TOLERANCE_PX;
                let pts: Vec<Point> = nums.chunks_exact(2).map(|c| Point::new(c[0], c[1])).collect();
                if let Some(v) = pts.iter().find(|v| {
                    !(v.x.is_finite() && v.y.is_finite())
                        || v.x < -t
                        || v.y < -t
                        || v.x > f64::from(w) + t
                        || v.y > f64::from(h) + t
                }) {
                    return Err(format!("polygon {i}: vertex ({}, {}) outside the {w}x{h} image", v.x, v.y));
                }
                out.push(pts);
            }
            if out.is_empty() {
                return Err("an empty segmentation".into());
            }
            Ok(Region::Polygons(out))
        }
        Value::Object(o) => {
            let size: Option<Vec<u64>> =
                o.get("size").and_then(Value::as_array).and_then(|v| v.iter().map(Value::as_u64).collect());
            if size.as_deref() != Some(&[u64::from(h), u64::from(w)][..]) {
                return Err(format!("RLE size {:?} is not the image's [{h}, {w}]", o.get("size")));
            }
            let mask = match o.get("counts") {
                Some(Value::String(s)) => crate::rle::decode(s, w, h),
                Some(Value::Array(c)) => c
                    .iter()
                    .map(|v| v.as_u64().and_then(|n| u32::try_from(n).ok()))
                    .collect::<Option<Vec<u32>>>()
                    .and_then(|c| crate::rle::from_runs(&c, w, h)),
                _ => None,
            };
            mask.map(Region::Mask).ok_or_else(|| format!("RLE counts that do not make a {w}x{h} mask"))
        }
        Value::Null => Err("no segmentation".into()),
        _ => Err("a segmentation that is neither polygons nor RLE".into()),
    }
}

/// KP1 and KP2 from `[x, y, v, ...]`: by the category's keypoint names where it names
/// them (`center`/`centre`/`kp1`, `tip`/`kp2`), else the first two; `None` unless both
/// are labelled (`v > 0`).
fn keypoints(k: &[f64], names: &[String]) -> Option<[Point; 2]> {
    let find = |want: &[&str], default: usize| {
        if names.is_empty() { Some(default) } else { names.iter().position(|n| want.contains(&norm(n).as_str())) }
    };
    let (i, j) = (find(&["center", "centre", "kp1"], 0)?, find(&["tip", "kp2"], 1)?);
    let at = |n: usize| -> Option<Point> {
        let t = k.get(3 * n..3 * n + 3)?;
        (t[2] > 0.0 && t[0].is_finite() && t[1].is_finite()).then(|| Point::new(t[0], t[1]))
    };
    Some([at(i)?, at(j)?])
}

/// KP1 and KP2 as the paper defines them, from a sole's mask: the centre of the sole
/// (the mask's centroid) and its tip (where the principal axis leaves the mask on the
/// toe's side: the end nearer the centroid, as the forefoot is the wider half).
pub fn derive_keypoints(mask: &Mask) -> Option<[Point; 2]> {
    let c = mask.centroid().ok()?;
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (i, &v) in mask.as_raw().iter().enumerate() {
        if v != 0 {
            let (dx, dy) = ((i % w) as f64 - c.x, (i / w) as f64 - c.y);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let dir = geom::Vector::new(angle.cos(), angle.sin());
    // Walk each way along the axis to the last pixel of the mask.
    let reach = |d: geom::Vector| -> f64 {
        let (mut t, mut last) = (0.0, 0.0);
        let limit = (w + h) as f64;
        while t < limit {
            let p = c + d * t;
            if mask.get(p.x.round() as i64, p.y.round() as i64) {
                last = t;
            }
            t += 0.25;
        }
        last
    };
    let (fwd, back) = (reach(dir), reach(-dir));
    let tip = if fwd <= back { c + dir * fwd } else { c - dir * back };
    Some([c, tip])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, v: serde_json::Value) -> std::path::PathBuf {
        let p = dir.join("ann.json");
        std::fs::write(&p, v.to_string()).unwrap();
        p
    }

    fn file(seg: serde_json::Value, cat: &str) -> serde_json::Value {
        serde_json::json!({
            "images": [{"id": 0, "file_name": "a.jpg", "width": 20, "height": 10}],
            "annotations": [{"id": 7, "image_id": 0, "category_id": 3, "segmentation": seg, "iscrowd": 1}],
            "categories": [{"id": 3, "name": cat}]
        })
    }

    #[test]
    fn a_polygon_covers_the_pixels_whose_squares_it_encloses() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), file(serde_json::json!([[2, 1, 6, 1, 6, 4, 2, 4]]), "Sneaker"));
        let r = read(&p, &["sneaker", "women"], &[]).unwrap();
        let m = r.labelled[0].region.raster(20, 10, 1.0, [0.0, 0.0]);
        // [2, 6) x [1, 4): pixels 2..=5 by 1..=3.
        assert_eq!(m.area(), 12);
        assert!(m.get(2, 1) && m.get(5, 3) && !m.get(6, 3) && !m.get(1, 1) && !m.get(2, 4));
        // Twice the size: twice the extent on the new grid.
        assert_eq!(r.labelled[0].region.raster(40, 20, 2.0, [0.0, 0.0]).area(), 48);
    }

    #[test]
    fn uncompressed_and_compressed_rle_read_alike() {
        let dir = tempfile::tempdir().unwrap();
        let mut mask = Mask::new(20, 10);
        for y in 2..7 {
            for x in 3..9 {
                mask.set(x, y, true);
            }
        }
        let runs = crate::rle::runs(&mask);
        let a = write(dir.path(), file(serde_json::json!({"size": [10, 20], "counts": runs}), "women"));
        let ra = read(&a, &["sneaker", "women"], &[]).unwrap();
        let b = write(
            dir.path(),
            file(serde_json::json!({"size": [10, 20], "counts": crate::rle::encode(&mask)}), "women"),
        );
        let rb = read(&b, &["sneaker", "women"], &[]).unwrap();
        assert_eq!(ra.labelled[0].region, Region::Mask(mask.clone()));
        assert_eq!(rb.labelled[0].region, Region::Mask(mask));
        assert_eq!(ra.labelled[0].class, 1);
    }

    #[test]
    fn bad_annotations_are_refused_by_file_and_id() {
        let dir = tempfile::tempdir().unwrap();
        let classes = ["sneaker", "women"];
        let cases = [
            (
                file(serde_json::json!([[2, 1, 26, 1, 6, 4]]), "sneaker"),
                "annotation 7 (image 0, a.jpg): polygon 0: vertex (26, 1) outside the 20x10 image",
            ),
            (file(serde_json::json!([[2, 1, 2, 1, 2, 1]]), "sneaker"), "annotation 7 (image 0, a.jpg): an empty mask"),
            (
                file(serde_json::json!([[2, 1, 6, 1, 6, 4]]), "boot"),
                "annotation 7 (image 0, a.jpg): unknown category \"boot\"",
            ),
            (file(serde_json::json!({"size": [10, 21], "counts": [210]}), "women"), "RLE size"),
        ];
        for (v, want) in cases {
            let p = write(dir.path(), v);
            let e = read(&p, &classes, &[]).unwrap_err().to_string();
            assert!(e.contains("ann.json") && e.contains(want), "{e}");
        }
        // A rename maps the unknown name to a class.
        let p = write(dir.path(), file(serde_json::json!([[2, 1, 6, 1, 6, 4]]), "boot"));
        let r = read(&p, &classes, &[("Boot".into(), "Women".into())]).unwrap();
        assert_eq!(r.labelled[0].class, 1);
    }

    #[test]
    fn derived_keypoints_are_the_centroid_and_the_wider_end() {
        // A wedge: wide on the right (the toe), narrow on the left.
        let poly: Vec<Point> =
            [(10.0, 48.0), (90.0, 30.0), (90.0, 70.0), (10.0, 52.0)].iter().map(|&(x, y)| Point::new(x, y)).collect();
        let m = geom::raster::fill_polygon(&poly, 100, 100);
        let [c, tip] = derive_keypoints(&m).unwrap();
        assert!((c.y - 50.0).abs() < 0.5 && c.x > 55.0, "{c:?}");
        assert!((tip.x - 89.5).abs() < 1.0 && (tip.y - c.y).abs() < 1.0, "{tip:?}");
    }

    #[test]
    fn named_keypoints_are_read_by_name() {
        let names = vec!["tip".to_string(), "center".to_string()];
        let k = keypoints(&[1.0, 2.0, 2.0, 3.0, 4.0, 2.0], &names).unwrap();
        assert_eq!(k, [Point::new(3.0, 4.0), Point::new(1.0, 2.0)]);
        assert!(keypoints(&[1.0, 2.0, 0.0, 3.0, 4.0, 2.0], &[]).is_none(), "an unlabelled keypoint");
        assert!(keypoints(&[], &[]).is_none());
    }
}
