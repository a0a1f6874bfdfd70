//! Joint position control (seed 001, III-C): the action is a target position per joint,
//! de-normalised from [-1, 1] to the joint's range, and reached by rapier's joint motors as
//! a PD controller (stiffness and damping in acceleration units, torque capped at the
//! joint's effort limit).
//!
//! As in a real arm's position interface (and MuJoCo's position actuators with a bounded
//! control rate), the PD controller does not chase a target that jumps across the range:
//! it tracks a reference that moves toward the target at most `max_speed_rad_s` (capped by the URDF velocity limit), with that
//! speed as velocity feed-forward. Without this bound a policy that flips its targets from
//! one limit to the other each step whips the light wrist links to several m/s at the tip
//! and fires the object off the table.

use crate::robot::{RobotInstance, RobotModel};
use rapier3d::prelude::PhysicsWorld;

/// The joint position controller.
#[derive(Debug, Clone)]
pub struct JointPosition {
    /// Proportional gain, 1/s².
    pub stiffness: f32,
    /// Derivative gain, 1/s.
    pub damping: f32,
    /// Fastest the reference of each joint moves toward its target, rad/s.
    pub max_speed_rad_s: Vec<f32>,
    /// Control period, s.
    pub dt_s: f32,
    target: Vec<f32>,
    reference: Vec<f32>,
    reference_speed: Vec<f32>,
}

impl JointPosition {
    /// A controller for `model` run every `dt_s` seconds.
    pub fn new(
        model: &RobotModel,
        stiffness: f32,
        damping: f32,
        max_speed_rad_s: f32,
        dt_s: f32,
    ) -> Self {
        let mid: Vec<f32> = model.joints.iter().map(|j| j.mid()).collect();
        Self {
            stiffness,
            damping,
            max_speed_rad_s: model
                .joints
                .iter()
                .map(|j| max_speed_rad_s.min(j.velocity))
                .collect(),
            dt_s,
            reference: mid.clone(),
            reference_speed: vec![0.0; mid.len()],
            target: mid,
        }
    }

    /// The joint targets of the last action, rad.
    pub fn target(&self) -> &[f32] {
        &self.target
    }

    /// The PD controller's reference now, rad.
    pub fn reference(&self) -> &[f32] {
        &self.reference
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
        for (((r, v), t), speed) in self
            .reference
            .iter_mut()
            .zip(&mut self.reference_speed)
            .zip(&self.target)
            .zip(&self.max_speed_rad_s)
        {
            let step = speed * self.dt_s;
            let d = (t - *r).clamp(-step, step);
            *r += d;
            *v = d / self.dt_s;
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
        self.reference.copy_from_slice(q);
        self.reference_speed.fill(0.0);
        self.drive(robot, model, world);
    }

    fn drive(&self, robot: &RobotInstance, model: &RobotModel, world: &mut PhysicsWorld) {
        robot.drive_positions(
            world,
            model,
            &self.reference,
            &self.reference_speed,
            self.stiffness,
            self.damping,
        );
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
        let mut c = JointPosition::new(&model, 400.0, 40.0, 1.0, 0.02);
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
        // The reference moves 1 rad/s × 20 ms toward each target, and no further.
        let mid: Vec<f32> = j.iter().map(|j| j.mid()).collect();
        assert!((c.reference()[0] - (mid[0] - 0.02)).abs() < 1e-6);
        assert!((c.reference()[1] - (mid[1] + 0.02)).abs() < 1e-6);
        assert_eq!(c.reference()[2], mid[2]);
        for _ in 0..1000 {
            c.apply(
                &[-1.0, 1.0, 0.0, 2.0, -0.5, 0.5],
                &robot,
                &model,
                &mut world,
            );
        }
        assert_eq!(c.reference()[0], j[0].lower, "reaches the target and stays");
    }
}
