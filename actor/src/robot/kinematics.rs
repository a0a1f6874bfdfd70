//! Kinematics of a serial chain read from the URDF, in nalgebra: forward kinematics and the
//! geometric Jacobian of the end-effector, independent of the simulator (so controllers and
//! tests can check one against the other).

use nalgebra::{Isometry3, Matrix6xX, Point3, Unit, UnitQuaternion, Vector3};

/// One joint of the chain from the base link to the end-effector link.
#[derive(Debug, Clone)]
pub struct ChainJoint {
    /// URDF name.
    pub name: String,
    /// Pose of the joint frame in the parent link frame (the URDF `<origin>`).
    pub origin: Isometry3<f32>,
    /// Rotation axis in the joint frame, for a revolute joint; `None` for a fixed one.
    pub axis: Option<Unit<Vector3<f32>>>,
}

/// The serial chain base → end-effector.
#[derive(Debug, Clone)]
pub struct Chain {
    /// Joints in order from the base.
    pub joints: Vec<ChainJoint>,
}

/// A URDF `<origin>` as an f32 isometry (computed in f64, then rounded once).
fn isometry(origin: &urdf_rs::Pose) -> Isometry3<f32> {
    super::dynamics::urdf_isometry(origin).cast::<f32>()
}

impl Chain {
    /// The chain from the root of `robot` to `ee_link`, or an error naming what is missing.
    pub fn from_urdf(robot: &urdf_rs::Robot, ee_link: &str) -> Result<Self, String> {
        let mut joints = Vec::new();
        let mut link = ee_link.to_owned();
        while let Some(j) = robot.joints.iter().find(|j| j.child.link == link) {
            if joints.len() > robot.joints.len() {
                return Err("the joint graph has a cycle".into());
            }
            let axis = match j.joint_type {
                urdf_rs::JointType::Fixed => None,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    let [x, y, z] = *j.axis.xyz;
                    let v = Vector3::new(x as f32, y as f32, z as f32);
                    Some(
                        Unit::try_new(v, 1e-9)
                            .ok_or_else(|| format!("joint {:?} has a zero axis", j.name))?,
                    )
                }
                ref other => {
                    return Err(format!(
                        "joint {:?} is {other:?}; only revolute and fixed joints are supported",
                        j.name
                    ));
                }
            };
            joints.push(ChainJoint {
                name: j.name.clone(),
                origin: isometry(&j.origin),
                axis,
            });
            link = j.parent.link.clone();
        }
        if joints.is_empty() {
            return Err(format!("no joint leads to link {ee_link:?}"));
        }
        joints.reverse();
        Ok(Self { joints })
    }

    /// Number of revolute joints.
    pub fn dof(&self) -> usize {
        self.joints.iter().filter(|j| j.axis.is_some()).count()
    }

    /// Pose of the end-effector link in the base frame for joint positions `q`.
    pub fn forward(&self, q: &[f32]) -> Isometry3<f32> {
        let mut t = Isometry3::identity();
        let mut i = 0;
        for j in &self.joints {
            t *= j.origin;
            if let Some(axis) = j.axis {
                t *= UnitQuaternion::from_axis_angle(&axis, q[i]);
                i += 1;
            }
        }
        t
    }

    /// The geometric Jacobian (6 × dof, rows: linear velocity, then angular velocity, both in
    /// the base frame) of the end-effector origin at `q`, and the end-effector pose.
    pub fn jacobian(&self, q: &[f32]) -> (Matrix6xX<f32>, Isometry3<f32>) {
        let mut frames = Vec::with_capacity(self.dof());
        let mut t = Isometry3::identity();
        let mut i = 0;
        for j in &self.joints {
            t *= j.origin;
            if let Some(axis) = j.axis {
                frames.push((t.translation.vector, t.rotation * axis.into_inner()));
                t *= UnitQuaternion::from_axis_angle(&axis, q[i]);
                i += 1;
            }
        }
        let p_ee = t.translation.vector;
        let mut jac = Matrix6xX::zeros(frames.len());
        for (c, (p, z)) in frames.iter().enumerate() {
            let v = z.cross(&(p_ee - p));
            jac.fixed_view_mut::<3, 1>(0, c).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, c).copy_from(z);
        }
        (jac, t)
    }

    /// The end-effector position for `q`, in the base frame.
    pub fn position(&self, q: &[f32]) -> Point3<f32> {
        self.forward(q) * Point3::origin()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{RobotModel, UR5_STICK_URDF};
    use rapier3d::prelude::*;

    fn chain() -> Chain {
        let robot = urdf_rs::read_from_string(UR5_STICK_URDF).unwrap();
        Chain::from_urdf(&robot, "stick").unwrap()
    }

    const QS: [[f32; 6]; 3] = [
        [0.0, -std::f32::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0],
        [0.3, -1.2, 0.5, -0.4, 0.2, 0.1],
        [-0.245, -1.398, 2.214, -2.386, -1.571, -1.816],
    ];

    #[test]
    fn forward_kinematics_matches_rapiers_link_poses() {
        let c = chain();
        assert_eq!(c.dof(), 6);
        let model = RobotModel::load(None, "stick").unwrap();
        let base = Vector::new(-0.45, 0.1, 0.0);
        let mut world = PhysicsWorld::new();
        let robot = model.insert(&mut world, Pose::from_translation(base));
        for q in QS {
            robot.set_positions(&mut world, &q);
            let p = robot.ee_pose(&world);
            let ours = c.forward(&q);
            let t = ours.translation.vector;
            let d = Vector::new(t.x, t.y, t.z) + base - p.translation;
            assert!(d.length() < 1e-4, "q {q:?}: position differs by {d:?}");
            // Same orientation: the stick axis (+y) and +x agree.
            for axis in [nalgebra::Vector3::y(), nalgebra::Vector3::x()] {
                let a = ours.rotation * axis;
                let b = p.rotation * Vector::new(axis.x, axis.y, axis.z);
                assert!((Vector::new(a.x, a.y, a.z) - b).length() < 1e-4, "q {q:?}");
            }
        }
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let c = chain();
        for q in QS {
            let (jac, _) = c.jacobian(&q);
            let h = 1e-3;
            for i in 0..6 {
                let (mut qp, mut qm) = (q, q);
                qp[i] += h;
                qm[i] -= h;
                let dp = (c.position(&qp) - c.position(&qm)) / (2.0 * h);
                let (rp, rm) = (c.forward(&qp).rotation, c.forward(&qm).rotation);
                let dw = (rp * rm.inverse()).scaled_axis() / (2.0 * h);
                for r in 0..3 {
                    assert!(
                        (jac[(r, i)] - dp[r]).abs() < 2e-3,
                        "q {q:?} joint {i} row {r}"
                    );
                    assert!(
                        (jac[(3 + r, i)] - dw[r]).abs() < 2e-3,
                        "q {q:?} joint {i} row {}",
                        3 + r
                    );
                }
            }
        }
    }

    #[test]
    fn a_missing_link_is_named() {
        let robot = urdf_rs::read_from_string(UR5_STICK_URDF).unwrap();
        let e = Chain::from_urdf(&robot, "gripper").unwrap_err();
        assert!(e.contains("gripper"), "{e}");
    }
}
