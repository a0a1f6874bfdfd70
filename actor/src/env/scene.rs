//! What a viewer needs to draw an environment at one instant: the pose of every body in the
//! world frame, a primitive for each of their collision shapes, the task's markers (goal,
//! target, safety box) and the arm's joint states. `deploy` turns it into Foxglove messages.

use rapier3d::parry::shape::TypedShape;
use rapier3d::prelude::{PhysicsWorld, Pose, RigidBodyHandle};
use serde::{Deserialize, Serialize};

/// A named frame's pose in the world (metres; rotation as a unit quaternion x, y, z, w).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
#[derive(Serialize, Deserialize)]
enum Stat {
    Null,
    Bool(bool),
    Int(i64),
    Float(f64),
    Text(String),
}

/// [`Record`] as it travels (the statistics as name and number pairs).
#[derive(Serialize)]
struct WireOut<'a> {
    scene: &'a Scene,
    stats: Vec<(&'a str, Stat)>,
}

#[derive(Deserialize)]
struct WireIn {
    scene: Scene,
    stats: Vec<(String, Stat)>,
}

impl Record {
    /// Appends the record's bytes to `out` (postcard: a compact binary encoding, several
    /// times cheaper to write and read than JSON at every recorded step). A statistic that
    /// is not a scalar (an array, an object) is refused, named.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), String> {
        use serde_json::Value;
        let stats = self
            .stats
            .iter()
            .map(|(k, v)| {
                let stat = match v {
                    Value::Null => Stat::Null,
                    Value::Bool(b) => Stat::Bool(*b),
                    Value::Number(n) => match n.as_i64() {
                        Some(i) => Stat::Int(i),
                        None => Stat::Float(n.as_f64().unwrap_or(f64::NAN)),
                    },
                    Value::String(s) => Stat::Text(s.clone()),
                    other => return Err(format!("statistic {k} is not a scalar: {other}")),
                };
                Ok((k.as_str(), stat))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let wire = WireOut {
            scene: &self.scene,
            stats,
        };
        *out = postcard::to_extend(&wire, std::mem::take(out)).map_err(|e| e.to_string())?;
        Ok(())
    }

    /// A record from the bytes [`Self::encode`] wrote.
    pub fn decode(bytes: &[u8]) -> Result<Self, String> {
        let wire: WireIn = postcard::from_bytes(bytes).map_err(|e| e.to_string())?;
        let stats = wire
            .stats
            .into_iter()
            .map(|(k, v)| {
                let v = match v {
                    Stat::Null => serde_json::Value::Null,
                    Stat::Bool(b) => serde_json::Value::from(b),
                    Stat::Int(i) => serde_json::Value::from(i),
                    Stat::Float(f) => serde_json::Value::from(f),
                    Stat::Text(s) => serde_json::Value::from(s),
                };
                (k, v)
            })
            .collect();
        Ok(Self {
            scene: wire.scene,
            stats,
        })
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
    let mut stats = serde_json::Map::new();
    stats.insert("episode".into(), episode.into());
    stats.insert("step".into(), step.into());
    stats.insert("reward".into(), reward.into());
    stats.insert("distance_m".into(), env.metrics().task_distance_m.into());
    for (name, v) in env.reward_terms() {
        stats.insert(format!("reward_{name}"), v.into());
    }
    stats
}

/// Colour of the arm's links.
pub const ARM: [f32; 4] = [0.8, 0.8, 0.85, 1.0];
/// Colour of the table and fixed geometry.
pub const FIXED: [f32; 4] = [0.55, 0.45, 0.35, 1.0];

fn rotation(p: &Pose) -> [f32; 4] {
    [p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w]
}

/// The frames of the bodies in `names` and a primitive for every collider of the world:
/// a body's colliders in its frame, colour `color(name)`; fixed colliders (no body) in
/// `world`, coloured [`FIXED`]. Shapes with no primitive counterpart (meshes, height
/// fields) are drawn as their bounding box.
pub fn bodies(
    world: &PhysicsWorld,
    names: &[(RigidBodyHandle, String)],
    color: impl Fn(&str) -> [f32; 4],
) -> (Vec<Frame>, Vec<Shape>) {
    (frames(world, names), shapes(world, names, color))
}

/// The frames of the bodies in `names` (the first half of [`bodies`]).
pub fn frames(world: &PhysicsWorld, names: &[(RigidBodyHandle, String)]) -> Vec<Frame> {
    names
        .iter()
        .map(|(h, name)| {
            let p = world.bodies[*h].position();
            Frame {
                name: name.clone(),
                position: p.translation.into(),
                rotation: rotation(p),
            }
        })
        .collect()
}

/// A primitive for every collider of the world (the second half of [`bodies`]).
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

/// The arm's end-effector frame, `end_effector` (the point the tasks measure).
pub fn end_effector(robot: &crate::robot::RobotInstance, world: &PhysicsWorld) -> Frame {
    let p = robot.ee_pose(world);
    Frame {
        name: "end_effector".into(),
        position: p.translation.into(),
        rotation: rotation(&p),
    }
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
        let (frames, shapes) = bodies(&world, &[(body, "link".into())], |_| ARM);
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
}
