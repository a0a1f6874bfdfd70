//! The recording served live over the Foxglove WebSocket protocol
//! (<https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md>, v1): Foxglove, its fork
//! Lichtblick or any client of the protocol connects to `ws://ADDR` and gets the channels of
//! `run.mcap` as they are written, with the same schemas, so the shipped layout works on
//! the connection as on the file.
//!
//! [`Live`] is a sink of the recording's `foxglove::Context`: every channel the recorder
//! makes is advertised to every client, and every message goes to the clients subscribed to
//! its channel. No client slows the recording: each has an outbox of bounded size, and a
//! client that reads slower than the run writes loses its oldest messages, counted, never
//! queued without bound. The last `/scene` of each arm is kept and sent to a client when it
//! subscribes (it comes once per episode).
//!
//! An arm's channels (`/tf`, `/scene`, `/camera/image`, `/joint_states`, `/step`, and
//! `/actor<n>/…`) are played at simulated speed, as the file plays: a recorded episode's
//! instants arrive in a burst (the actors run far faster than real time), so each goes
//! out when its log time, counted from its episode's first, has passed on the wall clock.
//! While an episode plays, only the newest one begun after it waits; those between are in
//! the file and not played live (counted). The run's channels (`/episode`, `/learner`) go
//! out as they come: the recorder role publishes them from its receiving thread
//! ([`Live::direct`]), not from its writer, which writes at idle priority and may be seconds
//! behind while training keeps the cores busy. A client that sends what the protocol does not
//! have (not JSON, an unknown operation, binary data, which needs a capability armrl does
//! not offer) is disconnected and said once.
//!
//! The server is written here on `tungstenite` rather than taken from the SDK's
//! `websocket` feature: the SDK's server (0.30) speaks only the `foxglove.sdk.v1`
//! subprotocol, which the protocol's reference client (`@foxglove/ws-protocol`) and
//! Lichtblick do not offer (they offer `foxglove.websocket.v1`); and its drops are not
//! counted where a caller can read them. This one accepts both names.

use anyhow::{Context as _, Result};
use foxglove::{FoxgloveError, RawChannel, Sink, SinkId};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::io::ErrorKind;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use tungstenite::Message;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};

/// The subprotocols a client may ask for (the spec's name, and the SDK's for the same v1).
const SUBPROTOCOLS: [&str; 2] = ["foxglove.websocket.v1", "foxglove.sdk.v1"];

/// At most this many clients at once; one more is turned away (HTTP 503).
pub const MAX_CLIENTS: usize = 16;

/// A client's outbox holds at most this many bytes of messages, and this many messages;
/// past either the oldest go.
const OUTBOX_BYTES: usize = 16 << 20;
const OUTBOX_MESSAGES: usize = 1024;

/// The kernel's send buffer of a client's socket: what a client that stops reading holds
/// there, before its outbox starts to drop.
const SOCKET_SEND_BYTES: libc::c_int = 512 << 10;

/// An episode waiting to be played live holds at most this many bytes; past it its later
/// instants are not played (counted).
const EPISODE_BYTES: usize = 64 << 20;

/// How often the player releases the instants whose time has come.
const PLAY_EVERY: Duration = Duration::from_millis(10);

/// The topics of one arm's channels (actor 0's plain, actor n's under `/actor<n>`).
const ARM_TOPICS: [&str; 5] = ["/tf", "/scene", "/camera/image", "/joint_states", "/step"];

/// Operations of the protocol's client that armrl does not serve (it offers none of the
/// capabilities they need): answered with a status, not a disconnection.
const UNSERVED_OPS: [&str; 10] = [
    "advertise",
    "unadvertise",
    "getParameters",
    "setParameters",
    "subscribeParameterUpdates",
    "unsubscribeParameterUpdates",
    "subscribeConnectionGraph",
    "unsubscribeConnectionGraph",
    "fetchAsset",
    "playbackControlRequest",
];

/// What the live view counted; for the recorder's summary.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct LiveCounts {
    /// The address served.
    pub address: String,
    /// Clients that connected (the handshake done).
    pub clients: u64,
    /// The most connected at once.
    pub clients_most: u64,
    /// Connections turned away: no Foxglove subprotocol, or too many clients.
    pub refused: u64,
    /// Clients disconnected for what they sent.
    pub disconnected_for_bad_input: u64,
    /// Messages put on the wire to clients.
    pub messages_sent: u64,
    /// Messages a client read too slowly to get (its outbox full), over every client.
    pub messages_dropped: u64,
    /// Recorded episodes played live, at simulated speed.
    pub episodes_played: u64,
    /// Recorded episodes not played live: a newer one had begun before the one playing
    /// ended (they are in the file).
    pub episodes_passed_over: u64,
}

