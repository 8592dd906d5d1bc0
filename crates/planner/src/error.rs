//! The planner's error type.

use thiserror::Error;

/// Why a plan cannot be made from an input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlanError {
    /// The photo is nearly one grey level (black, white or a covered lens): there is
    /// nothing to segment.
    #[error(
        "the photo is blank: 98 % of its pixels lie within grey levels {lo}-{hi}; check the exposure, the light and the lens"
    )]
    Blank {
        /// The 1st percentile of the grey levels.
        lo: u8,
        /// The 99th.
        hi: u8,
    },
    /// The photo's size is not the camera's.
    #[error("the photo is {width}x{height} but the camera is {camera_width}x{camera_height}")]
    ImageSize {
        /// The photo's width.
        width: u32,
        /// Its height.
        height: u32,
        /// The camera's width.
        camera_width: u32,
        /// Its height.
        camera_height: u32,
    },
    /// Segmentation found no sole-sized region.
    #[error("no sole found in the image (largest region {0} px)")]
    NoSole(u64),
    /// Two or more sole-sized regions.
    #[error("{0} separate soles found; the planner takes one sole a photo")]
    SeveralSoles(usize),
    /// The sole touches the image border, so part of it is missing.
    #[error("the sole touches the image border: part of it is outside the photo")]
    CutByBorder,
    /// A template photo gave no usable outline.
    #[error("template {class:?}: {msg}")]
    BadTemplate {
        /// The class.
        class: String,
        /// What is wrong.
        msg: String,
    },
    /// The best template fits the sole too poorly to plan from: the sole is of a type
    /// the templates do not hold, or the mask is not a sole.
    #[error(
        "no template fits the sole: the best, {class:?}, overlaps it at IoU {iou:.3} (at least {min} needed); add its type with `toolchain add-template`"
    )]
    NoMatch {
        /// The best template's class.
        class: String,
        /// Its IoU with the mask.
        iou: f64,
        /// The least IoU accepted.
        min: f64,
    },
    /// No template to match against.
    #[error("no templates to match against")]
    NoTemplates,
    /// A file could not be read (the message names it).
    #[error("{0}")]
    File(String),
    /// A geometric step failed on degenerate input.
    #[error("geometry: {0}")]
    Geometry(#[from] geom::GeomError),
}
