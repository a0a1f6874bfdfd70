//! What a viewer needs to draw an environment at one instant: the pose of every body in the
//! world frame, a primitive for each of their collision shapes, the task's markers (goal,
//! target, safety box) and the arm's joint states. `deploy` turns it into Foxglove messages.

use rapier3d::parry::shape::TypedShape;
use rapier3d::prelude::{PhysicsWorld, Pose, RigidBodyHandle};
use serde::{Deserialize, Serialize};

/// A named frame's pose in the world (metres; rotation as a unit quaternion x, y, z, w).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Frame name (`world` is the root).
    pub name: String,
    /// Position, m.
    pub position: [f32; 3],
    /// Orientation (x, y, z, w).
    pub rotation: [f32; 4],
}

/// A primitive solid, centred on its pose; cylinders run along their local z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Primitive {
    /// A box of the given edge lengths.
    Box([f32; 3]),
    /// A sphere of the given diameter.
    Sphere(f32),
    /// A cylinder of the given diameter and height.
    Cylinder(f32, f32),
}

/// A primitive placed in a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Shape {
    /// Frame the pose is given in.
    pub frame: String,
    /// A stable name (the same shape keeps it from step to step).
    pub id: String,
    /// Position in `frame`, m.
    pub position: [f32; 3],
    /// Orientation in `frame` (x, y, z, w).
    pub rotation: [f32; 4],
    /// The solid.
    pub primitive: Primitive,
    /// Linear RGBA in [0, 1].
    pub color: [f32; 4],
}

/// The arm's joints.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Joints {
    /// Joint names, base to tip.
    pub names: Vec<String>,
    /// Positions, rad.
    pub position: Vec<f32>,
    /// Velocities, rad/s.
    pub velocity: Vec<f32>,
    /// Applied effort (N·m), for torque-controlled arms.
    pub effort: Option<Vec<f32>>,
}

/// One instant of an environment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Every body's frame (children of `world`).
    pub frames: Vec<Frame>,
    /// Solids: collision shapes in their bodies' frames, markers in `world`.
    pub shapes: Vec<Shape>,
    /// The arm's joint states.
    pub joints: Joints,
}

/// One recorded instant as a recording actor sends it to the recorder: the scene and the
/// step's statistics (numbers by name, see [`step_stats`]); on the wire as
/// [`Record::encode`] writes it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// The scene.
    pub scene: Scene,
    /// The step's statistics.
    pub stats: serde_json::Map<String, serde_json::Value>,
}

/// A statistic on the wire: postcard, unlike JSON, is not self-describing, so a value says
/// which kind it is. `Null` is a number that has no value (a NaN: JSON's null).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
enum Stat {
    #[default]
    Null,
    Bool(bool),
    Int(i64),
    Float(f64),
    Text(String),
}

impl Stat {
    /// A number as JSON has it: a NaN or an infinity has no value.
    fn number(v: f64) -> Self {
        if v.is_finite() {
            Self::Float(v)
        } else {
            Self::Null
        }
    }

    fn from_json(name: &str, v: &serde_json::Value) -> Result<Self, String> {
        use serde_json::Value;
        Ok(match v {
            Value::Null => Self::Null,
            Value::Bool(b) => Self::Bool(*b),
            Value::Number(n) => match n.as_i64() {
                Some(i) => Self::Int(i),
                None => Self::Float(n.as_f64().unwrap_or(f64::NAN)),
            },
            Value::String(s) => Self::Text(s.clone()),
            other => return Err(format!("statistic {name} is not a scalar: {other}")),
        })
    }

    fn to_json(&self) -> serde_json::Value {
        match self {
            Self::Null => serde_json::Value::Null,
            Self::Bool(b) => (*b).into(),
            Self::Int(i) => (*i).into(),
            Self::Float(f) => (*f).into(),
            Self::Text(s) => s.as_str().into(),
        }
    }
}

/// A recorded instant as it travels: an episode's first instant in full (the frames' and
/// joints' names, the shapes, the statistics by name), every other as its values only, in
/// the order of its episode's first (the names are the same from step to step: sending
/// them once makes an instant a few hundred bytes of numbers, with nothing to allocate on
/// either side).
#[derive(Serialize)]
enum WireOut<'a> {
    Full {
        scene: &'a Scene,
        stats: &'a [(String, Stat)],
    },
    Values {
        poses: Poses<'a>,
        position: &'a [f32],
        velocity: &'a [f32],
        effort: Option<&'a [f32]>,
        stats: StatValues<'a>,
    },
}

