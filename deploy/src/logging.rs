//! The roles' logs: each role process (replay, learner, recorder, actor) writes its lines to
//! its standard error, which the supervisor keeps as `logs/<role>.log`, through one
//! `tracing` subscriber: a UTC time stamp, the level and the module that spoke, then the
//! line. `RUST_LOG` filters them as everywhere in Rust (`RUST_LOG=debug`,
//! `RUST_LOG=armrl_learner=debug,info`); without it, what the roles always said is kept
//! (level info and above). The supervisor's own lines (the user's terminal) stay plain.

use tracing_subscriber::EnvFilter;

/// Installs the role's subscriber. A `RUST_LOG` that does not parse is said on standard error
/// and the default (info) used.
pub fn init_role() {
    let filter = match std::env::var("RUST_LOG") {
        Ok(spec) => EnvFilter::try_new(&spec).unwrap_or_else(|e| {
            armrl_proto::log_line!(
                "armrl: RUST_LOG={spec:?} is not a log filter ({e}); logging at info"
            );
            EnvFilter::new("info")
        }),
        Err(_) => EnvFilter::new("info"),
    };
    // A line that cannot be written (the log's disk is full) is lost, never fatal: the
    // subscriber would otherwise report it with eprintln!, which panics when standard error
    // fails too. A second subscriber (a role run inside a test harness that has one) is not
    // an error either.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .log_internal_errors(false)
        .try_init();
}

#[cfg(test)]
mod tests {
    use tracing_subscriber::EnvFilter;

    #[test]
    fn the_filters_a_user_writes_parse_and_bad_ones_are_told() {
        for spec in [
            "info",
            "debug",
            "armrl_learner=debug,info",
            "warn,armrl_replay=trace",
        ] {
            assert!(EnvFilter::try_new(spec).is_ok(), "{spec}");
        }
        assert!(EnvFilter::try_new("armrl_learner=loud").is_err());
    }
}
