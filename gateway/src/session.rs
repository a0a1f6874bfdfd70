//! The two sides' Zenoh sessions. The learner host listens on one explicit TCP endpoint as
//! a Zenoh router that accepts only the users of its secret file; an actor host connects to
//! it as a client with the file's user and password. Multicast scouting and gossip are off
//! on both (they fail in containers and network namespaces, and would let actor hosts find
//! each other): every link is one the user named.

use crate::secret::Secret;
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;
use zenoh::Wait;

/// A Zenoh TCP endpoint, `tcp/HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    host: String,
    port: u16,
}

/// An endpoint that is not `tcp/HOST:PORT`.
#[derive(Debug, thiserror::Error)]
#[error(
    "{value:?} is not an endpoint: {problem}; write tcp/HOST:PORT, e.g. tcp/0.0.0.0:7447 to listen or tcp/learner.local:7447 to join"
)]
pub struct EndpointError {
    value: String,
    problem: &'static str,
}

impl std::str::FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(value: &str) -> Result<Self, Self::Err> {
        let err = |problem| EndpointError {
            value: value.to_owned(),
            problem,
        };
        let rest = value
            .strip_prefix("tcp/")
            .ok_or_else(|| err("only TCP is supported (tcp/…)"))?;
        let (host, port) = rest
            .rsplit_once(':')
            .ok_or_else(|| err("it has no :PORT"))?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() {
            return Err(err("it has no host"));
        }
        let port: u16 = port
            .parse()
            .map_err(|_| err("its port is not a number from 1 to 65535"))?;
        if port == 0 {
            return Err(err("its port is not a number from 1 to 65535"));
        }
        Ok(Self {
            host: host.to_owned(),
            port,
        })
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.host.contains(':') {
            write!(f, "tcp/[{}]:{}", self.host, self.port)
        } else {
            write!(f, "tcp/{}:{}", self.host, self.port)
        }
    }
}

impl Endpoint {
    /// The port.
    pub fn port(&self) -> u16 {
        self.port
    }
}

/// A session that could not be opened, and why as far as can be told.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// Zenoh refused its configuration (a bug of this crate, or an endpoint Zenoh rejects).
    #[error("cannot configure the Zenoh session ({key}): {reason}")]
    Config {
        /// The configuration key.
        key: &'static str,
        /// Zenoh's error.
        reason: String,
    },
    /// The learner host cannot listen on its endpoint.
    #[error("cannot listen on {endpoint}: {reason}")]
    Listen {
        /// The endpoint.
        endpoint: Endpoint,
        /// Zenoh's error.
        reason: String,
    },
    /// Nothing accepts TCP connections at the endpoint.
    #[error(
        "nothing listens at {endpoint} ({reason}): start `armrl train EXPERIMENT --listen {endpoint} --secret-file FILE` on the learner host, or check the host name, the port and the firewall"
    )]
    NotListening {
        /// The endpoint.
        endpoint: Endpoint,
        /// The system's error.
        reason: String,
    },
    /// Something listens, but closed the link during Zenoh's handshake.
    #[error("the learner host at {endpoint} refused this host: the credentials in {} are not ones it accepts (both sides must name the same secret file contents), or it is not an armrl learner host ({reason})", secret.display())]
    Refused {
        /// The endpoint.
        endpoint: Endpoint,
        /// The secret file presented.
        secret: std::path::PathBuf,
        /// Zenoh's error.
        reason: String,
    },
}

fn set(
    config: &mut zenoh::Config,
    key: &'static str,
    value: serde_json::Value,
) -> Result<(), LinkError> {
    config
        .insert_json5(key, &value.to_string())
        .map_err(|e| LinkError::Config {
            key,
            reason: e.to_string(),
        })
}

/// What both sides set: no scouting, no gossip, nothing but the named link.
fn base(mode: &str) -> Result<zenoh::Config, LinkError> {
    let mut c = zenoh::Config::default();
    set(&mut c, "mode", mode.into())?;
    set(&mut c, "scouting/multicast/enabled", false.into())?;
    set(&mut c, "scouting/gossip/enabled", false.into())?;
    Ok(c)
}

