//! The crate's error type.

use thiserror::Error;

/// What can go wrong in geometry on user data.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeomError {
    /// A polygon needs at least three vertices; pass a closed outline.
    #[error("a polygon needs at least 3 vertices, got {0}")]
    TooFewVertices(usize),
    /// The polygon's area is zero (all vertices on a line): nothing to measure.
    #[error("the polygon is degenerate (zero area)")]
    Degenerate,
    /// The mask has no foreground pixel: there is no contour or centroid.
    #[error("the mask is empty")]
    EmptyMask,
    /// A buffer's length does not match width x height.
    #[error("buffer of {len} bytes does not match a {width}x{height} mask")]
    BadBuffer {
        /// Buffer length.
        len: usize,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
    },
    /// A transform is not invertible (zero scale, singular matrix).
    #[error("the transform is not invertible: {0}")]
    NotInvertible(&'static str),
    /// A camera parameter is unusable (non-positive focal length or distance).
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    /// A pixel does not map to the working plane (undistortion did not converge).
    #[error("pixel ({0}, {1}) cannot be mapped to the working plane")]
    Unprojectable(f64, f64),
}
