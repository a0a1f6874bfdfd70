//! End-to-end: `armrl train --live` read by the Foxglove WebSocket protocol's reference
//! client (npm `@foxglove/ws-protocol`, with `ws` and `protobufjs`, in tests/live/, installed
//! by this test with `npm ci` when missing), which decodes each channel with the schema the
//! server advertises, as Foxglove does. Beside it a client that sends garbage (disconnected,
//! the run goes on) and one that subscribes to everything and never reads (its messages
//! dropped and counted). An address in use is refused before any role starts.

use armrl_tests::{
    KillOnDrop, armrl_bin, only_run_dir, read_json, scratch, skip, train_completed, wait_until,
    workspace,
};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

/// tests/live/ with its packages installed (`npm ci` from its lock file), or why not.
fn reference_client() -> Option<PathBuf> {
    let dir = workspace().join("tests/live");
    if Command::new("node").arg("--version").output().is_err() {
        skip("node (Node.js 20) is not installed");
        return None;
    }
    if !dir.join("node_modules/@foxglove/ws-protocol").exists() {
        let out = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--prefix"])
            .arg(&dir)
            .output();
        match out {
            Ok(o) if o.status.success() => {}
            Ok(o) => panic!(
                "npm ci in {} failed:\n{}",
                dir.display(),
                String::from_utf8_lossy(&o.stderr)
            ),
            Err(e) => {
                skip(&format!("npm cannot run ({e})"));
                return None;
            }
        }
    }
    Some(dir)
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn client(dir: &std::path::Path, url: &str, args: &[&str]) -> Command {
    let mut c = Command::new("node");
    c.arg(dir.join("client.mjs")).arg(url).args(args);
    c
}

/// The client's JSON lines.
fn lines(out: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// Waits until something serves on `addr` (a TCP connection is taken).
fn serving(addr: SocketAddr, what: &str) {
    wait_until(what, Duration::from_secs(90), || {
        TcpStream::connect(addr).is_ok()
    });
}

/// The reference client's lines from `ws://{addr}` once it decoded every topic of `want`
/// (comma-separated); fails the test if it did not within `timeout_s`.
fn read_live(
    dir: &std::path::Path,
    addr: SocketAddr,
    want: &str,
    timeout_s: &str,
) -> Vec<serde_json::Value> {
    let out = client(
        dir,
        &format!("ws://{addr}"),
        &["--want", want, "--timeout-s", timeout_s],
    )
    .output()
    .expect("node runs");
    let got = lines(&out);
    assert!(
        out.status.success(),
        "the reference client did not decode {want}: {got:?}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    got
}

fn decoded<'a>(lines: &'a [serde_json::Value], topic: &str) -> &'a serde_json::Value {
    lines
        .iter()
        .find(|l| l["topic"] == topic)
        .unwrap_or_else(|| panic!("no {topic} decoded: {lines:?}"))
}

#[test]
fn the_reference_client_reads_a_live_run_while_garbage_and_slow_clients_leave_it_going() {
    let Some(dir) = reference_client() else {
        return;
    };
    let runs = scratch("live");
    let port = free_port();
    let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let url = format!("ws://{addr}");
    let smoke = workspace().join("deploy/experiments/smoke.yaml");
    let mut train = KillOnDrop(
        Command::new(armrl_bin())
            .arg("train")
            .arg(&smoke)
            .arg("--runs-dir")
            .arg(&runs)
            .args(["--total-env-steps", "50000000", "--eval-episodes", "0"])
            .args(["--quiet", "--live", &addr.to_string()])
            .stderr(Stdio::piped())
            .spawn()
            .expect("armrl runs"),
    );
    serving(addr, "the live view serves");

    // Another run on the same address is refused before it starts anything.
    let second = Command::new(armrl_bin())
        .arg("train")
        .arg(&smoke)
        .arg("--runs-dir")
        .arg(runs.join("second"))
        .args(["--live", &addr.to_string()])
        .output()
        .expect("armrl runs");
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("--live {addr}")) && err.contains("in use"),
        "{err}"
    );
    assert!(!runs.join("second").exists(), "a run directory was made");

    // A client that subscribes to everything and then never reads, beside the others.
    let slow = KillOnDrop(
        client(&dir, &url, &["--slow", "--timeout-s", "25"])
            .stdout(Stdio::null())
            .spawn()
            .expect("node runs"),
    );
    // A client that sends what is not the protocol is disconnected.
    let out = client(&dir, &url, &["--garbage", "--timeout-s", "30"])
        .output()
        .expect("node runs");
    let got = lines(&out);
    assert!(
        got.iter().any(|l| l.get("closed").is_some()),
        "not disconnected: {got:?}"
    );

    // The reference client: advertised channels, subscribed, decoded with their schemas.
    let got = read_live(
        &dir,
        addr,
        "/tf,/scene,/joint_states,/step,/episode,/learner",
        "120",
    );
    let advertised: Vec<(String, String)> = got
        .iter()
        .filter_map(|l| l["advertised"].as_array())
        .flatten()
        .map(|c| {
            (
                c["topic"].as_str().unwrap_or_default().to_string(),
                c["schemaName"].as_str().unwrap_or_default().to_string(),
            )
        })
        .collect();
    for (topic, schema) in [
        ("/tf", "foxglove.FrameTransforms"),
        ("/scene", "foxglove.SceneUpdate"),
        ("/joint_states", "foxglove.JointStates"),
        ("/episode", "armrl.Episode"),
        ("/learner", "armrl.SacLearnerStats"),
    ] {
        assert!(
            advertised.iter().any(|(t, s)| t == topic && s == schema),
            "{topic} ({schema}) not advertised: {advertised:?}"
        );
    }
    let tf = &decoded(&got, "/tf")["decoded"];
    assert!(tf["transforms"].as_u64().unwrap_or(0) >= 7, "{tf}");
    assert_eq!(tf["first"]["parent_frame_id"], "world", "{tf}");
    assert!(
        tf["children"]
            .as_array()
            .is_some_and(|c| c.iter().any(|f| f == "object")),
        "{tf}"
    );
    assert!(
        decoded(&got, "/scene")["decoded"]["entities"]
            .as_u64()
            .unwrap_or(0)
            > 0
    );
    assert_eq!(decoded(&got, "/joint_states")["decoded"]["joints"], 6);
    let episode = &decoded(&got, "/episode")["decoded"];
    assert_eq!(episode["length"], 100, "{episode}");
    assert!(episode["final_distance_m"].as_f64().is_some(), "{episode}");
    let learner = &decoded(&got, "/learner")["decoded"];
    assert!(learner["alpha"].as_f64().is_some() && learner["updates"].as_u64().is_some());

    // The slow client holds on until its time is up; the run went on beside it.
    let mut slow = slow;
    wait_until("the slow client ends", Duration::from_secs(60), || {
        slow.0.try_wait().ok().flatten().is_some()
    });
    // A Ctrl-C, as a terminal sends it.
    // SAFETY: a signal to our own child, which has not been reaped.
    unsafe {
        libc::kill(train.0.id() as i32, libc::SIGINT);
    }
    wait_until("the run stops on Ctrl-C", Duration::from_secs(60), || {
        train.0.try_wait().ok().flatten().is_some()
    });
    let run = only_run_dir(&runs, "smoke");
    let live = read_json(&run.join("roles/recorder.json"))["live"].clone();
    let n = |k: &str| live[k].as_u64().unwrap_or_else(|| panic!("{k} in {live}"));
    assert!(n("clients") >= 3, "{live}");
    assert!(n("disconnected_for_bad_input") >= 1, "{live}");
    assert!(
        n("messages_dropped") > 0,
        "the slow client lost nothing: {live}"
    );
    assert!(n("episodes_played") >= 1, "{live}");
    let log = std::fs::read_to_string(run.join("logs/recorder.log")).unwrap();
    assert_eq!(
        log.matches("disconnected: it sent text that is not JSON")
            .count(),
        1,
        "{log}"
    );
    assert!(log.contains("(it read slower than the run wrote)"), "{log}");
}

