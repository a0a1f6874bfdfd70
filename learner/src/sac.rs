//! Soft Actor-Critic (Haarnoja et al. 2018, "SAC: Algorithms and Applications"): twin
//! critics with Polyak-averaged targets, a tanh-squashed Gaussian policy and an automatically
//! tuned entropy temperature α.
//!
//! One function per equation, paper symbols as names (the losses and the policy head with
//! their derivatives in [`crate::head`]), each holding fixed exactly what the paper holds
//! fixed.

use crate::dense::{self, HostLinear};
use crate::head::{self, Squashed};
use crate::network::{
    Actor, Critic, EncoderTape, EncoderTrain, Images, MlpAdam, Policy, PolicyShape, ShapeError,
    images_from_frames, matrix,
};
use crate::optim::Adam;
use crate::params::polyak_update;
use armrl_proto::FrameShape;
use burn::module::{Module, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Distribution, Tensor};

/// SAC hyper-parameters (the learner's config carries them; see `crate::Config`).
#[derive(Debug, Clone, Copy)]
pub struct SacParams {
    /// Discount γ.
    pub gamma: f32,
    /// Polyak coefficient τ.
    pub tau: f32,
    /// Adam learning rate of the policy.
    pub actor_lr: f64,
    /// Adam learning rate of the critics.
    pub critic_lr: f64,
    /// Adam learning rate of log α.
    pub alpha_lr: f64,
    /// Initial α.
    pub init_alpha: f32,
    /// Target entropy H̄ (SAC's default is −|A|).
    pub target_entropy: f32,
    /// Polyak coefficient of the target critics' image encoder (SAC-AE uses a larger one
    /// than the critics').
    pub encoder_tau: f32,
    /// One image encoder, trained by the critic loss and read by the policy without
    /// gradient (the published code, after SAC-AE); `false` gives the policy its own encoder
    /// trained by the policy loss.
    pub shared_encoder: bool,
}

/// A batch of transitions on the training device.
pub struct Batch {
    /// s, [B, O].
    pub obs: Tensor<2>,
    /// a, [B, A].
    pub action: Tensor<2>,
    /// r, [B, 1].
    pub reward: Tensor<2>,
    /// discount d (0 at termination), [B, 1].
    pub discount: Tensor<2>,
    /// s', [B, O].
    pub next_obs: Tensor<2>,
    /// The frames of s as channels-last images [B, H, W, 3K] in [0, 1] (visual tasks).
    pub obs_images: Option<Images>,
    /// The frames of s'.
    pub next_images: Option<Images>,
}

impl Batch {
    /// A batch from the flat blocks of a replay response.
    pub fn from_slices(
        blocks: [&[f32]; 5],
        batch_size: usize,
        obs_dim: usize,
        action_dim: usize,
        device: &Device,
    ) -> Self {
        let [obs, action, reward, discount, next_obs] = blocks;
        Self {
            obs: matrix(obs, batch_size, obs_dim, device),
            action: matrix(action, batch_size, action_dim, device),
            reward: matrix(reward, batch_size, 1, device),
            discount: matrix(discount, batch_size, 1, device),
            next_obs: matrix(next_obs, batch_size, obs_dim, device),
            obs_images: None,
            next_images: None,
        }
    }

    /// Adds the stacked frames of s and s' (B stacks of K frames each, oldest first).
    pub fn with_frames(
        mut self,
        obs_frames: &[u8],
        next_frames: &[u8],
        frame_stack: usize,
        frame: FrameShape,
    ) -> Self {
        let b = self.obs.dims()[0];
        self.obs_images = Some(images_from_frames(obs_frames, b, frame_stack, frame));
        self.next_images = Some(images_from_frames(next_frames, b, frame_stack, frame));
        self
    }
}

/// Scalars of one update, for logging.
#[derive(Debug, Clone, Copy, Default)]
pub struct UpdateInfo {
    /// L_Q (both critics).
    pub critic_loss: f32,
    /// L_π.
    pub actor_loss: f32,
    /// L_α.
    pub alpha_loss: f32,
    /// α after the update.
    pub alpha: f32,
    /// Mean Q1(s, a) over the batch.
    pub q_mean: f32,
    /// Mean log π(ã|s) over the batch.
    pub log_pi_mean: f32,
}

/// ã = tanh(μ + σ ⊙ ε), ε ~ N(0, I), and log π(ã|s) with the tanh change of variables:
/// log π(ã|s) = Σ_i [log N(u_i; μ_i, σ_i) − log(1 − tanh²(u_i))],
/// using log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u)) for stability.
pub fn sample_action(policy: &Policy, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    sample_action_with(policy, obs, None)
}

/// [`sample_action`] with ε given (drawn from burn's RNG when `None`).
pub fn sample_action_with(
    policy: &Policy,
    obs: Tensor<2>,
    eps: Option<Tensor<2>>,
) -> (Tensor<2>, Tensor<2>) {
    let (mu, log_sigma) = policy.forward(obs);
    squashed_sample(mu, log_sigma, eps)
}

/// ã = tanh(μ + σ ⊙ ε) and log π(ã|s), given μ and log σ (see [`sample_action`]).
pub fn squashed_sample(
    mu: Tensor<2>,
    log_sigma: Tensor<2>,
    eps: Option<Tensor<2>>,
) -> (Tensor<2>, Tensor<2>) {
    let eps = eps.unwrap_or_else(|| mu.random_like(Distribution::Normal(0.0, 1.0)));
    let u = mu + log_sigma.clone().exp() * eps.clone();
    let a = u.clone().tanh();
    let log_gauss =
        (eps.square() * -0.5 - log_sigma - 0.5 * (2.0 * std::f32::consts::PI).ln()).sum_dim(1);
    let log_det =
        ((u.clone() * -1.0 - softplus(u * -2.0, 1.0) + std::f32::consts::LN_2) * 2.0).sum_dim(1);
    (a, log_gauss - log_det)
}

