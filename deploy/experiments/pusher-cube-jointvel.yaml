# The main job: seed 001's pusher (UR5-class arm, stick end-effector, 4 cm cube, joint
# velocity control, near start) learned with the paper's learner, PPO with a fixed KL
# penalty (ε 0.2, β 0.01, entropy 0.001, separate 64-64 policy and value MLPs, free log σ)
# and an early stop of the policy's epochs at a KL target and batches four times the
# paper's (below), on-policy data through replay's queue table, 2 actors and the learner
# on a 2-core machine (16–25k env steps/s on the AMD EPYC and AVX-512 VMs of the README).
# `armrl train deploy/experiments/pusher-cube-jointvel.yaml`
# ends with `armrl eval` of the final policy on 50 fresh episodes. The same task with SAC:
# sac-pusher-cube-jointvel.yaml.
experiment: pusher-cube-jointvel
seed: 1
total_env_steps: 20000000   # 13–24 minutes on 2 cores (README, deploy/results/main-job.md)

actors:
  count: 2
  mode: simulation
  learning_starts: 0

env:
  task: pusher
  pusher:
    object: cube
    control: joint_velocity
    start: near
    features: simple
    episode_steps: 300
    control_hz: 50.0
    goal_xy_m: [0.0, 0.15]
    object_start_radius_m: 0.075
    reward_scale_c: 1.0
    reward_decay_d_per_cm2: 0.01

replay:
  # Two batches of fragments (below).
  queue_fragments: 128

learner:
  algorithm: ppo
  normalise_observations: true
  gamma: 0.99
  # baselines' pposgd_simple anneals the learning rate linearly to 0.
  lr_schedule: linear
  threads: 1
  checkpoint_every: 50000
  ppo:
    hidden: [64, 64]
    fragment_steps: 128
    # 8,192 transitions per batch (the paper's learner: 2,048), about 27 episodes' starts
    # from the two actors: with 7 (2,048), the starts on the base's side went unseen in a
    # quarter of the batches and some seeds unlearnt them (seed study of issue 31); 10
    # epochs of 32 minibatches of 256 per batch, as the paper's 10 of 32 of 64.
    fragments_per_batch: 64
    epochs: 10
    minibatch_size: 256
    lr: 3.0e-4
    gae_lambda: 0.95
    clip_epsilon: 0.2
    kl_beta: 0.01
    entropy_coef: 0.001
    init_log_std: 0.0
    max_policy_lag: 2
    # Two guards the paper's learner did not have (the seed study of issue 31,
    # deploy/results/seed-study.md): a batch's policy epochs stop at the first minibatch
    # whose KL from the batch's start passes 1.5 × 0.05 (the critic's go on) — without it
    # single batches moved the policy by a KL of 3-7 (p99) and up to 100 once σ was small —
    # and a bounds loss holds the policy's mean within the [-1, 1] actions are clipped to.
    target_kl: 0.05
    bounds_loss_coef: 0.1
