# A tiny PPO run for tests and for checking an installation: 2 actors, a few thousand
# steps through replay's queue table, small networks. Finishes in well under a minute.
experiment: smoke-ppo
seed: 1
total_env_steps: 4000

actors:
  count: 2
  mode: simulation
  learning_starts: 0

env:
  task: pusher
  pusher:
    object: cube
    control: joint_velocity
    start: near
    features: simple
    episode_steps: 100

replay:
  queue_fragments: 8

learner:
  algorithm: ppo
  normalise_observations: true
  checkpoint_every: 200
  ppo:
    hidden: [32, 32]
    fragment_steps: 50
    fragments_per_batch: 4
    epochs: 4
    minibatch_size: 50

supervisor:
  progress_interval_s: 1.0