/// Eq. (SAC 3): y = r + γ d (min_i Q̄_i(s', a') − α log π(a'|s')), a' ~ π(·|s') drawn with
/// `eps`, with `pi_next` the policy's input features of s' and `q_next` the target
/// critics' (read through their own, Polyak-averaged, encoder). Everything here is a
/// constant for L_Q.
#[allow(clippy::too_many_arguments)]
fn td_target(
    policy: &Policy,
    pi: &[HostLinear],
    pi_next: &[f32],
    target: &[Vec<HostLinear>; 2],
    q_next: &[f32],
    (reward, discount): (&[f32], &[f32]),
    alpha: f32,
    gamma: f32,
    eps: &[f32],
    tapes: &mut Tapes,
    threads: usize,
) -> Vec<f32> {
    let b = reward.len();
    let a = policy.action_dim();
    let out = dense::forward(pi, pi_next, b, threads, &mut tapes.policy);
    let next = Squashed::new(out, eps, a, policy.log_std_bounds());
    let x = dense::concat(q_next, q_next.len() / b, &next.action, a);
    let [t1, t2] = &mut tapes.q;
    let q1 = dense::forward(&target[0], &x, b, threads, t1).to_vec();
    let q2 = dense::forward(&target[1], &x, b, threads, t2);
    (0..b)
        .map(|j| reward[j] + gamma * discount[j] * (q1[j].min(q2[j]) - alpha * next.log_pi[j]))
        .collect()
}

/// The learner's SAC state: networks, targets, temperature and optimisers.
pub struct Sac {
    params: SacParams,
    /// The factor on every learning rate of `params` (a schedule's).
    lr_factor: f64,
    device: Device,
    /// π, with its own encoder unless the encoder is shared.
    actor: Actor,
    /// Q1, Q2 and their encoder.
    critic: Critic,
    /// Q̄: plain device, updated only by Polyak averaging.
    target: Critic,
    /// log α, on the host. Not a burn parameter: the state learner never runs a backward
    /// pass, and burn frees a tracked tensor's graph only during one, so a fresh tracked
    /// log α per update held ~1.2 KB each until the process ended (the SAC learner's
    /// resident memory grew ~8 MB/s in the soak).
    log_alpha: f32,
    /// The key of log α's moments in `alpha_opt`.
    log_alpha_id: ParamId,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    tapes: Tapes,
    /// The MLPs' weights on the host, where the update reads and steps them. The modules
    /// above hold their ids and shapes (and the encoders' values); their MLPs receive the
    /// host values when read ([`Self::acting`], [`Self::critic`], [`Self::target`], the
    /// checkpoints), not after every update.
    host: HostWeights,
}

/// Named tensors, as a checkpoint holds them: name → (shape, values).
pub use crate::params::Tensors;

fn moment_key(group: &str, param: &str) -> String {
    if param.is_empty() {
        format!("adam.{group}")
    } else {
        format!("adam.{group}.{param}")
    }
}

fn export_moments<M: Module>(opt: &Adam, group: &str, m: &M, out: &mut Tensors) {
    let layout = crate::params::layout(m);
    for (info, id) in layout.iter().zip(crate::params::param_ids(m)) {
        if let Some((mm, v, t)) = opt.moments(id) {
            let key = moment_key(group, &info.name);
            out.insert(format!("{key}.m"), (info.shape.clone(), mm.to_vec()));
            out.insert(format!("{key}.v"), (info.shape.clone(), v.to_vec()));
            out.insert(format!("{key}.t"), (vec![1], vec![t as f32]));
        }
    }
}

fn import_moments<M: Module>(
    opt: &mut Adam,
    group: &str,
    m: &M,
    tensors: &Tensors,
    path: &std::path::Path,
) -> Result<(), crate::params::ParamsError> {
    let bad = |reason: String| crate::params::ParamsError::Checkpoint {
        path: path.display().to_string(),
        reason,
    };
    let layout = crate::params::layout(m);
    for (info, id) in layout.iter().zip(crate::params::param_ids(m)) {
        let key = moment_key(group, &info.name);
        let get = |part: &str| tensors.get(&format!("{key}.{part}"));
        match (get("m"), get("v"), get("t")) {
            (Some((sm, m)), Some((sv, v)), Some((_, t))) => {
                if *sm != info.shape || *sv != info.shape || t.len() != 1 {
                    return Err(bad(format!(
                        "optimiser state {key} has shape {sm:?}, the network needs {:?}",
                        info.shape
                    )));
                }
                opt.set_moments(id, m.clone(), v.clone(), t[0] as i32);
            }
            // A parameter never stepped has no state.
            (None, None, None) => {}
            _ => return Err(bad(format!("optimiser state {key} is incomplete"))),
        }
    }
    Ok(())
}

/// Host copies of the policy's, the critics' and the target critics' MLPs.
struct HostWeights {
    policy: Vec<HostLinear>,
    critic: [Vec<HostLinear>; 2],
    target: [Vec<HostLinear>; 2],
}

impl HostWeights {
    fn of(actor: &Actor, critic: &Critic, target: &Critic) -> Self {
        Self {
            policy: actor.policy.mlp().linears(),
            critic: critic.twin.linears(),
            target: target.twin.linears(),
        }
    }
}

/// The MLPs' activations, reused by every update: one tape for the policy, one per critic
/// (the target critics' pass is over before the critics' begins).
#[derive(Default)]
struct Tapes {
    policy: dense::Tape,
    q: [dense::Tape; 2],
}

impl Sac {
    /// Fresh networks of the given shape. The whole process shares burn's RNG, seeded here.
    pub fn new(params: SacParams, shape: &PolicyShape, seed: u64) -> Result<Self, ShapeError> {
        shape.check()?;
        let device = Device::flex().autodiff();
        device.seed(seed);
        let mut actor = Actor::new(shape, &device);
        if params.shared_encoder {
            actor.encoder = None;
        }
        let critic = Critic::new(shape, &device);
        // Touch the lazily initialised parameters in a fixed order (for reproducibility),
        // then start the targets equal to the critics.
        let _ = crate::params::flatten(&actor);
        let target = critic.valid();
        let log_alpha = params.init_alpha.ln();
        // Adam with PyTorch's defaults; learning rates are given per step.
        Ok(Self {
            host: HostWeights::of(&actor, &critic, &target),
            actor_opt: Adam::new(),
            critic_opt: Adam::new(),
            alpha_opt: Adam::new(),
            params,
            lr_factor: 1.0,
            device,
            actor,
            critic,
            target,
            log_alpha,
            log_alpha_id: ParamId::new(),
            tapes: Tapes::default(),
        })
    }

    /// Scales every learning rate of the parameters by `factor` from the next update on
    /// (a learning-rate schedule's value).
    pub fn set_lr_factor(&mut self, factor: f64) {
        self.lr_factor = factor;
    }

