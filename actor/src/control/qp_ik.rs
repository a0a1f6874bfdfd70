//! Constrained inverse kinematics, the alternative to damped least squares for the
//! end-effector modes: a small QP, solved with clarabel, that tracks the requested twist as
//! closely as it can while every joint stays within its velocity limit and, over the next
//! control step, within its position limits:
//!
//! ```text
//! minimise   ‖J dθ − de‖² + μ ‖dθ‖²
//! subject to max(−v̄, (q_lo + m − q)/dt) ≤ dθ ≤ min(v̄, (q_hi − m − q)/dt)
//! ```
//!
//! DLS plus normalisation (eqs. 9–11) only scales the solution, so near a joint limit it
//! keeps driving that joint into the limit; the QP gives the motion to the other joints, and
//! its small μ keeps it well posed at singularities.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::{DVector, Matrix6xX, Vector6};

/// Limits of one joint as the QP sees them.
#[derive(Debug, Clone, Copy)]
pub struct JointBounds {
    /// Lower position limit, rad.
    pub lower: f32,
    /// Upper position limit, rad.
    pub upper: f32,
    /// Speed limit, rad/s.
    pub speed: f32,
}

/// Counters of the solver.
#[derive(Debug, Clone, Copy, Default)]
pub struct QpStats {
    /// QPs solved.
    pub solves: u64,
    /// QPs clarabel did not solve (the clamped least-squares answer was used instead).
    pub failures: u64,
    /// Total solve time, microseconds.
    pub solve_time_us: f64,
}

/// The constrained IK solver.
#[derive(Debug, Clone)]
pub struct QpIk {
    /// Control period, s: how far ahead the position limits are enforced.
    pub dt_s: f32,
    /// Distance kept from each position limit, rad.
    pub margin_rad: f32,
    /// Regularisation μ.
    pub mu: f32,
    /// Counters.
    pub stats: QpStats,
}

impl QpIk {
    /// A solver for control period `dt_s`.
    pub fn new(dt_s: f32, margin_rad: f32) -> Self {
        Self {
            dt_s,
            margin_rad,
            mu: 1e-4,
            stats: QpStats::default(),
        }
    }

    /// The per-joint velocity bounds at joint positions `q`.
    pub fn bounds(&self, q: &[f32], joints: &[JointBounds]) -> (Vec<f64>, Vec<f64>) {
        let mut lb = Vec::with_capacity(q.len());
        let mut ub = Vec::with_capacity(q.len());
        for (&q, j) in q.iter().zip(joints) {
            let lo = f64::from((-j.speed).max((j.lower + self.margin_rad - q) / self.dt_s));
            let hi = f64::from(j.speed.min((j.upper - self.margin_rad - q) / self.dt_s));
            // Already past the margin: the only feasible motion is back inside.
            let (lo, hi) = if lo > hi {
                (hi.min(lo), hi.min(lo))
            } else {
                (lo, hi)
            };
            lb.push(lo);
            ub.push(hi);
        }
        (lb, ub)
    }

