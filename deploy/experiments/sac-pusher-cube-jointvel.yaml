# The main job's task (seed 001's pusher: UR5-class arm, stick end-effector, 4 cm cube,
# joint velocity control, near start) learned with SAC by 2 actors and one learner on a
# 2-core machine: the best SAC found (deploy/results/sac-ablation.md), which ends about
# 1.1 cm from the goal in 16 minutes; the main job itself (pusher-cube-jointvel.yaml) is
# PPO's, which gets further in less time. `armrl train deploy/experiments/sac-pusher-cube-jointvel.yaml`
experiment: sac-pusher-cube-jointvel
seed: 1
total_env_steps: 600000   # about 16 minutes at ~620 steps/s on 2 cores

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
  # Evaluate a moving average of the policy over its last ~5000 updates: the newest swings
  # from one checkpoint to the next (1.4, 0.7, 1.5 cm median, 10k updates apart).
  policy_average_updates: 5000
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
  checkpoint_every: 10000