/// The arm a topic belongs to (`""` for actor 0's, `"/actor3"`), or none for the run's.
fn arm_of(topic: &str) -> Option<&str> {
    ARM_TOPICS.iter().find_map(|t| {
        let prefix = topic.strip_suffix(t)?;
        (prefix.is_empty()
            || prefix
                .strip_prefix("/actor")
                .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit())))
        .then_some(prefix)
    })
}

/// One recorded episode's instants, to be played at their log times.
#[derive(Default)]
struct Episode {
    /// (log time, channel, message), in the order written.
    instants: VecDeque<(u64, u64, Vec<u8>)>,
    bytes: usize,
    first_t: Option<u64>,
    /// Its last instant came (the next episode's scene did).
    complete: bool,
    /// When it began playing.
    started: Option<Instant>,
}

/// One arm's live playback: the episode playing and the newest one waiting.
#[derive(Default)]
struct Player {
    playing: Option<Episode>,
    next: Option<Episode>,
}

impl Player {
    /// An instant of the arm; a scene begins its episode.
    fn add(&mut self, scene: bool, t: u64, channel: u64, msg: &[u8], passed_over: &AtomicU64) {
        if scene {
            if let Some(p) = &mut self.playing {
                p.complete = true;
            }
            if self.next.replace(Episode::default()).is_some() {
                passed_over.fetch_add(1, Ordering::Relaxed);
            }
        }
        let filling = match (&mut self.next, &mut self.playing) {
            (Some(n), _) => n,
            (None, Some(p)) => p,
            (None, None) => self.playing.insert(Episode::default()),
        };
        if filling.bytes + msg.len() > EPISODE_BYTES {
            return;
        }
        filling.first_t.get_or_insert(t);
        filling.bytes += msg.len();
        filling.instants.push_back((t, channel, msg.to_vec()));
    }

    /// The instants due at `now`, in order; moves on to the waiting episode when the one
    /// playing has played out.
    fn due(&mut self, now: Instant, played: &AtomicU64) -> Vec<(u64, u64, Vec<u8>)> {
        let mut out = Vec::new();
        loop {
            if self.playing.is_none() {
                match self.next.take() {
                    Some(n) => self.playing = Some(n),
                    None => return out,
                }
            }
            let Some(p) = self.playing.as_mut() else {
                return out;
            };
            let started = *p.started.get_or_insert_with(|| {
                played.fetch_add(1, Ordering::Relaxed);
                now
            });
            let elapsed = now.duration_since(started).as_nanos() as u64;
            let first = p.first_t.unwrap_or(0);
            while let Some((t, _, _)) = p.instants.front() {
                if t.saturating_sub(first) > elapsed {
                    return out;
                }
                if let Some(i) = p.instants.pop_front() {
                    p.bytes -= i.2.len();
                    out.push(i);
                }
            }
            // Played out: the next one, once this one is whole or a newer one waits.
            if p.complete || self.next.is_some() {
                self.playing = None;
                if self.next.is_none() {
                    return out;
                }
            } else {
                return out;
            }
        }
    }
}

struct Advertised {
    /// The channel in the protocol's `advertise` form.
    json: serde_json::Value,
    /// The newest message (log time, bytes), kept for a channel that is sent rarely (the
    /// scene): a client subscribing gets it at once.
    latched: Option<(u64, Vec<u8>)>,
}

#[derive(Default)]
struct Outbox {
    messages: VecDeque<Vec<u8>>,
    bytes: usize,
}

struct Client {
    /// Channel id → this client's subscription ids for it.
    subscriptions: Mutex<HashMap<u64, Vec<u32>>>,
    outbox: Mutex<Outbox>,
    /// Text frames (advertisements) for the client, ahead of the data.
    control: Mutex<VecDeque<String>>,
    wake: Condvar,
    dropped: AtomicU64,
    sent: AtomicU64,
    gone: AtomicBool,
}

impl Client {
    fn push(&self, frame: Vec<u8>, counts: &AtomicU64) {
        let mut out = self.outbox.lock().unwrap_or_else(|e| e.into_inner());
        out.bytes += frame.len();
        out.messages.push_back(frame);
        while (out.bytes > OUTBOX_BYTES || out.messages.len() > OUTBOX_MESSAGES)
            && out.messages.len() > 1
        {
            if let Some(old) = out.messages.pop_front() {
                out.bytes -= old.len();
                self.dropped.fetch_add(1, Ordering::Relaxed);
                counts.fetch_add(1, Ordering::Relaxed);
            }
        }
        drop(out);
        self.wake.notify_one();
    }

    fn control(&self, text: String) {
        self.control
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push_back(text);
        self.wake.notify_one();
    }
}

