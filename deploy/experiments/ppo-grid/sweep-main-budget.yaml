# Issue 31 part 4: seed 001's comparison again at the main job's budget (20M env steps,
# about 16 minutes each on the AMD EPYC VM), 3 seeds per row, 100 evaluation episodes:
# every row the paper ran (sweep.yaml's seven and sweep2.yaml's four). 33 runs, about 9
# hours: run it in parts with `--runs-dir` kept, e.g. one experiment per sitting.
# armrl sweep deploy/experiments/ppo-grid/sweep-main-budget.yaml --runs-dir runs
sweep: ppo-grid-main-budget
seeds: [1, 2, 3]
total_env_steps: 20000000
eval_episodes: 100
experiments:
  - ppo-cube-jointvel-near.yaml
  - ppo-cube-jointpos-near.yaml
  - ppo-cube-eevel-near.yaml
  - ppo-cube-eepos-near.yaml
  - ppo-sphere-jointvel-near.yaml
  - ppo-sphere-jointpos-near.yaml
  - ppo-cube-jointvel-far.yaml
  - ppo-cube-eevel-far.yaml
  - ppo-cube-eepos-far.yaml
  - ppo-cube-eevel-near-simple.yaml
  - ppo-cube-eepos-near-simple.yaml
