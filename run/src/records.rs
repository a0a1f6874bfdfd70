//! The files a run leaves for people and tools to read, each written and read through one
//! type: `episodes.csv` ([`EpisodeRow`]), `learner.csv` ([`SacLearnerRow`] or
//! [`PpoLearnerRow`], by the run's algorithm) and `summary.json` ([`Summary`]).

use anyhow::{Context, Result};
use armrl_proto::{EpisodeStats, LearnerStats};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One finished episode, a row of `episodes.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRow {
    /// Seconds since the run started (a resumed run's clock goes on).
    pub wall_time_s: f64,
    /// The actor that ran it.
    pub actor_id: u32,
    /// Its id among the actor's episodes.
    pub episode_id: u64,
    /// The actor's env steps when it ended (over all its processes).
    pub actor_env_steps: u64,
    /// Steps.
    pub length: u32,
    /// Sum of rewards.
    #[serde(rename = "return")]
    pub episode_return: f32,
    /// The task distance at its end (object–goal for the pusher, end-effector–target for
    /// the reacher), m.
    pub final_distance_m: f32,
    /// The weights version it acted with.
    pub weights_version: u32,
    /// Steps with random actions (before learning starts).
    pub random_steps: u32,
    /// The learner's weights version when it arrived minus the one it acted with.
    pub policy_lag: u64,
    /// Mean control cycle, µs.
    pub cycle_time_mean_us: f32,
    /// Longest control cycle, µs.
    pub cycle_time_max_us: f32,
    /// Times the end effector left its box.
    pub box_exits: u32,
    /// Steps with a joint at its limit.
    pub joint_limit_steps: u32,
}

impl EpisodeRow {
    /// The row of episode `e`, arrived at `wall_time_s` with a policy lag of `policy_lag`.
    pub fn new(wall_time_s: f64, e: &EpisodeStats, policy_lag: u64) -> Self {
        Self {
            wall_time_s: millis(wall_time_s),
            actor_id: e.actor_id,
            episode_id: e.episode_id,
            actor_env_steps: e.actor_steps_total,
            length: e.length,
            episode_return: e.episode_return,
            final_distance_m: e.final_distance_m,
            weights_version: e.weights_version,
            random_steps: e.random_steps,
            policy_lag,
            cycle_time_mean_us: e.cycle_time_mean_us,
            cycle_time_max_us: e.cycle_time_max_us,
            box_exits: e.box_exits,
            joint_limit_steps: e.joint_limit_steps,
        }
    }

    /// The numeric columns, by name, in the file's order.
    pub const COLUMNS: [&'static str; 14] = [
        "wall_time_s",
        "actor_id",
        "episode_id",
        "actor_env_steps",
        "length",
        "return",
        "final_distance_m",
        "weights_version",
        "random_steps",
        "policy_lag",
        "cycle_time_mean_us",
        "cycle_time_max_us",
        "box_exits",
        "joint_limit_steps",
    ];

    /// The value of column `name` (one of [`Self::COLUMNS`]).
    pub fn column(&self, name: &str) -> Option<f64> {
        Some(match name {
            "wall_time_s" => self.wall_time_s,
            "actor_id" => f64::from(self.actor_id),
            "episode_id" => self.episode_id as f64,
            "actor_env_steps" => self.actor_env_steps as f64,
            "length" => f64::from(self.length),
            "return" => f64::from(self.episode_return),
            "final_distance_m" => f64::from(self.final_distance_m),
            "weights_version" => f64::from(self.weights_version),
            "random_steps" => f64::from(self.random_steps),
            "policy_lag" => self.policy_lag as f64,
            "cycle_time_mean_us" => f64::from(self.cycle_time_mean_us),
            "cycle_time_max_us" => f64::from(self.cycle_time_max_us),
            "box_exits" => f64::from(self.box_exits),
            "joint_limit_steps" => f64::from(self.joint_limit_steps),
            _ => return None,
        })
    }
}

/// One `LearnerStats` message of a SAC learner, a row of its `learner.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SacLearnerRow {
    /// Seconds since the run started.
    pub wall_time_s: f64,
    /// Updates done.
    pub updates: u64,
    /// Transitions sampled.
    pub samples_total: u64,
    /// Newest published weights version.
    pub weights_version: u64,
    /// Sum of both critics' losses.
    pub critic_loss: f32,
    /// The actor's loss.
    pub actor_loss: f32,
    /// The temperature's loss.
    pub alpha_loss: f32,
    /// The temperature α.
    pub alpha: f32,
    /// Mean Q1 of the batch.
    pub q_mean: f32,
    /// Mean log π(a|s) of the batch.
    pub log_pi_mean: f32,
    /// Updates per second.
    pub updates_per_s: f32,
}

