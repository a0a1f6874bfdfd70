//! The hand-over of a run to a joining actor host. The learner host answers queries on
//! [`HELLO_KEY`] with its protocol version, the run's id and what an actor host needs to
//! take part (the resolved experiment and the run context, opaque here); the joining host
//! sends its own protocol version with the query, and a host of another version is refused
//! on both sides, naming both versions.

use crate::session::Endpoint;
use armrl_proto::PROTOCOL_VERSION;
use serde::{Deserialize, Serialize};
use std::time::Duration;
use zenoh::Wait;

/// The key the learner host answers hellos on.
pub const HELLO_KEY: &str = "armrl/hello";

/// What a joining host asks with.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
struct Ask {
    protocol_version: u32,
    host: String,
    /// Actor processes the host will run.
    actors: u32,
}

/// What the learner host offers: the run, for actor hosts to join.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunOffer {
    /// The run's id (its iceoryx2 service names and Zenoh keys are made from it).
    pub run_id: String,
    /// The experiment, fully resolved, as the run directory's `config.yaml` has it.
    pub experiment_yaml: String,
    /// The run context actors start from (the learner host's own format).
    pub context: serde_json::Value,
    /// The first actor id given to the joining host: its actors are
    /// `first_actor_id .. first_actor_id + actors` (ids are never given twice in a run).
    pub first_actor_id: u32,
    /// Actor ids given.
    pub actors: u32,
}

/// The learner host's answer.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Hello {
    /// The learner host's protocol version.
    pub protocol_version: u32,
    /// The run.
    pub offer: RunOffer,
}

/// A hello that failed.
#[derive(Debug, thiserror::Error)]
pub enum HelloError {
    /// The two hosts run different protocol versions.
    #[error(
        "the learner host at {endpoint} speaks armrl protocol v{theirs} and this host v{ours}: install one armrl version on every host"
    )]
    OtherVersion {
        /// The learner host.
        endpoint: Endpoint,
        /// Its version.
        theirs: u32,
        /// Ours.
        ours: u32,
    },
    /// The learner host will not take this host (the run has no actor ids left).
    #[error("the learner host at {endpoint} turned this host away: {reason}")]
    Refused {
        /// The learner host.
        endpoint: Endpoint,
        /// Its reason.
        reason: String,
    },
    /// No answer in time: connected, but no run is offered.
    #[error(
        "the learner host at {endpoint} did not offer a run within {timeout:?}: is `armrl train … --listen` running there (and not just starting)?"
    )]
    NoAnswer {
        /// The learner host.
        endpoint: Endpoint,
        /// How long was waited.
        timeout: Duration,
    },
    /// The answer could not be read, or Zenoh failed.
    #[error("the hello with the learner host at {endpoint} failed: {reason}")]
    Broken {
        /// The learner host.
        endpoint: Endpoint,
        /// What happened.
        reason: String,
    },
}

/// The learner host's side: answers every hello on `session` until the returned
/// queryable is dropped. `offer(host, actors)` makes the offer for a host asking to run
/// `actors` actors (giving it its actor ids), or says why the host cannot join; `refused`
/// hears of every host turned away (for the learner host's log).
pub fn serve(
    session: &zenoh::Session,
    offer: impl Fn(&str, u32) -> Result<RunOffer, String> + Send + Sync + 'static,
    refused: impl Fn(String) + Send + Sync + 'static,
) -> zenoh::Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(HELLO_KEY)
        .callback(move |query| {
            let ask: Option<Ask> = query
                .payload()
                .and_then(|p| serde_json::from_slice(&p.to_bytes()).ok());
            let refuse = |reason: String| {
                refused(reason.clone());
                query
                    .reply_err(
                        serde_json::json!({ "protocol_version": PROTOCOL_VERSION, "refused": reason })
                            .to_string(),
                    )
                    .wait()
            };
            let result = match ask {
                Some(ask) if ask.protocol_version == PROTOCOL_VERSION => {
                    match offer(&ask.host, ask.actors) {
                        Ok(offer) => {
                            let hello = serde_json::to_vec(&Hello {
                                protocol_version: PROTOCOL_VERSION,
                                offer,
                            })
                            .expect("a hello serialises");
                            query.reply(HELLO_KEY, hello).wait()
                        }
                        Err(why) => refuse(format!("{} asked to join: {why}", ask.host)),
                    }
                }
                other => {
                    let (theirs, host) = other
                        .map(|a| (a.protocol_version.to_string(), a.host))
                        .unwrap_or_else(|| ("unknown".into(), "a host".into()));
                    let reason = format!(
                        "{host} asked to join speaking armrl protocol v{theirs}; this host speaks v{PROTOCOL_VERSION}: refused"
                    );
                    refused(reason);
                    query
                        .reply_err(
                            serde_json::json!({ "protocol_version": PROTOCOL_VERSION })
                                .to_string(),
                        )
                        .wait()
                }
            };
            // A querier that went away before the reply is no concern of the run's.
            drop(result);
        })
        .wait()
}

