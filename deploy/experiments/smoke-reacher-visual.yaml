# A tiny end-to-end run of the visual reacher for tests: the wrist camera's frames through
# replay (2 stacked) into a conv-encoder learner, on a 32x18 image and a 2-layer encoder.
experiment: smoke-reacher-visual
seed: 1
total_env_steps: 600

actors:
  count: 2
  mode: simulation
  learning_starts: 200

env:
  task: reacher
  reacher:
    observation: image
    image_width: 32
    image_height: 18
    episode_steps: 50

replay:
  capacity: 5000
  min_size_to_sample: 100
  samples_per_insert: 8.0
  error_buffer: 256.0
  frame_stack: 2

learner:
  hidden: [32, 32]
  batch_size: 16
  encoder:
    channels: 4
    strides: [2, 1]
  publish_weights_every: 5
  stats_every: 20
  checkpoint_every: 200

supervisor:
  progress_interval_s: 1.0
