//! End-effector position control (seed 001, III-C, eqs. 12–16): the action is a target
//! position (3, de-normalised from [-1, 1] to a workspace box) and orientation (a quaternion,
//! 4 components, normalised). A proportional controller turns the error into a twist —
//! v = (p_target − p) / dt and ω = 2 q̇ q⁻¹ with q̇ = (q_target q⁻¹ − 1) q / dt, i.e.
//! ω = 2 vec(q_target q⁻¹) / dt on the shorter arc — which damped least squares maps to joint
//! velocities exactly as in end-effector velocity control. Quaternions avoid the gimbal lock
//! of Euler angles.

use super::ee_velocity::EeVelocity;
use crate::robot::{RobotInstance, RobotModel};
use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector6};
use rapier3d::prelude::PhysicsWorld;

/// The end-effector position controller.
#[derive(Debug, Clone)]
pub struct EePosition {
    /// Corner of the target box with the smallest coordinates, m (world frame).
    pub workspace_min_m: [f32; 3],
    /// Corner with the largest coordinates, m.
    pub workspace_max_m: [f32; 3],
    /// Control period dt of eqs. 12 and 16, s.
    pub dt_s: f32,
    /// The velocity stage (damped least squares, normalisation, motors).
    pub inner: EeVelocity,
}

/// eq. 12 and 16: the twist (linear, angular; world frame) that closes the pose error in `dt`.
pub fn pose_error_twist(
    p: Vector3<f32>,
    q: UnitQuaternion<f32>,
    p_target: Vector3<f32>,
    q_target: UnitQuaternion<f32>,
    dt: f32,
) -> Vector6<f32> {
    let v = (p_target - p) / dt;
    let mut e = (q_target * q.inverse()).into_inner();
    if e.w < 0.0 {
        e = -e; // the shorter of the two arcs
    }
    let w = e.imag() * (2.0 / dt);
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

impl EePosition {
    /// The target pose of a normalised action (position clipped to [-1, 1]; a near-zero
    /// quaternion keeps the current orientation).
    pub fn target(
        &self,
        action: &[f32],
        current: UnitQuaternion<f32>,
    ) -> (Vector3<f32>, UnitQuaternion<f32>) {
        let c = |i: usize| action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0);
        let p = Vector3::from_fn(|i, _| {
            let (lo, hi) = (self.workspace_min_m[i], self.workspace_max_m[i]);
            lo + 0.5 * (c(i) + 1.0) * (hi - lo)
        });
        let raw = Quaternion::new(c(3), c(4), c(5), c(6));
        let q = if raw.norm() > 1e-3 {
            UnitQuaternion::from_quaternion(raw)
        } else {
            current
        };
        (p, q)
    }

    /// Sets the motors from a normalised action (7 components).
    pub fn apply(
        &mut self,
        action: &[f32],
        robot: &RobotInstance,
        model: &RobotModel,
        world: &mut PhysicsWorld,
    ) {
        let pose = robot.ee_pose(world);
        let (t, r) = (pose.translation, pose.rotation);
        let p = Vector3::new(t.x, t.y, t.z);
        let q = crate::robot::to_nalgebra(r);
        let (p_target, q_target) = self.target(action, q);
        let de = pose_error_twist(p, q, p_target, q_target, self.dt_s);
        let dtheta = self.inner.joint_velocities(&de, robot, model, world);
        robot.drive_velocities(world, model, dtheta.as_slice(), self.inner.motor_gain_per_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_twist_points_at_the_target_on_the_shorter_arc() {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1);
        let qt = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3);
        let tw = pose_error_twist(Vector3::zeros(), q, Vector3::new(0.02, 0.0, 0.0), qt, 0.02);
        assert!((tw[0] - 1.0).abs() < 1e-5 && tw[1].abs() < 1e-6);
        // 0.2 rad about z in 0.02 s ≈ 10 rad/s (2 sin(0.1) / 0.02 = 9.98).
        assert!((tw[5] - 9.983).abs() < 1e-2, "{tw}");
        // The same target given as −q gives the same twist.
        let neg = UnitQuaternion::new_unchecked(-qt.into_inner());
        let tw2 = pose_error_twist(Vector3::zeros(), q, Vector3::new(0.02, 0.0, 0.0), neg, 0.02);
        assert!((tw - tw2).norm() < 1e-4);
    }

    #[test]
    fn actions_map_into_the_workspace_box() {
        let model = RobotModel::load(None, "stick").unwrap();
        let c = EePosition {
            workspace_min_m: [-0.1, -0.2, 0.0],
            workspace_max_m: [0.1, 0.2, 0.2],
            dt_s: 0.02,
            inner: EeVelocity::new(&model, 0.2, 1.0, 0.01, 1.0, 50_000.0),
        };
        let id = UnitQuaternion::identity();
        let (p, q) = c.target(&[-1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], id);
        assert_eq!((p.x, p.y, p.z), (-0.1, 0.2, 0.1));
        assert_eq!(q, id, "a zero quaternion keeps the orientation");
        let (_, q) = c.target(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], id);
        assert!((q.into_inner().k - 1.0).abs() < 1e-6);
    }
}
