//! Rigid-body dynamics of the serial chain read from the URDF, in nalgebra and f64,
//! independent of the simulator: inverse dynamics by the recursive Newton–Euler algorithm
//! (Craig's outward/inward recursions), the gravity torques g(q) that gravity compensation
//! adds to a torque command, and the joint-space mass matrix M(q) (one column per unit joint
//! acceleration) that a safety filter needs to turn torques into accelerations.
//!
//! Every link rigidly attached (by fixed joints, on the chain or hanging off it) to the child
//! link of a revolute joint moves with that joint: its mass is lumped into that joint's body.
//! Links before the first revolute joint belong to the fixed base and carry no dynamics.

use nalgebra::{DMatrix, Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

/// The moving body after one revolute joint.
#[derive(Debug, Clone)]
pub struct DynamicsLink {
    /// URDF name of the joint.
    pub joint: String,
    /// Pose of the joint frame in the previous joint's moving frame (the base frame for the
    /// first joint), fixed joints in between folded in.
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Mass of everything that moves with this joint and no later one, kg.
    pub mass: f64,
    /// Its centre of mass in the joint's moving frame, m.
    pub com: Vector3<f64>,
    /// Its inertia tensor about that centre of mass, in the moving frame, kg·m².
    pub inertia: Matrix3<f64>,
}

/// Dynamics of the chain from the base to the end-effector.
#[derive(Debug, Clone)]
pub struct Dynamics {
    /// The moving bodies, base to tip.
    pub links: Vec<DynamicsLink>,
    /// Pose of the end-effector link in the last joint's moving frame.
    pub tip: Isometry3<f64>,
}

/// A URDF `<origin>`: translation, then fixed-axis roll about x, pitch about y, yaw about z.
pub(crate) fn urdf_isometry(origin: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = *origin.xyz;
    let [r, p, yaw] = *origin.rpy;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yaw),
    )
}