/// The learner host's session: a router on `endpoint` that accepts the users of `secret`'s
/// file and no one else.
pub fn listen(endpoint: &Endpoint, secret: &Secret) -> Result<zenoh::Session, LinkError> {
    let mut c = base("router")?;
    set(
        &mut c,
        "listen/endpoints",
        vec![endpoint.to_string()].into(),
    )?;
    set(
        &mut c,
        "transport/auth/usrpwd/dictionary_file",
        secret.path.display().to_string().into(),
    )?;
    zenoh::open(c).wait().map_err(|e| LinkError::Listen {
        endpoint: endpoint.clone(),
        reason: e.to_string(),
    })
}

/// Closes `session`, sending what it holds first.
pub fn close(session: zenoh::Session) {
    let _ = session.close().wait();
}

/// How long one connection attempt may take: Zenoh retries a refused handshake until its
/// timeout, so attempts are short and a refusal is told after a few.
const ATTEMPT: Duration = Duration::from_secs(2);

/// Attempts that end in the handshake before a refusal is reported (about 6 s).
const REFUSALS: u32 = 3;

/// An actor host's session to the learner host at `endpoint`, presenting `secret`. While
/// nothing listens there (the learner host is still starting) it tries again for up to
/// `patience`; a learner host that listens and refuses the credentials is reported after a
/// few attempts, not the whole patience.
pub fn connect(
    endpoint: &Endpoint,
    secret: &Secret,
    patience: Duration,
) -> Result<zenoh::Session, LinkError> {
    let deadline = std::time::Instant::now() + patience;
    let mut refused = 0;
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        let attempt = left.min(ATTEMPT).max(Duration::from_millis(100));
        match zenoh::open(client_config(endpoint, secret, attempt)?).wait() {
            Ok(session) => return Ok(session),
            Err(e) => {
                let err = classify(endpoint, secret, e.to_string(), attempt);
                // A handshake slowed past the attempt by a lossy link looks like a refusal
                // too: only a few in a row are one.
                if matches!(err, LinkError::Refused { .. }) {
                    refused += 1;
                }
                let give_up = refused >= REFUSALS
                    || std::time::Instant::now() + Duration::from_millis(100) >= deadline;
                if give_up {
                    return Err(err);
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

fn client_config(
    endpoint: &Endpoint,
    secret: &Secret,
    attempt: Duration,
) -> Result<zenoh::Config, LinkError> {
    let mut c = base("client")?;
    set(
        &mut c,
        "connect/endpoints",
        vec![endpoint.to_string()].into(),
    )?;
    set(
        &mut c,
        "connect/timeout_ms",
        (attempt.as_millis() as u64).into(),
    )?;
    set(
        &mut c,
        "transport/auth/usrpwd/user",
        secret.user.clone().into(),
    )?;
    set(
        &mut c,
        "transport/auth/usrpwd/password",
        secret.password.clone().into(),
    )?;
    Ok(c)
}

/// Zenoh says only that it could not connect: a plain TCP connection tells "nothing
/// listens" from "it listens and closed the handshake" (wrong credentials, or not armrl).
fn classify(endpoint: &Endpoint, secret: &Secret, reason: String, timeout: Duration) -> LinkError {
    let probe = (endpoint.host.as_str(), endpoint.port)
        .to_socket_addrs()
        .map_err(|e| e.to_string())
        .and_then(|mut addrs| addrs.next().ok_or_else(|| "no address".to_owned()))
        .and_then(|addr| {
            TcpStream::connect_timeout(&addr, timeout.max(Duration::from_millis(100)))
                .map_err(|e| e.to_string())
        });
    match probe {
        Ok(_) => LinkError::Refused {
            endpoint: endpoint.clone(),
            secret: secret.path.clone(),
            reason,
        },
        Err(io) => LinkError::NotListening {
            endpoint: endpoint.clone(),
            reason: io,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_tcp_host_and_port() {
        let e: Endpoint = "tcp/10.0.0.2:7447".parse().unwrap();
        assert_eq!(
            (e.to_string(), e.port()),
            ("tcp/10.0.0.2:7447".into(), 7447)
        );
        let v6: Endpoint = "tcp/[::1]:7447".parse().unwrap();
        assert_eq!(v6.to_string(), "tcp/[::1]:7447");
        for (bad, why) in [
            ("udp/10.0.0.2:7447", "only TCP"),
            ("10.0.0.2:7447", "only TCP"),
            ("tcp/10.0.0.2", "no :PORT"),
            ("tcp/:7447", "no host"),
            ("tcp/h:0", "port"),
            ("tcp/h:70000", "port"),
        ] {
            let e = bad.parse::<Endpoint>().unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains(why), "{bad}: {e}");
        }
    }
}
