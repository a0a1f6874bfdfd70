//! The learner's ports, opened once for either algorithm: sample requests to replay,
//! weights out to the actors, statistics out to the supervisor, and its heartbeat.

use crate::role::{LearnerError, port_err};
use armrl_proto::ipc::{self, Ipc, IpcError, MAX_SAMPLE_REQUESTS_IN_FLIGHT};
use armrl_proto::{BatchHeader, LearnerStats, RunContext, SampleRequest, WeightsHeader, role_kind};
use iceoryx2::node::Node;
use iceoryx2::port::client::Client;
use iceoryx2::port::publisher::Publisher;

/// A sample request on its way to replay, its batch to come.
pub(crate) type Pending =
    iceoryx2::pending_response::PendingResponse<Ipc, SampleRequest, (), [f32], BatchHeader>;

/// The ports of a learner process.
pub(crate) struct LearnerPorts {
    /// Sample requests to replay, batches back.
    pub client: Client<Ipc, SampleRequest, (), [f32], BatchHeader>,
    /// The acting network, versioned, to the actors.
    pub weights: Publisher<Ipc, [f32], WeightsHeader>,
    /// Scalars to the supervisor.
    pub stats: Publisher<Ipc, LearnerStats, ()>,
    /// The learner's heartbeat.
    pub heart: ipc::Heart,
    // Last: the ports above are dropped before their node.
    _node: Node<Ipc>,
}

impl LearnerPorts {
    /// Opens the run's sample, weights and statistics services and the heartbeat; weights
    /// messages hold `param_count` values.
    pub fn open(ctx: &RunContext, param_count: usize) -> Result<Self, LearnerError> {
        let node = ipc::node(&format!("armrl-learner-{}", ctx.run_id))?;
        let sample_svc = ipc::sample_service(&node, &ctx.run_id, &ctx.shape, ctx.algorithm)?;
        let weights_svc = ipc::weights_service(&node, &ctx.run_id, &ctx.shape)?;
        let stats_svc = ipc::learner_stats_service(&node, &ctx.run_id, &ctx.shape)?;
        let client = sample_svc
            .client_builder()
            .max_active_requests(MAX_SAMPLE_REQUESTS_IN_FLIGHT)
            .create()
            .map_err(|e| IpcError::port("client", "sample", e))?;
        let weights = weights_svc
            .publisher_builder()
            .initial_max_slice_len(param_count)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| IpcError::port("publisher", "weights", e))?;
        let stats = stats_svc
            .publisher_builder()
            .create()
            .map_err(|e| IpcError::port("publisher", "learner-stats", e))?;
        let heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::LEARNER, 0)?;
        Ok(Self {
            client,
            weights,
            stats,
            heart,
            _node: node,
        })
    }

    /// Publishes the acting network `flat` as weights `version` (after `updates` updates),
    /// refusing one that holds a non-finite value.
    pub fn send_weights(
        &self,
        flat: &[f32],
        version: u64,
        layout_hash: u64,
        updates: u64,
    ) -> Result<(), LearnerError> {
        // Actors never get weights they cannot act with.
        all_finite(flat, version)?;
        let mut sample = self
            .weights
            .loan_slice_uninit(flat.len())
            .map_err(|e| port_err("loan weights", e))?;
        *sample.user_header_mut() = WeightsHeader {
            version,
            layout_hash,
            updates,
            param_count: flat.len() as u32,
            reserved: 0,
        };
        sample
            .write_from_slice(flat)
            .send()
            .map_err(|e| port_err("publish weights", e))?;
        Ok(())
    }
}

/// `Ok` if every value of the acting network `flat` (weights `version`) is finite, else the
/// error naming the first that is not.
fn all_finite(flat: &[f32], version: u64) -> Result<(), LearnerError> {
    match flat.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((index, &value)) => Err(LearnerError::NonFiniteWeights {
            version,
            index,
            value,
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_with_a_nan_or_an_infinity_are_not_published() {
        assert!(all_finite(&[0.0, -1.5, 3.0], 7).is_ok());
        let err = all_finite(&[0.0, f32::NAN, f32::INFINITY], 7)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("v7") && err.contains("parameter 1 is NaN"),
            "{err}"
        );
        let err = all_finite(&[f32::NEG_INFINITY], 2).unwrap_err().to_string();
        assert!(err.contains("parameter 0 is -inf"), "{err}");
    }
}
