//! End-to-end tests over the `toolchain` binary, on small generated data.

// Helpers outside #[test] functions panic on failure too: that is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

/// `toolchain` with its arguments: a string is split at white space, a path is one
/// argument (`tc!("eval --metric segm-iou --data", &dir)`).
macro_rules! tc {
    ($($a:expr),* $(,)?) => {{
        let mut c = crate::util::toolchain();
        $(crate::util::Arg::add_to($a, &mut c);)*
        c
    }};
}

mod camera;
mod coco;
mod demos;
mod eval;
mod gen_occlusions;
mod gen_soles;
mod pix2pix;
mod pose;
mod render_tool;
mod samples;
mod tilt;
mod train;
mod util;
