//! Seed 000's visual reacher: a 7-DoF Franka Panda under direct joint-torque control with
//! gravity compensation brings its wrist camera close to a bean bag lying at a random spot of
//! the table.
//!
//! - Action: 7 unscaled torques a ∈ [−1, 1]; applied torque u = k_s ⊙ a + g(q), clamped to
//!   ±80 N·m (joints 1–4) and ±8 N·m (5–7) (eq. 3). g(q) comes from armrl's own Newton–Euler
//!   dynamics, recomputed every physics step: the real arm's gravity compensation runs inside
//!   its 1 kHz controller, and holding g(q) for a whole 40 ms period makes the compensated arm
//!   unstable (the error g(q(t)) − g(q_k) acts as negative damping along the directions where
//!   gravity pulls the arm away from its pose).
//! - Joint friction: the friction identified on a real Panda (Gaz et al. 2019) linearised at
//!   rest, as rapier's implicit joint damping (`joint_friction: identified`), or none.
//! - Observation: joint positions, velocities and the last unscaled action (7 each), and a
//!   160×90 RGB image from the wrist camera (`observation: image`) or, for fast experiments,
//!   the target's position in its place (`observation: state`).
//! - Reward (eqs. 4–6): 100 R_target − 0.1 R_torque, R_target from the target's pixels in the
//!   rendered image, R_torque = Σ (k_s ⊙ a)² over the scaled policy torques.
//! - Safety: the end-effector is kept in a box, [50, 70] × [−10, 10] × [25, 65] cm by default,
//!   by the paper's reactive push-back or a control-barrier-function QP (see
//!   [`crate::control::safety`]); exits of the box are counted.
//! - 25 Hz, 150 steps per episode.

use crate::camera::{self, Camera, Object, Shape, Table};
use crate::control::safety::{SafetyFilter, SafetyMode, SafetyStats};
use crate::env::world::{new_world, start_by_ik};
use crate::env::{Env, EpisodeMetrics, InvalidValue, LimitCounts, StepType, TimeStep, mix_seed};
use crate::robot::{Builtin, RobotError, RobotInstance, RobotModel, panda, to_nalgebra};
use armrl_proto::EnvSpec;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// What the policy sees beside the joint states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Observation {
    /// The wrist camera's RGB image.
    Image,
    /// The target's position (x, y, z), for fast experiments without vision.
    State,
}

/// Joint friction of the simulated arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointFriction {
    /// The built-in Panda's identified friction, linearised (see [`panda::viscous_friction`]).
    Identified,
    /// None.
    None,
}

/// The reacher task's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReacherConfig {
    /// URDF of the arm; `null` means the built-in Panda (default: `null`).
    pub urdf: Option<PathBuf>,
    /// Link whose origin is the end-effector point (default: `"panda_tcp"`).
    pub end_effector_link: String,
    /// Link whose frame is the wrist camera's, looking along +z (default: `"camera"`).
    pub camera_link: String,
    /// What the policy sees beside the joints (default: `image`).
    pub observation: Observation,
    /// Image width, pixels (default: `160`).
    pub image_width: u32,
    /// Image height, pixels (default: `90`).
    pub image_height: u32,
    /// Horizontal field of view of the camera, degrees (default: `70.0`).
    pub camera_hfov_deg: f32,
    /// Control frequency, Hz (default: `25.0`).
    pub control_hz: f32,
    /// Control steps per episode (default: `150`).
    pub episode_steps: u32,
    /// Physics steps per control step (default: `4`, 10 ms).
    pub physics_substeps: u32,
    /// Solver substeps of each physics step (default: `1`: no contacts to resolve).
    pub physics_solver_iterations: u32,
    /// k_s: torque per unit of action, N·m (default: `[4, 4, 4, 4, 0.4, 0.4, 0.4]`).
    pub torque_scale: Vec<f32>,
    /// Bound of the applied torque, N·m (default: `[80, 80, 80, 80, 8, 8, 8]`).
    pub torque_limit: Vec<f32>,
    /// Add g(q) to the torque (default: `true`).
    pub gravity_compensation: bool,
    /// Joint friction (default: `identified`).
    pub joint_friction: JointFriction,
    /// Weight of R_target (default: `100.0`).
    pub reward_target_weight: f32,
    /// Weight of R_torque (default: `0.1`).
    pub reward_torque_weight: f32,
    /// How the end-effector is kept in its box (default: `reactive`, the paper's).
    pub safety: SafetyMode,
    /// Lower corner of the end-effector box, m (default: `[0.5, -0.1, 0.25]`).
    pub safety_box_min_m: [f32; 3],
    /// Upper corner, m (default: `[0.7, 0.1, 0.65]`).
    pub safety_box_max_m: [f32; 3],
    /// Lower corner of the region the target is placed in, m (default: `[0.45, -0.2]`).
    pub target_region_min_m: [f32; 2],
    /// Upper corner, m (default: `[0.8, 0.2]`).
    pub target_region_max_m: [f32; 2],
    /// Half sizes of the bean bag (an ellipsoid), m (default: `[0.06, 0.06, 0.025]`).
    pub target_radii_m: [f32; 3],
    /// Joint positions at reset, rad; `null` solves for the end-effector at the centre of
    /// the safety box, pointing down (default: `null`).
    pub start_positions: Option<Vec<f32>>,
}

