//! The two sides' Zenoh sessions. The learner host listens on one explicit TCP endpoint as
//! a Zenoh router that accepts only the users of its secret file; an actor host connects to
//! it as a client with the file's user and password. Multicast scouting and gossip are off
//! on both (they fail in containers and network namespaces, and would let actor hosts find
//! each other): every link is one the user named.

use crate::certs::Credentials;
use crate::secret::Secret;
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;
use zenoh::Wait;

/// A Zenoh endpoint: `quic/HOST:PORT` (QUIC, TLS 1.3 with certificates on both sides) or
/// `tcp/HOST:PORT` (plaintext).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    scheme: Scheme,
    host: String,
    port: u16,
}

/// How an endpoint's link is carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    /// Plain TCP: readable and alterable by anyone on the path.
    Tcp,
    /// QUIC over UDP: TLS 1.3, both sides presenting a certificate of the run's authority.
    Quic,
}

impl Scheme {
    fn prefix(self) -> &'static str {
        match self {
            Scheme::Tcp => "tcp",
            Scheme::Quic => "quic",
        }
    }
}

/// An endpoint that is not `quic/HOST:PORT` or `tcp/HOST:PORT`.
#[derive(Debug, thiserror::Error)]
#[error(
    "{value:?} is not an endpoint: {problem}; write quic/HOST:PORT (encrypted) or tcp/HOST:PORT, e.g. quic/0.0.0.0:7447 to listen or quic/learner.local:7447 to join"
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
        let (scheme, rest) = if let Some(rest) = value.strip_prefix("tcp/") {
            (Scheme::Tcp, rest)
        } else if let Some(rest) = value.strip_prefix("quic/") {
            (Scheme::Quic, rest)
        } else {
            return Err(err("only QUIC (quic/…) and TCP (tcp/…) are supported"));
        };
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
            scheme,
            host: host.to_owned(),
            port,
        })
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let scheme = self.scheme.prefix();
        if self.host.contains(':') {
            write!(f, "{scheme}/[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}/{}:{}", self.host, self.port)
        }
    }
}

impl Endpoint {
    /// The port.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The host, as written.
    pub fn host(&self) -> &str {
        &self.host
    }

    /// How the link is carried.
    pub fn scheme(&self) -> Scheme {
        self.scheme
    }

