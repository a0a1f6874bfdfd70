//! What the supervisor hears from the roles: episodes, learner scalars, replay's status,
//! weights versions and heartbeats, written to the run's CSVs as they arrive and summed up
//! for the progress line.

use super::process::Role;
use anyhow::Result;
use armrl_proto::ipc::{self, Ipc, RunShape};
use armrl_proto::{Algorithm, EpisodeStats, Heartbeat, LearnerStats, ReplayStatus};
use armrl_run::records::{CsvLog, EpisodeRow, PpoLearnerRow, SacLearnerRow};
use iceoryx2::node::Node;
use iceoryx2::port::subscriber::Subscriber;
use std::path::Path;
use std::time::Instant;

/// The learner's CSV, under its algorithm's column names.
enum LearnerLog {
    Sac(CsvLog<SacLearnerRow>),
    Ppo(CsvLog<PpoLearnerRow>),
}

/// The supervisor's subscriptions and the CSVs they feed.
pub(super) struct Topics {
    episodes: Subscriber<Ipc, EpisodeStats, ()>,
    learner: Subscriber<Ipc, LearnerStats, ()>,
    weights: Subscriber<Ipc, [f32], armrl_proto::WeightsHeader>,
    heartbeats: Subscriber<Ipc, Heartbeat, ()>,
    status: Subscriber<Ipc, ReplayStatus, ()>,
    episodes_csv: CsvLog<EpisodeRow>,
    learner_csv: LearnerLog,
    /// The run's TensorBoard event file (`tb/`), unless `record.tensorboard` is off or it
    /// could not be written (said once; the run goes on).
    tb: Option<armrl_run::tensorboard::EventWriter>,
    /// Why the CSVs cannot be written now (a full disk), if they cannot.
    csv_error: Option<String>,
    /// Times the CSVs stopped being writable.
    pub(super) csv_failures: u64,
}

/// What the topics said so far.
#[derive(Default)]
pub(super) struct Tally {
    pub(super) episodes: Vec<EpisodeStats>,
    pub(super) learner: Option<LearnerStats>,
    pub(super) replay: Option<ReplayStatus>,
    /// Policy lag of each episode: learner's version when the episode arrived minus the
    /// version it acted with.
    pub(super) lags: Vec<u64>,
    /// Each actor's newest finished episode: (id, its env steps so far).
    pub(super) last_episode: Vec<Option<(u64, u64)>>,
    /// The newest weights version published: a restarted learner goes on above it.
    pub(super) newest_weights: u64,
    /// Each actor's env steps in the sessions before this one (a resumed run), counted
    /// until its first episode of this session comes.
    pub(super) steps_before: Vec<u64>,
}

impl Tally {
    /// A tally with room for every actor id (remote actors' ids follow the local ones).
    pub(super) fn new() -> Self {
        Self {
            last_episode: vec![None; armrl_proto::MAX_ACTORS],
            ..Default::default()
        }
    }

    fn recent<T>(v: &[T], n: usize) -> &[T] {
        &v[v.len().saturating_sub(n)..]
    }

    /// Mean return of the last `n` episodes.
    pub(super) fn mean_return(&self, n: usize) -> Option<f64> {
        let r = Self::recent(&self.episodes, n);
        (!r.is_empty())
            .then(|| r.iter().map(|e| f64::from(e.episode_return)).sum::<f64>() / r.len() as f64)
    }

    /// Mean final task distance of the last `n` episodes, m.
    pub(super) fn mean_distance(&self, n: usize) -> Option<f64> {
        let r = Self::recent(&self.episodes, n);
        (!r.is_empty())
            .then(|| r.iter().map(|e| f64::from(e.final_distance_m)).sum::<f64>() / r.len() as f64)
    }

    /// Env steps of every actor's finished episodes, with those of earlier sessions.
    pub(super) fn env_steps(&self) -> u64 {
        self.last_episode
            .iter()
            .enumerate()
            .map(|(i, last)| {
                last.map_or_else(|| self.steps_before.get(i).copied().unwrap_or(0), |l| l.1)
            })
            .sum()
    }

