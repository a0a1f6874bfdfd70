//! MCAP recordings that open in Foxglove with no conversion: the arm and the task's objects
//! in 3D, the wrist camera, joint states, and per-step and per-episode statistics as JSON
//! channels the Plot panel charts. Written with the `foxglove` SDK (its own context, no
//! network sink) in zstd chunks, flushed every few seconds so that a killed process leaves
//! a file that reads back up to its last finished chunk.
//!
//! Topics (the layout in `deploy/foxglove/armrl.json` is wired to them):
//! - `/tf` (`foxglove.FrameTransforms`): under `world`, every link, the end-effector, the
//!   camera, the object, and the goal or target;
//! - `/scene` (`foxglove.SceneUpdate`): a primitive per collision shape, locked to its body's
//!   frame, and the markers (goal, target, safety box, table) in `world`; once per episode,
//!   with its first frame (the primitives follow their frames through `/tf`);
//! - `/camera/image` (`foxglove.RawImage`, rgb8, frame `camera`): visual tasks;
//! - `/joint_states` (`foxglove.JointStates`);
//! - `/step` (JSON): episode, step, reward and its terms, the task distance;
//! - `/episode` (JSON): one message per finished episode;
//! - `/learner` (JSON, training runs): the learner's statistics under its algorithm's own
//!   names (`armrl.SacLearnerStats`: losses, α, Q; `armrl.PpoLearnerStats`: value loss,
//!   L^CLIP, KL, entropy, V; the columns of `learner.csv`), updates/s, replay's size and the
//!   policy lag.
//!
//! In a training run, actor `n > 0` records under `/actor<n>/…` (its frames `actor<n>/…`,
//! drawn 1.5 m beside actor 0 along y).

