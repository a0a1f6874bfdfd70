# Issue 35 item 4: the rows of seed 001's Figs. 6 and 8 the grid (sweep.yaml) had not run,
# with the grid's seeds, budget and evaluation: the far start under joint position control
# (Fig. 6) and end-effector control from the far start with the simple features (Fig. 8).
# About 15-20 minutes a run on a 2-core VM; kept like the grid's runs
# (deploy/results/grid-main/keep.py).
# armrl sweep deploy/experiments/grid-main/sweep-far-rows.yaml --runs-dir runs
sweep: grid-main-3
seeds: [1, 2, 3]
total_env_steps: 20000000
eval_episodes: 100
experiments:
  - main-cube-jointpos-far.yaml
  - main-cube-eevel-far-simple.yaml
  - main-cube-eepos-far-simple.yaml
