//! End-effector velocity control (seed 001, II-D and III-C): the action is a twist of the
//! end-effector (linear, angular), mapped to joint velocities by damped least squares
//! `dθ = Jᵀ (J Jᵀ + λ² I)⁻¹ de` (eq. 9), then normalised so the largest joint velocity is
//! `max_joint_speed_rad_s` (eq. 10–11), and tracked by the joint velocity motors.
//!
//! The mean square of dθ *before* normalisation is kept: it grows near singularities and
//! joint limits and feeds the singularity penalty of eq. 18.

use super::dls::{damped_least_squares, normalise_largest};
use super::qp_ik::{JointBounds, QpIk};
use crate::robot::{RobotInstance, RobotModel};
use nalgebra::{DVector, Vector6};
use rapier3d::prelude::PhysicsWorld;

/// The end-effector velocity controller.
#[derive(Debug, Clone)]
pub struct EeVelocity {
    /// Linear speed at action ±1, m/s.
    pub max_linear_m_s: f32,
    /// Angular speed at action ±1, rad/s.
    pub max_angular_rad_s: f32,
    /// Damping λ of the least squares.
    pub lambda: f32,
    /// Largest joint speed after normalisation, rad/s.
    pub max_joint_speed_rad_s: f32,
    /// Gain of the joint velocity motors, 1/s.
    pub motor_gain_per_s: f32,
    /// Mean square of the last dθ before normalisation, (rad/s)².
    pub raw_mean_square: f32,
    /// The constrained QP that replaces DLS + normalisation, when chosen (`ik: qp`).
    pub qp: Option<QpIk>,
    q: Vec<f32>,
}

impl EeVelocity {
    /// A controller for `model`.
    pub fn new(
        model: &RobotModel,
        max_linear_m_s: f32,
        max_angular_rad_s: f32,
        lambda: f32,
        max_joint_speed_rad_s: f32,
        motor_gain_per_s: f32,
    ) -> Self {
        Self {
            max_linear_m_s,
            max_angular_rad_s,
            lambda,
            max_joint_speed_rad_s,
            motor_gain_per_s,
            raw_mean_square: 0.0,
            qp: None,
            q: vec![0.0; model.dof()],
        }
    }

    /// Uses the constrained QP (position and velocity limits) instead of DLS + normalisation.
    pub fn with_qp(mut self, qp: QpIk) -> Self {
        self.qp = Some(qp);
        self
    }

    /// Joint velocities for a twist `de` (world frame) at the robot's current joints.
    pub fn joint_velocities(
        &mut self,
        de: &Vector6<f32>,
        robot: &RobotInstance,
        model: &RobotModel,
        world: &PhysicsWorld,
    ) -> DVector<f32> {
        robot.positions(world, &mut self.q);
        let (jac, _) = model.chain.jacobian(&self.q);
        // The chain's Jacobian is in the base frame: express the twist there.
        let r = robot.base_rotation(world);
        let lin = r.inverse_transform_vector(&de.fixed_rows::<3>(0).into_owned());
        let ang = r.inverse_transform_vector(&de.fixed_rows::<3>(3).into_owned());
        let de_base = Vector6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z);
        let mut dtheta = damped_least_squares(&jac, &de_base, self.lambda);
        // Eq. 18 penalises the unconstrained inverse-Jacobian solution in both variants: it is
        // what grows near singularities, whatever the limits then make of it.
        self.raw_mean_square = dtheta.norm_squared() / dtheta.len().max(1) as f32;
        match &mut self.qp {
            None => normalise_largest(&mut dtheta, self.max_joint_speed_rad_s),
            Some(qp) => {
                let bounds: Vec<JointBounds> = model
                    .joints
                    .iter()
                    .map(|j| JointBounds {
                        lower: j.lower,
                        upper: j.upper,
                        speed: self.max_joint_speed_rad_s.min(j.velocity),
                    })
                    .collect();
                dtheta = qp.solve(&jac, &de_base, &self.q, &bounds);
            }
        }
        dtheta
    }

    /// Sets the motors from a normalised action (6 components, clipped to [-1, 1]).
    pub fn apply(
        &mut self,
        action: &[f32],
        robot: &RobotInstance,
        model: &RobotModel,
        world: &mut PhysicsWorld,
    ) {
        let c = |i: usize| action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0);
        let (v, w) = (self.max_linear_m_s, self.max_angular_rad_s);
        let de = Vector6::new(c(0) * v, c(1) * v, c(2) * v, c(3) * w, c(4) * w, c(5) * w);
        let dtheta = self.joint_velocities(&de, robot, model, world);
        robot.drive_velocities(world, model, dtheta.as_slice(), self.motor_gain_per_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_twist_moves_the_end_effector_in_its_direction() {
        let model = RobotModel::load(None, "stick").unwrap();
        let mut world = PhysicsWorld::new();
        let robot = model.insert(&mut world, rapier3d::prelude::Pose::IDENTITY);
        robot.set_positions(&mut world, &[0.3, -1.2, 1.2, -1.5, -1.5, 0.1]);
        let mut c = EeVelocity::new(&model, 0.1, 1.0, 0.01, 1.0, 50_000.0);
        let de = Vector6::new(0.0, 0.0, -0.1, 0.0, 0.0, 0.0);
        let dtheta = c.joint_velocities(&de, &robot, &model, &world);
        let mut q = vec![0.0; 6];
        robot.positions(&world, &mut q);
        let (jac, _) = model.chain.jacobian(&q);
        let v = &jac * &dtheta;
        // Mostly downward, after normalisation.
        assert!(
            v[2] < 0.0 && v[2].abs() > 5.0 * v[0].abs().max(v[1].abs()),
            "{v}"
        );
        assert!((dtheta.amax() - 1.0).abs() < 1e-5);
        assert!(c.raw_mean_square > 0.0);
    }
}