struct Shared {
    id: SinkId,
    name: String,
    session: String,
    channels: Mutex<BTreeMap<u64, Advertised>>,
    clients: Mutex<Vec<Arc<Client>>>,
    connected: AtomicUsize,
    stop: AtomicBool,
    counts: Mutex<LiveCounts>,
    sent: AtomicU64,
    dropped: AtomicU64,
    players: Mutex<BTreeMap<String, Player>>,
    played: AtomicU64,
    passed_over: AtomicU64,
    /// Topics published straight ([`Live::direct`]): the recording's own channels of these
    /// topics are not served.
    direct_topics: Mutex<Vec<String>>,
    next_direct: AtomicU64,
}

/// Ids of the channels [`Live::direct`] makes: apart from the recording's (which count up
/// from 1).
const DIRECT_IDS: u64 = 1 << 40;

/// A channel published straight to the clients, not through the recording.
pub struct Direct {
    shared: Arc<Shared>,
    id: u64,
}

impl Direct {
    /// One message, logged at `log_time_ns`, to every client subscribed.
    pub fn publish(&self, log_time_ns: u64, msg: &[u8]) {
        if self.shared.connected.load(Ordering::Relaxed) > 0 {
            self.shared.deliver(self.id, log_time_ns, msg, false);
        }
    }
}

impl Shared {
    /// Keeps `msg` as `channel`'s newest, for a client that subscribes later.
    fn latch(&self, channel: u64, log_time: u64, msg: &[u8]) {
        let mut channels = self.channels.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(a) = channels.get_mut(&channel) {
            a.latched = Some((log_time, msg.to_vec()));
        }
    }

    /// A text message (an advertisement) for every client.
    fn broadcast(&self, text: &str) {
        for c in self
            .clients
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            c.control(text.to_string());
        }
    }

    /// Puts a message of `channel` in the outbox of every client subscribed to it.
    fn deliver(&self, channel: u64, log_time: u64, msg: &[u8], scene: bool) {
        if scene {
            self.latch(channel, log_time, msg);
        }
        let clients = self.clients.lock().unwrap_or_else(|e| e.into_inner());
        for c in clients.iter().filter(|c| !c.gone.load(Ordering::Relaxed)) {
            let subs = c.subscriptions.lock().unwrap_or_else(|e| e.into_inner());
            let Some(ids) = subs.get(&channel) else {
                continue;
            };
            let frames: Vec<Vec<u8>> = ids
                .iter()
                .map(|s| message_data(*s, log_time, msg))
                .collect();
            drop(subs);
            for f in frames {
                c.push(f, &self.dropped);
            }
        }
    }
}

fn play_loop(shared: &Shared) {
    while !shared.stop.load(Ordering::Relaxed) {
        // With nobody watching there is nothing to play: wake seldom.
        if shared.connected.load(Ordering::Relaxed) == 0 {
            std::thread::sleep(PLAY_EVERY * 10);
            continue;
        }
        std::thread::sleep(PLAY_EVERY);
        let now = Instant::now();
        let due: Vec<(u64, u64, Vec<u8>)> = shared
            .players
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .values_mut()
            .flat_map(|p| p.due(now, &shared.played))
            .collect();
        for (t, channel, msg) in due {
            let scene = shared
                .channels
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get(&channel)
                .is_some_and(|a| {
                    a.json["topic"]
                        .as_str()
                        .is_some_and(|t| t.ends_with("/scene"))
                });
            shared.deliver(channel, t, &msg, scene);
        }
    }
}

/// A live view being served; stops when dropped.
pub struct Live {
    shared: Arc<Shared>,
    addr: SocketAddr,
    threads: Vec<std::thread::JoinHandle<()>>,
}

/// `ADDR`, `HOST:PORT` or `PORT` (on loopback) as a socket address; a clear error
/// otherwise.
pub fn parse_address(s: &str) -> Result<SocketAddr> {
    if let Ok(port) = s.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    use std::net::ToSocketAddrs;
    s.to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .with_context(|| {
            format!(
                "--live {s}: not an address to serve on (HOST:PORT, e.g. 127.0.0.1:8765, or a port)"
            )
        })
}

/// Binds `addr` for the live view: the error says what to do.
pub fn bind(addr: SocketAddr) -> Result<TcpListener> {
    TcpListener::bind(addr).map_err(|e| {
        let why = match e.kind() {
            ErrorKind::AddrInUse => {
                "the address is in use (another run's live view, or another server: choose another port, e.g. --live 127.0.0.1:8766)"
                    .to_string()
            }
            ErrorKind::AddrNotAvailable => {
                "no interface of this machine has that address".to_string()
            }
            ErrorKind::PermissionDenied => {
                "permission denied (ports below 1024 need privileges)".to_string()
            }
            _ => e.to_string(),
        };
        anyhow::anyhow!("--live {addr}: cannot serve the live view there: {why}")
    })
}

