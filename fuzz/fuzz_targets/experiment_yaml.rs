//! The experiment-file loader on arbitrary text: it must accept or refuse with an error,
//! never panic. Seeds: `cargo +nightly fuzz run experiment_yaml ../deploy/experiments`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = armrl_run::config::Experiment::from_text(text, std::path::Path::new("fuzz.yaml"));
    }
});