/// [`WireOut`] as it is read.
#[derive(Deserialize)]
enum WireIn {
    Full {
        scene: Scene,
        stats: Vec<(String, Stat)>,
    },
    Values {
        poses: Vec<([f32; 3], [f32; 4])>,
        position: Vec<f32>,
        velocity: Vec<f32>,
        effort: Option<Vec<f32>>,
        stats: Vec<Stat>,
    },
}

/// The frames' poses, without their names.
struct Poses<'a>(&'a [Frame]);

impl Serialize for Poses<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().map(|f| (f.position, f.rotation)))
    }
}

/// The statistics' values, without their names.
struct StatValues<'a>(&'a [(String, Stat)]);

impl Serialize for StatValues<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().map(|(_, v)| v))
    }
}

fn encode_wire(wire: &WireOut<'_>, out: &mut Vec<u8>) -> Result<(), String> {
    *out = postcard::to_extend(wire, std::mem::take(out)).map_err(|e| e.to_string())?;
    Ok(())
}

impl Record {
    /// Appends the record's bytes to `out` in full, as an episode's first instant travels
    /// (postcard: a compact binary encoding). A statistic that is not a scalar (an array,
    /// an object) is refused, named. A recording actor uses [`RecordEncoder`].
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), String> {
        let stats = self
            .stats
            .iter()
            .map(|(k, v)| Ok((k.clone(), Stat::from_json(k, v)?)))
            .collect::<Result<Vec<_>, String>>()?;
        encode_wire(
            &WireOut::Full {
                scene: &self.scene,
                stats: &stats,
            },
            out,
        )
    }

    /// A record from the bytes [`Self::encode`] wrote (an instant in full).
    pub fn decode(bytes: &[u8]) -> Result<Self, String> {
        RecordDecoder::default().decode(bytes).cloned()
    }
}

/// A recording actor's side: encodes its instants (see [`WireOut`]) from a scene and
/// statistics kept from one instant to the next, filled in place.
#[derive(Debug, Default)]
pub struct RecordEncoder {
    scene: Scene,
    stats: Vec<(String, Stat)>,
}

impl RecordEncoder {
    /// Appends the bytes of `env`'s current instant, step `step` of episode `episode` with
    /// reward `reward`, to `out`: in full if it is its episode's `first`, else its values.
    pub fn encode<E: crate::env::Env + ?Sized>(
        &mut self,
        env: &E,
        first: bool,
        episode: u64,
        step: u32,
        reward: f32,
        out: &mut Vec<u8>,
    ) -> Result<(), String> {
        env.scene_into(&mut self.scene, first);
        stats_into(env, episode, step, reward, &mut self.stats);
        let j = &self.scene.joints;
        let wire = if first {
            WireOut::Full {
                scene: &self.scene,
                stats: &self.stats,
            }
        } else {
            WireOut::Values {
                poses: Poses(&self.scene.frames),
                position: &j.position,
                velocity: &j.velocity,
                effort: j.effort.as_deref(),
                stats: StatValues(&self.stats),
            }
        };
        encode_wire(&wire, out)
    }
}

/// Refills a kept list in place: its elements, and what they own, are reused from the last
/// time; [`Self::done`] drops those past the last one given.
pub struct Refill<'a, T> {
    list: &'a mut Vec<T>,
    n: usize,
}

impl<'a, T: Default> Refill<'a, T> {
    /// Refills `list` from its start.
    pub fn new(list: &'a mut Vec<T>) -> Self {
        Self { list, n: 0 }
    }

    /// The next element: the last time's, or a new default one.
    pub fn slot(&mut self) -> &mut T {
        if self.list.len() == self.n {
            self.list.push(T::default());
        }
        self.n += 1;
        &mut self.list[self.n - 1]
    }

    /// Drops the elements past the last one given.
    pub fn done(self) {
        self.list.truncate(self.n);
    }
}

/// Sets `s` to `parts` one after the other, keeping its allocation (and writing nothing
/// when it is that already).
pub fn set_name(s: &mut String, parts: &[&str]) {
    let mut rest = s.as_str();
    let same = parts.iter().all(|p| match rest.strip_prefix(p) {
        Some(r) => {
            rest = r;
            true
        }
        None => false,
    }) && rest.is_empty();
    if !same {
        s.clear();
        parts.iter().for_each(|p| s.push_str(p));
    }
}

