//! armrl's run library: what the CLI (`deploy/`), the Python package (`python/`), the tests
//! and the fuzz targets share of a run. The experiment file's parsing and validation
//! ([`config`]); the run directory and its facts ([`rundir`]); the records a run leaves,
//! `episodes.csv`, `learner.csv` and `summary.json` ([`records`]); the signal flag
//! ([`signals`]); the actor role as a process runs it ([`acting`]); a run's trained
//! policy loaded from a checkpoint ([`policy`]); and its curves as TensorBoard event files
//! ([`tensorboard`]).

pub mod acting;
pub mod config;
pub mod policy;
pub mod records;
pub mod rundir;
pub mod signals;
pub mod tensorboard;
