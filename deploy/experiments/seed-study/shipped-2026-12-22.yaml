# Seed study (issue 31): the main job's file as it was shipped until 2026-12-23 (the paper's
# learner: the fixed KL penalty alone), the baseline of the study's variants.
# The main job: seed 001's pusher (UR5-class arm, stick end-effector, 4 cm cube, joint
# velocity control, near start) learned with the paper's learner, PPO with a fixed KL
# penalty (ε 0.2, β 0.01, entropy 0.001, separate 64-64 policy and value MLPs, free log σ),
# on-policy data through replay's queue table, 2 actors and the learner on a 2-core
# machine (16–25k env steps/s on the AMD EPYC and AVX-512 VMs of the README).
# `armrl train deploy/experiments/pusher-cube-jointvel.yaml`
# ends with `armrl eval` of the final policy on 50 fresh episodes. The same task with SAC:
# sac-pusher-cube-jointvel.yaml.
experiment: pusher-cube-jointvel
seed: 1
total_env_steps: 20000000   # 13–21 minutes on 2 cores (README, deploy/results/main-job.md)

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
  queue_fragments: 32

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
    fragments_per_batch: 16
    epochs: 10
    minibatch_size: 64
    lr: 3.0e-4
    gae_lambda: 0.95
    clip_epsilon: 0.2
    kl_beta: 0.01
    entropy_coef: 0.001
    init_log_std: 0.0
    max_policy_lag: 2
