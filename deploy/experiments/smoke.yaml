# A tiny end-to-end run for tests and for checking an installation: 2 actors, a few
# thousand steps, small networks. Finishes in well under a minute.
experiment: smoke
seed: 1
total_env_steps: 3000

actors:
  count: 2
  mode: simulation
  learning_starts: 400

env:
  task: pusher
  pusher:
    object: cube
    control: joint_velocity
    start: near
    features: simple
    episode_steps: 100

replay:
  capacity: 10000
  min_size_to_sample: 200
  samples_per_insert: 16.0   # one update of 32 per 2 steps
  error_buffer: 512.0

learner:
  # As the main job: running observation statistics (folded into the published policy)
  # and an averaged policy in the checkpoints.
  normalise_observations: true
  policy_average_updates: 100
  hidden: [32, 32]
  batch_size: 32
  publish_weights_every: 5
  stats_every: 20
  checkpoint_every: 500

supervisor:
  progress_interval_s: 1.0
