# Seed study (issue 31): the main job's learner with batches of 8,192 transitions
# (batch-8192.yaml) on seeds 1–5, chosen before the runs, 100 evaluation episodes each.
# armrl sweep deploy/experiments/seed-study/sweep-batch-8192.yaml --runs-dir runs
sweep: seed-study-batch-8192
seeds: [1, 2, 3, 4, 5]
eval_episodes: 100
experiments:
  - batch-8192.yaml
