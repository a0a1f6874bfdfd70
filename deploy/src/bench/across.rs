//! `armrl bench transport --across-hosts`: steps per second and GB/s from an actor host into
//! the learner host through the gateways (iceoryx2 → Zenoh over TCP → iceoryx2), beside a
//! plain TCP stream of the same messages between the same two simulated hosts (network
//! namespaces joined by a veth pair, see [`armrl::hosts`]), for state and image steps; and
//! how long the newest weights take from the learner host's weights service to the actor
//! host's, for the state policy and the visual policy, while the steps flow.
//!
//! The learner host's side is a sink in place of replay: it counts the steps it receives
//! and acknowledges them in replay's status, as replay does, so the actor host's gateway
//! lets its kept steps go.

use super::transport::{FRAME_BYTES, Kind};
use anyhow::{Context, Result};
use armrl_gateway::{ActorLink, ActorOptions, Endpoint, LearnerLink, RunFacts, RunOffer, Secret};
use armrl_proto::ipc::{self, RunShape};
use armrl_proto::{ReplayStatus, Step, WeightsHeader};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::io::Read;
use std::net::TcpListener;
use std::path::{Path, PathBuf};

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// What a sink or source process of the bench is asked (a hidden subcommand).
#[derive(Debug, Clone, clap::Args)]
pub struct SideArgs {
    /// `sink` or `source`.
    #[arg(long)]
    pub side: String,
    /// `tcp` or `zenoh`.
    #[arg(long)]
    pub transport: String,
    /// Where to listen (sink) or connect (source).
    #[arg(long)]
    pub address: String,
    /// The credentials (zenoh).
    #[arg(long)]
    pub secret_file: Option<PathBuf>,
    /// The run's certificates, as `armrl certs new` writes them (zenoh on a quic/ address).
    #[arg(long)]
    pub certs: Option<PathBuf>,
    /// Message kind.
    #[arg(long, value_enum)]
    pub kind: Kind,
    /// Messages.
    #[arg(long)]
    pub count: u64,
    /// f32s of the weights the sink publishes (zenoh).
    #[arg(long, default_value_t = 0)]
    pub weights_floats: usize,
}

