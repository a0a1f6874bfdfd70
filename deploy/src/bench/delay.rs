//! A TCP forwarder that delays every byte by a fixed time in each direction and, at random,
//! stalls a direction for a while: added link delay and the stalls of a lossy link where the
//! kernel has no `netem` (the across-hosts tests and benchmarks). Each connection accepted on
//! the listening address is joined to a new connection to the target; a reader thread per
//! direction stamps what it reads, a writer thread sends it when its time comes, so the delay
//! holds at any rate the link carries.
//!
//! With `--udp` it forwards datagrams instead (QUIC's), dropping a share of them each way:
//! each sender address gets its own socket towards the target, and what comes back on it
//! goes back to that sender.

use anyhow::{Context, Result};
use armrl::hosts::Link;
use rand::{Rng, SeedableRng};
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// What `armrl bench delay-proxy` is asked.
#[derive(Debug, Clone, clap::Args)]
pub struct DelayProxyArgs {
    /// Address to accept on, e.g. 10.0.1.1:7448.
    #[arg(long)]
    pub listen: String,
    /// Address to forward to, e.g. 127.0.0.1:7447.
    #[arg(long)]
    pub to: String,
    /// Delay each way, ms.
    #[arg(long, default_value_t = 0)]
    pub delay_ms: u64,
    /// The share of reads (up to 64 KiB each) held STALL_MS more, with everything
    /// behind them, each way, %.
    #[arg(long, default_value_t = 0.0)]
    pub stall_percent: f64,
    /// How long a stalled read is held, ms.
    #[arg(long, default_value_t = 200)]
    pub stall_ms: u64,
    /// The share of datagrams dropped each way, % (with --udp).
    #[arg(long, default_value_t = 0.0)]
    pub loss_percent: f64,
    /// Forward UDP datagrams (a QUIC link) instead of TCP connections.
    #[arg(long)]
    pub udp: bool,
    /// Seed of the stalls and losses.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `armrl bench delay-proxy`: [`run`] with the link its arguments describe.
pub fn proxy(args: &DelayProxyArgs) -> Result<()> {
    let link = Link {
        delay_ms: args.delay_ms,
        stall_percent: args.stall_percent,
        stall_ms: args.stall_ms,
        loss_percent: args.loss_percent,
    };
    if args.udp {
        run_udp(&args.listen, &args.to, &link, args.seed)
    } else if link.loss_percent > 0.0 {
        anyhow::bail!(
            "--loss-percent {}: a TCP stream loses no bytes (its stalls are --stall-percent); add --udp to drop datagrams",
            link.loss_percent
        )
    } else {
        run(&args.listen, &args.to, &link, args.seed)
    }
}

/// Forwards datagrams sent to `listen` to `target` through `link` (delay; a share of them
/// dropped, drawn from `seed`), and the target's answers back, until killed.
pub fn run_udp(listen: &str, target: &str, link: &Link, seed: u64) -> Result<()> {
    use std::collections::HashMap;
    use std::net::{SocketAddr, UdpSocket};
    use std::sync::Arc;
    link.check().map_err(anyhow::Error::msg)?;
    let front = Arc::new(
        UdpSocket::bind(listen).with_context(|| format!("cannot listen on {listen} (UDP)"))?,
    );
    eprintln!("armrl: forwarding datagrams {listen} -> {target}: {link}");
    // One way's datagrams, each sent at its due time unless dropped.
    let lane = |seed: u64| {
        let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>, Arc<UdpSocket>, Option<SocketAddr>)>();
        std::thread::spawn(move || {
            for (due, datagram, socket, to) in rx {
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                let _ = match to {
                    Some(to) => socket.send_to(&datagram, to),
                    None => socket.send(&datagram),
                };
            }
        });
        (tx, rand::rngs::StdRng::seed_from_u64(seed))
    };
    let delay = Duration::from_millis(link.delay_ms);
    let loss = link.loss_percent / 100.0;
    let (up, mut up_rng) = lane(seed);
    let mut backs: HashMap<SocketAddr, Arc<UdpSocket>> = HashMap::new();
    let mut buf = vec![0u8; 64 << 10];
    let mut next_seed = seed + 1;
    loop {
        let (n, from) = front.recv_from(&mut buf)?;
        let back = match backs.get(&from) {
            Some(b) => b.clone(),
            None => {
                let b = Arc::new(UdpSocket::bind("0.0.0.0:0")?);
                b.connect(target)
                    .with_context(|| format!("cannot reach {target} (UDP)"))?;
                // The target's answers to this sender, back to it.
                let (down, mut rng) = lane(next_seed);
                next_seed += 1;
                let (socket, front) = (b.clone(), front.clone());
                std::thread::spawn(move || {
                    let mut buf = vec![0u8; 64 << 10];
                    loop {
                        let n = match socket.recv(&mut buf) {
                            Ok(n) => n,
                            // The target not listening (yet, or while it restarts).
                            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                                continue;
                            }
                            Err(_) => break,
                        };
                        if loss > 0.0 && rng.random_bool(loss) {
                            continue;
                        }
                        let out = (
                            Instant::now() + delay,
                            buf[..n].to_vec(),
                            front.clone(),
                            Some(from),
                        );
                        if down.send(out).is_err() {
                            break;
                        }
                    }
                });
                backs.insert(from, b.clone());
                b
            }
        };
        if loss > 0.0 && up_rng.random_bool(loss) {
            continue;
        }
        let _ = up.send((Instant::now() + delay, buf[..n].to_vec(), back, None));
    }
}

