//! The pusher task of seed 001: a 6-DoF arm with a thin stick pushes a cube on a table from a
//! random start to a fixed goal.
//!
//! Scene: the table top is the plane z = 0, 100 m square ([`TABLE_HALF_SIDE_M`]: no push
//! sends the object over an edge), the arm's base stands on it at `base_xyz_m`, the
//! object starts uniformly in radius r ∈ [0, `object_start_radius_m`] and angle θ ∈ [0, 2π)
//! around the origin, the goal is fixed at `goal_xy_m`. Reward (eq. 17), with distances in
//! centimetres so that the paper's decay d = 0.01 keeps its meaning:
//! r = c (exp(−d ‖x_obj − x_ee‖²) − 1) + c (exp(−d ‖x_goal − x_obj‖²) − 1).

use crate::control::qp_ik::QpIk;
use crate::control::{Controller, EePosition, EeVelocity, JointPosition, JointVelocity};
use crate::env::world::{new_world, start_by_ik};
use crate::env::{Env, EpisodeMetrics, InvalidValue, LimitCounts, StepType, TimeStep, mix_seed};
use crate::robot::{RobotError, RobotInstance, RobotModel};
use armrl_proto::EnvSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The object to push.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    /// A cube of `cube_side_m`.
    Cube,
    /// A sphere of `sphere_radius_m`, with emulated rolling resistance.
    Sphere,
}

/// How actions drive the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlMode {
    /// Target joint velocities through rapier's joint motors.
    JointVelocity,
    /// Target joint positions through rapier's joint motors as PD controllers.
    JointPosition,
    /// Target end-effector twist, mapped to joint velocities by damped least squares.
    EeVelocity,
    /// Target end-effector position and orientation (quaternion), through a proportional
    /// controller to a twist, then as `ee_velocity`.
    EePosition,
}

impl ControlMode {
    /// Is the action an end-effector command?
    pub fn is_end_effector(self) -> bool {
        matches!(self, ControlMode::EeVelocity | ControlMode::EePosition)
    }
}

/// How end-effector commands become joint velocities.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IkMethod {
    /// The paper's damped least squares, normalised to the largest joint speed (eqs. 9–11).
    Dls,
    /// A QP (clarabel) that tracks the twist within joint position and velocity limits.
    Qp,
}

/// The arm's configuration at reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartConfig {
    /// Every joint at the middle of its range.
    Far,
    /// The end-effector `near_height_m` above the origin, pointing down.
    Near,
}

/// Observation features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Features {
    /// Object position (3), joint positions normalised to [-1, 1], their sines and cosines.
    Simple,
    /// Simple, plus the end-effector position (3), its rotation (roll, pitch, yaw), and the
    /// sines and cosines of its position (3 + 3): what the paper's end-effector modes need.
    Full,
}

/// The pusher task's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PusherConfig {
    /// URDF of the arm; relative paths are resolved against the experiment file; `null`
    /// means the built-in UR5-class arm with a stick (default: `null`).
    pub urdf: Option<PathBuf>,
    /// Link whose origin is the end-effector point (default: `"stick"`, the stick's tip).
    pub end_effector_link: String,
    /// Object (default: `cube`).
    pub object: ObjectKind,
    /// Control mode (default: `joint_velocity`).
    pub control: ControlMode,
    /// Start configuration (default: `near`).
    pub start: StartConfig,
    /// Observation features (default: `simple`).
    pub features: Features,
    /// Control steps per episode (default: `300`).
    pub episode_steps: u32,
    /// Control frequency, Hz (default: `50.0`).
    pub control_hz: f32,
    /// Physics steps (collision detection and solve) per control step (default: `1`).
    pub physics_substeps: u32,
    /// Solver substeps of each physics step, rapier's `num_solver_iterations` (default: `2`).
    /// Each one re-assembles the arm's mass matrix, the dominant cost of a step.
    pub physics_solver_iterations: u32,
    /// Constraint (PGS) iterations inside each solver substep, rapier's
    /// `num_internal_pgs_iterations` (default: `8`): cheap, and what keeps the stick from
    /// sinking into the object. With the defaults a scripted 7 cm push ends within 1 mm of
    /// a 20 × 8-substep reference with under 0.5 mm of penetration (`armrl bench env`).
    pub physics_pgs_iterations: u32,
    /// Position of the arm's base on the table, m (default: `[-0.45, 0.0, 0.0]`).
    pub base_xyz_m: [f32; 3],
    /// Goal of the object's centre on the table, m (default: `[0.0, 0.15]`).
    pub goal_xy_m: [f32; 2],
    /// Radius of the object's start circle around the origin, m (default: `0.075`).
    pub object_start_radius_m: f32,
    /// Side of the cube, m (default: `0.04`).
    pub cube_side_m: f32,
    /// Radius of the sphere, m (default: `0.02`).
    pub sphere_radius_m: f32,
    /// Rolling resistance coefficient of the sphere on the table (default: `0.1`, the
    /// paper's rotational friction). Rapier has no rolling friction; see
    /// [`rolling_resistance_torque`] for the model.
    pub rolling_friction: f32,
    /// Sliding friction of object and table (default: `1.0`).
    pub friction: f32,
    /// Height of the end-effector above the origin in the near start, m (default: `0.06`).
    pub near_height_m: f32,
    /// Reward scale c of eq. 17 (default: `1.0`).
    pub reward_scale_c: f32,
    /// Reward decay d of eq. 17, per cm² (default: `0.01`).
    pub reward_decay_d_per_cm2: f32,
    /// Joint speed at action ±1 in `joint_velocity` control, and the fastest the PD
    /// reference moves toward its target in `joint_position` control, rad/s; capped by the
    /// URDF velocity limits (default: `1.0`).
    pub max_joint_speed_rad_s: f32,
    /// Stiffness of the joint position motors, 1/s² (default: `400.0`).
    pub joint_stiffness: f32,
    /// Damping of the joint position motors, 1/s (default: `40.0`).
    pub joint_damping: f32,
    /// End-effector speed at action ±1, m/s (default: `0.2`).
    pub ee_max_linear_m_s: f32,
    /// End-effector angular speed at action ±1, rad/s (default: `1.0`).
    pub ee_max_angular_rad_s: f32,
    /// Lower corner of the end-effector target box of `ee_position` control, m
    /// (default: `[-0.15, -0.15, 0.005]`).
    pub ee_workspace_min_m: [f32; 3],
    /// Upper corner of that box, m (default: `[0.15, 0.3, 0.25]`).
    pub ee_workspace_max_m: [f32; 3],
    /// Inverse kinematics of the end-effector modes (default: `dls`).
    pub ik: IkMethod,
    /// Distance the `qp` inverse kinematics keeps from each joint limit, rad; also the
    /// distance at which a joint counts as at its limit in the metrics (default: `0.05`).
    pub ik_limit_margin_rad: f32,
    /// Damping λ of the least-squares inverse Jacobian (default: `0.01`, the paper's).
    pub dls_lambda: f32,
    /// Add eq. 18's penalty on large inverse-Jacobian joint velocities in end-effector
    /// modes (default: `true`).
    pub singularity_penalty: bool,
    /// Gain of the joint velocity motors, 1/s (default: `50000.0`: stiff tracking, so a
    /// joint commanded to rest drifts less than 0.02 rad in 2 s under gravity; the effort
    /// limits still cap the torque).
    pub motor_gain_per_s: f32,
}

