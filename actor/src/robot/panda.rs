//! Data of the built-in Franka Emika Panda that a URDF cannot hold.

/// Joint friction identified on a real Panda by C. Gaz et al. ("Dynamic Identification of
/// the Franka Emika Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based
/// Optimization", IEEE RA-L 4(4), 2019): per joint (φ1 N·m, φ2 s/rad, φ3 rad/s) of
/// τ_f(q̇) = φ1 / (1 + exp(−φ2 (q̇ + φ3))) − φ1 / (1 + exp(−φ2 φ3)).
pub const FRICTION_PHI: [[f64; 3]; 7] = [
    [0.54615, 5.1181, 0.039533],
    [0.87224, 9.0657, 0.025882],
    [0.64068, 10.136, -0.04607],
    [1.2794, 5.5903, 0.036194],
    [0.83904, 8.3469, 0.026226],
    [0.30301, 17.133, -0.021047],
    [0.56489, 10.336, 0.0035526],
];

/// The identified friction linearised at rest, dτ_f/dq̇ at q̇ = 0 = φ1 φ2 s (1 − s) with
/// s = 1 / (1 + exp(−φ2 φ3)), N·m·s/rad: about 0.7–2.6 per joint. Rapier integrates it
/// implicitly as viscous joint damping, which keeps it stable on the light wrist links at
/// any time step.
pub fn viscous_friction() -> [f32; 7] {
    FRICTION_PHI.map(|[p1, p2, p3]| {
        let s = 1.0 / (1.0 + f64::exp(-p2 * p3));
        (p1 * p2 * s * (1.0 - s)) as f32
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_linearised_friction_is_the_slope_of_the_identified_model() {
        let d = viscous_friction();
        for (i, [p1, p2, p3]) in FRICTION_PHI.iter().enumerate() {
            let tau =
                |v: f64| p1 / (1.0 + f64::exp(-p2 * (v + p3))) - p1 / (1.0 + f64::exp(-p2 * p3));
            assert!(tau(0.0).abs() < 1e-12);
            let h = 1e-6;
            let slope = (tau(h) - tau(-h)) / (2.0 * h);
            assert!(
                (slope - f64::from(d[i])).abs() < 1e-4 * slope,
                "joint {i}: {slope} vs {}",
                d[i]
            );
            assert!(d[i] > 0.5 && d[i] < 3.0, "{d:?}");
        }
    }
}
