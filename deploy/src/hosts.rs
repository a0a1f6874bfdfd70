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
    /// The share of datagrams dropped, each way, % (a UDP forwarder's: QUIC's loss).
    pub loss_percent: f64,
}

impl Link {
    /// Refuses a share of stalls outside [0, 100], named.
    pub fn check(&self) -> Result<(), String> {
        for (flag, share) in [
            ("--stall-percent", self.stall_percent),
            ("--loss-percent", self.loss_percent),
        ] {
            if !(0.0..=100.0).contains(&share) {
                return Err(format!(
                    "{flag} {share}: expected a share between 0 and 100"
                ));
            }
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
        if self.loss_percent > 0.0 {
            write!(f, ", {} % of datagrams dropped", self.loss_percent)?;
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
        self.forwarder_of("tcp", bin, k, link, log)
    }

    /// [`Self::forwarder`] of UDP datagrams, for a learner host listening on QUIC port
    /// 7447: its endpoint is `quic/…`.
    pub fn udp_forwarder(
        &self,
        bin: &Path,
        k: usize,
        link: &Link,
        log: &Path,
    ) -> (Command, String) {
        self.forwarder_of("quic", bin, k, link, log)
    }

    fn forwarder_of(
        &self,
        scheme: &str,
        bin: &Path,
        k: usize,
        link: &Link,
        log: &Path,
    ) -> (Command, String) {
        let listen = format!("{}:7448", self.learner_address(k));
        let (ms, percent, stall, loss) = (
            link.delay_ms.to_string(),
            link.stall_percent.to_string(),
            link.stall_ms.to_string(),
            link.loss_percent.to_string(),
        );
        let mut args = vec![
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
            "--loss-percent",
            &loss,
        ];
        if scheme == "quic" {
            args.push("--udp");
        }
        (
            self.armrl(bin, &self.learner, &args, log),
            format!("{scheme}/{listen}"),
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

/// A packet capture on one interface of a network namespace, as `tcpdump` would make it
/// (a fresh machine has none): an `AF_PACKET` socket opened by a thread that entered the
/// namespace, every frame either way, up to a number of bytes. [`Capture::stop`] ends it.
pub struct Capture {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<Vec<Vec<u8>>>,
}

impl Hosts {
    /// Starts capturing the frames of the learner host's link to actor host `k` (1-based),
    /// both ways, keeping at most `limit` bytes of them.
    pub fn capture(&self, k: usize, limit: usize) -> Result<Capture, String> {
        Capture::start(&self.learner, &format!("armrl{}l{k}", self.net), limit)
    }
}

impl Capture {
    /// Captures on `interface` of network namespace `netns` (one `ip netns add` made).
    pub fn start(netns: &str, interface: &str, limit: usize) -> Result<Self, String> {
        use std::os::fd::AsRawFd;
        use std::sync::atomic::{AtomicBool, Ordering};
        let ns = std::fs::File::open(format!("/var/run/netns/{netns}"))
            .map_err(|e| format!("network namespace {netns}: {e}"))?;
        let name = std::ffi::CString::new(interface).map_err(|e| e.to_string())?;
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (ready, started) = std::sync::mpsc::channel::<Result<(), String>>();
        let halt = stop.clone();
        let thread = std::thread::spawn(move || {
            let io = |what: &str| format!("{what}: {}", std::io::Error::last_os_error());
            // SAFETY: setns(2) on an open namespace file moves this thread alone into it;
            // socket, bind, setsockopt, recv and close on the socket this thread owns, with
            // buffers and lengths of their own sizes.
            let fd = unsafe {
                if libc::setns(ns.as_raw_fd(), libc::CLONE_NEWNET) != 0 {
                    let _ = ready.send(Err(io("setns")));
                    return Vec::new();
                }
                let all = (libc::ETH_P_ALL as u16).to_be();
                let fd = libc::socket(libc::AF_PACKET, libc::SOCK_RAW, i32::from(all));
                if fd < 0 {
                    let _ = ready.send(Err(io("AF_PACKET socket")));
                    return Vec::new();
                }
                let mut at: libc::sockaddr_ll = std::mem::zeroed();
                at.sll_family = libc::AF_PACKET as u16;
                at.sll_protocol = all;
                at.sll_ifindex = libc::if_nametoindex(name.as_ptr()) as i32;
                let timeout = libc::timeval {
                    tv_sec: 0,
                    tv_usec: 50_000,
                };
                let room: libc::c_int = 64 << 20;
                let bound = at.sll_ifindex != 0
                    && libc::bind(
                        fd,
                        (&raw const at).cast(),
                        size_of::<libc::sockaddr_ll>() as u32,
                    ) == 0
                    && libc::setsockopt(
                        fd,
                        libc::SOL_SOCKET,
                        libc::SO_RCVTIMEO,
                        (&raw const timeout).cast(),
                        size_of::<libc::timeval>() as u32,
                    ) == 0;
                // Room for bursts (root may pass the system's limit).
                libc::setsockopt(
                    fd,
                    libc::SOL_SOCKET,
                    libc::SO_RCVBUFFORCE,
                    (&raw const room).cast(),
                    size_of::<libc::c_int>() as u32,
                );
                if !bound {
                    let _ = ready.send(Err(io("bind to the interface")));
                    libc::close(fd);
                    return Vec::new();
                }
                fd
            };
            let _ = ready.send(Ok(()));
            let (mut frames, mut kept) = (Vec::new(), 0);
            let mut buf = vec![0u8; 1 << 16];
            while !halt.load(Ordering::Relaxed) {
                // SAFETY: as above.
                let n = unsafe { libc::recv(fd, buf.as_mut_ptr().cast(), buf.len(), 0) };
                if n > 0 && kept < limit {
                    kept += n as usize;
                    frames.push(buf[..n as usize].to_vec());
                }
            }
            // SAFETY: as above.
            unsafe { libc::close(fd) };
            frames
        });
        started
            .recv()
            .map_err(|_| "the capture thread ended".to_string())??;
        Ok(Self { stop, thread })
    }

    /// Ends the capture: the frames, in the order they came.
    pub fn stop(self) -> Vec<Vec<u8>> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap_or_default()
    }
}

impl Hosts {
    /// Runs `f` on a thread inside actor host `k`'s (1-based) network namespace: sockets it
    /// opens are that host's, reaching the learner host as it would (a hostile peer's
    /// datagrams, from its own address).
    pub fn on_actor_host<T: Send + 'static>(
        &self,
        k: usize,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, String> {
        use std::os::fd::AsRawFd;
        let ns = &self.actors[k - 1];
        let file = std::fs::File::open(format!("/var/run/netns/{ns}"))
            .map_err(|e| format!("network namespace {ns}: {e}"))?;
        std::thread::spawn(move || {
            // SAFETY: setns(2) on an open namespace file moves this thread alone into it.
            if unsafe { libc::setns(file.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
                return Err(format!("setns: {}", std::io::Error::last_os_error()));
            }
            Ok(f())
        })
        .join()
        .map_err(|_| "the thread in the namespace panicked".to_string())?
    }
}
