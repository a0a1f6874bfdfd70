//! Across hosts: a learner host and actor hosts as network namespaces with private shared
//! memory (see `armrl::hosts`), the real binary on each (`armrl train --listen`,
//! `armrl join`), the only path between them Zenoh over TCP. Faults: a link down for 5 s,
//! a link that stalls at random (through armrl's own forwarder, `armrl bench delay-proxy`),
//! 20 ms of delay each way, an actor host killed outright, a late joiner, wrong credentials.
//!
//! Root, iproute2 and util-linux are needed; without them each test says it is skipped and
//! why (`SKIPPED <test>: …` on stderr), and fails instead under `ARMRL_REQUIRE_ALL_TESTS=1`.

use armrl::hosts::{Hosts, Link};
use armrl_tests::{
    KillOnDrop, RunStatus, armrl_bin, only_run_dir, read_json, read_summary, scratch, skip,
    wait_until,
};
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

/// The PPO smoke experiment with `local` actors on the learner host and `total` env steps.
fn experiment(dir: &Path, local: usize, total: u64) -> PathBuf {
    let text = format!(
        "experiment: hosts\nseed: 1\ntotal_env_steps: {total}\nactors:\n  count: {local}\n  mode: simulation\n  learning_starts: 0\nenv:\n  task: pusher\n  pusher:\n    episode_steps: 100\nreplay:\n  queue_fragments: 8\nlearner:\n  algorithm: ppo\n  ppo:\n    hidden: [32, 32]\n    fragment_steps: 50\n    fragments_per_batch: 4\n    epochs: 2\n    minibatch_size: 100\nsupervisor:\n  progress_interval_s: 0.5\n  stop_timeout_s: 30\n"
    );
    let path = dir.join("hosts.yaml");
    std::fs::write(&path, text).unwrap();
    path
}

/// A learner host and `n` actor hosts (see [`Hosts::new`]); `None`, the test skipped and
/// saying why, where this machine cannot simulate hosts.
fn simulated_hosts(tag: &str, net: u8, n: usize) -> Option<Hosts> {
    if let Some(why) = armrl::hosts::missing() {
        skip(&why);
        return None;
    }
    Some(Hosts::new(tag, net, n).unwrap_or_else(|e| panic!("{e}")))
}