/// The warning for an address others can reach: the protocol has no authentication.
pub fn exposure_warning(addr: &SocketAddr) -> Option<String> {
    (!addr.ip().is_loopback()).then(|| {
        format!(
            "armrl: warning: the live view on {addr} can be read by anyone who reaches this port: the Foxglove WebSocket protocol has no authentication (a loopback address and an SSH tunnel keep it private)"
        )
    })
}

impl Live {
    /// Serves on `listener`; `name` is the server's name clients show, `session` tells a
    /// client that reconnects whether it is the same recording.
    pub fn serve(listener: TcpListener, name: &str, session: &str) -> Result<Self> {
        let addr = listener.local_addr()?;
        listener
            .set_nonblocking(true)
            .context("cannot set up the live view's listener")?;
        let shared = Arc::new(Shared {
            id: SinkId::next(),
            name: name.to_string(),
            session: session.to_string(),
            channels: Mutex::default(),
            clients: Mutex::default(),
            connected: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
            counts: Mutex::new(LiveCounts {
                address: addr.to_string(),
                ..Default::default()
            }),
            sent: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            players: Mutex::default(),
            played: AtomicU64::new(0),
            passed_over: AtomicU64::new(0),
            direct_topics: Mutex::default(),
            next_direct: AtomicU64::new(DIRECT_IDS),
        });
        let s = shared.clone();
        let accept = std::thread::Builder::new()
            .name("armrl-live".into())
            .spawn(move || accept_loop(&s, &listener))
            .context("cannot start the live view's thread")?;
        let s = shared.clone();
        let player = std::thread::Builder::new()
            .name("armrl-live-play".into())
            .spawn(move || play_loop(&s))
            .context("cannot start the live view's player")?;
        Ok(Self {
            shared,
            addr,
            threads: vec![accept, player],
        })
    }

    /// The address served.
    pub fn address(&self) -> SocketAddr {
        self.addr
    }

    /// Topics to be published straight ([`Self::direct`]), named before the recording's
    /// channels reach the live view ([`crate::mcap::Recorder::serve_live`]): the recording's
    /// own channels of these topics are then not served.
    pub fn reserve_direct(&self, topics: &[&str]) {
        self.shared
            .direct_topics
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .extend(topics.iter().map(|t| t.to_string()));
    }

    /// A JSON channel on `topic` (reserved with [`Self::reserve_direct`]) whose messages
    /// `schema_name` follow the JSON schema `schema`, published straight to the clients.
    pub fn direct(&self, topic: &str, schema_name: &str, schema: &[u8]) -> Direct {
        let shared = &self.shared;
        let id = shared.next_direct.fetch_add(1, Ordering::Relaxed);
        let json = serde_json::json!({
            "id": id,
            "topic": topic,
            "encoding": "json",
            "schemaName": schema_name,
            "schema": String::from_utf8_lossy(schema),
            "schemaEncoding": "jsonschema",
        });
        let text = serde_json::json!({"op": "advertise", "channels": [json.clone()]}).to_string();
        let mut channels = shared.channels.lock().unwrap_or_else(|e| e.into_inner());
        channels.insert(
            id,
            Advertised {
                json,
                latched: None,
            },
        );
        shared.broadcast(&text);
        Direct {
            shared: shared.clone(),
            id,
        }
    }

    /// The sink to add to the recording's context.
    pub fn sink(&self) -> Arc<dyn Sink> {
        Arc::new(LiveSink(self.shared.clone()))
    }

    /// Clients connected now.
    pub fn connected(&self) -> usize {
        self.shared.connected.load(Ordering::Relaxed)
    }

    /// Whether recorded instants wait to be played.
    pub fn playing(&self) -> bool {
        self.shared
            .players
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .any(|p| p.next.is_some() || p.playing.as_ref().is_some_and(|e| !e.instants.is_empty()))
    }