impl Dynamics {
    /// The dynamics of the chain from the root of `robot` to `ee_link`, or an error naming
    /// what is wrong (an inertial frame that is rotated, a revolute joint off the chain).
    pub fn from_urdf(robot: &urdf_rs::Robot, ee_link: &str) -> Result<Self, String> {
        let parent_joint = |link: &str| robot.joints.iter().find(|j| j.child.link == link);
        let is_revolute = |j: &urdf_rs::Joint| {
            matches!(
                j.joint_type,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous
            )
        };

        // The chain, base to tip.
        let mut chain = Vec::new();
        let mut link = ee_link.to_owned();
        while let Some(j) = parent_joint(&link) {
            if chain.len() > robot.joints.len() {
                return Err("the joint graph has a cycle".into());
            }
            chain.push(j);
            link = j.parent.link.clone();
        }
        chain.reverse();

        let mut links = Vec::new();
        let mut origin = Isometry3::identity();
        for j in &chain {
            origin *= urdf_isometry(&j.origin);
            if is_revolute(j) {
                let [x, y, z] = *j.axis.xyz;
                let axis = Unit::try_new(Vector3::new(x, y, z), 1e-12)
                    .ok_or_else(|| format!("joint {:?} has a zero axis", j.name))?;
                links.push(DynamicsLink {
                    joint: j.name.clone(),
                    origin,
                    axis,
                    mass: 0.0,
                    com: Vector3::zeros(),
                    inertia: Matrix3::zeros(),
                });
                origin = Isometry3::identity();
            }
        }

        let tip = origin;
        // Lump every link into the revolute joint nearest above it.
        // Per moving body: (mass, centre of mass, inertia about the link frame's axes) of
        // each link lumped into it.
        type Part = (f64, Vector3<f64>, Matrix3<f64>);
        let mut parts: Vec<Vec<Part>> = vec![Vec::new(); links.len()];
        for l in &robot.links {
            let inertial = &l.inertial;
            if inertial.mass.value == 0.0 {
                continue;
            }
            if inertial.origin.rpy.iter().any(|a| *a != 0.0) {
                return Err(format!(
                    "link {:?}: the <inertial> origin must have rpy=\"0 0 0\" (rapier3d-urdf \
                     ignores its rotation; give the inertia tensor in the link frame)",
                    l.name
                ));
            }
            let mut pose = Isometry3::identity();
            let mut cur = l.name.clone();
            let owner = loop {
                let Some(j) = parent_joint(&cur) else {
                    break None;
                };
                if is_revolute(j) {
                    break Some(j);
                }
                pose = urdf_isometry(&j.origin) * pose;
                cur = j.parent.link.clone();
            };
            let Some(owner) = owner else {
                continue; // part of the fixed base
            };
            let slot = links
                .iter()
                .position(|d| d.joint == owner.name)
                .ok_or_else(|| {
                    format!(
                        "link {:?} moves with joint {:?}, which is not on the path from the base to {ee_link:?}",
                        l.name, owner.name
                    )
                })?;
            let [cx, cy, cz] = *inertial.origin.xyz;
            let com = pose * nalgebra::Point3::new(cx, cy, cz);
            let i = &inertial.inertia;
            let local = Matrix3::new(
                i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
            );
            let r = pose.rotation.to_rotation_matrix();
            let rotated = r.matrix() * local * r.matrix().transpose();
            parts[slot].push((inertial.mass.value, com.coords, rotated));
        }
        for (link, parts) in links.iter_mut().zip(parts) {
            let mass: f64 = parts.iter().map(|p| p.0).sum();
            if mass <= 0.0 {
                continue;
            }
            let com = parts.iter().map(|p| p.1 * p.0).sum::<Vector3<f64>>() / mass;
            let mut inertia = Matrix3::zeros();
            for (m, c, i) in &parts {
                // Parallel axis theorem: I + m (|d|² E − d dᵀ).
                let d = c - com;
                inertia += i + (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * *m;
            }
            link.mass = mass;
            link.com = com;
            link.inertia = inertia;
        }
        Ok(Self { links, tip })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.links.len()
    }

    /// The joint torques that produce accelerations `qdd` at positions `q` and velocities
    /// `qd` under `gravity` (m/s², expressed in the base frame), N·m.
    pub fn inverse_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        gravity: Vector3<f64>,
    ) -> Vec<f64> {
        let n = self.dof();
        assert!(q.len() == n && qd.len() == n && qdd.len() == n);
        // Outward: velocities and accelerations of each moving frame, in that frame. The
        // base accelerates upward at g, which is gravity on every link.
        let mut rot = Vec::with_capacity(n);
        let mut pos = Vec::with_capacity(n);
        let mut forces = Vec::with_capacity(n);
        let mut moments = Vec::with_capacity(n);
        let (mut w, mut dw, mut a) = (Vector3::zeros(), Vector3::zeros(), -gravity);
        for (i, l) in self.links.iter().enumerate() {
            let t = l.origin * UnitQuaternion::from_axis_angle(&l.axis, q[i]);
            let r_inv = t.rotation.inverse();
            let p = t.translation.vector;
            let z = l.axis.into_inner();
            let w_in = r_inv * w;
            let a_next = r_inv * (a + dw.cross(&p) + w.cross(&w.cross(&p)));
            let w_next = w_in + z * qd[i];
            let dw_next = r_inv * dw + w_in.cross(&(z * qd[i])) + z * qdd[i];
            let a_com = a_next + dw_next.cross(&l.com) + w_next.cross(&w_next.cross(&l.com));
            forces.push(a_com * l.mass);
            moments.push(l.inertia * dw_next + w_next.cross(&(l.inertia * w_next)));
            rot.push(t.rotation);
            pos.push(p);
            (w, dw, a) = (w_next, dw_next, a_next);
        }
        // Inward: the force and moment each joint transmits, projected on its axis.
        let mut tau = vec![0.0; n];
        let (mut f, mut m) = (Vector3::zeros(), Vector3::zeros());
        for i in (0..n).rev() {
            let l = &self.links[i];
            let (f_child, m_child, p_child) = if i + 1 < n {
                (rot[i + 1] * f, rot[i + 1] * m, pos[i + 1])
            } else {
                (Vector3::zeros(), Vector3::zeros(), Vector3::zeros())
            };
            let f_i = f_child + forces[i];
            let m_i = moments[i] + m_child + l.com.cross(&forces[i]) + p_child.cross(&f_child);
            tau[i] = m_i.dot(&l.axis);
            (f, m) = (f_i, m_i);
        }
        tau
    }

