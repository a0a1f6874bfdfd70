//! Damped least squares from an end-effector twist to joint velocities (seed 001, eq. 9)
//! and the normalisation of eq. 11: shared by end-effector velocity control, the QP's
//! fallback and the scripted pusher.

use nalgebra::{DVector, Matrix6, Matrix6xX, Vector6};

/// eq. 9: dθ = Jᵀ (J Jᵀ + λ² I)⁻¹ de. `J J^T + λ² I` is symmetric positive definite for
/// λ > 0, so a Cholesky solve always succeeds.
pub fn damped_least_squares(jac: &Matrix6xX<f32>, de: &Vector6<f32>, lambda: f32) -> DVector<f32> {
    let a: Matrix6<f32> = jac * jac.transpose() + Matrix6::identity() * (lambda * lambda);
    let y = a.cholesky().map_or_else(Vector6::zeros, |c| c.solve(de));
    jac.transpose() * y
}

/// eq. 11: scales dθ so that its largest element is `max_speed` (a zero dθ stays zero).
pub fn normalise_largest(dtheta: &mut DVector<f32>, max_speed: f32) {
    let m = dtheta.amax();
    if m > 0.0 {
        *dtheta *= max_speed / m;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    #[test]
    fn dls_inverts_a_well_conditioned_jacobian_and_damps_a_singular_one() {
        // Well conditioned: J = I (6×6) gives dθ ≈ de.
        let jac = Matrix6xX::from_column_slice(DMatrix::<f32>::identity(6, 6).as_slice());
        let de = Vector6::new(0.1, -0.2, 0.3, 0.0, 0.5, -0.1);
        let d = damped_least_squares(&jac, &de, 0.01);
        for i in 0..6 {
            assert!((d[i] - de[i]).abs() < 1e-3);
        }
        // Singular: two identical columns and the rest zero; the solution stays bounded.
        let mut jac = Matrix6xX::zeros(2);
        jac[(0, 0)] = 1.0;
        jac[(0, 1)] = 1.0;
        let d = damped_least_squares(&jac, &Vector6::new(0.0, 1.0, 0.0, 0.0, 0.0, 0.0), 0.01);
        assert!(d.iter().all(|x| x.is_finite() && x.abs() < 1e-3));
    }

    #[test]
    fn normalisation_sets_the_largest_joint_speed() {
        let mut d = DVector::from_vec(vec![0.2, -0.8, 0.4]);
        normalise_largest(&mut d, 1.0);
        assert!((d[1] + 1.0).abs() < 1e-6 && (d[0] - 0.25).abs() < 1e-6);
        let mut z = DVector::from_vec(vec![0.0, 0.0]);
        normalise_largest(&mut z, 1.0);
        assert_eq!(z.as_slice(), &[0.0, 0.0]);
    }
}
