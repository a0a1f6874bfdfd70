# The main job: seed 001's pusher (UR5-class arm, stick end-effector, 4 cm cube, joint
# velocity control, near start) learned with SAC by 2 actors and one learner on a 2-core
# machine. `armrl train deploy/experiments/pusher-cube-jointvel.yaml`
experiment: pusher-cube-jointvel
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

replay:
  capacity: 1000000
  min_size_to_sample: 5000
  samples_per_insert: 128.0   # batch 256: one update per 2 env steps
  error_buffer: 25600.0

learner:
  hidden: [256, 256]
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
  alpha_lr: 3.0e-4
  init_alpha: 1.0
  threads: 1
  publish_weights_every: 10
  checkpoint_every: 10000
