//! The robot loader on arbitrary text: a URDF that does not parse, or has no path from
//! its base to the end-effector, is an error, never a panic. Seeds:
//! `cargo +nightly fuzz run urdf ../actor/assets`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        for ee in ["panda_tcp", "stick"] {
            let _ = armrl_actor::robot::RobotModel::from_str(
                text,
                "fuzz.urdf",
                std::path::Path::new("."),
                ee,
            );
        }
    }
});
