# The soak run of the reliability work (deploy/soak/soak.py injects the faults): 4 actors
# on the state pusher for as long as the script runs, replay snapshots every 30 s, and
# restarts allowed without a practical limit so that every injected fault is survived.
experiment: soak
seed: 3
total_env_steps: 1000000000

actors:
  count: 4
  mode: simulation
  learning_starts: 2000

env:
  task: pusher
  pusher:
    object: cube
    control: joint_velocity
    start: near
    features: simple
    episode_steps: 100

replay:
  capacity: 200000
  min_size_to_sample: 1000
  samples_per_insert: 16.0
  error_buffer: 512.0
  snapshot_every_s: 30.0

learner:
  hidden: [64, 64]
  batch_size: 64
  publish_weights_every: 10
  stats_every: 50
  checkpoint_every: 2000

record:
  every_episodes: 20
  actors: 1

supervisor:
  progress_interval_s: 10.0
  heartbeat_timeout_s: 10.0
  restart:
    actor:
      max_restarts: 1000
      backoff_s: 0.5
    learner:
      max_restarts: 1000
      backoff_s: 0.5
    replay:
      max_restarts: 1000
      backoff_s: 0.5
    recorder:
      max_restarts: 1000
      backoff_s: 0.5
