//! The library behind the `armrl` binary: the experiment file's parsing and validation,
//! for tools that read experiments without running them (the fuzz targets in `fuzz/`), and
//! the records a run leaves (`episodes.csv`, `learner.csv`, `summary.json`), for tools and
//! tests that read them; the run directory, the signal flag and the actor role, for the
//! Python package's actors (`python/`), which run the same actor role in a Python process.

pub mod acting;
pub mod config;
pub mod hosts;
pub mod policy;
pub mod records;
pub mod rundir;
pub mod signals;
