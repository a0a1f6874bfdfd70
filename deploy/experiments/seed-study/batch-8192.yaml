# Seed study (issue 31): the main job's file (KL stop + bounds loss) with one change, a
# batch four times as large: 64 fragments of 128 steps (8,192 transitions, about 27
# episodes' starts from the two actors) in place of 16 (2,048, about 7), minibatches of 256
# in place of 64, so each batch still takes 10 epochs × 32 minibatch steps; the queue holds
# two batches (128 fragments) as the main job's holds two of its own (32).
# Why (deploy/results/seed-study.md, "The starts a run gives up"): the starts on the base's
# side (the back half, about 17 % of them) are where seeds differ. Seed 4's recorded
# training episodes there went from a median 3.1 cm to 11.9 cm over its run while the
# other starts improved from 1.8 to 0.7 cm; seed 1's swung 0.6 -> 3.3 -> 0.6 cm. A batch
# of 2,048 steps holds about 7 starts and none of the back half in about 27 % of batches
# (0.83^7), and each such batch moves the policy by up to the KL target with no regard for
# them. With 27 starts per batch that happens in under 1 % of batches. The price: a quarter
# of the policy iterations (2,441 over 20M steps in place of 9,765); whether it costs more
# than it gains is what the study measures.
# The main job: seed 001's pusher (UR5-class arm, stick end-effector, 4 cm cube, joint
# velocity control, near start) learned with the paper's learner, PPO with a fixed KL
# penalty (ε 0.2, β 0.01, entropy 0.001, separate 64-64 policy and value MLPs, free log σ)
# and an early stop of the policy's epochs at a KL target (below),
# on-policy data through replay's queue table, 2 actors and the learner on a 2-core
# machine (16–25k env steps/s on the AMD EPYC and AVX-512 VMs of the README).
# `armrl train deploy/experiments/pusher-cube-jointvel.yaml`
# ends with `armrl eval` of the final policy on 50 fresh episodes. The same task with SAC:
# sac-pusher-cube-jointvel.yaml.
experiment: study-batch-8192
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
