//! The lean planner of the sole deburring toolchain: from a top-view photo to the
//! ordered 6D tool poses that cut the burrs off (Sec. IV of the paper).
//!
//! [`segment`] (classic thresholds and the mask clean-up), [`template`] (eq. 1),
//! [`poa`] and [`matching`] (Alg. 1), [`burrs`] (XOR and the thickest-region filter),
//! [`nurbs`] (the degree-2 interpolating curve), [`path`] (Alg. 2, the contour order and
//! the local frames) and [`pipeline`], which runs them in order. No learning framework,
//! no autodiff.

pub mod bundled;
pub mod burrs;
pub mod checkpoints;
#[cfg(feature = "cli")]
pub mod cli;
pub mod config;
pub mod error;
pub mod lfd;
pub mod matching;
pub mod model;
pub mod nurbs;
pub mod path;
pub mod pipeline;
pub mod poa;
pub mod pose;
pub mod reconstruct;
pub mod segment;
pub mod template;

pub use error::PlanError;