/// Forwards connections to `listen` to `target` through `link`, until killed; `seed` draws
/// the stalls (each direction of each connection its own stream).
pub fn run(listen: &str, target: &str, link: &Link, seed: u64) -> Result<()> {
    link.check().map_err(anyhow::Error::msg)?;
    let listener =
        TcpListener::bind(listen).with_context(|| format!("cannot listen on {listen}"))?;
    eprintln!("armrl: forwarding {listen} -> {target}: {link}");
    let mut stream = seed;
    for conn in listener.incoming() {
        let Ok(inbound) = conn else { continue };
        let Ok(outbound) = TcpStream::connect(target) else {
            eprintln!("armrl: cannot connect to {target}; connection dropped");
            continue;
        };
        for s in [&inbound, &outbound] {
            let _ = s.set_nodelay(true);
        }
        let (a, b) = (inbound.try_clone()?, outbound.try_clone()?);
        let (up, down) = (link.clone(), link.clone());
        let (s_up, s_down) = (stream, stream + 1);
        stream += 2;
        std::thread::spawn(move || pipe(inbound, outbound, &up, s_up));
        std::thread::spawn(move || pipe(b, a, &down, s_down));
    }
    Ok(())
}

/// Copies `from` to `to`, each chunk `link.delay_ms` after it was read; a chunk that stalls
/// (`link.stall_percent` of them) is held `link.stall_ms` more, and every later chunk
/// behind it, as a lost segment holds a TCP stream until it is sent again.
fn pipe(mut from: TcpStream, mut to: TcpStream, link: &Link, seed: u64) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let writer = std::thread::spawn(move || {
        for (due, chunk) in rx {
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            if to.write_all(&chunk).is_err() {
                break;
            }
        }
        let _ = to.shutdown(Shutdown::Write);
    });
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let delay = Duration::from_millis(link.delay_ms);
    let stall = Duration::from_millis(link.stall_ms);
    // Chunks leave in order: a stalled chunk's due time holds back the ones after it.
    let mut last_due = Instant::now();
    let mut buf = vec![0u8; 64 << 10];
    while let Ok(n) = from.read(&mut buf) {
        if n == 0 {
            break;
        }
        let mut due = Instant::now() + delay;
        if link.stall_percent > 0.0 && rng.random_bool(link.stall_percent / 100.0) {
            due += stall;
        }
        last_due = last_due.max(due);
        if tx.send((last_due, buf[..n].to_vec())).is_err() {
            break;
        }
    }
    drop(tx);
    let _ = writer.join();
    let _ = from.shutdown(Shutdown::Read);
}
