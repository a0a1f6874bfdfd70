//! Robot models: a URDF read once (urdf-rs for what rapier3d-urdf ignores — effort and
//! velocity limits), inserted into a rapier world as one multibody (reduced coordinates, as
//! robots are usually modelled).

pub mod dynamics;
pub mod inspect;
pub mod kinematics;
pub mod panda;

use dynamics::Dynamics;
use kinematics::Chain;
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};
use std::path::{Path, PathBuf};

/// The UR5-class arm with a stick end-effector that ships with armrl.
pub const UR5_STICK_URDF: &str = include_str!("../../assets/ur5_stick.urdf");

/// The Franka Emika Panda (7 DoF, hand and wrist camera) that ships with armrl.
pub const PANDA_URDF: &str = include_str!("../../assets/panda.urdf");

/// The robots that ship with armrl.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Builtin {
    /// UR5-class arm with a stick end-effector (the pusher's).
    Ur5Stick,
    /// Franka Emika Panda (the visual reacher's).
    Panda,
}

impl Builtin {
    fn text(self) -> &'static str {
        match self {
            Builtin::Ur5Stick => UR5_STICK_URDF,
            Builtin::Panda => PANDA_URDF,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Builtin::Ur5Stick => "built-in ur5_stick.urdf",
            Builtin::Panda => "built-in panda.urdf",
        }
    }
}

/// Errors of loading a robot.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The URDF file could not be read.
    #[error("cannot read URDF {path}: {reason}")]
    Read {
        /// File.
        path: PathBuf,
        /// OS error.
        reason: String,
    },
    /// The URDF could not be parsed.
    #[error("URDF {source_name} does not parse: {reason}")]
    Parse {
        /// File, or `built-in`.
        source_name: String,
        /// Parser message.
        reason: String,
    },
    /// The end-effector link is missing, or has no chain of joints to the base.
    #[error("URDF {source_name}: {reason}")]
    Structure {
        /// File, or `built-in`.
        source_name: String,
        /// What is wrong.
        reason: String,
    },
}

/// The one leaf link of the URDF at `path` (a link no joint has as parent), the natural
/// end-effector of a serial arm; an error naming the leaves if there are several.
pub fn only_leaf_link(path: &Path) -> Result<String, RobotError> {
    let text = std::fs::read_to_string(path).map_err(|e| RobotError::Read {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let robot = urdf_rs::read_from_string(&text).map_err(|e| RobotError::Parse {
        source_name: path.display().to_string(),
        reason: e.to_string(),
    })?;
    let leaves: Vec<&str> = robot
        .links
        .iter()
        .filter(|l| !robot.joints.iter().any(|j| j.parent.link == l.name))
        .map(|l| l.name.as_str())
        .collect();
    match leaves.as_slice() {
        [one] => Ok((*one).to_owned()),
        _ => Err(RobotError::Structure {
            source_name: path.display().to_string(),
            reason: format!("several leaf links {leaves:?}: name the end-effector with --ee"),
        }),
    }
}

/// A rapier (glam) rotation as the nalgebra quaternion the kinematics use.
pub fn to_nalgebra(r: Rotation) -> nalgebra::UnitQuaternion<f32> {
    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r.w, r.x, r.y, r.z))
}

/// One actuated (revolute) joint.
#[derive(Debug, Clone)]
pub struct JointInfo {
    /// URDF name.
    pub name: String,
    /// Lower position limit, rad.
    pub lower: f32,
    /// Upper position limit, rad.
    pub upper: f32,
    /// Velocity limit, rad/s.
    pub velocity: f32,
    /// Effort limit, N·m.
    pub effort: f32,
}

impl JointInfo {
    /// Centre of the joint range.
    pub fn mid(&self) -> f32 {
        0.5 * (self.lower + self.upper)
    }

    /// Position normalised to [-1, 1] over the joint range.
    pub fn normalise(&self, q: f32) -> f32 {
        let half = 0.5 * (self.upper - self.lower);
        if half > 0.0 {
            (q - self.mid()) / half
        } else {
            0.0
        }
    }
}