    /// What it counted so far.
    pub fn counts(&self) -> LiveCounts {
        let mut c = self
            .shared
            .counts
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        c.messages_sent = self.shared.sent.load(Ordering::Relaxed);
        c.messages_dropped = self.shared.dropped.load(Ordering::Relaxed);
        c.episodes_played = self.shared.played.load(Ordering::Relaxed);
        c.episodes_passed_over = self.shared.passed_over.load(Ordering::Relaxed);
        c
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for c in self
            .shared
            .clients
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            c.wake.notify_one();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn accept_loop(shared: &Arc<Shared>, listener: &TcpListener) {
    let mut threads: Vec<std::thread::JoinHandle<()>> = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        threads.retain(|t| !t.is_finished());
        match listener.accept() {
            Ok((stream, addr)) => {
                let s = shared.clone();
                match std::thread::Builder::new()
                    .name("armrl-live-client".into())
                    .spawn(move || serve_client(&s, stream, addr))
                {
                    Ok(t) => threads.push(t),
                    Err(e) => tracing::warn!("armrl live view: cannot serve {addr}: {e}"),
                }
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => {
                tracing::warn!("armrl live view: accept: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
    for t in threads {
        let _ = t.join();
    }
}

fn counts(shared: &Shared) -> std::sync::MutexGuard<'_, LiveCounts> {
    shared.counts.lock().unwrap_or_else(|e| e.into_inner())
}

/// The handshake: a Foxglove subprotocol, and room for one more client.
#[allow(clippy::result_large_err)]
fn choose_subprotocol(
    shared: &Shared,
    req: &Request,
    mut res: Response,
) -> Result<Response, ErrorResponse> {
    let offered: Vec<String> = req
        .headers()
        .get_all("sec-websocket-protocol")
        .iter()
        .flat_map(|h| h.to_str().unwrap_or_default().split(','))
        .map(|p| p.trim().to_string())
        .collect();
    let refuse = |status: u16, body: &str| {
        let mut r = ErrorResponse::new(Some(body.to_string()));
        *r.status_mut() = tungstenite::http::StatusCode::from_u16(status)
            .unwrap_or(tungstenite::http::StatusCode::BAD_REQUEST);
        r
    };
    let Some(chosen) = SUBPROTOCOLS
        .iter()
        .find(|p| offered.iter().any(|o| o == *p))
    else {
        return Err(refuse(
            400,
            "armrl's live view speaks the Foxglove WebSocket protocol: ask for the subprotocol foxglove.websocket.v1",
        ));
    };
    if shared.connected.load(Ordering::Relaxed) >= MAX_CLIENTS {
        return Err(refuse(
            503,
            "armrl's live view has as many clients as it serves",
        ));
    }
    res.headers_mut().insert(
        "sec-websocket-protocol",
        tungstenite::http::HeaderValue::from_static(chosen),
    );
    Ok(res)
}

fn serve_client(shared: &Arc<Shared>, stream: TcpStream, addr: SocketAddr) {
    // The handshake blocks, bounded in time: a peer that says nothing is let go.
    let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = stream.set_write_timeout(Some(Duration::from_secs(5)));
    let _ = stream.set_nodelay(true);
    {
        use std::os::fd::AsRawFd as _;
        let bytes = SOCKET_SEND_BYTES;
        // SAFETY: a valid socket and an int option of the size given.
        unsafe {
            libc::setsockopt(
                stream.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_SNDBUF,
                (&raw const bytes).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            );
        }
    }
    let config = tungstenite::protocol::WebSocketConfig::default()
        .max_message_size(Some(1 << 20))
        .max_frame_size(Some(1 << 20));
    let mut ws = match tungstenite::accept_hdr_with_config(
        stream,
        |req: &Request, res: Response| choose_subprotocol(shared, req, res),
        Some(config),
    ) {
        Ok(ws) => ws,
        Err(e) => {
            counts(shared).refused += 1;
            tracing::info!("armrl live view: refused {addr}: {e}");
            return;
        }
    };
    let _ = ws.get_ref().set_nonblocking(true);
    let client = Arc::new(Client {
        subscriptions: Mutex::default(),
        outbox: Mutex::default(),
        control: Mutex::default(),
        wake: Condvar::new(),
        dropped: AtomicU64::new(0),
        sent: AtomicU64::new(0),
        gone: AtomicBool::new(false),
    });
    let now = shared.connected.fetch_add(1, Ordering::Relaxed) + 1;
    {
        let mut c = counts(shared);
        c.clients += 1;
        c.clients_most = c.clients_most.max(now as u64);
    }
    // serverInfo, then every channel there is; a channel made later is advertised as it comes.
    client.control(
        serde_json::json!({
            "op": "serverInfo",
            "name": shared.name,
            "capabilities": [],
            "supportedEncodings": [],
            "metadata": {},
            "sessionId": shared.session,
        })
        .to_string(),
    );
    {
        let channels = shared.channels.lock().unwrap_or_else(|e| e.into_inner());
        if !channels.is_empty() {
            let all: Vec<&serde_json::Value> = channels.values().map(|a| &a.json).collect();
            client.control(serde_json::json!({"op": "advertise", "channels": all}).to_string());
        }
        // Registered while the channels are held: no advertisement falls between.
        shared
            .clients
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(client.clone());
    }
    let started = Instant::now();
    let why = pump(shared, &client, &mut ws);
    client.gone.store(true, Ordering::Relaxed);
    shared
        .clients
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .retain(|c| !Arc::ptr_eq(c, &client));
    shared.connected.fetch_sub(1, Ordering::Relaxed);
    let dropped = client.dropped.load(Ordering::Relaxed);
    let sent = client.sent.load(Ordering::Relaxed);
    let line = format!(
        "armrl live view: {addr} left after {:.0} s ({why}): {sent} messages sent, {dropped} dropped{}",
        started.elapsed().as_secs_f64(),
        if dropped > 0 {
            " (it read slower than the run wrote)"
        } else {
            ""
        }
    );
    if why.starts_with("disconnected:") {
        tracing::warn!("{line}");
    } else {
        tracing::info!("{line}");
    }
}

/// One client's connection until it ends; says why it ended.
fn pump(shared: &Shared, client: &Client, ws: &mut tungstenite::WebSocket<TcpStream>) -> String {
    let mut blocked = false;
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            let _ = ws.close(None);
            let _ = ws.flush();
            return "the recording ended".into();
        }
        // What the client says.
        loop {
            match ws.read() {
                Ok(Message::Text(t)) => {
                    if let Err(why) = on_text(shared, client, t.as_str()) {
                        counts(shared).disconnected_for_bad_input += 1;
                        let _ = ws.close(None);
                        let _ = ws.flush();
                        return format!("disconnected: {why}");
                    }
                }
                Ok(Message::Binary(_)) => {
                    counts(shared).disconnected_for_bad_input += 1;
                    let _ = ws.close(None);
                    let _ = ws.flush();
                    return "disconnected: it sent binary data, which needs the clientPublish capability armrl does not offer".into();
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => break,
                Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                    return "it closed the connection".into();
                }
                Err(tungstenite::Error::Protocol(e)) => {
                    counts(shared).disconnected_for_bad_input += 1;
                    return format!("disconnected: not the WebSocket protocol ({e})");
                }
                Err(e) => return format!("the connection failed: {e}"),
            }
        }
        // What the client gets: advertisements first, then data, while the socket takes it.
        if blocked {
            match ws.flush() {
                Ok(()) => blocked = false,
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {}
                Err(e) => return format!("the connection failed: {e}"),
            }
        }
        let mut wrote = false;
        while !blocked {
            let text = client
                .control
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .pop_front();
            let message = match text {
                Some(t) => Message::text(t),
                None => {
                    let mut out = client.outbox.lock().unwrap_or_else(|e| e.into_inner());
                    match out.messages.pop_front() {
                        Some(m) => {
                            out.bytes -= m.len();
                            Message::binary(m)
                        }
                        None => break,
                    }
                }
            };
            let binary = matches!(message, Message::Binary(_));
            match ws.write(message) {
                Ok(()) => {}
                // Taken into the connection's buffer; the socket is full for now.
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {
                    blocked = true;
                }
                Err(e) => return format!("the connection failed: {e}"),
            }
            wrote = true;
            if binary {
                client.sent.fetch_add(1, Ordering::Relaxed);
                shared.sent.fetch_add(1, Ordering::Relaxed);
            }
        }
        if wrote && !blocked {
            match ws.flush() {
                Ok(()) => {}
                Err(tungstenite::Error::Io(e)) if e.kind() == ErrorKind::WouldBlock => {
                    blocked = true;
                }
                Err(e) => return format!("the connection failed: {e}"),
            }
        }
        // Wait for something to send (or, blocked, for the socket to drain a little).
        let out = client.outbox.lock().unwrap_or_else(|e| e.into_inner());
        if out.messages.is_empty() || blocked {
            let _ = client.wake.wait_timeout(out, Duration::from_millis(20));
        }
    }
}

/// A client's JSON operation; an error disconnects it.
fn on_text(shared: &Shared, client: &Client, text: &str) -> Result<(), String> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|_| "it sent text that is not JSON".to_string())?;
    let op = v
        .get("op")
        .and_then(|o| o.as_str())
        .ok_or("it sent JSON without an \"op\"")?;
    match op {
        "subscribe" => {
            let subs = v
                .get("subscriptions")
                .and_then(|s| s.as_array())
                .ok_or("subscribe without \"subscriptions\"")?;
            for s in subs {
                let (Some(id), Some(channel)) = (
                    s.get("id").and_then(|i| i.as_u64()),
                    s.get("channelId").and_then(|i| i.as_u64()),
                ) else {
                    return Err("a subscription without a numeric id and channelId".into());
                };
                let id = u32::try_from(id).map_err(|_| "a subscription id past 2^32")?;
                let channels = shared.channels.lock().unwrap_or_else(|e| e.into_inner());
                let Some(advertised) = channels.get(&channel) else {
                    client.control(status(
                        1,
                        &format!("channel {channel} is not advertised (any more)"),
                    ));
                    continue;
                };
                client
                    .subscriptions
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .entry(channel)
                    .or_default()
                    .push(id);
                if let Some((t, bytes)) = &advertised.latched {
                    client.push(message_data(id, *t, bytes), &shared.dropped);
                }
            }
        }
        "unsubscribe" => {
            let ids = v
                .get("subscriptionIds")
                .and_then(|s| s.as_array())
                .ok_or("unsubscribe without \"subscriptionIds\"")?;
            let mut subs = client
                .subscriptions
                .lock()
                .unwrap_or_else(|e| e.into_inner());
            for id in ids.iter().filter_map(|i| i.as_u64()) {
                for list in subs.values_mut() {
                    list.retain(|s| u64::from(*s) != id);
                }
            }
            subs.retain(|_, l| !l.is_empty());
        }
        op if UNSERVED_OPS.contains(&op) => {
            client.control(status(
                1,
                &format!("armrl's live view does not serve \"{op}\" (it offers no capabilities)"),
            ));
        }
        op => {
            let op: String = op.chars().take(40).collect();
            return Err(format!(
                "it sent \"{op}\", not an operation of the protocol"
            ));
        }
    }
    Ok(())
}

/// A `status` message (level 0 info, 1 warning, 2 error).
fn status(level: u8, message: &str) -> String {
    serde_json::json!({"op": "status", "level": level, "message": message}).to_string()
}

/// The protocol's binary `messageData`: opcode 1, subscription id, log time, payload.
fn message_data(subscription: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut f = Vec::with_capacity(13 + payload.len());
    f.push(1);
    f.extend_from_slice(&subscription.to_le_bytes());
    f.extend_from_slice(&log_time_ns.to_le_bytes());
    f.extend_from_slice(payload);
    f
}

fn advertisement(channel: &RawChannel) -> serde_json::Value {
    use base64::Engine as _;
    let id: u64 = channel.id().into();
    let (schema_name, schema_encoding, schema) = match channel.schema() {
        Some(s) => {
            // Binary schemas (protobuf's descriptor set) go as base64, text ones as they are.
            let text = matches!(
                s.encoding.as_str(),
                "jsonschema" | "ros1msg" | "ros2msg" | "ros2idl" | "omgidl"
            );
            let data = if text {
                String::from_utf8_lossy(&s.data).into_owned()
            } else {
                base64::engine::general_purpose::STANDARD.encode(&s.data)
            };
            (s.name.clone(), s.encoding.clone(), data)
        }
        None => (String::new(), String::new(), String::new()),
    };
    let mut a = serde_json::json!({
        "id": id,
        "topic": channel.topic(),
        "encoding": channel.message_encoding(),
        "schemaName": schema_name,
        "schema": schema,
    });
    if !schema_encoding.is_empty() {
        a["schemaEncoding"] = schema_encoding.into();
    }
    a
}

struct LiveSink(Arc<Shared>);

impl Sink for LiveSink {
    fn id(&self) -> SinkId {
        self.0.id
    }