    /// Joint velocities for the twist `de` with Jacobian `jac` at joint positions `q`.
    pub fn solve(
        &mut self,
        jac: &Matrix6xX<f32>,
        de: &Vector6<f32>,
        q: &[f32],
        joints: &[JointBounds],
    ) -> DVector<f32> {
        let n = jac.ncols();
        let t0 = std::time::Instant::now();
        let j = jac.map(f64::from);
        let e = de.map(f64::from);
        let h = (j.transpose() * &j) * 2.0
            + nalgebra::DMatrix::<f64>::identity(n, n) * (2.0 * f64::from(self.mu));
        let c = -2.0 * (j.transpose() * e);
        // Upper triangle of P, as clarabel expects.
        let p_rows: Vec<Vec<f64>> = (0..n)
            .map(|r| {
                (0..n)
                    .map(|col| if col >= r { h[(r, col)] } else { 0.0 })
                    .collect()
            })
            .collect();
        let p = CscMatrix::from(&p_rows);
        let mut a_rows = vec![vec![0.0; n]; 2 * n];
        for i in 0..n {
            a_rows[i][i] = 1.0;
            a_rows[n + i][i] = -1.0;
        }
        let a = CscMatrix::from(&a_rows);
        let (lb, ub) = self.bounds(q, joints);
        let b: Vec<f64> = ub.iter().copied().chain(lb.iter().map(|x| -x)).collect();
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .expect("valid clarabel settings");
        let solved = DefaultSolver::new(
            &p,
            c.as_slice(),
            &a,
            &b,
            &[NonnegativeConeT(2 * n)],
            settings,
        )
        .ok()
        .and_then(|mut s| {
            s.solve();
            matches!(
                s.solution.status,
                SolverStatus::Solved | SolverStatus::AlmostSolved
            )
            .then(|| s.solution.x.clone())
        });
        self.stats.solves += 1;
        self.stats.solve_time_us += t0.elapsed().as_secs_f64() * 1e6;
        let x = solved.unwrap_or_else(|| {
            self.stats.failures += 1;
            // Fall back to least squares clamped into the bounds.
            let dls = super::dls::damped_least_squares(jac, de, 0.01);
            dls.iter().map(|&v| f64::from(v)).collect()
        });
        DVector::from_iterator(
            n,
            x.iter()
                .zip(lb.iter().zip(&ub))
                .map(|(&v, (&lo, &hi))| v.clamp(lo, hi) as f32),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joints(n: usize) -> Vec<JointBounds> {
        vec![
            JointBounds {
                lower: -1.0,
                upper: 1.0,
                speed: 1.0,
            };
            n
        ]
    }

    fn identity_jacobian() -> Matrix6xX<f32> {
        let mut j = Matrix6xX::zeros(6);
        for i in 0..6 {
            j[(i, i)] = 1.0;
        }
        j
    }

    #[test]
    fn an_unconstrained_request_is_tracked() {
        let mut qp = QpIk::new(0.02, 0.05);
        let de = Vector6::new(0.3, -0.2, 0.1, 0.0, 0.5, -0.4);
        let d = qp.solve(&identity_jacobian(), &de, &[0.0; 6], &joints(6));
        for i in 0..6 {
            assert!((d[i] - de[i]).abs() < 1e-3, "{d}");
        }
        assert_eq!(qp.stats.failures, 0);
    }

    #[test]
    fn speed_and_position_limits_hold() {
        let mut qp = QpIk::new(0.02, 0.05);
        let de = Vector6::new(5.0, -5.0, 5.0, 0.0, 0.0, 0.0);
        // Joint 2 sits 0.01 rad below its upper margin: it may move at most 0.5 rad/s.
        let q = [0.0, 0.0, 0.94, 0.0, 0.0, 0.0];
        let d = qp.solve(&identity_jacobian(), &de, &q, &joints(6));
        assert!(
            (d[0] - 1.0).abs() < 1e-3 && (d[1] + 1.0).abs() < 1e-3,
            "{d}"
        );
        assert!(d[2] <= 0.5 + 1e-3 && d[2] > 0.4, "{d}");
        // Past the margin, the joint is sent back inside.
        let q = [0.0, 0.0, 0.99, 0.0, 0.0, 0.0];
        let d = qp.solve(&identity_jacobian(), &de, &q, &joints(6));
        assert!(d[2] < 0.0, "{d}");
    }

    #[test]
    fn a_blocked_joint_hands_the_motion_to_a_redundant_one() {
        // Two joints move the end-effector along x alike; the first is at its limit.
        let mut jac = Matrix6xX::zeros(2);
        jac[(0, 0)] = 1.0;
        jac[(0, 1)] = 1.0;
        let de = Vector6::new(0.4, 0.0, 0.0, 0.0, 0.0, 0.0);
        let mut qp = QpIk::new(0.02, 0.05);
        let d = qp.solve(&jac, &de, &[0.95, 0.0], &joints(2));
        assert!(d[0].abs() < 1e-3 && (d[1] - 0.4).abs() < 1e-2, "{d}");
    }
}