/// A parsed robot: the rapier description (to clone into each new world) and what the
/// controllers need.
#[derive(Debug, Clone)]
pub struct RobotModel {
    /// Where the model came from (a path, or `built-in`).
    pub source_name: String,
    urdf: UrdfRobot,
    /// Index in `urdf.links` of the end-effector link.
    ee_link: usize,
    /// For each entry of `urdf.joints`, the actuated-joint index (or None for fixed joints).
    joint_slots: Vec<Option<usize>>,
    /// The actuated joints, base to tip.
    pub joints: Vec<JointInfo>,
    /// Kinematics of the chain base → end-effector, computed from the URDF alone.
    pub chain: Chain,
    /// Dynamics of the same chain (gravity torques, mass matrix), from the URDF alone.
    pub dynamics: Dynamics,
    /// Name of each link that has a body, in the order of [`RobotInstance::link_bodies`].
    pub link_names: Vec<String>,
}

impl RobotModel {
    /// Loads `path`, or the built-in UR5-stick model if `path` is `None`.
    pub fn load(path: Option<&Path>, ee_link: &str) -> Result<Self, RobotError> {
        Self::load_or(path, Builtin::Ur5Stick, ee_link)
    }

    /// Loads `path`, or the built-in `default` model if `path` is `None`.
    pub fn load_or(
        path: Option<&Path>,
        default: Builtin,
        ee_link: &str,
    ) -> Result<Self, RobotError> {
        match path {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| RobotError::Read {
                    path: p.to_path_buf(),
                    reason: e.to_string(),
                })?;
                let dir = p.parent().unwrap_or(Path::new("."));
                Self::from_str(&text, &p.display().to_string(), dir, ee_link)
            }
            None => Self::from_str(default.text(), default.name(), Path::new("."), ee_link),
        }
    }

    /// Parses URDF text.
    pub fn from_str(
        text: &str,
        source_name: &str,
        mesh_dir: &Path,
        ee_link: &str,
    ) -> Result<Self, RobotError> {
        let structure = |reason: String| RobotError::Structure {
            source_name: source_name.to_owned(),
            reason,
        };
        let options = UrdfLoaderOptions {
            make_roots_fixed: true,
            // A sleeping arm would ignore new motor targets: links never sleep.
            rigid_body_blueprint: RigidBodyBuilder::dynamic().can_sleep(false),
            ..Default::default()
        };
        let parse = |reason: String| RobotError::Parse {
            source_name: source_name.to_owned(),
            reason,
        };
        // What rapier's loader assumes and does not check (it panics): every joint joins
        // two links the file defines, and link names are unique.
        let parsed = urdf_rs::read_from_string(text).map_err(|e| parse(format!("{e:#}")))?;
        check_links(&parsed).map_err(structure)?;
        // Anything else rapier's loader trips on is an error too, not a crash.
        let (urdf, robot) = load_catching_panics(text, options, mesh_dir).map_err(parse)?;
        let ee = ee_index(&urdf, &robot, ee_link).map_err(structure)?;
        let chain = chain_to_root(&urdf, ee).map_err(structure)?;
        let (joints, joint_slots) =
            actuated_joints(&urdf, &robot, &chain, ee_link).map_err(structure)?;
        let chain = Chain::from_urdf(&robot, ee_link).map_err(structure)?;
        let dynamics = Dynamics::from_urdf(&robot, ee_link).map_err(structure)?;
        if chain.dof() != joints.len() {
            return Err(structure(format!(
                "{} revolute joints lie on the path to {ee_link:?} but the robot has {}",
                chain.dof(),
                joints.len()
            )));
        }
        let link_names = urdf
            .links
            .iter()
            .map(|l| robot.links[l.urdf_link_index].name.clone())
            .collect();
        Ok(Self {
            chain,
            dynamics,
            link_names,
            source_name: source_name.to_owned(),
            urdf,
            ee_link: ee,
            joint_slots,
            joints,
        })
    }

    /// Number of actuated joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Inserts the robot, with its base at `base`, as one multibody. Self-contacts are off
    /// (neighbouring link shapes overlap by design).
    pub fn insert(&self, world: &mut PhysicsWorld, base: Pose) -> RobotInstance {
        let mut urdf = self.urdf.clone();
        urdf.append_transform(&base);
        let handles = urdf.insert_using_multibody_joints(
            &mut world.bodies,
            &mut world.colliders,
            &mut world.multibody_joints,
            UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
        );
        let mut joint_handles = vec![None; self.dof()];
        for (ji, h) in handles.joints.iter().enumerate() {
            if let (Some(slot), Some(handle)) = (self.joint_slots[ji], h.joint) {
                joint_handles[slot] = Some(handle);
            }
        }
        let joints: Vec<MultibodyJointHandle> = joint_handles
            .into_iter()
            .map(|h| h.expect("every revolute joint of the chain is a multibody joint"))
            .collect();
        let link_ids = joints
            .iter()
            .map(|h| world.multibody_joints.get(*h).expect("inserted").1)
            .collect();
        if let Some((mb, _)) = world.multibody_joints.get_mut(joints[0]) {
            // A fixed root stays a 6-DoF free joint until the multibody's next forward
            // kinematics: settle it now, so that per-DoF vectors (damping, velocities) have
            // their final layout, one entry per revolute joint.
            mb.forward_kinematics(&world.bodies, true);
            // Rapier's default multibody joint damping would act as a hidden friction: the
            // motors or the commanded torques alone shape the joint dynamics.
            mb.damping_mut().fill(0.0);
        }
        RobotInstance {
            joints,
            link_ids,
            ee_body: handles.links[self.ee_link].body,
            link_bodies: handles.links.iter().map(|l| l.body).collect(),
        }
    }
}