    /// Whether the host is this machine's loopback (`localhost`, 127.0.0.0/8, `::1`): a
    /// link that never leaves the machine.
    pub fn is_loopback(&self) -> bool {
        self.host == "localhost"
            || self
                .host
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback())
    }

    /// Why a plaintext endpoint that leaves this machine is refused without
    /// `--insecure-plaintext`, or `None` if it may be used (encrypted, loopback, or
    /// `insecure` given); `Err` for `--insecure-plaintext` on an encrypted endpoint.
    pub fn plaintext_refusal(&self, insecure: bool) -> Result<Option<String>, String> {
        match (self.scheme, insecure) {
            (Scheme::Quic, true) => Err(format!(
                "--insecure-plaintext is for tcp/ endpoints; {self} is encrypted"
            )),
            (Scheme::Tcp, false) if !self.is_loopback() => Ok(Some(format!(
                "{self} is plaintext TCP across the network: anyone on the path can read the experiment, the weights and every step, and alter them. Use quic/{host}:{port} with the run's certificates (`armrl certs new DIR --name HOST`, then --certs DIR on both hosts), or add --insecure-plaintext on a network you trust",
                host = if self.host.contains(':') {
                    format!("[{}]", self.host)
                } else {
                    self.host.clone()
                },
                port = self.port
            ))),
            _ => Ok(None),
        }
    }

    /// The warning a plaintext link across the network prints on each side.
    pub fn plaintext_warning(&self) -> Option<String> {
        (self.scheme == Scheme::Tcp && !self.is_loopback()).then(|| {
            format!(
                "warning: the link on {self} is plaintext (--insecure-plaintext): anyone on the network path can read the experiment, the weights and every step, and alter them"
            )
        })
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
    /// A QUIC endpoint answered, but the link did not come up: the TLS handshake refused
    /// this host's certificate or the learner host's, or Zenoh's refused the credentials.
    #[error("the learner host at {endpoint} did not accept this host: its certificate must be of the run's authority (copy ca.pem, join.pem and join.key from the learner host's `armrl certs new` directory), the learner host's certificate must name {host} (`armrl certs new … --name {host}`), and the credentials in {} must be ones it accepts ({reason})", secret.display(), host = endpoint.host)]
    RefusedTls {
        /// The endpoint.
        endpoint: Endpoint,
        /// The secret file presented.
        secret: std::path::PathBuf,
        /// Zenoh's error.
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

/// A QUIC endpoint's TLS: the run authority `creds.ca`, whose certificates alone the other
/// side may present, and this side's own (`listen_*` on the learner host, `connect_*` on an
/// actor host); mutual, TLS 1.3.
fn set_tls(
    c: &mut zenoh::Config,
    endpoint: &Endpoint,
    tls: Option<&Credentials>,
    side: &str,
) -> Result<(), LinkError> {
    let Some(creds) = tls else {
        return match endpoint.scheme {
            Scheme::Tcp => Ok(()),
            Scheme::Quic => Err(LinkError::Config {
                key: "transport/link/tls",
                reason: format!("{endpoint} needs the run's certificates (--certs DIR)"),
            }),
        };
    };
    let path = |p: &std::path::Path| serde_json::Value::from(p.display().to_string());
    set(c, "transport/link/tls/root_ca_certificate", path(&creds.ca))?;
    match side {
        "listen" => {
            set(
                c,
                "transport/link/tls/listen_certificate",
                path(&creds.identity.cert),
            )?;
            set(
                c,
                "transport/link/tls/listen_private_key",
                path(&creds.identity.key),
            )?;
        }
        _ => {
            set(
                c,
                "transport/link/tls/connect_certificate",
                path(&creds.identity.cert),
            )?;
            set(
                c,
                "transport/link/tls/connect_private_key",
                path(&creds.identity.key),
            )?;
        }
    }
    set(c, "transport/link/tls/enable_mtls", true.into())?;
    set(c, "transport/link/tls/verify_name_on_connect", true.into())
}

/// The learner host's session: a router on `endpoint` that accepts the users of `secret`'s
/// file and no one else.
pub fn listen(endpoint: &Endpoint, secret: &Secret) -> Result<zenoh::Session, LinkError> {
    listen_with(endpoint, secret, None)
}

/// [`listen`], on a QUIC endpoint with the learner host's credentials `tls` (the joining
/// hosts must present a certificate of the same authority).
pub fn listen_with(
    endpoint: &Endpoint,
    secret: &Secret,
    tls: Option<&Credentials>,
) -> Result<zenoh::Session, LinkError> {
    let mut c = base("router")?;
    set_tls(&mut c, endpoint, tls, "listen")?;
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
    connect_with(endpoint, secret, patience, None)
}

/// [`connect`], on a QUIC endpoint with the joining host's credentials `tls`.
pub fn connect_with(
    endpoint: &Endpoint,
    secret: &Secret,
    patience: Duration,
    tls: Option<&Credentials>,
) -> Result<zenoh::Session, LinkError> {
    let deadline = std::time::Instant::now() + patience;
    let mut refused = 0;
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        let attempt = left.min(ATTEMPT).max(Duration::from_millis(100));
        let mut config = client_config(endpoint, secret, attempt)?;
        set_tls(&mut config, endpoint, tls, "connect")?;
        match zenoh::open(config).wait() {
            Ok(session) => return Ok(session),
            Err(e) => {
                let err = classify(endpoint, secret, e.to_string(), attempt);
                // A handshake slowed past the attempt by a lossy link looks like a refusal
                // too: only a few in a row are one.
                if matches!(
                    err,
                    LinkError::Refused { .. } | LinkError::RefusedTls { .. }
                ) {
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

/// Whether a UDP datagram to `endpoint` is answered by the system's "port unreachable"
/// (nothing listens there; a QUIC listener drops a stray datagram without a word).
fn udp_unreachable(endpoint: &Endpoint, timeout: Duration) -> Result<bool, String> {
    let addr = (endpoint.host.as_str(), endpoint.port)
        .to_socket_addrs()
        .map_err(|e| e.to_string())?
        .next()
        .ok_or_else(|| "no address".to_owned())?;
    let local = if addr.is_ipv4() {
        "0.0.0.0:0"
    } else {
        "[::]:0"
    };
    let socket = std::net::UdpSocket::bind(local).map_err(|e| e.to_string())?;
    socket.connect(addr).map_err(|e| e.to_string())?;
    socket
        .set_read_timeout(Some(
            timeout.clamp(Duration::from_millis(100), Duration::from_secs(1)),
        ))
        .map_err(|e| e.to_string())?;
    let _ = socket.send(&[0]);
    let mut buf = [0u8; 64];
    Ok(matches!(
        socket.recv(&mut buf),
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused
    ))
}

/// Zenoh says only that it could not connect: a plain TCP connection tells "nothing
/// listens" from "it listens and closed the handshake" (wrong credentials, or not armrl);
/// for QUIC, a datagram answered by "port unreachable" tells that nothing listens.
fn classify(endpoint: &Endpoint, secret: &Secret, reason: String, timeout: Duration) -> LinkError {
    if endpoint.scheme == Scheme::Quic {
        return match udp_unreachable(endpoint, timeout) {
            Ok(false) => LinkError::RefusedTls {
                endpoint: endpoint.clone(),
                secret: secret.path.clone(),
                reason,
            },
            Ok(true) => LinkError::NotListening {
                endpoint: endpoint.clone(),
                reason: "nothing receives UDP there".into(),
            },
            Err(io) => LinkError::NotListening {
                endpoint: endpoint.clone(),
                reason: io,
            },
        };
    }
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
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_quic_listener_takes_only_its_run_authoritys_hosts() {
        let dir = std::env::temp_dir().join(format!("armrl-session-quic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.secret");
        std::fs::write(&path, "lab:correct-horse-battery\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        let secret = Secret::read(&path).unwrap();
        let names = ["127.0.0.1".to_string()];
        let (learner, join) = crate::certs::make_run(&dir.join("run"), "run", &names).unwrap();
        let (_, stranger) = crate::certs::make_run(&dir.join("other"), "other", &names).unwrap();
        // Loopback QUIC endpoints on UDP ports that were free a moment ago.
        let free = || -> Endpoint {
            let port = std::net::UdpSocket::bind("127.0.0.1:0")
                .unwrap()
                .local_addr()
                .unwrap()
                .port();
            format!("quic/127.0.0.1:{port}").parse().unwrap()
        };
        let (endpoint, endpoint2) = (free(), free());
        // A QUIC endpoint without certificates is not opened.
        let e = listen(&endpoint, &secret).unwrap_err();
        assert!(e.to_string().contains("--certs"), "{e}");
        let server = listen_with(&endpoint, &secret, Some(&learner)).unwrap();
        // A host with another run's certificate is turned away in the TLS handshake, told
        // after a few attempts, not the whole patience.
        let t0 = std::time::Instant::now();
        let e =
            connect_with(&endpoint, &secret, Duration::from_secs(60), Some(&stranger)).unwrap_err();
        assert!(matches!(e, LinkError::RefusedTls { .. }), "{e}");
        assert!(e.to_string().contains("authority"), "{e}");
        assert!(t0.elapsed() < Duration::from_secs(20), "{:?}", t0.elapsed());
        // One of the run's own authority that has expired is turned away too.
        let ca = crate::certs::Authority::new("run").unwrap();
        let (cert, key) = ca.sign("learner host", &names, true).unwrap();
        let current =
            crate::certs::write_identity(&dir.join("dated"), "learner", &cert, &key).unwrap();
        let (cert, key) = ca.sign_for("actor host", &[], false, (-30, -1)).unwrap();
        let expired =
            crate::certs::write_identity(&dir.join("dated"), "join", &cert, &key).unwrap();
        let ca_files = ca.write(&dir.join("dated")).unwrap();
        let dated = |identity| crate::certs::Credentials {
            ca: ca_files.cert.clone(),
            identity,
        };
        let dated_server = listen_with(&endpoint2, &secret, Some(&dated(current))).unwrap();
        let e = connect_with(
            &endpoint2,
            &secret,
            Duration::from_secs(60),
            Some(&dated(expired)),
        )
        .unwrap_err();
        assert!(matches!(e, LinkError::RefusedTls { .. }), "{e}");
        close(dated_server);
        // The run's own joining certificate gets in.
        let client =
            connect_with(&endpoint, &secret, Duration::from_secs(10), Some(&join)).unwrap();
        close(client);
        close(server);
        // Nothing listening on a QUIC port is told as such.
        let e =
            connect_with(&endpoint, &secret, Duration::from_millis(500), Some(&join)).unwrap_err();
        assert!(matches!(e, LinkError::NotListening { .. }), "{e}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn endpoints_are_tcp_host_and_port() {
        let e: Endpoint = "tcp/10.0.0.2:7447".parse().unwrap();
        assert_eq!(
            (e.to_string(), e.port()),
            ("tcp/10.0.0.2:7447".into(), 7447)
        );
        let v6: Endpoint = "tcp/[::1]:7447".parse().unwrap();
        assert_eq!(v6.to_string(), "tcp/[::1]:7447");
        // Plaintext that leaves the machine needs --insecure-plaintext; loopback does not.
        let out: Endpoint = "tcp/0.0.0.0:7447".parse().unwrap();
        let why = out.plaintext_refusal(false).unwrap().unwrap();
        assert!(
            why.contains("--insecure-plaintext") && why.contains("quic/0.0.0.0:7447"),
            "{why}"
        );
        assert_eq!(out.plaintext_refusal(true), Ok(None));
        assert!(out.plaintext_warning().is_some());
        for local in ["tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447"] {
            let e: Endpoint = local.parse().unwrap();
            assert_eq!(
                (e.plaintext_refusal(false), e.plaintext_warning()),
                (Ok(None), None)
            );
        }
        let quic: Endpoint = "quic/10.0.0.2:7447".parse().unwrap();
        assert!(quic.plaintext_refusal(true).is_err());
        assert_eq!(quic.plaintext_refusal(false), Ok(None));
        let q: Endpoint = "quic/learner.local:7447".parse().unwrap();
        assert_eq!(
            (q.to_string(), q.scheme(), q.host()),
            (
                "quic/learner.local:7447".into(),
                Scheme::Quic,
                "learner.local"
            )
        );
        for (bad, why) in [
            ("udp/10.0.0.2:7447", "only QUIC"),
            ("10.0.0.2:7447", "only QUIC"),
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
