//! The learner host's side of a refused peer. Zenoh turns away a host whose credentials are
//! not in the secret file during its handshake and says so only in a debug-level trace
//! event of its transport (`UsrPwd extension - … Invalid user.` or `Invalid password.`);
//! On a QUIC endpoint a host without a certificate of the run's authority is turned away
//! earlier, in the TLS handshake, which Zenoh's QUIC link reports as a warning of its own
//! (`QUIC acceptor failed: … invalid peer certificate: UnknownIssuer`, or `peer sent no
//! certificates`). [`install`] listens for exactly those events, so that the learner host
//! can log the refusal where its user looks, as the joining host reports it on its side —
//! the same sentence at most once per [`QUIET`], however many attempts a host (or a flood)
//! makes. Armrl's patched QUIC acceptor (vendor/zenoh-link-commons) names the peer's
//! address in each warning and also reports handshakes never finished: each sentence names
//! the source, so a refusal is said once per source per [`QUIET`].

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Metadata, Subscriber};
use tracing_subscriber::layer::{Context, Layer, SubscriberExt};

/// Zenoh's transport crate, whose handshake reports the refusal.
const TARGET: &str = "zenoh_transport";

/// Zenoh's QUIC link, whose acceptor reports a failed TLS handshake.
const QUIC_TARGET: &str = "zenoh_link_commons::quic";

/// What Zenoh's user–password extension says when it refuses a peer.
const REFUSALS: [&str; 2] = ["Invalid user.", "Invalid password."];

/// What the QUIC acceptor's warning says of a certificate it refused, and the sentence
/// for it.
const TLS_REFUSALS: [(&str, &str); 5] = [
    (
        "UnknownIssuer",
        "whose certificate is not of this run's authority (its --certs are another run's)",
    ),
    ("peer sent no certificates", "that presented no certificate"),
    (
        "invalid peer certificate",
        "whose certificate is not valid here (expired, or not for joining)",
    ),
    (
        "did not finish within",
        "that began a QUIC handshake and did not finish it (a truncated handshake, a replayed capture, or a link too lossy)",
    ),
    (
        "handshakes under way",
        "while too many handshakes were under way (a flood of connection attempts)",
    ),
];

type Report = Arc<dyn Fn(String) + Send + Sync>;

struct Refusals {
    report: Report,
    /// When each sentence was last reported: a joining host retries within one attempt,
    /// and each retry is refused again; the same sentence within [`QUIET`] is not repeated,
    /// however the refusals of different kinds interleave.
    last: Mutex<std::collections::HashMap<String, Instant>>,
}

/// How long the same refusal is not reported again.
const QUIET: Duration = Duration::from_secs(5);

impl Refusals {
    fn interesting(meta: &Metadata<'_>) -> bool {
        (meta.target().starts_with(TARGET) && *meta.level() <= Level::DEBUG)
            || (meta.target().starts_with(QUIC_TARGET) && *meta.level() <= Level::WARN)
    }

    /// The sentence for a refusal `message` says, if it says one.
    fn sentence(message: &str) -> Option<String> {
        if let Some(why) = REFUSALS.iter().find(|r| message.contains(*r)) {
            let why = why.trim_end_matches('.').to_lowercase();
            return Some(format!(
                "refused a host that asked to join with credentials not in the secret file ({why})"
            ));
        }
        if !message.contains("QUIC acceptor failed") {
            return None;
        }
        // `(from 10.0.1.2:51234)`: the source is its address without the port.
        let source = message
            .rsplit_once("(from ")
            .and_then(|(_, a)| a.split(')').next())
            .and_then(|a| a.parse::<std::net::SocketAddr>().ok())
            .map(|a| format!(" at {}", a.ip()))
            .unwrap_or_default();
        let (_, why) = TLS_REFUSALS.iter().find(|(k, _)| message.contains(k))?;
        Some(format!("refused a host{source} {why}"))
    }
}

impl<S: Subscriber> Layer<S> for Refusals {
    fn enabled(&self, meta: &Metadata<'_>, _: Context<'_, S>) -> bool {
        Self::interesting(meta)
    }

    fn on_event(&self, event: &Event<'_>, _: Context<'_, S>) {
        if !Self::interesting(event.metadata()) {
            return;
        }
        let mut message = Message(String::new());
        event.record(&mut message);
        if let Some(sentence) = Self::sentence(&message.0) {
            let mut last = self.last.lock().unwrap_or_else(|p| p.into_inner());
            let now = Instant::now();
            if last
                .get(&sentence)
                .is_some_and(|at| now.duration_since(*at) < QUIET)
            {
                return;
            }
            last.insert(sentence.clone(), now);
            drop(last);
            (self.report)(sentence);
        }
    }
}

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

/// Installs, as this process's tracing subscriber, a listener that calls `report` with a
/// sentence for every peer Zenoh refuses for its credentials. Fails if the process already
/// has a subscriber.
pub fn install(report: impl Fn(String) + Send + Sync + 'static) -> Result<(), String> {
    let layer = Refusals {
        report: Arc::new(report),
        last: Mutex::new(Default::default()),
    };
    tracing::subscriber::set_global_default(tracing_subscriber::registry().with(layer))
        .map_err(|e| format!("cannot listen for refused peers: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_refusal_zenoh_reports_has_its_sentence() {
        let s = |m: &str| Refusals::sentence(m);
        assert!(
            s("UsrPwd extension - Rcv InitSyn. Invalid password.")
                .unwrap()
                .contains("(invalid password)")
        );
        let tls = "QUIC acceptor failed: TransportError(Error { code: Code::crypto(30), frame: None, reason: \"invalid peer certificate: UnknownIssuer\" }) at x.rs:686. Hint: increase the system open file limit.";
        assert!(s(tls).unwrap().contains("not of this run's authority"));
        let none = "QUIC acceptor failed: TransportError(Error { code: Code::crypto(74), frame: None, reason: \"peer sent no certificates\" })";
        assert!(s(none).unwrap().contains("no certificate"));
        let from = "QUIC acceptor failed: ConnectionError(TransportError(Error { code: Code::crypto(30), frame: None, reason: \"invalid peer certificate: UnknownIssuer\" })) (from 10.39.2.2:51234)";
        assert_eq!(
            s(from).unwrap(),
            "refused a host at 10.39.2.2 whose certificate is not of this run's authority (its --certs are another run's)"
        );
        let unfinished =
            "QUIC acceptor failed: the handshake did not finish within 10s (from [fd00::2]:4000)";
        assert!(
            s(unfinished)
                .unwrap()
                .starts_with("refused a host at fd00::2 that began a QUIC handshake")
        );
        assert_eq!(s("Accepted QUIC connection on 127.0.0.1:7447"), None);
        assert_eq!(s("QUIC acceptor failed: too many open files"), None);
    }
}