    /// The progress line: `steps_per_s` measured by the caller, the rest from the tally.
    pub(super) fn line(&self, elapsed_s: f64, steps_per_s: f64) -> String {
        let recent_lags = Self::recent(&self.lags, 20);
        let lag = match (recent_lags.iter().min(), recent_lags.iter().max()) {
            (Some(mn), Some(mx)) => {
                let mean = recent_lags.iter().sum::<u64>() as f64 / recent_lags.len() as f64;
                format!("{mn}/{mean:.1}/{mx}")
            }
            _ => "-".to_string(),
        };
        format!(
            "[{:>6.0}s] steps {:>9} ({:>6.0}/s) | updates {:>8} ({:>5.1}/s) | episodes {:>5} return {} dist {} | replay {:>8} | weights v{} lag {}",
            elapsed_s,
            self.replay.map_or(0, |s| s.inserts_total),
            steps_per_s,
            self.learner.map_or(0, |l| l.updates),
            self.learner.map_or(0.0, |l| l.updates_per_s),
            self.episodes.len(),
            self.mean_return(20)
                .map_or("-".into(), |r| format!("{r:>8.1}")),
            self.mean_distance(20)
                .map_or("-".into(), |d| format!("{:>5.1} cm", d * 100.0)),
            self.replay.map_or(0, |s| s.size),
            self.learner.map_or(0, |l| l.weights_version),
            lag,
        )
    }
}

impl Topics {
    /// Subscribes to the run's topics and opens its CSVs in `run_dir` (appending to a
    /// resumed run's).
    pub(super) fn open(
        node: &Node<Ipc>,
        run_id: &str,
        shape: &RunShape,
        run_dir: &Path,
        algorithm: Algorithm,
        append: bool,
        tensorboard: bool,
    ) -> Result<Self> {
        macro_rules! subscribe {
            ($service:path, $what:literal) => {
                $service(node, run_id, shape)?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| anyhow::anyhow!(concat!($what, " subscriber: {:?}"), e))?
            };
        }
        let learner_path = run_dir.join("learner.csv");
        Ok(Self {
            episodes: subscribe!(ipc::episodes_service, "episodes"),
            learner: subscribe!(ipc::learner_stats_service, "learner-stats"),
            weights: subscribe!(ipc::weights_service, "weights"),
            heartbeats: subscribe!(ipc::heartbeats_service, "heartbeats"),
            status: subscribe!(ipc::replay_status_service, "replay-status"),
            episodes_csv: CsvLog::open(&run_dir.join("episodes.csv"), append)?,
            learner_csv: match algorithm {
                Algorithm::Sac => LearnerLog::Sac(CsvLog::open(&learner_path, append)?),
                Algorithm::Ppo => LearnerLog::Ppo(CsvLog::open(&learner_path, append)?),
            },
            tb: tensorboard
                .then(|| {
                    let dir = run_dir.join("tb");
                    if append {
                        armrl_run::tensorboard::EventWriter::append(&dir)
                    } else {
                        armrl_run::tensorboard::EventWriter::create(&dir)
                    }
                    .map_err(|e| {
                        armrl_proto::log_line!(
                            "armrl: warning: {e:#}; no TensorBoard curves for this run"
                        );
                    })
                    .ok()
                })
                .flatten(),
            csv_error: None,
            csv_failures: 0,
        })
    }

    /// Replay's newest status, if one came (its first says it is up).
    pub(super) fn replay_status(&self) -> Option<ReplayStatus> {
        match self.status.receive() {
            Ok(Some(s)) => Some(*s),
            _ => None,
        }
    }

    /// Takes everything that arrived: episodes and learner scalars into their CSVs (at
    /// `wall_s`, the run's clock) and the tally, replay's status and weights versions
    /// into the tally, heartbeats to the roles they come from.
    pub(super) fn drain(
        &mut self,
        tally: &mut Tally,
        roles: &mut [Role],
        wall_s: f64,
    ) -> Result<()> {
        while let Ok(Some(e)) = self.episodes.receive() {
            let e = *e;
            let learner_version = tally.learner.map_or(0, |l| l.weights_version);
            let lag = learner_version.saturating_sub(u64::from(e.weights_version));
            self.episodes_csv.write(&EpisodeRow::new(wall_s, &e, lag))?;
            tally.lags.push(lag);
            if let Some(slot) = tally.last_episode.get_mut(e.actor_id as usize) {
                *slot = Some((e.episode_id, e.actor_steps_total));
            }
            tally.episodes.push(e);
            self.tensorboard(tally.env_steps(), &episode_scalars(&e, lag));
        }
        while let Ok(Some(l)) = self.learner.receive() {
            let l = *l;
            match &mut self.learner_csv {
                LearnerLog::Sac(csv) => csv.write(&SacLearnerRow::new(wall_s, &l))?,
                LearnerLog::Ppo(csv) => csv.write(&PpoLearnerRow::new(wall_s, &l))?,
            }
            tally.learner = Some(l);
            // Against env steps (`learner/…`, the first at each count) and against updates
            // (`learner_by_update/…`): the algorithm's statistics, the newest episode's
            // policy lag and replay's size beside them.
            let mut named: Vec<(&str, f32)> = l.named().to_vec();
            if let Some(lag) = tally.lags.last() {
                named.push(("policy_lag", *lag as f32));
            }
            if let Some(r) = &tally.replay {
                named.push(("replay_size", r.size as f32));
            }
            let by_steps: Vec<(String, f32)> = named
                .iter()
                .map(|(n, v)| (format!("learner/{n}"), *v))
                .collect();
            let by_updates: Vec<(String, f32)> = named
                .iter()
                .map(|(n, v)| (format!("learner_by_update/{n}"), *v))
                .collect();
            self.tensorboard(tally.env_steps(), &by_steps);
            self.tensorboard(l.updates, &by_updates);
        }
        while let Some(s) = self.replay_status() {
            tally.replay = Some(s);
        }
        while let Ok(Some(w)) = self.weights.receive() {
            tally.newest_weights = tally.newest_weights.max(w.user_header().version);
        }
        while let Ok(Some(b)) = self.heartbeats.receive() {
            for r in roles.iter_mut() {
                r.heard(&b);
            }
        }
        Ok(())
    }

    /// Scalars `(tag, value)` at `step` into the TensorBoard file; one that cannot be
    /// written is said once and closed, the run goes on.
    fn tensorboard(&mut self, step: u64, scalars: &[(String, f32)]) {
        let Some(tb) = &mut self.tb else { return };
        let tagged: Vec<(&str, f32)> = scalars.iter().map(|(t, v)| (t.as_str(), *v)).collect();
        if let Err(e) = tb.scalars(step, &tagged) {
            armrl_proto::log_line!(
                "armrl: warning: {e:#}; no more TensorBoard curves for this run"
            );
            self.tb = None;
        }
    }

    /// Writes what the CSVs buffer to their files. A file that cannot be written (a full
    /// disk) keeps its rows for the next time; the first failure and the recovery are
    /// reported, and the run goes on.
    pub(super) fn flush(&mut self, newline_first: bool) {
        if let Some(tb) = &mut self.tb
            && let Err(e) = tb.flush()
        {
            armrl_proto::log_line!(
                "armrl: warning: {e:#}; no more TensorBoard curves for this run"
            );
            self.tb = None;
        }
        let written = self
            .episodes_csv
            .flush()
            .and_then(|()| match &mut self.learner_csv {
                LearnerLog::Sac(csv) => csv.flush(),
                LearnerLog::Ppo(csv) => csv.flush(),
            });
        match (written, &self.csv_error) {
            (Err(e), None) => {
                self.csv_failures += 1;
                let why = format!("{e:#}");
                armrl_proto::log_line!(
                    "{}armrl: warning: {why}; its rows are kept until they can be written, training goes on",
                    if newline_first { "\n" } else { "" }
                );
                self.csv_error = Some(why);
            }
            (Ok(()), Some(_)) => {
                armrl_proto::log_line!(
                    "{}armrl: the run's CSVs are written again",
                    if newline_first { "\n" } else { "" }
                );
                self.csv_error = None;
            }
            _ => {}
        }
    }

    /// CSV rows dropped because their file could not be written for too long.
    pub(super) fn csv_rows_dropped(&self) -> u64 {
        self.episodes_csv.dropped()
            + match &self.learner_csv {
                LearnerLog::Sac(csv) => csv.dropped(),
                LearnerLog::Ppo(csv) => csv.dropped(),
            }
    }
}