/// `armrl join --live` serves the actor host's own actors: beside the learner host on one
/// machine (loopback, as a new user tries it first), the reference client reads the
/// actor host's first actor on the plain topics and its episodes.
#[test]
fn an_actor_host_serves_its_own_actors_live() {
    let Some(dir) = reference_client() else {
        return;
    };
    let runs = scratch("live-join");
    let secret = runs.join("run.secret");
    std::fs::write(&secret, "armrl:live-view-test\n").unwrap();
    {
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let (link, live) = (free_port(), free_port());
    let endpoint = format!("tcp/127.0.0.1:{link}");
    let addr: SocketAddr = format!("127.0.0.1:{live}").parse().unwrap();
    let smoke = workspace().join("deploy/experiments/smoke.yaml");
    let mut learner = KillOnDrop(
        Command::new(armrl_bin())
            .arg("train")
            .arg(&smoke)
            .arg("--runs-dir")
            .arg(&runs)
            .args([
                "--actors",
                "1",
                "--total-env-steps",
                "50000000",
                "--eval-episodes",
                "0",
            ])
            .args(["--quiet", "--listen", &endpoint, "--secret-file"])
            .arg(&secret)
            .stderr(Stdio::null())
            .spawn()
            .expect("armrl runs"),
    );
    let mut host = KillOnDrop(
        Command::new(armrl_bin())
            .args([
                "join",
                &endpoint,
                "--actors",
                "1",
                "--quiet",
                "--secret-file",
            ])
            .arg(&secret)
            .arg("--runs-dir")
            .arg(runs.join("host"))
            .args(["--live", &addr.to_string(), "--patience-s", "60"])
            .stderr(Stdio::null())
            .spawn()
            .expect("armrl runs"),
    );
    serving(addr, "the actor host's live view serves");
    let got = read_live(&dir, addr, "/tf,/episode", "120");
    // The actor host's actor has id 1 (the learner host's is 0); it is drawn on /tf.
    let episode = &decoded(&got, "/episode")["decoded"];
    assert_eq!(episode["actor_id"], 1, "{episode}");
    let tf = &decoded(&got, "/tf")["decoded"];
    assert_eq!(tf["first"]["parent_frame_id"], "world", "{tf}");
    // A Ctrl-C on the learner host ends both.
    // SAFETY: a signal to our own child, which has not been reaped.
    unsafe {
        libc::kill(learner.0.id() as i32, libc::SIGINT);
    }
    wait_until("both hosts stop", Duration::from_secs(90), || {
        learner.0.try_wait().ok().flatten().is_some() && host.0.try_wait().ok().flatten().is_some()
    });
    let joined: Vec<PathBuf> = std::fs::read_dir(runs.join("host/joined"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(joined.len(), 1, "{joined:?}");
    let live = read_json(&joined[0].join("roles/recorder.json"))["live"].clone();
    assert!(live["clients"].as_u64().unwrap_or(0) >= 1, "{live}");
    assert!(joined[0].join("run.mcap").exists());
}

/// `armrl eval --live` waits for its first client, then serves the evaluation's episodes:
/// the reference client decodes the arm and an episode.
#[test]
fn an_evaluation_waits_for_its_live_client_and_serves_its_episodes() {
    let Some(dir) = reference_client() else {
        return;
    };
    let (_runs, run, _) = train_completed("smoke", "live-eval");
    let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
    let mut eval = KillOnDrop(
        Command::new(armrl_bin())
            .arg("eval")
            .arg(&run)
            .args(["--episodes", "20", "--live", &addr.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("armrl runs"),
    );
    serving(addr, "the evaluation's live view serves");
    let got = read_live(&dir, addr, "/tf,/scene,/episode", "60");
    assert!(
        decoded(&got, "/episode")["decoded"]["final_distance_m"]
            .as_f64()
            .is_some()
    );
    let mut said = String::new();
    {
        use std::io::Read as _;
        let mut err = eval.0.stderr.take().expect("its stderr");
        err.read_to_string(&mut said).unwrap();
    }
    let status = eval.0.wait().unwrap();
    assert!(status.success(), "{said}");
    assert!(said.contains("waiting up to 300 s for a client"), "{said}");
    assert!(!said.contains("no live client came"), "{said}");
}