impl Default for PusherConfig {
    fn default() -> Self {
        Self {
            urdf: None,
            end_effector_link: "stick".into(),
            object: ObjectKind::Cube,
            control: ControlMode::JointVelocity,
            start: StartConfig::Near,
            features: Features::Simple,
            episode_steps: 300,
            control_hz: 50.0,
            physics_substeps: 1,
            physics_solver_iterations: 2,
            physics_pgs_iterations: 8,
            base_xyz_m: [-0.45, 0.0, 0.0],
            goal_xy_m: [0.0, 0.15],
            object_start_radius_m: 0.075,
            cube_side_m: 0.04,
            sphere_radius_m: 0.02,
            rolling_friction: 0.1,
            friction: 1.0,
            near_height_m: 0.06,
            reward_scale_c: 1.0,
            reward_decay_d_per_cm2: 0.01,
            max_joint_speed_rad_s: 1.0,
            motor_gain_per_s: 50000.0,
            joint_stiffness: 400.0,
            joint_damping: 40.0,
            ee_max_linear_m_s: 0.2,
            ee_max_angular_rad_s: 1.0,
            dls_lambda: 0.01,
            ik: IkMethod::Dls,
            ik_limit_margin_rad: 0.05,
            singularity_penalty: true,
            ee_workspace_min_m: [-0.15, -0.15, 0.005],
            ee_workspace_max_m: [0.15, 0.3, 0.25],
        }
    }
}

impl PusherConfig {
    /// Checks the ranges of every numeric field.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        let positive: [(&'static str, f32); 14] = [
            ("ik_limit_margin_rad", self.ik_limit_margin_rad),
            ("joint_stiffness", self.joint_stiffness),
            ("joint_damping", self.joint_damping),
            ("ee_max_linear_m_s", self.ee_max_linear_m_s),
            ("ee_max_angular_rad_s", self.ee_max_angular_rad_s),
            ("dls_lambda", self.dls_lambda),
            ("control_hz", self.control_hz),
            ("cube_side_m", self.cube_side_m),
            ("sphere_radius_m", self.sphere_radius_m),
            ("friction", self.friction),
            ("reward_scale_c", self.reward_scale_c),
            ("reward_decay_d_per_cm2", self.reward_decay_d_per_cm2),
            ("max_joint_speed_rad_s", self.max_joint_speed_rad_s),
            ("motor_gain_per_s", self.motor_gain_per_s),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(InvalidValue {
                    key,
                    value: value.to_string(),
                    expected: "must be a finite number > 0".into(),
                });
            }
        }
        let counts: [(&'static str, u32, u32); 4] = [
            ("episode_steps", self.episode_steps, 100_000),
            ("physics_substeps", self.physics_substeps, 100),
            (
                "physics_solver_iterations",
                self.physics_solver_iterations,
                100,
            ),
            ("physics_pgs_iterations", self.physics_pgs_iterations, 100),
        ];
        for (key, value, max) in counts {
            if value == 0 || value > max {
                return Err(InvalidValue {
                    key,
                    value: value.to_string(),
                    expected: format!("must be in 1..={max}"),
                });
            }
        }
        if !(self.object_start_radius_m >= 0.0 && self.object_start_radius_m < 0.5) {
            return Err(InvalidValue {
                key: "object_start_radius_m",
                value: self.object_start_radius_m.to_string(),
                expected: "must be in [0, 0.5)".into(),
            });
        }
        for i in 0..3 {
            let (lo, hi) = (self.ee_workspace_min_m[i], self.ee_workspace_max_m[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(InvalidValue {
                    key: "ee_workspace_max_m",
                    value: format!("{:?}", self.ee_workspace_max_m),
                    expected: format!(
                        "must exceed ee_workspace_min_m {:?} in every coordinate",
                        self.ee_workspace_min_m
                    ),
                });
            }
        }
        if !(self.rolling_friction >= 0.0 && self.rolling_friction.is_finite()) {
            return Err(InvalidValue {
                key: "rolling_friction",
                value: self.rolling_friction.to_string(),
                expected: "must be a finite number >= 0".into(),
            });
        }
        if !(self.near_height_m > 0.0 && self.near_height_m < 0.5) {
            return Err(InvalidValue {
                key: "near_height_m",
                value: self.near_height_m.to_string(),
                expected: "must be in (0, 0.5)".into(),
            });
        }
        Ok(())
    }

    /// Height of the object's centre when it rests on the table, m.
    pub fn object_rest_height_m(&self) -> f32 {
        match self.object {
            ObjectKind::Cube => 0.5 * self.cube_side_m,
            ObjectKind::Sphere => self.sphere_radius_m,
        }
    }

    /// Length of the observation vector for `dof` joints.
    pub fn obs_dim(&self, dof: usize) -> usize {
        match self.features {
            Features::Simple => 3 + 3 * dof,
            Features::Full => 3 + 3 * dof + 12,
        }
    }

    /// A warning for a combination the paper found not to learn, if any.
    pub fn warning(&self) -> Option<String> {
        (self.control.is_end_effector() && self.features == Features::Simple).then(|| {
            "env.pusher: end-effector control with `features: simple` did not learn in the paper (seed 001, III-F); consider `features: full`".to_string()
        })
    }
}

/// Errors of building the task.
#[derive(Debug, thiserror::Error)]
pub enum PusherError {
    /// The robot could not be loaded.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// A value is out of range.
    #[error("pusher: {0}")]
    Invalid(#[from] InvalidValue),
    /// The near start could not be reached.
    #[error(
        "pusher: the near start ({near_height_m} m above the origin) is out of reach of {robot}: inverse kinematics ended {error_m:.3} m away"
    )]
    Unreachable {
        /// Height asked.
        near_height_m: f32,
        /// Robot.
        robot: String,
        /// Remaining distance.
        error_m: f32,
    },
}

/// The pusher environment.
pub struct Pusher {
    cfg: PusherConfig,
    model: RobotModel,
    world: PhysicsWorld,
    robot: RobotInstance,
    object: RigidBodyHandle,
    controller: Controller,
    q_start: Vec<f32>,
    t: u32,
    obs: Vec<f32>,
    q: Vec<f32>,
    limits: LimitCounts,
    /// The last reward's terms (see `reward_terms_now`).
    terms: [f32; 3],
    /// Physics faults over this environment's life (see [`Pusher::physics_fault`]).
    faults: u64,
    /// Scratch for the joint velocities the fault check reads.
    qd: Vec<f32>,
}

