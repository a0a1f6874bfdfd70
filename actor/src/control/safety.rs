//! The end-effector safety box of seed 000 (the real arm's end-effector was confined to
//! [50, 70] × [−10, 10] × [25, 65] cm) and two ways to keep a torque-controlled arm in it:
//!
//! - `reactive`, as the published code does: once the end-effector is outside, the policy's
//!   torque is dropped and a virtual spring-damper at the box surface pushes it back through
//!   the Jacobian transpose, τ = g(q) + J_vᵀ (K (clamp(x) − x) − D ẋ). The box is left before
//!   anything reacts.
//! - `qp`, the paper's future-work item: a control-barrier-function QP, solved with clarabel
//!   every physics step, that changes the torque as little as possible so that each face
//!   h(x) = ±(x_k − b) − margin ≥ 0 satisfies ḧ + k₁ ḣ + k₀ h ≥ 0 (an exponential CBF for
//!   the relative-degree-two position constraint), with ẍ = J_v M(q)⁻¹ (u − c(q, q̇)) + J̇ q̇
//!   for the non-gravity torque u, and every joint within its torque limit:
//!
//! ```text
//! minimise   (u − u_policy)ᵀ M⁻¹ (u − u_policy)
//! subject to −s_i (J_v M⁻¹)_k u ≤ s_i (J̇q̇ − J_v M⁻¹ c)_k + k₁ s_i ẋ_k + k₀ h_i   (6 faces)
//!            the same barrier on every joint position limit (q_lo + m ≤ q ≤ q_hi − m)
//!            ±q̈ ≤ k_v (v̄ ∓ q̇) on every joint speed
//!            −τ̄ − g ≤ u ≤ τ̄ − g
//! ```
//!
//! The joint barriers keep the box model honest: it assumes free joints, and a joint held
//! by its limit does not accelerate as the model says.
//!
//! If the QP has no solution the reactive push-back is used for that step (and counted).

use crate::robot::RobotModel;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::{DMatrix, DVector, Vector3};
use serde::{Deserialize, Serialize};

/// How the safety box is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyMode {
    /// No box.
    None,
    /// Push back through Jᵀ once outside (seed 000's published code).
    Reactive,
    /// A control-barrier-function QP keeps the end-effector inside.
    Qp,
}

/// Counters of the safety filter.
#[derive(Debug, Clone, Copy, Default)]
pub struct SafetyStats {
    /// Physics steps the reactive push-back acted in.
    pub pushes: u64,
    /// Physics steps the QP filter ran (including those where the policy's torque was
    /// already safe and no solve was needed).
    pub qp_solves: u64,
    /// Of those, the steps that needed clarabel.
    pub qp_active: u64,
    /// QPs without a solution (the push-back was used).
    pub qp_failures: u64,
    /// Total QP solve time, microseconds.
    pub qp_time_us: f64,
}

/// The safety filter.
#[derive(Debug, Clone)]
pub struct SafetyFilter {
    /// Mode.
    pub mode: SafetyMode,
    /// Lower corner of the box, base frame, m.
    pub min: [f32; 3],
    /// Upper corner, m.
    pub max: [f32; 3],
    /// Stiffness of the push-back, N/m.
    pub stiffness: f64,
    /// Damping of the push-back, N·s/m.
    pub damping: f64,
    /// CBF gain on h, 1/s².
    pub k0: f64,
    /// CBF gain on ḣ, 1/s.
    pub k1: f64,
    /// Distance the QP keeps inside each face, m.
    pub margin: f64,
    /// Distance the QP keeps from each joint's position limits, rad.
    pub joint_margin: f64,
    /// Gain of the joint speed barrier, 1/s.
    pub kv: f64,
    /// Viscous friction of each joint, N·m·s/rad, as the simulation applies it: part of the
    /// QP's model of the arm.
    pub joint_damping: Vec<f64>,
    /// Physics step, s: how the simulation integrates that friction.
    pub dt: f64,
    /// Counters.
    pub stats: SafetyStats,
}

/// The end-effector's position and linear velocity (base frame) and the linear rows of its
/// Jacobian, in f64.
struct Tip {
    x: Vector3<f64>,
    v: Vector3<f64>,
    jv: DMatrix<f64>,
}