use anyhow::{Context as _, Result};
use armrl_actor::env::scene::{Primitive, Refill, Scene, set_name};
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransforms, JointStates, Pose, Quaternion,
    RawImage, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use foxglove::{
    Channel, Context, McapCompression, McapWriteOptions, McapWriterHandle, PartialMetadata,
    RawChannel, Schema,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const TF: &str = "/tf";
const SCENE: &str = "/scene";
const IMAGE: &str = "/camera/image";
const JOINTS: &str = "/joint_states";
const STEP: &str = "/step";
const EPISODE: &str = "/episode";
const LEARNER: &str = "/learner";
/// Every topic of actor 0 or an evaluation, and the run's (the layout may name only these).
#[cfg_attr(not(test), allow(dead_code))]
pub const TOPICS: [&str; 7] = [TF, SCENE, IMAGE, JOINTS, STEP, EPISODE, LEARNER];

/// Finished chunks reach the disk at least this often.
const FLUSH_EVERY: Duration = Duration::from_secs(2);

/// Actor `n > 0` is drawn this far from actor 0 along the world's y axis, m.
const ACTOR_SPACING_M: f32 = 1.5;

/// A channel of Foxglove's message type `T` whose messages are encoded into a buffer kept
/// from one message to the next. The SDK's own `Channel<T>` encodes into a 256 KiB stack
/// buffer whose byte-by-byte writes (protobuf's varints) took a fifth of the writer's time
/// for the per-step `/tf` (`perf` of the recorder); the channel, its schema and its
/// encoding are the same.
struct Encoded<T> {
    channel: Arc<RawChannel>,
    buf: std::cell::RefCell<Vec<u8>>,
    message: std::marker::PhantomData<fn(&T)>,
}

impl<T: foxglove::Encode> Encoded<T> {
    fn new(ctx: &Arc<Context>, topic: String) -> Result<Self> {
        let channel = ctx
            .channel_builder(&topic)
            .message_encoding(T::get_message_encoding())
            .schema(T::get_schema())
            .build_raw()
            .with_context(|| format!("cannot create the MCAP channel {topic}"))?;
        Ok(Self {
            channel,
            buf: Default::default(),
            message: std::marker::PhantomData,
        })
    }

    fn log_with_time(&self, msg: &T, t_ns: u64) {
        let mut buf = self.buf.borrow_mut();
        buf.clear();
        // A Vec grows as it is written: the encoding cannot run out of room.
        if msg.encode(&mut *buf).is_ok() {
            self.channel
                .log_with_meta(&buf, PartialMetadata::with_log_time(t_ns));
        }
    }
}

/// The channels of one arm: actor 0's (or an evaluation's) are the plain topics; actor `n`'s
/// are under `/actor<n>`, its frames named `actor<n>/…` under a root `actor<n>/world` placed
/// beside actor 0's.
struct Arm {
    prefix: String,
    offset: [f32; 3],
    /// The last instant's `/tf` and `/joint_states` messages, refilled in place (their
    /// names kept while they stay the same).
    tf_message: std::cell::RefCell<FrameTransforms>,
    joints_message: std::cell::RefCell<JointStates>,
    tf: Encoded<FrameTransforms>,
    scene: Channel<SceneUpdate>,
    image: Channel<RawImage>,
    joints: Encoded<JointStates>,
    step: Arc<RawChannel>,
}

impl Arm {
    fn new(ctx: &Arc<Context>, actor: u32) -> Result<Self> {
        let (topic, prefix) = if actor == 0 {
            (String::new(), String::new())
        } else {
            (format!("/actor{actor}"), format!("actor{actor}/"))
        };
        Ok(Self {
            offset: [0.0, ACTOR_SPACING_M * actor as f32, 0.0],
            tf_message: Default::default(),
            joints_message: Default::default(),
            tf: Encoded::new(ctx, format!("{topic}{TF}"))?,
            scene: ctx.channel_builder(format!("{topic}{SCENE}")).build(),
            image: ctx.channel_builder(format!("{topic}{IMAGE}")).build(),
            joints: Encoded::new(ctx, format!("{topic}{JOINTS}"))?,
            step: json_channel(ctx, &format!("{topic}{STEP}"), "armrl.Step")?,
            prefix,
        })
    }

    fn frame(&self, name: &str) -> String {
        format!("{}{name}", self.prefix)
    }
}

/// An open recording.
pub struct Recorder {
    path: PathBuf,
    // Channels hold only a weak reference to their context: it lives as long as they do.
    context: Arc<Context>,
    writer: Option<McapWriterHandle<BufWriter<Guarded>>>,
    /// The first write error of the file, if any.
    failure: Arc<Mutex<Option<String>>>,
    arms: BTreeMap<u32, Arm>,
    episode: Arc<RawChannel>,
    /// Made at the first learner message (evaluations have none).
    learner: Option<Arc<RawChannel>>,
    last_flush: Instant,
    /// The actor drawn on the plain topics (an actor host's first; 0 elsewhere): actor `n`
    /// is drawn as `n - first_actor`.
    first_actor: u32,
}

/// An image to record with a step.
pub struct Image<'a> {
    /// RGB bytes, row-major.
    pub rgb: &'a [u8],
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

fn timestamp(t_ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (t_ns / 1_000_000_000) as u32,
        (t_ns % 1_000_000_000) as u32,
    ))
}

fn vector(v: [f32; 3]) -> Option<Vector3> {
    Some(Vector3 {
        x: v[0].into(),
        y: v[1].into(),
        z: v[2].into(),
    })
}

fn quaternion(q: [f32; 4]) -> Option<Quaternion> {
    Some(Quaternion {
        x: q[0].into(),
        y: q[1].into(),
        z: q[2].into(),
        w: q[3].into(),
    })
}

/// An open object schema: the fields are numbers and named in each message.
pub const OPEN_SCHEMA: &[u8] = br#"{"type":"object","additionalProperties":true}"#;

/// `/episode`'s topic and message name, for a live view that publishes it straight.
pub const EPISODE_CHANNEL: (&str, &str) = (EPISODE, "armrl.Episode");

/// `/learner`'s topic.
pub const LEARNER_TOPIC: &str = LEARNER;

fn json_channel(ctx: &Arc<Context>, topic: &str, name: &str) -> Result<Arc<RawChannel>> {
    typed_json_channel(ctx, topic, name, OPEN_SCHEMA.to_vec())
}

/// The JSON schema of `/learner`'s message `name`: the algorithm's six statistics `fields`,
/// updates/s, and the counts.
pub fn learner_schema(name: &str, fields: [&str; 6]) -> Vec<u8> {
    let mut properties = serde_json::Map::new();
    let number = serde_json::json!({ "type": "number" });
    let count = serde_json::json!({ "type": "integer" });
    for f in fields.iter().chain(&["updates_per_s"]) {
        properties.insert((*f).to_owned(), number.clone());
    }
    for f in [
        "updates",
        "samples_total",
        "weights_version",
        "replay_size",
        "replay_inserts",
        "replay_rejected",
    ] {
        properties.insert(f.to_owned(), count.clone());
    }
    properties.insert(
        "policy_lag".into(),
        serde_json::json!({ "type": ["integer", "null"] }),
    );
    let schema = serde_json::json!({
        "title": name,
        "type": "object",
        "properties": properties,
    });
    serde_json::to_vec(&schema).unwrap_or_default()
}

