//! `armrl bench live`: what the live view costs training. The real `armrl train` of the
//! main job's file in alternating rounds: without `--live` (the baseline), with `--live` and
//! no client, with one client subscribed to every channel and reading everything, and with
//! one that subscribes to everything and never reads (a slow client); each round begins
//! with the next setting. The figure is each
//! run's env steps/s over the baseline's of the same round, the median over the rounds;
//! the clients' messages and the live view's drops come from the recorder's counts. As the
//! run's rate varies more between runs than the live view can cost, its CPU is measured
//! too: the recorder's process (which serves the live view) over the baseline's recorder
//! in the same round, as a share of the whole run's CPU seconds (every process of it, from
//! `getrusage`), and the client thread's beside it.
//!
//! The clients are threads of this process speaking the Foxglove WebSocket protocol
//! (`tungstenite`, the subprotocol `foxglove.websocket.v1`), on the same 2 cores as the
//! run, as a Foxglove on the same machine would be.

use super::median;
use anyhow::{Context, Result};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// The main job's file (PPO, 2 actors).
const PUSHER: &str = include_str!("../../experiments/pusher-cube-jointvel.yaml");

/// Options of `armrl bench live`.
#[derive(Debug, Clone, clap::Args)]
pub struct LiveBenchArgs {
    /// Env steps of each run.
    #[arg(long, default_value_t = 300_000)]
    pub steps: u64,
    /// Alternating rounds of the four settings (each figure is the median of the
    /// rounds').
    #[arg(long, default_value_t = 5)]
    pub rounds: usize,
    /// The settings to alternate, of `none` (the baseline, always run), `idle` (--live, no
    /// client), `reader` (one client reading everything) and `slow` (one that never reads).
    #[arg(long, value_delimiter = ',', default_value = "none,idle,reader,slow")]
    pub settings: Vec<String>,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, PartialEq)]
enum Setting {
    NoLive,
    NoClient,
    Reader,
    Slow,
}

const SETTINGS: [(Setting, &str, &str); 4] = [
    (Setting::NoLive, "none", "no live view"),
    (Setting::NoClient, "idle", "--live, no client"),
    (
        Setting::Reader,
        "reader",
        "--live, one client reading every channel",
    ),
    (Setting::Slow, "slow", "--live, one client that never reads"),
];

struct Run {
    env_steps_per_s: f64,
    client_messages: u64,
    client_bytes: u64,
    /// CPU seconds of the whole run (every process of it), of its recorder (which serves
    /// the live view), and of the client thread.
    run_cpu_s: f64,
    recorder_cpu_s: f64,
    client_cpu_s: f64,
    /// How late the run's own messages (`/episode`, `/learner`, sent as they come) reached
    /// the reading client: its wall clock at arrival minus their log time, ms.
    latency_ms: Vec<f64>,
    live: serde_json::Value,
}

/// What a client counted.
#[derive(Default)]
struct Got {
    /// The client thread's CPU seconds, bits of an f64.
    cpu_s_bits: AtomicU64,
    messages: AtomicU64,
    bytes: AtomicU64,
    latency_ms: std::sync::Mutex<Vec<f64>>,
}

/// A client of the live view at `addr`: connects as soon as it serves, subscribes to every
/// channel advertised, and reads (counting messages and bytes) or, `slow`, never reads
/// again; ends when the run closes the connection or `stop` is set.
fn client(
    addr: SocketAddr,
    slow: bool,
    stop: Arc<AtomicBool>,
    got: Arc<Got>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let got_cpu = got.clone();
        let _cpu = CpuOnExit(got_cpu);
        use tungstenite::client::IntoClientRequest as _;
        let stream = loop {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            match TcpStream::connect(addr) {
                Ok(s) => break s,
                Err(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        let Ok(mut request) = format!("ws://{addr}").into_client_request() else {
            return;
        };
        request.headers_mut().insert(
            "sec-websocket-protocol",
            tungstenite::http::HeaderValue::from_static("foxglove.websocket.v1"),
        );
        let Ok((mut ws, _)) = tungstenite::client(request, stream) else {
            return;
        };
        let _ = ws
            .get_ref()
            .set_read_timeout(Some(Duration::from_millis(200)));
        let mut next_id = 0u64;
        // The subscriptions to the run's own channels, timed on arrival.
        let mut timed = std::collections::HashSet::new();
        while !stop.load(Ordering::Relaxed) {
            match ws.read() {
                Ok(tungstenite::Message::Text(t)) => {
                    let Ok(v) = serde_json::from_str::<serde_json::Value>(t.as_str()) else {
                        continue;
                    };
                    if v["op"] != "advertise" {
                        continue;
                    }
                    let subs: Vec<serde_json::Value> = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .filter_map(|c| Some((c["id"].as_u64()?, c["topic"].as_str()?)))
                        .map(|(c, topic)| {
                            next_id += 1;
                            if matches!(topic, "/episode" | "/learner") {
                                timed.insert(next_id as u32);
                            }
                            serde_json::json!({"id": next_id, "channelId": c})
                        })
                        .collect();
                    let op = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    if ws.send(tungstenite::Message::text(op.to_string())).is_err() {
                        return;
                    }
                    if slow {
                        // Subscribed; from now on nothing is read until the run ends.
                        while !stop.load(Ordering::Relaxed) {
                            std::thread::sleep(Duration::from_millis(50));
                        }
                        return;
                    }
                }
                Ok(tungstenite::Message::Binary(b)) => {
                    got.messages.fetch_add(1, Ordering::Relaxed);
                    got.bytes.fetch_add(b.len() as u64, Ordering::Relaxed);
                    // opcode 1, subscription id (u32), log time (u64 ns), payload.
                    if b.len() >= 13 && b[0] == 1 {
                        let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                        if timed.contains(&sub) {
                            let mut t = [0; 8];
                            t.copy_from_slice(&b[5..13]);
                            let late_ns = armrl_recorder::mcap::now_ns() as f64
                                - u64::from_le_bytes(t) as f64;
                            if let Ok(mut l) = got.latency_ms.lock() {
                                l.push(late_ns * 1e-6);
                            }
                        }
                    }
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => return,
            }
        }
    })
}

/// CPU seconds of this process's children that ended and were waited for, and theirs.
fn children_cpu_s() -> f64 {
    // SAFETY: an all-zero `rusage` is a valid value of the plain C struct.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage(2) with a valid `who` and out-parameter.
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) } != 0 {
        return 0.0;
    }
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}