/// An object moving faster than this is a fault of the physics, not a push: the stick's tip
/// moves at most about 2.5 m/s, and a contact without restitution cannot send the object off
/// faster than what hits it. Seen (issue 31): cubes fired 24–127 m across the table, at
/// about 20–50 m/s, by the contact resolution of one step.
pub const MAX_OBJECT_SPEED_M_S: f32 = 10.0;
/// A joint this far past one of its limits is a runaway of the physics: the limit
/// constraint holds a sound joint within a few hundredths of a radian of it.
const JOINT_RUNAWAY_RAD: f32 = 0.5;

pub use crate::env::NEAR_SINGULAR_SIGMA;

impl Pusher {
    /// Builds the task (loads the robot, solves the start configuration).
    pub fn new(cfg: &PusherConfig) -> Result<Self, PusherError> {
        cfg.validate()?;
        let model = RobotModel::load(cfg.urdf.as_deref(), &cfg.end_effector_link)?;
        let controller = match cfg.control {
            ControlMode::JointVelocity => Controller::JointVelocity(JointVelocity::new(
                &model,
                cfg.max_joint_speed_rad_s,
                cfg.motor_gain_per_s,
            )),
            ControlMode::JointPosition => Controller::JointPosition(JointPosition::new(
                &model,
                cfg.joint_stiffness,
                cfg.joint_damping,
                cfg.max_joint_speed_rad_s,
                1.0 / cfg.control_hz,
            )),
            ControlMode::EeVelocity => Controller::EeVelocity(ee_velocity(cfg, &model)),
            ControlMode::EePosition => Controller::EePosition(EePosition {
                workspace_min_m: cfg.ee_workspace_min_m,
                workspace_max_m: cfg.ee_workspace_max_m,
                dt_s: 1.0 / cfg.control_hz,
                inner: ee_velocity(cfg, &model),
            }),
        };
        // The goal must lie within the arm's reach from its base (the sum of its link
        // offsets bounds it).
        let reach: f32 = model
            .chain
            .joints
            .iter()
            .map(|j| j.origin.translation.vector.norm())
            .sum();
        let [bx, by, bz] = cfg.base_xyz_m;
        let goal = Vector::new(
            cfg.goal_xy_m[0],
            cfg.goal_xy_m[1],
            cfg.object_rest_height_m(),
        );
        let goal_distance = (goal - Vector::new(bx, by, bz)).length();
        if goal_distance > reach {
            return Err(PusherError::Invalid(InvalidValue {
                key: "goal_xy_m",
                value: format!("{:?}", cfg.goal_xy_m),
                expected: format!(
                    "is {goal_distance:.2} m from the arm's base, beyond its reach of {reach:.2} m"
                ),
            }));
        }
        let far: Vec<f32> = model.joints.iter().map(|j| j.mid()).collect();
        let (world, robot, object) = build_world(cfg, &model, [0.0, 0.0]);
        let q_start = match cfg.start {
            StartConfig::Far => far,
            StartConfig::Near => near_start(cfg, &model, &world, &robot, &far)?,
        };
        let dof = model.dof();
        let mut env = Self {
            obs: vec![0.0; cfg.obs_dim(dof)],
            q: vec![0.0; dof],
            cfg: cfg.clone(),
            model,
            world,
            robot,
            object,
            controller,
            q_start,
            t: 0,
            limits: LimitCounts::default(),
            terms: [0.0; 3],
            faults: 0,
            qd: vec![0.0; dof],
        };
        env.reset(0);
        Ok(env)
    }

    /// The task's configuration.
    pub fn config(&self) -> &PusherConfig {
        &self.cfg
    }

    /// The end-effector's pose (the stick tip; the stick along the pose's +y).
    pub fn ee_pose(&self) -> Pose {
        self.robot.ee_pose(&self.world)
    }

    /// The robot model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The arm's joint positions at reset.
    pub fn start_positions(&self) -> &[f32] {
        &self.q_start
    }

    /// The rapier world (for inspection and rendering).
    pub fn world(&self) -> &PhysicsWorld {
        &self.world
    }

    /// The end-effector position, m.
    pub fn ee_position(&self) -> Vector {
        self.robot.ee_pose(&self.world).translation
    }

    /// The object's centre, m.
    pub fn object_position(&self) -> Vector {
        self.world.bodies[self.object].translation()
    }

    /// The arm's joint positions after the last reset or step, rad.
    pub fn joint_positions(&self) -> &[f32] {
        &self.q
    }

    /// Puts the object, at rest, at `xy` on the table (for scripted probes of the physics).
    pub fn place_object(&mut self, xy: [f32; 2]) {
        let h = self.cfg.object_rest_height_m();
        let body = &mut self.world.bodies[self.object];
        body.set_translation(Vector::new(xy[0], xy[1], h), true);
        body.set_rotation(Rotation::IDENTITY, true);
        body.set_linvel(Vector::ZERO, true);
        body.set_angvel(Vector::ZERO, true);
    }

    /// The deepest overlap of the object with anything else (table or arm) right now, m,
    /// computed exactly from the shapes' poses (0 when nothing overlaps). Soft or stale
    /// contacts show here as millimetres of penetration.
    pub fn object_penetration_m(&self) -> f32 {
        let body = &self.world.bodies[self.object];
        let Some(&handle) = body.colliders().first() else {
            return 0.0;
        };
        let object = &self.world.colliders[handle];
        let mut deepest = 0.0f32;
        for (h, other) in self.world.colliders.iter() {
            if h == handle {
                continue;
            }
            if let Ok(Some(c)) = rapier3d::parry::query::contact(
                object.position(),
                object.shape(),
                other.position(),
                other.shape(),
                0.0,
            ) {
                deepest = deepest.max(-c.dist);
            }
        }
        deepest
    }

    /// The goal, m (at the object's resting height).
    pub fn goal_position(&self) -> Vector {
        Vector::new(
            self.cfg.goal_xy_m[0],
            self.cfg.goal_xy_m[1],
            self.cfg.object_rest_height_m(),
        )
    }

    /// The reward's terms: eq. 17 for reaching (object to end-effector) and for the goal
    /// (goal to object), and eq. 18's singularity penalty (0 when off).
    fn reward_terms_now(&self) -> [f32; 3] {
        let (c, d) = (self.cfg.reward_scale_c, self.cfg.reward_decay_d_per_cm2);
        let term = |a: Vector, b: Vector| {
            let dist_cm = (a - b).length() * 100.0;
            c * ((-d * dist_cm * dist_cm).exp() - 1.0)
        };
        let x = self.object_position();
        // Eq. 18: r_singularity = c (exp(−E[θ̇²]) − 1) over the joint velocities the inverse
        // Jacobian asked for, before normalisation.
        let singularity = match self.controller.raw_joint_speed_mean_square() {
            Some(ms) if self.cfg.singularity_penalty => c * ((-ms).exp() - 1.0),
            _ => 0.0,
        };
        [
            term(x, self.ee_position()),
            term(self.goal_position(), x),
            singularity,
        ]
    }