/// The recorder's side: decodes one actor's instants into a record kept from one to the
/// next (an instant sent as its values takes its names, in order, from its episode's
/// first).
#[derive(Debug, Default)]
pub struct RecordDecoder {
    record: Option<Record>,
    /// The statistics' names in the order they travel.
    stat_names: Vec<String>,
}

impl RecordDecoder {
    /// The record of the instant in `bytes`. An instant sent as its values with no first
    /// instant before it (lost), or with another count of values than it, is refused.
    pub fn decode(&mut self, bytes: &[u8]) -> Result<&Record, String> {
        let wire: WireIn = postcard::from_bytes(bytes).map_err(|e| e.to_string())?;
        match wire {
            WireIn::Full { scene, stats } => {
                self.stat_names.clear();
                let mut map = serde_json::Map::new();
                for (k, v) in stats {
                    self.stat_names.push(k.clone());
                    map.insert(k, v.to_json());
                }
                Ok(self.record.insert(Record { scene, stats: map }))
            }
            WireIn::Values {
                poses,
                position,
                velocity,
                effort,
                stats,
            } => {
                let Some(r) = self.record.as_mut() else {
                    return Err(
                        "an instant sent as its values, with no instant in full before it (its episode's first was lost)"
                            .into(),
                    );
                };
                let scene = &mut r.scene;
                if poses.len() != scene.frames.len()
                    || stats.len() != self.stat_names.len()
                    || position.len() != scene.joints.names.len()
                {
                    return Err(format!(
                        "an instant of {} poses, {} joints and {} statistics where its episode's first had {}, {} and {}",
                        poses.len(),
                        position.len(),
                        stats.len(),
                        scene.frames.len(),
                        scene.joints.names.len(),
                        self.stat_names.len()
                    ));
                }
                for (f, (p, q)) in scene.frames.iter_mut().zip(poses) {
                    f.position = p;
                    f.rotation = q;
                }
                scene.shapes.clear();
                scene.joints.position = position;
                scene.joints.velocity = velocity;
                scene.joints.effort = effort;
                for (name, v) in self.stat_names.iter().zip(&stats) {
                    if let Some(slot) = r.stats.get_mut(name) {
                        *slot = v.to_json();
                    }
                }
                Ok(r)
            }
        }
    }
}

/// The statistics a recording shows of a step: its episode and index, the reward and its
/// terms (`reward_<term>`), and the task's distance.
pub fn step_stats<E: crate::env::Env + ?Sized>(
    env: &E,
    episode: u64,
    step: u32,
    reward: f32,
) -> serde_json::Map<String, serde_json::Value> {
    let mut list = Vec::new();
    stats_into(env, episode, step, reward, &mut list);
    list.into_iter().map(|(k, v)| (k, v.to_json())).collect()
}

/// [`step_stats`] into a kept list, in place.
fn stats_into<E: crate::env::Env + ?Sized>(
    env: &E,
    episode: u64,
    step: u32,
    reward: f32,
    list: &mut Vec<(String, Stat)>,
) {
    let mut fill = Refill::new(list);
    let mut set = |parts: &[&str], v: Stat| {
        let (name, value) = fill.slot();
        set_name(name, parts);
        *value = v;
    };
    set(&["episode"], Stat::Int(episode as i64));
    set(&["step"], Stat::Int(i64::from(step)));
    set(&["reward"], Stat::number(f64::from(reward)));
    set(
        &["distance_m"],
        Stat::number(f64::from(env.metrics().task_distance_m)),
    );
    for (name, v) in env.reward_terms() {
        set(&["reward_", name], Stat::number(f64::from(v)));
    }
    fill.done();
}

/// Colour of the arm's links.
pub const ARM: [f32; 4] = [0.8, 0.8, 0.85, 1.0];
/// Colour of the table and fixed geometry.
pub const FIXED: [f32; 4] = [0.55, 0.45, 0.35, 1.0];

fn rotation(p: &Pose) -> [f32; 4] {
    [p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w]
}

/// Fills a kept list of frames in place: the names stay (and their allocations) when they
/// are the same as the last time. [`Self::done`] drops what is left of the last time.
pub struct FrameFill<'a>(Refill<'a, Frame>);