    /// The end-effector's linear acceleration (base frame) at positions `q` and velocities
    /// `qd` with no joint acceleration: the J̇ q̇ term of ẍ = J q̈ + J̇ q̇, m/s².
    pub fn tip_bias_acceleration(&self, q: &[f64], qd: &[f64]) -> Vector3<f64> {
        // Outward recursion as in inverse_dynamics, without gravity and with q̈ = 0, all
        // quantities carried in the base frame.
        let mut pose = Isometry3::identity();
        let (mut w, mut dw, mut a) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        let mut origin = Vector3::zeros();
        for (i, l) in self.links.iter().enumerate() {
            let next = pose * l.origin * UnitQuaternion::from_axis_angle(&l.axis, q[i]);
            let p = next.translation.vector - origin;
            a += dw.cross(&p) + w.cross(&w.cross(&p));
            let z = next.rotation * l.axis.into_inner();
            dw += w.cross(&(z * qd[i]));
            w += z * qd[i];
            pose = next;
            origin = next.translation.vector;
        }
        let p = (pose * self.tip).translation.vector - origin;
        a + dw.cross(&p) + w.cross(&w.cross(&p))
    }

    /// g(q): the torques that hold the arm still at `q` against `gravity` (base frame).
    pub fn gravity_torques(&self, q: &[f64], gravity: Vector3<f64>) -> Vec<f64> {
        let zero = vec![0.0; self.dof()];
        self.inverse_dynamics(q, &zero, &zero, gravity)
    }

