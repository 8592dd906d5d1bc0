//! Procedural synthetic data for the sole deburring toolchain.
//!
//! The paper's 71 photographs are private, so this world is the benchmark: top-view
//! scenes of soles of several classes, sizes and sides, with moulding burrs on their
//! lateral edges, clamp rings with screws, four kinds of working plane, a point light
//! with a soft shadow, sensor noise, and three lighting conditions (`toolchain
//! gen-soles`, [`soles`]). Item *i* of a dataset is a pure function of `(seed, i)`.

pub mod classes;
pub mod demos;
pub mod error;
pub mod noise;
pub mod occlusions;
mod output;
pub mod render;
pub mod render_tool;
pub mod scene;
pub mod soles;
pub mod tool;
pub mod world;

pub use error::SynthError;
