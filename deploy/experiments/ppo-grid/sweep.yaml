# Seed 001's comparison with PPO: the four control modes on the near cube, joint velocity
# and joint position on the near sphere, joint velocity on the far cube; 2 seeds, 2.5M env
# steps (about 3 minutes on 2 cores) and 50 evaluation episodes each.
# armrl sweep deploy/experiments/ppo-grid/sweep.yaml --runs-dir runs
sweep: ppo-grid
seeds: [1, 2]
eval_episodes: 50
experiments:
  - ppo-cube-jointvel-near.yaml
  - ppo-cube-jointpos-near.yaml
  - ppo-cube-eevel-near.yaml
  - ppo-cube-eepos-near.yaml
  - ppo-sphere-jointvel-near.yaml
  - ppo-sphere-jointpos-near.yaml
  - ppo-cube-jointvel-far.yaml