/// A JSON channel on `topic` whose messages `name` follow the JSON schema `schema`.
fn typed_json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    name: &str,
    schema: Vec<u8>,
) -> Result<Arc<RawChannel>> {
    let schema = Schema::new(name, "jsonschema", schema);
    ctx.channel_builder(topic)
        .message_encoding("json")
        .schema(schema)
        .build_raw()
        .with_context(|| format!("cannot create the MCAP channel {topic}"))
}

impl Recorder {
    /// A new recording at `path` (an existing file there is replaced).
    pub fn create(path: &Path) -> Result<Self> {
        if path.exists() {
            std::fs::remove_file(path)
                .with_context(|| format!("cannot replace {}", path.display()))?;
        }
        let ctx = Context::new();
        let options = McapWriteOptions::new()
            .compression(Some(McapCompression::Zstd))
            .compression_level(1)
            .chunk_size(Some(1 << 20))
            // No zstd worker pool: the recorder compresses on its writer thread, at the
            // priority the experiment gives it (see `crate::recorder`).
            .compression_threads(0);
        let failure = Arc::new(Mutex::new(None));
        let file = Guarded {
            file: File::create_new(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
            failure: failure.clone(),
        };
        let writer = ctx
            .mcap_writer_with_options(options)
            .create(BufWriter::with_capacity(1 << 16, file))
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut arms = BTreeMap::new();
        arms.insert(0, Arm::new(&ctx, 0)?);
        Ok(Self {
            path: path.to_path_buf(),
            episode: json_channel(&ctx, EPISODE, "armrl.Episode")?,
            learner: None,
            arms,
            context: ctx,
            writer: Some(writer),
            failure,
            last_flush: Instant::now(),
            first_actor: 0,
        })
    }

    /// Draws actor `first` on the plain topics, and actor `n` as `n - first` (an actor
    /// host's recording: its actors' ids begin past the learner host's).
    pub fn set_first_actor(&mut self, first: u32) {
        self.first_actor = first;
    }

    /// Serves every channel of the recording, as it is written, on `live` too.
    pub fn serve_live(&self, live: &crate::live::Live) {
        self.context.add_sink(live.sink());
    }

    /// `/scene`: a primitive per shape of `scene`, locked to its frame.
    fn scene_update(arm: &Arm, scene: &Scene, ts: Option<Timestamp>, t_ns: u64) {
        let entities = scene
            .shapes
            .iter()
            .map(|s| {
                let pose = Some(Pose {
                    position: vector(s.position),
                    orientation: quaternion(s.rotation),
                });
                let color = Some(Color {
                    r: s.color[0].into(),
                    g: s.color[1].into(),
                    b: s.color[2].into(),
                    a: s.color[3].into(),
                });
                let mut e = SceneEntity {
                    timestamp: ts,
                    frame_id: arm.frame(&s.frame),
                    id: arm.frame(&s.id),
                    frame_locked: true,
                    ..Default::default()
                };
                match s.primitive {
                    Primitive::Box(size) => e.cubes.push(CubePrimitive {
                        pose,
                        size: vector(size),
                        color,
                    }),
                    Primitive::Sphere(d) => e.spheres.push(SpherePrimitive {
                        pose,
                        size: vector([d; 3]),
                        color,
                    }),
                    Primitive::Cylinder(d, h) => e.cylinders.push(CylinderPrimitive {
                        pose,
                        size: vector([d, d, h]),
                        bottom_scale: 1.0,
                        top_scale: 1.0,
                        color,
                    }),
                }
                e
            })
            .collect();
        arm.scene.log_with_time(
            &SceneUpdate {
                entities,
                ..Default::default()
            },
            t_ns,
        );
    }

    /// One instant of an episode of `actor` at time `t_ns` (ns since the Unix epoch): its
    /// scene, the camera image, and `stats` (numbers by name) on `/step`.
    pub fn step(
        &mut self,
        actor: u32,
        t_ns: u64,
        scene: &Scene,
        image: Option<Image<'_>>,
        stats: &serde_json::Map<String, serde_json::Value>,
    ) -> Result<()> {
        let actor = actor.saturating_sub(self.first_actor);
        if !self.arms.contains_key(&actor) {
            let arm = Arm::new(&self.context, actor)?;
            self.arms.insert(actor, arm);
        }
        let arm = &self.arms[&actor];
        let ts = timestamp(t_ns);
        let mut tf = arm.tf_message.borrow_mut();
        let mut transforms = Refill::new(&mut tf.transforms);
        for f in &scene.frames {
            let t = transforms.slot();
            t.timestamp = ts;
            set_name(&mut t.parent_frame_id, &[&arm.prefix, "world"]);
            set_name(&mut t.child_frame_id, &[&arm.prefix, &f.name]);
            t.translation = vector(f.position);
            t.rotation = quaternion(f.rotation);
        }
        if !arm.prefix.is_empty() {
            let t = transforms.slot();
            t.timestamp = ts;
            set_name(&mut t.parent_frame_id, &["world"]);
            set_name(&mut t.child_frame_id, &[&arm.prefix, "world"]);
            t.translation = vector(arm.offset);
            t.rotation = quaternion([0.0, 0.0, 0.0, 1.0]);
        }
        transforms.done();
        arm.tf.log_with_time(&tf, t_ns);
        drop(tf);
        // The primitives come with an episode's first frame only (they are locked to
        // frames whose poses `/tf` carries at every step): written then, they stay in
        // Foxglove's scene until the next episode's replace them, and a seek shows the
        // last ones before it.
        if !scene.shapes.is_empty() {
            Self::scene_update(arm, scene, ts, t_ns);
        }
        let j = &scene.joints;
        let mut joints = arm.joints_message.borrow_mut();
        joints.timestamp = ts;
        let mut states = Refill::new(&mut joints.joints);
        for (i, name) in j.names.iter().enumerate() {
            let s = states.slot();
            set_name(&mut s.name, &[name]);
            s.position = j.position.get(i).map(|&v| v.into());
            s.velocity = j.velocity.get(i).map(|&v| v.into());
            s.acceleration = None;
            s.effort = j.effort.as_ref().and_then(|e| e.get(i)).map(|&v| v.into());
        }
        states.done();
        arm.joints.log_with_time(&joints, t_ns);
        drop(joints);
        if let Some(img) = image {
            arm.image.log_with_time(
                &RawImage {
                    timestamp: ts,
                    frame_id: arm.frame("camera"),
                    width: img.width,
                    height: img.height,
                    encoding: "rgb8".into(),
                    step: 3 * img.width,
                    data: foxglove::bytes::Bytes::copy_from_slice(img.rgb),
                },
                t_ns,
            );
        }
        let body = serde_json::to_vec(stats)?;
        arm.step
            .log_with_meta(&body, PartialMetadata::with_log_time(t_ns));
        self.flush_if_due()
    }

    /// A finished episode's statistics (a JSON object) on `/episode`.
    pub fn episode(&mut self, t_ns: u64, stats: &serde_json::Value) -> Result<()> {
        Self::json(&self.episode, t_ns, stats)?;
        self.flush_if_due()
    }

    /// The learner's and replay's statistics (a JSON object) on `/learner`, as `message`:
    /// its name and the algorithm's six statistics (its JSON schema names every field).
    pub fn learner(
        &mut self,
        t_ns: u64,
        message: (&str, [&str; 6]),
        stats: &serde_json::Value,
    ) -> Result<()> {
        if self.learner.is_none() {
            let (name, fields) = message;
            self.learner = Some(typed_json_channel(
                &self.context,
                LEARNER,
                name,
                learner_schema(name, fields),
            )?);
        }
        if let Some(channel) = &self.learner {
            Self::json(channel, t_ns, stats)?;
        }
        self.flush_if_due()
    }

    fn json(channel: &RawChannel, t_ns: u64, v: &serde_json::Value) -> Result<()> {
        let body = serde_json::to_vec(v)?;
        channel.log_with_meta(&body, PartialMetadata::with_log_time(t_ns));
        Ok(())
    }

    /// Writes out the current chunk if the last flush is [`FLUSH_EVERY`] ago (an idle
    /// recorder still puts what it has on disk).
    pub fn flush_if_due(&mut self) -> Result<()> {
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// Ends the current chunk and writes it out.
    pub fn flush(&mut self) -> Result<()> {
        self.last_flush = Instant::now();
        if let Some(w) = &self.writer {
            w.flush()
                .with_context(|| format!("cannot write {}", self.path.display()))?;
        }
        Ok(())
    }

    /// Why the file could not be written (a full disk), if it could not: the recording then
    /// ends at its last whole chunk, and [`Self::stop`] ends it for good.
    pub fn failure(&self) -> Option<String> {
        self.failure
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
            .map(|e| format!("cannot write {}: {e}", self.path.display()))
    }

    /// Stops recording (after a [`Self::failure`]): what follows is not written, and the
    /// file keeps what was written before the failure.
    pub fn stop(&mut self) {
        // Its close writes nothing more: the file refuses every write after the failure.
        self.writer = None;
    }

    /// Writes the index and footer and closes the file.
    pub fn finish(mut self) -> Result<PathBuf> {
        if let Some(w) = self.writer.take() {
            w.close()
                .with_context(|| format!("cannot finish {}", self.path.display()))?;
        }
        Ok(self.path.clone())
    }
}

/// The recording's file: it keeps its first write error and refuses every write after it,
/// so that a recording that meets a full disk ends at its last whole chunk rather than
/// going on after a chunk cut short.
struct Guarded {
    file: File,
    failure: Arc<Mutex<Option<String>>>,
}

impl Guarded {
    fn guard<T>(&mut self, op: impl FnOnce(&mut File) -> std::io::Result<T>) -> std::io::Result<T> {
        let mut failure = self.failure.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = failure.as_ref() {
            return Err(std::io::Error::other(format!(
                "an earlier write failed: {e}"
            )));
        }
        op(&mut self.file).inspect_err(|e| *failure = Some(e.to_string()))
    }
}

impl Write for Guarded {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.guard(|f| f.write(buf))
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.guard(|f| f.flush())
    }
}

impl Seek for Guarded {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.guard(|f| f.seek(pos))
    }
}

