//! One file per command: its arguments (clap) and the glue that calls the library.

pub mod eval;
pub mod map;
pub mod models;
pub mod progress;
pub mod project;
pub mod serve;
pub mod simulate;
pub mod source;
pub mod truth;
pub mod weather;
