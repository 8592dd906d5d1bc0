//! End-to-end tests over the `toolchain` binary, on small generated data.

mod gen_soles;
mod samples;
mod util;
