//! A scripted push of the cube, to measure how faithfully a choice of physics settings
//! simulates the contact between the stick and the object: penetration, lift, and where the
//! cube ends up compared with a fine-stepped reference. `armrl bench env` tabulates it; the
//! tests below hold the default settings to it.

use crate::env::Env;
use crate::env::pusher::{Pusher, PusherConfig, PusherError};

/// What a scripted push tells about the contacts.
#[derive(Debug, Clone, Copy)]
pub struct PushProbe {
    /// Deepest overlap of the cube with the table or the stick during the push, m.
    pub max_penetration_m: f32,
    /// The cube's final centre.
    pub final_xy: [f32; 2],
    /// Largest height of the cube's centre above its resting height, m.
    pub max_lift_m: f32,
}

/// Physics settings of one row of the contact table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Physics {
    /// Physics steps per control step.
    pub substeps: u32,
    /// Solver substeps per physics step.
    pub solver_iterations: u32,
    /// PGS iterations per solver substep.
    pub pgs_iterations: u32,
}

impl Physics {
    pub fn of(cfg: &PusherConfig) -> Self {
        Self {
            substeps: cfg.physics_substeps,
            solver_iterations: cfg.physics_solver_iterations,
            pgs_iterations: cfg.physics_pgs_iterations,
        }
    }

    pub fn apply(self, cfg: PusherConfig) -> PusherConfig {
        PusherConfig {
            physics_substeps: self.substeps,
            physics_solver_iterations: self.solver_iterations,
            physics_pgs_iterations: self.pgs_iterations,
            ..cfg
        }
    }
}

/// Lowers the stick tip beside a cube at rest and pushes the cube 7 cm along +x at 0.1 m/s,
/// then holds; deterministic. The arm runs under joint velocity control with the joint
/// velocities of the requested tip velocity (damped least squares, λ = 0.01).
pub fn push_probe(physics: Physics) -> Result<PushProbe, PusherError> {
    let cfg = physics.apply(PusherConfig::default());
    let mut env = Pusher::new(&cfg)?;
    env.reset(0);
    // The tip starts 6 cm above the origin; the cube's near face is at x = 3 cm.
    env.place_object([0.05, 0.0]);
    let h = cfg.object_rest_height_m();
    let mut probe = PushProbe {
        max_penetration_m: 0.0,
        final_xy: [0.0; 2],
        max_lift_m: 0.0,
    };
    let phases: [([f32; 3], usize); 3] = [
        // Down 4 cm at 0.1 m/s, to the cube's mid-height.
        ([0.0, 0.0, -0.1], 20),
        // Along +x 10 cm at 0.1 m/s: contact after 2.75 cm, then a 7 cm push.
        ([0.1, 0.0, 0.0], 50),
        // Hold.
        ([0.0; 3], 25),
    ];
    let mut action = vec![0.0; env.spec().action_dim];
    for (v, steps) in phases {
        for _ in 0..steps {
            let (jac, _) = env.model().chain.jacobian(env.joint_positions());
            let twist = nalgebra::Vector6::new(v[0], v[1], v[2], 0.0, 0.0, 0.0);
            let damped = &jac * jac.transpose() + nalgebra::Matrix6::identity() * 1e-4;
            // λ² I makes the matrix positive definite: always invertible.
            let inverse = damped
                .try_inverse()
                .unwrap_or_else(nalgebra::Matrix6::zeros);
            let qd = jac.transpose() * inverse * twist;
            for (a, q) in action.iter_mut().zip(qd.iter()) {
                *a = (q / cfg.max_joint_speed_rad_s).clamp(-1.0, 1.0);
            }
            env.step(&action);
            probe.max_penetration_m = probe.max_penetration_m.max(env.object_penetration_m());
            probe.max_lift_m = probe.max_lift_m.max(env.object_position().z - h);
        }
    }
    let p = env.object_position();
    probe.final_xy = [p.x, p.y];
    Ok(probe)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_physics_pushes_like_the_fine_stepped_reference() {
        let reference = push_probe(Physics {
            substeps: 10,
            solver_iterations: 4,
            pgs_iterations: 1,
        })
        .unwrap();
        let default = push_probe(Physics::of(&PusherConfig::default())).unwrap();
        // The cube moved about 7 cm in both.
        assert!((reference.final_xy[0] - 0.12).abs() < 0.01, "{reference:?}");
        let error = ((default.final_xy[0] - reference.final_xy[0]).powi(2)
            + (default.final_xy[1] - reference.final_xy[1]).powi(2))
        .sqrt();
        assert!(error < 0.002, "{default:?} vs {reference:?}");
        assert!(default.max_penetration_m < 0.001, "{default:?}");
        assert!(default.max_lift_m < 0.001, "{default:?}");
    }

    #[test]
    fn one_physics_step_with_rapiers_default_iterations_lets_the_stick_sink_in() {
        // What the default's extra PGS iterations buy: without them the stick sinks
        // millimetres into the cube and the push falls centimetres short.
        let p = push_probe(Physics {
            substeps: 1,
            solver_iterations: 4,
            pgs_iterations: 1,
        })
        .unwrap();
        assert!(p.max_penetration_m > 0.002, "{p:?}");
        assert!(p.final_xy[0] < 0.11, "{p:?}");
    }
}
