# The pusher paper's comparison grid (seed 001, section IV): sphere, joint_position control, near start.
# End-effector modes use the "full" features, without which the paper found they do not
# learn. Same learner and budget as the main job, so runs of the grid compare like for like;
# run them all with: armrl sweep deploy/experiments/grid/sweep.yaml
experiment: pusher-sphere-jointpos-near
seed: 1
total_env_steps: 170000

actors:
  count: 2
  mode: simulation
  learning_starts: 5000

env:
  task: pusher
  pusher:
    object: sphere
    control: joint_position
    start: near
    features: simple

replay:
  capacity: 1000000
  min_size_to_sample: 5000
  samples_per_insert: 128.0
  error_buffer: 12800.0

learner:
  hidden: [128, 128]
  batch_size: 128
  threads: 1
