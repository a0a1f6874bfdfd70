# A tiny end-to-end run of the reacher (state variant) for tests: 2 actors, a few thousand
# steps, small networks.
experiment: smoke-reacher
seed: 1
total_env_steps: 1500

actors:
  count: 2
  mode: simulation
  learning_starts: 300

env:
  task: reacher
  reacher:
    observation: state
    episode_steps: 75

replay:
  capacity: 10000
  min_size_to_sample: 200
  samples_per_insert: 16.0
  error_buffer: 512.0

learner:
  hidden: [32, 32]
  batch_size: 32
  publish_weights_every: 5
  stats_every: 20
  checkpoint_every: 300

supervisor:
  progress_interval_s: 1.0