    /// M(q): the joint-space mass matrix, column j the torques of a unit acceleration of joint
    /// j from rest without gravity.
    pub fn mass_matrix(&self, q: &[f64]) -> DMatrix<f64> {
        let n = self.dof();
        let zero = vec![0.0; n];
        let mut m = DMatrix::zeros(n, n);
        let mut e = vec![0.0; n];
        for j in 0..n {
            e[j] = 1.0;
            let col = self.inverse_dynamics(q, &zero, &e, Vector3::zeros());
            e[j] = 0.0;
            for (i, v) in col.into_iter().enumerate() {
                m[(i, j)] = v;
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pendulum: one revolute joint about y, a point mass m at distance l along x.
    fn pendulum(m: f64, l: f64) -> urdf_rs::Robot {
        urdf_rs::read_from_string(&format!(
            r#"<robot name="p">
              <link name="base"/>
              <link name="arm"><inertial><origin xyz="{l} 0 0"/><mass value="{m}"/>
                <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
              <link name="tip"><inertial><origin xyz="0 0 0"/><mass value="{m}"/>
                <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
              <joint name="j" type="revolute"><parent link="base"/><child link="arm"/>
                <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
              <joint name="f" type="fixed"><parent link="arm"/><child link="tip"/>
                <origin xyz="{l} 0 0"/></joint>
            </robot>"#
        ))
        .unwrap()
    }

    #[test]
    fn a_pendulum_matches_its_closed_form() {
        // Two point masses m at l (the arm's own) and at l (the fixed tip): 2m at l.
        let (m, l, g) = (1.5, 0.4, 9.81);
        let d = Dynamics::from_urdf(&pendulum(m, l), "tip").unwrap();
        assert_eq!(d.dof(), 1);
        assert!((d.links[0].mass - 2.0 * m).abs() < 1e-12);
        let gravity = Vector3::new(0.0, 0.0, -g);
        for q in [0.0, 0.5, -1.2] {
            // Horizontal at q = 0; rotating about +y lowers the mass for q > 0.
            let tau = d.gravity_torques(&[q], gravity)[0];
            let expected = -2.0 * m * g * l * f64::cos(q);
            assert!((tau - expected).abs() < 1e-9, "q {q}: {tau} vs {expected}");
            let inertia = d.mass_matrix(&[q])[(0, 0)];
            assert!((inertia - 2.0 * m * l * l).abs() < 1e-12);
            // With velocity, a point mass on a circle needs no extra torque about the axis.
            let full = d.inverse_dynamics(&[q], &[2.0], &[3.0], gravity)[0];
            assert!((full - (expected + 2.0 * m * l * l * 3.0)).abs() < 1e-9);
        }
    }

    #[test]
    fn the_mass_matrix_is_symmetric_positive_definite_and_matches_the_energy() {
        let robot = urdf_rs::read_from_string(crate::robot::PANDA_URDF).unwrap();
        let d = Dynamics::from_urdf(&robot, "panda_tcp").unwrap();
        assert_eq!(d.dof(), 7);
        let q = [0.3, -0.5, 0.2, -2.0, 0.4, 1.8, 0.7];
        let m = d.mass_matrix(&q);
        assert!((&m - m.transpose()).amax() < 1e-10, "{m}");
        assert!(m.clone().cholesky().is_some(), "{m}");
        // τ = M qdd + C(q, qd) qd + g: inverse dynamics is affine in qdd with slope M.
        let qd = [0.5, -0.3, 0.2, 0.1, -0.4, 0.6, 0.2];
        let qdd = [1.0, 0.5, -0.5, 0.2, 0.3, -0.1, 0.4];
        let g = Vector3::new(0.0, 0.0, -9.81);
        let zero = [0.0; 7];
        let a = d.inverse_dynamics(&q, &qd, &qdd, g);
        let b = d.inverse_dynamics(&q, &qd, &zero, g);
        let mq = &m * nalgebra::DVector::from_column_slice(&qdd);
        for i in 0..7 {
            assert!((a[i] - b[i] - mq[i]).abs() < 1e-9);
        }
        // Power balance: with no gravity, qdᵀ τ(q, qd, 0) = ½ qdᵀ Ṁ qd (the Coriolis terms
        // do no work beyond the change of kinetic energy at constant qd).
        let h = 1e-6;
        let q_next: Vec<f64> = q.iter().zip(&qd).map(|(q, v)| q + h * v).collect();
        let m_dot = (d.mass_matrix(&q_next) - &m) / h;
        let v = nalgebra::DVector::from_column_slice(&qd);
        let c = d.inverse_dynamics(&q, &qd, &zero, Vector3::zeros());
        let power: f64 = c.iter().zip(&qd).map(|(t, v)| t * v).sum();
        let expected = 0.5 * (v.transpose() * m_dot * &v)[(0, 0)];
        assert!(
            (power - expected).abs() < 1e-4 * expected.abs().max(1.0),
            "{power} vs {expected}"
        );
    }

    #[test]
    fn the_tip_bias_acceleration_is_the_derivative_of_the_jacobian() {
        let model =
            crate::robot::RobotModel::load_or(None, crate::robot::Builtin::Panda, "panda_tcp")
                .unwrap();
        let d = &model.dynamics;
        let q = [0.3f64, -0.5, 0.2, -2.0, 0.4, 1.8, 0.7];
        let qd = [0.5f64, -0.3, 0.2, 0.4, -0.4, 0.6, 0.2];
        // x(t) along q(t) = q + t qd: ẍ(0) = J̇ q̇ by central differences of the position.
        let x = |t: f64| {
            let qt: Vec<f32> = q.iter().zip(&qd).map(|(q, v)| (q + t * v) as f32).collect();
            let p = model.chain.forward(&qt).translation.vector;
            Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z))
        };
        let h = 1e-2;
        let fd = (x(h) - x(0.0) * 2.0 + x(-h)) / (h * h);
        let bias = d.tip_bias_acceleration(&q, &qd);
        assert!(
            (fd - bias).norm() < 1e-2 * bias.norm().max(0.1),
            "{fd} vs {bias}"
        );
    }

    #[test]
    fn a_rotated_inertial_frame_is_refused_by_name() {
        let text = crate::robot::PANDA_URDF.replacen(
            r#"<origin xyz="0.003875 0.002081 -0.04762" rpy="0 0 0"/>"#,
            r#"<origin xyz="0.003875 0.002081 -0.04762" rpy="0 0.1 0"/>"#,
            1,
        );
        let robot = urdf_rs::read_from_string(&text).unwrap();
        let e = Dynamics::from_urdf(&robot, "panda_tcp").unwrap_err();
        assert!(e.contains("panda_link1") && e.contains("rpy"), "{e}");
    }
}