    /// The training device (CPU with autodiff).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The acting network as the actors run it (on the plain device): the policy behind
    /// its encoder — the critic's, when shared.
    pub fn acting(&self) -> Actor {
        let encoder = if self.params.shared_encoder {
            &self.critic.encoder
        } else {
            &self.actor.encoder
        };
        Actor {
            encoder: encoder.valid(),
            policy: self.actor.policy.valid().with_host(&self.host.policy),
        }
    }

    /// Replaces the weights of the policy (with its encoder, unless shared), the critics
    /// (with theirs) and the target critics, each a flat vector in
    /// [`crate::params::flatten`] order of [`Actor`] and [`Critic`].
    pub fn load_flat(
        &mut self,
        actor: &[f32],
        critic: &[f32],
        target: &[f32],
    ) -> Result<(), crate::params::ParamsError> {
        self.actor = crate::params::load_flat(self.actor.clone(), actor)?;
        self.critic = crate::params::load_flat(self.critic.clone(), critic)?;
        self.target = crate::params::load_flat(self.target.clone(), target)?;
        self.host = HostWeights::of(&self.actor, &self.critic, &self.target);
        Ok(())
    }

    /// Everything training needs to go on, as checkpoint tensors: the acting network
    /// (groups `actor` and `actor_encoder`, what evaluation reads), `critics`,
    /// `critic_encoder`, `target`, `target_encoder`, `log_alpha`, and Adam's state (see
    /// [`Self::optimiser_tensors`]).
    pub fn checkpoint_tensors(&self) -> Tensors {
        use crate::params::named_tensors;
        let mut tensors = Tensors::new();
        let acting = self.acting();
        named_tensors("actor", &acting.policy, &mut tensors);
        named_tensors("actor_encoder", &acting.encoder, &mut tensors);
        let (critic, target) = (self.critic(), self.target());
        named_tensors("critics", &critic.twin, &mut tensors);
        named_tensors("critic_encoder", &critic.encoder, &mut tensors);
        named_tensors("target", &target.twin, &mut tensors);
        named_tensors("target_encoder", &target.encoder, &mut tensors);
        tensors.insert("log_alpha".into(), (vec![1], vec![self.log_alpha()]));
        self.optimiser_tensors(&mut tensors);
        tensors
    }

    /// Adam's state of every optimiser as checkpoint tensors: `adam.<group>.<param>.m`, `.v`
    /// and `.t` (its step count) for each parameter stepped so far; the groups are `actor`
    /// (the policy and its encoder), `critic` (the critics and their encoder) and
    /// `log_alpha`.
    pub fn optimiser_tensors(&self, out: &mut Tensors) {
        export_moments(&self.actor_opt, "actor", &self.actor, out);
        export_moments(&self.critic_opt, "critic", &self.critic, out);
        if let Some((m, v, t)) = self.alpha_opt.moments(self.log_alpha_id) {
            let key = moment_key("log_alpha", "");
            out.insert(format!("{key}.m"), (vec![1], m.to_vec()));
            out.insert(format!("{key}.v"), (vec![1], v.to_vec()));
            out.insert(format!("{key}.t"), (vec![1], vec![t as f32]));
        }
    }

    /// Restores every network, log α and Adam's state from a checkpoint's tensors (as
    /// `armrl-learner` writes them), so that training goes on where the checkpoint was
    /// taken. Shapes are checked; `path` names the file in errors.
    pub fn load_checkpoint(
        &mut self,
        tensors: &Tensors,
        path: &std::path::Path,
    ) -> Result<(), crate::params::ParamsError> {
        use crate::params::{ParamsError, load_group};
        self.actor.policy = load_group("actor", self.actor.policy.clone(), tensors, path)?;
        if !self.params.shared_encoder {
            self.actor.encoder =
                load_group("actor_encoder", self.actor.encoder.clone(), tensors, path)?;
        }
        self.critic.twin = load_group("critics", self.critic.twin.clone(), tensors, path)?;
        self.critic.encoder =
            load_group("critic_encoder", self.critic.encoder.clone(), tensors, path)?;
        self.target.twin = load_group("target", self.target.twin.clone(), tensors, path)?;
        self.target.encoder =
            load_group("target_encoder", self.target.encoder.clone(), tensors, path)?;
        let Some((_, log_alpha)) = tensors.get("log_alpha").filter(|(s, _)| *s == [1]) else {
            return Err(ParamsError::Checkpoint {
                path: path.display().to_string(),
                reason: "tensor log_alpha of shape [1] is missing".into(),
            });
        };
        self.log_alpha = log_alpha[0];
        self.host = HostWeights::of(&self.actor, &self.critic, &self.target);
        import_moments(&mut self.actor_opt, "actor", &self.actor, tensors, path)?;
        import_moments(&mut self.critic_opt, "critic", &self.critic, tensors, path)?;
        let key = moment_key("log_alpha", "");
        let get = |part: &str| tensors.get(&format!("{key}.{part}"));
        match (get("m"), get("v"), get("t")) {
            (Some((_, m)), Some((_, v)), Some((_, t)))
                if m.len() == 1 && v.len() == 1 && t.len() == 1 =>
            {
                let id = self.log_alpha_id;
                self.alpha_opt
                    .set_moments(id, m.clone(), v.clone(), t[0] as i32);
            }
            (None, None, None) => {}
            _ => {
                return Err(ParamsError::Checkpoint {
                    path: path.display().to_string(),
                    reason: format!("optimiser state {key} is incomplete or not of shape [1]"),
                });
            }
        }
        Ok(())
    }

    /// The critics and their encoder, with the current values.
    pub fn critic(&self) -> Critic {
        Critic {
            encoder: self.critic.encoder.clone(),
            twin: self.critic.twin.clone().with_host(&self.host.critic),
        }
    }

    /// The target critics and their encoder, with the current values.
    pub fn target(&self) -> Critic {
        Critic {
            encoder: self.target.encoder.clone(),
            twin: self.target.twin.clone().with_host(&self.host.target),
        }
    }

    /// log α.
    pub fn log_alpha(&self) -> f32 {
        self.log_alpha
    }

    /// One SAC update on `batch`: critics, then policy and temperature, then targets.
    ///
    /// The image encoder runs four times per update (three with a shared encoder): the
    /// policy's and the target critics' on s' (no gradient), the critics' on s (with
    /// gradient) and, unless shared, the policy's on s (with gradient). Q(s, ã) in L_π
    /// reuses the critics' features of s from their step, held fixed — the critic MLPs are
    /// the updated ones, their encoder one Adam step older — rather than running the
    /// encoder again.
    pub fn update(&mut self, batch: &Batch) -> UpdateInfo {
        self.update_with_noise(batch, None)
    }

