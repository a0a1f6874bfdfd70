//! Joint velocity control (seed 001, III-C): the action is a target velocity per joint,
//! de-normalised from [-1, 1] to ±`max_speed_rad_s` (capped by each joint's URDF velocity
//! limit) and tracked by rapier's joint velocity motors (the PD controller of the paper).

use crate::robot::{RobotInstance, RobotModel};
use rapier3d::prelude::PhysicsWorld;

/// The joint velocity controller.
#[derive(Debug, Clone)]
pub struct JointVelocity {
    /// Speed of each joint at action ±1, rad/s.
    pub scale_rad_s: Vec<f32>,
    /// Motor gain, 1/s: commanded acceleration per unit of velocity error.
    pub gain_per_s: f32,
    target: Vec<f32>,
}

impl JointVelocity {
    /// A controller for `model`.
    pub fn new(model: &RobotModel, max_speed_rad_s: f32, gain_per_s: f32) -> Self {
        Self {
            scale_rad_s: model
                .joints
                .iter()
                .map(|j| max_speed_rad_s.min(j.velocity))
                .collect(),
            gain_per_s,
            target: vec![0.0; model.dof()],
        }
    }

    /// Sets the motors from a normalised action (clipped to [-1, 1]).
    pub fn apply(
        &mut self,
        action: &[f32],
        robot: &RobotInstance,
        model: &RobotModel,
        world: &mut PhysicsWorld,
    ) {
        for ((t, &a), s) in self.target.iter_mut().zip(action).zip(&self.scale_rad_s) {
            *t = a.clamp(-1.0, 1.0) * s;
        }
        robot.drive_velocities(world, model, &self.target, self.gain_per_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_are_clipped_and_scaled_per_joint() {
        let model = RobotModel::load(None, "stick").unwrap();
        let c = JointVelocity::new(&model, 1.0, 50.0);
        assert!(c.scale_rad_s.iter().all(|&s| s == 1.0));
        let c = JointVelocity::new(&model, 100.0, 50.0);
        assert_eq!(c.scale_rad_s[0], model.joints[0].velocity);
    }
}
