//! A scripted pushing policy for the pusher task: an analytic controller that reads the
//! simulator's true state (object, goal, stick tip), puts the stick behind the object on the
//! line to the goal, pushes along that line and stops. It acts through the task's own control
//! modes, so its final distances say what a policy *can* reach in this physics with that
//! action space, apart from how well a learner finds it (`armrl eval --policy scripted`).
//!
//! The plan is a small state machine over a desired tip velocity (a twist, world frame):
//! - **approach**: rise to a safe height above the object, move above the point behind it on
//!   the goal line, descend to pushing height;
//! - **push**: move along the unit vector u from the object to the goal at a speed
//!   proportional to the remaining distance (so a sphere is never thrown), while a
//!   proportional term keeps the tip on the object's far side from the goal; the line is
//!   re-planned every step, so a cube that turns is steered back;
//! - **hold**: within the tolerance, stand still (and back off a little from a sphere).
//!
//! Losing the object (the tip off the line, or past its centre) goes back to approach. The
//! twist becomes the action by damped least squares (λ = 0.01) for the joint modes and
//! directly for the end-effector modes.

use crate::control::dls::damped_least_squares;
use crate::env::pusher::{ControlMode, ObjectKind, Pusher, PusherConfig, PusherError, StartConfig};
use crate::robot::to_nalgebra;
use nalgebra::{DVector, Quaternion, UnitQuaternion, Vector3, Vector6};

/// Gains and limits of the scripted push (all SI units).
#[derive(Debug, Clone, Copy)]
pub struct ScriptedParams {
    /// Fastest tip speed while moving freely, m/s.
    pub max_speed_m_s: f32,
    /// Fastest tip speed while pushing, m/s.
    pub max_push_speed_m_s: f32,
    /// Push speed per metre of remaining object–goal distance, 1/s.
    pub push_gain_per_s: f32,
    /// Proportional gain of the tip's position error, 1/s.
    pub position_gain_per_s: f32,
    /// Proportional gain of the stick's tilt from vertical, 1/s.
    pub tilt_gain_per_s: f32,
    /// Height of the tip above the table while pushing, m.
    pub push_height_m: f32,
    /// Clearance of the tip above the object's top while moving over it, m.
    pub clearance_m: f32,
    /// Gap between the tip and the object's back when descending behind it, m.
    pub standoff_m: f32,
    /// The push ends when the object is this close to the goal, m.
    pub tolerance_m: f32,
    /// Half the stick's width, m.
    pub stick_half_width_m: f32,
    /// Joint speed per radian of distance to the ready configuration while unfolding, 1/s.
    pub unfold_gain_per_s: f32,
}

impl Default for ScriptedParams {
    fn default() -> Self {
        Self {
            max_speed_m_s: 0.25,
            max_push_speed_m_s: 0.1,
            push_gain_per_s: 2.0,
            position_gain_per_s: 8.0,
            tilt_gain_per_s: 4.0,
            push_height_m: 0.008,
            clearance_m: 0.025,
            standoff_m: 0.012,
            tolerance_m: 0.001,
            stick_half_width_m: 0.0025,
            unfold_gain_per_s: 3.0,
        }
    }
}

/// Where the scripted push is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Far start: turning the joints to the near start's configuration first, since the
    /// arm stretched upright at mid-range is close to singular for Cartesian motion.
    Unfold,
    /// Moving to the point behind the object on the goal line.
    Approach,
    /// Pushing the object along the line to the goal.
    Push,
    /// The object is at the goal: standing still.
    Hold,
}

/// The scripted pushing policy.
#[derive(Debug, Clone)]
pub struct ScriptedPush {
    /// Gains and limits.
    pub params: ScriptedParams,
    /// Joint positions of the near start, where Cartesian pushing begins, rad.
    ready: Vec<f32>,
    /// Joint position control: the targets, integrated from the joint velocities (the
    /// controller's reference then moves at those velocities), rad.
    position_target: Vec<f32>,
    phase: Phase,
}

/// What the arm is told this step.
enum Command {
    /// A tip twist (linear, angular; world frame).
    Twist(Vector6<f32>),
    /// Joint velocities, rad/s.
    Joints(DVector<f32>),
}

/// The joints count as unfolded within this distance of the ready configuration, rad.
const UNFOLDED_RAD: f32 = 0.05;

impl ScriptedPush {
    /// A policy for `env`'s task with these gains.
    pub fn new(env: &Pusher, params: ScriptedParams) -> Result<Self, PusherError> {
        let cfg = env.config();
        let ready = match cfg.start {
            StartConfig::Near => env.start_positions().to_vec(),
            StartConfig::Far => Pusher::new(&PusherConfig {
                start: StartConfig::Near,
                ..cfg.clone()
            })?
            .start_positions()
            .to_vec(),
        };
        Ok(Self {
            params,
            position_target: env.joint_positions().to_vec(),
            ready,
            phase: Phase::Approach,
        })
    }