impl<'a> FrameFill<'a> {
    /// Fills `frames` from its start.
    pub fn new(frames: &'a mut Vec<Frame>) -> Self {
        Self(Refill::new(frames))
    }

    /// The next frame.
    pub fn push(&mut self, name: &str, position: [f32; 3], rotation: [f32; 4]) {
        let f = self.0.slot();
        set_name(&mut f.name, &[name]);
        f.position = position;
        f.rotation = rotation;
    }

    /// The next frame: a body's.
    pub fn body(&mut self, world: &PhysicsWorld, body: RigidBodyHandle, name: &str) {
        let p = world.bodies[body].position();
        self.push(name, p.translation.into(), rotation(p));
    }

    /// The next frames: the arm's links, base to tip.
    pub fn arm(
        &mut self,
        world: &PhysicsWorld,
        robot: &crate::robot::RobotInstance,
        model: &crate::robot::RobotModel,
    ) {
        for (&body, name) in robot.link_bodies.iter().zip(&model.link_names) {
            self.body(world, body, name);
        }
    }

    /// The next frame: the arm's end effector, `end_effector` (the point the tasks
    /// measure).
    pub fn end_effector(&mut self, robot: &crate::robot::RobotInstance, world: &PhysicsWorld) {
        let p = robot.ee_pose(world);
        self.push("end_effector", p.translation.into(), rotation(&p));
    }

    /// Drops the frames past the last pushed.
    pub fn done(self) {
        self.0.done();
    }
}

/// Sets `joints` in place to the arm's: `model`'s names (kept when they are the same), the
/// positions and velocities, and `effort` if any.
pub fn set_joints(
    joints: &mut Joints,
    model: &crate::robot::RobotModel,
    position: &[f32],
    velocity: impl FnOnce(&mut Vec<f32>),
    effort: Option<&[f32]>,
) {
    let same = joints.names.len() == model.joints.len()
        && joints
            .names
            .iter()
            .zip(&model.joints)
            .all(|(a, j)| *a == j.name);
    if !same {
        joints.names = model.joints.iter().map(|j| j.name.clone()).collect();
    }
    joints.position.clear();
    joints.position.extend_from_slice(position);
    joints.velocity.clear();
    velocity(&mut joints.velocity);
    match (effort, &mut joints.effort) {
        (Some(e), Some(kept)) => {
            kept.clear();
            kept.extend_from_slice(e);
        }
        (e, kept) => *kept = e.map(<[f32]>::to_vec),
    }
}

/// A primitive for every collider of the world: a body's colliders in its frame (named in
/// `names`), colour `color(name)`; fixed colliders (no body) in `world`, coloured
/// [`FIXED`]. Shapes with no primitive counterpart (meshes, height fields) are drawn as
/// their bounding box.
pub fn shapes(
    world: &PhysicsWorld,
    names: &[(RigidBodyHandle, String)],
    color: impl Fn(&str) -> [f32; 4],
) -> Vec<Shape> {
    let mut shapes = Vec::new();
    for (i, (_, c)) in world.colliders.iter().enumerate() {
        let (frame, local, color) = match c.parent() {
            Some(h) => match names.iter().find(|(b, _)| *b == h) {
                Some((_, name)) => (
                    name.clone(),
                    c.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY),
                    color(name),
                ),
                None => continue,
            },
            None => ("world".to_string(), *c.position(), FIXED),
        };
        // A cylinder of the collision library runs along its local y; the viewer's along z:
        // turn it by −90° about x.
        let along_y = Pose::rotation(rapier3d::math::Vector::new(
            -std::f32::consts::FRAC_PI_2,
            0.0,
            0.0,
        ));
        let (pose, primitive) = match c.shape().as_typed_shape() {
            TypedShape::Cuboid(b) => (local, Primitive::Box((b.half_extents * 2.0).into())),
            TypedShape::Ball(b) => (local, Primitive::Sphere(2.0 * b.radius)),
            TypedShape::Cylinder(cy) => (
                local * along_y,
                Primitive::Cylinder(2.0 * cy.radius, 2.0 * cy.half_height),
            ),
            TypedShape::Capsule(cp) => (
                local * along_y,
                Primitive::Cylinder(2.0 * cp.radius, cp.height() + 2.0 * cp.radius),
            ),
            _ => {
                let aabb = c.shape().compute_local_aabb();
                let centre = aabb.center();
                let offset = Pose::from_translation(centre);
                (
                    local * offset,
                    Primitive::Box((aabb.half_extents() * 2.0).into()),
                )
            }
        };
        shapes.push(Shape {
            id: format!("{frame}/{i}"),
            frame,
            position: pose.translation.into(),
            rotation: rotation(&pose),
            primitive,
            color,
        });
    }
    shapes
}