/// A secret file of `contents`, private to its owner.
fn secret(dir: &Path, name: &str, contents: &str) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join(name);
    std::fs::write(&path, format!("{contents}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `armrl train EXPERIMENT --listen tcp/0.0.0.0:7447` on the learner host.
fn learner(hosts: &Hosts, dir: &Path, exp: &Path, secret: &Path, extra: &[&str]) -> KillOnDrop {
    let runs = dir.join("runs-learner");
    let mut args = vec![
        "train",
        s(exp),
        "--runs-dir",
        s(&runs),
        "--listen",
        "tcp/0.0.0.0:7447",
        "--insecure-plaintext",
        "--secret-file",
        s(secret),
        "--eval-episodes",
        "0",
    ];
    args.extend_from_slice(extra);
    KillOnDrop(
        hosts
            .armrl(
                &armrl_bin(),
                &hosts.learner,
                &args,
                &dir.join("learner.log"),
            )
            .spawn()
            .expect("armrl train"),
    )
}

/// `armrl join` on actor host `k` with `actors` actors.
fn join(hosts: &Hosts, dir: &Path, k: usize, actors: u32, secret: &Path) -> KillOnDrop {
    join_with(hosts, dir, k, actors, secret, &[])
}

/// [`join`] with `extra` arguments.
fn join_with(
    hosts: &Hosts,
    dir: &Path,
    k: usize,
    actors: u32,
    secret: &Path,
    extra: &[&str],
) -> KillOnDrop {
    let endpoint = format!("tcp/{}:7447", hosts.learner_address(k));
    join_via(hosts, dir, k, actors, secret, &endpoint, extra)
}

/// [`join_with`] through `endpoint` (a forwarder's) instead of the learner host's own.
fn join_via(
    hosts: &Hosts,
    dir: &Path,
    k: usize,
    actors: u32,
    secret: &Path,
    endpoint: &str,
    extra: &[&str],
) -> KillOnDrop {
    let runs = dir.join(format!("runs-host{k}"));
    let n = actors.to_string();
    let name = format!("host{k}");
    let mut args = vec![
        "join",
        endpoint,
        "--insecure-plaintext",
        "--secret-file",
        s(secret),
        "--actors",
        &n,
        "--host",
        &name,
        "--runs-dir",
        s(&runs),
    ];
    args.extend_from_slice(extra);
    KillOnDrop(
        hosts
            .armrl(
                &armrl_bin(),
                &hosts.actors[k - 1],
                &args,
                &dir.join(format!("host{k}.log")),
            )
            .spawn()
            .expect("armrl join"),
    )
}

fn log(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap_or_default()
}

/// Waits for `child` to exit within `limit`; panics with `dir`'s logs otherwise.
fn wait_exit(child: &mut KillOnDrop, limit: Duration, dir: &Path, name: &str) -> ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.0.try_wait().unwrap() {
            return st;
        }
        assert!(
            t0.elapsed() < limit,
            "{name} did not exit within {limit:?}; its log:\n{}",
            log(dir, name)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// [`experiment`] with real-time actors.
fn realtime_experiment(dir: &Path, total: u64) -> PathBuf {
    let text = std::fs::read_to_string(experiment(dir, 0, total))
        .unwrap()
        .replace("mode: simulation", "mode: realtime");
    let path = dir.join("realtime.yaml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Waits for `child` (`name`, logging to `dir/<name>.log`) to exit, and asserts it succeeded.
fn exit_ok(child: &mut KillOnDrop, limit: Duration, dir: &Path, name: &str) {
    let st = wait_exit(child, limit, dir, name);
    assert!(st.success(), "{name}: {st}\n{}", log(dir, name));
}

/// The learner host's summary, of a run that completed.
/// Replay inserted every step the actors sent, and they were all acknowledged; on failure
/// the actors' own summaries stand beside replay's, to tell a miscount from a missing
/// summary (this failed once in a full suite run on a loaded 2-core VM, 2026-12-25, and not
/// in 6 runs after).
fn every_step_sent_inserted_and_acknowledged(summary: &armrl_tests::Summary) {
    let replay = &summary.replay;
    assert_eq!(
        u(replay, "inserts_total"),
        summary.steps_sent,
        "{replay}\nactors: {:?}\nacknowledged {}",
        summary.actors,
        summary.steps_acknowledged
    );
    assert_eq!(summary.steps_acknowledged, summary.steps_sent);
}

fn completed_run(dir: &Path) -> armrl_tests::Summary {
    let summary = read_summary(&only_run_dir(&dir.join("runs-learner"), "hosts"));
    assert_eq!(summary.status, RunStatus::Completed, "{summary:?}");
    summary
}

/// Waits until actor host `k`'s `actors` actors have run 500 steps by the learner host's
/// episodes (a fault then hits a run under way).
fn wait_for_steps(dir: &Path, k: usize, actors: u32) {
    wait_until(
        "the actor host's steps flowing",
        Duration::from_secs(60),
        || steps_arrived(dir, k, actors) >= 500,
    );
}

/// The summary an actor host's `armrl join` left.
fn host_summary(dir: &Path, k: usize) -> serde_json::Value {
    let joined = dir.join(format!("runs-host{k}")).join("joined");
    let run = std::fs::read_dir(&joined)
        .unwrap_or_else(|e| panic!("{}: {e}", joined.display()))
        .next()
        .expect("a joined run directory")
        .unwrap()
        .path();
    read_json(&run.join("summary.json"))
}

fn u(v: &serde_json::Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// Steps sent by the host's actors: the run's ids as `[first, first + n)`.
fn host_ids(v: &serde_json::Value) -> Vec<u64> {
    v["actor_ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i.as_u64().unwrap())
        .collect()
}

/// The one entry of directory `dir`, if it has exactly one.
fn only_entry(dir: &Path) -> Option<PathBuf> {
    let entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    match entries.as_slice() {
        [one] => Some(one.clone()),
        _ => None,
    }
}

/// Env steps of actor host `k`'s `actors` actors as the learner host's `episodes.csv` has
/// them so far: the newest `actor_env_steps` of each (the host's actor ids from the first
/// one in its joined run directory's name, `<run>-<host>-<first id>`). An episode's record
/// reaches the learner host after the host's actors ran its steps: the steps are flowing.
fn steps_arrived(dir: &Path, k: usize, actors: u32) -> u64 {
    let joined = only_entry(&dir.join(format!("runs-host{k}")).join("joined"));
    let first: Option<u32> = joined
        .as_ref()
        .and_then(|p| p.file_name()?.to_str()?.rsplit('-').next()?.parse().ok());
    let run = only_entry(&dir.join("runs-learner").join("hosts"));
    let (Some(first), Some(run)) = (first, run) else {
        return 0;
    };
    let mut newest = std::collections::BTreeMap::new();
    for row in armrl_run::records::episodes_readable(&run.join("episodes.csv")) {
        if (first..first + actors).contains(&row.actor_id) {
            let steps = newest.entry(row.actor_id).or_insert(0);
            *steps = row.actor_env_steps.max(*steps);
        }
    }
    newest.values().sum()
}

#[test]
fn a_learner_host_and_two_actor_hosts_complete_the_budget_with_every_count_matching() {
    let Some(hosts) = simulated_hosts("two", 31, 2) else {
        return;
    };
    let dir = scratch("hosts-two");
    let exp = experiment(&dir, 0, 120_000);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let mut l = learner(&hosts, &dir, &exp, &key, &[]);
    let mut a1 = join(&hosts, &dir, 1, 2, &key);
    let mut a2 = join(&hosts, &dir, 2, 1, &key);
    let limit = Duration::from_secs(180);
    exit_ok(&mut l, limit, &dir, "learner");
    for (k, a) in [(1, &mut a1), (2, &mut a2)] {
        let name = format!("host{k}");
        exit_ok(a, limit, &dir, &name);
    }

    let summary = completed_run(&dir);
    assert!(summary.env_steps >= 120_000, "{}", summary.env_steps);
    // Every step every remote actor sent is in replay, once; nothing lost.
    assert_eq!(u(&summary.replay, "inserts_total"), summary.steps_sent);
    assert_eq!(summary.steps_acknowledged, summary.steps_sent);
    assert_eq!(u(&summary.replay, "lost_total"), 0);
    assert_eq!(u(&summary.replay, "rejected_total"), 0);
    let ids: Vec<u64> = summary.actors.iter().map(|a| u(a, "actor_id")).collect();
    assert_eq!(ids, [0, 1, 2], "{:?}", summary.actors);
    assert!(
        summary.actors.iter().all(|a| a.get("note").is_none()),
        "{:?}",
        summary.actors
    );
    let remote = summary
        .actor_hosts
        .as_ref()
        .expect("actor hosts in the summary");
    let told: Vec<bool> = remote["hosts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["said_goodbye"].as_bool().unwrap())
        .collect();
    assert_eq!(told, [true, true], "{remote}");
    assert_eq!(u(remote, "steps_in"), summary.steps_sent);
    // Each host's own account matches replay's per actor.
    let per_actor = summary.replay["inserts_per_actor"].as_array().unwrap();
    for k in [1, 2] {
        let h = host_summary(&dir, k);
        assert_eq!(h["status"], "completed", "{h}");
        assert_eq!(u(&h, "steps_sent"), u(&h, "steps_acknowledged"), "{h}");
        let replay_has: u64 = host_ids(&h)
            .iter()
            .map(|&i| per_actor[i as usize].as_u64().unwrap())
            .sum();
        assert_eq!(replay_has, u(&h, "steps_sent"), "host {k}: {h}");
    }
    // The remote actor 0 records its episodes: every frame reached the learner host's
    // recorder, or was dropped there (counted) when the recorder fell behind.
    let frames_sent = u(&summary.actors[0], "frames_sent");
    assert!(frames_sent > 0, "{:?}", summary.actors[0]);
    assert_eq!(
        u(&summary.recorder, "frames") + u(remote, "frames_dropped"),
        frames_sent,
        "{:?} {remote}",
        summary.recorder
    );
    // Episodes of every remote actor are in the learner host's episodes.csv.
    let csv = std::fs::read_to_string(summary.run_dir.join("episodes.csv")).unwrap();
    for id in ["0", "1", "2"] {
        assert!(
            csv.lines().skip(1).any(|l| l.split(',').nth(1) == Some(id)),
            "no episode of actor {id}"
        );
    }
}

/// Starts a forwarder of `link` in front of the learner host for actor host `k`, waits until
/// it listens, and gives it (killed when dropped) with the endpoint to join through.
fn forwarder(hosts: &Hosts, dir: &Path, k: usize, link: &Link) -> (KillOnDrop, String) {
    let (mut command, endpoint) = hosts.forwarder(&armrl_bin(), k, link, &dir.join("proxy.log"));
    let proxy = KillOnDrop(command.spawn().expect("armrl bench delay-proxy"));
    wait_until("the forwarder listening", Duration::from_secs(30), || {
        log(dir, "proxy").contains("forwarding")
    });
    (proxy, endpoint)
}

#[test]
fn nothing_is_lost_when_the_link_drops_for_5_s_or_stalls_at_random() {
    let Some(hosts) = simulated_hosts("fault", 32, 1) else {
        return;
    };
    let dir = scratch("hosts-fault");
    // No local actors: the run waits for the host while its link is down.
    let exp = experiment(&dir, 0, 250_000);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let mut l = learner(&hosts, &dir, &exp, &key, &[]);
    // One read in 20 is held 200 ms, and the stream behind it, each way: what a lost
    // segment does to a TCP stream until it is sent again (this kernel has no netem).
    let stalls = Link {
        delay_ms: 0,
        stall_percent: 5.0,
        stall_ms: 200,
        ..Link::default()
    };
    let (_proxy, endpoint) = forwarder(&hosts, &dir, 1, &stalls);
    let mut a1 = join_via(&hosts, &dir, 1, 2, &key, &endpoint, &[]);
    wait_for_steps(&dir, 1, 2);
    hosts.link(1, false);
    std::thread::sleep(Duration::from_secs(5));
    hosts.link(1, true);
    let limit = Duration::from_secs(240);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a1, limit, &dir, "host1");

    let summary = completed_run(&dir);
    let h = host_summary(&dir, 1);
    // The link's fault was felt: kept steps were sent again.
    assert!(u(&h["link"], "steps_resent") > 0, "{h}");
    // inserted + lost == sent, lost == 0.
    assert_eq!(u(&summary.replay, "lost_total"), 0, "{:?}", summary.replay);
    assert_eq!(u(&summary.replay, "inserts_total"), u(&h, "steps_sent"));
    assert_eq!(u(&h, "steps_sent"), u(&h, "steps_acknowledged"), "{h}");
    assert_eq!(summary.steps_sent, u(&h, "steps_sent"));
}

#[test]
fn an_actor_host_killed_leaves_the_run_going_and_a_late_joiner_takes_part() {
    let Some(hosts) = simulated_hosts("kill", 33, 2) else {
        return;
    };
    let dir = scratch("hosts-kill");
    let exp = experiment(&dir, 1, 250_000);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let mut l = learner(&hosts, &dir, &exp, &key, &[]);
    let _a1 = join(&hosts, &dir, 1, 2, &key);
    wait_for_steps(&dir, 1, 2);
    hosts.kill_host(1);
    let mut a2 = join(&hosts, &dir, 2, 1, &key);
    let limit = Duration::from_secs(240);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a2, limit, &dir, "host2");

    let summary = completed_run(&dir);
    assert!(summary.env_steps >= 250_000);
    let remote = summary.actor_hosts.as_ref().unwrap();
    let hosts_seen: Vec<(String, u64, bool)> = remote["hosts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| {
            (
                h["name"].as_str().unwrap().to_owned(),
                u(h, "first_actor_id"),
                h["said_goodbye"].as_bool().unwrap(),
            )
        })
        .collect();
    // The killed host's ids are not given again: the late joiner gets the next.
    assert_eq!(
        hosts_seen,
        [("host1".into(), 1, false), ("host2".into(), 3, true)],
        "{remote}"
    );
    let h2 = host_summary(&dir, 2);
    assert_eq!(host_ids(&h2), [3]);
    assert_eq!(u(&h2, "steps_sent"), u(&h2, "steps_acknowledged"), "{h2}");
    let per_actor = summary.replay["inserts_per_actor"].as_array().unwrap();
    assert_eq!(per_actor[3].as_u64().unwrap(), u(&h2, "steps_sent"));
    // The killed host's actors took part, and are said to have sent no summary.
    for id in [1, 2] {
        assert!(per_actor[id].as_u64().unwrap() > 0, "actor {id}");
        let a = &summary.actors[id];
        assert!(
            a["note"]
                .as_str()
                .is_some_and(|n| n.contains("did not send one")),
            "{a}"
        );
    }
    assert_eq!(u(&summary.replay, "lost_total"), 0, "{:?}", summary.replay);
    assert!(
        log(&dir, "learner").contains("host1: link lost"),
        "{}",
        log(&dir, "learner")
    );
}

#[test]
fn wrong_credentials_are_refused_on_both_sides_and_a_ctrl_c_stops_the_run() {
    let Some(hosts) = simulated_hosts("cred", 34, 1) else {
        return;
    };
    let dir = scratch("hosts-cred");
    let exp = experiment(&dir, 1, 50_000_000);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let mut l = learner(&hosts, &dir, &exp, &key, &["--quiet"]);
    wait_until("the learner host serving", Duration::from_secs(60), || {
        log(&dir, "learner").contains("serving the run")
    });
    let wrong = secret(&dir, "wrong.secret", "lab:not-the-password");
    let mut a = join(&hosts, &dir, 1, 1, &wrong);
    let st = wait_exit(&mut a, Duration::from_secs(60), &dir, "host1");
    let said = log(&dir, "host1");
    assert_eq!(st.code(), Some(2), "{said}");
    assert!(
        said.contains("refused this host") && said.contains("wrong.secret"),
        "{said}"
    );
    wait_until(
        "the learner host saying it refused a host",
        Duration::from_secs(20),
        || log(&dir, "learner").contains("refused a host that asked to join with credentials"),
    );
    // SAFETY: kill(2) on the learner host's supervisor, a child of this test.
    unsafe {
        libc::kill(l.0.id() as i32, libc::SIGINT);
    }
    let st = wait_exit(&mut l, Duration::from_secs(60), &dir, "learner");
    assert_eq!(st.code(), Some(130), "{}", log(&dir, "learner"));
}

#[test]
fn real_time_actors_keep_their_deadline_behind_20_ms_of_link_delay_each_way() {
    let Some(hosts) = simulated_hosts("delay", 35, 1) else {
        return;
    };
    let dir = scratch("hosts-delay");
    let exp = realtime_experiment(&dir, 600);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let mut l = learner(&hosts, &dir, &exp, &key, &[]);
    // The actor host reaches the learner host through a forwarder that holds every byte
    // 20 ms each way (this kernel may have no netem).
    let delay = Link {
        delay_ms: 20,
        ..Link::default()
    };
    let (_proxy, endpoint) = forwarder(&hosts, &dir, 1, &delay);
    let runs = dir.join("runs-host1");
    let mut a = KillOnDrop(
        hosts
            .armrl(
                &armrl_bin(),
                &hosts.actors[0],
                &[
                    "join",
                    &endpoint,
                    "--insecure-plaintext",
                    "--secret-file",
                    s(&key),
                    "--actors",
                    "2",
                    "--host",
                    "robot",
                    "--runs-dir",
                    s(&runs),
                ],
                &dir.join("host1.log"),
            )
            .spawn()
            .expect("armrl join"),
    );
    let limit = Duration::from_secs(120);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a, limit, &dir, "host1");

    let summary = completed_run(&dir);
    assert_eq!(u(&summary.replay, "lost_total"), 0, "{:?}", summary.replay);
    for actor in &summary.actors {
        let steps = u(actor, "env_steps");
        let p99 = actor["cycle_time_p99_us"].as_f64().unwrap();
        let misses = u(actor, "deadline_misses");
        // The 20 ms control period (50 Hz) holds: the cycle never waits for the network.
        assert!(steps >= 250, "{actor}");
        assert!(p99 < 20_000.0, "p99 cycle {p99} µs: {actor}");
        assert!(
            misses * 50 <= steps,
            "{misses} deadline misses in {steps} steps: {actor}"
        );
        assert_eq!(u(actor, "steps_dropped"), 0, "{actor}");
        assert_eq!(
            u(actor, "steps_acknowledged"),
            u(actor, "steps_sent"),
            "{actor}"
        );
    }
}

/// A free UDP port on loopback (bound, then let go).
fn free_udp_port() -> u16 {
    let l = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

#[test]
fn an_actor_host_on_the_learner_hosts_own_machine_takes_part_over_quic() {
    // What anyone tries before using two machines: both ends on one, sharing its /dev/shm
    // and /tmp (no namespaces, no root). The joining host's services are kept apart from
    // the learner host's. Over QUIC, with the run's certificates as `armrl certs new`
    // makes them and an actor host's copy of its three files.
    let dir = scratch("hosts-one-machine");
    let exp = experiment(&dir, 0, 20_000);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let (certs, copy) = (dir.join("certs"), dir.join("host-certs"));
    let out = std::process::Command::new(armrl_bin())
        .args(["certs", "new", s(&certs), "--name", "127.0.0.1"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    std::fs::create_dir_all(&copy).unwrap();
    for f in ["ca.pem", "join.pem", "join.key"] {
        std::fs::copy(certs.join(f), copy.join(f)).unwrap();
    }
    let endpoint = format!("quic/127.0.0.1:{}", free_udp_port());
    let spawn = |args: &[&str], name: &str| -> KillOnDrop {
        let out = std::fs::File::create(dir.join(format!("{name}.log"))).unwrap();
        KillOnDrop(
            std::process::Command::new(armrl_bin())
                .args(args)
                .stdout(out.try_clone().unwrap())
                .stderr(out)
                .spawn()
                .unwrap(),
        )
    };
    let (runs, host_runs) = (dir.join("runs-learner"), dir.join("runs-host1"));
    let mut l = spawn(
        &[
            "train",
            s(&exp),
            "--runs-dir",
            s(&runs),
            "--listen",
            &endpoint,
            "--certs",
            s(&certs),
            "--secret-file",
            s(&key),
            "--eval-episodes",
            "0",
        ],
        "learner",
    );
    // Hostile bytes first: 20,000 datagrams of random bytes and sizes at the QUIC port,
    // as fast as they go (a flood, and nothing a QUIC handshake can parse).
    wait_until(
        "the learner host listening",
        Duration::from_secs(60),
        || log(&dir, "learner").contains("serving the run"),
    );
    let port: u16 = endpoint.rsplit(':').next().unwrap().parse().unwrap();
    let noise = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    for _ in 0..20_000 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let len = 1 + (x % 1400) as usize;
        let bytes: Vec<u8> = (0..len).map(|i| (x >> (i % 57)) as u8).collect();
        let _ = noise.send_to(&bytes, ("127.0.0.1", port));
    }
    // A host with another run's certificates is turned away in the TLS handshake, told on
    // both sides, and the run goes on.
    let other = dir.join("other-certs");
    let out = std::process::Command::new(armrl_bin())
        .args(["certs", "new", s(&other), "--name", "127.0.0.1"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let stranger = std::process::Command::new(armrl_bin())
        .args([
            "join",
            &endpoint,
            "--certs",
            s(&other),
            "--secret-file",
            s(&key),
        ])
        .args([
            "--host",
            "stranger",
            "--runs-dir",
            s(&dir.join("runs-stranger")),
        ])
        .args(["--patience-s", "30"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&stranger.stderr);
    assert_eq!(stranger.status.code(), Some(2), "{said}");
    assert!(said.contains("did not accept this host"), "{said}");
    wait_until(
        "the learner host's word of it",
        Duration::from_secs(10),
        || log(&dir, "learner").contains("not of this run's authority"),
    );
    let mut a = spawn(
        &[
            "join",
            &endpoint,
            "--certs",
            s(&copy),
            "--secret-file",
            s(&key),
            "--actors",
            "2",
            "--host",
            "host1",
            "--runs-dir",
            s(&host_runs),
        ],
        "host1",
    );
    let limit = Duration::from_secs(120);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a, limit, &dir, "host1");
    let summary = completed_run(&dir);
    assert!(summary.env_steps >= 20_000, "{summary:?}");
    let replay = &summary.replay;
    assert_eq!(u(replay, "lost_total"), 0, "{replay}");
    every_step_sent_inserted_and_acknowledged(&summary);
    let h = host_summary(&dir, 1);
    assert_eq!(h["status"], "completed", "{h}");
    assert_eq!(h["run_id"], summary.run_id.as_str(), "{h}");
    assert_eq!(u(&h, "steps_sent"), u(&h, "steps_acknowledged"), "{h}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn replay_killed_three_times_on_the_learner_host_loses_no_step_of_the_remote_actors() {
    let Some(hosts) = simulated_hosts("replay", 36, 1) else {
        return;
    };
    let dir = scratch("hosts-replay");
    // PPO: the queue's fragments too.
    let exp = experiment(&dir, 0, 500_000);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let mut l = learner(&hosts, &dir, &exp, &key, &[]);
    let mut a = join(&hosts, &dir, 1, 2, &key);
    wait_for_steps(&dir, 1, 2);
    // This test's replay only (other tests' learner hosts run beside it; a restarted
    // replay has more arguments before `--run-dir`).
    let runs = dir.join("runs-learner");
    let replay_pids = || -> Vec<u32> {
        armrl_tests::pids_with(&format!("--run-dir {}", runs.display()))
            .into_iter()
            .filter(|p| {
                std::fs::read(format!("/proc/{p}/cmdline"))
                    .is_ok_and(|c| String::from_utf8_lossy(&c).contains("role\0replay\0"))
            })
            .collect()
    };
    for kill in 0..3 {
        let replay = replay_pids();
        assert_eq!(
            replay.len(),
            1,
            "replay processes before kill {kill}: {replay:?}"
        );
        // SAFETY: kill(2) on the test's own run's replay process.
        unsafe {
            libc::kill(replay[0] as i32, libc::SIGKILL);
        }
        // The supervisor restarts it from its snapshot and log (a new epoch), and the
        // remote actors' steps flow into it again.
        let before = steps_arrived(&dir, 1, 2);
        wait_until("replay restarted", Duration::from_secs(60), || {
            let now = replay_pids();
            now.len() == 1 && now[0] != replay[0]
        });
        wait_until(
            "the remote actors' steps flowing again",
            Duration::from_secs(60),
            || steps_arrived(&dir, 1, 2) >= before + 500,
        );
    }
    let limit = Duration::from_secs(240);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a, limit, &dir, "host1");
    let summary = completed_run(&dir);
    assert_eq!(summary.restarts.replay, 3, "{summary:?}");
    assert!(summary.env_steps >= 500_000);
    // Replay acknowledged only what its log had on disk, the actor host kept the rest and
    // sent it again: every step sent is in replay once.
    let replay = &summary.replay;
    assert_eq!(u(replay, "lost_total"), 0, "{replay}");
    assert_eq!(u(replay, "duplicates_total"), 0, "{replay}");
    every_step_sent_inserted_and_acknowledged(&summary);
    let h = host_summary(&dir, 1);
    assert_eq!(u(&h["link"], "steps_dropped"), 0, "{h}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn past_the_bound_real_time_actors_drop_their_oldest_kept_steps_and_count_them() {
    let Some(hosts) = simulated_hosts("bound", 37, 1) else {
        return;
    };
    let dir = scratch("hosts-bound");
    let exp = realtime_experiment(&dir, 1200);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let mut l = learner(&hosts, &dir, &exp, &key, &[]);
    // A store of one step per actor: a link down for 2 s overflows it at once.
    let mut a = join_with(&hosts, &dir, 1, 2, &key, &["--max-unacked-mib", "0"]);
    wait_for_steps(&dir, 1, 2);
    hosts.link(1, false);
    std::thread::sleep(Duration::from_secs(2));
    hosts.link(1, true);
    let limit = Duration::from_secs(120);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a, limit, &dir, "host1");

    let summary = completed_run(&dir);
    let h = host_summary(&dir, 1);
    let dropped = u(&h["link"], "steps_dropped");
    // The actors kept their period: they never waited for the link.
    for actor in &summary.actors {
        assert!(
            u(actor, "deadline_misses") * 50 <= u(actor, "env_steps"),
            "{actor}"
        );
    }
    // Dropped at the bound and counted, never silently: replay counts what never came as
    // lost, and inserted + lost == sent.
    assert!(dropped > 0, "{h}");
    let (inserted, lost) = (
        u(&summary.replay, "inserts_total"),
        u(&summary.replay, "lost_total"),
    );
    // (A dropped step may have crossed already: replay then has it.)
    assert!(lost <= dropped, "lost {lost}, dropped {dropped}");
    assert_eq!(inserted + lost, summary.steps_sent, "{:?}", summary.replay);
}

type Samples =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A hostile peer holding the run's credentials: it joins as a host of one actor through
/// the link's own parts (the hello, the liveliness token, the steps key), then sends what
/// it likes.
struct Rogue {
    session: zenoh::Session,
    keys: armrl_gateway::forward::Keys,
    id: u32,
    token: String,
    dims: (u16, u16),
    control: Samples,
    status: Samples,
    _alive: zenoh::liveliness::LivelinessToken,
}

impl Rogue {
    fn join(endpoint: &str, secret: &Path, name: &str) -> Self {
        use zenoh::Wait;
        let endpoint: armrl_gateway::Endpoint = endpoint.parse().unwrap();
        let secret = armrl_gateway::Secret::read(secret).unwrap();
        let session =
            armrl_gateway::session::connect(&endpoint, &secret, Duration::from_secs(30)).unwrap();
        let hello =
            armrl_gateway::hello::ask(&session, &endpoint, name, 1, Duration::from_secs(30))
                .unwrap();
        let keys = armrl_gateway::forward::Keys::of(&hello.offer.run_id);
        let id = hello.offer.first_actor_id;
        let token = keys.host(name, id);
        let dim = |k: &str| hello.offer.context[k].as_u64().unwrap() as u16;
        Self {
            control: session.declare_subscriber(&keys.control).wait().unwrap(),
            status: session.declare_subscriber(&keys.status).wait().unwrap(),
            _alive: session.liveliness().declare_token(&token).wait().unwrap(),
            dims: (dim("obs_dim"), dim("action_dim")),
            session,
            keys,
            id,
            token,
        }
    }

    /// Steps `from .. from + n` of its actor, as an actor makes them: one episode.
    fn steps(&self, from: u64, n: u64) -> Vec<Vec<u8>> {
        (from..from + n)
            .map(|seq| {
                let mut s = armrl_proto::Step::zeroed();
                (s.actor_id, s.seq, s.t) = (self.id, seq as u32, seq as u32);
                (s.obs_dim, s.action_dim, s.discount) = (self.dims.0, self.dims.1, 1.0);
                if seq == 0 {
                    s.flags = armrl_proto::step_flags::FIRST;
                }
                bytemuck::bytes_of(&s).to_vec()
            })
            .collect()
    }

    fn batch(&self, from: u64, n: u64) -> Vec<u8> {
        let steps = self.steps(from, n);
        let steps: Vec<&[u8]> = steps.iter().map(Vec::as_slice).collect();
        armrl_gateway::wire::encode_steps(self.id, from, 0, &steps)
    }

    fn send(&self, message: Vec<u8>) {
        use zenoh::Wait;
        self.session.put(&self.keys.steps, message).wait().unwrap();
    }

    /// What replay acknowledged of its actor, by the newest status heard.
    fn acknowledged(&self, newest: &mut u64) -> u64 {
        while let Ok(Some(s)) = self.status.try_recv() {
            let bytes = s.payload().to_bytes();
            if let Ok(st) = armrl_gateway::wire::open_pod::<armrl_proto::ReplayStatus>(&bytes) {
                *newest = (*newest).max(st.next_seq_per_actor[self.id as usize]);
            }
        }
        *newest
    }

    /// Why the learner host disconnected it, once it says so.
    fn expelled(&self) -> Option<String> {
        while let Ok(Some(s)) = self.control.try_recv() {
            if let Some(armrl_gateway::wire::Control::Expel { token, why }) =
                armrl_gateway::wire::Control::decode(&s.payload().to_bytes())
                && token == self.token
            {
                return Some(why);
            }
        }
        None
    }
}

#[test]
fn a_joined_host_that_sends_malformed_steps_is_disconnected_and_what_replay_acknowledged_stays() {
    // Three peers that hold the run's credentials join, have 50 steps each acknowledged,
    // then each sends one message of steps no armrl host makes: another protocol version,
    // a count that lies, a message larger than any batch. Each is told it is disconnected,
    // and what it sends after is refused; its 50 steps stay in replay. Then a real host
    // joins and the run completes. One machine, no root.
    let dir = scratch("hosts-malformed");
    let exp = experiment(&dir, 0, 20_000);
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let spawn = |args: &[&str], name: &str| -> KillOnDrop {
        let out = std::fs::File::create(dir.join(format!("{name}.log"))).unwrap();
        KillOnDrop(
            std::process::Command::new(armrl_bin())
                .args(args)
                .stdout(out.try_clone().unwrap())
                .stderr(out)
                .spawn()
                .unwrap(),
        )
    };
    let runs = dir.join("runs-learner");
    let mut l = spawn(
        &[
            "train",
            s(&exp),
            "--runs-dir",
            s(&runs),
            "--listen",
            &endpoint,
            "--secret-file",
            s(&key),
            "--eval-episodes",
            "0",
        ],
        "learner",
    );
    wait_until(
        "the learner host listening",
        Duration::from_secs(60),
        || log(&dir, "learner").contains("serving the run"),
    );
    type Malformed = fn(&Rogue) -> Vec<u8>;
    let kinds: [(&str, &str, Malformed); 3] = [
        ("rogue-version", "protocol v", |r| {
            let mut m = r.batch(50, 5);
            m[..4].copy_from_slice(&(armrl_proto::PROTOCOL_VERSION + 1).to_le_bytes());
            m
        }),
        ("rogue-count", "more steps than bytes", |r| {
            let mut m = r.batch(50, 5);
            m[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
            m
        }),
        ("rogue-size", "oversized", |r| r.batch(50, 300)),
    ];
    let mut rogues = Vec::new();
    for (name, word, malformed) in kinds {
        let r = Rogue::join(&endpoint, &key, name);
        // Sent again each second until acknowledged, as a host sends what it keeps (the
        // first may go before the peer has heard of the learner host's subscriber).
        let (mut acked, mut sent_at) = (0, None::<Instant>);
        wait_until(
            "replay acknowledging the peer's 50 steps",
            Duration::from_secs(30),
            || {
                if sent_at.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
                    r.send(r.batch(0, 50));
                    sent_at = Some(Instant::now());
                }
                r.acknowledged(&mut acked) >= 50
            },
        );
        r.send(malformed(&r));
        let mut why = None;
        wait_until(
            "the peer told it is disconnected",
            Duration::from_secs(10),
            || {
                why = why.take().or_else(|| r.expelled());
                why.is_some()
            },
        );
        let why = why.unwrap();
        assert!(why.contains(word), "{name}: {why}");
        // What it sends after (good steps, as it happens) is refused.
        r.send(r.batch(50, 10));
        rogues.push(r);
    }
    let mut a = spawn(
        &[
            "join",
            &endpoint,
            "--secret-file",
            s(&key),
            "--actors",
            "1",
            "--host",
            "host1",
            "--runs-dir",
            s(&dir.join("runs-host1")),
        ],
        "host1",
    );
    let limit = Duration::from_secs(120);
    // The rogues' links stay up to the end, disconnected: the run does not wait for them.
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a, limit, &dir, "host1");
    let said = log(&dir, "learner");
    for r in &rogues {
        let name = r.token.rsplit('/').next().unwrap();
        let name = &name[..name.rfind('-').unwrap()];
        assert_eq!(
            said.matches(&format!("actor host {name} sent")).count(),
            1,
            "{said}"
        );
    }
    assert!(said.contains("refused and disconnected"), "{said}");
    let summary = completed_run(&dir);
    let replay = &summary.replay;
    let inserted = replay["inserts_per_actor"].as_array().unwrap();
    for r in &rogues {
        assert_eq!(inserted[r.id as usize], 50, "{replay}");
    }
    assert_eq!(u(replay, "lost_total"), 0, "{replay}");
    assert_eq!(
        u(replay, "inserts_total"),
        summary.steps_sent + 150,
        "{replay}"
    );
    let hosts = summary.actor_hosts.unwrap();
    assert_eq!(u(&hosts, "hosts_disconnected"), 3, "{hosts}");
    // Each malformed message and each batch after it.
    assert!(u(&hosts, "messages_refused") >= 6, "{hosts}");
    let listed = hosts["hosts"].as_array().unwrap();
    for (r, (_, word, _)) in rogues.iter().zip(kinds) {
        let h = listed
            .iter()
            .find(|h| h["first_actor_id"] == r.id)
            .unwrap_or_else(|| panic!("{hosts}"));
        assert!(
            h["disconnected_for"].as_str().unwrap().contains(word),
            "{h}"
        );
    }
    let h = host_summary(&dir, 1);
    assert_eq!(h["status"], "completed", "{h}");
    assert_eq!(u(&h, "steps_sent"), u(&h, "steps_acknowledged"), "{h}");
    std::fs::remove_dir_all(dir).unwrap();
}

/// The TCP payload carried from `port` in `frames` (Ethernet, IPv4), one stream per
/// receiving port, each put back in sequence order (a segment sent again counts once).
fn tcp_streams_from(frames: &[Vec<u8>], port: u16) -> Vec<Vec<u8>> {
    let mut by_peer: std::collections::BTreeMap<
        u16,
        (u32, std::collections::BTreeMap<u32, Vec<u8>>),
    > = Default::default();
    for f in frames {
        if f.len() < 34 || f[12..14] != [0x08, 0x00] || f[23] != 6 {
            continue;
        }
        let ip = 14;
        let total = usize::from(u16::from_be_bytes([f[ip + 2], f[ip + 3]]));
        let t = ip + usize::from(f[ip] & 0x0f) * 4;
        if f.len() < t + 20 || f.len() < ip + total {
            continue;
        }
        let (src, dst) = (
            u16::from_be_bytes([f[t], f[t + 1]]),
            u16::from_be_bytes([f[t + 2], f[t + 3]]),
        );
        let seq = u32::from_be_bytes(f[t + 4..t + 8].try_into().unwrap());
        let data = &f[t + usize::from(f[t + 12] >> 4) * 4..ip + total];
        if src != port || data.is_empty() {
            continue;
        }
        let (first, segments) = by_peer.entry(dst).or_insert((seq, Default::default()));
        segments.insert(seq.wrapping_sub(*first), data.to_vec());
    }
    by_peer
        .into_values()
        .map(|(_, segments)| {
            let mut stream = Vec::new();
            for (at, data) in segments {
                let at = at as usize;
                if at + data.len() > stream.len() {
                    let from = stream.len().saturating_sub(at).min(data.len());
                    stream.extend_from_slice(&data[from..]);
                }
            }
            stream
        })
        .collect()
}

/// The first weights message in `stream`: the envelope, a `WeightsHeader` of version 1 and
/// no updates (the untrained policy), then its parameters.
fn first_weights(stream: &[u8]) -> Option<Vec<u8>> {
    let mut head = armrl_proto::PROTOCOL_VERSION.to_le_bytes().to_vec();
    head.extend_from_slice(&0u32.to_le_bytes());
    head.extend_from_slice(&1u64.to_le_bytes());
    (0..stream.len().saturating_sub(40)).find_map(|i| {
        let m = &stream[i..];
        if !m.starts_with(&head) || m[24..32] != [0; 8] || m[36..40] != [0; 4] {
            return None;
        }
        let n = u32::from_le_bytes(m[32..36].try_into().unwrap()) as usize;
        let message = m.get(..40 + 4 * n)?;
        let finite = message[40..]
            .chunks_exact(4)
            .all(|c| f32::from_le_bytes(c.try_into().unwrap()).abs() < 10.0);
        (n > 100 && finite).then(|| message.to_vec())
    })
}

/// Whether any frame holds a 64-byte window of `message`.
fn holds_a_window_of(frames: &[Vec<u8>], message: &[u8]) -> bool {
    const W: usize = 64;
    let key = |b: &[u8]| u64::from_le_bytes(b[..8].try_into().unwrap());
    let starts: std::collections::HashSet<u64> = message.windows(W).map(key).collect();
    frames.iter().any(|f| {
        f.windows(W)
            .any(|w| starts.contains(&key(w)) && message.windows(W).any(|m| m == w))
    })
}

fn holds(frames: &[Vec<u8>], needle: &[u8]) -> bool {
    frames
        .iter()
        .any(|f| f.windows(needle.len()).any(|w| w == needle))
}

#[test]
fn over_quic_the_wire_shows_neither_experiment_nor_weights_and_a_5_s_drop_under_5_percent_loss_loses_nothing()
 {
    let Some(hosts) = simulated_hosts("wire", 38, 1) else {
        return;
    };
    let dir = scratch("hosts-wire");
    let name = "wire-canary-q7z3";
    let yaml = |total: u64| {
        let text = std::fs::read_to_string(experiment(&dir, 0, total))
            .unwrap()
            .replace("experiment: hosts", &format!("experiment: {name}"));
        let path = dir.join(format!("{total}.yaml"));
        std::fs::write(&path, text).unwrap();
        path
    };
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let summary_of = |runs: &Path| {
        let summary = read_summary(&only_run_dir(runs, name));
        assert_eq!(summary.status, RunStatus::Completed, "{summary:?}");
        summary
    };
    let limit = Duration::from_secs(240);

    // Plaintext first: what the wire shows of a run, so that the test can fail.
    let capture = hosts.capture(1, 256 << 20).unwrap();
    let mut l = learner(&hosts, &dir, &yaml(5_000), &key, &[]);
    let mut a = join(&hosts, &dir, 1, 1, &key);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a, limit, &dir, "host1");
    let plain = capture.stop();
    summary_of(&dir.join("runs-learner"));
    assert!(holds(&plain, name.as_bytes()), "{} frames", plain.len());
    let weights = tcp_streams_from(&plain, 7447)
        .iter()
        .find_map(|s| first_weights(s))
        .expect("the first weights message in the plaintext capture");
    assert!(holds_a_window_of(&plain, &weights));
    for d in ["runs-learner", "runs-host1"] {
        std::fs::remove_dir_all(dir.join(d)).unwrap();
    }

    // Over QUIC, through a forwarder that drops 5 % of the datagrams each way.
    let certs = dir.join("certs");
    let out = std::process::Command::new(armrl_bin())
        .args([
            "certs",
            "new",
            s(&certs),
            "--name",
            &hosts.learner_address(1),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let capture = hosts.capture(1, 256 << 20).unwrap();
    let exp = yaml(150_000);
    let runs = dir.join("runs-learner");
    let mut l = KillOnDrop(
        hosts
            .armrl(
                &armrl_bin(),
                &hosts.learner,
                &[
                    "train",
                    s(&exp),
                    "--runs-dir",
                    s(&runs),
                    "--listen",
                    "quic/0.0.0.0:7447",
                    "--certs",
                    s(&certs),
                    "--secret-file",
                    s(&key),
                    "--eval-episodes",
                    "0",
                ],
                &dir.join("learner.log"),
            )
            .spawn()
            .unwrap(),
    );
    let lossy = Link {
        loss_percent: 5.0,
        ..Link::default()
    };
    let (mut command, endpoint) =
        hosts.udp_forwarder(&armrl_bin(), 1, &lossy, &dir.join("proxy.log"));
    let _proxy = KillOnDrop(command.spawn().unwrap());
    wait_until("the forwarder listening", Duration::from_secs(30), || {
        log(&dir, "proxy").contains("forwarding")
    });
    let mut a = KillOnDrop(
        hosts
            .armrl(
                &armrl_bin(),
                &hosts.actors[0],
                &[
                    "join",
                    &endpoint,
                    "--certs",
                    s(&certs),
                    "--secret-file",
                    s(&key),
                    "--actors",
                    "2",
                    "--host",
                    "host1",
                    "--runs-dir",
                    s(&dir.join("runs-host1")),
                ],
                &dir.join("host1.log"),
            )
            .spawn()
            .unwrap(),
    );
    wait_until(
        "the actor host's steps flowing",
        Duration::from_secs(90),
        || {
            log(&dir, "learner").contains("joined") && {
                let run = only_entry(&runs.join(name));
                run.is_some_and(|r| {
                    armrl_run::records::episodes_readable(&r.join("episodes.csv")).len() >= 5
                })
            }
        },
    );
    hosts.link(1, false);
    std::thread::sleep(Duration::from_secs(5));
    hosts.link(1, true);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut a, limit, &dir, "host1");
    let sealed = capture.stop();

    let summary = summary_of(&runs);
    let h = host_summary(&dir, 1);
    assert!(u(&h["link"], "steps_resent") > 0, "{h}");
    assert_eq!(u(&summary.replay, "lost_total"), 0, "{:?}", summary.replay);
    assert_eq!(u(&summary.replay, "inserts_total"), u(&h, "steps_sent"));
    assert_eq!(u(&h, "steps_sent"), u(&h, "steps_acknowledged"), "{h}");
    let bytes: usize = sealed.iter().map(Vec::len).sum();
    assert!(bytes > 1 << 20, "{} frames, {bytes} bytes", sealed.len());
    assert!(
        !holds(&sealed, name.as_bytes()),
        "the experiment's name on the wire"
    );
    assert!(
        !holds_a_window_of(&sealed, &weights),
        "64 bytes of the first weights on the wire"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

/// The UDP payloads sent to `port` in `frames` (Ethernet, IPv4), in the order they went.
fn udp_payloads_to(frames: &[Vec<u8>], port: u16) -> Vec<Vec<u8>> {
    frames
        .iter()
        .filter(|f| f.len() >= 42 && f[12..14] == [0x08, 0x00] && f[23] == 17)
        .filter_map(|f| {
            let ip = 14;
            let total = usize::from(u16::from_be_bytes([f[ip + 2], f[ip + 3]]));
            let udp = ip + usize::from(f[ip] & 0x0f) * 4;
            let dst = u16::from_be_bytes([f[udp + 2], f[udp + 3]]);
            (dst == port && f.len() >= ip + total).then(|| f[udp + 8..ip + total].to_vec())
        })
        .collect()
}

/// `n` QUIC handshakes to `target` begun and never finished: each a fresh connection (its
/// own connection id, from its own port) of which only the first datagram goes, the client's
/// Initial with its TLS ClientHello offering Zenoh's protocols. The learner host answers
/// each and waits for a client that never speaks again.
fn unfinished_handshakes(target: std::net::SocketAddr, n: usize, ca_pem: &[u8]) {
    use rustls::pki_types::{CertificateDer, pem::PemObject};
    use std::sync::Arc;
    let mut roots = rustls::RootCertStore::empty();
    roots
        .add(CertificateDer::from_pem_slice(ca_pem).unwrap())
        .unwrap();
    // ring: the provider the tree builds, as Zenoh's QUIC link uses it.
    #[expect(
        deprecated,
        reason = "ring has no post-quantum key exchange; none is needed here"
    )]
    let provider = rustls::crypto::ring::default_provider();
    let mut tls = rustls::ClientConfig::builder_with_provider(Arc::new(provider))
        .with_protocol_versions(&[&rustls::version::TLS13])
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    tls.alpn_protocols = ["zenoh-ms-mr", "zenoh-ms", "zenoh-mr", "zenoh", "hq-29"]
        .map(|p| p.as_bytes().to_vec())
        .to_vec();
    let quic = quinn_proto::crypto::rustls::QuicClientConfig::try_from(tls).unwrap();
    let config = quinn_proto::ClientConfig::new(Arc::new(quic));
    let mut endpoint = quinn_proto::Endpoint::new(Arc::new(Default::default()), None, false, None);
    for _ in 0..n {
        let socket = std::net::UdpSocket::bind("0.0.0.0:0").unwrap();
        let (_, mut conn) = endpoint
            .connect(Instant::now(), config.clone(), target, "learner")
            .unwrap();
        let mut buf = Vec::new();
        if let Some(t) = conn.poll_transmit(Instant::now(), 1, &mut buf) {
            let _ = socket.send_to(&buf[..t.size], target);
        }
    }
}

#[test]
fn hostile_quic_peers_from_two_hosts_leave_the_run_going_and_a_host_joins_after_them() {
    // Host 1 joins and leaves (a previous session, captured). Then hosts 2 and 3 each
    // replay that capture, begin 200 QUIC handshakes they never finish (each from a new
    // port) and send 5,000 datagrams of random bytes; then host 1 joins again, and the run
    // completes. The learner host says each kind of refusal once per source, never one
    // line per packet. (Zenoh 1.10.2's QUIC acceptor, unpatched, waited out each unfinished
    // handshake before the next connection: the next join did not get in within 120 s.)
    let Some(hosts) = simulated_hosts("hostile", 39, 3) else {
        return;
    };
    let dir = scratch("hosts-hostile");
    let key = secret(&dir, "run.secret", "lab:correct-horse-battery");
    let certs = dir.join("certs");
    let mut new = std::process::Command::new(armrl_bin());
    new.args(["certs", "new", s(&certs)]);
    for k in 1..=3 {
        new.args(["--name", &hosts.learner_address(k)]);
    }
    let out = new.output().unwrap();
    assert!(out.status.success(), "{out:?}");
    // Long enough for the unfinished handshakes to time out (10 s) while it runs.
    let exp = experiment(&dir, 0, 400_000);
    let runs = dir.join("runs-learner");
    let mut l = KillOnDrop(
        hosts
            .armrl(
                &armrl_bin(),
                &hosts.learner,
                &[
                    "train",
                    s(&exp),
                    "--runs-dir",
                    s(&runs),
                    "--listen",
                    "quic/0.0.0.0:7447",
                    "--certs",
                    s(&certs),
                    "--secret-file",
                    s(&key),
                    "--eval-episodes",
                    "0",
                ],
                &dir.join("learner.log"),
            )
            .spawn()
            .unwrap(),
    );
    let endpoint = format!("quic/{}:7447", hosts.learner_address(1));
    let join_as = |k: usize, session: &str, actors: &str| -> KillOnDrop {
        KillOnDrop(
            hosts
                .armrl(
                    &armrl_bin(),
                    &hosts.actors[k - 1],
                    &[
                        "join",
                        &endpoint,
                        "--certs",
                        s(&certs),
                        "--secret-file",
                        s(&key),
                        "--actors",
                        actors,
                        "--host",
                        "host1",
                        "--runs-dir",
                        s(&dir.join(format!("runs-{session}"))),
                    ],
                    &dir.join(format!("{session}.log")),
                )
                .spawn()
                .unwrap(),
        )
    };
    let capture = hosts.capture(1, 64 << 20).unwrap();
    let mut first = join_as(1, "first", "1");
    wait_until("the first session's steps", Duration::from_secs(90), || {
        log(&dir, "learner").contains("host1 joined")
            && only_entry(&runs.join("hosts")).is_some_and(|r| {
                armrl_run::records::episodes_readable(&r.join("episodes.csv")).len() >= 3
            })
    });
    // SAFETY: kill(2) on the process group the test started (a Ctrl-C).
    unsafe {
        libc::kill(-(first.0.id() as i32), libc::SIGINT);
    }
    let st = wait_exit(&mut first, Duration::from_secs(60), &dir, "first");
    assert_eq!(st.code(), Some(130), "{}", log(&dir, "first"));
    let datagrams = udp_payloads_to(&capture.stop(), 7447);
    assert!(
        datagrams.len() > 100,
        "{} datagrams captured",
        datagrams.len()
    );

    let ca = std::fs::read(certs.join("ca.pem")).unwrap();
    // Both hostile hosts at once, each at the learner host's address on its own link.
    let t0 = Instant::now();
    std::thread::scope(|scope| {
        for k in [2usize, 3] {
            let (datagrams, ca) = (datagrams.clone(), ca.clone());
            let target: std::net::SocketAddr = format!("{}:7447", hosts.learner_address(k))
                .parse()
                .unwrap();
            let hosts = &hosts;
            scope.spawn(move || {
                hosts
                    .on_actor_host(k, move || {
                        let any = std::net::UdpSocket::bind("0.0.0.0:0").unwrap();
                        for d in &datagrams {
                            let _ = any.send_to(d, target);
                        }
                        unfinished_handshakes(target, 200, &ca);
                        let mut x: u64 = 0x9e37_79b9_7f4a_7c15 ^ k as u64;
                        for _ in 0..5_000 {
                            x ^= x << 13;
                            x ^= x >> 7;
                            x ^= x << 17;
                            let len = 1 + (x % 1400) as usize;
                            let bytes: Vec<u8> = (0..len).map(|i| (x >> (i % 57)) as u8).collect();
                            let _ = any.send_to(&bytes, target);
                        }
                    })
                    .unwrap();
            });
        }
    });
    let flooded = t0.elapsed();
    let joined_before = log(&dir, "learner").matches("host1 joined").count();
    let t1 = Instant::now();
    let mut second = join_as(1, "second", "2");
    wait_until(
        "the second session joined",
        Duration::from_secs(120),
        || log(&dir, "learner").matches("host1 joined").count() > joined_before,
    );
    let to_join = t1.elapsed();
    wait_until(
        "the learner host's word of both sources",
        Duration::from_secs(60),
        || {
            let said = log(&dir, "learner");
            [2, 3]
                .iter()
                .all(|k| said.contains(&format!("refused a host at 10.39.{k}.2 ")))
        },
    );
    let limit = Duration::from_secs(240);
    exit_ok(&mut l, limit, &dir, "learner");
    exit_ok(&mut second, limit, &dir, "second");
    let summary = completed_run(&dir);
    assert_eq!(u(&summary.replay, "lost_total"), 0, "{:?}", summary.replay);
    let joined = only_entry(&dir.join("runs-second").join("joined")).unwrap();
    let h = read_json(&joined.join("summary.json"));
    assert_eq!(h["status"], "completed", "{h}");
    assert_eq!(u(&h, "steps_sent"), u(&h, "steps_acknowledged"), "{h}");
    let said = log(&dir, "learner");
    let lines = said.lines().filter(|l| !l.starts_with('[')).count();
    assert!(
        lines < 40,
        "{lines} lines of the learner host's log:\n{said}"
    );
    let refusals: Vec<&str> = said.lines().filter(|l| l.contains("refused")).collect();
    eprintln!(
        "hostile peers: {} datagrams replayed, 400 unfinished handshakes, 10,000 random datagrams in {flooded:?}; the next join took {to_join:?}; the learner host said:\n{}",
        2 * datagrams.len(),
        refusals.join("\n")
    );
    // Each source is named, and said once per 5 s at most.
    for k in [2, 3] {
        let source = format!("refused a host at 10.39.{k}.2 ");
        assert!(refusals.iter().any(|l| l.contains(&source)), "{said}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}