/// Checks what rapier's loader assumes of a parsed URDF and does not check (it panics):
/// link names are unique, and every joint joins two links the file defines. The reason it
/// is not so, if any.
fn check_links(parsed: &urdf_rs::Robot) -> Result<(), String> {
    let mut names = std::collections::HashSet::new();
    for l in &parsed.links {
        if !names.insert(l.name.as_str()) {
            return Err(format!("link {:?} is defined twice", l.name));
        }
    }
    for j in &parsed.joints {
        for (end, link) in [("parent", &j.parent.link), ("child", &j.child.link)] {
            if !names.contains(link.as_str()) {
                return Err(format!(
                    "joint {:?} names {end} link {link:?}, which the file does not define",
                    j.name
                ));
            }
        }
    }
    Ok(())
}

/// Loads URDF text with rapier's loader, a panic of the loader turned into an error: the
/// rapier description and the parsed URDF, or the reason it failed.
fn load_catching_panics(
    text: &str,
    options: UrdfLoaderOptions,
    mesh_dir: &Path,
) -> Result<(UrdfRobot, urdf_rs::Robot), String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        UrdfRobot::from_str(text, options, mesh_dir)
    }))
    .map_err(|p| {
        let why = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        format!("the URDF loader failed ({why})")
    })?
    .map_err(|e| format!("{e:#}"))
}

/// The index in `urdf.links` of the link named `ee_link`, or why there is none (naming the
/// links that have a body).
fn ee_index(urdf: &UrdfRobot, robot: &urdf_rs::Robot, ee_link: &str) -> Result<usize, String> {
    urdf.links
        .iter()
        .position(|l| robot.links[l.urdf_link_index].name == ee_link)
        .ok_or_else(|| {
            let names: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
            format!("end-effector link {ee_link:?} not found (links with a body: {names:?})")
        })
}

/// The indices in `urdf.joints` of the chain from a root to link `ee`, base to tip, which
/// must hold every actuated joint; an error if the joint graph has a cycle.
fn chain_to_root(urdf: &UrdfRobot, ee: usize) -> Result<Vec<usize>, String> {
    let mut chain = Vec::new();
    let mut link = ee;
    while let Some(j) = urdf.joints.iter().position(|j| j.link2 == link) {
        chain.push(j);
        link = urdf.joints[j].link1;
        if chain.len() > urdf.joints.len() {
            return Err("the joint graph has a cycle".into());
        }
    }
    chain.reverse();
    Ok(chain)
}

