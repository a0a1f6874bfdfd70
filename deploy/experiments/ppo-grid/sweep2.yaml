# The rest of seed 001's end-effector findings with PPO, as sweep.yaml runs them (2 seeds,
# 2.5M env steps, 50 evaluation episodes): both end-effector modes from the far start, and
# both with the simple features on the near cube.
# armrl sweep deploy/experiments/ppo-grid/sweep2.yaml --runs-dir runs
sweep: ppo-grid-2
seeds: [1, 2]
eval_episodes: 50
experiments:
  - ppo-cube-eevel-far.yaml
  - ppo-cube-eepos-far.yaml
  - ppo-cube-eevel-near-simple.yaml
  - ppo-cube-eepos-near-simple.yaml
