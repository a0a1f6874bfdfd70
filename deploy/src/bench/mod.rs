//! `armrl bench …`: speed figures that users can reproduce, each reported as a ratio to a
//! baseline measured in the same run (these machines are shared and noisy; a bare time means
//! little).

pub mod across;
pub mod churn;
pub mod conv;
pub mod delay;
pub mod durability;
pub mod e2e;
pub mod env;
pub mod hosts;
pub mod link_stress;
pub mod live;
pub mod peak;
pub mod ppo;
pub mod record;
pub mod sac;
pub mod snapshot;
pub mod transport;

/// This machine's CPU as a figure should name it: the model (from /proc/cpuinfo) and its
/// widest vector unit.
pub fn cpu_name() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_owned())
    };
    let model = field("model name").unwrap_or_else(|| "unknown CPU".into());
    let flags = field("flags").unwrap_or_default();
    let simd = if flags.split(' ').any(|f| f == "avx512f") {
        "AVX-512"
    } else if flags.split(' ').any(|f| f == "avx2") {
        "AVX2"
    } else {
        "no AVX2"
    };
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{model}, {simd}, {cores} cores")
}

/// Simulated hosts for a benchmark across hosts (network namespaces, see
/// [`armrl::hosts`]), a fresh scratch directory `armrl-bench-<tag>-<pid>` and a secret file
/// in it for both hosts; `what` names the command in the error when the hosts cannot be made.
pub fn across_hosts(
    tag: &str,
    net: u8,
    what: &str,
) -> anyhow::Result<(armrl::hosts::Hosts, std::path::PathBuf, std::path::PathBuf)> {
    let hosts = armrl::hosts::Hosts::new(tag, net, 1).map_err(|e| {
        anyhow::anyhow!("{e}; `{what}` simulates two hosts with network namespaces")
    })?;
    let (dir, secret) = scratch_with_secret(tag)?;
    Ok((hosts, dir, secret))
}

/// A fresh scratch directory `armrl-bench-<tag>-<pid>` and a secret file in it (one
/// `user:password` line, 0600) for a benchmark's link.
pub fn scratch_with_secret(tag: &str) -> anyhow::Result<(std::path::PathBuf, std::path::PathBuf)> {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("armrl-bench-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let secret = dir.join("run.secret");
    std::fs::write(&secret, "bench:bench-secret-0123\n")?;
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600))?;
    Ok((dir, secret))
}

/// Runs a reference script (`cmd`, its program a Python; `what` names it in errors) to its
/// end and returns the JSON object it printed on its last line of stdout: the one contract
/// every baseline script in python/bench/ keeps. Its stderr is quoted when it fails.
pub fn reference_json(
    cmd: &mut std::process::Command,
    what: &str,
) -> anyhow::Result<serde_json::Value> {
    use anyhow::Context;
    let out = cmd
        .output()
        .with_context(|| format!("cannot run {what} ({:?})", cmd.get_program()))?;
    anyhow::ensure!(
        out.status.success(),
        "{what} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim().lines().last().unwrap_or(""))
        .with_context(|| format!("{what} printed no JSON on its last line"))
}

/// Waits up to `limit` for `child` (`what`) to exit, and fails unless it succeeded; its
/// `log`, if given, is quoted in the failure.
pub fn wait_child(
    mut child: std::process::Child,
    what: &str,
    limit: std::time::Duration,
    log: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    loop {
        if let Some(st) = child.try_wait()? {
            let said = log.map_or(String::new(), |l| {
                format!(":\n{}", std::fs::read_to_string(l).unwrap_or_default())
            });
            anyhow::ensure!(st.success(), "{what} failed ({st}){said}");
            return Ok(());
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            anyhow::bail!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Median of a non-empty list.
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// `armrl train` of the experiment `text` (named `name` inside, as its file names it) for
/// `steps` env steps in a fresh scratch directory `armrl-bench-<tag>-<pid>`; `read` gets
/// the run directory, and the scratch directory is removed afterwards.
pub fn train_scratch<T>(
    tag: &str,
    name: &str,
    text: &str,
    steps: u64,
    read: impl FnOnce(&std::path::Path) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    train_scratch_with(tag, name, text, steps, &[], read)
}

/// [`train_scratch`] with more arguments for `armrl train`.
pub fn train_scratch_with<T>(
    tag: &str,
    name: &str,
    text: &str,
    steps: u64,
    args: &[String],
    read: impl FnOnce(&std::path::Path) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    use anyhow::Context;
    let dir = std::env::temp_dir().join(format!("armrl-bench-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let file = dir.join(format!("{name}.yaml"));
    std::fs::write(&file, text)?;
    let result = (|| {
        let status = std::process::Command::new(std::env::current_exe()?)
            .arg("train")
            .arg(&file)
            .arg("--runs-dir")
            .arg(&dir)
            .args(["--total-env-steps", &steps.to_string()])
            .args(["--quiet", "--eval-episodes", "0"])
            .args(args)
            // Its run and done lines are not the benchmark's; its errors are (stderr).
            .stdout(std::process::Stdio::null())
            .status()
            .context("cannot start armrl train")?;
        anyhow::ensure!(status.success(), "the {name} run failed ({status})");
        let run = std::fs::read_dir(dir.join(name))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .max()
            .with_context(|| format!("the {name} run left no run directory"))?;
        read(&run)
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// The `summary.json` of the run in `run`, parsed, or an error naming the file.
pub fn read_summary(run: &std::path::Path) -> anyhow::Result<serde_json::Value> {
    use anyhow::Context;
    let path = run.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} does not parse", path.display()))
}