/// Runs one side of the bench: the sink or the source.
pub fn side(args: &SideArgs) -> Result<()> {
    if args.side == "sink" {
        sink(args)
    } else {
        source(args)
    }
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn frame_bytes(kind: Kind) -> usize {
    match kind {
        Kind::State => 0,
        Kind::Image => FRAME_BYTES,
    }
}

const RUN_ID: &str = "bench-across";

fn shape() -> RunShape {
    RunShape {
        n_actors: 1,
        step_buffer: 1024,
    }
}

/// The learner host's side: receives `count` steps and prints, as JSON, the time from the
/// first to the last.
pub fn sink(args: &SideArgs) -> Result<()> {
    let bytes_per = size_of::<Step>() + frame_bytes(args.kind);
    if args.transport == "tcp" {
        let listener = TcpListener::bind(&args.address)?;
        eprintln!("listening");
        let (mut stream, _) = listener.accept()?;
        let total = bytes_per as u64 * args.count;
        let mut buf = vec![0u8; 1 << 20];
        let (mut got, mut first) = (0u64, None);
        while got < total {
            let n = stream.read(&mut buf)?;
            anyhow::ensure!(n > 0, "the TCP source closed after {got} of {total} bytes");
            first.get_or_insert_with(Instant::now);
            got += n as u64;
        }
        let elapsed = first.map_or(0.0, |t| t.elapsed().as_secs_f64());
        println!(
            "{}",
            serde_json::json!({ "received": args.count, "elapsed_s": elapsed })
        );
        return Ok(());
    }
    let endpoint: Endpoint = args.address.parse()?;
    let secret = Secret::read(args.secret_file.as_deref().context("--secret-file")?)?;
    let tls = match &args.certs {
        Some(dir) => Some(armrl_gateway::Credentials::learner_in(dir)?),
        None => None,
    };
    let session = armrl_gateway::session::listen_with(&endpoint, &secret, tls.as_ref())?;
    let facts = RunFacts {
        run_id: RUN_ID.into(),
        services: RUN_ID.into(),
        shape: shape(),
        frame_bytes: frame_bytes(args.kind),
    };
    let offer = RunOffer {
        run_id: RUN_ID.into(),
        experiment_yaml: String::new(),
        context: serde_json::json!({ "frame_bytes": facts.frame_bytes }),
        first_actor_id: 0,
        actors: 0,
    };
    let dir = std::env::temp_dir().join(format!("armrl-bench-sink-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let link = LearnerLink::start(session, facts.clone(), offer, 0, dir.clone())?;
    let node = ipc::node("armrl-bench-sink")?;
    let steps = ipc::steps_service(&node, RUN_ID, &facts.shape)?
        .subscriber_builder()
        .buffer_size(facts.shape.step_buffer)
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let status = ipc::replay_status_service(&node, RUN_ID, &facts.shape)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let weights = ipc::weights_service(&node, RUN_ID, &facts.shape)?
        .publisher_builder()
        .initial_max_slice_len(args.weights_floats.max(1))
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    eprintln!("listening");
    let values = vec![0.5f32; args.weights_floats];
    let mut st = ReplayStatus::zeroed();
    st.epoch = 1;
    st.insert_credit = i64::MAX / 2;
    let (mut received, mut first, mut last) = (0u64, None, None);
    let (mut version, mut weights_at, mut status_at) = (0u64, Instant::now(), Instant::now());
    let mut done_at: Option<Instant> = None;
    loop {
        while let Some(s) = steps.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            // As replay takes them: one step, or a batch of state steps.
            for (h, _) in armrl_proto::steps_of(s.user_header(), s.payload())? {
                first.get_or_insert_with(Instant::now);
                received += 1;
                let id = h.actor_id as usize % armrl_proto::MAX_ACTORS;
                st.next_seq_per_actor[id] = u64::from(h.seq) + 1;
                st.received_seq_per_actor[id] = u64::from(h.seq) + 1;
                st.inserts_total = received;
                if received == args.count {
                    last = Some(Instant::now());
                    done_at = Some(Instant::now());
                }
            }
        }
        if status_at.elapsed() >= Duration::from_millis(1) {
            status.send_copy(st).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            status_at = Instant::now();
        }
        if weights_at.elapsed() >= Duration::from_millis(20) && args.weights_floats > 0 {
            version += 1;
            let mut w = weights
                .loan_slice_uninit(values.len())
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            *w.user_header_mut() = WeightsHeader {
                version,
                layout_hash: 0,
                // The bench's stamp: when the weights left the learner host.
                updates: unix_ns(),
                param_count: values.len() as u32,
                reserved: 0,
            };
            w.write_from_slice(&values)
                .send()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            weights_at = Instant::now();
        }
        // Acknowledged and the source told, then out.
        if done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(2)) {
            break;
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    let elapsed = match (first, last) {
        (Some(f), Some(l)) => (l - f).as_secs_f64(),
        _ => f64::NAN,
    };
    let counts = link.close();
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "{}",
        serde_json::json!({
            "received": received,
            "elapsed_s": elapsed,
            "repeats_skipped": counts.repeats_skipped,
            "batches_out_of_order": counts.batches_out_of_order,
        })
    );
    Ok(())
}

/// The actor host's side (zenoh): publishes `count` steps into its gateway as fast as it
/// takes them, measures each weights version's delivery, and prints them as JSON.
pub fn source(args: &SideArgs) -> Result<()> {
    let endpoint: Endpoint = args.address.parse()?;
    let secret = Secret::read(args.secret_file.as_deref().context("--secret-file")?)?;
    let tls = match &args.certs {
        Some(dir) => Some(armrl_gateway::Credentials::join_in(dir)?),
        None => None,
    };
    let session = armrl_gateway::session::connect_with(
        &endpoint,
        &secret,
        Duration::from_secs(30),
        tls.as_ref(),
    )?;
    let hello = armrl_gateway::hello::ask(
        &session,
        &endpoint,
        "bench-source",
        1,
        Duration::from_secs(30),
    )?;
    let facts = RunFacts {
        run_id: hello.offer.run_id.clone(),
        services: hello.offer.run_id.clone(),
        shape: shape(),
        frame_bytes: frame_bytes(args.kind),
    };
    let link = ActorLink::start(
        session,
        facts.clone(),
        "bench-source",
        hello.offer.first_actor_id,
        ActorOptions {
            realtime: false,
            max_unacked_bytes: 256 << 20,
            resend_after: Duration::from_secs(1),
        },
    )?;
    let node = ipc::node("armrl-bench-source")?;
    let publisher = ipc::steps_service(&node, &facts.run_id, &facts.shape)?
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .initial_max_slice_len(facts.frame_bytes.max(ipc::StepBatch::PAYLOAD_BYTES))
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let weights = ipc::weights_service(&node, &facts.run_id, &facts.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let t0 = Instant::now();
    while !link.replay_heard() {
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(30),
            "no status from the sink"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // The gateway's steps subscriber exists once a status came through.
    std::thread::sleep(Duration::from_millis(50));
    publisher
        .update_connections()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut latencies_ms = Vec::new();
    let take_weights = |latencies_ms: &mut Vec<f64>| -> Result<()> {
        while let Some(w) = weights.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let sent = w.user_header().updates;
            latencies_ms.push(unix_ns().saturating_sub(sent) as f64 * 1e-6);
        }
        Ok(())
    };
    let frame = vec![7u8; facts.frame_bytes];
    let mut batch = ipc::StepBatch::default();
    for i in 0..args.count {
        let mut step = Step::zeroed();
        step.actor_id = hello.offer.first_actor_id;
        step.seq = i as u32;
        step.t = (i % 300) as u32;
        step.obs_dim = 21;
        step.action_dim = 6;
        if frame.is_empty() {
            // State steps batched, as a simulation actor sends them.
            if batch.push(step) || i + 1 == args.count {
                batch.send(&publisher).map_err(|e| anyhow::anyhow!(e))?;
            }
            if i % 64 == 0 {
                take_weights(&mut latencies_ms)?;
            }
            continue;
        }
        let mut sample = publisher
            .loan_slice_uninit(frame.len())
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        *sample.user_header_mut() = step;
        sample
            .write_from_slice(&frame)
            .send()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        if i % 64 == 0 {
            take_weights(&mut latencies_ms)?;
        }
    }
    let t1 = Instant::now();
    loop {
        take_weights(&mut latencies_ms)?;
        let c = link.counts();
        if c.steps_forwarded >= args.count && c.steps_unacknowledged == 0 {
            break;
        }
        anyhow::ensure!(
            t1.elapsed() < Duration::from_secs(120),
            "the sink acknowledged {} of {} steps",
            c.steps_forwarded - c.steps_unacknowledged,
            args.count
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let counts = link.close(Vec::new());
    let n = latencies_ms.len();
    latencies_ms.sort_by(f64::total_cmp);
    let (p50, p99) = (
        crate::eval::quantile(&latencies_ms, 0.5),
        crate::eval::quantile(&latencies_ms, 0.99),
    );
    println!(
        "{}",
        serde_json::json!({
            "weights_received": n,
            "weights_latency_p50_ms": p50,
            "weights_latency_p99_ms": p99,
            "batches": counts.batches,
            "steps_resent": counts.steps_resent,
        })
    );
    Ok(())
}

/// The last line of `path` as JSON.
fn last_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path)?;
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .with_context(|| format!("{} has no result:\n{text}", path.display()))?;
    Ok(serde_json::from_str(line)?)
}

/// Waits for a side of the bench (`what`, logging to `log`).
fn wait(child: std::process::Child, what: &str, log: &Path) -> Result<()> {
    super::wait_child(child, what, Duration::from_secs(600), Some(log))
}

fn wait_listening(log: &Path) -> Result<()> {
    let t0 = Instant::now();
    while !std::fs::read_to_string(log)
        .unwrap_or_default()
        .contains("listening")
    {
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(30),
            "{} never listened",
            log.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// f32s of the main job's policy (PPO, 64-64) and of the visual reacher's (SAC, the
/// published encoder and 1024-wide MLPs).
fn policy_sizes() -> Result<(usize, usize)> {
    let state = armrl_policy::gaussian::GaussianPolicy::new(21, &[64, 64], 6).param_count();
    let text = include_str!("../../experiments/reacher-torque-visual.yaml");
    let path = Path::new("reacher-torque-visual.yaml");
    let exp =
        crate::config::Experiment::from_text(text, path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let spec = armrl_actor::make_env(&exp.env)?.spec();
    let info = crate::rundir::RunInfo {
        run_id: "size".into(),
        protocol_version: armrl_proto::PROTOCOL_VERSION,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        frame: [spec.frame.width, spec.frame.height, spec.frame.channels],
        resumes: 0,
        shared_budget: false,
    };
    let ctx = crate::rundir::context(&exp, &info);
    let shape = armrl_policy::network::PolicyShape::of_run(&ctx)?;
    let visual = armrl_policy::network::PolicyInference::new(&shape)?.param_count();
    Ok((state, visual))
}

/// What every case of the bench runs with: the simulated hosts, this binary, the scratch
/// directory, the secret file and the learner host's address as the actor host reaches it.
struct Cases {
    hosts: armrl::hosts::Hosts,
    bin: PathBuf,
    dir: PathBuf,
    secret: String,
    learner_ip: String,
    /// The run's certificates for the QUIC case (`armrl certs new`'s directory).
    certs: String,
}

impl Cases {
    /// The baseline: `n` steps of `kind_s` over one plain TCP stream, the same veth pair;
    /// the seconds the sink took from the first to the last.
    fn tcp(&self, kind_s: &str, n: &str) -> Result<f64> {
        let hosts = &self.hosts;
        let tcp_addr = format!("{}:7500", self.learner_ip);
        let log = self.dir.join(format!("tcp-sink-{kind_s}.log"));
        let sink = hosts
            .armrl(
                &self.bin,
                &hosts.learner,
                &[
                    "bench",
                    "across-side",
                    "--side",
                    "sink",
                    "--transport",
                    "tcp",
                    "--address",
                    &tcp_addr,
                    "--kind",
                    kind_s,
                    "--count",
                    n,
                ],
                &log,
            )
            .spawn()?;
        wait_listening(&log)?;
        let start = (SystemTime::now() + Duration::from_millis(200))
            .duration_since(UNIX_EPOCH)?
            .as_nanos()
            .to_string();
        let slog = self.dir.join(format!("tcp-source-{kind_s}.log"));
        let source = hosts
            .armrl(
                &self.bin,
                &hosts.actors[0],
                &[
                    "bench",
                    "transport-peer",
                    "--transport",
                    "tcp",
                    "--target",
                    &tcp_addr,
                    "--kind",
                    kind_s,
                    "--count",
                    n,
                    "--id",
                    "0",
                    "--start-ns",
                    &start,
                ],
                &slog,
            )
            .spawn()?;
        wait(source, "the TCP source", &slog)?;
        wait(sink, "the TCP sink", &log)?;
        Ok(last_json(&log)?["elapsed_s"].as_f64().unwrap_or(f64::NAN))
    }

    /// Through the gateways: `n` steps of `kind_s` from a source on the actor host to a sink
    /// on the learner host that publishes weights of `floats` f32s, over Zenoh's `scheme`
    /// link (`tcp`, or `quic` with the run's certificates); the sink's result and the
    /// source's.
    fn gateway(
        &self,
        scheme: &str,
        kind_s: &str,
        n: &str,
        floats: usize,
    ) -> Result<(serde_json::Value, serde_json::Value)> {
        let hosts = &self.hosts;
        let fl = floats.to_string();
        let log = self.dir.join(format!("zenoh-{scheme}-sink-{kind_s}.log"));
        let listen = format!("{scheme}/0.0.0.0:7447");
        let certs: Vec<&str> = match scheme {
            "quic" => vec!["--certs", &self.certs],
            _ => Vec::new(),
        };
        let mut sink_args = vec![
            "bench",
            "across-side",
            "--side",
            "sink",
            "--transport",
            "zenoh",
            "--address",
            &listen,
            "--secret-file",
            &self.secret,
            "--kind",
            kind_s,
            "--count",
            n,
            "--weights-floats",
            &fl,
        ];
        sink_args.extend_from_slice(&certs);
        let sink = hosts
            .armrl(&self.bin, &hosts.learner, &sink_args, &log)
            .spawn()?;
        wait_listening(&log)?;
        let endpoint = format!("{scheme}/{}:7447", self.learner_ip);
        let slog = self.dir.join(format!("zenoh-{scheme}-source-{kind_s}.log"));
        let mut source_args = vec![
            "bench",
            "across-side",
            "--side",
            "source",
            "--transport",
            "zenoh",
            "--address",
            &endpoint,
            "--secret-file",
            &self.secret,
            "--kind",
            kind_s,
            "--count",
            n,
        ];
        source_args.extend_from_slice(&certs);
        let source = hosts
            .armrl(&self.bin, &hosts.actors[0], &source_args, &slog)
            .spawn()?;
        wait(source, "the gateway source", &slog)?;
        wait(sink, "the gateway sink", &log)?;
        let sink_r = last_json(&log)?;
        let source_r = last_json(&slog)?;
        Ok((sink_r, source_r))
    }
}

/// Prints the rows as a Markdown table.
fn print_table(rows: &[serde_json::Value]) {
    println!(
        "| step | bytes | plain TCP | gateway | gateway / TCP | steps per message | weights (f32s) | weights p50 / p99 |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let table = rows.to_vec();
    for r in rows {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "| {} | {} | {:.0}/s, {:.3} GB/s | {:.0}/s, {:.3} GB/s | {:.2}× | {:.1} | {} | {:.2} / {:.2} ms |",
            r["kind"].as_str().unwrap_or(""),
            f("bytes_per_step"),
            f("tcp_steps_per_s"),
            f("tcp_gb_per_s"),
            f("gateway_steps_per_s"),
            f("gateway_gb_per_s"),
            f("gateway_over_tcp"),
            f("steps_per_message"),
            r["weights_floats"],
            f("weights_latency_p50_ms"),
            f("weights_latency_p99_ms"),
        );
    }
    println!();
    println!(
        "| step | gateway over QUIC (TLS 1.3) | QUIC / TCP | QUIC / gateway over TCP | weights p50 / p99 over QUIC |"
    );
    println!("|---|---|---|---|---|");
    for r in &table {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "| {} | {:.0}/s, {:.3} GB/s | {:.2}× | {:.2}× | {:.2} / {:.2} ms |",
            r["kind"].as_str().unwrap_or(""),
            f("quic_steps_per_s"),
            f("quic_gb_per_s"),
            f("quic_over_tcp"),
            f("quic_over_gateway"),
            f("quic_weights_latency_p50_ms"),
            f("quic_weights_latency_p99_ms"),
        );
    }
}

/// Runs the benchmark and prints its table.
pub fn run(args: &super::transport::TransportArgs) -> Result<()> {
    let (hosts, dir, secret) =
        super::across_hosts("across", 41, "armrl bench transport --across-hosts")?;
    let bin = std::env::current_exe()?;
    let secret_s = secret.display().to_string();
    let (state_floats, visual_floats) = policy_sizes()?;
    let learner_ip = hosts.learner_address(1);
    let certs = dir.join("certs");
    armrl_gateway::certs::make_run(&certs, "bench", std::slice::from_ref(&learner_ip))?;
    let cases = Cases {
        hosts,
        bin,
        dir,
        secret: secret_s,
        learner_ip,
        certs: certs.display().to_string(),
    };
    let mut rows = Vec::new();
    for kind in [Kind::State, Kind::Image] {
        let count = match kind {
            Kind::State => args.state_count,
            Kind::Image => args.image_count,
        };
        let bytes = (size_of::<Step>() + frame_bytes(kind)) as f64;
        let n = count.to_string();
        let kind_s = match kind {
            Kind::State => "state",
            Kind::Image => "image",
        };
        if !args.json {
            eprintln!("{kind_s} steps: plain TCP between the hosts…");
        }
        let tcp_s = cases.tcp(kind_s, &n)?;

        if !args.json {
            eprintln!("{kind_s} steps: through the gateways (iceoryx2, Zenoh, iceoryx2)…");
        }
        let floats = match kind {
            Kind::State => state_floats,
            Kind::Image => visual_floats,
        };
        let (sink_r, source_r) = cases.gateway("tcp", kind_s, &n, floats)?;
        let gw_s = sink_r["elapsed_s"].as_f64().unwrap_or(f64::NAN);
        if !args.json {
            eprintln!(
                "{kind_s} steps: through the gateways over QUIC (TLS 1.3, both certificates)…"
            );
        }
        let (q_sink, q_source) = cases.gateway("quic", kind_s, &n, floats)?;
        let q_s = q_sink["elapsed_s"].as_f64().unwrap_or(f64::NAN);
        let row = serde_json::json!({
            "kind": kind_s,
            "steps": count,
            "bytes_per_step": bytes,
            "tcp_steps_per_s": count as f64 / tcp_s,
            "tcp_gb_per_s": count as f64 * bytes / tcp_s / 1e9,
            "gateway_steps_per_s": count as f64 / gw_s,
            "gateway_gb_per_s": count as f64 * bytes / gw_s / 1e9,
            "gateway_over_tcp": tcp_s / gw_s,
            "steps_per_message": count as f64 / source_r["batches"].as_f64().unwrap_or(f64::NAN),
            "weights_floats": floats,
            "weights_latency_p50_ms": source_r["weights_latency_p50_ms"],
            "weights_latency_p99_ms": source_r["weights_latency_p99_ms"],
            "weights_received": source_r["weights_received"],
            "quic_steps_per_s": count as f64 / q_s,
            "quic_gb_per_s": count as f64 * bytes / q_s / 1e9,
            "quic_over_tcp": tcp_s / q_s,
            "quic_over_gateway": gw_s / q_s,
            "quic_weights_latency_p50_ms": q_source["weights_latency_p50_ms"],
            "quic_weights_latency_p99_ms": q_source["weights_latency_p99_ms"],
            "sink": sink_r,
            "quic_sink": q_sink,
        });
        rows.push(row);
    }
    let _ = std::fs::remove_dir_all(&cases.dir);
    let report = serde_json::json!({ "across_hosts": rows });
    if !args.json {
        print_table(&rows);
    }
    println!("{report}");
    Ok(())
}
