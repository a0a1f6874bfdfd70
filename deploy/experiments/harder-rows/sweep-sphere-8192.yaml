# Issue 31 part 2 with the main job's learner as it now is (batches of 8,192 transitions,
# 10 epochs of 32 minibatches of 256: grid-main/main-sphere-jointvel-near.yaml) in place of
# sphere-batch-2048.yaml's (batches of 2,048), which on the arm with ±2π wrists left seed 3
# at a 1.2 cm median (deploy/results/harder-rows.md). The near sphere under joint velocity
# control, 30M env steps, seeds 1-3 (chosen before the runs), 100 evaluation episodes each.
# The bar: median ≤ 1 cm and ≥ 80 % within 2 cm on every seed, within 30 minutes per run.
# armrl sweep deploy/experiments/harder-rows/sweep-sphere-8192.yaml --runs-dir runs
sweep: harder-rows-sphere-8192
seeds: [1, 2, 3]
total_env_steps: 30000000
eval_episodes: 100
experiments:
  - ../grid-main/main-sphere-jointvel-near.yaml
