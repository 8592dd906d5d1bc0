//! The files the toolchain exchanges, one reader and one writer each (`DESIGN.md`,
//! "Files on disk"): atomic writes ([`io`]), PNG images and masks ([`image`]),
//! `camera.json` ([`camera`]), COCO with compressed RLE ([`coco`], [`rle`]) and the
//! per-image truth of `gen-soles` ([`truth`]).

pub mod bop;
pub mod calibration;
pub mod camera;
pub mod coco;
pub mod coco_in;
pub mod error;
pub mod image;
pub mod io;
pub mod plan;
pub mod rle;
pub mod truth;

pub use error::FormatError;