fn tip(model: &RobotModel, q: &[f32], qd: &[f32]) -> Tip {
    let (jac, pose) = model.chain.jacobian(q);
    let n = q.len();
    let jv = DMatrix::from_fn(3, n, |r, c| f64::from(jac[(r, c)]));
    let qd64 = DVector::from_iterator(n, qd.iter().map(|&v| f64::from(v)));
    let t = pose.translation.vector;
    Tip {
        x: Vector3::new(f64::from(t.x), f64::from(t.y), f64::from(t.z)),
        v: Vector3::from_iterator((&jv * qd64).iter().copied()),
        jv,
    }
}

impl SafetyFilter {
    /// A filter for the box [min, max].
    pub fn new(mode: SafetyMode, min: [f32; 3], max: [f32; 3]) -> Self {
        Self {
            mode,
            min,
            max,
            stiffness: 300.0,
            damping: 40.0,
            k0: 100.0,
            k1: 20.0,
            margin: 0.005,
            joint_margin: 0.05,
            kv: 20.0,
            joint_damping: Vec::new(),
            dt: 0.01,
            stats: SafetyStats::default(),
        }
    }

    /// Whether `x` (base frame) is outside the box.
    pub fn outside(&self, x: [f32; 3]) -> bool {
        (0..3).any(|k| x[k] < self.min[k] || x[k] > self.max[k])
    }

    /// The non-gravity torque to apply, given the policy's `u` (N·m), at positions `q` and
    /// velocities `qd`, with gravity torques `g` and torque limits `limit` (on the total).
    pub fn filter(
        &mut self,
        model: &RobotModel,
        q: &[f32],
        qd: &[f32],
        u: &[f64],
        g: &[f64],
        limit: &[f64],
    ) -> Vec<f64> {
        match self.mode {
            SafetyMode::None => u.to_vec(),
            SafetyMode::Reactive => {
                let t = tip(model, q, qd);
                if self.outside_f64(&t.x) {
                    self.stats.pushes += 1;
                    self.push_back(&t)
                } else {
                    u.to_vec()
                }
            }
            SafetyMode::Qp => {
                let t = tip(model, q, qd);
                let t0 = std::time::Instant::now();
                let solved = self.solve_qp(model, q, qd, &t, u, g, limit);
                self.stats.qp_solves += 1;
                self.stats.qp_time_us += t0.elapsed().as_secs_f64() * 1e6;
                solved.unwrap_or_else(|| {
                    self.stats.qp_failures += 1;
                    self.push_back(&t)
                })
            }
        }
    }

    fn outside_f64(&self, x: &Vector3<f64>) -> bool {
        (0..3).any(|k| x[k] < f64::from(self.min[k]) || x[k] > f64::from(self.max[k]))
    }

    fn push_back(&self, t: &Tip) -> Vec<f64> {
        let mut f = Vector3::zeros();
        for k in 0..3 {
            let clamped = t.x[k].clamp(f64::from(self.min[k]), f64::from(self.max[k]));
            f[k] = self.stiffness * (clamped - t.x[k]) - self.damping * t.v[k];
        }
        (t.jv.transpose() * f).iter().copied().collect()
    }

