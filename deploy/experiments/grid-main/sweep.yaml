# Issue 31 part 4: seed 001's comparison again with the main job's learner and budget (20M env steps,
# about 16 minutes each on the AMD EPYC VM), 3 seeds per row, 100 evaluation episodes:
# every row the paper ran (sweep.yaml's seven and sweep2.yaml's four) but the first: the
# near cube under joint velocity control is the main job itself (main-cube-jointvel-near.yaml
# is pusher-cube-jointvel.yaml under another name), whose seeds 1-3 are those of the seed
# study (deploy/results/seed-study.md, seed-study-wrists-2pi). 30 runs, about 6-8 hours:
# run it in parts, each time with `--continue` and the same `--runs-dir`; the table and
# curves are kept in deploy/results/grid-main.md.
# armrl sweep deploy/experiments/grid-main/sweep.yaml --runs-dir runs
sweep: grid-main
seeds: [1, 2, 3]
total_env_steps: 20000000
eval_episodes: 100
experiments:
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
