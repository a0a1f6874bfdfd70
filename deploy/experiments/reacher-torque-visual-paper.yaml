# Seed 000's visual reacher with the paper's and its published code's settings
# (github.com/amir-noohian/torque-visual-reacher-rl, built on ReLoD's SAC-RAD): 160x90 RGB
# wrist camera, 3 stacked frames, 4 convolutions of 32 3x3 filters with strides 2, 2, 2, 1
# and a spatial softmax, shared by the critics and the policy (the policy reads it without
# gradient), MLPs of 1024-1024, batch 256, learning rates 3e-4, tau 0.005 for critics and
# encoder, initial temperature 0.1, log sigma in [-10, 2], 5000 random steps, at most 0.6
# updates per env step.
# Not reproduced: RAD's 1% random-crop augmentation.
#
# On 2 CPU cores one update of this network takes seconds (`armrl bench sac --task visual
# --shared-encoder`), so 60k env steps take days here; reacher-torque-visual.yaml is the
# variant that learns in hours.
# armrl train deploy/experiments/reacher-torque-visual-paper.yaml
experiment: reacher-torque-visual-paper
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
    image_width: 160
    image_height: 90
    control_hz: 25.0
    episode_steps: 150
    torque_scale: [4.0, 4.0, 4.0, 4.0, 0.4, 0.4, 0.4]
    torque_limit: [80.0, 80.0, 80.0, 80.0, 8.0, 8.0, 8.0]
    gravity_compensation: true
    safety: reactive
    safety_box_min_m: [0.5, -0.1, 0.25]
    safety_box_max_m: [0.7, 0.1, 0.65]

# 0.6 updates of 256 transitions per env step: 153.6 samples per insert.
replay:
  capacity: 100000
  # A snapshot holds every frame (about 4 GB here, some 10 s of disk writes); it is written
  # in the background (actors wait ~2 ms, deploy/results/snapshot.md). The steps since the
  # last one are in replay's write-ahead log (replay/log/, up to 300 s of frames on disk): a
  # restarted replay loses none it acknowledged.
  snapshot_every_s: 300.0
  min_size_to_sample: 5000
  samples_per_insert: 153.6
  error_buffer: 15360.0
  frame_stack: 3

learner:
  hidden: [1024, 1024]
  batch_size: 256
  encoder:
    channels: 32
    kernel: 3
    strides: [2, 2, 2, 1]
    shared: true
    tau: 0.005
  gamma: 0.99
  tau: 0.005
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
  alpha_lr: 3.0e-4
  init_alpha: 0.1
  log_std_bounds: [-10.0, 2.0]
  threads: 1
  publish_weights_every: 1
  checkpoint_every: 2000
