//! The deburring tool's geometry in its model frame (mm, `z` along the tool from the
//! handle's end), shared by the renderer (`synth::tool`) and the pose chain
//! (`models::pose`), and the refinements of a tool pose on a frame: the silhouette of its
//! handle and shaft, a body of revolution ([`silhouette`]), and the hook that gives the
//! roll about that body's axis ([`roll`]).

pub mod roll;
pub mod silhouette;

/// The lathe profile `(z, r)` of the handle and the shaft, from the handle's rounded end
/// to where the shaft meets the blade: the handle up to [`SHAFT_FROM`], then the shaft.
pub const PROFILE: [(f64, f64); 13] = [
    (0.5, 5.0),
    (2.0, 9.0),
    (5.0, 11.0),
    (30.0, 12.5),
    (60.0, 13.0),
    (85.0, 11.5),
    (96.0, 8.0),
    (100.0, 5.0),
    (100.5, 2.4),
    (120.0, 2.2),
    (134.0, 2.0),
    (137.0, 1.6),
    (138.0, 1.2),
];

/// The index in [`PROFILE`] of the shaft's first point.
pub const SHAFT_FROM: usize = 8;