    fn observe(&mut self) {
        self.robot.positions(&self.world, &mut self.q);
        self.observe_from_q();
    }

    /// The observation from the joint positions already read into `q`.
    fn observe_from_q(&mut self) {
        let x = self.object_position();
        let n = self.q.len();
        let o = &mut self.obs;
        o[..3].copy_from_slice(&[x.x, x.y, x.z]);
        for (i, (q, j)) in self.q.iter().zip(&self.model.joints).enumerate() {
            o[3 + i] = j.normalise(*q);
            o[3 + n + i] = q.sin();
            o[3 + 2 * n + i] = q.cos();
        }
        if self.cfg.features == Features::Full {
            let ee = self.robot.ee_pose(&self.world);
            let p = ee.translation;
            let (roll, pitch, yaw) = {
                let r = ee.rotation;
                crate::robot::to_nalgebra(r).euler_angles()
            };
            let k = 3 + 3 * n;
            o[k..k + 12].copy_from_slice(&[
                p.x,
                p.y,
                p.z,
                roll,
                pitch,
                yaw,
                p.x.sin(),
                p.y.sin(),
                p.z.sin(),
                p.x.cos(),
                p.y.cos(),
                p.z.cos(),
            ]);
        }
    }
}

/// The velocity stage of both end-effector modes.
fn ee_velocity(cfg: &PusherConfig, model: &RobotModel) -> EeVelocity {
    let c = EeVelocity::new(
        model,
        cfg.ee_max_linear_m_s,
        cfg.ee_max_angular_rad_s,
        cfg.dls_lambda,
        cfg.max_joint_speed_rad_s,
        cfg.motor_gain_per_s,
    );
    match cfg.ik {
        IkMethod::Dls => c,
        IkMethod::Qp => c.with_qp(QpIk::new(1.0 / cfg.control_hz, cfg.ik_limit_margin_rad)),
    }
}

/// Half the side of the square table, m. Wide enough that no push sends the object over an
/// edge: the stick reaches about 1.1 m from the base and moves at most about 2.5 m/s (joint
/// speeds of 1 rad/s), and fired at 2.5 m/s from 1.2 m beside the base a cube slides
/// 0.31 m on, a sphere rolls 0.55 m (`no_push_sends_the_object_off_the_table`). Contacts
/// fling it further: an arm swung into a joint limit against the cube sent it up to 4.8 m
/// from the goal in training (0.1 % of the episodes of a 20M-step run end beyond 1 m), too
/// near the edge of the 10 m table of the seed study's first runs: the table is 100 m
/// across. Near the arm it is the same plane z = 0.
/// The table was 2 m across until issue 31: a cube swept off it fell, with no floor below,
/// 100–150 m in the rest of its episode (0.1–0.3 % of training episodes), and every fall
/// inflated the observation normaliser's σ of the object's height a hundredfold (0.01 to
/// 1–1.6 m) and of its y position up to 4× — in one batch, for every state the policy had
/// learnt, which collapsed runs where it happened (training episodes from 2 to 17 cm).
pub const TABLE_HALF_SIDE_M: f32 = 50.0;

/// A fresh world: table, arm at rest in its zero configuration, object at `object_xy`.
fn build_world(
    cfg: &PusherConfig,
    model: &RobotModel,
    object_xy: [f32; 2],
) -> (PhysicsWorld, RobotInstance, RigidBodyHandle) {
    let mut world = new_world(
        cfg.control_hz,
        cfg.physics_substeps,
        cfg.physics_solver_iterations,
    );
    world.integration_parameters.num_internal_pgs_iterations = cfg.physics_pgs_iterations as usize;
    // Rapier reuses a contact pair's points until the pair has moved 5 cm (at its default
    // length unit of 1 m): more than the cube's side. Stale points let the stick sink into
    // the object, so every pair is updated every step.
    world.integration_parameters.contact_recycling = false;
    // The table: a slab whose top is z = 0.
    world.insert(
        RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.05)),
        ColliderBuilder::cuboid(TABLE_HALF_SIDE_M, TABLE_HALF_SIDE_M, 0.05).friction(cfg.friction),
    );
    let [bx, by, bz] = cfg.base_xyz_m;
    let robot = model.insert(&mut world, Pose::from_translation(Vector::new(bx, by, bz)));
    let h = cfg.object_rest_height_m();
    let shape = match cfg.object {
        ObjectKind::Cube => ColliderBuilder::cuboid(h, h, h),
        ObjectKind::Sphere => ColliderBuilder::ball(h),
    };
    let (object, _) = world.insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(object_xy[0], object_xy[1], h)),
        shape.friction(cfg.friction).density(1000.0),
    );
    (world, robot, object)
}

/// Rolling resistance, which rapier lacks, as a torque on a sphere resting on the table:
/// the contact resists rolling (and spinning) with a moment of magnitude μ_r · N · r, where
/// N = m g on the flat table, opposing the angular velocity ω — a Coulomb-like resistance, so
/// a rolling sphere decelerates at a constant rate and comes to rest, as with MuJoCo's
/// rolling friction. The torque is capped so that one physics step can at most stop the
/// rotation, never reverse it. Zero when the sphere is off the table (more than 1 mm above).
#[allow(clippy::too_many_arguments)] // the formula's quantities, each named
pub fn rolling_resistance_torque(
    mu_r: f32,
    mass: f32,
    inertia: f32,
    radius: f32,
    height: f32,
    omega: Vector,
    gravity: f32,
    dt: f32,
) -> Vector {
    let w = omega.length();
    if mu_r <= 0.0 || w < 1e-9 || height > radius + 1e-3 {
        return Vector::ZERO;
    }
    let coulomb = mu_r * mass * gravity * radius;
    let stop = inertia * w / dt;
    -omega / w * coulomb.min(stop)
}

impl Pusher {
    /// Physics faults so far: steps after which the simulated state could not be a physical
    /// one (a non-finite value, an object far faster than anything in the scene can drive
    /// it) or in which the physics step panicked. Each ends its episode at that
    /// step (see [`Env::step`] for `Pusher`).
    pub fn physics_faults(&self) -> u64 {
        self.faults
    }

