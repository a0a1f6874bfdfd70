# Fully resolved experiment of this run (every default filled in).
experiment: pusher-cube-jointvel
seed: 1
total_env_steps: 20000000
actors:
  count: 2
  mode: simulation
  learning_starts: 0
  replay_timeout_s: 30.0
env:
  task: pusher
  pusher:
    urdf: null
    end_effector_link: stick
    object: cube
    control: joint_velocity
    start: near
    features: simple
    episode_steps: 300
    control_hz: 50.0
    physics_substeps: 1
    physics_solver_iterations: 2
    physics_pgs_iterations: 8
    base_xyz_m:
    - -0.45
    - 0.0
    - 0.0
    goal_xy_m:
    - 0.0
    - 0.15
    object_start_radius_m: 0.075
    cube_side_m: 0.04
    sphere_radius_m: 0.02
    rolling_friction: 0.1
    friction: 1.0
    near_height_m: 0.06
    reward_scale_c: 1.0
    reward_decay_d_per_cm2: 0.01
    max_joint_speed_rad_s: 1.0
    joint_stiffness: 400.0
    joint_damping: 40.0
    ee_max_linear_m_s: 0.2
    ee_max_angular_rad_s: 1.0
    ee_workspace_min_m:
    - -0.15
    - -0.15
    - 0.005
    ee_workspace_max_m:
    - 0.15
    - 0.3
    - 0.25
    ik: dls
    ik_limit_margin_rad: 0.05
    dls_lambda: 0.01
    singularity_penalty: true
    motor_gain_per_s: 50000.0
  reacher:
    urdf: null
    end_effector_link: panda_tcp
    camera_link: camera
    observation: image
    image_width: 160
    image_height: 90
    camera_hfov_deg: 70.0
    control_hz: 25.0
    episode_steps: 150
    physics_substeps: 4
    physics_solver_iterations: 1
    torque_scale:
    - 4.0
    - 4.0
    - 4.0
    - 4.0
    - 0.4
    - 0.4
    - 0.4
    torque_limit:
    - 80.0
    - 80.0
    - 80.0
    - 80.0
    - 8.0
    - 8.0
    - 8.0
    gravity_compensation: true
    joint_friction: identified
    reward_target_weight: 100.0
    reward_torque_weight: 0.1
    safety: reactive
    safety_box_min_m:
    - 0.5
    - -0.1
    - 0.25
    safety_box_max_m:
    - 0.7
    - 0.1
    - 0.65
    target_region_min_m:
    - 0.45
    - -0.2
    target_region_max_m:
    - 0.8
    - 0.2
    target_radii_m:
    - 0.06
    - 0.06
    - 0.025
    start_positions: null
replay:
  capacity: 1000000
  min_size_to_sample: 5000
  samples_per_insert: 256.0
  error_buffer: 25600.0
  step_buffer: 1024
  idle_sleep_us: 200
  frame_stack: 1
  snapshot_every_s: 60.0
  n_step: 1
  queue_fragments: 32
learner:
  algorithm: ppo
  ppo:
    hidden:
    - 64
    - 64
    fragment_steps: 128
    fragments_per_batch: 16
    epochs: 10
    minibatch_size: 64
    lr: 0.0003
    gae_lambda: 0.95
    clip_epsilon: 0.2
    kl_beta: 0.01
    entropy_coef: 0.001
    value_coef: 0.5
    init_log_std: 0.0
    max_policy_lag: 2
    normalise_advantages: true
  hidden:
  - 256
  - 256
  encoder:
    channels: 32
    kernel: 3
    strides:
    - 2
    - 2
    - 2
    - 1
    shared: true
    tau: null
  log_std_bounds:
  - -5.0
  - 2.0
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  actor_lr: 0.0003
  critic_lr: 0.0003
  alpha_lr: 0.0003
  init_alpha: 1.0
  lr_schedule: linear
  target_entropy: null
  normalise_observations: true
  policy_average_updates: 0
  threads: 1
  publish_weights_every: 10
  stats_every: 50
  checkpoint_every: 50000
  keep_checkpoints: 3
supervisor:
  progress_interval_s: 1.0
  stop_timeout_s: 10.0
  start_timeout_s: 30.0
  heartbeat_timeout_s: 30.0
  restart:
    actor:
      max_restarts: 3
      backoff_s: 1.0
      backoff_max_s: 30.0
    learner:
      max_restarts: 3
      backoff_s: 1.0
      backoff_max_s: 30.0
    replay:
      max_restarts: 3
      backoff_s: 1.0
      backoff_max_s: 30.0
    recorder:
      max_restarts: 3
      backoff_s: 1.0
      backoff_max_s: 30.0
record:
  enabled: true
  every_episodes: 10
  actors: 1
