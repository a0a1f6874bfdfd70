//! armrl actors: robot models (URDF), environments, controllers, and the actor loop that
//! steps an environment, streams every step to replay and picks up new policy weights
//! without ever blocking the control loop.

#![forbid(unsafe_code)]

pub mod camera;
pub mod control;
pub mod env;
pub mod mutate;
pub mod robot;
pub mod runner;

pub use runner::{
    ActorError, ActorSummary, Config, EnvConfig, EnvError, GymnasiumConfig, Incarnation, Mode,
    RecordConfig, RecordPriority, Task, make_env, run, run_env,
};
