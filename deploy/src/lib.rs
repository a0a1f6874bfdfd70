//! The library behind the `armrl` binary: the experiment file's parsing and validation,
//! for tools that read experiments without running them (the fuzz targets in `fuzz/`), and
//! the records a run leaves (`episodes.csv`, `learner.csv`, `summary.json`), for tools and
//! tests that read them.

pub mod config;
pub mod hosts;
pub mod records;