    /// What is unphysical about the state after a step, if anything. Reads the joint
    /// positions into `q`.
    fn physics_fault(&mut self) -> Option<String> {
        let body = &self.world.bodies[self.object];
        let (x, v) = (body.translation(), body.linvel());
        if !(x.is_finite() && v.is_finite()) {
            return Some(format!(
                "the object's state is not finite (at {x:?}, velocity {v:?})"
            ));
        }
        if v.length() > MAX_OBJECT_SPEED_M_S {
            return Some(format!(
                "the object moves at {:.1} m/s (more than {MAX_OBJECT_SPEED_M_S} m/s; at {x:?})",
                v.length()
            ));
        }
        self.robot.positions(&self.world, &mut self.q);
        self.robot.velocities(&self.world, &mut self.qd);
        for ((j, q), qd) in self.model.joints.iter().zip(&self.q).zip(&self.qd) {
            // Not its speed: from the far start, the stick striking the table spins the
            // light last joint at 30–60 rad/s (10–20 × its limit) in over 1 % of the
            // early episodes (a contact artefact, counted by no one yet); cutting those
            // episodes would change the task.
            if !(q.is_finite() && qd.is_finite()) {
                return Some(format!("{} is not finite ({q} rad, {qd} rad/s)", j.name));
            }
            // Its position far past a limit the physics holds it to is a runaway (seen: a
            // base at −1.3 × 10²¹ rad when its speed went non-finite; the steps on the way
            // there were observed and sent, most likely what stopped a far-start learner
            // on a non-finite loss).
            if *q < j.lower - JOINT_RUNAWAY_RAD || *q > j.upper + JOINT_RUNAWAY_RAD {
                return Some(format!(
                    "{} is at {q:.3e} rad, past its limits [{}, {}] by more than {JOINT_RUNAWAY_RAD} rad",
                    j.name, j.lower, j.upper
                ));
            }
        }
        None
    }

    /// Applies the emulated rolling resistance for the next physics step (sphere only).
    fn apply_rolling_resistance(&mut self) {
        if self.cfg.object != ObjectKind::Sphere {
            return;
        }
        let r = self.cfg.sphere_radius_m;
        let dt = self.world.integration_parameters.dt;
        let g = -self.world.gravity.z;
        let body = &mut self.world.bodies[self.object];
        let mass = body.mass();
        // Solid sphere: I = 2/5 m r².
        let inertia = 0.4 * mass * r * r;
        let tau = rolling_resistance_torque(
            self.cfg.rolling_friction,
            mass,
            inertia,
            r,
            body.translation().z,
            body.angvel(),
            g,
            dt,
        );
        body.reset_torques(false);
        if tau != Vector::ZERO {
            body.add_torque(tau, true);
        }
    }
}

/// Joint positions that put the end-effector `near_height_m` above the origin, pointing down.
fn near_start(
    cfg: &PusherConfig,
    model: &RobotModel,
    world: &PhysicsWorld,
    robot: &RobotInstance,
    far: &[f32],
) -> Result<Vec<f32>, PusherError> {
    // The stick points along its link's +y: turn +y to world −z.
    let rotation = Rotation::from_rotation_arc(Vector::Y, -Vector::Z);
    let target = Pose::from_parts(Vector::new(0.0, 0.0, cfg.near_height_m), rotation);
    // Start from an elbow-up pose leaning toward the table.
    let mut q0 = far.to_vec();
    if q0.len() >= 3 {
        q0[1] = far[1] + 0.6;
        q0[2] = 1.2;
    }
    start_by_ik(model, world, robot, &q0, &target).map_err(|error_m| PusherError::Unreachable {
        near_height_m: cfg.near_height_m,
        robot: model.source_name.clone(),
        error_m,
    })
}

impl Env for Pusher {
    fn scene_into(&self, scene: &mut crate::env::scene::Scene, with_shapes: bool) {
        use crate::env::scene::{self, FrameFill, Primitive};
        let mut frames = FrameFill::new(&mut scene.frames);
        frames.arm(&self.world, &self.robot, &self.model);
        frames.body(&self.world, self.object, "object");
        frames.end_effector(&self.robot, &self.world);
        let g = self.goal_position();
        let g = [g.x, g.y, g.z];
        frames.push("goal", g, [0.0, 0.0, 0.0, 1.0]);
        frames.done();
        scene.shapes.clear();
        if with_shapes {
            let size = 2.0 * self.cfg.object_rest_height_m();
            let (_, goal_shape) = scene::marker_frame(
                "goal",
                g,
                match self.cfg.object {
                    ObjectKind::Cube => Primitive::Box([size; 3]),
                    ObjectKind::Sphere => Primitive::Sphere(size),
                },
                [0.1, 0.8, 0.2, 0.4],
            );
            let mut names = scene::arm_bodies(&self.robot, &self.model);
            names.push((self.object, "object".into()));
            scene.shapes = scene::shapes(&self.world, &names, |name| {
                if name == "object" {
                    [0.95, 0.55, 0.1, 1.0]
                } else {
                    scene::ARM
                }
            });
            scene.shapes.push(goal_shape);
        }
        let dof = self.model.dof();
        scene::set_joints(
            &mut scene.joints,
            &self.model,
            &self.q,
            |v| {
                v.resize(dof, 0.0);
                self.robot.velocities(&self.world, v);
            },
            None,
        );
    }

