//! Simulated hosts for the across-hosts tests and benchmarks: Linux network namespaces joined by veth
//! pairs, each process started in its own mount namespace with a private `/dev/shm` and
//! iceoryx2 root (`/tmp/armrl-<uid>`), so no host reaches another's shared memory and the
//! only path between them is the network. Faults: a link set down, and delay and stalls
//! through armrl's own forwarder (`armrl bench delay-proxy`: this kernel has no netem, and a
//! fresh machine no nftables).
//!
//! Needs root, `ip` (iproute2) and `unshare` (util-linux); [`missing`] says what a machine
//! lacks of them, so that a test can say it skips and why.

use std::path::Path;
use std::process::{Command, Stdio};

/// What a forwarder between two hosts does to the bytes it carries, each way.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Link {
    /// Every byte is held this long, ms.
    pub delay_ms: u64,
    /// The share of the forwarder's reads (up to 64 KiB each) that stall, %.
    pub stall_percent: f64,
    /// How long a stalled read is held more, and everything behind it, ms.
    pub stall_ms: u64,
}

impl Link {
    /// Refuses a share of stalls outside [0, 100], named.
    pub fn check(&self) -> Result<(), String> {
        if !(0.0..=100.0).contains(&self.stall_percent) {
            return Err(format!(
                "--stall-percent {}: expected a share between 0 and 100",
                self.stall_percent
            ));
        }
        Ok(())
    }
}

impl std::fmt::Display for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ms delay each way", self.delay_ms)?;
        if self.stall_percent > 0.0 {
            write!(
                f,
                ", {} % of reads stalled {} ms",
                self.stall_percent, self.stall_ms
            )?;
        }
        Ok(())
    }
}

/// A learner host and actor hosts, each actor host joined to the learner host by its own
/// veth pair (`10.<net>.<k>.1` on the learner's side, `10.<net>.<k>.2` on host k's).
pub struct Hosts {
    /// The learner host's namespace.
    pub learner: String,
    /// The actor hosts' namespaces.
    pub actors: Vec<String>,
    net: u8,
}

fn run(args: &[&str]) -> Result<(), String> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| format!("{}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// What this machine lacks to simulate hosts (root, `ip`, `unshare`), with what to install;
/// `None` if nothing.
pub fn missing() -> Option<String> {
    // SAFETY: geteuid cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        return Some("these tests make network namespaces and must run as root".into());
    }
    for (tool, package) in [("ip", "iproute2"), ("unshare", "util-linux")] {
        let found = Command::new(tool)
            .arg(if tool == "unshare" { "--help" } else { "-V" })
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok();
        if !found {
            return Some(format!(
                "`{tool}` is missing: install {package} (apt-get install {package})"
            ));
        }
    }
    None
}

impl Hosts {
    /// A learner host and `n` actor hosts, named after `tag` (unique per test) on network
    /// `10.<net>.0.0/16`; what is [`missing`], or what failed, as an error.
    pub fn new(tag: &str, net: u8, n: usize) -> Result<Self, String> {
        if let Some(why) = missing() {
            return Err(why);
        }
        let pid = std::process::id() % 100_000;
        let learner = format!("armrl-{tag}-{pid}-l");
        let actors: Vec<String> = (1..=n).map(|k| format!("armrl-{tag}-{pid}-a{k}")).collect();
        let hosts = Self {
            learner,
            actors,
            net,
        };
        let setup = || -> Result<(), String> {
            run(&["ip", "netns", "add", &hosts.learner])?;
            run(&["ip", "-n", &hosts.learner, "link", "set", "lo", "up"])?;
            for (k, ns) in hosts.actors.iter().enumerate() {
                let k = k + 1;
                run(&["ip", "netns", "add", ns])?;
                run(&["ip", "-n", ns, "link", "set", "lo", "up"])?;
                let (l, a) = (format!("armrl{net}l{k}"), format!("armrl{net}a{k}"));
                run(&["ip", "link", "add", &l, "type", "veth", "peer", "name", &a])?;
                run(&["ip", "link", "set", &l, "netns", &hosts.learner])?;
                run(&["ip", "link", "set", &a, "netns", ns])?;
                let (la, aa) = (format!("10.{net}.{k}.1/24"), format!("10.{net}.{k}.2/24"));
                run(&["ip", "-n", &hosts.learner, "addr", "add", &la, "dev", &l])?;
                run(&["ip", "-n", ns, "addr", "add", &aa, "dev", &a])?;
                run(&["ip", "-n", &hosts.learner, "link", "set", &l, "up"])?;
                run(&["ip", "-n", ns, "link", "set", &a, "up"])?;
            }
            Ok(())
        };
        setup().map_err(|e| format!("cannot make the simulated hosts: {e}"))?;
        Ok(hosts)
    }