/// The actuated joints, base to tip, and for each entry of `urdf.joints` its actuated-joint
/// index (None for fixed joints); an error for a joint of another type, a revolute joint off
/// `chain` (the joints from the base to `ee_link`) or with bad limits, or no revolute joint.
fn actuated_joints(
    urdf: &UrdfRobot,
    robot: &urdf_rs::Robot,
    chain: &[usize],
    ee_link: &str,
) -> Result<(Vec<JointInfo>, Vec<Option<usize>>), String> {
    let mut joints = Vec::new();
    let mut joint_slots = vec![None; urdf.joints.len()];
    for (ji, uj) in urdf.joints.iter().enumerate() {
        let j = &robot.joints[uj.urdf_joint_index];
        match &j.joint_type {
            urdf_rs::JointType::Fixed => {}
            urdf_rs::JointType::Revolute => {
                if !chain.contains(&ji) {
                    return Err(format!(
                        "joint {:?} is not on the path from the base to {ee_link:?}",
                        j.name
                    ));
                }
                let info = revolute_info(j)?;
                // Actuated joints are numbered base to tip, whatever the file's order.
                let slot = chain
                    .iter()
                    .take_while(|&&c| c != ji)
                    .filter(|&&c| {
                        robot.joints[urdf.joints[c].urdf_joint_index].joint_type
                            != urdf_rs::JointType::Fixed
                    })
                    .count();
                joint_slots[ji] = Some(slot);
                joints.push((slot, info));
            }
            other => {
                return Err(format!(
                    "joint {:?} is {other:?}; armrl supports revolute and fixed joints",
                    j.name
                ));
            }
        }
    }
    if joints.is_empty() {
        return Err(format!(
            "no revolute joint between the base and {ee_link:?}"
        ));
    }
    joints.sort_by_key(|(slot, _)| *slot);
    let joints: Vec<JointInfo> = joints.into_iter().map(|(_, j)| j).collect();
    Ok((joints, joint_slots))
}

/// The limits of revolute joint `j`, or why they are unusable: a range that is empty or NaN,
/// or a velocity or effort limit that is not positive.
fn revolute_info(j: &urdf_rs::Joint) -> Result<JointInfo, String> {
    let (lower, upper) = (j.limit.lower as f32, j.limit.upper as f32);
    if lower.is_nan() || upper.is_nan() || lower >= upper {
        return Err(format!(
            "joint {:?} has limits [{lower}, {upper}]: lower must be below upper",
            j.name
        ));
    }
    if !(j.limit.velocity > 0.0 && j.limit.effort > 0.0) {
        return Err(format!(
            "joint {:?} needs positive velocity and effort limits (has {} rad/s, {} N·m)",
            j.name, j.limit.velocity, j.limit.effort
        ));
    }
    Ok(JointInfo {
        name: j.name.clone(),
        lower,
        upper,
        velocity: j.limit.velocity as f32,
        effort: j.limit.effort as f32,
    })
}

/// A robot inside one rapier world.
#[derive(Debug, Clone)]
pub struct RobotInstance {
    /// Multibody joint of each actuated joint.
    pub joints: Vec<MultibodyJointHandle>,
    /// Multibody link id of each actuated joint's child link.
    pub link_ids: Vec<usize>,
    /// The end-effector's body.
    pub ee_body: RigidBodyHandle,
    /// Every link's body.
    pub link_bodies: Vec<RigidBodyHandle>,
}

