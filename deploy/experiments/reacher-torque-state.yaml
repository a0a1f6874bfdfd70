# Seed 000's torque-controlled reacher with the target's position in place of the image:
# the same arm, torques, gravity compensation, safety box and reward (R_target still comes
# from the rendered wrist-camera image), for fast experiments on the control side.
# armrl train deploy/experiments/reacher-torque-state.yaml
experiment: reacher-torque-state
seed: 1
total_env_steps: 60000    # 400 episodes of 6 s

actors:
  count: 2
  mode: simulation
  learning_starts: 5000

env:
  task: reacher
  reacher:
    observation: state
    control_hz: 25.0
    episode_steps: 150
    torque_scale: [4.0, 4.0, 4.0, 4.0, 0.4, 0.4, 0.4]
    torque_limit: [80.0, 80.0, 80.0, 80.0, 8.0, 8.0, 8.0]
    gravity_compensation: true
    safety: reactive
    safety_box_min_m: [0.5, -0.1, 0.25]
    safety_box_max_m: [0.7, 0.1, 0.65]

# As the main job: one update of 128 transitions per env step, a 128-128 network.
replay:
  capacity: 1000000
  min_size_to_sample: 5000
  samples_per_insert: 128.0
  error_buffer: 12800.0

learner:
  hidden: [128, 128]
  batch_size: 128
  gamma: 0.99
  tau: 0.005
  threads: 1
  publish_weights_every: 10
  checkpoint_every: 5000
