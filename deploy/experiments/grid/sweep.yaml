# The pusher paper's grid: cube and sphere, 4 control modes, far and near starts.
# armrl sweep deploy/experiments/grid/sweep.yaml  (16 runs of about 15 minutes each per seed)
sweep: pusher-grid
seeds: [1]
eval_episodes: 20
experiments:
  - pusher-cube-jointvel-near.yaml
  - pusher-cube-jointpos-near.yaml
  - pusher-cube-eevel-near.yaml
  - pusher-cube-eepos-near.yaml
  - pusher-cube-jointvel-far.yaml
  - pusher-cube-jointpos-far.yaml
  - pusher-cube-eevel-far.yaml
  - pusher-cube-eepos-far.yaml
  - pusher-sphere-jointvel-near.yaml
  - pusher-sphere-jointpos-near.yaml
  - pusher-sphere-eevel-near.yaml
  - pusher-sphere-eepos-near.yaml
  - pusher-sphere-jointvel-far.yaml
  - pusher-sphere-jointpos-far.yaml
  - pusher-sphere-eevel-far.yaml
  - pusher-sphere-eepos-far.yaml
