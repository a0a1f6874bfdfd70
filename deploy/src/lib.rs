//! The library behind the `armrl` binary: the experiment file's parsing and validation,
//! for tools that read experiments without running them (the fuzz targets in `fuzz/`).

pub mod config;
