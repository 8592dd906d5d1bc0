//! The per-image truth of `gen-soles` (`truth/<split>/<id>.json`): everything the COCO
//! file does not carry, in pixels and base-frame millimetres.

use serde::{Deserialize, Serialize};

/// Lighting condition of an image (the paper's Table II).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Lighting {
    /// As photographed.
    Standard,
    /// Over-exposed.
    Brighter,
    /// Under-exposed.
    Darker,
}

impl Lighting {
    /// All three, in file order.
    pub const ALL: [Lighting; 3] = [Lighting::Standard, Lighting::Brighter, Lighting::Darker];

    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Standard => "standard",
            Self::Brighter => "brighter",
            Self::Darker => "darker",
        }
    }
}

/// Which foot the sole is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The class outline as designed.
    Right,
    /// Its mirror image.
    Left,
}

/// The similarity that places the class's canonical outline (mm, centroid at the
/// origin, toe along +x, right foot) in the image: `p_px = scale R(rotation) M p + t`,
/// with `M` the mirror `y -> -y` for a left sole. Exact for a camera without
/// distortion (the generator's default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolePose {
    /// Pixels per canonical millimetre (size scale times the camera's px/mm).
    pub scale_px_per_mm: f64,
    /// Size scale of this sole relative to its class's nominal length.
    pub size_scale: f64,
    /// Heel-to-toe length of this sole, mm.
    pub length_mm: f64,
    /// Rotation, degrees, clockwise on screen.
    pub rotation_deg: f64,
    /// Where the canonical origin (the sole's centroid) lands, pixels.
    pub translation_px: [f64; 2],
    /// Whether `M` is applied (left sole).
    pub mirrored: bool,
}

/// The two keypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Keypoints {
    /// KP1: the nominal sole's centroid.
    pub center_px: [f64; 2],
    /// KP2: the toe end of the sole's long axis, on the nominal outline.
    pub tip_px: [f64; 2],
}

/// One burr.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BurrTruth {
    /// Index within the scene.
    pub id: u32,
    /// Largest height above the nominal outline, mm.
    pub height_mm: f64,
    /// Length along the nominal outline, mm.
    pub length_mm: f64,
    /// The burr's region: a closed polygon, pixels (outer edge, then the nominal
    /// outline back).
    pub region_px: Vec<[f64; 2]>,
    /// The nominal outline under the burr, the path the cutter must follow, clockwise
    /// on screen, pixels.
    pub path_px: Vec<[f64; 2]>,
    /// The same path in the robot base frame, mm.
    pub path_mm: Vec<[f64; 3]>,
}

/// One clamp (a ring with a screw head), occluding a disc.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClampTruth {
    /// Disc centre, pixels.
    pub center_px: [f64; 2],
    /// Disc radius, pixels.
    pub r_px: f64,
}

/// Pixel counts of the three masks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Areas {
    /// The visible sole (COCO annotation).
    pub visible_px: u64,
    /// The full sole with burrs (`masks/<split>/<id>_full.png`).
    pub full_px: u64,
    /// The nominal outline, rasterised.
    pub nominal_px: u64,
}

/// The truth of one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Format version.
    pub version: u32,
    /// COCO image id.
    pub image_id: u64,
    /// Scene index (test scenes have three images).
    pub scene: u64,
    /// `train`, `val` or `test`.
    pub split: String,
    /// Image file, relative to the dataset folder.
    pub file: String,
    /// Full mask file, relative to the dataset folder.
    pub full_mask: String,
    /// Sole class.
    pub class: String,
    /// COCO category id of the class.
    pub category_id: u32,
    /// Lighting condition.
    pub lighting: Lighting,
    /// Left or right sole.
    pub side: Side,
    /// Canonical outline to image.
    pub pose: SolePose,
    /// KP1 and KP2.
    pub keypoints: Keypoints,
    /// The nominal (burr-free) outline, clockwise on screen, pixels.
    pub nominal: Vec<[f64; 2]>,
    /// Burrs, none to four.
    pub burrs: Vec<BurrTruth>,
    /// Clamps, `[]` when none.
    pub clamps: Vec<ClampTruth>,
    /// Mask sizes.
    pub areas: Areas,
}