/// The arm's link bodies with their link names, the first argument of [`bodies`].
pub fn arm_bodies(
    robot: &crate::robot::RobotInstance,
    model: &crate::robot::RobotModel,
) -> Vec<(RigidBodyHandle, String)> {
    robot
        .link_bodies
        .iter()
        .copied()
        .zip(model.link_names.iter().cloned())
        .collect()
}

/// A marker with a frame of its own named `id` (the goal, the target): the frame at
/// `position` in the world, the primitive at its origin.
pub fn marker_frame(
    id: &str,
    position: [f32; 3],
    primitive: Primitive,
    color: [f32; 4],
) -> (Frame, Shape) {
    let frame = Frame {
        name: id.into(),
        position,
        rotation: [0.0, 0.0, 0.0, 1.0],
    };
    let shape = Shape {
        frame: id.into(),
        position: [0.0; 3],
        ..marker(id, position, primitive, color)
    };
    (frame, shape)
}

/// A marker in the world frame.
pub fn marker(id: &str, position: [f32; 3], primitive: Primitive, color: [f32; 4]) -> Shape {
    Shape {
        frame: "world".into(),
        id: id.into(),
        position,
        rotation: [0.0, 0.0, 0.0, 1.0],
        primitive,
        color,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use rapier3d::prelude::{ColliderBuilder, RigidBodyBuilder};

    #[test]
    fn bodies_get_frames_and_their_colliders_primitives() {
        let mut world = PhysicsWorld::new();
        let body = world.insert_body(
            RigidBodyBuilder::dynamic().translation(rapier3d::math::Vector::new(1.0, 2.0, 3.0)),
        );
        world.insert_collider(ColliderBuilder::cylinder(0.5, 0.1), Some(body));
        world.insert_collider(ColliderBuilder::cuboid(1.0, 2.0, 0.5), None);
        let mut frames = Vec::new();
        let mut fill = FrameFill::new(&mut frames);
        fill.body(&world, body, "link");
        fill.done();
        let shapes = shapes(&world, &[(body, "link".into())], |_| ARM);
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].position, [1.0, 2.0, 3.0]);
        let cyl = shapes
            .iter()
            .find(|s| s.frame == "link")
            .expect("the body's cylinder");
        assert_eq!(cyl.primitive, Primitive::Cylinder(0.2, 1.0));
        // Turned so that its z axis is the collision cylinder's y.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for (a, b) in cyl.rotation.iter().zip([-h, 0.0, 0.0, h]) {
            assert!((a - b).abs() < 1e-6, "{:?}", cyl.rotation);
        }
        let table = shapes
            .iter()
            .find(|s| s.frame == "world")
            .expect("the fixed box");
        assert_eq!(table.primitive, Primitive::Box([2.0, 4.0, 1.0]));
        assert_eq!(table.color, FIXED);
    }

    #[test]
    fn the_moving_part_of_a_scene_is_the_scene_without_its_shapes() {
        let env = crate::env::pusher::Pusher::new(&Default::default()).unwrap();
        let (full, moving) = (env.scene(), env.scene_with(false));
        assert!(!full.shapes.is_empty() && moving.shapes.is_empty());
        assert_eq!((full.frames, full.joints), (moving.frames, moving.joints));
    }

    #[test]
    fn the_pushers_scene_has_every_link_the_object_and_the_goal() {
        let env = crate::env::pusher::Pusher::new(&Default::default()).unwrap();
        let s = env.scene();
        for name in env
            .model()
            .link_names
            .iter()
            .chain(["object".to_string()].iter())
        {
            assert!(s.frames.iter().any(|f| &f.name == name), "frame {name}");
        }
        assert!(s.shapes.iter().any(|s| s.id == "goal" && s.frame == "goal"));
        for name in ["goal", "end_effector"] {
            assert!(s.frames.iter().any(|f| f.name == name), "frame {name}");
        }
        let goal = s.frames.iter().find(|f| f.name == "goal").unwrap();
        let g = env.goal_position();
        assert_eq!(goal.position, [g.x, g.y, g.z]);
        assert!(s.shapes.iter().filter(|s| s.frame != "world").count() >= env.model().dof());
        assert_eq!(s.joints.names.len(), env.model().dof());
        assert_eq!(s.joints.position, env.joint_positions());
    }

    #[test]
    fn the_pushers_reward_terms_sum_to_its_reward() {
        let mut env = crate::env::pusher::Pusher::new(&Default::default()).unwrap();
        env.reset(3);
        for k in 0..5 {
            let action = vec![0.3 - 0.2 * k as f32; env.spec().action_dim];
            let reward = env.step(&action).reward;
            let terms = env.reward_terms();
            let names: Vec<&str> = terms.iter().map(|t| t.0).collect();
            assert_eq!(names, ["reach", "goal", "singularity"]);
            assert_eq!(terms.iter().map(|t| t.1).sum::<f32>(), reward);
        }
    }

    #[test]
    fn instants_after_an_episodes_first_travel_as_values_and_decode_to_the_same_record() {
        let mut env = crate::env::pusher::Pusher::new(&Default::default()).unwrap();
        let mut encoder = RecordEncoder::default();
        let mut decoder = RecordDecoder::default();
        let mut sizes = Vec::new();
        for episode in 0..2u64 {
            env.reset(episode);
            for t in 0..6u32 {
                let reward = if t == 0 {
                    0.0
                } else {
                    env.step(&vec![0.4 - 0.1 * t as f32; env.spec().action_dim])
                        .reward
                };
                let first = t == 0;
                let mut bytes = Vec::new();
                encoder
                    .encode(&env, first, episode, t, reward, &mut bytes)
                    .unwrap();
                sizes.push((first, bytes.len()));
                let want = Record {
                    scene: env.scene_with(first),
                    stats: step_stats(&env, episode, t, reward),
                };
                assert_eq!(
                    decoder.decode(&bytes).unwrap(),
                    &want,
                    "episode {episode} step {t}"
                );
                // The in-place scene is the scene.
                let mut kept = Scene::default();
                env.scene_into(&mut kept, first);
                env.scene_into(&mut kept, first);
                assert_eq!(kept, want.scene);
            }
        }
        // Values only: a fraction of a first instant (names, shapes).
        let full = sizes.iter().filter(|s| s.0).map(|s| s.1).min().unwrap();
        let values = sizes.iter().filter(|s| !s.0).map(|s| s.1).max().unwrap();
        assert!(3 * values < full, "{sizes:?}");
        // A first instant in full decodes alone; values with nothing before are refused.
        let mut bytes = Vec::new();
        encoder.encode(&env, false, 9, 9, 0.0, &mut bytes).unwrap();
        let err = RecordDecoder::default().decode(&bytes).unwrap_err();
        assert!(err.contains("no instant in full before it"), "{err}");
        // Values of another layout than the episode's first are refused, counted.
        let mut other = RecordDecoder::default();
        let mut first = Vec::new();
        Record {
            scene: Scene {
                frames: vec![Frame {
                    name: "only".into(),
                    position: [0.0; 3],
                    rotation: [0.0, 0.0, 0.0, 1.0],
                }],
                ..Default::default()
            },
            stats: Default::default(),
        }
        .encode(&mut first)
        .unwrap();
        other.decode(&first).unwrap();
        let err = other.decode(&bytes).unwrap_err();
        assert!(
            err.contains("where its episode's first had 1, 0 and 0"),
            "{err}"
        );
    }

    #[test]
    fn a_refilled_list_keeps_its_names_and_drops_what_is_past_the_last() {
        let mut list: Vec<String> = vec!["reward_goal".into(), "x".into(), "y".into()];
        let kept = list[0].as_ptr();
        let mut fill = Refill::new(&mut list);
        set_name(fill.slot(), &["reward_", "goal"]);
        set_name(fill.slot(), &["reward_", "go"]);
        fill.done();
        assert_eq!(list, ["reward_goal", "reward_go"]);
        assert_eq!(list[0].as_ptr(), kept, "the same name is not rewritten");
        for (s, parts) in [("ab", &["a", "bc"][..]), ("abc", &["a", "b"]), ("", &["a"])] {
            let mut s = s.to_string();
            set_name(&mut s, parts);
            assert_eq!(s, parts.concat());
        }
    }
}
