//! `armrl robot inspect`: what a robot model means at one configuration — every link's pose
//! as rapier places it, the end-effector pose from the nalgebra kinematics beside rapier's,
//! the Jacobian, the gravity torques g(q) and the mass matrix M(q) — as one JSON document,
//! so that someone bringing their own URDF can check it against their robot's datasheet.

use super::{RobotInstance, RobotModel};
use rapier3d::prelude::{PhysicsWorld, Pose, Vector};
use serde_json::{Value, json};

fn pose_json(position: [f32; 3], rotation_xyzw: [f32; 4]) -> Value {
    json!({ "position_m": position, "rotation_xyzw": rotation_xyzw })
}

/// The report for joint positions `q` (rad) with gravity `gravity` (m/s², world frame, the
/// base at the origin unrotated).
pub fn inspect(model: &RobotModel, q: &[f32], gravity: [f32; 3]) -> Result<Value, String> {
    if q.len() != model.dof() {
        return Err(format!(
            "the robot has {} joints ({}) but {} positions were given",
            model.dof(),
            model
                .joints
                .iter()
                .map(|j| j.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            q.len()
        ));
    }
    for (v, j) in q.iter().zip(&model.joints) {
        if !v.is_finite() {
            return Err(format!("joint {:?}: position {v} is not a number", j.name));
        }
    }
    let mut world = PhysicsWorld::new();
    let robot: RobotInstance = model.insert(&mut world, Pose::IDENTITY);
    robot.set_positions(&mut world, q);

    let links: Vec<Value> = model
        .link_names
        .iter()
        .zip(&robot.link_bodies)
        .map(|(name, &b)| {
            let p = world.bodies[b].position();
            let mut v = pose_json(
                p.translation.into(),
                [p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w],
            );
            v["name"] = json!(name);
            v
        })
        .collect();

    let (jac, ee) = model.chain.jacobian(q);
    let ee_rapier = robot.ee_pose(&world);
    let r = ee.rotation;
    let gap_m = (Vector::new(ee.translation.x, ee.translation.y, ee.translation.z)
        - ee_rapier.translation)
        .length();
    let q64: Vec<f64> = q.iter().map(|&x| f64::from(x)).collect();
    let [gx, gy, gz] = gravity.map(f64::from);
    let g = model
        .dynamics
        .gravity_torques(&q64, nalgebra::Vector3::new(gx, gy, gz));
    let m = model.dynamics.mass_matrix(&q64);
    let singular = jac.clone().svd(false, false).singular_values;

    Ok(json!({
        "robot": model.source_name,
        "dof": model.dof(),
        "joints": model.joints.iter().zip(q).map(|(j, q)| json!({
            "name": j.name,
            "position_rad": q,
            "lower_rad": j.lower,
            "upper_rad": j.upper,
            "velocity_limit_rad_s": j.velocity,
            "effort_limit_n_m": j.effort,
        })).collect::<Vec<_>>(),
        "links": links,
        "end_effector": {
            "link": model.link_names[model.ee_link],
            "kinematics": pose_json(
                [ee.translation.x, ee.translation.y, ee.translation.z],
                [r.i, r.j, r.k, r.w],
            ),
            "rapier": pose_json(
                ee_rapier.translation.into(),
                [ee_rapier.rotation.x, ee_rapier.rotation.y, ee_rapier.rotation.z, ee_rapier.rotation.w],
            ),
            "kinematics_vs_rapier_m": gap_m,
        },
        "jacobian": {
            "frame": "base; rows vx vy vz wx wy wz, one column per joint",
            "rows": (0..6).map(|i| (0..jac.ncols()).map(|k| jac[(i, k)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "singular_values": singular.iter().collect::<Vec<_>>(),
        },
        "gravity_m_s2": gravity,
        "gravity_torques_n_m": g,
        "mass_matrix_kg_m2": (0..m.nrows()).map(|i| (0..m.ncols()).map(|k| m[(i, k)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "links_mass_kg": model.dynamics.links.iter().map(|l| json!({
            "after_joint": l.joint,
            "mass_kg": l.mass,
            "com_m": [l.com.x, l.com.y, l.com.z],
        })).collect::<Vec<_>>(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Builtin;

    #[test]
    fn the_report_agrees_with_itself_and_names_bad_input() {
        let m = RobotModel::load_or(None, Builtin::Panda, "panda_tcp").unwrap();
        let q = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8];
        let r = inspect(&m, &q, [0.0, 0.0, -9.81]).unwrap();
        assert_eq!(r["dof"], 7);
        assert_eq!(r["links"].as_array().unwrap().len(), m.link_names.len());
        assert!(
            r["end_effector"]["kinematics_vs_rapier_m"]
                .as_f64()
                .unwrap()
                < 1e-5,
            "{r}"
        );
        assert_eq!(r["jacobian"]["rows"].as_array().unwrap().len(), 6);
        // Joint 1 is vertical: gravity does no work on it.
        assert!(r["gravity_torques_n_m"][0].as_f64().unwrap().abs() < 1e-9);
        let e = inspect(&m, &q[..6], [0.0, 0.0, -9.81]).unwrap_err();
        assert!(
            e.contains("7 joints") && e.contains("panda_joint1") && e.contains('6'),
            "{e}"
        );
        let e = inspect(&m, &[f32::NAN; 7], [0.0, 0.0, -9.81]).unwrap_err();
        assert!(e.contains("panda_joint1"), "{e}");
    }
}
