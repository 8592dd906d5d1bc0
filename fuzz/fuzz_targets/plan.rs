//! `cargo +nightly fuzz run plan`: the bytes as a photo (the decoders `plan` uses) and
//! as a small scene for the classic planner ([`exercise`]).
#![no_main]

include!("../exercise.rs");

libfuzzer_sys::fuzz_target!(|data: &[u8]| exercise(data));
