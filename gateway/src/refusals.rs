//! The learner host's side of a refused peer. Zenoh turns away a host whose credentials are
//! not in the secret file during its handshake and says so only in a debug-level trace
//! event of its transport (`UsrPwd extension - … Invalid user.` or `Invalid password.`);
//! [`install`] listens for exactly those events, so that the learner host can log the
//! refusal where its user looks, as the joining host reports it on its side.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Metadata, Subscriber};
use tracing_subscriber::layer::{Context, Layer, SubscriberExt};

/// Zenoh's transport crate, whose handshake reports the refusal.
const TARGET: &str = "zenoh_transport";

/// What Zenoh's user–password extension says when it refuses a peer.
const REFUSALS: [&str; 2] = ["Invalid user.", "Invalid password."];

type Report = Arc<dyn Fn(String) + Send + Sync>;

struct Refusals {
    report: Report,
    /// The last report and when: a joining host retries within one attempt, and each retry
    /// is refused again; the same sentence within [`QUIET`] is not repeated.
    last: Mutex<Option<(String, Instant)>>,
}

/// How long the same refusal is not reported again.
const QUIET: Duration = Duration::from_secs(5);

impl Refusals {
    fn interesting(meta: &Metadata<'_>) -> bool {
        meta.target().starts_with(TARGET) && *meta.level() <= Level::DEBUG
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
        if let Some(why) = REFUSALS.iter().find(|r| message.0.contains(*r)) {
            let why = why.trim_end_matches('.').to_lowercase();
            let sentence = format!(
                "refused a host that asked to join with credentials not in the secret file ({why})"
            );
            let mut last = self.last.lock().unwrap_or_else(|p| p.into_inner());
            let now = Instant::now();
            if let Some((said, at)) = last.as_ref()
                && *said == sentence
                && now.duration_since(*at) < QUIET
            {
                return;
            }
            *last = Some((sentence.clone(), now));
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
        last: Mutex::new(None),
    };
    tracing::subscriber::set_global_default(tracing_subscriber::registry().with(layer))
        .map_err(|e| format!("cannot listen for refused peers: {e}"))
}