/// Stores the client thread's CPU time when it ends, however it ends.
struct CpuOnExit(Arc<Got>);

impl Drop for CpuOnExit {
    fn drop(&mut self) {
        self.0.cpu_s_bits.store(
            armrl_recorder::service::thread_cpu_s().to_bits(),
            Ordering::Relaxed,
        );
    }
}

fn run_once(setting: Setting, steps: u64) -> Result<Run> {
    let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let args: Vec<String> = match setting {
        Setting::NoLive => Vec::new(),
        _ => vec!["--live".into(), addr.to_string()],
    };
    let stop = Arc::new(AtomicBool::new(false));
    let got = Arc::new(Got::default());
    let thread = matches!(setting, Setting::Reader | Setting::Slow)
        .then(|| client(addr, setting == Setting::Slow, stop.clone(), got.clone()));
    let cpu_before = children_cpu_s();
    let result = super::train_scratch_with(
        "live",
        "pusher-cube-jointvel",
        PUSHER,
        steps,
        &args,
        |run| {
            let s = super::read_summary(run)?;
            let recorder = std::fs::read_to_string(run.join("roles/recorder.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
            Ok(Run {
                env_steps_per_s: s["env_steps_per_s"].as_f64().unwrap_or(f64::NAN),
                run_cpu_s: 0.0,
                recorder_cpu_s: recorder
                    .as_ref()
                    .and_then(|r| r["process_cpu_s"].as_f64())
                    .unwrap_or(f64::NAN),
                client_cpu_s: 0.0,
                client_messages: 0,
                client_bytes: 0,
                latency_ms: Vec::new(),
                live: recorder.map_or(serde_json::Value::Null, |r| r["live"].clone()),
            })
        },
    );
    stop.store(true, Ordering::Relaxed);
    if let Some(t) = thread {
        let _ = t.join();
    }
    let mut run = result?;
    run.run_cpu_s = children_cpu_s() - cpu_before;
    run.client_cpu_s = f64::from_bits(got.cpu_s_bits.load(Ordering::Relaxed));
    run.client_messages = got.messages.load(Ordering::Relaxed);
    run.client_bytes = got.bytes.load(Ordering::Relaxed);
    run.latency_ms = std::mem::take(&mut *got.latency_ms.lock().unwrap_or_else(|e| e.into_inner()));
    Ok(run)
}

/// Runs the benchmark and prints its report.
pub fn run(args: &LiveBenchArgs) -> Result<()> {
    let rounds = args.rounds.max(1);
    let cpu = super::cpu_name();
    for s in &args.settings {
        anyhow::ensure!(
            SETTINGS.iter().any(|(_, key, _)| key == s),
            "--settings {s}: expected none, idle, reader or slow"
        );
    }
    // The baseline first, then the others asked for, in the table's order.
    let chosen: Vec<(Setting, &str)> = SETTINGS
        .iter()
        .filter(|(_, key, _)| *key == "none" || args.settings.iter().any(|s| s == key))
        .map(|(s, _, name)| (*s, *name))
        .collect();
    let mut runs: Vec<Vec<Run>> = chosen.iter().map(|_| Vec::new()).collect();
    for r in 0..rounds {
        // Each round begins with another setting: a drift of the machine within a round
        // falls on each setting alike.
        for k in 0..chosen.len() {
            let i = (k + r) % chosen.len();
            let (setting, name) = &chosen[i];
            if !args.json {
                eprintln!(
                    "round {} of {rounds}: the main job with {name} ({} env steps)",
                    r + 1,
                    args.steps
                );
            }
            runs[i].push(
                run_once(*setting, args.steps)
                    .with_context(|| format!("round {} with {name}", r + 1))?,
            );
        }
    }
    let rows: Vec<serde_json::Value> = chosen
        .iter()
        .zip(&runs)
        .map(|((_, name), rs)| {
            let ratios: Vec<f64> = rs
                .iter()
                .zip(&runs[0])
                .map(|(r, base)| r.env_steps_per_s / base.env_steps_per_s)
                .collect();
            let live = |k: &str| -> Vec<u64> {
                rs.iter().map(|r| r.live[k].as_u64().unwrap_or(0)).collect()
            };
            let mut late: Vec<f64> = rs.iter().flat_map(|r| r.latency_ms.clone()).collect();
            late.sort_by(f64::total_cmp);
            let q = |f: f64| {
                (!late.is_empty())
                    .then(|| late[((late.len() - 1) as f64 * f).round() as usize])
            };
            // The recorder's CPU over the baseline's recorder in the same round, as a share
            // of the baseline run's CPU: what serving the live view took.
            let recorder_extra: Vec<f64> = rs
                .iter()
                .zip(&runs[0])
                .map(|(r, base)| (r.recorder_cpu_s - base.recorder_cpu_s) / base.run_cpu_s)
                .collect();
            let client_share: Vec<f64> = rs
                .iter()
                .zip(&runs[0])
                .map(|(r, base)| r.client_cpu_s / base.run_cpu_s)
                .collect();
            serde_json::json!({
                "setting": name,
                "run_cpu_s_rounds": rs.iter().map(|r| r.run_cpu_s).collect::<Vec<_>>(),
                "recorder_cpu_s_rounds": rs.iter().map(|r| r.recorder_cpu_s).collect::<Vec<_>>(),
                "client_cpu_s_rounds": rs.iter().map(|r| r.client_cpu_s).collect::<Vec<_>>(),
                "live_cpu_share_rounds": recorder_extra.clone(),
                "live_cpu_share": median(&mut recorder_extra.clone()),
                "client_cpu_share": median(&mut client_share.clone()),
                "env_steps_per_s_rounds": rs.iter().map(|r| r.env_steps_per_s).collect::<Vec<_>>(),
                "env_steps_per_s": median(&mut rs.iter().map(|r| r.env_steps_per_s).collect::<Vec<_>>()),
                "ratio_rounds": ratios,
                "ratio": median(&mut ratios.clone()),
                "client_messages_rounds": rs.iter().map(|r| r.client_messages).collect::<Vec<_>>(),
                "client_mb_rounds": rs.iter().map(|r| r.client_bytes as f64 / 1e6).collect::<Vec<_>>(),
                "live_messages_sent_rounds": live("messages_sent"),
                "live_messages_dropped_rounds": live("messages_dropped"),
                "live_episodes_played_rounds": live("episodes_played"),
                "run_messages_timed": late.len(),
                "run_messages_late_ms_p50": q(0.5),
                "run_messages_late_ms_p99": q(0.99),
            })
        })
        .collect();
    let report = serde_json::json!({
        "cpu": cpu,
        "experiment": "pusher-cube-jointvel",
        "env_steps_per_run": args.steps,
        "rounds": rounds,
        "settings": rows,
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    println!(
        "the live view's cost, the main job (pusher-cube-jointvel, {} env steps per run, median of {rounds} rounds, {cpu}):",
        args.steps
    );
    for row in &rows {
        let list = |k: &str, scale: f64, digits: usize| {
            row[k]
                .as_array()
                .map(|a| {
                    a.iter()
                        .map(|v| format!("{:.*}", digits, scale * v.as_f64().unwrap_or(f64::NAN)))
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .unwrap_or_default()
        };
        println!(
            "  {:<42} {:>7.0} env steps/s, {:.3}× no live view (rounds {}); the live view's CPU {:.2}% of the run's, the client's {:.2}%; client got {} messages ({} MB; /episode and /learner {} ms late at p50, {} ms at p99); the live view sent {}, dropped {}, played {} episodes",
            row["setting"].as_str().unwrap_or(""),
            row["env_steps_per_s"].as_f64().unwrap_or(f64::NAN),
            row["ratio"].as_f64().unwrap_or(f64::NAN),
            list("ratio_rounds", 1.0, 3),
            100.0 * row["live_cpu_share"].as_f64().unwrap_or(f64::NAN),
            100.0 * row["client_cpu_share"].as_f64().unwrap_or(f64::NAN),
            list("client_messages_rounds", 1.0, 0),
            list("client_mb_rounds", 1.0, 1),
            row["run_messages_late_ms_p50"]
                .as_f64()
                .map_or("-".into(), |v| format!("{v:.1}")),
            row["run_messages_late_ms_p99"]
                .as_f64()
                .map_or("-".into(), |v| format!("{v:.1}")),
            list("live_messages_sent_rounds", 1.0, 0),
            list("live_messages_dropped_rounds", 1.0, 0),
            list("live_episodes_played_rounds", 1.0, 0),
        );
    }
    Ok(())
}