/// Env steps per second between progress lines, from replay's insert count.
pub(super) struct Rate {
    since: Instant,
    inserts: u64,
}

impl Rate {
    pub(super) fn new() -> Self {
        Self {
            since: Instant::now(),
            inserts: 0,
        }
    }

    /// Steps per second since the previous call.
    pub(super) fn per_s(&mut self, inserts: u64) -> f64 {
        // A replay restored from a snapshot may report fewer inserts than before.
        let rate = inserts.saturating_sub(self.inserts) as f64
            / self.since.elapsed().as_secs_f64().max(1e-9);
        (self.since, self.inserts) = (Instant::now(), inserts);
        rate
    }
}

/// An episode's TensorBoard scalars (`episode/…`), as `episodes.csv` has them (distance in
/// cm), with its policy lag `lag`.
fn episode_scalars(e: &EpisodeStats, lag: u64) -> Vec<(String, f32)> {
    [
        ("return", e.episode_return),
        ("final_distance_cm", e.final_distance_m * 100.0),
        ("length", e.length as f32),
        ("policy_lag", lag as f32),
        ("box_exits", e.box_exits as f32),
        ("joint_limit_steps", e.joint_limit_steps as f32),
    ]
    .into_iter()
    .map(|(n, v)| (format!("episode/{n}"), v))
    .collect()
}