    /// The learner host's address as actor host `k` (1-based) reaches it.
    pub fn learner_address(&self, k: usize) -> String {
        format!("10.{}.{k}.1", self.net)
    }

    /// The interface of actor host `k` (1-based) towards the learner host.
    pub fn actor_link(&self, k: usize) -> String {
        format!("armrl{}a{k}", self.net)
    }

    /// A command that runs `armrl ARGS…` (the binary `bin`) in namespace `ns`, with its
    /// own shared memory, in its own process group (so the "host" can be signalled as a
    /// whole), its output into `log`.
    pub fn armrl(&self, bin: &Path, ns: &str, args: &[&str], log: &Path) -> Command {
        use std::os::unix::process::CommandExt;
        let script = "mount -t tmpfs tmpfs /dev/shm && d=/tmp/armrl-$(id -u) && mkdir -p $d && mount -t tmpfs tmpfs $d && exec \"$@\"";
        let log = std::fs::File::create(log).expect("log file");
        let mut c = Command::new("ip");
        c.args([
            "netns", "exec", ns, "unshare", "-m", "sh", "-c", script, "sh",
        ])
        .arg(bin)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log.try_clone().expect("log file"))
        .stderr(log)
        .process_group(0);
        c
    }

    /// A forwarder in the learner host's namespace that carries actor host `k`'s link to a
    /// learner host listening on port 7447 through `link` (`armrl bench delay-proxy`, where
    /// the kernel has no netem), and the endpoint host `k` joins through it.
    pub fn forwarder(&self, bin: &Path, k: usize, link: &Link, log: &Path) -> (Command, String) {
        let listen = format!("{}:7448", self.learner_address(k));
        let (ms, percent, stall) = (
            link.delay_ms.to_string(),
            link.stall_percent.to_string(),
            link.stall_ms.to_string(),
        );
        let args = [
            "bench",
            "delay-proxy",
            "--listen",
            &listen,
            "--to",
            "127.0.0.1:7447",
            "--delay-ms",
            &ms,
            "--stall-percent",
            &percent,
            "--stall-ms",
            &stall,
        ];
        (
            self.armrl(bin, &self.learner, &args, log),
            format!("tcp/{listen}"),
        )
    }

    /// Sets actor host `k`'s link down or up.
    pub fn link(&self, k: usize, up: bool) {
        run(&[
            "ip",
            "-n",
            &self.actors[k - 1],
            "link",
            "set",
            &self.actor_link(k),
            if up { "up" } else { "down" },
        ])
        .expect("link set");
    }

    /// Kills every process of actor host `k` at once (SIGKILL), as a host that dies.
    pub fn kill_host(&self, k: usize) {
        let out = Command::new("ip")
            .args(["netns", "pids", &self.actors[k - 1]])
            .output()
            .expect("ip netns pids");
        for pid in String::from_utf8_lossy(&out.stdout)
            .split_whitespace()
            .filter_map(|p| p.parse::<i32>().ok())
        {
            // SAFETY: kill(2) on a pid of the namespace the test made.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
            }
        }
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for ns in self.actors.iter().chain([&self.learner]) {
            let out = Command::new("ip").args(["netns", "pids", ns]).output();
            if let Ok(out) = out {
                for pid in String::from_utf8_lossy(&out.stdout)
                    .split_whitespace()
                    .filter_map(|p| p.parse::<i32>().ok())
                {
                    // SAFETY: kill(2) on a pid of the namespace the test made.
                    unsafe {
                        libc::kill(pid, libc::SIGKILL);
                    }
                }
            }
            let _ = run(&["ip", "netns", "del", ns]);
        }
    }
}
