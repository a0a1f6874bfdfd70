# Seed 001's Fig. 6 row the grid had not run (issue 35 item 4): main-cube-jointvel-far.yaml
# under joint position control, the main job's learner and budget, 20M env steps.
# armrl sweep deploy/experiments/grid-main/sweep-far-rows.yaml --runs-dir runs
experiment: main-cube-jointpos-far
seed: 1
total_env_steps: 20000000

actors:
  count: 2
  mode: simulation
  learning_starts: 0

env:
  task: pusher
  pusher:
    object: cube
    control: joint_position
    start: far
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
    target_kl: 0.05
    bounds_loss_coef: 0.1
