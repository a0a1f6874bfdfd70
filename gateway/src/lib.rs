//! armrl across hosts: the Zenoh link between the learner host (`armrl train … --listen`)
//! and its actor hosts (`armrl join`). Inside each host everything stays iceoryx2; this
//! crate owns what crosses the network: who may connect ([`secret`]), the Zenoh sessions
//! of both sides with explicit TCP endpoints and no multicast scouting ([`session`]), and
//! the hand-over of the run to a joining host — the protocol version, the run's identity
//! and its resolved experiment ([`hello`]) — and what the learner host says of a host it
//! turned away ([`refusals`]), and what an actor host keeps until replay acknowledges it
//! ([`resend`]); steps cross in version-headed batches ([`wire`]); the threads that carry a
//! run's messages between each host's iceoryx2 services and the link ([`forward`]).

#![forbid(unsafe_code)]

pub mod certs;
pub mod forward;
pub mod hello;
pub mod refusals;
/// The store of sent, not yet acknowledged steps (the steps protocol's, in `armrl-proto`).
pub use armrl_proto::resend;
pub mod secret;
pub mod session;
pub mod wire;

pub use certs::{CertError, Credentials, Identity};
pub use forward::{
    ActorCounts, ActorLink, ActorOptions, GatewayError, LearnerCounts, LearnerLink, RemoteHost,
    RunFacts,
};
pub use hello::{Hello, HelloError, RunOffer};
pub use resend::{KeepError, Unacked};
pub use secret::{Secret, SecretError};
pub use session::{Endpoint, EndpointError, LinkError, Scheme};
pub use wire::{StepBatch, WireError};