    /// [`Self::update`] with the two Gaussian draws given, (ε of a' ~ π(·|s'), ε of
    /// ã ~ π(·|s)), each [B, A] — for comparing one update with another implementation.
    pub fn update_with_noise(
        &mut self,
        batch: &Batch,
        noise: Option<(Tensor<2>, Tensor<2>)>,
    ) -> UpdateInfo {
        let (eps_next, eps_now) = match noise {
            Some((a, b)) => (Some(a.without_autodiff()), Some(b)),
            None => (None, None),
        };
        let p = SacParams {
            actor_lr: self.params.actor_lr * self.lr_factor,
            critic_lr: self.params.critic_lr * self.lr_factor,
            alpha_lr: self.params.alpha_lr * self.lr_factor,
            ..self.params
        };
        let log_alpha = self.log_alpha();
        let fixed = plain(batch);
        let [b, obs_dim] = batch.obs.dims();
        let dims = Dims {
            b,
            obs_dim,
            a_dim: self.actor.policy.action_dim(),
            threads: rayon::current_num_threads(),
            device: self.device.clone(),
            // Gradients live on the plain device (as burn's own backward returns them).
            plain_device: fixed.obs.device(),
        };
        let critics = self.critic_step(batch, &fixed, &p, log_alpha.exp(), eps_next, &dims);
        let policy = self.policy_step(batch, &critics, &p, log_alpha, eps_now, &dims);
        self.update_targets(&p);
        UpdateInfo {
            critic_loss: critics.loss,
            actor_loss: policy.loss,
            alpha_loss: policy.alpha_loss,
            alpha: self.log_alpha().exp(),
            q_mean: critics.q_mean,
            log_pi_mean: policy.log_pi_mean,
        }
    }

    /// The critics' step: L_Q against y (Eq. SAC 3) from the policy and the target critics
    /// on s', α = `alpha`, a' drawn with `eps_next` (or afresh); one Adam step of the
    /// critics and their encoder.
    fn critic_step(
        &mut self,
        batch: &Batch,
        fixed: &Batch,
        p: &SacParams,
        alpha: f32,
        eps_next: Option<Tensor<2>>,
        dims: &Dims,
    ) -> CriticStep {
        let Dims {
            b,
            obs_dim,
            a_dim,
            threads,
            ref device,
            ref plain_device,
        } = *dims;
        let pi_encoder = if p.shared_encoder {
            &self.critic.encoder
        } else {
            &self.actor.encoder
        };
        let pi_next = crate::network::features(
            pi_encoder.valid().as_ref(),
            fixed.next_images.as_ref(),
            fixed.next_obs.clone(),
        );
        let q_next = self
            .target
            .features(fixed.next_obs.clone(), fixed.next_images.as_ref());
        let reward = host(&fixed.reward);
        let discount = host(&fixed.discount);
        let y = td_target(
            &self.actor.policy,
            &self.host.policy,
            &host(&pi_next),
            &self.host.target,
            &host(&q_next),
            (&reward, &discount),
            alpha,
            p.gamma,
            &draw(eps_next, [b, a_dim], plain_device),
            &mut self.tapes,
            threads,
        );
        // φ(s): the critics' encoder with gradient, the state vector beside it.
        let critic_tape = self
            .critic
            .encoder
            .as_ref()
            .zip(batch.obs_images.as_ref())
            .map(|(e, x)| e.encode_train(x, device));
        let obs = host(&fixed.obs);
        let phi = with_features(critic_tape.as_ref(), &obs, obs_dim);
        let f_phi = phi.len() / b;
        let twin = &self.host.critic;
        let x = dense::concat(&phi, f_phi, &host(&fixed.action), a_dim);
        let [t1, t2] = &mut self.tapes.q;
        let q1 = dense::forward(&twin[0], &x, b, threads, t1).to_vec();
        let q2 = dense::forward(&twin[1], &x, b, threads, t2);
        let q_mean = head::mean(&q1);
        let (loss, dq1, dq2) = head::critic_loss(&q1, q2, &y);
        let train_encoder = critic_tape.is_some();
        let g1 = dense::backward(&twin[0], t1, &dq1, true, train_encoder, threads);
        let g2 = dense::backward(&twin[1], t2, &dq2, true, train_encoder, threads);
        let mut grads = GradientsParams::new();
        if let (Some(e), Some(t)) = (&self.critic.encoder, &critic_tape) {
            let d = columns(&[&g1, &g2], f_phi + a_dim, 0, f_phi - obs_dim);
            e.gradients_of(t, &d, plain_device, &mut grads);
        }
        let mut critic = self.critic.clone();
        if !grads.is_empty() {
            critic = self.critic_opt.step(p.critic_lr, critic, grads);
        }
        let lr = p.critic_lr as f32;
        let (nets, opt) = (&critic.twin, &mut self.critic_opt);
        nets.q1
            .mlp()
            .adam_host(&mut self.host.critic[0], &g1, opt, lr);
        nets.q2
            .mlp()
            .adam_host(&mut self.host.critic[1], &g2, opt, lr);
        self.critic = critic;
        CriticStep {
            phi,
            f_phi,
            obs,
            loss,
            q_mean,
        }
    }

