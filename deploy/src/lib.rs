//! The library behind the `armrl` binary: the network-namespace harness the across-hosts
//! tests (`tests/tests/hosts.rs`) and `armrl bench hosts` share. What tools, tests and the
//! Python package share of a run is the run library, `armrl-run` (`run/`).

pub mod hosts;
