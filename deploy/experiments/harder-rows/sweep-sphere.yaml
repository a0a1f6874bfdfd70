# Issue 31 part 2: the near sphere under joint velocity control (the paper's < 1 cm row),
# the main job's learner of 2026-12-23 (sphere-batch-2048.yaml: KL stop, bounds loss,
# batches of 2,048) at the budget 30 minutes allow on a 2-core VM (30M env steps: about 23
# minutes at the 21-22k env steps/s of the AMD EPYC VM), 3 seeds, 100 evaluation episodes
# each. The bar: median ≤ 1 cm and ≥ 80 % within 2 cm on every seed. Met on the arm with
# ±π wrists, missed by seed 3 (1.17 cm) on the arm with ±2π wrists; sweep-sphere-8192.yaml,
# the main job's learner as it now is, meets it (deploy/results/harder-rows.md).
# armrl sweep deploy/experiments/harder-rows/sweep-sphere.yaml --runs-dir runs
sweep: harder-rows-sphere
seeds: [1, 2, 3]
total_env_steps: 30000000
eval_episodes: 100
experiments:
  - sphere-batch-2048.yaml
