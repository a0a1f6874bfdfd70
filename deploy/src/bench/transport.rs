//! `armrl bench transport`: steps per second and GB/s from 2 publisher processes into the
//! replay side, for a state step (the real 264-byte [`Step`] into the real [`StepRing`]) and
//! an image step (a 43,200-byte 160×90 RGB frame as the payload of its step message on the
//! real steps service, into a byte ring), beside two baselines measured in the same run: a loopback TCP stream of the same
//! messages, and a plain memory copy of the same bytes (the physical limit).
//!
//! iceoryx2 is measured with a polling receiver (drain, then yield) and with a sleeping one
//! (the publisher notifies an event after each send and the receiver blocks on it), because
//! waking an idle core costs tens of microseconds on virtual machines.

use super::median;
use anyhow::{Context, Result};
use armrl_proto::ipc::{self, RunShape};
use armrl_proto::{Step, step_flags};
use armrl_replay::buffer::StepRing;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Bytes of one 160×90 RGB frame.
pub const FRAME_BYTES: usize = 160 * 90 * 3;

/// An image-sized step: the state step header and one frame (what the visual task sends).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("armrl.bench.v1.FrameStep")]
pub struct FrameStep {
    /// The state part.
    pub step: Step,
    /// The frame, row-major RGB.
    pub frame: [u8; FRAME_BYTES],
}

/// Message kinds measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// The 264-byte state step.
    State,
    /// The 43 KB image-sized step.
    Image,
}

impl Kind {
    fn bytes(self) -> usize {
        match self {
            Kind::State => size_of::<Step>(),
            Kind::Image => size_of::<FrameStep>(),
        }
    }
    fn name(self) -> &'static str {
        match self {
            Kind::State => "state",
            Kind::Image => "image",
        }
    }
}

/// How the iceoryx2 receiver waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Receiver {
    /// Drain the subscriber, yield when empty.
    Polling,
    /// Block on an event the publisher raises after each send.
    Sleeping,
}

/// What one peer process is told.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[arg(long)]
    pub transport: String,
    #[arg(long)]
    pub target: String,
    #[arg(long, value_enum)]
    pub kind: Kind,
    #[arg(long)]
    pub count: u64,
    #[arg(long)]
    pub id: u32,
    #[arg(long)]
    pub start_ns: u128,
    #[arg(long)]
    pub notify: bool,
    #[arg(long)]
    pub batched: bool,
}

fn unix_ns() -> u128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos())
}

fn wait_until(start_ns: u128) {
    loop {
        let now = unix_ns();
        if now >= start_ns {
            return;
        }
        std::thread::sleep(Duration::from_nanos(
            ((start_ns - now) as u64).min(1_000_000),
        ));
    }
}

fn step(id: u32, i: u64) -> Step {
    let mut s = Step::zeroed();
    s.actor_id = id;
    s.episode_id = i / 300;
    s.t = (i % 300) as u32;
    s.flags = if s.t == 0 { step_flags::FIRST } else { 0 };
    s.obs_dim = 21;
    s.action_dim = 6;
    s.reward = -1.0;
    s.discount = 1.0;
    for (k, x) in s.observation[..21].iter_mut().enumerate() {
        *x = (i as f32 + k as f32) * 1e-3;
    }
    s
}

const SHAPE: RunShape = RunShape {
    n_actors: 2,
    step_buffer: 256,
};

fn event_service(
    node: &Node<ipc::Ipc>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Ipc>> {
    let n: ServiceName = format!("{name}/ev")
        .as_str()
        .try_into()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    node.service_builder(&n)
        .event()
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("event service: {e:?}"))
}