    fn log(
        &self,
        channel: &RawChannel,
        msg: &[u8],
        metadata: &foxglove::Metadata,
    ) -> Result<(), FoxgloveError> {
        let shared = &self.0;
        let id: u64 = channel.id().into();
        let topic = channel.topic();
        let scene = topic.ends_with("/scene");
        if !shared
            .channels
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains_key(&id)
        {
            // A channel not served (published straight instead).
            return Ok(());
        }
        match arm_of(topic) {
            // With nobody watching, only the newest scene is kept, for the first to come.
            Some(_) if shared.connected.load(Ordering::Relaxed) == 0 => {
                if scene {
                    shared.latch(id, metadata.log_time, msg);
                }
            }
            Some(arm) => shared
                .players
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .entry(arm.to_string())
                .or_default()
                .add(scene, metadata.log_time, id, msg, &shared.passed_over),
            None if shared.connected.load(Ordering::Relaxed) == 0 => {}
            None => shared.deliver(id, metadata.log_time, msg, false),
        }
        Ok(())
    }

    fn add_channels(&self, channels: &[&Arc<RawChannel>]) -> Option<Vec<foxglove::ChannelId>> {
        let shared = &self.0;
        let direct = shared
            .direct_topics
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        let mut known = shared.channels.lock().unwrap_or_else(|e| e.into_inner());
        let mut new = Vec::new();
        for c in channels
            .iter()
            .filter(|c| !direct.iter().any(|t| t == c.topic()))
        {
            let a = advertisement(c);
            new.push(a.clone());
            known.insert(
                c.id().into(),
                Advertised {
                    json: a,
                    latched: None,
                },
            );
        }
        if !new.is_empty() {
            let text = serde_json::json!({"op": "advertise", "channels": new}).to_string();
            shared.broadcast(&text);
        }
        None
    }

