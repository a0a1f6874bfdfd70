//! `armrl bench link-stress`: large messages both ways at once over one Zenoh link, for
//! minutes. This is the pattern of upstream eclipse-zenoh/zenoh#2557: in Zenoh 1.10.2 the
//! TLS-over-TCP link reads and writes one rustls stream from two tasks, and the process
//! dies with SIGILL. Here the pattern runs on the QUIC link with mutual TLS that armrl uses
//! across hosts, then on plain TCP in the same run for the ratio. Both ends are sessions of
//! this process over loopback: a learner host's router and an actor host's client, each
//! with its run certificates. Every message is checked whole (a CRC-32C of its body) and in
//! order (its counter). The process dying is the failure the run looks for; a corrupt or
//! missing message is counted and fails it too.

use anyhow::{Context, Result};
use armrl_gateway::session::{self, Endpoint};
use armrl_gateway::{Credentials, Secret};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;

/// Options of `armrl bench link-stress`.
#[derive(Debug, Clone, clap::Args)]
pub struct LinkStressArgs {
    /// Minutes of traffic on the QUIC link.
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// Minutes of the same traffic on plain TCP afterwards (the baseline); 0 leaves it out.
    #[arg(long, default_value_t = 1.0)]
    pub tcp_minutes: f64,
    /// Size of each message, KiB (the size of a weights message of the visual reacher is
    /// some 1,000 KiB).
    #[arg(long, default_value_t = 1024)]
    pub message_kib: usize,
    /// UDP/TCP port on 127.0.0.1.
    #[arg(long, default_value_t = 17447)]
    pub port: u16,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

/// One direction's counts.
#[derive(Debug, Default)]
struct Way {
    messages: AtomicU64,
    bytes: AtomicU64,
    corrupt: AtomicU64,
    out_of_order: AtomicU64,
}

/// One scheme's figures.
#[derive(Debug, Clone, serde::Serialize)]
struct Figures {
    endpoint: String,
    seconds: f64,
    messages_to_actor_host: u64,
    messages_to_learner_host: u64,
    mb_per_s_to_actor_host: f64,
    mb_per_s_to_learner_host: f64,
    corrupt: u64,
    out_of_order: u64,
}

/// A message: its counter, the CRC-32C of its body, the body (a pattern of the counter).
fn message(seq: u64, len: usize) -> Vec<u8> {
    let mut body = vec![0u8; len];
    let mut x = seq.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    for chunk in body.chunks_mut(8) {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        chunk.copy_from_slice(&x.to_le_bytes()[..chunk.len()]);
    }
    let mut out = Vec::with_capacity(12 + len);
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&crc32c::crc32c(&body).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

/// Checks a received message against the counter `expected` (`None` before the first: the
/// messages sent before the link's routes were up are not waited for); the next expected.
fn check(bytes: &[u8], expected: Option<u64>, way: &Way) -> Option<u64> {
    let ok = bytes.len() >= 12 && crc32c::crc32c(&bytes[12..]).to_le_bytes() == bytes[8..12];
    if !ok {
        way.corrupt.fetch_add(1, Ordering::Relaxed);
        return expected.map(|e| e + 1);
    }
    let seq = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
    if expected.is_some_and(|e| seq != e) {
        way.out_of_order.fetch_add(1, Ordering::Relaxed);
    }
    way.messages.fetch_add(1, Ordering::Relaxed);
    way.bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
    Some(seq + 1)
}

/// Sends messages of `len` bytes on `key` from `from` until `stop`, and receives the other
/// way's on `back` into `way`, each on a thread of its own.
fn both_ways(
    from: &zenoh::Session,
    key: &str,
    back: &str,
    len: usize,
    stop: &Arc<AtomicBool>,
    way: &Arc<Way>,
) -> Result<Vec<std::thread::JoinHandle<()>>> {
    let publisher = from
        .declare_publisher(key.to_owned())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("publisher {key}: {e}"))?;
    let subscriber = from
        .declare_subscriber(back.to_owned())
        .with(FifoChannel::new(16))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscriber {back}: {e}"))?;
    let (stop_tx, stop_rx) = (stop.clone(), stop.clone());
    let way = way.clone();
    let send = std::thread::spawn(move || {
        let mut seq = 0;
        while !stop_tx.load(Ordering::Relaxed) {
            if publisher.put(message(seq, len)).wait().is_err() {
                break;
            }
            seq += 1;
        }
    });
    let receive = std::thread::spawn(move || {
        let mut expected = None;
        while !stop_rx.load(Ordering::Relaxed) {
            if let Ok(Some(sample)) = subscriber.recv_timeout(Duration::from_millis(100)) {
                expected = check(&sample.payload().to_bytes(), expected, &way);
            }
        }
    });
    Ok(vec![send, receive])
}

/// The traffic of one scheme for `seconds`.
fn stress(
    endpoint: &Endpoint,
    secret: &Secret,
    tls: Option<(&Credentials, &Credentials)>,
    seconds: f64,
    len: usize,
    quiet: bool,
) -> Result<Figures> {
    let learner = session::listen_with(endpoint, secret, tls.map(|t| t.0))?;
    let actor = session::connect_with(endpoint, secret, Duration::from_secs(30), tls.map(|t| t.1))?;
    let stop = Arc::new(AtomicBool::new(false));
    let (to_actor, to_learner) = (Arc::new(Way::default()), Arc::new(Way::default()));
    let (down, up) = ("armrl/stress/down", "armrl/stress/up");
    let mut threads = both_ways(&learner, down, up, len, &stop, &to_learner)?;
    threads.extend(both_ways(&actor, up, down, len, &stop, &to_actor)?);
    let t0 = Instant::now();
    let mut next = 10.0;
    while t0.elapsed().as_secs_f64() < seconds {
        std::thread::sleep(Duration::from_millis(200));
        let t = t0.elapsed().as_secs_f64();
        if !quiet && t >= next {
            next += 10.0;
            eprintln!(
                "bench link-stress: {endpoint} [{t:6.0} s] {} messages to the actor host, {} to the learner host, {} corrupt, {} out of order",
                to_actor.messages.load(Ordering::Relaxed),
                to_learner.messages.load(Ordering::Relaxed),
                to_actor.corrupt.load(Ordering::Relaxed)
                    + to_learner.corrupt.load(Ordering::Relaxed),
                to_actor.out_of_order.load(Ordering::Relaxed)
                    + to_learner.out_of_order.load(Ordering::Relaxed),
            );
        }
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let snapshot = |w: &Way| {
        (
            w.messages.load(Ordering::Relaxed),
            w.bytes.load(Ordering::Relaxed) as f64 / elapsed / 1e6,
        )
    };
    let (down_n, down_mb) = snapshot(&to_actor);
    let (up_n, up_mb) = snapshot(&to_learner);
    stop.store(true, Ordering::Relaxed);
    // Closing the sessions ends a send blocked on a full link.
    session::close(actor);
    session::close(learner);
    for t in threads {
        let _ = t.join();
    }
    Ok(Figures {
        endpoint: endpoint.to_string(),
        seconds: elapsed,
        messages_to_actor_host: down_n,
        messages_to_learner_host: up_n,
        mb_per_s_to_actor_host: down_mb,
        mb_per_s_to_learner_host: up_mb,
        corrupt: to_actor.corrupt.load(Ordering::Relaxed)
            + to_learner.corrupt.load(Ordering::Relaxed),
        out_of_order: to_actor.out_of_order.load(Ordering::Relaxed)
            + to_learner.out_of_order.load(Ordering::Relaxed),
    })
}

/// `armrl bench link-stress`.
pub fn run(args: &LinkStressArgs) -> Result<()> {
    anyhow::ensure!(args.message_kib > 0, "--message-kib must be at least 1");
    let (dir, secret_path) = super::scratch_with_secret("link-stress")?;
    let secret = Secret::read(&secret_path)?;
    let (learner, join) =
        armrl_gateway::certs::make_run(&dir.join("certs"), "link-stress", &["127.0.0.1".into()])?;
    let len = args.message_kib << 10;
    let quic: Endpoint = format!("quic/127.0.0.1:{}", args.port).parse()?;
    let quic = stress(
        &quic,
        &secret,
        Some((&learner, &join)),
        args.minutes * 60.0,
        len,
        args.json,
    )
    .context("the QUIC link")?;
    let tcp = if args.tcp_minutes > 0.0 {
        let tcp: Endpoint = format!("tcp/127.0.0.1:{}", args.port).parse()?;
        Some(
            stress(&tcp, &secret, None, args.tcp_minutes * 60.0, len, args.json)
                .context("the TCP link")?,
        )
    } else {
        None
    };
    let _ = std::fs::remove_dir_all(&dir);
    let rate = |f: &Figures| f.mb_per_s_to_actor_host + f.mb_per_s_to_learner_host;
    let ratio = tcp.as_ref().map(|t| rate(&quic) / rate(t).max(1e-9));
    let failed =
        quic.corrupt + quic.out_of_order + tcp.as_ref().map_or(0, |t| t.corrupt + t.out_of_order);
    let report = serde_json::json!({
        "cpu": crate::bench::cpu_name(),
        "message_kib": args.message_kib,
        "quic": quic,
        "tcp": tcp,
        "quic_over_tcp_throughput": ratio,
        "survived": true,
        "messages_bad": failed,
    });
    if args.json {
        println!("{report}");
    } else {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    anyhow::ensure!(
        failed == 0,
        "{failed} messages arrived corrupt or out of order"
    );
    Ok(())
}
