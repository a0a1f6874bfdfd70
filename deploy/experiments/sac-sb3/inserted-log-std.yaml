# Issue 31 part 6 (SAC per sample against SB3, deploy/results/sac-sb3.md): inserted.yaml's
# normaliser with log-std-5-5.yaml's log sigma bounds [-5, 5].
# Everything else as sac-pusher-cube-jointvel.yaml.
# armrl sweep deploy/experiments/sac-sb3/sweep3.yaml --runs-dir runs
experiment: sac-sb3-inserted-log-std
seed: 1
total_env_steps: 200000

actors:
  count: 2
  mode: simulation
  learning_starts: 5000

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

# One SAC update of 128 transitions per env step. On 2 cores the learner is the
# bottleneck: a 128-128 network updates about 4x faster than 256-256 (armrl bench sac),
# which for this 21-dimensional task buys far more updates in 15 minutes than it costs.
replay:
  capacity: 1000000
  min_size_to_sample: 5000
  samples_per_insert: 128.0
  error_buffer: 12800.0
  # n-step returns: 3 steps of reward before the bootstrap (deploy/results/sac-ablation.md).
  n_step: 3

learner:
  # The object's position is in metres beside joint features in [-1, 1]: normalised, a
  # centimetre of the object is visible to the networks. This is what made SAC learn the
  # push at all (deploy/results/sac-ablation.md: 15 cm -> 2-3 cm median at 170k steps).
  normalise_observations: true
  observation_statistics: inserted
  # Evaluate a moving average of the policy over its last ~5000 updates: the newest swings
  # from one checkpoint to the next (1.4, 0.7, 1.5 cm median, 10k updates apart).
  policy_average_updates: 5000
  log_std_bounds: [-5.0, 5.0]
  hidden: [128, 128]
  batch_size: 128
  gamma: 0.99
  tau: 0.005
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
  alpha_lr: 3.0e-4
  init_alpha: 1.0
  threads: 1
  publish_weights_every: 10
  # A checkpoint every 5,000 updates, all kept: the one at 95,000 updates (100k env steps,
  # 5,000 of them random) is evaluated beside the final one.
  checkpoint_every: 5000
  keep_checkpoints: 40