    #[allow(clippy::too_many_arguments)]
    fn solve_qp(
        &mut self,
        model: &RobotModel,
        q: &[f32],
        qd: &[f32],
        t: &Tip,
        u: &[f64],
        g: &[f64],
        limit: &[f64],
    ) -> Option<Vec<f64>> {
        let n = q.len();
        let q64: Vec<f64> = q.iter().map(|&x| f64::from(x)).collect();
        let qd64: Vec<f64> = qd.iter().map(|&x| f64::from(x)).collect();
        // The acceleration a physics step of dt produces, as rapier integrates it: friction
        // and the velocity terms implicitly, (M + dt (∂c/∂q̇ + D)) q̈ = u − c − D q̇. At the
        // speeds a random policy reaches, the explicit model M q̈ = u − c is off by tens of
        // rad/s² on the light wrist joints.
        let zero = vec![0.0; n];
        let mut m = model.dynamics.mass_matrix(&q64);
        let eps = 1e-4;
        let mut plus = qd64.clone();
        let mut minus = qd64.clone();
        for j in 0..n {
            plus[j] += eps;
            minus[j] -= eps;
            let cp = model
                .dynamics
                .inverse_dynamics(&q64, &plus, &zero, Vector3::zeros());
            let cm = model
                .dynamics
                .inverse_dynamics(&q64, &minus, &zero, Vector3::zeros());
            for i in 0..n {
                m[(i, j)] += self.dt * (cp[i] - cm[i]) / (2.0 * eps);
            }
            plus[j] = qd64[j];
            minus[j] = qd64[j];
        }
        for (j, d) in self.joint_damping.iter().enumerate() {
            m[(j, j)] += self.dt * d;
        }
        let m_inv = m.try_inverse()?;
        // Coriolis and centrifugal torques, plus the joints' viscous friction: both oppose u.
        let mut c = DVector::from_vec(model.dynamics.inverse_dynamics(
            &q64,
            &qd64,
            &zero,
            Vector3::zeros(),
        ));
        for (j, d) in self.joint_damping.iter().enumerate() {
            c[j] += d * qd64[j];
        }
        let a = &t.jv * &m_inv; // ẍ = A u + b0
        let b0 = model.dynamics.tip_bias_acceleration(&q64, &qd64)
            - Vector3::from_iterator((&a * &c).iter().copied());

        // Objective (u − u_policy)ᵀ M⁻¹ (u − u_policy): the change of joint acceleration the
        // filter causes, weighted by inertia (the dynamically consistent metric), so it does
        // not move the light wrist joints hard because their torques are small. As
        // ½ uᵀ P u + qᵀ u: P = 2 M⁻¹ (upper triangle), q = −2 M⁻¹ u_policy.
        let p_rows: Vec<Vec<f64>> = (0..n)
            .map(|r| {
                (0..n)
                    .map(|col| if col >= r { 2.0 * m_inv[(r, col)] } else { 0.0 })
                    .collect()
            })
            .collect();
        let p = CscMatrix::from(&p_rows);
        let lin: Vec<f64> = (&m_inv * DVector::from_column_slice(u))
            .iter()
            .map(|x| -2.0 * x)
            .collect();
        let mut a_rows = Vec::with_capacity(6 + 6 * n);
        let mut b = Vec::with_capacity(6 + 6 * n);
        for k in 0..3 {
            for (s, bound) in [
                (1.0, f64::from(self.min[k])),
                (-1.0, f64::from(self.max[k])),
            ] {
                // h = s (x_k − bound) − margin ≥ 0.
                let h = s * (t.x[k] - bound) - self.margin;
                a_rows.push((0..n).map(|j| -s * a[(k, j)]).collect::<Vec<f64>>());
                b.push(s * b0[k] + self.k1 * s * t.v[k] + self.k0 * h);
            }
        }
        // The same barrier on every joint's position limits: the box model above assumes free
        // joints, and a joint stopped by its limit would break it.
        let mc = &m_inv * &c;
        for (j, info) in model.joints.iter().enumerate() {
            for (s, bound) in [
                (1.0, f64::from(info.lower) + self.joint_margin),
                (-1.0, f64::from(info.upper) - self.joint_margin),
            ] {
                let h = s * (q64[j] - bound);
                a_rows.push((0..n).map(|i| -s * m_inv[(j, i)]).collect::<Vec<f64>>());
                b.push(-s * mc[j] + self.k1 * s * qd64[j] + self.k0 * h);
            }
        }
        // And on every joint speed (relative degree one): s q̈ ≤ k_v (v̄ − s q̇). Random
        // torques otherwise build up fast motion in the arm's null space, where the
        // one-step-ahead barriers above grow inaccurate.
        for (j, info) in model.joints.iter().enumerate() {
            for s in [1.0, -1.0] {
                a_rows.push((0..n).map(|i| s * m_inv[(j, i)]).collect::<Vec<f64>>());
                b.push(s * mc[j] + self.kv * (f64::from(info.velocity) - s * qd64[j]));
            }
        }
        for j in 0..n {
            let mut row = vec![0.0; n];
            row[j] = 1.0;
            a_rows.push(row.clone());
            b.push(limit[j] - g[j]);
            row[j] = -1.0;
            a_rows.push(row);
            b.push(limit[j] + g[j]);
        }
        // When the policy's torque already satisfies every constraint it is the QP's optimum:
        // no solve needed (most steps, away from the walls).
        let slack =
            |row: &Vec<f64>, bound: f64| row.iter().zip(u).map(|(a, x)| a * x).sum::<f64>() - bound;
        if a_rows
            .iter()
            .zip(&b)
            .all(|(row, &bound)| slack(row, bound) <= 0.0)
        {
            return Some(u.to_vec());
        }
        let a_csc = CscMatrix::from(&a_rows);
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .expect("valid clarabel settings");
        let mut solver =
            DefaultSolver::new(&p, &lin, &a_csc, &b, &[NonnegativeConeT(b.len())], settings)
                .ok()?;
        solver.solve();
        self.stats.qp_active += 1;
        matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        )
        .then(|| solver.solution.x.clone())
    }
}
