//! Controllers: how a normalised action in [-1, 1] becomes joint commands. One file per
//! controller.

pub mod joint_velocity;

pub use joint_velocity::JointVelocity;
