//! The learner process: one loop ([`drive`]) over SAC ([`crate::sac_service`]) or PPO
//! ([`crate::ppo_service`]), as the experiment's `learner.algorithm` says. Both open the
//! same ports ([`crate::ports`]), write checkpoints the same way ([`crate::checkpoint`]),
//! keep the same counts ([`crate::algorithm::Progress`]) and report the same summary.

use crate::Config;
use crate::algorithm::LearnerAlgorithm;
use crate::ports::{LearnerPorts, Pending};
use crate::ppo_service::PpoLearner;
use crate::role::{LearnerError, LearnerSummary, Resume, port_err};
use crate::sac_service::SacLearner;
use armrl_proto::{Algorithm, RunContext};
use iceoryx2::port::update_connections::UpdateConnections;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A weights service that has not published for this long refreshes its connections, so
/// that it keeps delivering its history to late actors.
const WEIGHTS_REFRESH: Duration = Duration::from_millis(100);

/// How long the loop sleeps when no batch has arrived.
const IDLE: Duration = Duration::from_micros(200);

/// Runs the learner until `shutdown` is set; writes a final checkpoint. With a checkpoint
/// in `resume`, it first loads it and goes on from its counts. `planned_updates` is the
/// run's number of updates, which the learning-rate schedule spans.
pub fn run(
    config: &Config,
    ctx: &RunContext,
    seed: u64,
    run_dir: &Path,
    resume: &Resume,
    planned_updates: u64,
    shutdown: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    match config.algorithm {
        Algorithm::Sac => drive(
            SacLearner::open(config, ctx, seed, run_dir, resume, planned_updates)?,
            ctx,
            shutdown,
        ),
        Algorithm::Ppo => drive(
            PpoLearner::open(config, ctx, seed, run_dir, resume, planned_updates)?,
            ctx,
            shutdown,
        ),
    }
}

/// The learner loop of any algorithm: the ports opened, the first weights out, then until
/// `shutdown`: requests kept in flight, each answer trained on, idle time counted.
fn drive<A: LearnerAlgorithm>(
    mut learner: A,
    ctx: &RunContext,
    shutdown: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    let mut ports = LearnerPorts::open(ctx, learner.param_count())?;
    learner.publish_initial(&ports)?;
    let mut requests = Requests {
        in_flight: Vec::with_capacity(A::REQUESTS_IN_FLIGHT),
        seq: 0,
    };
    let mut last_weights_refresh = Instant::now();
    while !shutdown.load(Ordering::Relaxed) {
        ports.heart.beat();
        requests.top_up(&learner, &ports)?;
        if let (true, Some(idle)) = (requests.in_flight.is_empty(), A::IDLE_WITHOUT_REPLAY) {
            let t = Instant::now();
            std::thread::sleep(idle);
            learner.progress().waiting_s += t.elapsed().as_secs_f64();
            continue;
        }
        let Some(batch) = requests.next_batch(&mut learner)? else {
            if last_weights_refresh.elapsed() > WEIGHTS_REFRESH {
                ports
                    .weights
                    .update_connections()
                    .map_err(|e| port_err("update connections", e))?;
                last_weights_refresh = Instant::now();
            }
            let idle = Instant::now();
            std::thread::sleep(IDLE);
            learner.progress().waiting_s += idle.elapsed().as_secs_f64();
            continue;
        };
        if A::ASK_AHEAD && requests.in_flight.len() < A::REQUESTS_IN_FLIGHT {
            // The next request before computing on this batch (sent whether or not replay
            // is still there: a request that went nowhere is dropped at the next scan).
            let pending = requests.send(&learner, &ports)?;
            requests.in_flight.push(pending);
        }
        let version = learner.progress().counts.weights_version;
        learner.train(batch, &mut ports)?;
        if learner.progress().counts.weights_version != version {
            last_weights_refresh = Instant::now();
        }
    }
    Ok(learner.finish(&mut ports))
}

/// The learner's sample requests on their way to replay, their batches to come.
struct Requests {
    in_flight: Vec<Pending>,
    /// The next request's number.
    seq: u64,
}

impl Requests {
    /// Sends requests until `A::REQUESTS_IN_FLIGHT` are in flight, or replay is not there
    /// to take one (the request went nowhere).
    fn top_up<A: LearnerAlgorithm>(
        &mut self,
        learner: &A,
        ports: &LearnerPorts,
    ) -> Result<(), LearnerError> {
        while self.in_flight.len() < A::REQUESTS_IN_FLIGHT {
            let pending = self.send(learner, ports)?;
            if pending.number_of_server_connections() == 0 {
                break;
            }
            self.in_flight.push(pending);
        }
        Ok(())
    }

    /// Sends the next request.
    fn send<A: LearnerAlgorithm>(
        &mut self,
        learner: &A,
        ports: &LearnerPorts,
    ) -> Result<Pending, LearnerError> {
        let pending = ports
            .client
            .send_copy(learner.request(self.seq))
            .map_err(|e| port_err("send sample request", e))?;
        self.seq += 1;
        Ok(pending)
    }

    /// The first training batch that has arrived for a request in flight (dropping the
    /// answered requests and those whose replay went away), or `None`.
    fn next_batch<A: LearnerAlgorithm>(
        &mut self,
        learner: &mut A,
    ) -> Result<Option<A::Batch>, LearnerError> {
        let mut i = 0;
        while i < self.in_flight.len() {
            match self.in_flight[i]
                .receive()
                .map_err(|e| port_err("receive batch", e))?
            {
                Some(response) => {
                    let header = *response.user_header();
                    let batch = learner.prepare(&header, response.payload())?;
                    // Replay's shared memory goes back before the update.
                    drop(response);
                    self.in_flight.swap_remove(i);
                    if batch.is_some() {
                        return Ok(batch);
                    }
                }
                None if !self.in_flight[i].is_connected() => {
                    self.in_flight.swap_remove(i);
                }
                None => i += 1,
            }
        }
        Ok(None)
    }
}