    /// A policy for `env`'s task with the default gains.
    pub fn for_env(env: &Pusher) -> Result<Self, PusherError> {
        Self::new(env, ScriptedParams::default())
    }

    /// Starts an episode of `env` (after its reset).
    pub fn reset(&mut self, env: &Pusher) {
        let off = env
            .joint_positions()
            .iter()
            .zip(&self.ready)
            .any(|(q, r)| (q - r).abs() > UNFOLDED_RAD);
        self.phase = if off { Phase::Unfold } else { Phase::Approach };
        self.position_target = env.joint_positions().to_vec();
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// What the arm should do in `env`'s state: unfold in joint space, or move the tip.
    fn command(&mut self, env: &Pusher) -> Command {
        if self.phase == Phase::Unfold {
            let q = env.joint_positions();
            let error =
                DVector::from_iterator(q.len(), q.iter().zip(&self.ready).map(|(q, r)| r - q));
            if error.amax() > UNFOLDED_RAD {
                return Command::Joints(error * self.params.unfold_gain_per_s);
            }
            self.phase = Phase::Approach;
        }
        Command::Twist(self.twist(env))
    }

    /// The desired tip twist (linear m/s, angular rad/s; world frame) in `env`'s state.
    pub fn twist(&mut self, env: &Pusher) -> Vector6<f32> {
        let p = &self.params;
        let cfg = env.config();
        let h = cfg.object_rest_height_m();
        let tip = to_na(env.ee_position());
        let o = to_na(env.object_position());
        let g = to_na(env.goal_position());
        let e = Vector3::new(g.x - o.x, g.y - o.y, 0.0);
        let dist = e.norm();
        let u = if dist > 1e-6 { e / dist } else { Vector3::x() };
        // Tip to object centre along the line when the stick touches the object's back.
        let contact = match cfg.object {
            ObjectKind::Cube => 0.5 * cfg.cube_side_m,
            ObjectKind::Sphere => cfg.sphere_radius_m,
        } + p.stick_half_width_m;
        let rel = Vector3::new(tip.x - o.x, tip.y - o.y, 0.0);
        let along = rel.dot(&u);
        let lateral = (rel - u * along).norm();

        self.phase = match self.phase {
            Phase::Unfold => Phase::Approach,
            Phase::Hold if dist > 3.0 * p.tolerance_m + 0.002 => Phase::Approach,
            Phase::Push if dist <= p.tolerance_m => Phase::Hold,
            Phase::Push if lateral > 0.6 * contact || along > -0.5 * contact => Phase::Approach,
            other => other,
        };
        let v = match self.phase {
            Phase::Approach => {
                let behind = o - u * (contact + p.standoff_m);
                let xy_error = Vector3::new(behind.x - tip.x, behind.y - tip.y, 0.0).norm();
                let safe_z = 2.0 * h + p.clearance_m;
                let target = if xy_error > 0.006 {
                    if tip.z < safe_z - 0.01 && rel.norm() < contact + 0.03 {
                        // Close to the object and low: rise first, straight up.
                        Vector3::new(tip.x, tip.y, safe_z)
                    } else {
                        Vector3::new(behind.x, behind.y, safe_z)
                    }
                } else {
                    if tip.z < p.push_height_m + 0.003 && xy_error < 0.004 && dist > p.tolerance_m {
                        self.phase = Phase::Push;
                    }
                    Vector3::new(behind.x, behind.y, p.push_height_m)
                };
                clamp_norm((target - tip) * p.position_gain_per_s, p.max_speed_m_s)
            }
            Phase::Push => {
                let speed = (p.push_gain_per_s * dist).min(p.max_push_speed_m_s);
                let target = Vector3::new(o.x, o.y, p.push_height_m) - u * contact;
                clamp_norm(
                    u * speed + (target - tip) * p.position_gain_per_s,
                    p.max_speed_m_s,
                )
            }
            Phase::Unfold | Phase::Hold => match cfg.object {
                // A sphere pressed by the stick would creep: back off 5 mm.
                ObjectKind::Sphere if along > -(contact + 0.005) => -u * 0.01,
                _ => Vector3::zeros(),
            },
        };
        // Keep the stick vertical, tip down: the stick points along its link's +y.
        let axis = to_nalgebra(env.ee_pose().rotation) * Vector3::y();
        let w = axis.cross(&-Vector3::z()) * p.tilt_gain_per_s;
        Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
    }

    /// The action (each component in [-1, 1]) of the task's control mode that makes the
    /// tip move with the desired twist.
    pub fn act(&mut self, env: &Pusher, action: &mut [f32]) {
        let command = self.command(env);
        let cfg = env.config();
        let model = env.model();
        let q = env.joint_positions();
        let (jac, _) = model.chain.jacobian(q);
        // The chain's Jacobian is in the base frame, which the pusher does not turn.
        let (twist, joints) = match command {
            Command::Twist(t) => (t, None),
            Command::Joints(qd) => (&jac * &qd, Some(qd)),
        };
        let joint_velocities =
            || joints.unwrap_or_else(|| damped_least_squares(&jac, &twist, 0.01));
        // The largest joint speed the controller can command at action ±1.
        let scale: Vec<f32> = model
            .joints
            .iter()
            .map(|j| cfg.max_joint_speed_rad_s.min(j.velocity))
            .collect();
        match cfg.control {
            ControlMode::JointVelocity | ControlMode::JointPosition => {
                let mut qd = joint_velocities();
                // Slow every joint alike rather than clip one: the tip keeps its direction.
                let over = qd
                    .iter()
                    .zip(&scale)
                    .map(|(v, s)| v.abs() / s)
                    .fold(1.0f32, f32::max);
                qd /= over;
                if cfg.control == ControlMode::JointVelocity {
                    for (a, (v, s)) in action.iter_mut().zip(qd.iter().zip(&scale)) {
                        *a = (v / s).clamp(-1.0, 1.0);
                    }
                } else {
                    let dt = 1.0 / cfg.control_hz;
                    for (((a, v), (j, q)), t) in action
                        .iter_mut()
                        .zip(qd.iter())
                        .zip(model.joints.iter().zip(q))
                        .zip(&mut self.position_target)
                    {
                        // Within a tenth of a radian of the joint: no wind-up when blocked.
                        *t = (*t + v * dt)
                            .clamp(q - 0.1, q + 0.1)
                            .clamp(j.lower, j.upper);
                        *a = j.normalise(*t).clamp(-1.0, 1.0);
                    }
                }
            }
            ControlMode::EeVelocity => {
                let (v, w) = (cfg.ee_max_linear_m_s, cfg.ee_max_angular_rad_s);
                for i in 0..3 {
                    action[i] = (twist[i] / v).clamp(-1.0, 1.0);
                    action[3 + i] = (twist[3 + i] / w).clamp(-1.0, 1.0);
                }
            }
            ControlMode::EePosition => {
                let dt = 1.0 / cfg.control_hz;
                let tip = to_na(env.ee_position());
                let (lo, hi) = (cfg.ee_workspace_min_m, cfg.ee_workspace_max_m);
                for i in 0..3 {
                    let target = tip[i] + twist[i] * dt;
                    action[i] = ((target - lo[i]) / (hi[i] - lo[i]) * 2.0 - 1.0).clamp(-1.0, 1.0);
                }
                // The orientation after turning by ω dt.
                let r = to_nalgebra(env.ee_pose().rotation);
                let w = Vector3::new(twist[3], twist[4], twist[5]) * dt;
                let target = UnitQuaternion::from_scaled_axis(w) * r;
                let Quaternion { coords } = target.into_inner();
                // The action's quaternion is (w, x, y, z), each within [-1, 1] already.
                action[3] = coords.w;
                action[4] = coords.x;
                action[5] = coords.y;
                action[6] = coords.z;
            }
        }
    }
}

fn clamp_norm(v: Vector3<f32>, max: f32) -> Vector3<f32> {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}

fn to_na(v: rapier3d::prelude::Vector) -> Vector3<f32> {
    Vector3::new(v.x, v.y, v.z)
}

/// Final object–goal distances, m, of `episodes` scripted episodes of `env` on the seeds
/// `seed(0..episodes)`.
pub fn final_distances(
    env: &mut Pusher,
    episodes: u64,
    seed: impl Fn(u64) -> u64,
) -> Result<Vec<f32>, PusherError> {
    use crate::env::{Env, StepType};
    let mut policy = ScriptedPush::for_env(env)?;
    let mut action = vec![0.0; env.spec().action_dim];
    Ok((0..episodes)
        .map(|ep| {
            env.reset(seed(ep));
            policy.reset(env);
            loop {
                policy.act(env, &mut action);
                if env.step(&action).step_type == StepType::Last {
                    break;
                }
            }
            env.metrics().task_distance_m
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn median(mut v: Vec<f32>) -> f32 {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    }

    #[test]
    fn the_scripted_push_brings_the_near_cube_within_a_centimetre() {
        let mut env = Pusher::new(&PusherConfig::default()).unwrap();
        let d = final_distances(&mut env, 8, |ep| 1000 + ep).unwrap();
        assert!(median(d.clone()) < 0.01, "final distances {d:?}");
    }

    #[test]
    fn the_scripted_push_brings_the_near_sphere_within_a_centimetre() {
        let mut env = Pusher::new(&PusherConfig {
            object: ObjectKind::Sphere,
            ..Default::default()
        })
        .unwrap();
        let d = final_distances(&mut env, 6, |ep| 2000 + ep).unwrap();
        assert!(median(d.clone()) < 0.01, "final distances {d:?}");
    }

    #[test]
    fn the_scripted_push_unfolds_from_the_far_start_and_brings_the_cube_within_2_cm() {
        let mut env = Pusher::new(&PusherConfig {
            start: StartConfig::Far,
            ..Default::default()
        })
        .unwrap();
        let d = final_distances(&mut env, 6, |ep| 3000 + ep).unwrap();
        assert!(d.iter().all(|d| *d < 0.02), "final distances {d:?}");
    }
}