/// The publisher side, run in its own process.
pub fn peer(args: &PeerArgs) -> Result<()> {
    let bytes = args.kind.bytes();
    if args.transport == "tcp" {
        let mut stream = TcpStream::connect(&args.target).context("connect")?;
        let mut buf = vec![0u8; bytes];
        wait_until(args.start_ns);
        for i in 0..args.count {
            let s = step(args.id, i);
            let head = bytemuck::bytes_of(&s);
            buf[..head.len()].copy_from_slice(head);
            stream.write_all(&buf)?;
        }
        stream.flush()?;
        return Ok(());
    }
    let node = ipc::node(&format!("armrl-bench-peer-{}", args.id))?;
    let event = event_service(&node, &args.target)?;
    let notifier = event
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    match args.kind {
        Kind::State => {
            let svc = ipc::steps_service(&node, &args.target, &SHAPE)?;
            let publisher = svc
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .initial_max_slice_len(ipc::StepBatch::PAYLOAD_BYTES)
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            publisher
                .update_connections()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            wait_until(args.start_ns);
            // As an actor of a state task sends now: batches of up to 32 steps, each sent
            // when full or when its oldest step waited 1 ms; or, the baseline, one step per
            // sample (the step as header, no frame).
            let mut batch = ipc::StepBatch::default();
            for i in 0..args.count {
                let due = batch.push(step(args.id, i));
                if !args.batched || due || i + 1 == args.count {
                    batch.send(&publisher).map_err(|e| anyhow::anyhow!(e))?;
                    if args.notify {
                        notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                    }
                }
            }
        }
        Kind::Image => {
            // The real steps service, as an actor of the visual task sends: the step as the
            // header and the env's frame copied into the loaned payload.
            let svc = ipc::steps_service(&node, &format!("{}-img", args.target), &SHAPE)?;
            let publisher = svc
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .initial_max_slice_len(FRAME_BYTES)
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            publisher
                .update_connections()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let mut frame = vec![0u8; FRAME_BYTES];
            wait_until(args.start_ns);
            for i in 0..args.count {
                frame.fill((i % 251) as u8);
                let mut sample = publisher
                    .loan_slice_uninit(FRAME_BYTES)
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
                *sample.user_header_mut() = step(args.id, i);
                sample
                    .write_from_slice(&frame)
                    .send()
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
                if args.notify {
                    notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                }
            }
        }
    }
    // Keep the publisher alive until the receiver has drained its queue.
    std::thread::sleep(Duration::from_millis(500));
    Ok(())
}

/// The replay side of the state case: the real ring, two actors' steps.
struct Sink {
    kind: Kind,
    ring: StepRing,
    bytes: Vec<u8>,
    slot: usize,
}

impl Sink {
    const SLOTS: usize = 4096;

    fn new(kind: Kind) -> Self {
        Self {
            kind,
            ring: StepRing::new(if kind == Kind::State { 1 << 20 } else { 2 }, 21, 6),
            bytes: vec![
                0;
                if kind == Kind::Image {
                    Self::SLOTS * FRAME_BYTES
                } else {
                    0
                }
            ],
            slot: 0,
        }
    }

    fn state(&mut self, s: &Step) {
        let _ = self.ring.insert(s);
    }

    fn frame(&mut self, f: &[u8]) {
        let o = self.slot * FRAME_BYTES;
        self.bytes[o..o + FRAME_BYTES].copy_from_slice(&f[..FRAME_BYTES]);
        self.slot = (self.slot + 1) % Self::SLOTS;
    }

    fn raw(&mut self, msg: &[u8]) {
        match self.kind {
            Kind::State => {
                let s: Step = bytemuck::pod_read_unaligned(&msg[..size_of::<Step>()]);
                self.state(&s);
            }
            Kind::Image => self.frame(&msg[size_of::<Step>()..]),
        }
    }
}

fn spawn_peers(
    transport: &str,
    target: &str,
    kind: Kind,
    count: u64,
    (notify, batched): (bool, bool),
    start_ns: u128,
) -> Result<Vec<std::process::Child>> {
    let exe = std::env::current_exe()?;
    (0..2u32)
        .map(|id| {
            let mut cmd = std::process::Command::new(&exe);
            cmd.args([
                "bench",
                "transport-peer",
                "--transport",
                transport,
                "--target",
                target,
            ])
            .args([
                "--kind",
                kind.name(),
                "--count",
                &count.to_string(),
                "--id",
                &id.to_string(),
            ])
            .args(["--start-ns", &start_ns.to_string()]);
            if notify {
                cmd.arg("--notify");
            }
            if batched {
                cmd.arg("--batched");
            }
            cmd.spawn().context("cannot start a publisher process")
        })
        .collect()
}

fn finish(peers: Vec<std::process::Child>) -> Result<()> {
    for mut p in peers {
        let st = p.wait()?;
        anyhow::ensure!(st.success(), "a publisher process failed ({st})");
    }
    Ok(())
}

