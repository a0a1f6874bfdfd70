//! The learner host's side of a run with actor hosts (`armrl train … --listen`): the
//! Zenoh router with the run's credentials and the gateway that serves the run to the
//! hosts that join (their steps into replay, weights and replay's status back). What it
//! hears of the hosts goes into the log, the progress line and `summary.json`.

use super::Run;
use crate::config::Experiment;
use armrl_gateway::{Endpoint, LearnerLink, RunFacts, RunOffer};
use std::time::Duration;

/// A run being served to actor hosts.
pub(super) struct Serving {
    link: LearnerLink,
    endpoint: Endpoint,
}

impl Serving {
    /// Listens on `endpoint` for hosts presenting `secret` and serves `run` to them; why
    /// not, if it cannot.
    pub(super) fn start(
        listen: &super::Listen,
        exp: &Experiment,
        run: &Run,
    ) -> Result<Self, String> {
        let (endpoint, secret) = (&listen.endpoint, &listen.secret);
        let session = armrl_gateway::session::listen_with(endpoint, secret, listen.tls.as_ref())
            .map_err(|e| e.to_string())?;
        // The learner host's log names every host Zenoh turns away for its credentials.
        let _ = armrl_gateway::refusals::install(|m| armrl_proto::log_line!("\narmrl: {m}"));
        let experiment_yaml = std::fs::read_to_string(run.dir.config())
            .map_err(|e| format!("cannot read {}: {e}", run.dir.config().display()))?;
        let offer = RunOffer {
            run_id: run.info.run_id.clone(),
            experiment_yaml,
            context: serde_json::to_value(&run.info).map_err(|e| e.to_string())?,
            first_actor_id: 0,
            actors: 0,
        };
        let facts = RunFacts {
            run_id: run.info.run_id.clone(),
            services: run.info.run_id.clone(),
            shape: run.ctx.shape,
            frame_bytes: run.ctx.spec.frame.bytes(),
        };
        let link = LearnerLink::start(
            session,
            facts,
            offer,
            exp.actors.count as u32,
            run.dir.path().join("roles"),
        )
        .map_err(|e| e.to_string())?;
        armrl_proto::log_line!(
            "armrl: serving the run to actor hosts at {endpoint}: on each, `armrl join {scheme}/<this host>:{} {certs}--secret-file FILE --actors N`",
            endpoint.port(),
            scheme = match endpoint.scheme() {
                armrl_gateway::Scheme::Quic => "quic",
                armrl_gateway::Scheme::Tcp => "tcp",
            },
            certs = match endpoint.scheme() {
                armrl_gateway::Scheme::Quic => "--certs DIR ",
                armrl_gateway::Scheme::Tcp => "",
            },
        );
        Ok(Self {
            link,
            endpoint: endpoint.clone(),
        })
    }

    /// What happened since the last call, a sentence each.
    pub(super) fn notices(&self) -> Vec<String> {
        self.link.take_notices()
    }

    /// The gateway's failure, if it failed.
    pub(super) fn failure(&mut self) -> Option<String> {
        self.link.failure()
    }

    /// The progress line's part for the hosts.
    pub(super) fn progress(&self) -> String {
        let hosts = self.link.hosts();
        let connected: Vec<&str> = hosts
            .iter()
            .filter(|h| h.connected && !h.left && h.expelled.is_none())
            .map(|h| h.name.as_str())
            .collect();
        let alive = self.link.actors_alive(Duration::from_secs(2));
        format!(
            " | hosts {}{} ({alive} remote actors)",
            connected.len(),
            names_within(&connected, 60)
        )
    }

    /// Asks every actor host to stop its actors.
    pub(super) fn stop_remote_actors(&self) {
        self.link.stop_remote_actors();
    }

    /// Hosts still connected that have not said goodbye.
    pub(super) fn hosts_staying(&self) -> usize {
        self.link.hosts_staying()
    }

    /// Every actor id of a host that came (one given ids that failed before its link was up
    /// ran no actor).
    pub(super) fn actor_ids(&self) -> Vec<usize> {
        self.link
            .hosts()
            .iter()
            .filter(|h| h.came)
            .flat_map(|h| h.first_actor_id..h.first_actor_id + h.actors)
            .map(|id| id as usize)
            .collect()
    }

    /// Closes the link; what `summary.json` says of the hosts.
    pub(super) fn close(self) -> serde_json::Value {
        let hosts: Vec<serde_json::Value> = self
            .link
            .hosts()
            .iter()
            .filter(|h| h.came)
            .map(|h| {
                serde_json::json!({
                    "name": h.name,
                    "first_actor_id": h.first_actor_id,
                    "actors": h.actors,
                    "said_goodbye": h.left,
                    "disconnected_for": h.expelled,
                })
            })
            .collect();
        let c = self.link.close();
        serde_json::json!({
            "endpoint": self.endpoint.to_string(),
            "hosts": hosts,
            "steps_in": c.steps_in,
            "repeats_skipped": c.repeats_skipped,
            "batches_out_of_order": c.batches_out_of_order,
            "messages_refused": c.messages_refused,
            "hosts_disconnected": c.hosts_expelled,
            "weights_sent": c.weights_sent,
            "frames_dropped": c.frames_dropped,
        })
    }
}

/// Puts each host's steps in replay (`steps_inserted`, from `replay`'s summary, over its
/// actor ids) beside it in `hosts` (what [`Serving::close`] said).
pub(super) fn count_inserted(hosts: &mut serde_json::Value, replay: &serde_json::Value) {
    let per_actor = replay["inserts_per_actor"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let Some(list) = hosts["hosts"].as_array_mut() else {
        return;
    };
    for h in list {
        let first = h["first_actor_id"].as_u64().unwrap_or(0) as usize;
        let n = h["actors"].as_u64().unwrap_or(0) as usize;
        let inserted: u64 = per_actor
            .iter()
            .skip(first)
            .take(n)
            .filter_map(serde_json::Value::as_u64)
            .sum();
        h["steps_inserted"] = inserted.into();
    }
}

/// `: a b c` of the connected hosts' `names`, as many as fit in `budget` characters, then
/// `+N` for the rest; empty without any.
fn names_within(names: &[&str], budget: usize) -> String {
    let mut out = String::new();
    for (i, n) in names.iter().enumerate() {
        if out.len() + n.len() + 1 > budget {
            out.push_str(&format!(" +{}", names.len() - i));
            break;
        }
        out.push(' ');
        out.push_str(n);
    }
    if out.is_empty() {
        out
    } else {
        format!(":{out}")
    }
}

#[cfg(test)]
mod tests {
    use super::names_within;

    #[test]
    fn the_progress_line_names_the_hosts_that_fit() {
        assert_eq!(names_within(&[], 60), "");
        assert_eq!(names_within(&["a1", "b2"], 60), ": a1 b2");
        assert_eq!(
            names_within(&["host1", "host2", "host3"], 12),
            ": host1 host2 +1"
        );
    }
}
