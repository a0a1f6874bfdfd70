//! Joint position control (seed 001, III-C): the action is a target position per joint,
//! de-normalised from [-1, 1] to the joint's range, and reached by rapier's joint motors as
//! a PD controller (stiffness and damping in acceleration units, torque capped at the
//! joint's effort limit).

use crate::robot::{RobotInstance, RobotModel};
use rapier3d::prelude::PhysicsWorld;

/// The joint position controller.
#[derive(Debug, Clone)]
pub struct JointPosition {
    /// Proportional gain, 1/s².
    pub stiffness: f32,
    /// Derivative gain, 1/s.
    pub damping: f32,
    target: Vec<f32>,
}

impl JointPosition {
    /// A controller for `model`.
    pub fn new(model: &RobotModel, stiffness: f32, damping: f32) -> Self {
        Self {
            stiffness,
            damping,
            target: model.joints.iter().map(|j| j.mid()).collect(),
        }
    }

    /// The joint targets of the last action, rad.
    pub fn target(&self) -> &[f32] {
        &self.target
    }

    /// Sets the motors from a normalised action (clipped to [-1, 1]).
    pub fn apply(
        &mut self,
        action: &[f32],
        robot: &RobotInstance,
        model: &RobotModel,
        world: &mut PhysicsWorld,
    ) {
        for ((t, &a), j) in self.target.iter_mut().zip(action).zip(&model.joints) {
            *t = j.mid() + a.clamp(-1.0, 1.0) * 0.5 * (j.upper - j.lower);
        }
        self.drive(robot, model, world);
    }

    /// Holds the joints at `q` (rad).
    pub fn hold(
        &mut self,
        q: &[f32],
        robot: &RobotInstance,
        model: &RobotModel,
        world: &mut PhysicsWorld,
    ) {
        self.target.copy_from_slice(q);
        self.drive(robot, model, world);
    }

    fn drive(&self, robot: &RobotInstance, model: &RobotModel, world: &mut PhysicsWorld) {
        robot.drive_positions(world, model, &self.target, self.stiffness, self.damping);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_map_onto_the_joint_ranges() {
        let model = RobotModel::load(None, "stick").unwrap();
        let mut world = PhysicsWorld::new();
        let robot = model.insert(&mut world, rapier3d::prelude::Pose::IDENTITY);
        let mut c = JointPosition::new(&model, 400.0, 40.0);
        c.apply(
            &[-1.0, 1.0, 0.0, 2.0, -0.5, 0.5],
            &robot,
            &model,
            &mut world,
        );
        let j = &model.joints;
        assert_eq!(c.target()[0], j[0].lower);
        assert_eq!(c.target()[1], j[1].upper);
        assert_eq!(c.target()[2], j[2].mid());
        assert_eq!(c.target()[3], j[3].upper, "clipped");
    }
}