    fn remove_channel(&self, channel: &RawChannel) {
        let shared = &self.0;
        let id: u64 = channel.id().into();
        shared
            .channels
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&id);
        let text = serde_json::json!({"op": "unadvertise", "channelIds": [id]}).to_string();
        for c in shared
            .clients
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            c.subscriptions
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .remove(&id);
            c.control(text.clone());
        }
    }

    fn auto_subscribe(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_data_is_opcode_subscription_time_payload() {
        let f = message_data(7, 0x0102_0304_0506_0708, b"xy");
        assert_eq!(f[0], 1);
        assert_eq!(&f[1..5], &7u32.to_le_bytes());
        assert_eq!(&f[5..13], &0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(&f[13..], b"xy");
    }

    #[test]
    fn addresses_parse_and_a_port_alone_is_loopback() {
        assert_eq!(
            parse_address("8765").unwrap(),
            "127.0.0.1:8765".parse().unwrap()
        );
        assert_eq!(
            parse_address("0.0.0.0:9000").unwrap(),
            "0.0.0.0:9000".parse().unwrap()
        );
        let e = parse_address("not an address").unwrap_err().to_string();
        assert!(e.contains("--live not an address"), "{e}");
        assert!(exposure_warning(&"127.0.0.1:1".parse().unwrap()).is_none());
        assert!(exposure_warning(&"0.0.0.0:1".parse().unwrap()).is_some());
    }

    #[test]
    fn arms_are_told_apart_from_the_runs_channels() {
        assert_eq!(arm_of("/tf"), Some(""));
        assert_eq!(arm_of("/camera/image"), Some(""));
        assert_eq!(arm_of("/actor3/scene"), Some("/actor3"));
        assert_eq!(arm_of("/episode"), None);
        assert_eq!(arm_of("/learner"), None);
        assert_eq!(arm_of("/actorx/tf"), None);
    }

    #[test]
    fn episodes_play_at_their_own_speed_and_the_newest_waits() {
        let over = AtomicU64::new(0);
        let played = AtomicU64::new(0);
        let mut p = Player::default();
        let ms = 1_000_000;
        // Episode A: a scene and three instants 100 ms apart, all arriving at once.
        p.add(true, 1000 * ms, 1, b"scene-a", &over);
        for k in 1..=3u64 {
            p.add(false, (1000 + 100 * k) * ms, 2, b"a", &over);
        }
        let t0 = Instant::now();
        let due = p.due(t0, &played);
        assert_eq!(due.len(), 1, "only the scene is due at once");
        assert_eq!(p.due(t0 + Duration::from_millis(150), &played).len(), 1);
        // Episodes B and C begin while A plays: B is passed over, C waits.
        p.add(true, 5000 * ms, 1, b"scene-b", &over);
        p.add(true, 9000 * ms, 1, b"scene-c", &over);
        p.add(false, 9050 * ms, 2, b"c", &over);
        assert_eq!(over.load(Ordering::Relaxed), 1);
        // A plays out at 300 ms; C's scene follows at once, its instant 50 ms later.
        let due = p.due(t0 + Duration::from_millis(310), &played);
        let names: Vec<&[u8]> = due.iter().map(|d| d.2.as_slice()).collect();
        assert_eq!(names, vec![&b"a"[..], &b"a"[..], &b"scene-c"[..]]);
        assert!(p.due(t0 + Duration::from_millis(320), &played).is_empty());
        assert_eq!(p.due(t0 + Duration::from_millis(370), &played).len(), 1);
        assert_eq!(played.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn a_full_outbox_drops_its_oldest_and_counts_them() {
        let c = Client {
            subscriptions: Mutex::default(),
            outbox: Mutex::default(),
            control: Mutex::default(),
            wake: Condvar::new(),
            dropped: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            gone: AtomicBool::new(false),
        };
        let total = AtomicU64::new(0);
        for i in 0..40u8 {
            c.push(vec![i; 1 << 20], &total);
        }
        {
            let out = c.outbox.lock().unwrap();
            assert!(out.bytes <= OUTBOX_BYTES);
            assert_eq!(out.messages.len(), 16);
            assert_eq!(out.messages.front().unwrap()[0], 24);
        }
        assert_eq!(total.load(Ordering::Relaxed), 24);
        assert_eq!(c.dropped.load(Ordering::Relaxed), 24);
        // Small messages: at most OUTBOX_MESSAGES of them.
        *c.outbox.lock().unwrap() = Outbox::default();
        for _ in 0..OUTBOX_MESSAGES + 10 {
            c.push(vec![0; 8], &total);
        }
        assert_eq!(c.outbox.lock().unwrap().messages.len(), OUTBOX_MESSAGES);
        assert_eq!(total.load(Ordering::Relaxed), 34);
    }
}