    fn reward_terms(&self) -> Vec<(&'static str, f32)> {
        vec![
            ("reach", self.terms[0]),
            ("goal", self.terms[1]),
            ("singularity", self.terms[2]),
        ]
    }

    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: self.obs.len(),
            action_dim: self.controller.action_dim(self.model.dof()),
            frame: armrl_proto::FrameShape::NONE,
        }
    }

    fn reset(&mut self, seed: u64) -> TimeStep<'_> {
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed));
        let r = rng.random_range(0.0..=self.cfg.object_start_radius_m);
        let theta = rng.random_range(0.0..std::f32::consts::TAU);
        let (world, robot, object) =
            build_world(&self.cfg, &self.model, [r * theta.cos(), r * theta.sin()]);
        self.world = world;
        self.robot = robot;
        self.object = object;
        self.robot.set_positions(&mut self.world, &self.q_start);
        self.controller
            .hold(&self.q_start, &self.robot, &self.model, &mut self.world);
        self.t = 0;
        self.limits = LimitCounts::default();
        self.terms = [0.0; 3];
        self.observe();
        TimeStep {
            step_type: StepType::First,
            reward: 0.0,
            discount: 1.0,
            observation: &self.obs,
        }
    }

    fn step(&mut self, action: &[f32]) -> TimeStep<'_> {
        self.controller
            .apply(action, &self.robot, &self.model, &mut self.world);
        // A step that panics inside rapier (seen: a joint motor built from a non-finite
        // state) or leaves an unphysical state is a physics fault: the episode ends at this
        // step with the last sound observation and reward, and the next reset builds a new
        // world. Nothing unphysical reaches the learner, and the actor goes on.
        let stepped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            for _ in 0..self.cfg.physics_substeps {
                self.apply_rolling_resistance();
                self.world.step();
            }
        }));
        self.t += 1;
        let fault = match stepped {
            Err(_) => Some("the physics step panicked (its message is above)".to_string()),
            Ok(()) => self.physics_fault(),
        };
        if let Some(why) = fault {
            self.faults += 1;
            // Rare (a few per run at most): every one is told until there are many.
            if self.faults <= 20 || self.faults.is_power_of_two() {
                eprintln!(
                    "armrl: pusher: physics fault at step {} of an episode: {why}; the episode ends here and the next one gets a new world ({} faults in this process)",
                    self.t, self.faults
                );
            }
            return TimeStep {
                step_type: StepType::Last,
                reward: self.terms[0] + self.terms[1] + self.terms[2],
                discount: 1.0,
                observation: &self.obs,
            };
        }
        // `physics_fault` read the joint positions.
        self.observe_from_q();
        self.limits
            .count(&self.model, &self.q, self.cfg.ik_limit_margin_rad);
        self.terms = self.reward_terms_now();
        let reward = self.terms[0] + self.terms[1] + self.terms[2];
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
        // An episode cut by a non-finite state ends where its last sound observation put
        // the object (the observation's first three features).
        let x = self.object_position();
        let x = if x.is_finite() {
            x
        } else {
            Vector::new(self.obs[0], self.obs[1], self.obs[2])
        };
        EpisodeMetrics {
            task_distance_m: (x - self.goal_position()).length(),
            joint_limit_steps: self.limits.joint_limit_steps,
            joint_limit_steps_per_joint: self.limits.per_joint,
            near_singular_steps: self.limits.near_singular_steps,
            steps: self.t,
            box_exits: 0,
        }
    }

    fn joints(&self) -> &[crate::robot::JointInfo] {
        &self.model.joints
    }

    fn control_dt_s(&self) -> f32 {
        1.0 / self.cfg.control_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn run(env: &mut Pusher, seed: u64, steps: usize) -> Vec<u32> {
        let mut bits: Vec<u32> = env
            .reset(seed)
            .observation
            .iter()
            .map(|x| x.to_bits())
            .collect();
        for t in 0..steps {
            let a: Vec<f32> = (0..6)
                .map(|i| ((t * 7 + i * 3) % 11) as f32 / 5.0 - 1.0)
                .collect();
            let ts = env.step(&a);
            bits.extend(ts.observation.iter().map(|x| x.to_bits()));
            bits.push(ts.reward.to_bits());
        }
        bits
    }

    #[test]
    fn same_seed_and_actions_give_bit_identical_states() {
        let cfg = PusherConfig::default();
        let mut a = Pusher::new(&cfg).unwrap();
        let mut b = Pusher::new(&cfg).unwrap();
        let ra = run(&mut a, 42, 60);
        assert_eq!(ra, run(&mut b, 42, 60));
        // The same env object, reset again, replays the episode too.
        assert_eq!(ra, run(&mut a, 42, 60));
        assert_ne!(ra, run(&mut b, 43, 60));
    }

    #[test]
    fn near_start_puts_the_stick_tip_above_the_origin() {
        let env = Pusher::new(&PusherConfig::default()).unwrap();
        let ee = env.ee_position();
        assert!(ee.x.abs() < 0.005 && ee.y.abs() < 0.005, "{ee:?}");
        assert!((ee.z - 0.06).abs() < 0.005, "{ee:?}");
    }

    #[test]
    fn episodes_last_300_steps_and_objects_start_in_the_circle() {
        let mut env = Pusher::new(&PusherConfig::default()).unwrap();
        for seed in 0..20 {
            env.reset(seed);
            let p = env.object_position();
            assert!((p.x * p.x + p.y * p.y).sqrt() <= 0.075 + 1e-6);
        }
        env.reset(0);
        let zero = [0.0; 6];
        for t in 1..=300 {
            let ts = env.step(&zero);
            assert_eq!(ts.step_type == StepType::Last, t == 300);
            assert_eq!(ts.discount, 1.0);
            assert!(ts.reward <= 0.0 && ts.reward >= -2.0);
        }
    }

    #[test]
    fn the_arm_holds_still_and_the_cube_rests_under_zero_velocity_commands() {
        let mut env = Pusher::new(&PusherConfig::default()).unwrap();
        env.reset(5);
        let (q0, x0) = (env.start_positions().to_vec(), env.object_position());
        for _ in 0..100 {
            env.step(&[0.0; 6]);
        }
        let mut q = vec![0.0; 6];
        env.robot.positions(&env.world, &mut q);
        for (a, b) in q.iter().zip(&q0) {
            assert!((a - b).abs() < 0.02, "joint drifted: {q:?} vs {q0:?}");
        }
        assert!((env.object_position() - x0).length() < 0.002);
    }

    #[test]
    fn full_speed_on_the_base_joint_turns_it_at_the_commanded_rate() {
        let mut env = Pusher::new(&PusherConfig {
            start: StartConfig::Far,
            ..Default::default()
        })
        .unwrap();
        env.reset(0);
        let q0 = env.start_positions()[0];
        for _ in 0..50 {
            env.step(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        }
        let mut q = vec![0.0; 6];
        env.robot.positions(&env.world, &mut q);
        // 1 s at 1 rad/s, minus the spin-up.
        assert!((q[0] - q0 - 1.0).abs() < 0.1, "turned {}", q[0] - q0);
    }

    #[test]
    fn joint_position_control_reaches_its_targets() {
        let cfg = PusherConfig {
            control: ControlMode::JointPosition,
            start: StartConfig::Far,
            ..Default::default()
        };
        let mut env = Pusher::new(&cfg).unwrap();
        env.reset(0);
        // Far is every joint at mid-range, i.e. action 0; move the base joint to +0.1 of
        // its range (0.1 π rad) and hold the rest.
        let a = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0];
        for _ in 0..100 {
            env.step(&a);
        }
        let mut q = vec![0.0; 6];
        env.robot.positions(&env.world, &mut q);
        let target = 0.1 * std::f32::consts::PI;
        assert!((q[0] - target).abs() < 0.02, "q0 {} vs {target}", q[0]);
        assert!((q[1] - env.start_positions()[1]).abs() < 0.05, "{q:?}");
    }

    #[test]
    fn ee_velocity_control_moves_the_tip_and_penalises_requests_near_a_singularity() {
        let cfg = PusherConfig {
            control: ControlMode::EeVelocity,
            features: Features::Full,
            ..Default::default()
        };
        assert!(cfg.warning().is_none());
        assert!(
            PusherConfig {
                features: Features::Simple,
                ..cfg.clone()
            }
            .warning()
            .is_some()
        );
        let mut env = Pusher::new(&cfg).unwrap();
        assert_eq!(env.spec().action_dim, 6);
        assert_eq!(env.spec().obs_dim, 33);
        env.reset(3);
        let z0 = env.ee_position().z;
        // +y: sideways, away from the table, well inside the workspace.
        for _ in 0..10 {
            env.step(&[0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        }
        let p = env.ee_position();
        assert!(p.y > 0.02 && (p.z - z0).abs() < 0.02, "{p:?}");
        // The full observation carries the end-effector position.
        let obs = env.step(&[0.0; 6]).observation.to_vec();
        let k = 3 + 18;
        let p = env.ee_position();
        assert_eq!(&obs[k..k + 3], &[p.x, p.y, p.z]);
        // With a zero command the penalty is zero, so the reward is eq. 17 alone.
        assert_eq!(env.controller.raw_joint_speed_mean_square(), Some(0.0));

        // Near a singularity: the elbow turned until the Jacobian's smallest singular value
        // lies between the damping λ and the metrics' near-singular bound. A request along
        // the direction the arm is losing asks for joint speeds far above those of the same
        // request at the start pose, and eq. 18 penalises it accordingly.
        let model = &env.model;
        let sigma_min = |q: &[f32]| {
            model
                .chain
                .jacobian(q)
                .0
                .svd(false, false)
                .singular_values
                .min()
        };
        let start = env.start_positions().to_vec();
        let elbow = &model.joints[2];
        let mut near = start.clone();
        let mut best = f32::INFINITY;
        for k in 0..=4000 {
            let mut q = start.clone();
            q[2] = elbow.lower + (elbow.upper - elbow.lower) * k as f32 / 4000.0;
            let gap = (sigma_min(&q) - 0.015).abs();
            if gap < best {
                (best, near) = (gap, q);
            }
        }
        let s_near = sigma_min(&near);
        assert!(
            s_near > cfg.dls_lambda && s_near < crate::env::NEAR_SINGULAR_SIGMA,
            "elbow scan found σ_min {s_near}"
        );
        assert!(
            sigma_min(&start) > 0.1,
            "the start pose is well conditioned"
        );
        let (jac, _) = model.chain.jacobian(&near);
        let svd = jac.svd(true, false);
        let weakest = svd.singular_values.imin();
        let u = svd.u.expect("asked for U").column(weakest).into_owned();
        let twist = nalgebra::Vector6::from_iterator(u.iter().map(|v| 0.05 * v));
        let raw_ms = |q: &[f32]| {
            let mut world = PhysicsWorld::new();
            let robot = model.insert(&mut world, Pose::IDENTITY);
            robot.set_positions(&mut world, q);
            let mut c = ee_velocity(&cfg, model);
            c.joint_velocities(&twist, &robot, model, &world);
            c.raw_mean_square
        };
        let (ms_start, ms_near) = (raw_ms(&start), raw_ms(&near));
        assert!(
            ms_near > 100.0 * ms_start,
            "{ms_near} vs {ms_start} at the start"
        );
        let penalty = |ms: f32| cfg.reward_scale_c * ((-ms).exp() - 1.0);
        assert!(
            penalty(ms_near) < penalty(ms_start) - 0.01,
            "{} vs {}",
            penalty(ms_near),
            penalty(ms_start)
        );
    }

    /// Rolls the sphere at `speed` m/s along +x (far from the arm) and returns its speed
    /// after `seconds`.
    fn roll(rolling_friction: f32, speed: f32, seconds: f32) -> f32 {
        let cfg = PusherConfig {
            object: ObjectKind::Sphere,
            rolling_friction,
            goal_xy_m: [0.3, 0.3],
            ..Default::default()
        };
        let mut env = Pusher::new(&cfg).unwrap();
        env.reset(0);
        let r = cfg.sphere_radius_m;
        {
            let body = &mut env.world.bodies[env.object];
            body.set_translation(Vector::new(0.2, -0.3, r), true);
            body.set_linvel(Vector::new(speed, 0.0, 0.0), true);
            // Rolling without slipping: ω = v / r about +y.
            body.set_angvel(Vector::new(0.0, speed / r, 0.0), true);
        }
        let steps = (seconds * cfg.control_hz) as usize;
        for _ in 0..steps {
            env.step(&[0.0; 6]);
        }
        env.world.bodies[env.object].linvel().length()
    }

    /// Where the object is after `seconds` of the arm at rest, fired at `speed` straight away
    /// from the arm's base toward the nearest table edge from the farthest point the stick
    /// reaches.
    fn fired(object: ObjectKind, speed: f32, seconds: f32) -> Vector {
        let cfg = PusherConfig {
            object,
            ..Default::default()
        };
        let mut env = Pusher::new(&cfg).unwrap();
        env.reset(0);
        let [bx, by, _] = cfg.base_xyz_m;
        // The nearest edge from the base is the +x one (base at x = −0.45) or ±y; fire along
        // +y from 1.2 m beside the base (beyond the stick's reach of about 1.1 m).
        let start = Vector::new(bx, by + 1.2, cfg.object_rest_height_m());
        {
            let body = &mut env.world.bodies[env.object];
            body.set_translation(start, true);
            body.set_linvel(Vector::new(0.0, speed, 0.0), true);
            if object == ObjectKind::Sphere {
                body.set_angvel(Vector::new(-speed / cfg.sphere_radius_m, 0.0, 0.0), true);
            }
        }
        for _ in 0..(seconds * cfg.control_hz) as usize {
            env.step(&[0.0; 6]);
        }
        env.object_position()
    }

    #[test]
    fn no_push_sends_the_object_off_the_table() {
        for object in [ObjectKind::Cube, ObjectKind::Sphere] {
            let x = fired(object, 2.5, 6.0);
            // With a metre to spare (on the table of 2 m before issue 31 both fell off).
            let edge = TABLE_HALF_SIDE_M - 1.0;
            assert!(
                x.z > 0.0 && x.y.abs() < edge && x.x.abs() < edge,
                "{object:?} fired at 2.5 m/s ended at {x:?}, within a metre of the edge or off the table"
            );
        }
    }

    #[test]
    fn a_rolling_sphere_comes_to_rest_with_rolling_friction_and_keeps_rolling_without() {
        // μ_r = 0.1: deceleration μ_r g / (1 + 2/5) = 0.70 m/s², so 0.5 m/s stops in 0.7 s.
        assert!(
            roll(0.1, 0.5, 1.5) < 1e-3,
            "still moving with rolling friction"
        );
        assert!(
            roll(0.0, 0.5, 1.5) > 0.3,
            "rapier alone barely slows a rolling ball"
        );
    }

    #[test]
    fn rolling_resistance_never_reverses_the_rotation() {
        let w = Vector::new(0.0, 1e-4, 0.0);
        let tau = rolling_resistance_torque(0.1, 0.03, 5e-6, 0.02, 0.02, w, 9.81, 0.005);
        // Applied for one step it brings ω to zero at most.
        let w_next = w + tau / 5e-6 * 0.005;
        assert!(w_next.y >= -1e-9 && w_next.y <= w.y, "{w_next:?}");
        assert_eq!(
            rolling_resistance_torque(0.1, 0.03, 5e-6, 0.02, 0.05, w, 9.81, 0.005),
            Vector::ZERO,
            "no resistance off the table"
        );
    }

    #[test]
    fn ee_position_control_moves_the_tip_toward_its_target() {
        let cfg = PusherConfig {
            control: ControlMode::EePosition,
            features: Features::Full,
            ..Default::default()
        };
        let mut env = Pusher::new(&cfg).unwrap();
        assert_eq!(env.spec().action_dim, 7);
        env.reset(1);
        // Target: the box centre in x, +0.25 of the y range, 12.75 cm up; orientation kept.
        let a = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        let target = Vector::new(0.0, 0.1875, 0.1275);
        let d0 = (env.ee_position() - target).length();
        for _ in 0..100 {
            env.step(&a);
        }
        let d1 = (env.ee_position() - target).length();
        assert!(d1 < 0.02 && d1 < 0.2 * d0, "distance {d0} -> {d1}");
    }

    /// Random end-effector velocity commands for `steps`; returns (closest approach to any
    /// joint limit in rad (negative: beyond it), steps counted at a limit).
    fn random_ee_episode(ik: IkMethod, steps: usize) -> (f32, u32) {
        let cfg = PusherConfig {
            control: ControlMode::EeVelocity,
            features: Features::Full,
            ik,
            ..Default::default()
        };
        let mut env = Pusher::new(&cfg).unwrap();
        env.reset(7);
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let mut closest = f32::INFINITY;
        // A persistent random direction, so the arm travels far enough to meet its limits.
        let mut a: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..=1.0)).collect();
        for t in 0..steps {
            if t % 50 == 0 {
                a = (0..6).map(|_| rng.random_range(-1.0..=1.0)).collect();
            }
            env.step(&a);
            for (q, j) in env.q.iter().zip(&env.model.joints) {
                closest = closest.min(q - j.lower).min(j.upper - q);
            }
        }
        (closest, env.metrics().joint_limit_steps)
    }

    #[test]
    fn a_physics_fault_ends_the_episode_with_the_last_sound_observation() {
        let mut env = Pusher::new(&PusherConfig::default()).unwrap();
        env.reset(1);
        let a = [0.0; 6];
        env.step(&a);
        let mut before = env.obs.clone();
        // Faults as seen in training runs: an object fired off faster than anything in the
        // scene moves, and a state gone non-finite (rapier then panics building a joint
        // motor, or carries the NaN on).
        for n in 1..=4 {
            let body = &mut env.world.bodies[env.object];
            match n {
                1 => body.set_linvel(Vector::new(30.0, 0.0, 0.0), true),
                2 => body.set_translation(Vector::new(f32::NAN, 0.0, 0.02), true),
                // The arm's joints non-finite (in the training run that found this, rapier
                // panicked building the joint motors from such a state).
                3 => env.robot.set_positions(&mut env.world, &[f32::NAN; 6]),
                // A joint run away far past its limit, still finite.
                _ => env
                    .robot
                    .set_positions(&mut env.world, &[0.0, -1.5, 0.0, 0.0, 40.0, 0.0]),
            }
            let (step_type, reward, obs) = {
                let ts = env.step(&a);
                (ts.step_type, ts.reward, ts.observation.to_vec())
            };
            assert_eq!(step_type, StepType::Last, "fault {n}");
            assert!(reward.is_finite() && reward <= 0.0, "fault {n}: {reward}");
            assert_eq!(obs, before, "fault {n}: the last sound observation");
            assert_eq!(env.physics_faults(), n);
            let d = env.metrics().task_distance_m;
            assert!(d.is_finite(), "fault {n}: final distance {d}");
            // The next episode gets a new world and runs as any other.
            env.reset(2);
            env.step(&a);
            assert!(env.obs.iter().all(|x| x.is_finite()));
            assert_eq!(env.step(&a).step_type, StepType::Mid);
            before.clone_from(&env.obs);
        }
        // A sound episode has none.
        let mut env = Pusher::new(&PusherConfig::default()).unwrap();
        env.reset(3);
        for t in 0..300 {
            let a: Vec<f32> = (0..6)
                .map(|i| if (t / 40 + i) % 2 == 0 { 1.0 } else { -1.0 })
                .collect();
            env.step(&a);
        }
        assert_eq!(env.physics_faults(), 0);
    }

    #[test]
    fn limit_steps_are_counted_per_joint_and_side() {
        // Joint velocity control, wrist_1 driven down at full speed (1 rad/s), the rest
        // held: wrist_1 reaches its lower limit (−2π, about 3.9 rad below the near start's
        // −2.39, so after about 195 steps) and stays there, and no other joint or side is
        // counted.
        let mut env = Pusher::new(&PusherConfig::default()).unwrap();
        env.reset(3);
        let joints = env.joints();
        assert_eq!(joints[3].name, "wrist_1_joint");
        let lower = joints[3].lower;
        let mut a = [0.0; 6];
        a[3] = -1.0;
        for _ in 0..300 {
            env.step(&a);
        }
        let m = env.metrics();
        let per_joint = m.joint_limit_steps_per_joint;
        assert!(per_joint[3][0] > 80, "{per_joint:?}");
        // The simulated arm stops at the URDF's limit, past ±π (the multibody's joint
        // coordinate does not wrap).
        assert!(lower < -6.0, "{lower}");
        assert!(
            (env.q[3] - lower).abs() < 0.02,
            "wrist_1 at {} rad, its limit {lower}",
            env.q[3]
        );
        assert_eq!(per_joint[3][0], m.joint_limit_steps, "{per_joint:?}");
        for (i, counts) in per_joint.iter().enumerate() {
            assert_eq!(
                counts[1], 0,
                "joint {i} counted at its upper limit: {per_joint:?}"
            );
            if i != 3 {
                assert_eq!(
                    counts[0], 0,
                    "joint {i} counted at its lower limit: {per_joint:?}"
                );
            }
        }
    }

    #[test]
    fn qp_inverse_kinematics_keeps_every_joint_off_its_limits() {
        let (closest, _) = random_ee_episode(IkMethod::Qp, 300);
        assert!(
            closest > 0.025,
            "the QP let a joint come within {closest} rad of a limit"
        );
    }

    #[test]
    fn a_goal_out_of_reach_is_refused() {
        let cfg = PusherConfig {
            goal_xy_m: [2.0, 0.0],
            ..Default::default()
        };
        let e = Pusher::new(&cfg).err().unwrap().to_string();
        assert!(e.contains("goal_xy_m") && e.contains("reach"), "{e}");
    }

    #[test]
    fn bad_values_are_named() {
        let cfg = PusherConfig {
            control_hz: 0.0,
            ..Default::default()
        };
        let e = Pusher::new(&cfg).err().unwrap().to_string();
        assert!(e.contains("control_hz") && e.contains("> 0"), "{e}");
        let cfg = PusherConfig {
            near_height_m: 0.49,
            base_xyz_m: [-1.2, 0.0, 0.0],
            ..Default::default()
        };
        let e = Pusher::new(&cfg).err().unwrap().to_string();
        assert!(e.contains("out of reach"), "{e}");
    }
}
