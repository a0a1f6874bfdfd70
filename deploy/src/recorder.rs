//! The recorder role: writes a training run's `run.mcap`. It subscribes to the frames the
//! recording actors send (every instant of the episodes the experiment's `record` section
//! names), to every episode's statistics, to the learner's statistics and to replay's
//! status, and writes them with [`Recorder`] until it is told to stop.
//!
//! Recorded episodes are placed on the recording's time line at simulated speed: an episode
//! starts when its first frame arrives (or when the same actor's previous recorded episode
//! has played out, if that is later) and its steps follow at the control period, so
//! Foxglove plays them back as the robot moved. Statistics are at wall-clock time.

use crate::record::{Image, Recorder, now_ns};
use anyhow::Result;
use armrl_actor::env::scene::Record;
use armrl_proto::ipc;
use armrl_proto::{FrameHeader, LearnerStats, ReplayStatus, RunContext, role_kind};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What the recorder wrote, in `roles/recorder.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecorderSummary {
    /// The recording.
    pub path: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Recorded instants written.
    pub frames: u64,
    /// Recorded instants refused (a payload that does not decode); the first reason is
    /// logged.
    pub frames_rejected: u64,
    /// Episodes recorded in full (their first instant seen).
    pub episodes_recorded: u64,
    /// Episode statistics written.
    pub episodes: u64,
    /// Learner statistics written.
    pub learner_stats: u64,
    /// Why the recording stopped before the run's end (its file could not be written: a full
    /// disk); the file keeps what was written before, and the run went on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub write_error: Option<String>,
    /// Recorded instants received after the recording stopped, not written.
    pub frames_dropped: u64,
}

/// Where one actor's recorded episodes go on the time line.
#[derive(Debug, Default, Clone, Copy)]
struct Timeline {
    /// The episode being placed and its start, ns since the epoch.
    current: Option<(u64, u64)>,
    /// The earliest start of the actor's next episode.
    next_free_ns: u64,
}

/// Gap on the time line between two recorded episodes of one actor.
const EPISODE_GAP_NS: u64 = 1_000_000_000;

impl Timeline {
    /// The recording time of an instant of `episode_id` `sim_time_ns` after its reset.
    fn place(&mut self, episode_id: u64, sim_time_ns: u64, now_ns: u64) -> u64 {
        let start = match self.current {
            Some((e, start)) if e == episode_id => start,
            _ => {
                // An episode whose first frames were lost starts as if they had arrived.
                let start = now_ns.saturating_sub(sim_time_ns).max(self.next_free_ns);
                self.current = Some((episode_id, start));
                start
            }
        };
        let t = start + sim_time_ns;
        self.next_free_ns = self.next_free_ns.max(t + EPISODE_GAP_NS);
        t
    }
}

/// Splits a frames payload into the scene record and the image.
fn decode<'a>(h: &FrameHeader, payload: &'a [u8]) -> Result<(Record, Option<Image<'a>>)> {
    let scene = h.scene_bytes as usize;
    let image = h.image_bytes();
    if payload.len() != scene + image {
        anyhow::bail!(
            "actor {} episode {} step {}: payload of {} bytes, the header says {scene} of scene and {image} of image",
            h.actor_id,
            h.episode_id,
            h.t,
            payload.len()
        );
    }
    let record = Record::decode(&payload[..scene]).map_err(|e| {
        anyhow::anyhow!(
            "actor {} episode {} step {}: the scene does not decode ({e})",
            h.actor_id,
            h.episode_id,
            h.t
        )
    })?;
    let image = (image > 0).then(|| Image {
        rgb: &payload[scene..],
        width: h.image_width,
        height: h.image_height,
    });
    Ok((record, image))
}

fn learner_json(
    l: &LearnerStats,
    replay: Option<&ReplayStatus>,
    lag: Option<u64>,
) -> serde_json::Value {
    let mut v = serde_json::json!({
        "updates": l.updates,
        "samples_total": l.samples_total,
        "weights_version": l.weights_version,
        "critic_loss": l.critic_loss,
        "actor_loss": l.actor_loss,
        "alpha_loss": l.alpha_loss,
        "alpha": l.alpha,
        "q_mean": l.q_mean,
        "log_pi_mean": l.log_pi_mean,
        "updates_per_s": l.updates_per_s,
        "policy_lag": lag,
    });
    if let Some(r) = replay {
        v["replay_size"] = r.size.into();
        v["replay_inserts"] = r.inserts_total.into();
        v["replay_rejected"] = r.rejected_total.into();
    }
    v
}

/// Keeps the first error of a write.
fn failed(error: &mut Option<String>, r: Result<()>) {
    if let Err(e) = r {
        error.get_or_insert(format!("{e:#}"));
    }
}

/// Records the run `ctx` to `path` until `shutdown` is set.
pub fn run(ctx: &RunContext, path: &Path, shutdown: &AtomicBool) -> Result<RecorderSummary> {
    let mut rec = Recorder::create(path)?;
    let node = ipc::node(&format!("armrl-recorder-{}", ctx.run_id))?;
    let sub_err = |what: &'static str| {
        move |e: &dyn std::fmt::Debug| anyhow::anyhow!("{what} subscriber: {e:?}")
    };
    let episodes = ipc::episodes_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("episodes")(&e))?;
    let learner = ipc::learner_stats_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("learner-stats")(&e))?;
    let status = ipc::replay_status_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("replay-status")(&e))?;
    // Last: the supervisor starts the actors once this subscriber exists, so every other
    // subscription is in place by then too.
    let frames = ipc::frames_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("frames")(&e))?;

    let mut summary = RecorderSummary {
        path: path.to_path_buf(),
        ..Default::default()
    };
    let mut timelines: HashMap<u32, Timeline> = HashMap::new();
    let mut replay: Option<ReplayStatus> = None;
    let mut learner_version = 0u64;
    let mut last_lag: Option<u64> = None;
    let mut first_error = true;
    // Until the file cannot be written.
    let mut recording = true;
    let mut error: Option<String> = None;
    let mut heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::RECORDER, 0)?;
    loop {
        heart.beat();
        // Read the flag first: what was sent before it was set is still drained below.
        let stopping = shutdown.load(Ordering::Relaxed);
        let mut busy = false;
        while let Some(f) = frames
            .receive()
            .map_err(|e| anyhow::anyhow!("receive frame: {e:?}"))?
        {
            busy = true;
            if !recording {
                summary.frames_dropped += 1;
                continue;
            }
            let h = *f.user_header();
            match decode(&h, f.payload()) {
                Ok((record, image)) => {
                    if h.t == 0 {
                        summary.episodes_recorded += 1;
                    }
                    let t_ns = timelines.entry(h.actor_id).or_default().place(
                        h.episode_id,
                        h.sim_time_ns,
                        now_ns(),
                    );
                    let r = rec.step(h.actor_id, t_ns, &record.scene, image, &record.stats);
                    failed(&mut error, r);
                    summary.frames += 1;
                }
                Err(e) => {
                    summary.frames_rejected += 1;
                    if first_error {
                        armrl_proto::log_line!("armrl recorder: frame refused: {e:#}");
                        first_error = false;
                    }
                }
            }
        }
        while let Some(s) = status
            .receive()
            .map_err(|e| anyhow::anyhow!("receive status: {e:?}"))?
        {
            replay = Some(*s);
        }
        while let Some(l) = learner
            .receive()
            .map_err(|e| anyhow::anyhow!("receive learner stats: {e:?}"))?
        {
            busy = true;
            let l = *l;
            learner_version = l.weights_version;
            if recording {
                let r = rec.learner(now_ns(), &learner_json(&l, replay.as_ref(), last_lag));
                failed(&mut error, r);
                summary.learner_stats += 1;
            }
        }
        while let Some(e) = episodes
            .receive()
            .map_err(|e| anyhow::anyhow!("receive episode: {e:?}"))?
        {
            busy = true;
            let e = *e;
            let lag = learner_version.saturating_sub(u64::from(e.weights_version));
            last_lag = Some(lag);
            if !recording {
                continue;
            }
            let r = rec.episode(
                now_ns(),
                &serde_json::json!({
                    "actor_id": e.actor_id,
                    "episode_id": e.episode_id,
                    "actor_env_steps": e.actor_steps_total,
                    "length": e.length,
                    "return": e.episode_return,
                    "final_distance_m": e.final_distance_m,
                    "weights_version": e.weights_version,
                    "policy_lag": lag,
                    "random_steps": e.random_steps,
                    "cycle_time_mean_us": e.cycle_time_mean_us,
                    "cycle_time_max_us": e.cycle_time_max_us,
                    "box_exits": e.box_exits,
                    "joint_limit_steps": e.joint_limit_steps,
                }),
            );
            failed(&mut error, r);
            summary.episodes += 1;
        }
        if recording && !busy {
            let r = rec.flush_if_due();
            failed(&mut error, r);
        }
        if recording && let Some(why) = rec.failure().or(error.take()) {
            // A full disk: the file keeps its whole chunks; the run goes on unrecorded.
            heart.write_failed();
            armrl_proto::log_line!(
                "armrl recorder: {why}; recording stopped, the run goes on (the file keeps what was written before)"
            );
            rec.stop();
            recording = false;
            summary.write_error = Some(why);
        }
        if stopping {
            break;
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    if recording && let Err(e) = rec.finish() {
        heart.write_failed();
        armrl_proto::log_line!("armrl recorder: {e:#}; the file keeps its whole chunks");
        summary.write_error = Some(format!("{e:#}"));
    }
    summary.bytes = std::fs::metadata(path).map_or(0, |m| m.len());
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_play_at_simulated_speed_and_never_overlap() {
        let mut t = Timeline::default();
        let s = 1_000_000_000;
        // Episode 0's first frame arrives at 100 s; its steps follow at simulated time.
        assert_eq!(t.place(0, 0, 100 * s), 100 * s);
        assert_eq!(t.place(0, 2 * s, 100 * s + 1), 102 * s);
        // Episode 1 arrives before episode 0 has played out: it starts after it, and a gap.
        assert_eq!(t.place(1, 0, 101 * s), 103 * s);
        assert_eq!(t.place(1, s / 2, 101 * s), 103 * s + s / 2);
        // Episode 2 arrives late: at its arrival.
        assert_eq!(t.place(2, 0, 200 * s), 200 * s);
        // An episode whose first frames were lost starts as if they had come: its instant
        // 3 s in is placed at its arrival, and the next one a second later.
        assert_eq!(t.place(3, 3 * s, 300 * s), 300 * s);
        assert_eq!(t.place(3, 4 * s, 300 * s + 5), 301 * s);
    }

    #[test]
    fn a_payload_of_the_wrong_size_or_a_bad_scene_is_refused_with_its_origin() {
        let h = FrameHeader {
            actor_id: 3,
            episode_id: 7,
            t: 2,
            scene_bytes: 2,
            image_width: 1,
            image_height: 1,
            ..Default::default()
        };
        let err = decode(&h, b"{}").err().expect("short").to_string();
        assert!(
            err.contains("actor 3 episode 7 step 2") && err.contains("3 of image"),
            "{err}"
        );
        let err = decode(&h, b"\xff\xffabc").err().expect("bad scene");
        assert!(format!("{err:#}").contains("does not decode"), "{err:#}");
        let mut record = Record::default();
        record.scene.frames.push(armrl_actor::env::scene::Frame {
            name: "tool".into(),
            position: [0.1, 0.2, 0.3],
            rotation: [0.0, 0.0, 0.0, 1.0],
        });
        record.stats.insert("episode".into(), 7.into());
        record.stats.insert("reward".into(), (-0.25f32).into());
        // A NaN distance (a Gymnasium env's) is JSON's null.
        record.stats.insert("distance_m".into(), f32::NAN.into());
        let mut scene = Vec::new();
        record.encode(&mut scene).unwrap();
        let h = FrameHeader {
            scene_bytes: scene.len() as u32,
            ..h
        };
        let payload = [scene.as_slice(), &[1, 2, 3]].concat();
        let (r, img) = decode(&h, &payload).unwrap();
        assert_eq!(r, record, "integers stay integers, floats floats");
        assert_eq!(img.map(|i| i.rgb.to_vec()), Some(vec![1, 2, 3]));
    }
}
