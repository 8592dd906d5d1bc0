//! Burn modules and their configs, backend-agnostic and free of training code: what the
//! planner loads for inference and the training crate optimises.

pub mod checkpoint;
pub mod cpu;
#[cfg(feature = "interop")]
pub mod interop;
pub mod pix2pix;
pub mod pose;
pub mod seg;
pub mod tilt;