impl RobotInstance {
    fn multibody<'a>(&self, world: &'a PhysicsWorld) -> &'a Multibody {
        world
            .multibody_joints
            .get(self.joints[0])
            .expect("robot in world")
            .0
    }

    /// Joint positions, rad.
    pub fn positions(&self, world: &PhysicsWorld, out: &mut [f32]) {
        let mb = self.multibody(world);
        for (o, &l) in out.iter_mut().zip(&self.link_ids) {
            *o = mb.link(l).expect("link").joint().coords()[3];
        }
    }

    /// Joint velocities, rad/s.
    pub fn velocities(&self, world: &PhysicsWorld, out: &mut [f32]) {
        let mb = self.multibody(world);
        for (o, &l) in out.iter_mut().zip(&self.link_ids) {
            *o = mb.joint_velocity(mb.link(l).expect("link"))[0];
        }
    }

    /// Moves the joints to `q` (rad) at rest, and the bodies with them.
    pub fn set_positions(&self, world: &mut PhysicsWorld, q: &[f32]) {
        let mut current = vec![0.0; q.len()];
        self.positions(world, &mut current);
        let (mb, _) = world
            .multibody_joints
            .get_mut(self.joints[0])
            .expect("robot in world");
        let mut disp = vec![0.0; mb.ndofs()];
        for ((&l, &target), &now) in self.link_ids.iter().zip(q).zip(&current) {
            let id = mb.link(l).expect("link").assembly_id();
            disp[id] = target - now;
        }
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&world.bodies, true);
        mb.update_rigid_bodies(&mut world.bodies, true);
    }

    /// Sets a velocity motor on every joint: target `qd` (rad/s), acceleration gain `gain`
    /// (1/s), torque capped at each joint's effort limit.
    pub fn drive_velocities(
        &self,
        world: &mut PhysicsWorld,
        model: &RobotModel,
        qd: &[f32],
        gain: f32,
    ) {
        for ((h, &v), info) in self.joints.iter().zip(qd).zip(&model.joints) {
            let (mb, link) = world.multibody_joints.get_mut(*h).expect("robot in world");
            let data = &mut mb.link_mut(link).expect("link").joint.data;
            data.set_motor_velocity(JointAxis::AngX, v, gain);
            data.set_motor_max_force(JointAxis::AngX, info.effort);
        }
    }

    /// Sets a position motor (PD) on every joint: target `q` (rad) and velocity `qd`
    /// (rad/s), `stiffness` (1/s²) and `damping` (1/s), torque capped at each joint's
    /// effort limit.
    pub fn drive_positions(
        &self,
        world: &mut PhysicsWorld,
        model: &RobotModel,
        q: &[f32],
        qd: &[f32],
        stiffness: f32,
        damping: f32,
    ) {
        for (((h, &t), &v), info) in self.joints.iter().zip(q).zip(qd).zip(&model.joints) {
            let (mb, link) = world.multibody_joints.get_mut(*h).expect("robot in world");
            let data = &mut mb.link_mut(link).expect("link").joint.data;
            data.set_motor(JointAxis::AngX, t, v, stiffness, damping);
            data.set_motor_max_force(JointAxis::AngX, info.effort);
        }
    }

    /// Applies joint torques `tau` (N·m) for the next steps, in place of earlier ones. A
    /// multibody has no generalised-force input: each torque is applied as equal and opposite
    /// torques about the joint's world axis on its child and its parent link (a couple that
    /// moves no other joint). Clears any other user torque on the links; user forces stay.
    pub fn apply_joint_torques(&self, world: &mut PhysicsWorld, model: &RobotModel, tau: &[f32]) {
        for &b in &self.link_bodies {
            world.bodies[b].reset_torques(false);
        }
        let pairs: Vec<(RigidBodyHandle, RigidBodyHandle)> = {
            let mb = self.multibody(world);
            self.link_ids
                .iter()
                .map(|&l| {
                    let link = mb.link(l).expect("link");
                    let parent = mb.link(link.parent_id().expect("a joint has a parent"));
                    (
                        link.rigid_body_handle(),
                        parent.expect("parent link").rigid_body_handle(),
                    )
                })
                .collect()
        };
        for (((child, parent), &t), d) in pairs.iter().zip(tau).zip(&model.dynamics.links) {
            let a = d.axis;
            let axis =
                world.bodies[*child].rotation() * Vector::new(a.x as f32, a.y as f32, a.z as f32);
            world.bodies[*child].add_torque(axis * t, true);
            world.bodies[*parent].add_torque(-axis * t, true);
        }
    }

    /// Sets rapier's viscous joint damping (N·m·s/rad per actuated joint), which rapier
    /// integrates implicitly.
    pub fn set_joint_damping(&self, world: &mut PhysicsWorld, damping: &[f32]) {
        let (mb, _) = world
            .multibody_joints
            .get_mut(self.joints[0])
            .expect("robot in world");
        // Degrees of freedom are numbered in link order, one per revolute joint (the root
        // is fixed, fixed joints have none): joint k's is the rank of its link.
        debug_assert_eq!(mb.ndofs(), self.link_ids.len());
        for (&l, &d) in self.link_ids.iter().zip(damping) {
            let dof = self.link_ids.iter().filter(|&&o| o < l).count();
            mb.damping_mut()[dof] = d;
        }
    }

    /// Orientation of the robot's base (the root link) in the world.
    pub fn base_rotation(&self, world: &PhysicsWorld) -> nalgebra::UnitQuaternion<f32> {
        let root = self.multibody(world).root().rigid_body_handle();
        let r = world.bodies[root].position().rotation;
        to_nalgebra(r)
    }

    /// The end-effector's pose.
    pub fn ee_pose(&self, world: &PhysicsWorld) -> Pose {
        *world.bodies[self.ee_body].position()
    }

    /// Solves for joint positions that put the end-effector at `target` (rapier's damped
    /// least-squares IK), starting from `q0`; returns them without moving the robot.
    pub fn inverse_kinematics(
        &self,
        world: &PhysicsWorld,
        model: &RobotModel,
        q0: &[f32],
        target: &Pose,
    ) -> Vec<f32> {
        let mut probe = PhysicsWorld::new();
        let robot = model.insert(&mut probe, *world.bodies[self.link_bodies[0]].position());
        robot.set_positions(&mut probe, q0);
        let (mb, ee_link) = {
            let link = probe
                .multibody_joints
                .rigid_body_link(robot.ee_body)
                .expect("end-effector is a multibody link");
            let mb = probe
                .multibody_joints
                .get_multibody(link.multibody)
                .expect("multibody");
            (mb, link.id)
        };
        let options = InverseKinematicsOption {
            damping: 0.05,
            max_iters: 500,
            epsilon_linear: 1e-4,
            epsilon_angular: 1e-3,
            ..Default::default()
        };
        let mut disp = nalgebra::DVector::zeros(mb.ndofs());
        mb.inverse_kinematics(
            &probe.bodies,
            ee_link,
            &options,
            target,
            |_| true,
            &mut disp,
        );
        robot
            .link_ids
            .iter()
            .zip(q0)
            .map(|(&l, &q)| q + disp[mb.link(l).expect("link").assembly_id()])
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_arm_has_six_limited_joints_and_a_stick() {
        let m = RobotModel::load(None, "stick").unwrap();
        assert_eq!(m.dof(), 6);
        assert_eq!(m.joints[0].name, "shoulder_pan_joint");
        for j in &m.joints {
            assert!(j.lower < j.upper && j.velocity > 0.0 && j.effort > 0.0);
        }
    }

    #[test]
    fn a_missing_end_effector_or_file_is_named() {
        let e = RobotModel::load(None, "gripper").unwrap_err().to_string();
        assert!(e.contains("\"gripper\"") && e.contains("stick"), "{e}");
        let e = RobotModel::load(Some(Path::new("/nonexistent/arm.urdf")), "stick")
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/arm.urdf"), "{e}");
        let e = RobotModel::from_str("<robot name='x'><link", "bad.urdf", Path::new("."), "a")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.urdf"), "{e}");
    }

    #[test]
    fn set_positions_moves_the_joints_and_the_bodies() {
        let m = RobotModel::load(None, "stick").unwrap();
        let mut w = PhysicsWorld::new();
        let r = m.insert(&mut w, Pose::IDENTITY);
        let before = r.ee_pose(&w).translation;
        let q = [0.3, -1.2, 0.5, -0.4, 0.2, 0.1];
        r.set_positions(&mut w, &q);
        let mut got = [0.0; 6];
        r.positions(&w, &mut got);
        for (a, b) in got.iter().zip(&q) {
            assert!((a - b).abs() < 1e-5, "{got:?}");
        }
        assert!((r.ee_pose(&w).translation - before).length() > 0.05);
    }

    const PANDA_Q: [f32; 7] = [0.3, -0.5, 0.2, -2.0, 0.4, 1.8, 0.7];

    fn panda_world(dt: f32) -> (RobotModel, PhysicsWorld, RobotInstance) {
        let m = RobotModel::load_or(None, Builtin::Panda, "panda_tcp").unwrap();
        let mut w = PhysicsWorld::new();
        w.gravity = Vector::new(0.0, 0.0, -9.81);
        w.integration_parameters.dt = dt;
        let r = m.insert(&mut w, Pose::IDENTITY);
        r.set_positions(&mut w, &PANDA_Q);
        (m, w, r)
    }

    fn gravity_torques(m: &RobotModel, q: &[f32]) -> Vec<f64> {
        let q: Vec<f64> = q.iter().map(|&x| f64::from(x)).collect();
        m.dynamics
            .gravity_torques(&q, nalgebra::Vector3::new(0.0, 0.0, -9.81))
    }

    #[test]
    fn gravity_torques_and_the_mass_matrix_predict_rapiers_accelerations() {
        let dt = 1e-4;
        let (m, mut w, r) = panda_world(dt);
        assert_eq!(m.dof(), 7);
        let g = gravity_torques(&m, &PANDA_Q);
        let q64: Vec<f64> = PANDA_Q.iter().map(|&x| f64::from(x)).collect();
        let mass = m.dynamics.mass_matrix(&q64);
        let want = [0.5, -0.3, 0.4, 0.2, -0.6, 0.3, 1.0];
        let extra = &mass * nalgebra::DVector::from_column_slice(&want);
        let tau: Vec<f32> = (0..7).map(|i| (g[i] + extra[i]) as f32).collect();
        r.apply_joint_torques(&mut w, &m, &tau);
        w.step();
        let mut qd = [0.0; 7];
        r.velocities(&w, &mut qd);
        for i in 0..7 {
            let got = f64::from(qd[i]) / f64::from(dt);
            assert!(
                (got - want[i]).abs() < 0.02 + 0.02 * want[i].abs(),
                "joint {}: {got} rad/s² vs {} (all: {qd:?})",
                i + 1,
                want[i]
            );
        }
    }

    /// vendor/rapier3d's mass matrices (VENDORED.md) against upstream 0.36.1's, computed by
    /// both on the same state: both arms, at rest and moving fast, where the gyroscopic and
    /// Coriolis terms the patch rewrote are large.
    #[test]
    fn the_patched_mass_matrices_equal_upstream_rapiers() {
        let stick = RobotModel::load(None, "stick").unwrap();
        let panda = RobotModel::load_or(None, Builtin::Panda, "panda_tcp").unwrap();
        let cases: [(&RobotModel, &[f32], &[f32]); 2] = [
            (
                &stick,
                &[0.3, -1.2, 0.5, -0.4, 0.2, 0.1],
                &[1.5, -2.0, 2.5, -3.0, 3.0, 2.0],
            ),
            (&panda, &PANDA_Q, &[0.8, 0.1, -0.9, 0.05, 0.3, -0.05, -1.5]),
        ];
        for (m, q, qd) in cases {
            for speed in [0.0, 1.0, 3.0] {
                let mut w = PhysicsWorld::new();
                w.gravity = Vector::new(0.0, 0.0, -9.81);
                let r = m.insert(&mut w, Pose::IDENTITY);
                r.set_positions(&mut w, q);
                let (mb, _) = w.multibody_joints.get_mut(r.joints[0]).unwrap();
                let v: Vec<f32> = qd.iter().map(|x| x * speed).collect();
                mb.generalized_velocity_mut().copy_from_slice(&v);
                // Steps move the bodies and leave the multibody's Jacobians at their pose.
                for _ in 0..3 {
                    w.step();
                }
                let dt = w.integration_parameters.dt;
                let (mb, _) = w.multibody_joints.get_mut(r.joints[0]).unwrap();
                let diff = mb.patched_mass_matrix_difference(dt, &w.bodies);
                assert!(
                    diff < 1e-5,
                    "{} DoF at {speed}× speed: relative difference {diff}",
                    q.len()
                );
            }
        }
    }

    #[test]
    fn velocity_torques_predict_rapiers_accelerations_at_speed() {
        let dt = 1e-4;
        let (m, mut w, r) = panda_world(dt);
        let qd0 = [0.8f32, 0.1, -0.9, 0.05, 0.3, -0.05, -1.5];
        {
            let (mb, _) = w.multibody_joints.get_mut(r.joints[0]).unwrap();
            assert_eq!(mb.ndofs(), 7, "the fixed root has no degrees of freedom");
            mb.generalized_velocity_mut().copy_from_slice(&qd0);
        }
        let mut qd = [0.0; 7];
        r.velocities(&w, &mut qd);
        assert_eq!(qd, qd0);
        let q64: Vec<f64> = PANDA_Q.iter().map(|&x| f64::from(x)).collect();
        let qd64: Vec<f64> = qd.iter().map(|&x| f64::from(x)).collect();
        let g = gravity_torques(&m, &PANDA_Q);
        let c = m
            .dynamics
            .inverse_dynamics(&q64, &qd64, &[0.0; 7], nalgebra::Vector3::zeros());
        // τ = g + c(q, q̇): no acceleration, where gravity alone would give tenths of rad/s².
        let tau: Vec<f32> = (0..7).map(|i| (g[i] + c[i]) as f32).collect();
        r.apply_joint_torques(&mut w, &m, &tau);
        w.step();
        let mut qd1 = [0.0; 7];
        r.velocities(&w, &mut qd1);
        for i in 0..7 {
            let acc = (qd1[i] - qd[i]) / dt;
            assert!(acc.abs() < 0.02, "joint {}: {acc} rad/s²", i + 1);
        }
    }

    /// Holds the Panda for `seconds` with gravity compensation recomputed every 10 ms physics
    /// step (as the robot's own controller does, far faster than the 25 Hz policy), with
    /// the identified joint friction or none; returns the largest joint drift, rad.
    fn hold(seconds: f32, friction: bool) -> f32 {
        let (m, mut w, r) = panda_world(0.01);
        if friction {
            r.set_joint_damping(&mut w, &panda::viscous_friction());
        }
        let mut q = PANDA_Q;
        for _ in 0..(seconds / 0.01) as usize {
            let tau: Vec<f32> = gravity_torques(&m, &q).iter().map(|&t| t as f32).collect();
            r.apply_joint_torques(&mut w, &m, &tau);
            w.step();
            r.positions(&w, &mut q);
        }
        q.iter()
            .zip(&PANDA_Q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn gravity_compensation_holds_the_panda_still_for_ten_seconds() {
        let drift = hold(10.0, true);
        assert!(drift < 1e-4, "drifted {drift} rad");
        // Without friction the residual is rapier's f32 arithmetic (about 1e-5 rad/s² of
        // acceleration), integrated twice: a few mrad in 10 s, still far from falling.
        let drift = hold(10.0, false);
        assert!(drift < 1e-2, "drifted {drift} rad");
        // Without compensation it falls.
        let (m, mut w, r) = panda_world(0.01);
        r.apply_joint_torques(&mut w, &m, &[0.0; 7]);
        for _ in 0..100 {
            w.step();
        }
        let mut q = PANDA_Q;
        r.positions(&w, &mut q);
        assert!((q[1] - PANDA_Q[1]).abs() > 0.05, "{q:?}");
    }
}
