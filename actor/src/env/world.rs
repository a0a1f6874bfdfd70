//! What every arm task builds the same way: the physics world, and the start pose solved by
//! inverse kinematics and checked.

use crate::robot::{RobotInstance, RobotModel};
use rapier3d::prelude::*;

/// An empty world under gravity, stepped `substeps` times per control period of
/// `1 / control_hz` s with `solver_iterations` velocity iterations.
pub fn new_world(control_hz: f32, substeps: u32, solver_iterations: u32) -> PhysicsWorld {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -9.81);
    world.integration_parameters.dt = 1.0 / (control_hz * substeps as f32);
    world.integration_parameters.num_solver_iterations = solver_iterations as usize;
    world
}

/// Joint positions that put `robot`'s end effector at `target`, solved from `q0`, checked
/// in a world of their own: within 5 mm of the target and inside every joint's limits; or
/// the distance they end from it.
pub fn start_by_ik(
    model: &RobotModel,
    world: &PhysicsWorld,
    robot: &RobotInstance,
    q0: &[f32],
    target: &Pose,
) -> Result<Vec<f32>, f32> {
    let q = robot.inverse_kinematics(world, model, q0, target);
    let mut probe = PhysicsWorld::new();
    let r = model.insert(&mut probe, *world.bodies[robot.link_bodies[0]].position());
    r.set_positions(&mut probe, &q);
    let error_m = (r.ee_pose(&probe).translation - target.translation).length();
    let within_limits = q
        .iter()
        .zip(&model.joints)
        .all(|(q, j)| *q >= j.lower && *q <= j.upper);
    if error_m > 0.005 || !within_limits {
        return Err(error_m);
    }
    Ok(q)
}