/// Receives 2 × `count` messages over iceoryx2 (state steps `batched` as actors send them);
/// returns seconds from the start signal.
fn run_iceoryx2(
    kind: Kind,
    count: u64,
    receiver: Receiver,
    batched: bool,
    tag: &str,
) -> Result<f64> {
    let node = ipc::node(&format!("armrl-bench-recv-{tag}"))?;
    let event = event_service(&node, tag)?;
    let listener = event
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut sink = Sink::new(kind);
    let total = 2 * count;
    let mut got = 0u64;
    let notify = receiver == Receiver::Sleeping;
    let start_ns = unix_ns() + 400_000_000;
    let wait = |listener: &iceoryx2::port::listener::Listener<ipc::Ipc>| -> Result<()> {
        match receiver {
            Receiver::Polling => std::thread::yield_now(),
            Receiver::Sleeping => {
                listener
                    .timed_wait(|_| {}, Duration::from_millis(100))
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            }
        }
        Ok(())
    };
    let peers;
    match kind {
        Kind::State => {
            let svc = ipc::steps_service(&node, tag, &SHAPE)?;
            let sub = svc
                .subscriber_builder()
                .buffer_size(SHAPE.step_buffer)
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            peers = spawn_peers("iceoryx2", tag, kind, count, (notify, batched), start_ns)?;
            while got < total {
                let mut any = false;
                while let Some(s) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                    // As replay takes them: one step, or a batch.
                    let steps = armrl_proto::steps_of(s.user_header(), s.payload())?;
                    for (step, _) in steps {
                        sink.state(&step);
                        got += 1;
                    }
                    any = true;
                }
                if !any {
                    wait(&listener)?;
                }
            }
        }
        Kind::Image => {
            let svc = ipc::steps_service(&node, &format!("{tag}-img"), &SHAPE)?;
            let sub = svc
                .subscriber_builder()
                .buffer_size(SHAPE.step_buffer)
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            peers = spawn_peers("iceoryx2", tag, kind, count, (notify, false), start_ns)?;
            while got < total {
                let mut any = false;
                while let Some(s) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                    sink.frame(s.payload());
                    got += 1;
                    any = true;
                }
                if !any {
                    wait(&listener)?;
                }
            }
        }
    }
    let secs = (unix_ns() - start_ns) as f64 / 1e9;
    finish(peers)?;
    Ok(secs)
}

/// One TCP stream's receive state: where the message in progress lands.
struct TcpInbox {
    stream: TcpStream,
    received: u64,
    /// Bytes of the message in progress received so far.
    pos: usize,
    /// State steps: a staging buffer that whole messages are parsed from. Image steps: the
    /// header only (the frame is read straight into its ring slot).
    buf: Vec<u8>,
    filled: usize,
    slot: usize,
}

/// The same messages over two loopback TCP streams into one receiving thread, as a replay
/// service built on sockets would do it: non-blocking reads of whichever stream has data,
/// each byte copied once from the kernel into the ring (frames) or a staging buffer (state
/// steps, which arrive many per read).
fn run_tcp(kind: Kind, count: u64) -> Result<f64> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let addr = listener.local_addr()?.to_string();
    let start_ns = unix_ns() + 400_000_000;
    let peers = spawn_peers("tcp", &addr, kind, count, (false, false), start_ns)?;
    let mut sink = Sink::new(kind);
    let mut inboxes = Vec::new();
    for _ in 0..2 {
        let (stream, _) = listener.accept()?;
        stream.set_nonblocking(true)?;
        inboxes.push(TcpInbox {
            stream,
            received: 0,
            pos: 0,
            buf: vec![
                0;
                if kind == Kind::State {
                    1 << 16
                } else {
                    size_of::<Step>()
                }
            ],
            filled: 0,
            slot: 0,
        });
    }
    let msg = kind.bytes();
    let head = size_of::<Step>();
    while inboxes.iter().any(|b| b.received < count) {
        let mut progress = false;
        for b in inboxes.iter_mut().filter(|b| b.received < count) {
            let r = match kind {
                Kind::State => b.stream.read(&mut b.buf[b.filled..]),
                Kind::Image if b.pos < head => b.stream.read(&mut b.buf[b.pos..head]),
                Kind::Image => {
                    let o = b.slot * FRAME_BYTES + (b.pos - head);
                    let end = b.slot * FRAME_BYTES + FRAME_BYTES;
                    b.stream.read(&mut sink.bytes[o..end])
                }
            };
            let n = match r {
                Ok(0) => anyhow::bail!("a TCP publisher closed its stream early"),
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(e) => return Err(e.into()),
            };
            progress = true;
            match kind {
                Kind::State => {
                    b.filled += n;
                    let whole = b.filled / msg * msg;
                    for m in b.buf[..whole].chunks_exact(msg) {
                        sink.raw(m);
                        b.received += 1;
                    }
                    b.buf.copy_within(whole..b.filled, 0);
                    b.filled -= whole;
                }
                Kind::Image => {
                    if b.pos == 0 {
                        b.slot = sink.slot;
                        sink.slot = (sink.slot + 1) % Sink::SLOTS;
                    }
                    b.pos += n;
                    if b.pos == msg {
                        b.pos = 0;
                        b.received += 1;
                    }
                }
            }
        }
        if !progress {
            std::thread::yield_now();
        }
    }
    let secs = (unix_ns() - start_ns) as f64 / 1e9;
    finish(peers)?;
    Ok(secs)
}

/// The same bytes copied into the same kind of ring, in one process.
fn run_memcpy(kind: Kind, count: u64) -> f64 {
    let mut sink = Sink::new(kind);
    let src: Vec<u8> = (0..kind.bytes()).map(|i| i as u8).collect();
    let steps: Vec<Step> = (0..1024).map(|i| step(0, i)).collect();
    let t0 = Instant::now();
    for i in 0..2 * count {
        match kind {
            Kind::State => sink.state(std::hint::black_box(&steps[(i % 1024) as usize])),
            Kind::Image => sink.frame(std::hint::black_box(&src[size_of::<Step>()..])),
        }
    }
    t0.elapsed().as_secs_f64()
}

