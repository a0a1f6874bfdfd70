//! `armrl bench …`: speed figures that users can reproduce, each reported as a ratio to a
//! baseline measured in the same run (these machines are shared and noisy; a bare time means
//! little).

pub mod across;
pub mod delay;
pub mod env;
pub mod hosts;
pub mod peak;
pub mod ppo;
pub mod sac;
pub mod transport;

/// Median of a non-empty list.
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
