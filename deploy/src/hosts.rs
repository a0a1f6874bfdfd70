//! Simulated hosts for the across-hosts tests and benchmarks: Linux network namespaces joined by veth
//! pairs, each process started in its own mount namespace with a private `/dev/shm` and
//! iceoryx2 root (`/tmp/armrl-<uid>`), so no host reaches another's shared memory and the
//! only path between them is the network. Faults: a link set down, random packet loss with
//! nftables.
//!
//! Needs root, `ip` (iproute2), `unshare` (util-linux) and `nft` (nftables). Missing any,
//! [`Hosts::new`] fails the test saying what to install, unless `ARMRL_SKIP_HOST_TESTS=1`
//! is set, when it returns `None` and the test passes without running.

use std::path::Path;
use std::process::{Command, Stdio};

/// The environment variable that skips the across-hosts tests.
pub const SKIP: &str = "ARMRL_SKIP_HOST_TESTS";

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

fn missing() -> Option<String> {
    // SAFETY: geteuid cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        return Some("these tests make network namespaces and must run as root".into());
    }
    for (tool, package) in [
        ("ip", "iproute2"),
        ("unshare", "util-linux"),
        ("nft", "nftables"),
    ] {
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
    /// `10.<net>.0.0/16`; `None` if the prerequisites are missing and [`SKIP`] is set.
    pub fn new(tag: &str, net: u8, n: usize) -> Option<Self> {
        if let Some(why) = missing() {
            if std::env::var_os(SKIP).is_some_and(|v| v == "1") {
                eprintln!("skipped ({SKIP}=1): {why}");
                return None;
            }
            panic!("{why}; or set {SKIP}=1 to skip the across-hosts tests");
        }
        Some(Self::make(tag, net, n).unwrap_or_else(|e| panic!("{e}")))
    }

    /// [`Self::new`] for a command: what is missing, or what failed, as an error.
    pub fn try_new(tag: &str, net: u8, n: usize) -> Result<Self, String> {
        if let Some(why) = missing() {
            return Err(why);
        }
        Self::make(tag, net, n)
    }

    fn make(tag: &str, net: u8, n: usize) -> Result<Self, String> {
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

    /// A forwarder in the learner host's namespace that adds `delay_ms` each way between
    /// actor host `k` and a learner host listening on port 7447 (`armrl bench delay-proxy`,
    /// where the kernel has no netem), and the endpoint host `k` joins through it.
    pub fn delay_proxy(
        &self,
        bin: &Path,
        k: usize,
        delay_ms: u64,
        log: &Path,
    ) -> (Command, String) {
        let listen = format!("{}:7448", self.learner_address(k));
        let ms = delay_ms.to_string();
        let args = [
            "bench",
            "delay-proxy",
            "--listen",
            &listen,
            "--to",
            "127.0.0.1:7447",
            "--delay-ms",
            &ms,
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

    /// Drops `percent` % of actor host `k`'s packets, both ways, at random.
    pub fn loss(&self, k: usize, percent: u32) {
        let ns = &self.actors[k - 1];
        let dev = self.actor_link(k);
        let rules = format!(
            "table inet armrl_loss {{\n chain out {{ type filter hook output priority 0; oifname \"{dev}\" numgen random mod 100 < {percent} drop; }}\n chain in {{ type filter hook input priority 0; iifname \"{dev}\" numgen random mod 100 < {percent} drop; }}\n}}\n"
        );
        let path = std::env::temp_dir().join(format!("{ns}.nft"));
        std::fs::write(&path, rules).expect("rules file");
        run(&[
            "ip",
            "netns",
            "exec",
            ns,
            "nft",
            "-f",
            &path.display().to_string(),
        ])
        .expect("nft rules");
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