/// Options of `armrl bench transport`.
#[derive(Debug, Clone, clap::Args)]
pub struct TransportArgs {
    /// State steps per publisher.
    #[arg(long, default_value_t = 200_000)]
    pub state_count: u64,
    /// Image-sized steps per publisher.
    #[arg(long, default_value_t = 20_000)]
    pub image_count: u64,
    /// Repetitions of each case (the median is reported).
    #[arg(long, default_value_t = 3)]
    pub reps: usize,
    /// Between two simulated hosts instead (network namespaces, root): through the
    /// gateways and Zenoh beside plain TCP on the same link, with weights delivery
    /// latency for the state and the visual policy.
    #[arg(long)]
    pub across_hosts: bool,
    /// Print JSON only.
    #[arg(long)]
    pub json: bool,
}

/// Runs every case on this host and prints the table (`--across-hosts` is
/// [`super::across::run`]'s).
pub fn run(args: &TransportArgs) -> Result<()> {
    let mut report = Vec::new();
    let pid = std::process::id();
    for kind in [Kind::State, Kind::Image] {
        let count = if kind == Kind::State {
            args.state_count
        } else {
            args.image_count
        };
        let msgs = 2.0 * count as f64;
        let gb = msgs * kind.bytes() as f64 / 1e9;
        let measure = |label: &str, f: &mut dyn FnMut(usize) -> Result<f64>| -> Result<f64> {
            let mut secs = Vec::new();
            for rep in 0..args.reps {
                secs.push(f(rep).with_context(|| format!("{} / {label}", kind.name()))?);
            }
            Ok(median(&mut secs))
        };
        let poll = measure("iceoryx2 polling", &mut |rep| {
            run_iceoryx2(
                kind,
                count,
                Receiver::Polling,
                false,
                &format!("bench-{pid}-{}-p{rep}", kind.name()),
            )
        })?;
        // State steps as actors send them now: batched (see `ipc::StepBatch`).
        let batched = match kind {
            Kind::State => Some(measure("iceoryx2 batched", &mut |rep| {
                run_iceoryx2(
                    kind,
                    count,
                    Receiver::Polling,
                    true,
                    &format!("bench-{pid}-{}-b{rep}", kind.name()),
                )
            })?),
            Kind::Image => None,
        };
        let sleep = measure("iceoryx2 sleeping", &mut |rep| {
            run_iceoryx2(
                kind,
                count,
                Receiver::Sleeping,
                false,
                &format!("bench-{pid}-{}-s{rep}", kind.name()),
            )
        })?;
        let tcp = measure("tcp", &mut |_| run_tcp(kind, count))?;
        let copy = measure("memcpy", &mut |_| Ok(run_memcpy(kind, count)))?;
        let row = |name: &str, s: f64| {
            serde_json::json!({
                "kind": kind.name(), "message_bytes": kind.bytes(), "path": name,
                "steps_per_s": msgs / s, "gb_per_s": gb / s,
                "vs_tcp": tcp / s, "vs_memcpy": copy / s,
            })
        };
        report.push(row("iceoryx2-polling", poll));
        if let Some(b) = batched {
            report.push(row("iceoryx2-batched", b));
        }
        report.push(row("iceoryx2-sleeping", sleep));
        report.push(row("tcp-loopback", tcp));
        report.push(row("memcpy", copy));
    }
    if args.json {
        println!("{}", serde_json::Value::Array(report));
        return Ok(());
    }
    println!(
        "2 publisher processes → 1 receiver writing into the replay-side ring ({} repetitions, median):",
        args.reps
    );
    println!(
        "{:<6} {:>8}  {:<18} {:>12} {:>8} {:>8} {:>10}",
        "kind", "bytes", "path", "steps/s", "GB/s", "× TCP", "× memcpy"
    );
    for r in &report {
        println!(
            "{:<6} {:>8}  {:<18} {:>12.0} {:>8.2} {:>8.2} {:>10.2}",
            r["kind"].as_str().unwrap_or(""),
            r["message_bytes"].as_u64().unwrap_or(0),
            r["path"].as_str().unwrap_or(""),
            r["steps_per_s"].as_f64().unwrap_or(0.0),
            r["gb_per_s"].as_f64().unwrap_or(0.0),
            r["vs_tcp"].as_f64().unwrap_or(0.0),
            r["vs_memcpy"].as_f64().unwrap_or(0.0),
        );
    }
    println!(
        "replay uses the polling receiver with a short sleep when idle (see replay/src/service.rs)."
    );
    Ok(())
}