impl Default for ReacherConfig {
    fn default() -> Self {
        Self {
            urdf: None,
            end_effector_link: "panda_tcp".into(),
            camera_link: "camera".into(),
            observation: Observation::Image,
            image_width: 160,
            image_height: 90,
            camera_hfov_deg: 70.0,
            control_hz: 25.0,
            episode_steps: 150,
            physics_substeps: 4,
            physics_solver_iterations: 1,
            torque_scale: vec![4.0, 4.0, 4.0, 4.0, 0.4, 0.4, 0.4],
            torque_limit: vec![80.0, 80.0, 80.0, 80.0, 8.0, 8.0, 8.0],
            gravity_compensation: true,
            joint_friction: JointFriction::Identified,
            reward_target_weight: 100.0,
            reward_torque_weight: 0.1,
            safety: SafetyMode::Reactive,
            safety_box_min_m: [0.5, -0.1, 0.25],
            safety_box_max_m: [0.7, 0.1, 0.65],
            target_region_min_m: [0.45, -0.2],
            target_region_max_m: [0.8, 0.2],
            target_radii_m: [0.06, 0.06, 0.025],
            start_positions: None,
        }
    }
}

fn invalid(key: &'static str, value: impl std::fmt::Debug, expected: &str) -> InvalidValue {
    InvalidValue {
        key,
        value: format!("{value:?}"),
        expected: expected.into(),
    }
}

