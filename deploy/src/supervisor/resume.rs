//! Where a resumed run goes on from, read from its directory.

use crate::config::Experiment;
use crate::rundir::RunDir;
use armrl_run::records::{self, Summary};
use std::path::{Path, PathBuf};

/// Where a resumed run goes on from.
#[derive(Debug, Default)]
pub(super) struct Resumed {
    /// Per actor: env steps taken, and the first episode id of its new process.
    pub(super) actors: Vec<(u64, u64)>,
    /// The learner's newest checkpoint.
    pub(super) checkpoint: Option<PathBuf>,
    /// The recording's next segment.
    pub(super) segment: u32,
    /// Wall time of the run before, s.
    pub(super) wall_s: f64,
    /// Episodes finished before.
    pub(super) episodes: u64,
    /// Times it was resumed before.
    pub(super) resumes: u64,
    /// Files the crash before tore, and what was done about each (see [`mend_torn`]).
    pub(super) torn: Vec<String>,
}

impl Resumed {
    /// The number a resumed run's first processes are given (their incarnation, from
    /// which they draw their noise): other than every earlier session's.
    pub(super) fn number_base(&self) -> u32 {
        1000 * (self.resumes as u32 + 1)
    }
}

/// Per actor id: (newest episode id, its actor_env_steps) in an `episodes.csv`.
fn last_episodes(path: &Path, n_actors: usize) -> Vec<Option<(u64, u64)>> {
    let mut last = vec![None; n_actors];
    for row in records::episodes_readable(path) {
        if let Some(slot) = last.get_mut(row.actor_id as usize)
            && slot.is_none_or(|(e0, _)| row.episode_id >= e0)
        {
            *slot = Some((row.episode_id, row.actor_env_steps));
        }
    }
    last
}

/// Finds and mends what a crash tore in `run_dir` (segments `0..segments` of the
/// recording): a CSV's torn last line is cut (the row was never whole), a recording segment
/// without its index and footer is rewritten whole with every message of its whole chunks
/// (see [`armrl_recorder::recover`]). Each is said on stderr, the resumed run's log, and
/// returned for `summary.json`; one that cannot be mended is said and left as it is (the
/// run goes on). Replay's log mends its own torn record when replay starts.
fn mend_torn(run_dir: &RunDir, segments: u32) -> Vec<String> {
    use armrl_recorder::recover;
    let mut said = Vec::new();
    for name in ["episodes.csv", "learner.csv"] {
        let path = run_dir.path().join(name);
        if !path.exists() {
            continue;
        }
        said.push(match records::cut_torn_line(&path) {
            Ok(None) => continue,
            Ok(Some((offset, bytes))) => format!(
                "{}: a torn last line at offset {offset} ({bytes} bytes, cut by a crash) was removed",
                path.display()
            ),
            Err(e) => format!("{}: torn, left as it is: {e:#}", path.display()),
        });
    }
    for k in 0..segments {
        let path = run_dir.mcap_segment(k);
        if recover::is_whole(&path).unwrap_or(true) {
            continue;
        }
        said.push(match recover::recover(&path) {
            Ok(r) => format!(
                "{}: no index or footer (cut by a crash): rewritten whole, {} messages of its whole chunks kept (of {} bytes torn; read up to {})",
                path.display(),
                r.messages,
                r.torn_bytes,
                r.stopped_at
            ),
            Err(e) => format!(
                "{}: no index or footer (cut by a crash), and it could not be rewritten: {e:#}; Foxglove may open it without an index",
                path.display()
            ),
        });
    }
    for line in &said {
        armrl_proto::log_line!("armrl: {line}");
    }
    said
}

/// Reads what `run_dir` goes on from, refusing a run that is still going or has nothing
/// left to do; mends what a crash tore (see [`mend_torn`]).
pub(super) fn resume_state(run_dir: &RunDir, exp: &Experiment) -> Result<Resumed, String> {
    let dir = run_dir.path().display();
    if let Ok(pid) = std::fs::read_to_string(run_dir.path().join("supervisor.pid"))
        && let Ok(pid) = pid.trim().parse::<i32>()
        && pid != std::process::id() as i32
        && std::fs::read(format!("/proc/{pid}/cmdline"))
            .is_ok_and(|c| String::from_utf8_lossy(&c).contains("armrl"))
    {
        return Err(format!(
            "{dir} is still being trained (armrl process {pid})"
        ));
    }
    // A run whose supervisor was killed has no summary: its clock and episodes start
    // from what the CSV says.
    let previous = Summary::read(&run_dir.summary()).ok();
    let episodes_csv = last_episodes(&run_dir.path().join("episodes.csv"), exp.actors.count);
    let mut r = Resumed {
        checkpoint: armrl_learner::newest_checkpoint(run_dir.path()),
        wall_s: previous.as_ref().map_or(0.0, |s| s.wall_time_s),
        episodes: previous.as_ref().map_or(0, |s| s.episodes),
        resumes: run_dir.read().map_or(0, |(_, info)| info.resumes),
        ..Default::default()
    };
    while run_dir.mcap_segment(r.segment).exists() {
        r.segment += 1;
    }
    let mut left = false;
    for (id, last) in episodes_csv.iter().enumerate() {
        // An actor that stopped cleanly reported every step it took, the unfinished
        // episode's too; one that crashed, those of its finished episodes.
        let reported = run_dir.read_role_summary(&format!("actor-{id}"))["env_steps"].as_u64();
        let steps = reported.unwrap_or(0).max(last.map_or(0, |(_, s)| s));
        let first = last.map_or(0, |(e, _)| e + 2);
        left |= steps < exp.actor_budget(id);
        r.actors.push((steps, first));
    }
    if !left {
        let done: u64 = r.actors.iter().map(|a| a.0).sum();
        return Err(format!(
            "{dir} has taken its whole budget ({done} of total_env_steps {}); --total-env-steps N with a larger N goes on further",
            exp.total_env_steps
        ));
    }
    r.torn = mend_torn(run_dir, r.segment);
    Ok(r)
}
