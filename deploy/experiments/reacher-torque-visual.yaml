# Seed 000's visual reacher, sized to learn in hours on 2 CPU cores. The same arm, torques,
# gravity compensation, safety box and reward as reacher-torque-visual-paper.yaml; the
# learner is 30-50x cheaper per update (`armrl bench sac --task visual --shared-encoder`:
# 3.3 s for the paper's network on one 160x90 frame, 65-110 ms for this one, on 2 vCPUs):
# - 80x45 image (a quarter of the pixels): the target is a large blob, and R_target is a
#   fraction of the image, so it is the same reward at either size;
# - 1 frame, not 3: the target does not move and the joint velocities are in the state
#   vector, so a stack adds motion cues the policy already has, at 3x the first layer;
# - 16 filters per convolution, strides 2, 2, 1, 1 (a 6x15 map for the spatial softmax,
#   where the paper's strides would leave 2x7 of this image);
# - MLPs of 256-256 on 32 + 21 features, batch 64, 0.5 updates per env step.
# armrl train deploy/experiments/reacher-torque-visual.yaml
experiment: reacher-torque-visual
seed: 1
total_env_steps: 60000    # 400 episodes of 6 s

actors:
  count: 1
  mode: simulation
  learning_starts: 5000

env:
  task: reacher
  reacher:
    observation: image
    image_width: 80
    image_height: 45
    control_hz: 25.0
    episode_steps: 150
    torque_scale: [4.0, 4.0, 4.0, 4.0, 0.4, 0.4, 0.4]
    torque_limit: [80.0, 80.0, 80.0, 80.0, 8.0, 8.0, 8.0]
    gravity_compensation: true
    safety: reactive
    safety_box_min_m: [0.5, -0.1, 0.25]
    safety_box_max_m: [0.7, 0.1, 0.65]

# 0.5 updates of 64 transitions per env step.
replay:
  capacity: 100000
  # A snapshot holds every frame (about 4 GB here, some 10 s of disk writes); it is written
  # in the background (actors wait ~2 ms, deploy/results/snapshot.md). A restarted replay
  # loses the steps since the last one.
  snapshot_every_s: 300.0
  min_size_to_sample: 5000
  samples_per_insert: 32.0
  error_buffer: 6400.0
  frame_stack: 1

learner:
  hidden: [256, 256]
  batch_size: 64
  encoder:
    channels: 16
    kernel: 3
    strides: [2, 2, 1, 1]
    shared: true
  gamma: 0.99
  tau: 0.005
  init_alpha: 0.1
  threads: 1
  publish_weights_every: 5
  checkpoint_every: 2000
