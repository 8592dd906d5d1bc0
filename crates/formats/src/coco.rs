//! COCO instance and keypoint annotations, as pycocotools and Detectron2's
//! `register_coco_instances` read them (`DESIGN.md`: one annotation per image, the
//! visible sole as compressed RLE, keypoints `center` and `tip`).

use serde::{Deserialize, Serialize};

/// A whole COCO file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Coco {
    /// Dataset description.
    pub info: Info,
    /// Always empty; pycocotools expects the key.
    #[serde(default)]
    pub licenses: Vec<serde_json::Value>,
    /// Images, sorted by id.
    pub images: Vec<ImageEntry>,
    /// Annotations, sorted by id.
    pub annotations: Vec<Annotation>,
    /// Sole classes.
    pub categories: Vec<Category>,
}

/// The `info` block.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// What made the file.
    pub description: String,
    /// Generator version (no time stamp: the same seed gives the same bytes).
    pub version: String,
}

/// One image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageEntry {
    /// Image id, from 1.
    pub id: u64,
    /// File name relative to the split's image folder (`images/<split>/`).
    pub file_name: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

/// A compressed RLE segmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rle {
    /// `[height, width]`.
    pub size: [u32; 2],
    /// pycocotools' compressed string.
    pub counts: String,
}

/// One annotation: an instance with its mask and two keypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Annotation {
    /// Annotation id, from 1.
    pub id: u64,
    /// The image it belongs to.
    pub image_id: u64,
    /// Its category.
    pub category_id: u32,
    /// The visible instance mask.
    pub segmentation: Rle,
    /// Foreground pixel count of the mask.
    pub area: f64,
    /// `[x, y, w, h]` of the mask's pixels, as pycocotools' `toBbox`.
    pub bbox: [f64; 4],
    /// Always 0.
    pub iscrowd: u8,
    /// `[u1, v1, vis1, u2, v2, vis2]`.
    pub keypoints: Vec<f64>,
    /// Labelled keypoints.
    pub num_keypoints: u32,
}

/// A category with its keypoint names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Category {
    /// Category id, from 1.
    pub id: u32,
    /// The sole class.
    pub name: String,
    /// Always `sole`.
    pub supercategory: String,
    /// `["center", "tip"]`.
    pub keypoints: Vec<String>,
    /// `[[1, 2]]`.
    pub skeleton: Vec<[u32; 2]>,
}

impl Category {
    /// A sole category with the toolchain's two keypoints.
    pub fn sole(id: u32, name: &str) -> Self {
        Self {
            id,
            name: name.to_owned(),
            supercategory: "sole".into(),
            keypoints: vec!["center".into(), "tip".into()],
            skeleton: vec![[1, 2]],
        }
    }
}

/// pycocotools' `toBbox` for a mask: `[x_min, y_min, w, h]` with inclusive extents,
/// zeros for an empty mask.
pub fn mask_bbox(mask: &geom::Mask) -> [f64; 4] {
    mask.bounds().map_or([0.0; 4], |[x0, y0, x1, y1]| {
        [f64::from(x0), f64::from(y0), f64::from(x1 - x0 + 1), f64::from(y1 - y0 + 1)]
    })
}