/// The joining host's side: asks the learner host at `endpoint` (through `session`) for
/// its run, for `actors` actors of this host named `host`.
pub fn ask(
    session: &zenoh::Session,
    endpoint: &Endpoint,
    host: &str,
    actors: u32,
    timeout: Duration,
) -> Result<Hello, HelloError> {
    ask_as(session, endpoint, host, actors, timeout, PROTOCOL_VERSION)
}

fn ask_as(
    session: &zenoh::Session,
    endpoint: &Endpoint,
    host: &str,
    actors: u32,
    timeout: Duration,
    ours: u32,
) -> Result<Hello, HelloError> {
    let broken = |reason: String| HelloError::Broken {
        endpoint: endpoint.clone(),
        reason,
    };
    let ask = serde_json::to_vec(&Ask {
        protocol_version: ours,
        host: host.to_owned(),
        actors,
    })
    .expect("an ask serialises");
    // Asked again until the timeout: a learner host that has just opened its link may not
    // answer hellos yet.
    let deadline = std::time::Instant::now() + timeout;
    let reply = loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        let replies = session
            .get(HELLO_KEY)
            .payload(ask.clone())
            .timeout(left.max(Duration::from_millis(100)))
            .wait()
            .map_err(|e| broken(e.to_string()))?;
        if let Ok(reply) = replies.recv() {
            break reply;
        }
        if std::time::Instant::now() >= deadline {
            return Err(HelloError::NoAnswer {
                endpoint: endpoint.clone(),
                timeout,
            });
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    match reply.result() {
        Ok(sample) => {
            let hello: Hello = serde_json::from_slice(&sample.payload().to_bytes())
                .map_err(|e| broken(format!("its answer is not a hello: {e}")))?;
            if hello.protocol_version != ours {
                return Err(HelloError::OtherVersion {
                    endpoint: endpoint.clone(),
                    theirs: hello.protocol_version,
                    ours,
                });
            }
            Ok(hello)
        }
        Err(refusal) => {
            let answer = serde_json::from_slice::<serde_json::Value>(&refusal.payload().to_bytes())
                .unwrap_or_default();
            if let Some(reason) = answer["refused"].as_str() {
                return Err(HelloError::Refused {
                    endpoint: endpoint.clone(),
                    reason: reason.to_owned(),
                });
            }
            let theirs = answer["protocol_version"]
                .as_u64()
                .ok_or_else(|| broken("the learner host refused the hello".into()))?;
            Err(HelloError::OtherVersion {
                endpoint: endpoint.clone(),
                theirs: theirs as u32,
                ours,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::secret::Secret;
    use crate::session::{LinkError, connect, listen};
    use std::os::unix::fs::PermissionsExt;
    use std::sync::{Arc, Mutex};

    const WAIT: Duration = Duration::from_secs(5);
    const PASSWORD: &str = "lab:correct-horse-battery";

    /// A secret file of `contents` in a fresh directory.
    fn secret_file(name: &str, contents: &str) -> Secret {
        let dir = std::env::temp_dir().join(format!("armrl-hello-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.secret");
        std::fs::write(&path, contents).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        Secret::read(&path).unwrap()
    }

    /// A loopback endpoint on a port that was free a moment ago.
    fn loopback_endpoint() -> Endpoint {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        format!("tcp/127.0.0.1:{port}").parse().unwrap()
    }

    /// The run every test's learner host offers (ids from the serving closure's).
    fn offer() -> RunOffer {
        RunOffer {
            run_id: "20261216T180000Z-abcd".into(),
            experiment_yaml: "experiment: e\n".into(),
            context: serde_json::json!({ "obs_dim": 21 }),
            first_actor_id: 0,
            actors: 0,
        }
    }

    /// A learner host serving [`offer`] with ids 2 to 5 free (a host asking for more than
    /// are left is turned away), and the refusals it heard.
    struct Served {
        endpoint: Endpoint,
        refusals: Arc<Mutex<Vec<String>>>,
        _queryable: zenoh::query::Queryable<()>,
        _server: zenoh::Session,
    }

    /// [`Served`] on a fresh loopback port (another, if another process took the free
    /// port first), its secret file named after `test`.
    fn served(test: &str) -> Served {
        let secret = secret_file(&format!("{test}-server"), &format!("{PASSWORD}\n"));
        let (endpoint, server) = (0..5)
            .find_map(|_| {
                let endpoint = loopback_endpoint();
                listen(&endpoint, &secret).ok().map(|s| (endpoint, s))
            })
            .expect("a loopback port to listen on in five tries");
        let refusals = Arc::new(Mutex::new(Vec::new()));
        let log = refusals.clone();
        let next = Arc::new(Mutex::new(2u32));
        let base = offer();
        let queryable = serve(
            &server,
            move |_host, n| {
                let mut next = next.lock().unwrap();
                if *next + n > 6 {
                    return Err(format!("{n} actors asked, {} ids left", 6 - *next));
                }
                *next += n;
                Ok(RunOffer {
                    first_actor_id: *next - n,
                    actors: n,
                    ..base.clone()
                })
            },
            move |m| log.lock().unwrap().push(m),
        )
        .unwrap();
        Served {
            endpoint,
            refusals,
            _queryable: queryable,
            _server: server,
        }
    }

    /// A client of `s` with the right credentials.
    fn client_of(s: &Served, test: &str) -> zenoh::Session {
        connect(
            &s.endpoint,
            &secret_file(&format!("{test}-good"), PASSWORD),
            WAIT,
        )
        .unwrap()
    }

    #[test]
    fn a_host_with_the_secret_gets_the_run_and_the_next_ids() {
        let s = served("ids");
        let client = client_of(&s, "ids");
        let hello = ask(&client, &s.endpoint, "actor-host-1", 2, WAIT).unwrap();
        let given = RunOffer {
            first_actor_id: 2,
            actors: 2,
            ..offer()
        };
        assert_eq!(
            (hello.protocol_version, &hello.offer),
            (PROTOCOL_VERSION, &given)
        );
        // The next host gets the next ids.
        let next = ask(&client, &s.endpoint, "actor-host-2", 1, WAIT).unwrap();
        assert_eq!(next.offer.first_actor_id, 4);
        client.close().wait().unwrap();
    }

    #[test]
    fn a_host_asking_for_more_ids_than_are_left_is_told_why() {
        let s = served("left");
        let client = client_of(&s, "left");
        ask(&client, &s.endpoint, "actor-host-1", 3, WAIT).unwrap();
        let e = ask(&client, &s.endpoint, "actor-host-2", 2, WAIT).unwrap_err();
        assert!(
            matches!(e, HelloError::Refused { .. }) && e.to_string().contains("1 ids left"),
            "{e}"
        );
        client.close().wait().unwrap();
    }

    #[test]
    fn a_host_of_another_protocol_version_is_refused_on_both_sides() {
        let s = served("version");
        let client = client_of(&s, "version");
        let old = PROTOCOL_VERSION + 1;
        let e = ask_as(&client, &s.endpoint, "old-host", 1, WAIT, old).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, HelloError::OtherVersion { theirs, ours, .. } if theirs == PROTOCOL_VERSION && ours == old),
            "{text}"
        );
        let seen = s.refusals.lock().unwrap().clone();
        assert!(
            seen.len() == 1 && seen[0].contains("old-host") && seen[0].contains(&format!("v{old}")),
            "{seen:?}"
        );
        client.close().wait().unwrap();
    }

    /// The only test of this crate that installs a global tracing subscriber: Zenoh reports
    /// a refused peer from its own threads, which a thread's default would not hear.
    #[test]
    fn a_wrong_password_or_an_unknown_user_is_refused_naming_the_secret_file() {
        let s = served("credentials");
        let turned_away = Arc::new(Mutex::new(Vec::new()));
        let log = turned_away.clone();
        crate::refusals::install(move |m| log.lock().unwrap().push(m)).unwrap();
        for (name, contents) in [
            ("password", "lab:wrong-password"),
            ("user", "intruder:correct-horse-battery"),
        ] {
            let bad = secret_file(name, contents);
            // Told after a few attempts, not after the whole patience.
            let started = std::time::Instant::now();
            let e = connect(&s.endpoint, &bad, Duration::from_secs(60)).unwrap_err();
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "{:?}",
                started.elapsed()
            );
            assert!(
                matches!(e, LinkError::Refused { .. })
                    && e.to_string().contains(&bad.path.display().to_string()),
                "{name}: {e}"
            );
        }
        // The learner host hears of each: one sentence per refused host, or two if its
        // attempts spread past the 5 s in which a repeat is not said again.
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        // (This crate's QUIC test, running beside it, has its certificate refusals said too.)
        let heard = loop {
            let heard: Vec<String> = (turned_away.lock().unwrap().iter())
                .filter(|m| m.contains("credentials"))
                .cloned()
                .collect();
            let both = heard.iter().any(|m| m.contains("invalid password"))
                && heard.iter().any(|m| m.contains("invalid user"));
            if both || std::time::Instant::now() > deadline {
                break heard;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(
            (2..=4).contains(&heard.len())
                && heard.iter().any(|m| m.contains("invalid password"))
                && heard.iter().any(|m| m.contains("invalid user")),
            "{heard:?}"
        );
    }

    #[test]
    fn with_nothing_listening_a_host_tries_for_its_patience_then_says_how_to_start_one() {
        // A port no test listens on (another test's server could take one just closed).
        let endpoint = loopback_endpoint();
        let secret = secret_file("nothing", PASSWORD);
        let started = std::time::Instant::now();
        let e = connect(&endpoint, &secret, Duration::from_secs(1)).unwrap_err();
        assert!(
            started.elapsed() >= Duration::from_millis(900),
            "{:?}",
            started.elapsed()
        );
        assert!(
            matches!(e, LinkError::NotListening { .. }) && e.to_string().contains("--listen"),
            "{e}"
        );
    }
}