/// One `LearnerStats` message of a PPO learner, a row of its `learner.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PpoLearnerRow {
    /// Seconds since the run started.
    pub wall_time_s: f64,
    /// Minibatch steps done.
    pub updates: u64,
    /// Transitions sampled.
    pub samples_total: u64,
    /// Newest published weights version.
    pub weights_version: u64,
    /// The value loss.
    pub value_loss: f32,
    /// L^CLIP.
    pub l_clip: f32,
    /// KL[π_old, π_new].
    pub kl: f32,
    /// The policy's entropy.
    pub entropy: f32,
    /// Mean V of the batch.
    pub v_mean: f32,
    /// Mean |log π_old − log π_b| of the batch.
    pub behaviour_gap: f32,
    /// Minibatch steps per second.
    pub updates_per_s: f32,
}

impl SacLearnerRow {
    /// The row of `l`, arrived at `wall_time_s`.
    pub fn new(wall_time_s: f64, l: &LearnerStats) -> Self {
        Self {
            wall_time_s: millis(wall_time_s),
            updates: l.updates,
            samples_total: l.samples_total,
            weights_version: l.weights_version,
            critic_loss: l.critic_loss,
            actor_loss: l.actor_loss,
            alpha_loss: l.alpha_loss,
            alpha: l.alpha,
            q_mean: l.q_mean,
            log_pi_mean: l.log_pi_mean,
            updates_per_s: l.updates_per_s,
        }
    }
}

impl PpoLearnerRow {
    /// The row of `l` (a PPO learner's, see [`LearnerStats::algorithm`]), arrived at
    /// `wall_time_s`.
    pub fn new(wall_time_s: f64, l: &LearnerStats) -> Self {
        Self {
            wall_time_s: millis(wall_time_s),
            updates: l.updates,
            samples_total: l.samples_total,
            weights_version: l.weights_version,
            value_loss: l.critic_loss,
            l_clip: l.actor_loss,
            kl: l.alpha_loss,
            entropy: l.alpha,
            v_mean: l.q_mean,
            behaviour_gap: l.log_pi_mean,
            updates_per_s: l.updates_per_s,
        }
    }
}

/// Seconds rounded to the millisecond, as the CSVs keep them.
fn millis(s: f64) -> f64 {
    (s * 1000.0).round() / 1000.0
}

/// Cuts a last line without its newline off the file at `path` (a row a crash left half
/// written), synced: where it started and its length, if there was one.
pub fn cut_torn_line(path: &Path) -> Result<Option<(u64, u64)>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if bytes.is_empty() || bytes.ends_with(b"\n") {
        return Ok(None);
    }
    let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .and_then(|f| f.set_len(keep as u64).and_then(|()| f.sync_all()))
        .with_context(|| format!("cannot cut the torn last line of {}", path.display()))?;
    Ok(Some((keep as u64, (bytes.len() - keep) as u64)))
}

/// A CSV file written a row at a time; a new file gets the header of `R`, an appended one
/// (a resumed run's) goes on after its rows. Rows reach the file at [`Self::flush`]; a
/// flush that cannot write them (a full disk) cuts the file back to its last whole row and
/// keeps them for the next flush, up to [`Self::MAX_PENDING`] bytes (rows past that are
/// dropped and counted).
pub struct CsvLog<R> {
    writer: csv::Writer<Spool>,
    path: PathBuf,
    dropped: u64,
    _row: std::marker::PhantomData<R>,
}

/// The rows not yet in the file, and the file.
struct Spool {
    file: std::fs::File,
    pending: Vec<u8>,
}

impl std::io::Write for Spool {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.pending.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        use std::io::Seek;
        if self.pending.is_empty() {
            return Ok(());
        }
        let len = self.file.seek(std::io::SeekFrom::End(0))?;
        match self.file.write_all(&self.pending) {
            Ok(()) => {
                self.pending.clear();
                Ok(())
            }
            Err(e) => {
                // No half row stays in the file: the whole of `pending` goes again next time.
                let _ = self.file.set_len(len);
                Err(e)
            }
        }
    }
}

impl<R: Serialize> CsvLog<R> {
    /// Rows kept for a file that cannot be written, bytes.
    pub const MAX_PENDING: usize = 16 << 20;

