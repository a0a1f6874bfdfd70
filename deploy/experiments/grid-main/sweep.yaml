# Issue 31 part 4: seed 001's comparison again with the main job's learner and budget (20M env steps,
# about 16 minutes each on the AMD EPYC VM), 3 seeds per row, 100 evaluation episodes:
# every row the paper ran (sweep.yaml's seven and sweep2.yaml's four). 33 runs, about 9
# hours: run it in parts, each time with `--continue` and the same `--runs-dir`.
# armrl sweep deploy/experiments/grid-main/sweep.yaml --runs-dir runs
sweep: grid-main
seeds: [1, 2, 3]
total_env_steps: 20000000
eval_episodes: 100
experiments:
  - main-cube-jointvel-near.yaml
  - main-cube-jointpos-near.yaml
  - main-cube-eevel-near.yaml
  - main-cube-eepos-near.yaml
  - main-sphere-jointvel-near.yaml
  - main-sphere-jointpos-near.yaml
  - main-cube-jointvel-far.yaml
  - main-cube-eevel-far.yaml
  - main-cube-eepos-far.yaml
  - main-cube-eevel-near-simple.yaml
  - main-cube-eepos-near-simple.yaml
