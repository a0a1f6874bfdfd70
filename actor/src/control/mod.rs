//! Controllers: how a normalised action in [-1, 1] becomes joint commands. One file per
//! controller.

pub mod dls;
pub mod ee_position;
pub mod ee_velocity;
pub mod joint_position;
pub mod joint_velocity;
pub mod qp_ik;
pub mod safety;

pub use ee_position::EePosition;
pub use ee_velocity::EeVelocity;
pub use joint_position::JointPosition;
pub use joint_velocity::JointVelocity;

use crate::robot::{RobotInstance, RobotModel};
use rapier3d::prelude::PhysicsWorld;

/// The controller of a run, chosen by the task's `control` key.
#[derive(Debug, Clone)]
pub enum Controller {
    /// Joint velocity targets.
    JointVelocity(JointVelocity),
    /// Joint position targets.
    JointPosition(JointPosition),
    /// End-effector twist through damped least squares.
    EeVelocity(EeVelocity),
    /// End-effector pose targets through a proportional controller and damped least squares.
    EePosition(EePosition),
}

impl Controller {
    /// Length of the action vector.
    pub fn action_dim(&self, dof: usize) -> usize {
        match self {
            Controller::JointVelocity(_) | Controller::JointPosition(_) => dof,
            Controller::EeVelocity(_) => 6,
            Controller::EePosition(_) => 7,
        }
    }

    /// Applies a normalised action.
    pub fn apply(
        &mut self,
        action: &[f32],
        robot: &RobotInstance,
        model: &RobotModel,
        world: &mut PhysicsWorld,
    ) {
        match self {
            Controller::JointVelocity(c) => c.apply(action, robot, model, world),
            Controller::JointPosition(c) => c.apply(action, robot, model, world),
            Controller::EeVelocity(c) => c.apply(action, robot, model, world),
            Controller::EePosition(c) => c.apply(action, robot, model, world),
        }
    }

    /// Holds the arm still at joint positions `q` (at reset).
    pub fn hold(
        &mut self,
        q: &[f32],
        robot: &RobotInstance,
        model: &RobotModel,
        world: &mut PhysicsWorld,
    ) {
        match self {
            Controller::JointPosition(c) => c.hold(q, robot, model, world),
            Controller::JointVelocity(c) => c.apply(&vec![0.0; q.len()], robot, model, world),
            Controller::EeVelocity(c) | Controller::EePosition(EePosition { inner: c, .. }) => {
                robot.drive_velocities(world, model, &vec![0.0; q.len()], c.motor_gain_per_s);
                c.raw_mean_square = 0.0;
            }
        }
    }

    /// Mean square of the joint velocities the inverse Jacobian asked for before
    /// normalisation (end-effector modes only): large near singularities and joint limits.
    pub fn raw_joint_speed_mean_square(&self) -> Option<f32> {
        match self {
            Controller::EeVelocity(c) | Controller::EePosition(EePosition { inner: c, .. }) => {
                Some(c.raw_mean_square)
            }
            _ => None,
        }
    }
}