    /// Creates `path`, or appends to it if `append` and it exists.
    pub fn open(path: &Path, append: bool) -> Result<Self> {
        let append = append && path.exists();
        if append && let Some((offset, bytes)) = cut_torn_line(path)? {
            // A crash in the middle of a row: the rows before it are whole, and go on.
            eprintln!(
                "armrl: {}: a torn last line at offset {offset} ({bytes} bytes, cut by a crash) was removed",
                path.display()
            );
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let writer = csv::WriterBuilder::new()
            .has_headers(!append)
            .from_writer(Spool {
                file,
                pending: Vec::new(),
            });
        Ok(Self {
            writer,
            path: path.to_owned(),
            dropped: 0,
            _row: std::marker::PhantomData,
        })
    }

    /// Appends `row` (dropped, and counted, if [`Self::MAX_PENDING`] bytes already wait).
    pub fn write(&mut self, row: &R) -> Result<()> {
        if self.writer.get_ref().pending.len() >= Self::MAX_PENDING {
            self.dropped += 1;
            return Ok(());
        }
        self.writer
            .serialize(row)
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Writes the rows not yet in the file; an error (naming the file) keeps them for the
    /// next call.
    pub fn flush(&mut self) -> Result<()> {
        self.writer
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Rows dropped because the file could not be written for too long.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Every row of the CSV file `path`, or an error naming the file and the line that is not
/// an `R`.
pub fn read_rows<R: for<'de> Deserialize<'de>>(path: &Path) -> Result<Vec<R>> {
    let mut reader =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    reader
        .deserialize()
        .map(|row| row.with_context(|| format!("{}: bad row", path.display())))
        .collect()
}

/// `episodes.csv` of the run in `run_dir`.
pub fn episodes(run_dir: &Path) -> Result<Vec<EpisodeRow>> {
    read_rows(&run_dir.join("episodes.csv"))
}

/// The rows of `episodes.csv` at `path` that read whole, skipping a torn one (the last
/// line of a supervisor that was killed while writing); none if there is no file.
pub fn episodes_readable(path: &Path) -> Vec<EpisodeRow> {
    let Ok(mut reader) = csv::ReaderBuilder::new().flexible(true).from_path(path) else {
        return Vec::new();
    };
    reader.deserialize().filter_map(Result::ok).collect()
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Every actor finished its budget.
    Completed,
    /// Stopped by SIGINT/SIGTERM.
    Interrupted,
    /// A role failed.
    Failed,
}

/// Restarts of each kind of role.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Restarts {
    /// Of all actors together.
    pub actors: usize,
    /// Of the learner.
    pub learner: usize,
    /// Of replay.
    pub replay: usize,
    /// Of the recorder.
    pub recorder: usize,
}

/// Files that could not be written during the run (a full disk), by whom; each was
/// reported as it happened, left the previous file intact, and the run went on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WriteFailures {
    /// Checkpoints the learner could not write.
    pub learner: u64,
    /// Snapshots replay could not write.
    pub replay: u64,
    /// The recording (it stopped at its last whole chunk).
    pub recorder: u64,
    /// Of all actors together.
    pub actors: u64,
    /// Times the run's CSVs could not be written (their rows waited for room).
    pub csv: u64,
    /// CSV rows dropped after waiting too long.
    pub csv_rows_dropped: u64,
}

impl WriteFailures {
    /// Every failure together.
    pub fn total(&self) -> u64 {
        self.learner + self.replay + self.recorder + self.actors + self.csv
    }
}

/// One death of a role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Death {
    /// The role's name (`replay`, `learner`, `recorder`, `actor-<id>`).
    pub role: String,
    /// Seconds since this session of the run started.
    pub at_s: f64,
    /// Its exit status, or why the supervisor killed it.
    pub cause: String,
    /// Whether it was restarted.
    pub restarted: bool,
}

/// `summary.json`: how a run (its latest session) ended and what it did. The roles' own
/// summaries are kept as their processes wrote them (each role's crate owns its type).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The experiment's name.
    pub experiment: String,
    /// This session's run id.
    pub run_id: String,
    /// The run directory.
    pub run_dir: PathBuf,
    /// How it ended.
    pub status: RunStatus,
    /// Why it failed, if it did.
    pub failure: Option<String>,
    /// Wall-clock time of the run, s (over every session of a resumed run).
    pub wall_time_s: f64,
    /// Env steps of every actor (over every session).
    pub env_steps: u64,
    /// `env_steps / wall_time_s`.
    pub env_steps_per_s: f64,
    /// Steps the actors sent to replay.
    pub steps_sent: u64,
    /// Steps replay acknowledged.
    pub steps_acknowledged: u64,
    /// Episodes finished (over every session).
    pub episodes: u64,
    /// Times the run was resumed.
    pub resumes: u64,
    /// Mean return of the last 20 episodes.
    pub mean_return_last_20: Option<f64>,
    /// Mean final task distance of the last 20 episodes, m.
    pub mean_final_distance_m_last_20: Option<f64>,
    /// Largest policy lag of an episode.
    pub policy_lag_max: Option<u64>,
    /// The learner's updates (from its summary).
    pub updates: Option<serde_json::Value>,
    /// The learner's updates per second (from its summary).
    pub updates_per_s: Option<serde_json::Value>,
    /// The learner's own summary.
    pub learner: serde_json::Value,
    /// Replay's own summary.
    pub replay: serde_json::Value,
    /// The recorder's own summary.
    pub recorder: serde_json::Value,
    /// Why the recording ended early, if it did.
    pub recorder_failure: Option<String>,
    /// The recording's segments.
    pub recording: Vec<PathBuf>,
    /// Restarts of each kind of role.
    pub restarts: Restarts,
    /// Every death, in order.
    pub deaths: Vec<Death>,
    /// Files that could not be written (a full disk).
    #[serde(default)]
    pub write_failures: WriteFailures,
    /// Each actor's own summary (or what the supervisor knew of an actor that had none),
    /// remote actors' too.
    pub actors: Vec<serde_json::Value>,
    /// With `--listen`: the actor hosts that joined and what crossed the link.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_hosts: Option<serde_json::Value>,
    /// Files a crash tore, found and mended when the run was resumed (a CSV's last line,
    /// a recording segment without its index and footer) or by replay at its start (its
    /// log's last record): each file and what was done.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub torn_files: Vec<String>,
}