    /// The policy's and the temperature's step, against the updated critics held fixed
    /// (their features of s from `critics`): L_π (Eq. SAC 7) with ã drawn with `eps_now`
    /// (or afresh), L_α; one Adam step each, the policy's encoder with the policy unless
    /// the encoder is shared.
    fn policy_step(
        &mut self,
        batch: &Batch,
        critics: &CriticStep,
        p: &SacParams,
        log_alpha: f32,
        eps_now: Option<Tensor<2>>,
        dims: &Dims,
    ) -> PolicyStep {
        let Dims {
            b,
            obs_dim,
            a_dim,
            threads,
            ref device,
            ref plain_device,
        } = *dims;
        let CriticStep {
            ref phi,
            f_phi,
            ref obs,
            ..
        } = *critics;
        let alpha = log_alpha.exp();
        let actor_tape = match (&self.actor.encoder, &batch.obs_images) {
            (Some(e), Some(x)) if !p.shared_encoder => Some(e.encode_train(x, device)),
            _ => None,
        };
        // A shared encoder is read without gradient (state tasks: the input is s).
        let pi_in = match &actor_tape {
            Some(_) => with_features(actor_tape.as_ref(), obs, obs_dim),
            None => phi.clone(),
        };
        let pi_tape = &mut self.tapes.policy;
        let out = dense::forward(&self.host.policy, &pi_in, b, threads, pi_tape);
        let bounds = self.actor.policy.log_std_bounds();
        let now = Squashed::new(out, &draw(eps_now, [b, a_dim], plain_device), a_dim, bounds);
        // min_i Q_i(s, ã) and its derivative in ã, through the updated critics.
        let twin = &self.host.critic;
        let x = dense::concat(phi, f_phi, &now.action, a_dim);
        let [t1, t2] = &mut self.tapes.q;
        let q1 = dense::forward(&twin[0], &x, b, threads, t1).to_vec();
        let q2 = dense::forward(&twin[1], &x, b, threads, t2).to_vec();
        let q_min: Vec<f32> = q1.iter().zip(&q2).map(|(a, c)| a.min(*c)).collect();
        // d L_π / d Q_i(s_j, ã_j) is −1/B for the smaller of the two, 0 for the other.
        let dq = |i: usize| -> Vec<f32> {
            let first = |(a, c): (&f32, &f32)| a <= c;
            q1.iter()
                .zip(&q2)
                .map(|pair| {
                    if first(pair) == (i == 0) {
                        -1.0 / b as f32
                    } else {
                        0.0
                    }
                })
                .collect()
        };
        let g1 = dense::backward(&twin[0], t1, &dq(0), false, true, threads);
        let g2 = dense::backward(&twin[1], t2, &dq(1), false, true, threads);
        let d_a = columns(&[&g1, &g2], f_phi + a_dim, f_phi, a_dim);
        // Eq. (SAC 7), L_π = E[α log π(ã|s) − min_i Q_i(s, ã)]: its derivative in the
        // policy's output through ã (the critics' d_a) and log π (α/B in every row).
        let loss = head::mean(
            &now.log_pi
                .iter()
                .zip(&q_min)
                .map(|(l, q)| alpha * l - q)
                .collect::<Vec<_>>(),
        );
        let d_out = now.backward(&d_a, alpha / b as f32);
        let (alpha_loss, d_log_alpha) = head::alpha_loss(log_alpha, &now.log_pi, p.target_entropy);
        let log_pi_mean = head::mean(&now.log_pi);
        let train_encoder = actor_tape.is_some();
        let policy = &self.host.policy;
        let g = dense::backward(policy, pi_tape, &d_out, true, train_encoder, threads);
        let mut g_actor = GradientsParams::new();
        if let (Some(e), Some(t)) = (&self.actor.encoder, &actor_tape) {
            let d = columns(&[&g], pi_in.len() / b, 0, pi_in.len() / b - obs_dim);
            e.gradients_of(t, &d, plain_device, &mut g_actor);
        }
        let mut actor = self.actor.clone();
        if !g_actor.is_empty() {
            actor = self.actor_opt.step(p.actor_lr, actor, g_actor);
        }
        let lr = p.actor_lr as f32;
        let mlp = actor.policy.mlp();
        mlp.adam_host(&mut self.host.policy, &g, &mut self.actor_opt, lr);
        self.actor = actor;
        let mut log_alpha = [self.log_alpha];
        let lr = p.alpha_lr as f32;
        (self.alpha_opt).update(self.log_alpha_id, &mut log_alpha, &[d_log_alpha], lr);
        self.log_alpha = log_alpha[0];
        PolicyStep {
            loss,
            alpha_loss,
            log_pi_mean,
        }
    }

    /// Targets: θ̄ ← τ θ + (1 − τ) θ̄ (the MLPs on their host copies; the encoder with
    /// `encoder_tau`).
    fn update_targets(&mut self, p: &SacParams) {
        for (target, source) in self.host.target.iter_mut().zip(&self.host.critic) {
            for (t, s) in target.iter_mut().zip(source) {
                for (t, s) in [(&mut t.w, &s.w), (&mut t.b, &s.b)] {
                    for (t, s) in t.iter_mut().zip(s) {
                        *t = *t * (1.0 - p.tau) + s * p.tau;
                    }
                }
            }
        }
        let target = self.target.clone();
        self.target = Critic {
            twin: target.twin,
            encoder: polyak_update(&self.critic.encoder.valid(), target.encoder, p.encoder_tau),
        };
    }
}

/// What an update's steps share: the batch's sizes, the threads and the devices.
struct Dims {
    b: usize,
    obs_dim: usize,
    a_dim: usize,
    threads: usize,
    device: Device,
    plain_device: Device,
}

/// What the critics' step leaves the policy's: φ(s) rows (features beside s) and their
/// width, s on the host, and its own scalars.
struct CriticStep {
    phi: Vec<f32>,
    f_phi: usize,
    obs: Vec<f32>,
    loss: f32,
    q_mean: f32,
}

/// The policy's and the temperature's step's scalars.
struct PolicyStep {
    loss: f32,
    alpha_loss: f32,
    log_pi_mean: f32,
}

/// ε [B, A] of a Gaussian draw: `given`, or standard normal draws on `device`.
fn draw(given: Option<Tensor<2>>, shape: [usize; 2], device: &Device) -> Vec<f32> {
    host(&given.unwrap_or_else(|| Tensor::random(shape, Distribution::Normal(0.0, 1.0), device)))
}

/// A tensor's elements on the host.
fn host(t: &Tensor<2>) -> Vec<f32> {
    t.clone()
        .into_data()
        .try_into_vec::<f32>()
        .expect("f32 tensor")
}

/// [features, s] rows: an encoder's features beside the state vector `obs` [B, O].
fn with_features(tape: Option<&EncoderTape>, obs: &[f32], obs_dim: usize) -> Vec<f32> {
    match tape {
        Some(t) => {
            let f = host(&t.features);
            dense::concat(&f, t.features.dims()[1], obs, obs_dim)
        }
        None => obs.to_vec(),
    }
}

/// Columns [from, from + n) of the summed input gradients of `grads` (rows of `width`).
fn columns(grads: &[&dense::Grads], width: usize, from: usize, n: usize) -> Vec<f32> {
    let dx: Vec<&Vec<f32>> = grads
        .iter()
        .map(|g| g.dx.as_ref().expect("input gradient asked for"))
        .collect();
    let rows = dx[0].len() / width;
    let mut out = vec![0.0f32; rows * n];
    for d in dx {
        for (o, row) in out.chunks_exact_mut(n).zip(d.chunks_exact(width)) {
            for (a, v) in o.iter_mut().zip(&row[from..from + n]) {
                *a += v;
            }
        }
    }
    out
}

