# Seed 001's comparison at the main job's budget and with its learner (issue 31 part 4): the
# row of ppo-grid/ppo-cube-jointvel-far.yaml with the main job's KL stop, bounds loss and
# batches of 8,192 transitions, 20M env steps.
# armrl sweep deploy/experiments/grid-main/sweep.yaml --runs-dir runs
experiment: main-cube-jointvel-far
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
    control: joint_velocity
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
