//! End-to-end tests of `armrl robot inspect`: the real binary on the built-in Panda and on
//! URDF files a user could bring, good and broken.

use armrl_tests::{armrl_bin, scratch, workspace};
use std::process::Command;

fn inspect(args: &[&str]) -> std::process::Output {
    Command::new(armrl_bin())
        .args(["robot", "inspect"])
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn inspect_prints_kinematics_and_dynamics_that_agree_with_rapier() {
    let out = inspect(&["panda", "--q", "0,-0.3,0,-2.2,0,2,0.8"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["dof"], 7);
    assert!(
        r["end_effector"]["kinematics_vs_rapier_m"]
            .as_f64()
            .unwrap()
            < 1e-5
    );
    // The tool centre point of this pose is in front of the robot, about 41 cm up.
    let p = &r["end_effector"]["kinematics"]["position_m"];
    assert!((p[0].as_f64().unwrap() - 0.484).abs() < 0.01, "{p}");
    assert!((p[2].as_f64().unwrap() - 0.413).abs() < 0.01, "{p}");
    // Joint 1 is vertical, joint 2 carries the arm.
    let g = &r["gravity_torques_n_m"];
    assert!(
        g[0].as_f64().unwrap().abs() < 1e-9 && g[1].as_f64().unwrap().abs() > 1.0,
        "{g}"
    );
    assert_eq!(r["mass_matrix_kg_m2"].as_array().unwrap().len(), 7);

    // A file works the same, with the end-effector named.
    let urdf = workspace().join("actor/assets/panda.urdf");
    let out = inspect(&[
        urdf.to_str().unwrap(),
        "--ee",
        "camera",
        "--q",
        "0,0,0,-1,0,1,0",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn inspect_names_what_is_wrong() {
    let err = |out: std::process::Output| {
        assert_eq!(out.status.code(), Some(1));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = err(inspect(&["panda", "--q", "0,1"]));
    assert!(e.contains("7 joints") && e.contains("2 positions"), "{e}");

    let dir = scratch("inspect");
    let urdf = workspace().join("actor/assets/panda.urdf");
    let e = err(inspect(&[urdf.to_str().unwrap(), "--q", "0,0,0,-1,0,1,0"]));
    assert!(
        e.contains("several leaf links") && e.contains("--ee"),
        "{e}"
    );

    // A URDF whose end-effector has no path of joints to the base.
    let broken = dir.join("broken.urdf");
    std::fs::write(
        &broken,
        r#"<robot name="b"><link name="base"/><link name="tip"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link></robot>"#,
    )
    .unwrap();
    let e = err(inspect(&[
        broken.to_str().unwrap(),
        "--ee",
        "tip",
        "--q",
        "0",
    ]));
    assert!(e.contains("broken.urdf"), "{e}");
    let e = err(inspect(&[
        dir.join("missing.urdf").to_str().unwrap(),
        "--ee",
        "x",
        "--q",
        "0",
    ]));
    assert!(e.contains("missing.urdf"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}