/// The batch on the plain device (for quantities the paper holds fixed).
fn plain(batch: &Batch) -> Batch {
    Batch {
        obs: batch.obs.clone().without_autodiff(),
        action: batch.action.clone().without_autodiff(),
        reward: batch.reward.clone().without_autodiff(),
        discount: batch.discount.clone().without_autodiff(),
        next_obs: batch.next_obs.clone().without_autodiff(),
        obs_images: batch.obs_images.clone(),
        next_images: batch.next_images.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;

    // The losses as tensor operations, for autodiff to check `crate::head` against.

    /// Eq. (SAC 5): L_Q = E[(Q1(s, a) − y)²] + E[(Q2(s, a) − y)²].
    fn critic_loss(q1: Tensor<2>, q2: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
        (q1 - y.clone()).square().mean() + (q2 - y).square().mean()
    }

    /// Eq. (SAC 7): L_π = E[α log π(ã|s) − min_i Q_i(s, ã)], α held fixed.
    fn actor_loss(log_pi: Tensor<2>, q_min: Tensor<2>, alpha: f32) -> Tensor<1> {
        (log_pi * alpha - q_min).mean()
    }

    /// Eq. (SAC 18): L_α = E[−α (log π(ã|s) + H̄)], log π held fixed; α = exp(log α) keeps α > 0.
    fn alpha_loss(log_alpha: Tensor<1>, log_pi: Tensor<2>, target_entropy: f32) -> Tensor<1> {
        let alpha = log_alpha.exp().unsqueeze::<2>();
        (alpha * (log_pi.detach() + target_entropy)).mean().neg()
    }

    #[test]
    fn the_host_head_and_losses_match_autodiff() {
        let device = Device::flex().autodiff();
        device.seed(11);
        let (b, a) = (5, 3);
        let bounds = [-5.0, 2.0];
        let policy = Policy::new(4, &[8], a, &device).with_log_std_bounds(bounds);
        let out: Vec<f32> = (0..b * 2 * a)
            .map(|i| ((i * 29 % 23) as f32 / 5.0) - 2.3)
            .collect();
        let eps: Vec<f32> = (0..b * a)
            .map(|i| ((i * 17 % 13) as f32 / 4.0) - 1.5)
            .collect();
        let q_min: Vec<f32> = (0..b).map(|i| i as f32 * 0.7 - 1.0).collect();
        let d_a: Vec<f32> = (0..b * a)
            .map(|i| ((i * 7 % 11) as f32 - 5.0) / 20.0)
            .collect();
        let (alpha, log_alpha, entropy) = (0.3f32, 0.3f32.ln(), -3.0);

        // Autodiff: L = α mean(log π) + Σ ã ⊙ d_a (L_π's gradient through ã held as d_a)
        // and L_α, as the update had them.
        let out_t = matrix(&out, b, 2 * a, &device).require_grad();
        let (mu, log_sigma) = policy.head(out_t.clone());
        let eps_t = matrix(&eps, b, a, &device.clone().without_autodiff());
        let (a_t, log_pi_t) = squashed_sample(mu, log_sigma, Some(eps_t));
        let log_alpha_t = Param::from_tensor(Tensor::<1>::from_floats([log_alpha], &device));
        let l_alpha = alpha_loss(log_alpha_t.val(), log_pi_t.clone(), entropy);
        let l_actor = actor_loss(
            log_pi_t.clone().without_autodiff(),
            matrix(&q_min, b, 1, &device.clone().without_autodiff()),
            alpha,
        );
        let l = (log_pi_t.clone() * alpha).mean()
            + (a_t.clone() * matrix(&d_a, b, a, &device)).sum()
            + l_alpha.clone();
        let mut grads = l.backward();
        let want_out = host(&out_t.grad(&grads).unwrap());
        let want_alpha = GradientsParams::from_module(&mut grads, &log_alpha_t)
            .remove::<1>(log_alpha_t.id)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap()[0];

        let s = Squashed::new(&out, &eps, a, bounds);
        let close = |x: f32, y: f32| (x - y).abs() <= 1e-5 + 1e-4 * y.abs();
        for (x, y) in s.action.iter().zip(host(&a_t)) {
            assert!(close(*x, y), "ã {x} vs {y}");
        }
        for (x, y) in s.log_pi.iter().zip(host(&log_pi_t.reshape([b, 1]))) {
            assert!(close(*x, y), "log π {x} vs {y}");
        }
        for (x, y) in s.backward(&d_a, alpha / b as f32).iter().zip(&want_out) {
            assert!(close(*x, *y), "dL/d out {x} vs {y}");
        }
        let (la, d_la) = head::alpha_loss(log_alpha, &s.log_pi, entropy);
        assert!(close(la, l_alpha.into_scalar::<f32>()), "L_α");
        assert!(
            close(d_la, want_alpha),
            "dL_α/d log α {d_la} vs {want_alpha}"
        );
        let lp: Vec<f32> = s
            .log_pi
            .iter()
            .zip(&q_min)
            .map(|(l, q)| alpha * l - q)
            .collect();
        assert!(close(head::mean(&lp), l_actor.into_scalar::<f32>()), "L_π");

        // L_Q and its derivatives in Q1 and Q2.
        let (q1, q2, y) = (
            vec![0.5, -1.0, 2.0],
            vec![0.0, 1.5, 2.5],
            vec![1.0, 0.0, 2.0],
        );
        let q1_t = matrix(&q1, 3, 1, &device).require_grad();
        let q2_t = matrix(&q2, 3, 1, &device).require_grad();
        let l_q = critic_loss(q1_t.clone(), q2_t.clone(), matrix(&y, 3, 1, &device));
        let (loss, d1, d2) = head::critic_loss(&q1, &q2, &y);
        assert!(close(loss, l_q.clone().into_scalar::<f32>()), "L_Q");
        let g = l_q.backward();
        for (mine, q) in [(d1, q1_t), (d2, q2_t)] {
            for (x, y) in mine.iter().zip(host(&q.grad(&g).unwrap())) {
                assert!(close(*x, y), "dL_Q/dQ {x} vs {y}");
            }
        }
    }

    fn params() -> SacParams {
        SacParams {
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-3,
            critic_lr: 3e-3,
            alpha_lr: 3e-3,
            init_alpha: 0.2,
            target_entropy: -1.0,
            encoder_tau: 0.005,
            shared_encoder: true,
        }
    }

    #[test]
    fn log_pi_matches_the_density_of_a_squashed_gaussian() {
        // With σ → e^-5 the sample is ≈ tanh(μ); check log π against the closed form at
        // the sampled point for a one-dimensional policy.
        let device = Device::flex();
        device.seed(3);
        let policy = Policy::new(2, &[8], 1, &device);
        let obs = matrix(&[0.3, -0.2], 1, 2, &device);
        let (mu, log_sigma) = policy.forward(obs.clone());
        let (a, log_pi) = sample_action(&policy, obs);
        let (mu, ls) = (mu.into_scalar::<f32>(), log_sigma.into_scalar::<f32>());
        let (a, lp) = (a.into_scalar::<f32>(), log_pi.into_scalar::<f32>());
        let u = a.atanh();
        let sigma = ls.exp();
        let expected = -0.5 * ((u - mu) / sigma).powi(2)
            - ls
            - 0.5 * (2.0 * std::f32::consts::PI).ln()
            - (1.0 - a * a).ln();
        assert!((lp - expected).abs() < 1e-3, "{lp} vs {expected}");
    }

    #[test]
    fn critics_fit_a_constant_reward_of_a_terminal_transition() {
        // With discount 0, y = r: the critic loss must fall toward zero.
        let mut sac = Sac::new(params(), &PolicyShape::state(3, &[32, 32], 1), 1).unwrap();
        let device = sac.device().clone();
        let b = 64;
        let obs: Vec<f32> = (0..b * 3)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect();
        let act: Vec<f32> = (0..b).map(|i| ((i * 13 % 17) as f32 / 8.5) - 1.0).collect();
        let rew = vec![1.0; b];
        let disc = vec![0.0; b];
        let batch = Batch::from_slices([&obs, &act, &rew, &disc, &obs], b, 3, 1, &device);
        let first = sac.update(&batch).critic_loss;
        let mut last = first;
        for _ in 0..300 {
            last = sac.update(&batch).critic_loss;
        }
        assert!(
            last < 0.05 * first && last < 0.05,
            "critic loss {first} -> {last}"
        );
    }

    #[test]
    fn the_policy_moves_toward_higher_q_and_alpha_follows_the_entropy_target() {
        // Reward = a (one-dimensional, terminal): the optimal action is +1.
        let mut sac = Sac::new(params(), &PolicyShape::state(2, &[32, 32], 1), 2).unwrap();
        let device = sac.device().clone();
        let b = 128;
        let obs: Vec<f32> = (0..b * 2)
            .map(|i| ((i * 7 % 29) as f32 / 14.5) - 1.0)
            .collect();
        let act: Vec<f32> = (0..b).map(|i| (i as f32 / b as f32) * 2.0 - 1.0).collect();
        let rew = act.clone();
        let disc = vec![0.0; b];
        let batch = Batch::from_slices([&obs, &act, &rew, &disc, &obs], b, 2, 1, &device);
        // Eq. (SAC 18)'s gradient: α rises while the policy's entropy −log π is below the
        // target H̄ (log π + H̄ > 0) and falls while it is above. Checked on the first update
        // (Adam's first step follows the gradient's sign) and on every window of 50 updates
        // whose batches all lie on one side of the target.
        let target = params().target_entropy;
        let mut alpha = vec![sac.log_alpha().exp()];
        let mut side = Vec::new();
        for _ in 0..400 {
            let info = sac.update(&batch);
            side.push(info.log_pi_mean + target > 0.0);
            alpha.push(sac.log_alpha().exp());
        }
        let direction_ok = |from: usize, to: usize, below_target: bool| {
            if below_target {
                alpha[to] > alpha[from]
            } else {
                alpha[to] < alpha[from]
            }
        };
        assert!(direction_ok(0, 1, side[0]), "first update: α {alpha:?}");
        let mut windows = 0;
        for w in (0..400).step_by(50) {
            let window = &side[w..w + 50];
            if window.iter().all(|&s| s == window[0]) {
                windows += 1;
                assert!(
                    direction_ok(w, w + 50, window[0]),
                    "updates {w}..{}: entropy {} the target, α {} -> {}",
                    w + 50,
                    if window[0] { "below" } else { "above" },
                    alpha[w],
                    alpha[w + 50]
                );
            }
        }
        assert!(
            windows > 0,
            "no window of batches on one side of the target"
        );
        let policy = sac.acting();
        let (mu, _) = policy.forward(matrix(&obs[..2], 1, 2, &Device::flex()), None);
        let mean_action = mu.into_scalar::<f32>().tanh();
        assert!(mean_action > 0.5, "policy mean action {mean_action}");
    }
}

#[cfg(test)]
mod visual_tests {
    use super::*;
    use crate::network::{ConvSpec, PolicyInference};
    use crate::params;

    const SIDE: usize = 12;

    fn shape() -> PolicyShape {
        PolicyShape {
            obs_dim: 1,
            action_dim: 1,
            hidden: vec![32, 32],
            conv: Some(ConvSpec {
                channels: 8,
                kernel: 3,
                strides: vec![1, 1],
            }),
            frame: FrameShape {
                width: SIDE,
                height: SIDE,
                channels: 3,
            },
            frame_stack: 1,
            log_std_bounds: [-5.0, 2.0],
        }
    }

    /// B frames with a bright 3×3 square, left half or right half at random rows; the
    /// state vector carries nothing (0).
    fn frames(b: usize) -> (Vec<u8>, Vec<f32>) {
        let mut bytes = vec![20u8; b * SIDE * SIDE * 3];
        let mut side = Vec::with_capacity(b);
        for i in 0..b {
            let right = i % 2 == 1;
            let col = if right { 7 + (i / 2) % 3 } else { (i / 2) % 3 };
            let row = (i * 5) % (SIDE - 3);
            for r in row..row + 3 {
                for c in col..col + 3 {
                    let px = (i * SIDE * SIDE + r * SIDE + c) * 3;
                    bytes[px..px + 3].fill(230);
                }
            }
            side.push(if right { 1.0 } else { -1.0 });
        }
        (bytes, side)
    }

    /// The settings of the pixel tests: fast learning rates, a small initial α.
    fn pixel_params(shared: bool) -> SacParams {
        SacParams {
            gamma: 0.99,
            tau: 0.01,
            actor_lr: 3e-3,
            critic_lr: 3e-3,
            alpha_lr: 3e-3,
            init_alpha: 0.1,
            target_entropy: -1.0,
            encoder_tau: 0.05,
            shared_encoder: shared,
        }
    }

    fn learns_from_pixels(shared: bool) {
        // Terminal transitions with r = a · side: the best action is the square's side,
        // which only the image tells.
        let params = pixel_params(shared);
        let mut sac = Sac::new(params, &shape(), 5).unwrap();
        let device = sac.device().clone();
        let b = 64;
        let (img, side) = frames(b);
        let obs = vec![0.0; b];
        let act: Vec<f32> = (0..b)
            .map(|i| ((i * 37 % 64) as f32 / 32.0) - 1.0)
            .collect();
        let rew: Vec<f32> = act.iter().zip(&side).map(|(a, s)| a * s).collect();
        let disc = vec![0.0; b];
        let frame = shape().frame;
        let batch = Batch::from_slices([&obs, &act, &rew, &disc, &obs], b, 1, 1, &device)
            .with_frames(&img, &img, 1, frame);
        for _ in 0..300 {
            sac.update(&batch);
        }
        // The actors' network with the published weights picks the side from pixels.
        let mut inference = PolicyInference::new(&shape()).unwrap();
        assert_eq!(
            inference.layout_hash(),
            params::layout_hash(&params::layout(&sac.acting()))
        );
        inference
            .load_flat(&params::flatten(&sac.acting()))
            .unwrap();
        let stack = SIDE * SIDE * 3;
        let (mut mean, mut log_std) = ([0.0f32], [0.0f32]);
        let mut right = 0;
        for i in 0..b {
            inference.distribution(
                &[0.0],
                &img[i * stack..(i + 1) * stack],
                &mut mean,
                &mut log_std,
            );
            if (mean[0].tanh() > 0.0) == (side[i] > 0.0) {
                right += 1;
            }
        }
        assert!(
            right >= b * 9 / 10,
            "shared {shared}: {right}/{b} sides right"
        );
    }

    #[test]
    fn a_visual_policy_learns_the_action_its_image_asks_for_with_a_shared_encoder() {
        learns_from_pixels(true);
    }

    #[test]
    fn a_visual_policy_learns_the_action_its_image_asks_for_with_its_own_encoder() {
        learns_from_pixels(false);
    }

    fn resumes_from_its_checkpoint_exactly(shared: bool) {
        let params = pixel_params(shared);
        let mut a = Sac::new(params, &shape(), 5).unwrap();
        let device = a.device().clone();
        let b = 8;
        let (img, side) = frames(b);
        let obs = vec![0.5; b];
        let act: Vec<f32> = (0..b).map(|i| i as f32 / 8.0 - 0.5).collect();
        let rew: Vec<f32> = act.iter().zip(&side).map(|(a, s)| a * s).collect();
        let disc = vec![0.9; b];
        let batch = Batch::from_slices([&obs, &act, &rew, &disc, &obs], b, 1, 1, &device)
            .with_frames(&img, &img, 1, shape().frame);
        for _ in 0..3 {
            a.update(&batch);
        }
        // A learner started afresh (another seed) from the checkpoint's tensors...
        let tensors = a.checkpoint_tensors();
        assert!(tensors.keys().any(|k| k.starts_with("adam.critic.")));
        let mut r = Sac::new(params, &shape(), 99).unwrap();
        r.load_checkpoint(&tensors, std::path::Path::new("ckpt"))
            .unwrap();
        // ...makes the same next update: networks, α and Adam's moments all carried over.
        let noise = || {
            (
                Tensor::<2>::from_data(
                    burn::tensor::TensorData::new(vec![0.3f32; b], [b, 1]),
                    &device,
                ),
                Tensor::<2>::from_data(
                    burn::tensor::TensorData::new(vec![-0.2f32; b], [b, 1]),
                    &device,
                ),
            )
        };
        let ia = a.update_with_noise(&batch, Some(noise()));
        let ir = r.update_with_noise(&batch, Some(noise()));
        assert_eq!(ia.critic_loss, ir.critic_loss);
        assert_eq!(params::flatten(&a.acting()), params::flatten(&r.acting()));
        assert_eq!(params::flatten(&a.critic()), params::flatten(&r.critic()));
        assert_eq!(params::flatten(&a.target()), params::flatten(&r.target()));
        assert_eq!(a.log_alpha(), r.log_alpha());
        // A checkpoint that lacks part of the optimiser state is refused, naming it.
        let mut partial = tensors.clone();
        let key = partial
            .keys()
            .find(|k| k.starts_with("adam.actor.") && k.ends_with(".v"))
            .cloned()
            .unwrap();
        partial.remove(&key);
        let err = r
            .load_checkpoint(&partial, std::path::Path::new("ckpt"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("ckpt") && err.contains("incomplete"), "{err}");
    }

    #[test]
    fn a_learner_resumes_from_its_checkpoint_exactly_with_a_shared_encoder() {
        resumes_from_its_checkpoint_exactly(true);
    }

    #[test]
    fn a_learner_resumes_from_its_checkpoint_exactly_with_its_own_encoder() {
        resumes_from_its_checkpoint_exactly(false);
    }

    #[test]
    fn frames_become_channels_last_images_in_zero_one() {
        // One stack of 2 frames of 2×1 pixels: frame k, pixel p, colour c = 100k + 10p + c.
        let bytes: Vec<u8> = (0..2)
            .flat_map(|k| {
                (0..2).flat_map(move |p| (0..3).map(move |c| (100 * k + 10 * p + c) as u8))
            })
            .collect();
        let frame = FrameShape {
            width: 2,
            height: 1,
            channels: 3,
        };
        let x = images_from_frames(&bytes, 1, 2, frame);
        assert_eq!((x.n, x.height, x.width, x.channels), (1, 1, 2, 6));
        let v = &x.data;
        // Pixels in row-major order; channel 3k + c holds colour c of frame k.
        for k in 0..2 {
            for c in 0..3 {
                for p in 0..2 {
                    let want = (100 * k + 10 * p + c) as f32 / 255.0;
                    assert!((v[p * 6 + 3 * k + c] - want).abs() < 1e-6);
                }
            }
        }
    }
}