impl Summary {
    /// Reads `summary.json` at `path`.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not a run summary", path.display()))
    }
}

/// The sum of the unsigned field `field` over `summaries`.
pub fn sum_field(summaries: &[serde_json::Value], field: &str) -> u64 {
    summaries
        .iter()
        .filter_map(|a| a.get(field).and_then(serde_json::Value::as_u64))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_torn_last_line_is_cut_and_whole_lines_stay() {
        let path = std::env::temp_dir().join(format!("armrl-torn-{}.csv", std::process::id()));
        std::fs::write(&path, "a,b\n1,2\n3,").unwrap();
        assert_eq!(cut_torn_line(&path).unwrap(), Some((8, 2)));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a,b\n1,2\n");
        assert_eq!(cut_torn_line(&path).unwrap(), None);
        std::fs::write(&path, "no newline").unwrap();
        assert_eq!(cut_torn_line(&path).unwrap(), Some((0, 10)));
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn rows_that_cannot_be_written_wait_for_the_next_flush() {
        #[derive(Serialize)]
        struct Row {
            a: u32,
        }
        // /dev/full: every write fails with "No space left on device".
        let path = Path::new("/dev/full");
        let mut log = CsvLog::<Row>::open(path, false).unwrap();
        log.write(&Row { a: 1 }).unwrap();
        let e = format!("{:#}", log.flush().unwrap_err());
        assert!(
            e.contains("/dev/full") && e.contains("No space left"),
            "{e}"
        );
        assert_eq!(
            log.writer.get_ref().pending,
            b"a\n1\n",
            "kept, header and row"
        );
        log.write(&Row { a: 2 }).unwrap();
        assert!(log.flush().is_err());
        assert_eq!(log.writer.get_ref().pending, b"a\n1\n2\n");
        assert_eq!(log.dropped(), 0);
    }

    #[test]
    fn an_episode_row_reads_back_as_written_under_the_files_header() {
        let dir = std::env::temp_dir().join(format!("armrl-records-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("episodes.csv");
        let mut e = EpisodeStats {
            episode_id: 7,
            actor_steps_total: 2100,
            actor_id: 1,
            length: 300,
            episode_return: -12.5,
            final_distance_m: 0.0125,
            weights_version: 40,
            random_steps: 0,
            cycle_time_mean_us: 55.5,
            cycle_time_max_us: 180.25,
            box_exits: 0,
            joint_limit_steps: 3,
        };
        let first = EpisodeRow::new(12.345_67, &e, 2);
        {
            let mut log = CsvLog::open(&path, false).unwrap();
            log.write(&first).unwrap();
            log.flush().unwrap();
        }
        e.episode_id = 8;
        let second = EpisodeRow::new(13.0, &e, 0);
        {
            // A resumed run appends without a second header.
            let mut log = CsvLog::open(&path, true).unwrap();
            log.write(&second).unwrap();
            log.flush().unwrap();
        }
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().next().unwrap(), EpisodeRow::COLUMNS.join(","));
        assert_eq!(text.lines().count(), 3);
        let rows = episodes(&dir).unwrap();
        assert_eq!(rows[0].wall_time_s, 12.346);
        assert_eq!(rows[0].episode_return, -12.5);
        assert_eq!(rows[1], second);
        for name in EpisodeRow::COLUMNS {
            assert!(rows[0].column(name).is_some(), "{name}");
        }
        assert_eq!(
            rows[0].column("final_distance_m"),
            Some(f64::from(0.0125f32))
        );
        assert_eq!(rows[0].column("nope"), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
