# Issue 31's seed study: the main job's file as shipped, seeds 1–5 (chosen before the runs),
# each evaluated on 100 fresh episodes.
# armrl sweep deploy/experiments/seed-study/sweep-shipped.yaml --runs-dir runs
sweep: seed-study-shipped
seeds: [1, 2, 3, 4, 5]
eval_episodes: 100
experiments:
  - shipped-2026-12-22.yaml