impl ReacherConfig {
    /// Checks the ranges of every value that does not depend on the robot.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        let positive: [(&'static str, f32); 3] = [
            ("camera_hfov_deg", self.camera_hfov_deg),
            ("control_hz", self.control_hz),
            ("reward_target_weight", self.reward_target_weight),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(key, v, "must be a finite number > 0"));
            }
        }
        if self.camera_hfov_deg.is_nan() || self.camera_hfov_deg >= 170.0 {
            return Err(invalid(
                "camera_hfov_deg",
                self.camera_hfov_deg,
                "must be below 170",
            ));
        }
        if !(self.reward_torque_weight.is_finite() && self.reward_torque_weight >= 0.0) {
            return Err(invalid(
                "reward_torque_weight",
                self.reward_torque_weight,
                "must be a finite number >= 0",
            ));
        }
        for (key, v, lo, hi) in [
            ("image_width", self.image_width, 8, 1024),
            ("image_height", self.image_height, 8, 1024),
            ("episode_steps", self.episode_steps, 1, 100_000),
            ("physics_substeps", self.physics_substeps, 1, 100),
            (
                "physics_solver_iterations",
                self.physics_solver_iterations,
                1,
                100,
            ),
        ] {
            if v < lo || v > hi {
                return Err(invalid(key, v, &format!("must be in {lo}..={hi}")));
            }
        }
        for (key, v) in [
            ("torque_scale", &self.torque_scale),
            ("torque_limit", &self.torque_limit),
        ] {
            if v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                return Err(invalid(key, v, "every entry must be a finite number > 0"));
            }
        }
        for k in 0..3 {
            let (lo, hi) = (self.safety_box_min_m[k], self.safety_box_max_m[k]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(
                    "safety_box_min_m",
                    self.safety_box_min_m,
                    &format!(
                        "must lie below safety_box_max_m {:?} on every axis",
                        self.safety_box_max_m
                    ),
                ));
            }
            if !(self.target_radii_m[k].is_finite() && self.target_radii_m[k] > 0.0) {
                return Err(invalid(
                    "target_radii_m",
                    self.target_radii_m,
                    "must be > 0",
                ));
            }
        }
        for k in 0..2 {
            let (lo, hi) = (self.target_region_min_m[k], self.target_region_max_m[k]);
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(invalid(
                    "target_region_min_m",
                    self.target_region_min_m,
                    &format!(
                        "must lie below target_region_max_m {:?}",
                        self.target_region_max_m
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Length of the observation vector for `dof` joints.
    pub fn obs_dim(&self, dof: usize) -> usize {
        3 * dof
            + match self.observation {
                Observation::Image => 0,
                Observation::State => 3,
            }
    }
}

/// Errors of building the task.
#[derive(Debug, thiserror::Error)]
pub enum ReacherError {
    /// The robot could not be loaded.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// A value is out of range.
    #[error("reacher: {0}")]
    Invalid(#[from] InvalidValue),
    /// The start configuration could not be solved.
    #[error(
        "reacher: no joint positions put {robot}'s end-effector at the centre of the safety box {centre:?} pointing down (inverse kinematics ended {error_m:.3} m away); set start_positions"
    )]
    Unreachable {
        /// Robot.
        robot: String,
        /// The box centre.
        centre: [f32; 3],
        /// Remaining distance.
        error_m: f32,
    },
}

/// The table: a 1.2 × 1.2 m top at z = 0 in front of the robot.
const TABLE: Table = Table {
    centre: [0.5, 0.0],
    half_extents: [0.6, 0.6],
    height: 0.0,
    tile: 0.1,
    colors: [[0.72, 0.6, 0.45], [0.62, 0.5, 0.37]],
};

fn isometry(p: &Pose) -> Isometry3<f32> {
    Isometry3::from_parts(
        Translation3::new(p.translation.x, p.translation.y, p.translation.z),
        to_nalgebra(p.rotation),
    )
}

/// The reacher environment.
pub struct Reacher {
    cfg: ReacherConfig,
    model: RobotModel,
    world: PhysicsWorld,
    robot: RobotInstance,
    camera_body: RigidBodyHandle,
    camera: Camera,
    safety: SafetyFilter,
    q_start: Vec<f32>,
    target: Vector3<f32>,
    q: Vec<f32>,
    qd: Vec<f32>,
    last_action: Vec<f32>,
    obs: Vec<f32>,
    rgb: Vec<u8>,
    mask: Vec<u8>,
    objects: Vec<Object>,
    robot_shapes: Vec<(ColliderHandle, Shape, Isometry3<f32>, [f32; 3])>,
    t: u32,
    outside: bool,
    box_exits: u32,
    steps_outside: u32,
    limits: LimitCounts,
    last_target_reward: f32,
    /// The last control step's applied torque (the physics steps' last), N·m.
    tau: Vec<f32>,
    /// The last reward's terms: target, torque (weighted).
    reward_terms: [f32; 2],
}

/// A joint within this of a position limit counts as at the limit in the metrics, rad (as
/// the pusher's default `ik_limit_margin_rad`).
const LIMIT_MARGIN_RAD: f32 = 0.05;

impl Reacher {
    /// Builds the task (loads the robot, solves the start configuration).
    pub fn new(cfg: &ReacherConfig) -> Result<Self, ReacherError> {
        cfg.validate()?;
        let model =
            RobotModel::load_or(cfg.urdf.as_deref(), Builtin::Panda, &cfg.end_effector_link)?;
        let n = model.dof();
        for (key, v) in [
            ("torque_scale", &cfg.torque_scale),
            ("torque_limit", &cfg.torque_limit),
        ] {
            if v.len() != n {
                return Err(invalid(key, v, &format!("needs one entry per joint: {n}")).into());
            }
        }
        let camera_index = model
            .link_names
            .iter()
            .position(|l| *l == cfg.camera_link)
            .ok_or_else(|| RobotError::Structure {
                source_name: model.source_name.clone(),
                reason: format!(
                    "camera link {:?} not found (links with a body: {:?})",
                    cfg.camera_link, model.link_names
                ),
            })?;
        if cfg.joint_friction == JointFriction::Identified && n != panda::FRICTION_PHI.len() {
            return Err(invalid(
                "joint_friction",
                "identified",
                &format!(
                    "the identified friction is the Panda's 7 joints; this robot has {n}: use none"
                ),
            )
            .into());
        }
        let (world, robot) = build_world(cfg, &model);
        let q_start = match &cfg.start_positions {
            Some(q) => {
                if q.len() != n {
                    return Err(invalid("start_positions", q, &format!("needs {n} entries")).into());
                }
                for (v, j) in q.iter().zip(&model.joints) {
                    if !(*v >= j.lower && *v <= j.upper) {
                        return Err(invalid(
                            "start_positions",
                            q,
                            &format!("{} must be within [{}, {}]", j.name, j.lower, j.upper),
                        )
                        .into());
                    }
                }
                q.clone()
            }
            None => start_in_box(cfg, &model, &world, &robot)?,
        };
        let camera_body = robot.link_bodies[camera_index];
        let (w, h) = (cfg.image_width as usize, cfg.image_height as usize);
        let mut env = Self {
            camera: Camera::new(w, h, cfg.camera_hfov_deg.to_radians()),
            safety: SafetyFilter {
                joint_damping: match cfg.joint_friction {
                    JointFriction::Identified => panda::viscous_friction()
                        .iter()
                        .map(|&d| f64::from(d))
                        .collect(),
                    JointFriction::None => vec![0.0; n],
                },
                dt: 1.0 / f64::from(cfg.control_hz * cfg.physics_substeps as f32),
                ..SafetyFilter::new(cfg.safety, cfg.safety_box_min_m, cfg.safety_box_max_m)
            },
            obs: vec![0.0; cfg.obs_dim(n)],
            q: vec![0.0; n],
            qd: vec![0.0; n],
            last_action: vec![0.0; n],
            rgb: vec![0; w * h * 3],
            mask: vec![0; w * h],
            objects: Vec::new(),
            robot_shapes: Vec::new(),
            cfg: cfg.clone(),
            model,
            world,
            robot,
            camera_body,
            q_start,
            target: Vector3::zeros(),
            t: 0,
            outside: false,
            box_exits: 0,
            steps_outside: 0,
            limits: LimitCounts::default(),
            last_target_reward: 0.0,
            tau: vec![0.0; n],
            reward_terms: [0.0; 2],
        };
        env.reset(0);
        Ok(env)
    }

    /// The robot model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Joint positions at reset.
    pub fn start_positions(&self) -> &[f32] {
        &self.q_start
    }

    /// Joint positions now.
    pub fn joint_positions(&self) -> &[f32] {
        &self.q
    }

    /// The end-effector position, m.
    pub fn ee_position(&self) -> Vector3<f32> {
        let t = self.robot.ee_pose(&self.world).translation;
        Vector3::new(t.x, t.y, t.z)
    }

    /// The target's centre, m.
    pub fn target_position(&self) -> Vector3<f32> {
        self.target
    }

    /// Puts the target at `xy` on the table and renders again (for probes and tests).
    pub fn place_target(&mut self, xy: [f32; 2]) {
        self.target = Vector3::new(xy[0], xy[1], self.cfg.target_radii_m[2]);
        self.observe();
    }

    /// The last rendered frame, `width × height × 3` bytes, row-major RGB.
    pub fn frame(&self) -> &[u8] {
        &self.rgb
    }

    /// What each pixel of the last frame shows (see [`camera::id`]).
    pub fn mask(&self) -> &[u8] {
        &self.mask
    }

    /// R_target of the last frame (eq. 5).
    pub fn target_reward(&self) -> f32 {
        self.last_target_reward
    }

    /// The safety filter's counters since the env was built.
    pub fn safety_stats(&self) -> SafetyStats {
        self.safety.stats
    }

    fn render(&mut self) {
        // The robot's links as the camera sees them, from rapier's colliders.
        if self.robot_shapes.is_empty() {
            let skip = self.world.bodies[self.camera_body].colliders().to_vec();
            for &b in &self.robot.link_bodies {
                for &c in self.world.bodies[b].colliders() {
                    if skip.contains(&c) {
                        continue;
                    }
                    let shape = self.world.colliders[c].shape();
                    let (s, fix) = if let Some(cu) = shape.as_cuboid() {
                        let h = cu.half_extents;
                        (
                            Shape::Cuboid(Vector3::new(h.x, h.y, h.z)),
                            Isometry3::identity(),
                        )
                    } else if let Some(cy) = shape.as_cylinder() {
                        // Parry's cylinders run along y, the camera's along z.
                        (
                            Shape::Cylinder {
                                radius: cy.radius,
                                half_height: cy.half_height,
                            },
                            Isometry3::from_parts(
                                Translation3::identity(),
                                UnitQuaternion::from_axis_angle(
                                    &Vector3::x_axis(),
                                    -std::f32::consts::FRAC_PI_2,
                                ),
                            ),
                        )
                    } else if let Some(ball) = shape.as_ball() {
                        (
                            Shape::Ellipsoid(Vector3::repeat(ball.radius)),
                            Isometry3::identity(),
                        )
                    } else {
                        continue; // meshes are not drawn
                    };
                    let color = if b == self.robot.link_bodies[0] {
                        [0.3, 0.3, 0.32]
                    } else {
                        [0.88, 0.88, 0.9]
                    };
                    self.robot_shapes.push((c, s, fix, color));
                }
            }
        }
        self.objects.clear();
        for (c, s, fix, color) in &self.robot_shapes {
            self.objects.push(Object {
                shape: *s,
                pose: isometry(self.world.colliders[*c].position()) * fix,
                color: *color,
                id: camera::id::ROBOT,
            });
        }
        self.objects.push(Object {
            shape: Shape::Ellipsoid(Vector3::from(self.cfg.target_radii_m)),
            pose: Isometry3::translation(self.target.x, self.target.y, self.target.z),
            color: [0.8, 0.12, 0.1],
            id: camera::id::TARGET,
        });
        let pose = isometry(self.world.bodies[self.camera_body].position());
        self.camera
            .render(&pose, &TABLE, &self.objects, &mut self.rgb, &mut self.mask);
        self.last_target_reward =
            camera::target_reward(&self.mask, self.camera.width, self.camera.height);
    }

    fn observe(&mut self) {
        self.robot.positions(&self.world, &mut self.q);
        self.robot.velocities(&self.world, &mut self.qd);
        let n = self.q.len();
        self.obs[..n].copy_from_slice(&self.q);
        self.obs[n..2 * n].copy_from_slice(&self.qd);
        self.obs[2 * n..3 * n].copy_from_slice(&self.last_action);
        if self.cfg.observation == Observation::State {
            self.obs[3 * n..].copy_from_slice(self.target.as_slice());
        }
        self.render();
    }

    fn gravity_torques(&self, q: &[f32]) -> Vec<f64> {
        if !self.cfg.gravity_compensation {
            return vec![0.0; q.len()];
        }
        let q64: Vec<f64> = q.iter().map(|&x| f64::from(x)).collect();
        let g = self.world.gravity;
        self.model.dynamics.gravity_torques(
            &q64,
            nalgebra::Vector3::new(f64::from(g.x), f64::from(g.y), f64::from(g.z)),
        )
    }
}

/// A fresh world: table, arm at the origin.
fn build_world(cfg: &ReacherConfig, model: &RobotModel) -> (PhysicsWorld, RobotInstance) {
    let mut world = new_world(
        cfg.control_hz,
        cfg.physics_substeps,
        cfg.physics_solver_iterations,
    );
    world.insert(
        RigidBodyBuilder::fixed().translation(Vector::new(
            TABLE.centre[0],
            TABLE.centre[1],
            TABLE.height - 0.05,
        )),
        ColliderBuilder::cuboid(TABLE.half_extents[0], TABLE.half_extents[1], 0.05),
    );
    let robot = model.insert(&mut world, Pose::IDENTITY);
    if cfg.joint_friction == JointFriction::Identified {
        robot.set_joint_damping(&mut world, &panda::viscous_friction());
    }
    (world, robot)
}

/// Joint positions that put the end-effector at the centre of the safety box, pointing down.
fn start_in_box(
    cfg: &ReacherConfig,
    model: &RobotModel,
    world: &PhysicsWorld,
    robot: &RobotInstance,
) -> Result<Vec<f32>, ReacherError> {
    let c: [f32; 3] =
        std::array::from_fn(|k| 0.5 * (cfg.safety_box_min_m[k] + cfg.safety_box_max_m[k]));
    // The tool's +z (the fingers) to world −z.
    let rotation = Rotation::from_rotation_arc(Vector::Z, -Vector::Z);
    let rotation = if rotation.is_finite() {
        rotation
    } else {
        Rotation::from_axis_angle(Vector::X, std::f32::consts::PI)
    };
    let target = Pose::from_parts(Vector::new(c[0], c[1], c[2]), rotation);
    // Start from an elbow-up pose bent toward the table (the Panda's usual ready pose).
    let mut q0: Vec<f32> = model.joints.iter().map(|j| j.mid()).collect();
    if q0.len() == 7 {
        q0.copy_from_slice(&[0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]);
    }
    start_by_ik(model, world, robot, &q0, &target).map_err(|error_m| ReacherError::Unreachable {
        robot: model.source_name.clone(),
        centre: c,
        error_m,
    })
}

impl Env for Reacher {
    fn scene_into(&self, scene: &mut crate::env::scene::Scene, with_shapes: bool) {
        use crate::env::scene::{self, FrameFill, Primitive};
        let mut frames = FrameFill::new(&mut scene.frames);
        frames.arm(&self.world, &self.robot, &self.model);
        frames.body(&self.world, self.camera_body, "camera");
        frames.end_effector(&self.robot, &self.world);
        let t = [self.target.x, self.target.y, self.target.z];
        frames.push("target", t, [0.0, 0.0, 0.0, 1.0]);
        frames.done();
        scene.shapes.clear();
        if with_shapes {
            let r = self.cfg.target_radii_m;
            let (_, target_shape) = scene::marker_frame(
                "target",
                t,
                Primitive::Box([2.0 * r[0], 2.0 * r[1], 2.0 * r[2]]),
                [0.8, 0.12, 0.1, 1.0],
            );
            let mut names = scene::arm_bodies(&self.robot, &self.model);
            names.push((self.camera_body, "camera".into()));
            scene.shapes = scene::shapes(&self.world, &names, |_| scene::ARM);
            scene.shapes.push(target_shape);
            let (lo, hi) = (self.cfg.safety_box_min_m, self.cfg.safety_box_max_m);
            scene.shapes.push(scene::marker(
                "safety_box",
                std::array::from_fn(|k| 0.5 * (lo[k] + hi[k])),
                Primitive::Box(std::array::from_fn(|k| hi[k] - lo[k])),
                [0.2, 0.5, 1.0, 0.12],
            ));
            scene.shapes.push(scene::marker(
                "table",
                [TABLE.centre[0], TABLE.centre[1], TABLE.height - 0.01],
                Primitive::Box([
                    2.0 * TABLE.half_extents[0],
                    2.0 * TABLE.half_extents[1],
                    0.02,
                ]),
                [0.55, 0.45, 0.35, 1.0],
            ));
        }
        scene::set_joints(
            &mut scene.joints,
            &self.model,
            &self.q,
            |v| v.extend_from_slice(&self.qd),
            Some(&self.tau),
        );
    }

    fn camera(&self) -> Option<(&[u8], u32, u32)> {
        let (w, h) = (self.camera.width as u32, self.camera.height as u32);
        Some((self.rgb.as_slice(), w, h))
    }

    fn reward_terms(&self) -> Vec<(&'static str, f32)> {
        vec![
            ("target", self.reward_terms[0]),
            ("torque", self.reward_terms[1]),
        ]
    }

    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: self.obs.len(),
            action_dim: self.model.dof(),
            frame: match self.cfg.observation {
                Observation::Image => armrl_proto::FrameShape {
                    width: self.camera.width,
                    height: self.camera.height,
                    channels: 3,
                },
                Observation::State => armrl_proto::FrameShape::NONE,
            },
        }
    }

    fn reset(&mut self, seed: u64) -> TimeStep<'_> {
        self.tau.fill(0.0);
        self.reward_terms = [0.0; 2];
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed ^ 0x0072_6561_6368_6572));
        let (lo, hi) = (self.cfg.target_region_min_m, self.cfg.target_region_max_m);
        let x = if lo[0] < hi[0] {
            rng.random_range(lo[0]..hi[0])
        } else {
            lo[0]
        };
        let y = if lo[1] < hi[1] {
            rng.random_range(lo[1]..hi[1])
        } else {
            lo[1]
        };
        self.target = Vector3::new(x, y, self.cfg.target_radii_m[2]);
        let (world, robot) = build_world(&self.cfg, &self.model);
        self.world = world;
        self.robot = robot;
        self.robot_shapes.clear();
        self.robot.set_positions(&mut self.world, &self.q_start);
        self.robot
            .apply_joint_torques(&mut self.world, &self.model, &vec![0.0; self.q.len()]);
        self.last_action.fill(0.0);
        self.t = 0;
        self.outside = false;
        self.box_exits = 0;
        self.steps_outside = 0;
        self.limits = LimitCounts::default();
        self.observe();
        TimeStep {
            step_type: StepType::First,
            reward: 0.0,
            discount: 1.0,
            observation: &self.obs,
        }
    }

    fn step(&mut self, action: &[f32]) -> TimeStep<'_> {
        let n = self.q.len();
        for (l, a) in self.last_action.iter_mut().zip(action) {
            *l = a.clamp(-1.0, 1.0);
        }
        let policy: Vec<f64> = self
            .last_action
            .iter()
            .zip(&self.cfg.torque_scale)
            .map(|(a, k)| f64::from(a * k))
            .collect();
        let limit: Vec<f64> = self
            .cfg
            .torque_limit
            .iter()
            .map(|&l| f64::from(l))
            .collect();
        let mut tau = vec![0.0f32; n];
        for _ in 0..self.cfg.physics_substeps {
            self.robot.positions(&self.world, &mut self.q);
            self.robot.velocities(&self.world, &mut self.qd);
            let g = self.gravity_torques(&self.q);
            let u = self
                .safety
                .filter(&self.model, &self.q, &self.qd, &policy, &g, &limit);
            for i in 0..n {
                tau[i] = (g[i] + u[i]).clamp(-limit[i], limit[i]) as f32;
            }
            self.robot
                .apply_joint_torques(&mut self.world, &self.model, &tau);
            self.world.step();
            let x = self.ee_position();
            let outside = self.safety.outside([x.x, x.y, x.z]);
            if outside && !self.outside {
                self.box_exits += 1;
            }
            self.outside = outside;
        }
        if self.outside {
            self.steps_outside += 1;
        }
        self.t += 1;
        self.observe();
        self.limits.count(&self.model, &self.q, LIMIT_MARGIN_RAD);
        let r_torque: f32 = policy.iter().map(|t| (t * t) as f32).sum();
        self.reward_terms = [
            self.cfg.reward_target_weight * self.last_target_reward,
            -self.cfg.reward_torque_weight * r_torque,
        ];
        let reward = self.reward_terms[0] + self.reward_terms[1];
        self.tau = tau;
        TimeStep {
            step_type: if self.t >= self.cfg.episode_steps {
                StepType::Last
            } else {
                StepType::Mid
            },
            reward,
            discount: 1.0,
            observation: &self.obs,
        }
    }

    fn metrics(&self) -> EpisodeMetrics {
        EpisodeMetrics {
            task_distance_m: (self.ee_position() - self.target).norm(),
            joint_limit_steps: self.limits.joint_limit_steps,
            joint_limit_steps_per_joint: self.limits.per_joint,
            near_singular_steps: self.limits.near_singular_steps,
            steps: self.t,
            box_exits: self.box_exits,
        }
    }

    fn joints(&self) -> &[crate::robot::JointInfo] {
        &self.model.joints
    }

    fn control_dt_s(&self) -> f32 {
        1.0 / self.cfg.control_hz
    }

    fn image(&self) -> Option<&[u8]> {
        (self.cfg.observation == Observation::Image).then_some(self.rgb.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reachers_scene_has_every_link_the_camera_the_end_effector_and_the_target() {
        let mut env = Reacher::new(&state_cfg()).unwrap();
        env.reset(3);
        let s = env.scene();
        let names: Vec<&str> = s.frames.iter().map(|f| f.name.as_str()).collect();
        for name in env.model.link_names.iter().map(String::as_str) {
            assert!(names.contains(&name), "frame {name} in {names:?}");
        }
        for name in ["camera", "end_effector", "target"] {
            assert!(names.contains(&name), "frame {name} in {names:?}");
        }
        let t = env.target_position();
        let target = s.frames.iter().find(|f| f.name == "target").unwrap();
        assert_eq!(target.position, [t.x, t.y, t.z]);
        assert!(
            s.shapes
                .iter()
                .any(|s| s.id == "target" && s.frame == "target")
        );
        let x = env.ee_position();
        let ee = s.frames.iter().find(|f| f.name == "end_effector").unwrap();
        assert_eq!(ee.position, [x.x, x.y, x.z]);
        assert_eq!(s.joints.effort.as_ref().map(Vec::len), Some(7));
    }

    fn state_cfg() -> ReacherConfig {
        ReacherConfig {
            observation: Observation::State,
            ..Default::default()
        }
    }

    #[test]
    fn the_start_puts_the_end_effector_in_the_middle_of_the_box_looking_down() {
        let env = Reacher::new(&state_cfg()).unwrap();
        let x = env.ee_position();
        assert!((x - Vector3::new(0.6, 0.0, 0.45)).norm() < 0.005, "{x}");
        assert_eq!(env.spec().obs_dim, 24);
        assert_eq!(env.spec().action_dim, 7);
    }

    #[test]
    fn with_a_zero_policy_the_arm_holds_still_for_ten_seconds() {
        let mut env = Reacher::new(&state_cfg()).unwrap();
        env.reset(1);
        let q0 = env.start_positions().to_vec();
        for _ in 0..250 {
            env.step(&[0.0; 7]);
        }
        let drift = env
            .joint_positions()
            .iter()
            .zip(&q0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(drift < 5e-4, "drifted {drift} rad");
        assert_eq!(env.metrics().box_exits, 0);
    }

    #[test]
    fn a_target_below_the_camera_scores_and_one_out_of_view_does_not() {
        let mut env = Reacher::new(&state_cfg()).unwrap();
        env.reset(0);
        let x = env.ee_position();
        env.place_target([x.x, x.y]);
        let below = env.target_reward();
        env.place_target([x.x + 0.15, x.y + 0.15]);
        let aside = env.target_reward();
        env.place_target([x.x - 2.0, x.y]);
        let away = env.target_reward();
        assert!(below > aside && aside >= 0.0, "{below} {aside}");
        assert!(below > 0.0);
        assert_eq!(away, 0.0);
    }

    #[test]
    fn same_seed_same_episode_bit_for_bit() {
        let run = |seed| {
            let mut env = Reacher::new(&ReacherConfig::default()).unwrap();
            env.reset(seed);
            let mut out: Vec<u32> = Vec::new();
            for t in 0..20 {
                let a: Vec<f32> = (0..7)
                    .map(|i| (((t * 5 + i * 3) % 7) as f32 / 3.0) - 1.0)
                    .collect();
                let ts = env.step(&a);
                out.extend(ts.observation.iter().map(|x| x.to_bits()));
                out.push(ts.reward.to_bits());
            }
            out.extend(env.frame().iter().map(|&b| u32::from(b)));
            out
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    /// Random policies for `episodes`: (box exits, steps outside).
    fn random_episodes(safety: SafetyMode, episodes: u64) -> (u32, u32) {
        let cfg = ReacherConfig {
            observation: Observation::State,
            safety,
            ..Default::default()
        };
        let mut env = Reacher::new(&cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut exits, mut outside) = (0, 0);
        for ep in 0..episodes {
            env.reset(ep);
            loop {
                let a: Vec<f32> = (0..7).map(|_| rng.random_range(-1.0..=1.0)).collect();
                if env.step(&a).step_type == StepType::Last {
                    break;
                }
            }
            exits += env.metrics().box_exits;
            outside += env.steps_outside;
        }
        let stats = env.safety_stats();
        if safety == SafetyMode::Qp {
            assert_eq!(stats.qp_failures, 0, "{stats:?}");
        }
        (exits, outside)
    }

    #[test]
    fn under_the_qp_safety_filter_random_policies_never_leave_the_box() {
        let (exits, _) = random_episodes(SafetyMode::Qp, 3);
        assert_eq!(exits, 0);
        // Without a filter, the same random torques leave it.
        let (exits, _) = random_episodes(SafetyMode::None, 3);
        assert!(exits > 0);
    }

    #[test]
    fn the_identified_friction_stops_a_spinning_wrist() {
        let mut env = Reacher::new(&state_cfg()).unwrap();
        env.reset(0);
        {
            let (mb, _) = env
                .world
                .multibody_joints
                .get_mut(env.robot.joints[0])
                .unwrap();
            mb.generalized_velocity_mut()[6] = -1.0;
        }
        env.step(&[0.0; 7]);
        // Time constant I/D ≈ 10 ms on the last joint: gone within one 40 ms step.
        assert!(env.qd[6].abs() < 0.05, "{:?}", env.qd);
    }

    #[test]
    fn bad_values_are_named() {
        let e = Reacher::new(&ReacherConfig {
            torque_scale: vec![1.0; 6],
            ..Default::default()
        })
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("torque_scale") && e.contains('7'), "{e}");
        let e = Reacher::new(&ReacherConfig {
            safety_box_min_m: [0.8, -0.1, 0.25],
            ..Default::default()
        })
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("safety_box_min_m"), "{e}");
        let e = Reacher::new(&ReacherConfig {
            camera_link: "eye".into(),
            ..Default::default()
        })
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("\"eye\"") && e.contains("camera"), "{e}");
    }
}
