//! Pixel-space geometry of the sole deburring toolchain, free of any learning framework.
//!
//! Conventions (`DESIGN.md`, "Frames and units"): pixels are `(u, v)` with `u` to the
//! right and `v` down, and the origin at the centre of the top-left pixel, so pixel
//! `(x, y)` covers the square `[x - 0.5, x + 0.5) x [y - 0.5, y + 0.5)`. Because `v`
//! points down, a polygon that runs clockwise on screen has a *positive* shoelace area.
//! Lengths on the working plane are millimetres.
//!
//! The crate is used by the synthetic data generator and by the planner: masks and
//! their rasterisation ([`raster`]), outer contours ([`contour`]), polygon measures
//! ([`polygon`]), minimum-area rectangles ([`rect`]), similarity transforms
//! ([`transform`]), distances to polylines ([`distance`]), thresholds ([`threshold`]), the
//! watershed edge refinement of a thresholded mask ([`watershed`]) and the pinhole camera
//! over the working plane ([`camera`]); for the tool, its geometry and the refinements of
//! its pose on a frame ([`tool`]) and PnP ([`pnp`]).

pub mod camera;
pub mod colour_band;
pub mod contour;
pub mod distance;
pub mod error;
pub mod frames;
pub mod integral;
pub mod lens;
pub mod mask;
pub mod median;
pub mod morph;
pub mod pnp;
pub mod polygon;
pub mod quality;
pub mod raster;
pub mod rect;
pub mod shadow;
pub mod threshold;
pub mod tool;
pub mod transform;
pub mod types;
pub mod watershed;

pub use camera::Camera;
pub use error::GeomError;
pub use mask::Mask;
pub use rect::RotatedRect;
pub use transform::Similarity;
pub use types::{Point, Real, Vector};