/// Now, ns since the Unix epoch.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every string of a JSON document.
    fn strings(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Array(a) => a.iter().for_each(|v| strings(v, out)),
            serde_json::Value::Object(o) => o.iter().for_each(|(k, v)| {
                out.push(k.clone());
                strings(v, out);
            }),
            _ => {}
        }
    }

    #[test]
    fn the_foxglove_layout_reads_only_topics_recordings_have() {
        let layout: serde_json::Value =
            serde_json::from_str(include_str!("../../deploy/foxglove/armrl.json")).unwrap();
        let mut all = Vec::new();
        strings(&layout, &mut all);
        let named: Vec<&String> = all.iter().filter(|s| s.starts_with('/')).collect();
        assert!(named.len() >= 6, "{named:?}");
        for path in named {
            let topic = path.split('.').next().unwrap();
            assert!(
                TOPICS.contains(&topic),
                "the layout names {path}, not a recorded topic"
            );
        }
        // The learner's plots name only fields of one algorithm's statistics or the shared
        // ones, and each algorithm's main statistics have a plot.
        let shared = [
            "updates",
            "samples_total",
            "weights_version",
            "updates_per_s",
            "policy_lag",
            "replay_size",
        ];
        let of = |code| {
            let mut l: armrl_proto::LearnerStats = bytemuck::Zeroable::zeroed();
            l.algorithm = code;
            l.names()
        };
        let (sac, ppo) = (
            of(armrl_proto::algorithm::SAC),
            of(armrl_proto::algorithm::PPO),
        );
        for path in all.iter().filter_map(|s| s.strip_prefix("/learner.")) {
            assert!(
                sac.contains(&path) || ppo.contains(&path) || shared.contains(&path),
                "the layout plots /learner.{path}, a field neither algorithm has"
            );
        }
        for field in ["critic_loss", "alpha", "value_loss", "kl", "entropy"] {
            assert!(all.contains(&format!("/learner.{field}")), "{field}");
        }
        // Every panel the layout places is configured.
        let mut placed = Vec::new();
        strings(&layout["layout"], &mut placed);
        for panel in placed.iter().filter(|p| p.contains('!')) {
            assert!(layout["configById"].get(panel).is_some(), "{panel}");
        }
    }
}
